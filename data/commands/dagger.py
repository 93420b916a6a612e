"""``wam-data dagger``: heuristic DAgger ([Chi0]), oracle corrections from designed failure states."""

from __future__ import annotations

import argparse
import json

from data.commands.collect import add_common
from data.features import FAILURE_TYPES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dagger", help="start LIBERO episodes in failure states and record the oracle's recovery"
    )
    p.add_argument(
        "--failures",
        nargs="+",
        default=list(FAILURE_TYPES[1:]),
        choices=FAILURE_TYPES[1:],
        help="failure types to inject",
    )
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from data.collect import collect, expand_items
    from data.commands.collect import cameras_arg
    from data.dagger import DaggerCollector

    trials = range(args.first_trial, args.first_trial + args.episodes)
    items = expand_items(args.suites, args.tasks, trials, failures=args.failures, init=args.init)
    summary = collect(
        items,
        args.out,
        workers=args.workers,
        policy="oracle",
        image_size=tuple(args.image_size),
        seed=args.seed,
        only_success=args.only_success,
        collector=DaggerCollector,
        max_steps=args.max_steps,
        cameras=cameras_arg(args.cameras),
    )
    print(json.dumps(summary, indent=2))
    return 0
