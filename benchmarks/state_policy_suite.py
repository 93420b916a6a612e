"""The privileged-state flow policy on one LIBERO suite: demonstrations, timed training, held-out evaluation.

Stages (each resumable: a rerun skips what is done; outputs under ``--root``):

1. ``collect``: ``wam-data collect --policy oracle --init sampled --cameras none --only-success`` for
   every task of the suite, ``--episodes`` per task from scene seeds ``1000..`` -- scenes drawn by LIBERO's
   own samplers, so no demonstration shares one of the 50 fixed init states the evaluation uses;
2. ``train``: ``wam-train recipes/state/<suite>.yaml`` (wall-clock and CPU time recorded);
3. ``evaluate``: ``wam-eval`` of the final checkpoint on init states ``0..trials-1`` of every task (all
   held out), with ``--execution``;
4. prints the per-task success table, training time and episodes per hour, and writes them to
   ``ROOT/<suite>/summary.json``.

    python benchmarks/state_policy_suite.py libero_spatial --episodes 50 --trials 50 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (s)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def collect(suite: str, out: Path, episodes: int, workers: int) -> dict:
    from data.collect import collect as run
    from data.collect import expand_items

    t0 = time.perf_counter()
    summary = run(
        expand_items([suite], None, range(1000, 1000 + episodes), init="sampled"),
        out,
        workers=workers,
        cameras=(),
        only_success=True,
    )
    summary["wall_s"] = time.perf_counter() - t0
    return summary


def train(suite: str, data: Path, run: Path, overrides: list[str]) -> dict:
    from wam.core.checkpoint_folder import latest_checkpoint
    from wam.training.cli import main as wam_train

    recipe = ROOT / "recipes" / "state" / f"{suite}.yaml"
    t0, c0 = time.perf_counter(), cpu_seconds()
    rc = wam_train([str(recipe), f"data.path={data}", f"output_dir={run}", "resume_from=auto", *overrides])
    if rc:
        raise SystemExit(f"wam-train failed with status {rc}")
    return {
        "wall_s": time.perf_counter() - t0,
        "cpu_s": cpu_seconds() - c0,
        "checkpoint": str(latest_checkpoint(run)),
    }


def evaluate(suite: str, checkpoint: str, out: Path, trials: int, workers: int, execution: str) -> dict:
    from eval.runner import EvalConfig
    from eval.runner import evaluate as run

    t0 = time.perf_counter()
    doc = run(
        EvalConfig(
            policy=checkpoint,
            suites=(suite,),
            trials=trials,
            workers=workers,
            out=str(out),
            execution=execution,
        )
    )
    return {"wall_s": time.perf_counter() - t0, "doc": doc}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite")
    p.add_argument("--root", default="runs/state_suite", help="output folder (resumable)")
    p.add_argument("--episodes", type=int, default=50, help="demonstrations per task")
    p.add_argument("--trials", type=int, default=50, help="held-out init states per task")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--execution", default="sync:8")
    p.add_argument("--data", default=None, help="use this dataset instead of collecting one")
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    args = p.parse_args(argv)
    root = Path(args.root) / args.suite
    root.mkdir(parents=True, exist_ok=True)
    summary_path = root / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    data = Path(args.data) if args.data else root / "data"
    if not args.data and "collect" not in summary:
        summary["collect"] = collect(args.suite, data, args.episodes, args.workers)
    if "train" not in summary:
        summary["train"] = train(args.suite, data, root / "run", args.overrides)
    result = evaluate(
        args.suite, summary["train"]["checkpoint"], root / "eval", args.trials, args.workers, args.execution
    )
    suite_doc = result["doc"]["suites"][args.suite]
    n = suite_doc["n_episodes"]
    summary["evaluate"] = {
        "wall_s": result["wall_s"],
        "episodes": n,
        "success_rate": suite_doc["success_rate"],
        "per_task": {k: t["success_rate"] for k, t in suite_doc["tasks"].items()},
        "execution": args.execution,
    }
    from wam.core.fileio import write_json_atomic

    write_json_atomic(summary_path, summary)
    ev, tr = summary["evaluate"], summary["train"]
    print(f"{args.suite}: success {ev['success_rate']:.1%} over {n} held-out episodes ({args.execution})")
    print("per task: " + ", ".join(f"{k}: {v:.0%}" for k, v in ev["per_task"].items()))
    print(
        f"training {tr['wall_s'] / 60:.1f} min wall, {tr['cpu_s'] / 60:.1f} min CPU; "
        f"evaluation {ev['wall_s'] / 60:.1f} min ({3600 * n / max(ev['wall_s'], 1e-9):.0f} episodes/h, "
        f"{args.workers} workers); {os.cpu_count()} cores"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
