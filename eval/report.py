"""Reports of run folders: [WAM-AC]'s Tables 1-3 as Markdown, and the same as PNG bar charts.

* Table 1: success rate / progress (%) per main suite and their macro average, mean +- std over
  trial indices;
* Table 2: the progress-reach distribution: % of episodes (pooled over suites) whose ``prog_ep`` is
  > 0, >= 0.25, >= 0.5, >= 0.75 and = 1 (the last equals the success rate);
* Table 3: pick-and-place stage reach: % of (episode, pick-and-place sub-goal) instances whose
  latched stage reaches approach_src, grasp_src, approach_tgt, done;
* Table 4 (the report's own, on [LIBERO-LQ]'s metrics): trajectory quality beside SR / progress, per run
  and suite, with the run's execution policy, delay ``d`` and staleness ``S``: jerk, EE oscillation, path
  length and trajectory efficiency, joint rotation and joint efficiency (both against the scripted oracle's
  path on the same init state, :mod:`eval.efficiency_reference`), actuator energy, U_a ([ACTSmooth], in its
  10^3 deg^2/s^4 and in rad^2/step^4), completion time, re-grasps (retries, :mod:`eval.progress`) per
  episode and the share of episodes with one (definitions and which episodes each averages over:
  :mod:`eval.quality`, :mod:`eval.metrics`).

Each run is one row; :func:`format_tables` takes one metrics document or a list of ``(name, doc)``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from eval.progress import PICK_AND_PLACE, STAGES
from eval.suites import MAIN_SUITES
from wam.core.fileio import atomic_write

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


#: Table 4's quality columns: (metrics key, header, scale, format).
QUALITY_COLUMNS = (
    ("jerk", "jerk (m/s³)", 1.0, "{:.2f}"),
    ("ee_osc", "EE-osc (mm)", 1000.0, "{:.2f}"),
    ("path_length", "path (m)", 1.0, "{:.3f}"),
    ("path_efficiency", "traj. eff (oracle 1)", 1.0, "{:.3f}"),
    ("joint_rotation", "joint rot (rad)", 1.0, "{:.2f}"),
    ("joint_efficiency", "joint eff (oracle 1)", 1.0, "{:.3f}"),
    ("energy", "energy (J)", 1.0, "{:.1f}"),
    ("accel_uniformity_deg", "U_a (10³ deg²/s⁴)", 1.0, "{:.1f}"),
    ("accel_uniformity", "U_a (1e-6 rad²/step⁴)", 1e6, "{:.2f}"),
    ("completion_steps", "completion (steps)", 1.0, "{:.1f}"),
)


def run_setting(doc: dict) -> tuple[str, str, str]:
    """(execution spec, delay, staleness) of a run, as printed."""
    cfg = doc.get("config", {})
    delay = "measured" if cfg.get("latency") == "measured" else str(cfg.get("delay") or 0)
    return str(cfg.get("execution", "sync")), delay, str(cfg.get("staleness") or 0)


def _cell(value, scale: float, fmt: str) -> str:
    return "–" if value is None else fmt.format(value * scale)


def quality_table(runs: list[tuple[str, dict]]) -> str:
    """Table 4: SR, progress and the quality aggregates per run and suite (and their macro average)."""
    head = [
        "run",
        "execution",
        "d",
        "S",
        "suite",
        "SR %",
        "Pr %",
        *(h for _, h, _, _ in QUALITY_COLUMNS),
        "retries / ep",
        "ep. w/ retry %",
        "N",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, d in runs:
        setting = run_setting(d)
        rows = [(SUITE_LABEL.get(s, s), x, x.get("n_episodes", 0)) for s, x in d["suites"].items()]
        if len(rows) > 1 and "success_rate" in d["macro_average"]:
            rows.append(("Average", d["macro_average"], d["n_episodes"]))
        for label, x, n in rows:
            q, r = x.get("quality") or {}, x.get("retries") or {}
            cells = [
                name,
                *setting,
                label,
                f"{100 * x['success_rate']:.1f}",
                f"{100 * x['overall_mean_progress']:.1f}",
                *(_cell(q.get(k), sc, f) for k, _, sc, f in QUALITY_COLUMNS),
                _cell(r.get("mean"), 1.0, "{:.2f}"),
                _cell(r.get("episode_rate"), 100.0, "{:.1f}"),
                str(n),
            ]
            lines.append("| " + " | ".join(cells) + " |")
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
        "",
        "Table 4: trajectory quality (mean over episodes; completion and efficiencies over successes)",
        quality_table(runs),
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
    written.append(_quality_plot(runs, out / "quality.png"))
    return written


def _quality_plot(runs: list[tuple[str, dict]], path: Path) -> Path:
    """``quality.png``: SR and each quality metric as bars, one group per suite, one bar per run."""
    import matplotlib.pyplot as plt

    suites = [s for s in MAIN_SUITES if any(s in d["suites"] for _, d in runs)]
    suites += sorted({s for _, d in runs for s in d["suites"]} - set(suites))
    plotted = [(k, h, sc) for k, h, sc, _ in QUALITY_COLUMNS if k != "accel_uniformity"]  # U_a once: deg
    panels = [("success_rate", "success rate (%)", 100.0)] + plotted
    fig, axes = plt.subplots(2, 5, figsize=(17, 6.4))
    width = 0.8 / max(len(runs), 1)
    for ax, (key, title, scale) in zip(axes.flat, panels, strict=True):
        for i, (name, d) in enumerate(runs):
            vals = []
            for s in suites:
                x = d["suites"].get(s)
                v = (
                    None
                    if x is None
                    else (x.get(key) if key == "success_rate" else (x.get("quality") or {}).get(key))
                )
                vals.append(np.nan if v is None else v * scale)
            ax.bar(np.arange(len(suites)) + i * width, vals, width, label=name)
        ax.set_xticks(
            np.arange(len(suites)) + width * (len(runs) - 1) / 2, [SUITE_LABEL.get(s, s) for s in suites]
        )
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=8)
    axes.flat[0].legend(fontsize=7)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG at ``path`` atomically (:func:`wam.core.fileio.atomic_write`) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    finally:
        plt.close(fig)
    return path
