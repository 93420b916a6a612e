"""``wam-eval``: evaluate a policy on LIBERO, print reports.

Subcommands (``wam-eval --policy ...`` without one means ``run``)::

    wam-eval --policy oracle --suites libero_spatial --trials 10 --workers 2 --out runs/eval/oracle
    wam-eval report runs/eval/oracle            # Tables 1-3 + PNG bar charts

More subcommands plug in through :data:`COMMANDS`: ``name -> "module:setup"``, where
``setup(subparser)`` adds its arguments and sets ``func=handler(args) -> int`` with
``subparser.set_defaults``; every setup module is imported when the parser is built, so keep heavy
imports inside the handlers.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from wam.core.resolve import resolve

#: subcommand -> "module:setup"; other areas add theirs here (e.g. ``watch``, ``curve``).
COMMANDS: dict[str, str] = {
    "run": "eval.cli:setup_run",
    "report": "eval.cli:setup_report",
    "watch": "eval.watch:setup",
    "curve": "eval.curve:setup",
    "study": "eval.studies:setup",
    "router-labels": "eval.router_labels:setup",
}
_HELP = {
    "run": "evaluate a policy (the default subcommand)",
    "report": "print Tables 1-3 of a run folder and write bar charts",
    "watch": "evaluate each checkpoint of a training run as soon as it is saved",
    "curve": "plot success rate and progress against training step",
    "study": "run a LIBERO-LQ / staleness study as a resumable sweep of runs, then plot it",
    "router-labels": "label RETAIN / RELEASE per boundary by forked rollouts (the continuation router)",
}


def setup_run(p: argparse.ArgumentParser) -> None:
    from eval.libero_env import DEFAULT_SEED
    from eval.progress import APPROACH_DIST, PLACE_DIST
    from eval.suites import MAIN_SUITES
    from wam.core.execution import execution_help

    p.add_argument(
        "--policy",
        required=True,
        help="checkpoint folder, module:factory, oracle, zero or ws://HOST:PORT; a checkpoint or factory "
        "takes options after '?' (CKPT?feedback=still&seed=3)",
    )
    p.add_argument("--suites", nargs="+", default=list(MAIN_SUITES), help="default: the four main suites")
    p.add_argument(
        "--tasks", nargs="+", type=int, default=None, help="task ids in every suite (default: all)"
    )
    p.add_argument("--trials", type=int, default=10, help="trials per task; trial i uses init state i")
    p.add_argument("--first-trial", type=int, default=0, help="first trial (trials first..first+N-1)")
    p.add_argument(
        "--init",
        choices=("fixed", "sampled"),
        default="fixed",
        help="fixed: LIBERO's init state of each trial (the test states); sampled: a scene drawn by the "
        "task's own samplers for the trial's seed (a validation split: take trials no demonstration used)",
    )
    p.add_argument(
        "--allow-training-scenes",
        action="store_true",
        help="evaluate on scenes the policy's own training data started from (refused otherwise)",
    )
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--workers", type=int, default=1, help="episode worker processes")
    p.add_argument("--out", default="runs/eval", help="run folder (metrics.json, videos/); a rerun resumes")
    p.add_argument("--video", action="store_true", help="write one MP4 per episode under OUT/videos/")
    p.add_argument(
        "--execution",
        default=None,
        help="execution policy NAME[:key=value,...] (default: the checkpoint recipe's execution, else sync; "
        "sync:N = sync:execute=N); the registered ones and their keys are listed below",
    )
    lat = p.add_mutually_exclusive_group()
    lat.add_argument("--delay", type=int, default=None, help="inference delay d, control steps (50 ms)")
    lat.add_argument(
        "--latency-ms", type=float, default=None, help="inference latency L in ms: d = ceil(L / 50 ms)"
    )
    lat.add_argument(
        "--latency",
        choices=["measured"],
        default=None,
        help="measured: time each real query and convert it to control steps per call",
    )
    p.add_argument(
        "--staleness",
        type=int,
        default=0,
        help="S: the policy gets the images / environment state of S steps earlier (state current)",
    )
    p.add_argument(
        "--success-hold",
        type=int,
        default=1,
        metavar="N",
        help="an episode succeeds once the goal holds for N consecutive steps (the staleness paper: 10; "
        "default 1: LIBERO's own check)",
    )
    p.add_argument(
        "--save-trajectories",
        action="store_true",
        help="write OUT/trajectories/<suite>/taskNN_trialNN.npz per episode",
    )
    p.add_argument(
        "--approach-dist", type=float, default=APPROACH_DIST, help="d_app of the progress metric (m)"
    )
    p.add_argument("--place-dist", type=float, default=PLACE_DIST, help="d_tgt of the progress metric (m)")
    p.add_argument("--image-size", nargs=2, type=int, default=None, metavar=("H", "W"), help="per camera")
    p.add_argument("--max-steps", type=int, default=None, help="override the suites' step caps (smoke tests)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_backend_args(p)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = f"execution policies (--execution NAME[:key=value,...]; auto: from H, d):\n{execution_help()}"
    p.set_defaults(func=run_command)


def add_backend_args(p: argparse.ArgumentParser) -> None:
    """``--backend`` / ``--address`` / ``--worker-gpus`` (shared by ``run`` and ``watch``)."""
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="episode workers: local processes or Ray actors (pip install 'wam[ray]')",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (auto, HOST:PORT); default: a private local instance",
    )
    p.add_argument("--worker-gpus", type=float, default=0.0, help="GPUs per Ray worker (e.g. 0.25)")


def run_command(args: argparse.Namespace) -> int:
    from eval.report import format_tables
    from eval.runner import EvalConfig, evaluate

    cfg = EvalConfig(
        policy=args.policy,
        suites=tuple(args.suites),
        tasks=tuple(args.tasks) if args.tasks is not None else None,
        trials=args.trials,
        first_trial=args.first_trial,
        init=args.init,
        allow_training_scenes=args.allow_training_scenes,
        seed=args.seed,
        workers=args.workers,
        out=args.out,
        video=args.video,
        execution=args.execution,
        approach_dist=args.approach_dist,
        place_dist=args.place_dist,
        image_size=tuple(args.image_size) if args.image_size else None,
        max_steps=args.max_steps,
        latency=args.latency or "fixed",
        delay=args.delay,
        latency_ms=args.latency_ms,
        staleness=args.staleness,
        success_hold=args.success_hold,
        save_trajectories=args.save_trajectories,
        backend=args.backend,
        address=args.address,
        worker_gpus=args.worker_gpus,
    )
    doc = evaluate(cfg, show_progress=not args.quiet)
    print(format_tables(doc))
    if doc.get("timing"):
        from eval.serving.timing import format_summary

        print(format_summary(doc["timing"]))
    if doc["n_errors"]:
        print(
            f"{doc['n_errors']} episode(s) ended in an error; see 'error' in {args.out}/metrics.json",
            file=sys.stderr,
        )
        return 3
    return 0


def setup_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="run folders (or metrics.json files); several = one row each")
    p.add_argument("--names", nargs="+", default=None, help="row names (default: folder names)")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG bar charts")
    p.add_argument("--per-task", action="store_true", help="also print the per-task table")
    p.set_defaults(func=report_command)


def report_command(args: argparse.Namespace) -> int:
    from eval.report import format_tables, load_runs, write_plots

    runs = load_runs(args.runs, args.names)
    print(format_tables(runs, per_task=args.per_task))
    if not args.no_plots:
        for path in write_plots(runs, out_dir=args.runs[0] if len(args.runs) == 1 else None):
            print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wam-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(COMMANDS) + "}")
    for name, target in COMMANDS.items():
        setup = resolve(target, f"wam-eval subcommand {name!r}")
        setup(sub.add_parser(name, help=_HELP.get(name)))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in COMMANDS and argv[0] not in ("-h", "--help"):
        argv.insert(0, "run")  # `wam-eval --policy ...` is `wam-eval run --policy ...`
    args = build_parser().parse_args(argv)
    if not getattr(args, "func", None):
        build_parser().print_help()
        return 2
    from eval.pool import WorkerError

    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"wam-eval: error: {e}", file=sys.stderr)
        return 2
    except WorkerError as e:
        print(f"wam-eval: a worker failed: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
