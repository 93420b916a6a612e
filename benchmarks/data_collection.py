"""Collection throughput: oracle episodes per hour with 1 and 2 simulator workers (both cameras).

    .venv/bin/python benchmarks/data_collection.py [--episodes 4] [--image-size 256 256]

Each configuration records ``--episodes`` libero_spatial task-0 episodes (init states 0..N-1) into a
fresh temp dataset with :func:`data.collect.collect` (env build, rendering, oracle, encoding and
writing included) and reports episodes/hour and mean steps per episode.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from data.collect import collect, expand_items
from data.reader import LeRobotDataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--image-size", type=int, nargs=2, default=[256, 256])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    out = {"episodes": args.episodes, "image_size": args.image_size}
    for w in args.workers:
        root = Path(tempfile.mkdtemp(prefix="wam_collect_bench_")) / "ds"
        items = expand_items(["libero_spatial"], [0], range(args.episodes))
        t0 = time.perf_counter()
        summary = collect(items, root, workers=w, image_size=tuple(args.image_size), progress=False)
        dt = time.perf_counter() - t0
        ds = LeRobotDataset(root)
        out[f"workers_{w}"] = {
            "seconds": round(dt, 1),
            "episodes_per_hour": round(3600 * summary["written"] / dt, 1),
            "mean_steps": round(ds.num_frames / max(len(ds), 1), 1),
            "success": sum(bool(ds.row(e)["success"]) for e in ds.episode_ids),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
