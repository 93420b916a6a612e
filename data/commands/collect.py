"""``wam-data collect``: record policy rollouts (the scripted oracle by default) in LIBERO."""

from __future__ import annotations

import argparse
import json


def add_common(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``collect`` and ``dagger``."""
    p.add_argument("--suites", nargs="+", default=["libero_spatial"], help="LIBERO suites")
    p.add_argument("--tasks", type=int, nargs="+", default=None, help="task ids (default: all)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task (init states 0..N-1)")
    p.add_argument("--first-trial", type=int, default=0, help="first trial (init state / scene seed)")
    p.add_argument(
        "--init",
        choices=("fixed", "sampled"),
        default="fixed",
        help="fixed: LIBERO's init state of each trial (the ones evaluation uses); sampled: a scene drawn "
        "by the task's own samplers for the trial's seed (demonstrations away from every evaluation state)",
    )
    p.add_argument(
        "--cameras",
        nargs="+",
        default=["agentview", "wrist"],
        help="views to render and record; 'none' records no video and runs at simulator speed",
    )
    p.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    p.add_argument("--workers", type=int, default=1, help="simulator worker processes")
    p.add_argument("--image-size", type=int, nargs=2, default=[256, 256], metavar=("H", "W"))
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--max-steps", type=int, default=None, help="override the suite's step cap")
    p.add_argument("--only-success", action="store_true", help="drop episodes that did not succeed")


def cameras_arg(values: list[str]) -> tuple[str, ...]:
    """``--cameras`` values -> camera names (``none`` alone = no camera)."""
    if [v.lower() for v in values] == ["none"]:
        return ()
    if any(v.lower() == "none" for v in values):
        raise SystemExit(f"wam-data: --cameras {' '.join(values)}: 'none' cannot be combined with cameras")
    return tuple(values)


def register(sub: argparse._SubParsersAction) -> None:
    from data.failure_demos import DEMO_FAILURES

    p = sub.add_parser("collect", help="roll a policy in LIBERO and write a LeRobot v3 dataset")
    p.add_argument("--policy", default="oracle", help="oracle | zero | checkpoint folder | module:factory")
    p.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        help="noise injection: sigma added to the executed position commands (half on rotations), "
        "the recorded action stays the policy's (DART); 0 = none",
    )
    p.add_argument(
        "--executor",
        default="",
        help="standard DAgger: this learner (a checkpoint) drives the episodes, --policy (the oracle) labels "
        "the states it visits",
    )
    p.add_argument("--executor-execute", type=int, default=1, help="the learner re-plans every N steps")
    p.add_argument(
        "--dagger-beta", type=float, default=0.0, help="probability the labeller's own action runs a step"
    )
    p.add_argument(
        "--inject",
        nargs="+",
        default=None,
        choices=("none", *DEMO_FAILURES),
        help="demonstrations with a failure in them (data.failure_demos): every trial once per kind given, "
        "the executed failure recorded, with the advantage indicator (0 on the injected steps); 'none' "
        "records the oracle's episode with the same columns",
    )
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from data.collect import Collector, collect, expand_items
    from data.failure_demos import FailureDemoCollector

    trials = range(args.first_trial, args.first_trial + args.episodes)
    items = expand_items(args.suites, args.tasks, trials, failures=args.inject or ("none",), init=args.init)
    summary = collect(
        items,
        args.out,
        collector=FailureDemoCollector if args.inject else Collector,
        workers=args.workers,
        policy=args.policy,
        image_size=tuple(args.image_size),
        seed=args.seed,
        only_success=args.only_success,
        max_steps=args.max_steps,
        cameras=cameras_arg(args.cameras),
        action_noise=args.action_noise,
        executor=args.executor,
        executor_execute=args.executor_execute,
        dagger_beta=args.dagger_beta,
    )
    print(json.dumps(summary, indent=2))
    return 0
