"""Runner + tracker overhead against a bare ``env.step`` loop, tracker cost, episodes per hour.

Measured in one process, alternating, medians over repeats, in CPU seconds (run with nothing else of
yours going)::

    nice -n 10 .venv/bin/python benchmarks/eval_overhead.py --out benchmarks/eval_overhead.json

1. ``bare``: LIBERO's own loop on ``ControlEnv`` / ``OffScreenRenderEnv`` (seed, reset, init state,
   10 settle steps, then ``--steps`` steps of a fixed action sequence);
   ``bare_lean``: the same loop on a :class:`LiberoEnv`'s env (its unused observables disabled);
   ``runner``: :func:`eval.episode.run_episode` replaying the same actions through ``Sync`` with the
   ``ProgressTracker`` updated every step. Overheads are per-step time ratios, rendering off and on
   (two 128 x 128 cameras).
2. Tracker cost: microseconds per ``ProgressTracker.update()`` on several tasks.
3. Episodes per hour: ``evaluate()`` with the oracle on libero_spatial tasks 0-1 x 5 trials, 1 and 2
   workers (env builds included).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

from eval.episode import run_episode
from eval.libero_env import SETTLE_ACTION, SETTLE_STEPS, LiberoEnv, episode_seed
from eval.progress import ProgressTracker
from eval.suites import init_states, task_spec
from wam.core.execution import Sync
from wam.core.fileio import write_json_atomic

#: Per-step costs are CPU time of this process (``time.process_time``): on a shared machine wall time
#: mostly measures the other jobs. Rendering (EGL on llvmpipe) runs in this process's threads, so it counts.
CLOCK = time.process_time


def action_sequence(n: int) -> np.ndarray:
    t = np.arange(n)[:, None]
    a = np.zeros((n, 7), dtype=np.float32)
    a[:, :3] = 0.5 * np.sin(2 * np.pi * t / np.array([60.0, 45.0, 80.0]))
    a[:, 6] = np.where(t[:, 0] < n // 2, -1.0, 1.0)
    return a


class Replay:
    """Replays a fixed action sequence, one action per query (the worst case for the runner)."""

    def __init__(self, actions: np.ndarray, cameras: tuple[str, ...]):
        self.actions, self.cameras = actions, cameras

    def reset(self, task: str) -> None:
        pass

    def infer(self, obs) -> np.ndarray:
        return self.actions[obs.step][None]


def bare_steps(control_env, suite: str, task_id: int, actions: np.ndarray) -> float:
    """Seconds per step of LIBERO's plain loop (reset protocol excluded from the timing)."""
    control_env.seed(episode_seed(7, 0))
    control_env.reset()
    control_env.set_init_state(init_states(suite, task_id)[0])
    for _ in range(SETTLE_STEPS):
        control_env.step(SETTLE_ACTION)
    t0 = CLOCK()
    for a in actions:
        control_env.step(a)
    return (CLOCK() - t0) / len(actions)


def runner_steps(env: LiberoEnv, actions: np.ndarray, cameras: tuple[str, ...]) -> float:
    """Seconds per step of run_episode (its reset + settle timed separately and subtracted)."""
    tracker = ProgressTracker(env)
    t0 = CLOCK()
    env.reset(0)
    reset_s = CLOCK() - t0
    t0 = CLOCK()
    result = run_episode(env, Replay(actions, cameras), Sync(), 0, tracker=tracker, max_steps=len(actions))
    total = CLOCK() - t0
    assert result.steps == len(actions), result
    return (total - reset_s) / len(actions)


def overhead(suite: str, task_id: int, cameras: tuple[str, ...], steps: int, repeats: int) -> dict:
    from libero.libero.envs.env_wrapper import ControlEnv, OffScreenRenderEnv

    actions = action_sequence(steps)
    bddl = task_spec(suite, task_id).bddl_file
    if cameras:
        names = ["agentview", "robot0_eye_in_hand"]
        plain = OffScreenRenderEnv(
            bddl_file_name=bddl, camera_names=names, camera_heights=128, camera_widths=128
        )
    else:
        plain = ControlEnv(bddl_file_name=bddl, has_offscreen_renderer=False, use_camera_obs=False)
    env = LiberoEnv(suite, task_id, cameras=cameras, image_size=(128, 128))
    bare, lean, runner = [], [], []
    for _ in range(repeats):
        bare.append(bare_steps(plain, suite, task_id, actions))
        lean.append(bare_steps(env.control_env, suite, task_id, actions))
        runner.append(runner_steps(env, actions, cameras))
    plain.close()
    env.close()
    b, lean_s, r = (statistics.median(x) for x in (bare, lean, runner))
    return dict(
        suite=suite,
        task_id=task_id,
        cameras=list(cameras),
        steps=steps,
        repeats=repeats,
        bare_ms=1e3 * b,
        bare_lean_ms=1e3 * lean_s,
        runner_ms=1e3 * r,
        runner_vs_bare=r / b - 1.0,
        runner_vs_bare_lean=r / lean_s - 1.0,
    )


def tracker_cost(tasks, steps: int = 120) -> list[dict]:
    out = []
    for suite, task_id in tasks:
        env = LiberoEnv(suite, task_id, cameras=())
        tracker = ProgressTracker(env)
        env.reset(0)
        times = []
        for a in action_sequence(steps):
            env.step(a)
            t0 = CLOCK()
            tracker.update()
            times.append(CLOCK() - t0)
        env.close()
        out.append(
            dict(
                suite=suite,
                task_id=task_id,
                n_subgoals=len(tracker.subgoals),
                us_per_update=1e6 * statistics.median(times),
            )
        )
    return out


def episodes_per_hour(workers: int) -> dict:
    from eval.runner import EvalConfig, evaluate

    with tempfile.TemporaryDirectory() as out:
        cfg = EvalConfig(
            policy="oracle", suites=("libero_spatial",), tasks=(0, 1), trials=5, workers=workers, out=out
        )
        t0 = time.perf_counter()
        doc = evaluate(cfg, show_progress=False)
        wall = time.perf_counter() - t0
    return dict(
        workers=workers,
        episodes=doc["n_episodes"],
        wall_s=wall,
        episodes_per_hour=3600 * doc["n_episodes"] / wall,
        success_rate=doc["macro_average"]["success_rate"],
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--skip-workers", action="store_true")
    args = p.parse_args()
    doc: dict = {"overhead": [], "tracker": [], "workers": []}
    for cams, steps in (((), 200), (("agentview", "wrist"), 40)):
        for suite, task_id in (("libero_spatial", 0), ("libero_10", 8)):
            row = overhead(suite, task_id, cams, steps, args.repeats)
            doc["overhead"].append(row)
            print(
                f"{suite} {task_id} cameras={cams or 'none'}: bare {row['bare_ms']:.2f} ms/step, lean "
                f"{row['bare_lean_ms']:.2f}, runner {row['runner_ms']:.2f} -> overhead vs bare "
                f"{100 * row['runner_vs_bare']:+.1f} %, vs lean {100 * row['runner_vs_bare_lean']:+.1f} %",
                flush=True,
            )
    doc["tracker"] = tracker_cost(
        [("libero_spatial", 0), ("libero_object", 0), ("libero_goal", 0), ("libero_10", 8)]
    )
    for r in doc["tracker"]:
        print(
            f"tracker {r['suite']} {r['task_id']} ({r['n_subgoals']} sub-goals): "
            f"{r['us_per_update']:.0f} us/update"
        )
    if not args.skip_workers:
        for w in (1, 2):
            r = episodes_per_hour(w)
            doc["workers"].append(r)
            print(
                f"workers={w}: {r['episodes']} episodes in {r['wall_s']:.0f} s "
                f"= {r['episodes_per_hour']:.0f} episodes/h"
            )
    if args.out:
        write_json_atomic(args.out, doc, indent=1)


if __name__ == "__main__":
    main()
