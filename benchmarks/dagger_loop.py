"""One DAgger loop at small scale ([Chi0] Section III-D; [DAgger]): train on demonstrations, gather
recoveries, retrain on the mixture, and measure what the recoveries buy against the same number of extra
clean demonstrations. The privileged-state flow policy, one suite (or some of its tasks).

Data, all on sampled scenes (never LIBERO's fixed init states, the test set):

- ``demos``: ``--demos`` clean oracle demonstrations per task (scene seeds ``1000..``);
- ``heuristic``: ``--recoveries`` heuristic-DAgger recoveries per task (``wam-data dagger``: designed failure
  states, the failure types in turn; seeds ``3000..``), shared by every seed;
- ``standard``: per seed, ``--recoveries`` episodes per task driven by that seed's base policy while the
  oracle labels every visited state (``wam-data collect --executor``; seeds ``3000..``; failures kept);
- ``clean``: as many extra clean demonstrations per task as ``heuristic`` holds (seeds after ``demos``');
- ``recovery_split``: ``--held-recoveries`` heuristic recoveries per task (seeds ``4000..``), held out: named
  as every retrained recipe's ``data.recovery_split`` (``wam-merge``'s default validation set).

Arms, each trained per ``--seeds`` with the suite's recipe (plus any overrides) and validated on sampled
scenes (``--val-trials`` per task from 5000): ``base`` (demos), ``clean`` (demos + clean), ``heuristic``
(demos + heuristic), ``standard`` (demos + standard); the mixtures weight each part by its episode count (the
same as one dataset holding both). Every stage is resumable; ``ROOT/<suite>/<tag>/summary.json`` after each
piece.

    python benchmarks/dagger_loop.py libero_spatial --tasks 0 4 --demos 10 --recoveries 5 --seeds 0 1 2
"""

from __future__ import annotations

import math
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

from data.features import FAILURE_TYPES  # noqa: E402

DEMO_SEED, RECOVERY_SEED, HELD_SEED = 1000, 3000, 4000
ARMS = ("base", "clean", "heuristic", "standard")


def gather(out: Path, suite: str, tasks, first: int, n: int, workers: int, **kwargs) -> dict:
    """``n`` oracle-labelled episodes per task on sampled scenes from seed ``first`` into ``out``; with
    ``failures``, heuristic-DAgger recoveries, the failure types in turn."""
    from data.collect import collect, expand_items
    from data.dagger import DaggerCollector
    from eval.suites import n_tasks

    failures = kwargs.pop("failures", None) or ("none",)
    items = []
    for t in tasks if tasks is not None else range(n_tasks(suite)):
        trials = range(first, first + math.ceil(n / len(failures)))
        items += expand_items([suite], [t], trials, failures=failures, init="sampled")[:n]
    if failures != ("none",):
        kwargs["collector"] = DaggerCollector
    return collect(items, out, workers=workers, cameras=(), progress=False, **kwargs)


def main(argv: list[str] | None = None) -> int:
    p = loop_parser(__doc__, "runs/dagger_loop")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task")
    p.add_argument("--recoveries", type=int, default=5, help="recovery episodes per task and kind")
    p.add_argument("--held-recoveries", type=int, default=3, help="held-out recoveries per task (the split)")
    p.add_argument("--failures", nargs="+", default=list(FAILURE_TYPES[1:]), choices=FAILURE_TYPES[1:])
    p.add_argument("--executor-execute", type=int, default=4, help="the learner re-plans every N steps")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    args = p.parse_intermixed_args(argv)
    root, summary, save = open_summary(args)

    cap = {"max_steps": args.max_steps}
    data = {"demos": root / "demos", "heuristic": root / "heuristic", "clean": root / "clean",
            "recovery_split": root / "recovery_split"}
    recover = {"failures": args.failures, "only_success": True}
    plan = {  # name -> first seed, episodes per task, collection options
        "demos": (DEMO_SEED, args.demos, {"only_success": True}),
        "heuristic": (RECOVERY_SEED, args.recoveries, recover),
        "recovery_split": (HELD_SEED, args.held_recoveries, recover),
    }
    collected = summary.setdefault("collect", {})
    for name, (first, n, opts) in plan.items():
        if name not in collected:
            collected[name] = gather(data[name], args.suite, args.tasks, first, n, args.workers,
                                     **cap, **opts)
            save()
    if "clean" in args.arms and "clean" not in collected:  # as many clean episodes as the recoveries hold
        n_tasks = len(args.tasks) if args.tasks else None
        per_task = math.ceil(dataset_episodes(data["heuristic"]) / n_tasks) if n_tasks else args.recoveries
        collected["clean"] = gather(data["clean"], args.suite, args.tasks, DEMO_SEED + args.demos, per_task,
                                    args.workers, only_success=True, **cap)
        save()

    def mix(*parts: Path) -> list[str]:
        spec = ", ".join(f"{{path: {q}, weight: {dataset_episodes(q)}}}" for q in parts)
        return ["data.path=", f"data.mix=[{spec}]", f"data.recovery_split={data['recovery_split']}"]

    trained = summary.setdefault("train", {})
    demos = data["demos"]
    train_arm(trained, save, args, root, "base", demos, {s: [] for s in args.seeds})
    for arm in ("clean", "heuristic"):
        if arm in args.arms:
            train_arm(trained, save, args, root, arm, demos, {s: mix(demos, data[arm]) for s in args.seeds})
    if "standard" in args.arms:
        for s in args.seeds:
            key, out = f"standard/seed{s}", root / f"standard_data_seed{s}"
            if key not in collected:  # driven by this seed's base policy; failed rollouts are states too
                learner = trained[f"base/seed{s}"]["checkpoint"]
                collected[key] = gather(out, args.suite, args.tasks, RECOVERY_SEED, args.recoveries,
                                        args.workers, executor=learner,
                                        executor_execute=args.executor_execute, **cap)
                save()
        train_arm(trained, save, args, root, "standard", demos,
                  {s: mix(demos, root / f"standard_data_seed{s}") for s in args.seeds})

    scores = summary.setdefault("validate", {})
    validate_arms(scores, save, args, root, trained)
    extra = {"base": None, "clean": data["clean"], "heuristic": data["heuristic"]}
    table = summary["table"] = {}
    for arm in args.arms:
        runs = [scores[f"{arm}/seed{s}"] for s in args.seeds]
        parts = [extra[arm]] if arm != "standard" else [root / f"standard_data_seed{args.seeds[0]}"]
        n_train = dataset_episodes(demos) + sum(dataset_episodes(q) for q in parts if q is not None)
        table[arm] = {"episodes": n_train, **arm_row(runs)}
    save()
    print_arm_table(table, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
