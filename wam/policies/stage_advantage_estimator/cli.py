"""``wam-advantage``: the stage-advantage tools that run on a dataset.

    wam-advantage label --checkpoint RUN/checkpoint-STEP --data DATASET [--epsilon E | --percentile P]

``label`` writes per-frame stage advantage ``A`` and its indicator ``I`` into a LeRobot dataset (in place,
or into a copy with ``--out``); the work is in :mod:`~.label`, which says where the labels go
and how an interrupted run recovers. Exit status 1 on bad input (the message names the episode or file),
2 on bad arguments. The estimator itself is trained with ``wam-train recipes/tiny/advantage.yaml``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wam-advantage", description=__doc__.split("\n\n")[0])
    actions = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    lab = actions.add_parser(
        "label", help="write per-frame advantage A and indicator I = 1[A > eps] (or per-stage percentile)"
    )
    lab.add_argument(
        "--checkpoint", required=True, help="estimator checkpoint folder (wam-train, task advantage)"
    )
    lab.add_argument(
        "--data", required=True, help="LeRobot dataset with stage annotations (labelled in place)"
    )
    rule = lab.add_mutually_exclusive_group()
    rule.add_argument("--epsilon", type=float, help="I = 1[A > EPSILON] (default 0)")
    rule.add_argument(
        "--percentile", type=float, help="I = 1[A >= the P-th percentile of A at the frame's stage]"
    )
    lab.add_argument("--delta", type=int, default=24, help="frames between s and s' (default 24, one chunk)")
    lab.add_argument("--out", help="write a labelled copy here instead of labelling --data in place")
    lab.add_argument("--overwrite", action="store_true", help="replace existing advantage columns")
    lab.add_argument("--stage-counts", help="K_j per goal conjunct, e.g. 4,4 (default: from the dataset)")
    lab.add_argument(
        "--stage-key",
        default=None,
        help="per-frame stage column: stage_index (instantaneous) or stage_max (latched); "
        "default: what the estimator was trained on (its config.json)",
    )
    lab.add_argument(
        "--min-stage-frames",
        type=int,
        default=None,
        help="merge stage runs shorter than this many frames into the one before (flicker); "
        "default: the estimator's training value",
    )
    lab.add_argument("--batch-size", type=int, default=256)
    lab.set_defaults(func=run_label)
    return p


def run_label(args: argparse.Namespace) -> int:
    from data.lerobot_layout import DatasetError
    from wam.policies.stage_advantage_estimator.label import label_dataset, summary

    try:
        counts = tuple(int(k) for k in args.stage_counts.split(",")) if args.stage_counts else None
    except ValueError:
        print(f"error: --stage-counts {args.stage_counts!r}: expected integers like 4,4", file=sys.stderr)
        return 2
    try:
        report = label_dataset(
            args.data,
            args.checkpoint,
            epsilon=args.epsilon,
            percentile=args.percentile,
            delta=args.delta,
            stage_counts=counts,
            out=args.out,
            overwrite=args.overwrite,
            batch_size=args.batch_size,
            stage_key=args.stage_key,
            min_stage_frames=args.min_stage_frames,
        )
    except (DatasetError, ValueError, KeyError, FileNotFoundError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(summary(report))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
