"""Simulation speed of the installed MuJoCo on LIBERO, without rendering (standalone: LIBERO + numpy).

For one task per suite: build a ``ControlEnv`` (no renderer), reset, set init state 0, run the 10
settle steps, then time ``--steps`` steps of a fixed, arm-sweeping action pattern; repeated
``--repeats`` times from the same init state, median reported. On a shared machine compare the
steps per CPU-second (``time.process_time``; wall time is printed too). Used to pick the MuJoCo pin::

    nice -n 10 python benchmarks/eval_mujoco_speed.py --out /tmp/speed_mj332.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

TASKS = (("libero_spatial", 0), ("libero_object", 0), ("libero_goal", 8), ("libero_10", 0))


def actions(n: int) -> np.ndarray:
    """``(n, 7)`` deterministic actions: slow sinusoids in x/y/z and yaw, gripper closing halfway."""
    t = np.arange(n)[:, None]
    a = np.zeros((n, 7))
    a[:, :3] = 0.6 * np.sin(2 * np.pi * t / np.array([60.0, 45.0, 80.0]))
    a[:, 5] = 0.3 * np.sin(2 * np.pi * t[:, 0] / 70.0)
    a[:, 6] = np.where(t[:, 0] < n // 2, -1.0, 1.0)
    return a


def bench_task(suite: str, task_id: int, steps: int, repeats: int) -> dict:
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs.env_wrapper import ControlEnv

    bench = benchmark.get_benchmark_dict()[suite]()
    task = bench.get_task(task_id)
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    init = bench.get_task_init_states(task_id)[0]
    t0 = time.perf_counter()
    env = ControlEnv(bddl_file_name=bddl, has_offscreen_renderer=False, use_camera_obs=False)
    build = time.perf_counter() - t0
    acts = actions(steps)
    rates, cpu_rates, resets = [], [], []
    for _ in range(repeats):
        env.seed(7)
        t0 = time.perf_counter()
        env.reset()
        env.set_init_state(init)
        resets.append(time.perf_counter() - t0)
        for _ in range(10):
            env.step([0, 0, 0, 0, 0, 0, -1])
        t0, c0 = time.perf_counter(), time.process_time()
        for a in acts:
            env.step(a)
        rates.append(steps / (time.perf_counter() - t0))
        cpu_rates.append(steps / (time.process_time() - c0))
    env.close()
    return dict(
        suite=suite,
        task_id=task_id,
        build_s=build,
        reset_s=float(np.median(resets)),
        steps_per_s=float(np.median(rates)),
        steps_per_cpu_s=float(np.median(cpu_rates)),
        all_steps_per_s=rates,
        all_steps_per_cpu_s=cpu_rates,
    )


def main() -> None:
    import mujoco

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    rows = [bench_task(s, t, args.steps, args.repeats) for s, t in TASKS]
    doc = dict(mujoco=mujoco.__version__, numpy=np.__version__, python=sys.version.split()[0], rows=rows)
    for r in rows:
        print(
            f"mujoco {doc['mujoco']} {r['suite']} {r['task_id']}: {r['steps_per_cpu_s']:.0f} steps/CPU-s "
            f"({r['steps_per_s']:.0f} steps/s wall), "
            f"reset {r['reset_s']:.2f} s, build {r['build_s']:.1f} s",
            flush=True,
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()
