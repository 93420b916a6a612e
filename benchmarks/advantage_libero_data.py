"""Build the stage-annotated LIBERO datasets with injected failures (:mod:`data.failure_rollouts`) that the
Stage Advantage measurements run on (``benchmarks/advantage_compare.py --data OUT``).

Usage (about 15 minutes on 2 shared cores)::

    nice -n 10 .venv/bin/python benchmarks/advantage_libero_data.py --out runs/advantage/libero_spatial_0
"""

from __future__ import annotations

import argparse
from pathlib import Path

from data.failure_rollouts import build


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--train-nominal", type=int, default=8)
    p.add_argument("--train-recovery", type=int, default=4)
    p.add_argument("--eval-nominal", type=int, default=2)
    p.add_argument("--eval-failure", type=int, default=4)
    p.add_argument("--size", type=int, default=64, help="camera height = width, pixels")
    p.add_argument("--drop-after", type=int, default=6, help="max steps holding the object before the drop")
    p.add_argument("--fail-steps", type=int, default=15, help="steps with the gripper forced open")
    a = p.parse_args()
    if (a.out / "build.json").is_file():
        print(f"{a.out} already built ({a.out / 'build.json'})")
        return
    build(
        a.out,
        a.suite,
        a.task,
        a.train_nominal,
        a.train_recovery,
        a.eval_nominal,
        a.eval_failure,
        a.size,
        a.drop_after,
        a.fail_steps,
    )


if __name__ == "__main__":
    main()
