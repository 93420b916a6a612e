"""``wam-data augment``: write a mirrored and/or time-scaled copy of a dataset."""

from __future__ import annotations

import argparse
import sys

from data.augment import augment_dataset
from data.lerobot_layout import DatasetError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "augment", help="mirror (left-right) and/or time-scale (keep every k-th frame) a dataset"
    )
    p.add_argument("--in", dest="src", required=True, help="source dataset folder")
    p.add_argument("--out", required=True, help="new dataset folder (resumed if it exists)")
    p.add_argument("--mirror", action="store_true", help="flip views, mirror state/action laterally")
    p.add_argument("--time-scale", type=int, default=1, metavar="K", help="keep every K-th frame")
    p.add_argument(
        "--uniform",
        action="store_true",
        help="time scaling: every K-th frame with clipping + carry (default: partial frame skipping "
        "where the composed command stays in bounds and the gripper is at rest)",
    )
    p.add_argument("--skip-bad", action="store_true", help="skip unreadable episodes (listed in the report)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        rep = augment_dataset(
            args.src,
            args.out,
            mirror=args.mirror,
            time_scale=args.time_scale,
            uniform=args.uniform,
            skip_bad=args.skip_bad,
        )
    except (DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(
        f"wrote {len(rep['episodes'])} episodes to {args.out}; skipped {len(rep['skipped'])}; "
        f"clipped composed steps {rep['clipped_steps']}"
    )
    for b in rep["skipped"]:
        print(f"  skipped episode {b['episode']}: {b['reason']} ({b['path']})")
    return 0
