"""Advantage-conditioned against plain training on demonstrations that contain failures ([Chi0] Section
III-C), with the privileged-state flow policy on one suite (or some of its tasks).

Data, all on sampled scenes (never LIBERO's fixed init states, the test set), collected with
``data.failure_demos`` (the executed failure recorded, each frame's advantage indicator one chunk ahead):

- ``clean``: ``--demos`` clean oracle demonstrations per task (scene seeds ``1000..``), advantage 1;
- ``injected``: ``--injected`` demonstrations per task and kind (``partial_drop``, ``stall``; seeds
  ``2000..``) in which the oracle fails and then recovers; episodes it does not recover from are dropped.

Arms, each trained per ``--seeds`` with the suite's recipe (plus any overrides) and validated on sampled
scenes (``--val-trials`` per task from 5000): ``clean`` (the clean part alone: what the failures cost or add),
``plain`` (clean + injected, the labels ignored), ``conditioned`` (the indicator as an input, deployed
positive: ``model.advantage_condition=true``), ``filtered`` (negative frames weigh 0:
``model.advantage_weight_negative=0``). Per arm: success, progress, completion steps over successes, and
retries (re-grasps, :mod:`eval.progress`) per episode and the share of episodes with one. Every stage is
resumable; ``ROOT/<suite>/<tag>/summary.json`` after each piece.

    python benchmarks/advantage_loop.py libero_spatial --demos 10 --injected 5 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from state_policy_suite import (  # noqa: E402
    VALIDATION_FIRST_TRIAL,
    arm_row,
    episode_quality,
    evaluate,
    print_arm_table,
    train,
    train_command,
)

from data.failure_demos import DEMO_FAILURES  # noqa: E402

CLEAN_SEED, INJECTED_SEED = 1000, 2000
ARMS = ("clean", "plain", "conditioned", "filtered")
ARM_OVERRIDES = {
    "clean": [],
    "plain": [],
    "conditioned": ["data.advantage_key=advantage", "model.advantage_condition=true"],
    "filtered": ["data.advantage_key=advantage", "model.advantage_weight_negative=0"],
}


def gather(out: Path, suite: str, tasks, first: int, n: int, kinds: tuple[str, ...], workers: int,
           max_steps: int | None) -> dict:
    """``n`` episodes per task and kind on sampled scenes from seed ``first`` into ``out``."""
    from data.collect import collect, expand_items
    from data.failure_demos import FailureDemoCollector

    items = expand_items([suite], tasks, range(first, first + n), failures=kinds, init="sampled")
    return collect(items, out, workers=workers, cameras=(), progress=False, only_success=True,
                   collector=FailureDemoCollector, max_steps=max_steps)


def episodes(path: Path) -> int:
    return int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite")
    p.add_argument("--tasks", type=int, nargs="+", default=None, help="task ids (default: all)")
    p.add_argument("--root", default="runs/advantage_loop")
    p.add_argument("--tag", default="loop")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task")
    p.add_argument("--injected", type=int, default=5, help="demonstrations with a failure per task and kind")
    p.add_argument("--kinds", nargs="+", default=list(DEMO_FAILURES), choices=DEMO_FAILURES)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    p.add_argument("--execution", default="sync:4", help="the policies' execution when validated")
    p.add_argument("--val-trials", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=None, help="episode cap of every rollout (smoke runs)")
    p.add_argument("--train-jobs", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    args = p.parse_intermixed_args(argv)
    from wam.core.fileio import write_json_atomic

    root = Path(args.root) / args.suite / args.tag
    root.mkdir(parents=True, exist_ok=True)
    path = root / "summary.json"
    summary = json.loads(path.read_text()) if path.is_file() else {}
    summary.setdefault("args", {k: v for k, v in vars(args).items() if k != "overrides"})
    summary.setdefault("overrides", args.overrides)

    def save() -> None:
        write_json_atomic(path, summary)

    clean, injected = root / "clean", root / "injected"
    collected = summary.setdefault("collect", {})
    parts = {"clean": (clean, CLEAN_SEED, args.demos, ("none",)),
             "injected": (injected, INJECTED_SEED, args.injected, tuple(args.kinds))}
    for name, (out, first, n, kinds) in parts.items():
        if name not in collected:
            collected[name] = gather(out, args.suite, args.tasks, first, n, kinds, args.workers,
                                     args.max_steps)
            save()

    mixture = ["data.path=", f"data.mix=[{{path: {clean}, weight: {episodes(clean)}}}, "
                             f"{{path: {injected}, weight: {episodes(injected)}}}]"]
    trained = summary.setdefault("train", {})
    for arm in args.arms:
        data_args = [] if arm == "clean" else mixture
        todo = {s: (root / arm / f"seed{s}",
                    train_command(args.suite, clean, root / arm / f"seed{s}", s,
                                  [*data_args, *ARM_OVERRIDES[arm], *args.overrides]))
                for s in args.seeds if f"{arm}/seed{s}" not in trained}
        for s, r in train(todo, args.train_jobs):
            trained[f"{arm}/seed{s}"] = r
            save()

    scores = summary.setdefault("validate", {})
    for arm in args.arms:
        for s in args.seeds:
            key = f"{arm}/seed{s}"
            if key not in scores:
                out = root / "eval" / f"{arm}_seed{s}"
                scores[key] = evaluate(args.suite, args.tasks, trained[key]["checkpoint"], out,
                                       args.execution, args.val_trials, VALIDATION_FIRST_TRIAL, "sampled",
                                       args.workers)
                scores[key] |= episode_quality(out, args.suite)
                save()
    table = summary["table"] = {}
    for arm in args.arms:
        runs = [scores[f"{arm}/seed{s}"] for s in args.seeds]
        table[arm] = {"episodes": episodes(clean) + (0 if arm == "clean" else episodes(injected)),
                      **arm_row(runs)}
    save()
    print_arm_table(table, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
