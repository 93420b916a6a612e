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

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from state_policy_suite import (  # noqa: E402
    arm_row,
    dataset_episodes,
    loop_parser,
    open_summary,
    print_arm_table,
    train_arm,
    validate_arms,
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


def main(argv: list[str] | None = None) -> int:
    p = loop_parser(__doc__, "runs/advantage_loop")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task")
    p.add_argument("--injected", type=int, default=5, help="demonstrations with a failure per task and kind")
    p.add_argument("--kinds", nargs="+", default=list(DEMO_FAILURES), choices=DEMO_FAILURES)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    args = p.parse_intermixed_args(argv)
    root, summary, save = open_summary(args)

    clean, injected = root / "clean", root / "injected"
    collected = summary.setdefault("collect", {})
    parts = {"clean": (clean, CLEAN_SEED, args.demos, ("none",)),
             "injected": (injected, INJECTED_SEED, args.injected, tuple(args.kinds))}
    for name, (out, first, n, kinds) in parts.items():
        if name not in collected:
            collected[name] = gather(out, args.suite, args.tasks, first, n, kinds, args.workers,
                                     args.max_steps)
            save()

    n_clean, n_injected = dataset_episodes(clean), dataset_episodes(injected)
    mixture = ["data.path=", f"data.mix=[{{path: {clean}, weight: {n_clean}}}, "
                             f"{{path: {injected}, weight: {n_injected}}}]"]
    trained = summary.setdefault("train", {})
    for arm in args.arms:
        train_arm(trained, save, args, root, arm, clean,
                  {s: [*([] if arm == "clean" else mixture), *ARM_OVERRIDES[arm]] for s in args.seeds})
    scores = summary.setdefault("validate", {})
    validate_arms(scores, save, args, root, trained)
    table = summary["table"] = {}
    for arm in args.arms:
        runs = [scores[f"{arm}/seed{s}"] for s in args.seeds]
        table[arm] = {"episodes": n_clean + (0 if arm == "clean" else n_injected), **arm_row(runs)}
    save()
    print_arm_table(table, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
