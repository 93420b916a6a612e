"""Partial frame skipping of oracle demonstrations: length after time scaling and open-loop replay.

    .venv/bin/python benchmarks/data_timescale.py [--suite libero_spatial] [--task 0] [--trials 0 1 2 3]
        [--speeds 1.0 0.5]

For every oracle speed (1 = the controller's bound; 0.5 = a demonstrator half as fast, see
:class:`eval.oracle.Controller`) and trial: record the oracle's demonstration (no rendering), plan
partial groups at K = 2 and 3 from the recorded finger positions and eef heights
(:func:`data.timescale.plan_groups`), compose the actions and replay them open loop from the same
init state; the same for uniform K = 3 (every third step, clipped commands carried forward). Prints
one JSON line per (speed, trial).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from data.timescale import compose_actions, plan_groups
from eval.episode import run_episode
from eval.libero_env import LiberoEnv
from eval.oracle import OraclePolicy
from wam.core.execution import Sync


def demo(env: LiberoEnv, trial: int, speed: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """The oracle's executed ``(L, 7)`` actions, ``(L, 8)`` states and success on ``trial``."""
    actions, states = [], []
    res = run_episode(env, OraclePolicy(speed), Sync(), trial,
                      on_step=lambda r: (actions.append(r.action), states.append(r.obs.state)))
    return np.stack(actions), np.stack(states), bool(res.success)


def replay(env: LiberoEnv, trial: int, actions: np.ndarray) -> bool:
    """Whether ``actions`` executed open loop from init state ``trial`` reach the goal."""
    env.reset(trial)
    return any(env.step(a)[1] for a in actions)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.0, 0.5])
    args = ap.parse_args()
    env = LiberoEnv(args.suite, args.task, cameras=())
    try:
        for speed, trial in ((s, t) for s in args.speeds for t in args.trials):
            actions, states, success = demo(env, trial, speed)
            row = {"speed": speed, "trial": trial, "success": success, "steps": len(actions),
                   "raw_replay": replay(env, trial, actions)}
            for k in (2, 3):
                groups = plan_groups(actions, k, partial=True, fingers=states[:, 6:8], eef_z=states[:, 2])
                scaled, rep = compose_actions(actions, k, groups=groups)
                row[f"partial_k{k}"] = {"steps": len(scaled), "clipped": rep.clipped_steps,
                                        "replay": replay(env, trial, scaled)}
            uniform, rep = compose_actions(actions, 3)
            row["uniform_k3"] = {"steps": len(uniform), "clipped": rep.clipped_steps,
                                 "replay": replay(env, trial, uniform)}
            print(json.dumps(row), flush=True)
    finally:
        env.close()


if __name__ == "__main__":
    main()
