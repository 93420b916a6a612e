"""Demo: oracle demonstrations in LIBERO -> two policies (the tiny world-action model and the privileged-state
flow policy) -> evaluation beside the oracle.

Stages, one function each, every one resumable (a rerun skips what is done; outputs in ``demo_out/``):

1. ``collect``: ``wam-data collect --policy oracle`` on libero_spatial task 0: six episodes with two cameras
   (init states 10..15) for the world-action model, and 40 without cameras, at simulator speed, from sampled
   scenes (``--init sampled``, seeds 1000..1039, none of them an evaluation state) for the state policy;
2. ``train``: ``wam-train recipes/tiny/joint.yaml`` (1500 steps, a checkpoint every 500) and
   ``wam-train recipes/state/libero_spatial.yaml`` (1500 steps, batch 64, a checkpoint every 500);
3. ``evaluate``: every checkpoint of both (``wam-eval watch --once``) and the oracle on held-out init states
   (0..2 for the world-action model, whose episodes render and run a video model; 0..9 for the state policy
   and the oracle), with the progress metric;
4. ``report``: Tables 1-3 (oracle, state policy, world-action model), bar charts, success rate and progress
   against training step for both policies (``wam-eval curve``), and the loss curves.

The tiny world-action model (2 layers, 64x128 images, six demonstrations) shows the pipeline end to end and
is not expected to solve the task; the state policy is: it succeeds on held-out init states. Run times and
results: ``benchmarks/results/training.md``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

# One torch thread per process: the stages run up to two processes on a two-core machine, and small
# models lose far more to oversubscribed threads than they gain from a second one.
os.environ.setdefault("OMP_NUM_THREADS", "1")

OUT = Path("demo_out")
SUITES = ("libero_spatial",)
TASKS = (0,)
TRIALS = 3  # evaluation of the world-action model: init states 0..2
STATE_TRIALS = 10  # evaluation of the state policy and the oracle: init states 0..9
COLLECT_EPISODES, FIRST_INIT = 6, 10  # demonstrations: init states 10..15
STATE_EPISODES, STATE_FIRST_SEED = 40, 1000  # state-policy demonstrations: sampled scenes 1000..1039
RECIPES = Path(__file__).resolve().parents[1] / "recipes"
RECIPE = RECIPES / "tiny" / "joint.yaml"
STATE_RECIPE = RECIPES / "state" / "libero_spatial.yaml"
TRAIN_STEPS, SAVE_EVERY = 1500, 500
STATE_EXECUTION = "sync:4"  # the state policy re-plans every 4 of its 16 actions


def _collect(out: Path, what: str, episodes: int, first: int, extra: list[str]) -> Path:
    """``wam-data collect --policy oracle`` of ``episodes`` episodes from trial ``first`` into ``out``."""
    from data.cli import main as wam_data

    print(f"== collecting {episodes} oracle demonstrations{what} -> {out}", flush=True)
    rc = wam_data(["collect", "--policy", "oracle", "--suites", *SUITES, "--tasks", *map(str, TASKS),
                   "--episodes", str(episodes), "--first-trial", str(first), "--workers", "2",
                   "--only-success", *extra, "--out", str(out)])
    if rc:
        raise SystemExit(f"wam-data collect failed with status {rc}")
    return out


def collect() -> Path:
    """Oracle demonstrations with two cameras, for the world-action model."""
    return _collect(OUT / "data", "", COLLECT_EPISODES, FIRST_INIT, ["--image-size", "128", "128"])


def collect_state() -> Path:
    """Oracle demonstrations without cameras from sampled scenes, for the state policy."""
    return _collect(OUT / "data_state", " without cameras", STATE_EPISODES, STATE_FIRST_SEED,
                    ["--init", "sampled", "--cameras", "none"])


def train_state(data: Path) -> Path:
    """The privileged-state flow policy on ``data`` (``wam-train``; resumes an interrupted run)."""
    from wam.training.cli import main as wam_train

    run = OUT / "train" / "state"
    print(f"== training {STATE_RECIPE.name} (state policy) for {TRAIN_STEPS} steps -> {run}", flush=True)
    rc = wam_train([str(STATE_RECIPE), f"data.path={data}", f"output_dir={run}", f"max_steps={TRAIN_STEPS}",
                    "batch_size=64", f"save_every={SAVE_EVERY}", "eval_every=0", "keep_last=0",
                    "log_every=10", "resume_from=auto"])
    if rc:
        raise SystemExit(f"wam-train failed with status {rc}")
    return run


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


def evaluate_checkpoints(run: Path, trials: int = TRIALS, execution: str = "sync") -> Path:
    """Every checkpoint of ``run`` into ``run/eval/checkpoint-STEP`` (``wam-eval watch --once``)."""
    from eval.runner import EvalConfig
    from eval.watch import watch

    print(f"== evaluating the checkpoints of {run}", flush=True)
    cfg = EvalConfig(policy="zero", suites=SUITES, tasks=TASKS, trials=trials, workers=2, execution=execution)
    watch(run, cfg, once=True)
    from wam.core.checkpoint_folder import latest_checkpoint

    return run / "eval" / latest_checkpoint(run).name


def evaluate_policies(policies: tuple[str, ...] = ("oracle",), trials: int = STATE_TRIALS) -> list[Path]:
    """Run each policy on SUITES x TASKS x ``trials`` episodes; returns the run folders (resumable)."""
    from eval.runner import EvalConfig, evaluate

    runs = []
    for policy in policies:
        out = OUT / "eval" / policy
        print(f"== evaluating {policy} -> {out}", flush=True)
        evaluate(EvalConfig(policy=policy, suites=SUITES, tasks=TASKS, trials=trials, out=str(out),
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


def plot_training(run: Path, state_run: Path) -> None:
    """Success / progress against step (``wam-eval curve``) and the loss curves of both runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.curve import curve
    from wam.core.fileio import atomic_write
    from wam.training.run_log import read_metrics

    curve([run, state_run], out=OUT / "eval" / "curve.png", labels=["tiny joint", "state policy"])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for label, folder, keys in (("tiny joint", run, ("loss", "loss_action", "loss_video")),
                                ("state policy", state_run, ("loss",))):
        recs = [r for r in read_metrics(folder / "metrics.jsonl") if "loss" in r]
        for key in keys:
            ax.plot([r["step"] for r in recs], [r[key] for r in recs], label=f"{label}: {key}")
    ax.set_xlabel("training step")
    ax.set_ylabel("flow-matching loss")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(OUT / "train" / "loss.png", lambda tmp: fig.savefig(tmp, format="png", dpi=120))
    plt.close(fig)
    print(f"wrote {OUT / 'train' / 'loss.png'}")


def main() -> int:
    t0 = time.monotonic()
    stamps = {}
    data, state_data = collect(), collect_state()
    stamps["collect"] = time.monotonic()
    run, state_run = train(data), train_state(state_data)
    stamps["train"] = time.monotonic()
    final = evaluate_checkpoints(run)
    state_final = evaluate_checkpoints(state_run, trials=STATE_TRIALS, execution=STATE_EXECUTION)
    oracle = evaluate_policies(("oracle",))[0]
    stamps["evaluate"] = time.monotonic()
    report([oracle, state_final, final],
           ["oracle", f"state policy, {state_final.name}", f"tiny joint, {final.name}"])
    plot_training(run, state_run)
    last = t0
    for name, t in stamps.items():
        print(f"{name}: {t - last:.0f} s", end="; ")
        last = t
    print(f"total {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
