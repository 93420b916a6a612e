"""Reports of run folders: the paper's Tables 1-3 as Markdown, and the same as PNG bar charts.

* Table 1: success rate / progress (%) per main suite and their macro average, mean +- std over
  trial indices;
* Table 2: the progress-reach distribution: % of episodes (pooled over suites) whose ``prog_ep`` is
  > 0, >= 0.25, >= 0.5, >= 0.75 and = 1 (the last equals the success rate);
* Table 3: pick-and-place stage reach: % of (episode, pick-and-place sub-goal) instances whose
  latched stage reaches approach_src, grasp_src, approach_tgt, done.

Each run is one row; :func:`format_tables` takes one metrics document or a list of ``(name, doc)``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from eval.progress import PICK_AND_PLACE, STAGES
from eval.suites import MAIN_SUITES
from wam.fileio import atomic_write

SUITE_LABEL = {
    "libero_spatial": "SPATIAL",
    "libero_object": "OBJECT",
    "libero_goal": "GOAL",
    "libero_10": "LONG",
    "libero_90": "LIBERO-90",
}
REACH_THRESHOLDS = (
    (">0%", lambda p: p > 0),
    (">=25%", lambda p: p >= 0.25 - 1e-9),
    (">=50%", lambda p: p >= 0.5 - 1e-9),
    (">=75%", lambda p: p >= 0.75 - 1e-9),
    ("100%", lambda p: p >= 1.0 - 1e-9),
)


def load_runs(paths: list[str], names: list[str] | None = None) -> list[tuple[str, dict]]:
    """Read each run folder's (or file's) metrics.json; names default to the folder names."""
    if names is not None and len(names) != len(paths):
        raise ValueError(f"--names: got {len(names)} names for {len(paths)} runs")
    runs = []
    for i, p in enumerate(paths):
        path = Path(p)
        file = path / "metrics.json" if path.is_dir() else path
        if not file.is_file():
            raise FileNotFoundError(f"no metrics.json at {file}")
        doc = json.loads(file.read_text())
        if "suites" not in doc:
            raise ValueError(f"{file}: not a wam-eval metrics.json (no 'suites')")
        runs.append((names[i] if names else (path.name if path.is_dir() else path.parent.name), doc))
    return runs


def _episodes(doc: dict, suites=None):
    for suite, s in doc["suites"].items():
        if suites is not None and suite not in suites:
            continue
        for task_id, t in s["tasks"].items():
            for e in t["episodes"]:
                yield suite, task_id, t, e


def table1(runs: list[tuple[str, dict]]) -> str:
    suites = [s for s in MAIN_SUITES if any(s in d["suites"] for _, d in runs)]
    suites += sorted({s for _, d in runs for s in d["suites"]} - set(suites))
    head = "| run | " + " | ".join(f"{SUITE_LABEL.get(s, s)} SR | {SUITE_LABEL.get(s, s)} Pr" for s in suites)
    head += " | Average SR | Average Pr | N |"
    lines = [head, "|" + "---|" * (2 * len(suites) + 4)]
    for name, d in runs:
        cells = []
        for s in suites:
            if s in d["suites"]:
                x = d["suites"][s]
                cells += [
                    f"{100 * x['success_rate']:.1f} ± {100 * x['success_rate_std']:.1f}",
                    f"{100 * x['overall_mean_progress']:.1f} ± {100 * x['progress_std']:.1f}",
                ]
            else:
                cells += ["–", "–"]
        m = d["macro_average"]
        if "success_rate" in m:
            cells += [
                f"{100 * m['success_rate']:.1f} ± {100 * m['success_rate_std']:.1f}",
                f"{100 * m['overall_mean_progress']:.1f} ± {100 * m['progress_std']:.1f}",
            ]
        else:
            cells += ["–", "–"]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {d['n_episodes']} |")
    return "\n".join(lines)


def reach_distribution(doc: dict) -> tuple[int, list[float]]:
    """(N episodes, % reaching each of REACH_THRESHOLDS), pooled over all suites of ``doc``."""
    progress = [e["episode_progress"] for *_, e in _episodes(doc)]
    if not progress:
        return 0, [0.0] * len(REACH_THRESHOLDS)
    return len(progress), [100.0 * float(np.mean([f(p) for p in progress])) for _, f in REACH_THRESHOLDS]


def stage_reach(doc: dict) -> tuple[int, list[float]]:
    """(N pick-and-place instances, % reaching stage 1..4), episode-weighted, pooled over suites."""
    reached = []
    for _suite, _task, t, e in _episodes(doc):
        for j, sg in enumerate(t["subgoals"]):
            if sg["family"] == PICK_AND_PLACE:
                reached.append(e["max_stages"][j])
    if not reached:
        return 0, [0.0] * len(STAGES[PICK_AND_PLACE])
    arr = np.array(reached)
    return len(arr), [100.0 * float(np.mean(arr >= k)) for k in range(1, len(STAGES[PICK_AND_PLACE]) + 1)]


def table2(runs: list[tuple[str, dict]]) -> str:
    lines = ["| run | N | " + " | ".join(k for k, _ in REACH_THRESHOLDS) + " |", "|" + "---|" * 7]
    for name, d in runs:
        n, pct = reach_distribution(d)
        lines.append(f"| {name} | {n} | " + " | ".join(f"{v:.1f}" for v in pct) + " |")
    return "\n".join(lines)


def table3(runs: list[tuple[str, dict]]) -> str:
    stages = STAGES[PICK_AND_PLACE]
    lines = ["| run | instances | " + " | ".join(f"`{s}`" for s in stages) + " |", "|" + "---|" * 6]
    for name, d in runs:
        n, pct = stage_reach(d)
        lines.append(f"| {name} | {n} | " + " | ".join(f"{v:.1f}" for v in pct) + " |")
    return "\n".join(lines)


def per_task_table(runs: list[tuple[str, dict]]) -> str:
    lines = ["| run | suite | task | SR % | progress % | N | errors | instruction |", "|" + "---|" * 8]
    for name, d in runs:
        for suite, s in d["suites"].items():
            for task_id, t in sorted(s["tasks"].items(), key=lambda kv: int(kv[0])):
                lines.append(
                    f"| {name} | {SUITE_LABEL.get(suite, suite)} | {task_id} | {100 * t['success_rate']:.0f} "
                    f"| {100 * t['mean_episode_progress']:.0f} | {t['n_episodes']} | {t['n_errors']} "
                    f"| {t['language']} |"
                )
    return "\n".join(lines)


def format_tables(runs, per_task: bool = False) -> str:
    """Tables 1-3 (and optionally the per-task table) as Markdown."""
    if isinstance(runs, dict):
        runs = [(Path(runs["config"].get("out", "run")).name, runs)]
    parts = [
        "Table 1: success rate / progress (%, mean ± std over trials)",
        table1(runs),
        "",
        "Table 2: progress reach distribution (% of episodes)",
        table2(runs),
        "",
        "Table 3: pick-and-place stage reach (% of sub-goal instances)",
        table3(runs),
    ]
    if per_task:
        parts += ["", "Per task", per_task_table(runs)]
    return "\n".join(parts)


def write_plots(runs: list[tuple[str, dict]], out_dir: str | Path | None = None) -> list[Path]:
    """Bar charts of Tables 1-3 as ``table1.png``, ``table2.png``, ``table3.png`` in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir) if out_dir is not None else Path(".")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    names = [n for n, _ in runs]
    width = 0.8 / max(len(runs), 1)

    suites = [s for s in MAIN_SUITES if any(s in d["suites"] for _, d in runs)] or sorted(
        runs[0][1]["suites"]
    )
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    panels = (
        ("success_rate", "success_rate_std", "success rate"),
        ("overall_mean_progress", "progress_std", "progress"),
    )
    for ax, (key, std_key, title) in zip(axes, panels, strict=True):
        labels = [SUITE_LABEL.get(s, s) for s in suites] + ["Average"]
        for i, (_name, d) in enumerate(runs):
            vals = [100 * d["suites"][s][key] if s in d["suites"] else 0.0 for s in suites]
            errs = [100 * d["suites"][s][std_key] if s in d["suites"] else 0.0 for s in suites]
            vals.append(100 * d["macro_average"].get(key, 0.0))
            errs.append(100 * d["macro_average"].get(std_key, 0.0))
            ax.bar(np.arange(len(labels)) + i * width, vals, width, yerr=errs, capsize=2, label=names[i])
        ax.set_xticks(np.arange(len(labels)) + width * (len(runs) - 1) / 2, labels)
        ax.set_title(title)
        ax.set_ylim(0, 105)
    axes[0].set_ylabel("%")
    axes[1].legend(fontsize=8)
    written.append(_save(fig, out / "table1.png"))

    for fname, fn, labels, title in (
        ("table2.png", reach_distribution, [k for k, _ in REACH_THRESHOLDS], "episodes reaching progress"),
        ("table3.png", stage_reach, list(STAGES[PICK_AND_PLACE]), "pick-and-place stage reach"),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i, (_name, d) in enumerate(runs):
            _, pct = fn(d)
            ax.bar(np.arange(len(labels)) + i * width, pct, width, label=names[i])
        ax.set_xticks(np.arange(len(labels)) + width * (len(runs) - 1) / 2, labels, fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_ylabel("%")
        ax.set_title(title)
        ax.legend(fontsize=8)
        written.append(_save(fig, out / fname))
    return written


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path
