"""Heuristic DAgger across tasks: how often each failure state is reached and the oracle recovers.

    .venv/bin/python benchmarks/data_dagger.py [--tasks libero_spatial:0 libero_object:0 ...] [--trials 0 1]

For every (suite:task, trial, failure type) one :class:`data.dagger.DaggerCollector` episode without
rendering: the injector's attempts until its state checks pass (or ``FailureStateError``), then the
oracle's correction to the end (success, episode progress, steps, wall seconds). Prints one JSON line
per episode and a summary per failure type.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

from data.collect import CollectItem
from data.dagger import DaggerCollector
from data.features import FAILURE_TYPES

DEFAULT_TASKS = ["libero_spatial:0", "libero_spatial:3", "libero_spatial:7", "libero_object:0",
                 "libero_object:5", "libero_goal:1"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS, help="suite:task_id")
    ap.add_argument("--trials", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--failures", nargs="+", default=[f for f in FAILURE_TYPES if f != "none"])
    args = ap.parse_args()
    col = DaggerCollector(cameras=())
    summary: dict[str, list] = defaultdict(list)
    try:
        for spec in args.tasks:
            suite, task = spec.split(":")
            for trial in args.trials:
                for failure in args.failures:
                    t0 = time.perf_counter()
                    ep = col(CollectItem(suite, int(task), trial, failure))
                    row = {"suite": suite, "task": int(task), "trial": trial, "failure": failure,
                           "seconds": round(time.perf_counter() - t0, 1)}
                    if isinstance(ep, str):
                        row["error"] = ep[-300:]
                    else:
                        row.update(attempt=ep.meta["failure_state"]["attempt"], success=ep.meta["success"],
                                   progress=ep.meta["episode_progress"], steps=len(ep.columns["action"]))
                    summary[failure].append(row)
                    print(json.dumps(row), flush=True)
    finally:
        col.close()
    for failure, rows in summary.items():
        reached = [r for r in rows if "error" not in r]
        print(json.dumps({"failure": failure, "episodes": len(rows), "state_reached": len(reached),
                          "first_attempt": sum(r["attempt"] == 0 for r in reached),
                          "recovered": sum(bool(r["success"]) for r in reached)}))


if __name__ == "__main__":
    main()
