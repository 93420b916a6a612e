"""``wam-data info`` and ``wam-data validate``: summarise and check a dataset."""

from __future__ import annotations

import argparse
import json
import sys

from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a LeRobot v3 dataset")
    p.add_argument("root")
    p.set_defaults(func=run_info)
    p = sub.add_parser("validate", help="check a dataset; with --decode also decode every frame")
    p.add_argument("root")
    p.add_argument("--decode", action="store_true", help="decode every frame of every video")
    p.add_argument("--skip-bad", action="store_true", help="list bad episodes instead of stopping")
    p.add_argument("--report", help="write the list of bad episodes to this JSON file")
    p.set_defaults(func=run_validate)


def run_info(args: argparse.Namespace) -> int:
    ds = LeRobotDataset(args.root, None, check_videos=False)
    out = {
        "root": str(ds.root),
        "fps": ds.fps,
        "episodes": len(ds),
        "frames": ds.num_frames,
        "tasks": len(ds.tasks),
        "features": {k: [f.dtype, list(f.shape)] for k, f in ds.schema.features.items()},
    }
    print(json.dumps(out, indent=2))
    return 0


def run_validate(args: argparse.Namespace) -> int:
    try:
        ds = LeRobotDataset(args.root, None, skip_bad=args.skip_bad)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.decode:  # every packet of every video file, once (data.decode_check)
        from data.decode_check import default_cache, find_undecodable

        undecodable = find_undecodable(ds, default_cache())
        if undecodable and not args.skip_bad:
            b = undecodable[0]
            print(f"error: episode {b.episode}: {b.reason} ({b.path})", file=sys.stderr)
            return 1
        ds.bad.extend(undecodable)
    if args.report:
        ds.write_bad_report(args.report)
    for b in ds.bad:
        print(f"bad episode {b.episode}: {b.reason} ({b.path})")
    print(
        f"{len(ds.episode_ids) - len({b.episode for b in ds.bad} & set(ds.episode_ids))} good episodes, "
        f"{len({b.episode for b in ds.bad})} bad"
    )
    return 0
