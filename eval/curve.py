"""``wam-eval curve RUN [RUN ...]``: success rate and progress against training step ([WAM-AC] Fig. 2).

Reads ``RUN/eval/checkpoint-STEP/metrics.json`` (written by ``wam-eval watch`` or by
``wam-eval --policy RUN/checkpoint-STEP --out RUN/eval/checkpoint-STEP``) and, per run, takes the
macro average over suites of ``success_rate`` and ``overall_mean_progress``. Prints one table,
writes ``curve.json`` and ``curve.png`` (two panels: success rate, progress; one line per run, the
colours of [WAM-AC] Fig. 2 when a run's recipe is one of the four variants; conditioning variants solid).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from wam.core import checkpoint_folder as checkpoint
from wam.core.fileio import atomic_write, write_json_atomic

EVAL_DIR = "eval"
# [WAM-AC] Figure 2: action-only gray, alignment blue, joint red, self-feedback orange; conditioning solid.
STYLE = {
    "action_only": ("gray", "--"),
    "alignment": ("tab:blue", "--"),
    "joint": ("tab:red", "-"),
    "self_feedback": ("tab:orange", "-"),
}


@dataclass(frozen=True)
class Point:
    step: int
    success_rate: float
    progress: float
    n_episodes: int
    n_errors: int


def variant_of(run: Path) -> str | None:
    """The WAM variant named by the switches in the run's newest recipe (None for other tasks)."""
    for _, ckpt in reversed(checkpoint.list_checkpoints(run)):
        try:
            m = json.loads((ckpt / checkpoint.RECIPE).read_text())["model"]
            align, condition, feedback = float(m["align"]), bool(m["condition"]), bool(m["self_feedback"])
        except (OSError, KeyError, TypeError, ValueError):
            continue
        if feedback:
            return "self_feedback"
        if condition:
            return "joint" if align > 0 else "condition_only"
        return "alignment" if align > 0 else "action_only"
    return None


def collect(run: str | Path, ema: bool = False) -> list[Point]:
    """The evaluated checkpoints of ``run``, by step."""
    root = Path(run) / EVAL_DIR
    if not root.is_dir():
        raise FileNotFoundError(f"{root} not found: evaluate the checkpoints first (wam-eval watch {run})")
    points = []
    suffix = "-ema" if ema else ""
    for folder in sorted(root.iterdir()):
        name = folder.name.removesuffix(suffix) if suffix else folder.name
        if (suffix and not folder.name.endswith(suffix)) or (not suffix and name.endswith("-ema")):
            continue
        m = checkpoint.CHECKPOINT_RE.match(name)
        f = folder / "metrics.json"
        if not (m and f.is_file()):
            continue
        doc = json.loads(f.read_text())
        macro = doc.get("macro_average") or {}
        if "success_rate" not in macro:
            continue
        points.append(
            Point(
                int(m.group(1)),
                float(macro["success_rate"]),
                float(macro["overall_mean_progress"]),
                int(doc.get("n_episodes", 0)),
                int(doc.get("n_errors", 0)),
            )
        )
    return sorted(points, key=lambda p: p.step)


def table(curves: dict[str, list[Point]]) -> str:
    lines = ["| run | step | success rate % | progress % | episodes |", "|---|---:|---:|---:|---:|"]
    for label, points in curves.items():
        for p in points:
            err = f" ({p.n_errors} errors)" if p.n_errors else ""
            lines.append(
                f"| {label} | {p.step} | {100 * p.success_rate:.1f} | {100 * p.progress:.1f} | "
                f"{p.n_episodes}{err} |"
            )
    return "\n".join(lines)


def plot(curves: dict[str, list[Point]], variants: dict[str, str | None], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, points in curves.items():
        color, style = STYLE.get(variants.get(label) or "", (None, "-"))
        steps = [p.step for p in points]
        for ax, values in zip(
            axes, ([p.success_rate for p in points], [p.progress for p in points]), strict=True
        ):
            ax.plot(steps, [100 * v for v in values], style, marker="o", color=color, label=label)
    for ax, name in zip(axes, ("success rate (%)", "progress (%)"), strict=True):
        ax.set_xlabel("training step")
        ax.set_ylabel(name)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)
    return out


def curve(
    runs: list[str | Path], out: str | Path | None = None, labels: list[str] | None = None, ema: bool = False
) -> dict[str, list[Point]]:
    """Collect, print, write ``curve.json`` + ``curve.png`` (default: in the first run's eval/)."""
    runs = [Path(r) for r in runs]
    if labels and len(labels) != len(runs):
        raise ValueError(f"--labels: {len(labels)} labels for {len(runs)} runs")
    names = labels or [r.name for r in runs]
    curves = {name: collect(r, ema) for name, r in zip(names, runs, strict=True)}
    variants = {name: variant_of(r) for name, r in zip(names, runs, strict=True)}
    out = Path(out) if out else runs[0] / EVAL_DIR / "curve.png"
    plot(curves, variants, out)
    write_json_atomic(
        out.with_suffix(".json"),
        {
            name: {"variant": variants[name], "points": [asdict(p) for p in pts]}
            for name, pts in curves.items()
        },
    )
    print(table(curves))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return curves


def setup(p: argparse.ArgumentParser) -> None:
    """``wam-eval curve`` arguments (the ``wam-eval`` plug-in protocol: see :data:`eval.cli.COMMANDS`)."""
    p.add_argument("runs", nargs="+", help="training output_dirs with eval/checkpoint-STEP/metrics.json")
    p.add_argument("--out", default=None, help="PNG path (default RUN/eval/curve.png)")
    p.add_argument("--labels", nargs="+", default=None, help="one legend label per run")
    p.add_argument("--ema", action="store_true", help="the EMA evaluations (eval/checkpoint-STEP-ema)")
    p.set_defaults(func=curve_command)


def curve_command(args: argparse.Namespace) -> int:
    curve(args.runs, args.out, args.labels, args.ema)
    return 0
