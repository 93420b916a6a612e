"""Demo: oracle demonstrations in LIBERO -> the tiny joint-denoising world-action model -> evaluation.

Stages, one function each, every one resumable (a rerun skips what is done; outputs in ``demo_out/``):

1. ``collect``: ``wam-data collect --policy oracle`` on libero_spatial task 0, init states 10..15;
2. ``train``: ``wam-train recipes/tiny/joint.yaml`` on that dataset, 1500 steps, a checkpoint every 500;
3. ``evaluate``: every checkpoint (``wam-eval watch --once``) and the oracle on init states 0..2 (not
   trained on), with the progress metric;
4. ``report``: Tables 1-3 (oracle vs the final checkpoint), bar charts, success rate and progress against
   training step (``wam-eval curve``), and the training loss curve.

The tiny model (2 layers, 64x128 images, 1500 steps on six demonstrations) shows the pipeline end to
end; it is not expected to solve the task. Run times: ``benchmarks/RESULTS.md`` ("Training").
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

OUT = Path("demo_out")
SUITES = ("libero_spatial",)
TASKS = (0,)
TRIALS = 3  # evaluation: init states 0..2
COLLECT_EPISODES, FIRST_INIT = 6, 10  # demonstrations: init states 10..15
RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "tiny" / "joint.yaml"
TRAIN_STEPS, SAVE_EVERY = 1500, 500


def collect() -> Path:
    """Oracle demonstrations as a LeRobot dataset (``wam-data collect``)."""
    from data.cli import main as wam_data

    out = OUT / "data"
    print(f"== collecting {COLLECT_EPISODES} oracle demonstrations -> {out}", flush=True)
    rc = wam_data(["collect", "--policy", "oracle", "--suites", *SUITES, "--tasks", *map(str, TASKS),
                   "--episodes", str(COLLECT_EPISODES), "--first-trial", str(FIRST_INIT), "--workers", "2",
                   "--image-size", "128", "128", "--only-success", "--out", str(out)])
    if rc:
        raise SystemExit(f"wam-data collect failed with status {rc}")
    return out


def train(data: Path) -> Path:
    """The tiny joint-denoising recipe on ``data`` (``wam-train``; resumes an interrupted run)."""
    from wam.training.cli import main as wam_train

    run = OUT / "train" / "joint"
    print(f"== training {RECIPE.name} for {TRAIN_STEPS} steps -> {run}", flush=True)
    rc = wam_train([str(RECIPE), f"data.path={data}", f"output_dir={run}", f"max_steps={TRAIN_STEPS}",
                    f"save_every={SAVE_EVERY}", "keep_last=0", "log_every=10", "resume_from=auto"])
    if rc:
        raise SystemExit(f"wam-train failed with status {rc}")
    return run


def evaluate_checkpoints(run: Path) -> Path:
    """Every checkpoint of ``run`` into ``run/eval/checkpoint-STEP`` (``wam-eval watch --once``)."""
    from eval.runner import EvalConfig
    from eval.watch import watch

    print(f"== evaluating the checkpoints of {run}", flush=True)
    watch(run, EvalConfig(policy="zero", suites=SUITES, tasks=TASKS, trials=TRIALS, workers=2), once=True)
    from wam.checkpoint import latest_checkpoint

    return run / "eval" / latest_checkpoint(run).name


def evaluate_policies(policies: tuple[str, ...] = ("oracle",)) -> list[Path]:
    """Run each policy on SUITES x TASKS x TRIALS episodes; returns the run folders (resumable)."""
    from eval.runner import EvalConfig, evaluate

    runs = []
    for policy in policies:
        out = OUT / "eval" / policy
        print(f"== evaluating {policy} -> {out}", flush=True)
        evaluate(EvalConfig(policy=policy, suites=SUITES, tasks=TASKS, trials=TRIALS, out=str(out),
                            workers=2))
        runs.append(out)
    return runs


def report(runs: list[Path], names: list[str] | None = None) -> None:
    """Print Tables 1-3 with one row per run and write the bar charts."""
    from eval.report import format_tables, load_runs, write_plots

    loaded = load_runs([str(r) for r in runs], names)
    print(format_tables(loaded, per_task=True))
    for path in write_plots(loaded, out_dir=OUT / "eval"):
        print(f"wrote {path}")


def plot_training(run: Path) -> None:
    """Success / progress against step (``wam-eval curve``) and the loss curve of ``run``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.curve import curve
    from wam.fileio import atomic_write
    from wam.training.metrics import read_metrics

    curve([run], out=OUT / "eval" / "curve.png", labels=["tiny joint"])
    recs = read_metrics(run / "metrics.jsonl")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for key in ("loss", "loss_action", "loss_video"):
        ax.plot([r["step"] for r in recs], [r[key] for r in recs], label=key)
    ax.set_xlabel("training step")
    ax.set_ylabel("flow-matching loss")
    ax.legend()
    fig.tight_layout()
    atomic_write(OUT / "train" / "loss.png", lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)
    print(f"wrote {OUT / 'train' / 'loss.png'}")


def main() -> int:
    t0 = time.monotonic()
    stamps = {}
    data = collect()
    stamps["collect"] = time.monotonic()
    run = train(data)
    stamps["train"] = time.monotonic()
    final = evaluate_checkpoints(run)
    oracle = evaluate_policies(("oracle",))[0]
    stamps["evaluate"] = time.monotonic()
    report([oracle, final], ["oracle", f"tiny joint, {final.name}"])
    plot_training(run)
    last = t0
    for name, t in stamps.items():
        print(f"{name}: {t - last:.0f} s", end="; ")
        last = t
    print(f"total {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
