"""Check that LIBERO's fixed init states reproduce under the installed MuJoCo.

Standalone on purpose (imports only LIBERO and numpy), so it runs in throwaway venvs that hold a
candidate ``mujoco`` version and nothing of this project.

For every task of the chosen suites and every one of its 50 init states it follows the episode
protocol of ``eval.libero_env`` without rendering: ``env.seed(seed * 10000 + i)``, reset, ``set_init_state``,
then the 10 settle steps of ``[0, 0, 0, 0, 0, 0, -1]``, and records

* ``disp_max`` (m): the largest displacement of any movable object from its pose right after
  ``set_init_state``, over the 10 settle steps; ``disp_final`` (m): the same after the last step
  (objects start a few cm above their support, so this includes the drop); ``dxy_final`` (m): its
  horizontal part (sliding, toppling); ``rot_final`` (deg): the largest change of orientation;
* ``pen_max`` (m): the deepest contact penetration (``-min contact.dist``) over the settle steps,
  with the geom pair, and ``pen_final`` after the last step;
* ``vlin`` (m/s) / ``vang`` (rad/s): the largest free-joint linear / angular speed after settling;
* ``joint_disp`` (m or rad): the largest change of a fixture's articulation joint (drawers, doors,
  knobs) over settling;
* ``goal_any``: whether any goal conjunct already holds after settling (it never should);
* the settled object positions, saved in an ``.npz`` next to the JSON so that ``--compare`` can
  measure, per init state, how far each version's settled scene is from a reference version's.

Usage::

    nice -n 10 python benchmarks/check_init_states.py --out /tmp/init_mj3170.json
    python benchmarks/check_init_states.py --compare /tmp/init_mj237.json /tmp/init_mj332.json ...

The first file given to ``--compare`` is the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
SETTLE_STEPS = 10
SETTLE_ACTION = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]


def _max_penetration(sim) -> tuple[float, str]:
    """Deepest penetration (m, >= 0) among the active contacts and the geom pair that has it."""
    data, model = sim.data, sim.model
    deepest, pair = 0.0, ""
    for k in range(data.ncon):
        c = data.contact[k]
        if -c.dist > deepest:
            deepest = float(-c.dist)
            pair = f"{model.geom_id2name(c.geom1)}|{model.geom_id2name(c.geom2)}"
    return deepest, pair


def check_task(suite_name: str, task_id: int, seed: int, inits: list[int] | None) -> tuple[dict, np.ndarray]:
    """Run the settle protocol on every init state of one task; return (summary, settled positions).

    Settled positions: ``(n_inits, n_objects, 3)`` float64, metres, movable objects in
    ``env.objects_dict`` order.
    """
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs.env_wrapper import ControlEnv

    suite = benchmark.get_benchmark_dict()[suite_name]()
    task = suite.get_task(task_id)
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    init_states = suite.get_task_init_states(task_id)
    idx = list(range(len(init_states))) if inits is None else inits

    t0 = time.perf_counter()
    env = ControlEnv(bddl_file_name=bddl, has_offscreen_renderer=False, use_camera_obs=False)
    build_s = time.perf_counter() - t0
    e = env.env
    movable = list(e.objects_dict)
    body_ids = [e.obj_body_id[n] for n in movable]
    free_dofs = []
    for n in movable:
        joint = e.get_object(n).joints[-1]
        jid = e.sim.model.joint_name2id(joint)
        if e.sim.model.jnt_type[jid] == 0:  # free joint: 6 dofs
            free_dofs.append(int(e.sim.model.jnt_dofadr[jid]))
    art_qpos = []
    for fx in e.fixtures_dict.values():
        for j in fx.joints:
            art_qpos.append(int(e.sim.model.get_joint_qpos_addr(j)))

    rows, settled = [], []
    step_time, reset_time = 0.0, 0.0
    for i in idx:
        t0 = time.perf_counter()
        env.seed(seed * 10000 + i)
        env.reset()
        e.hard_reset = False  # first reset hard (as a fresh env), later ones soft: see eval.libero_env
        e.robots[0].gripper.current_action = np.zeros(e.robots[0].gripper.dof)
        env.set_init_state(init_states[i])
        reset_time += time.perf_counter() - t0
        x0 = e.sim.data.body_xpos[body_ids].copy()
        quat0 = e.sim.data.body_xquat[body_ids].copy()
        q0 = e.sim.data.qpos[art_qpos].copy()
        disp_max, pen_max, pen_pair = 0.0, 0.0, ""
        jdisp = 0.0
        t0 = time.perf_counter()
        for _ in range(SETTLE_STEPS):
            env.step(SETTLE_ACTION)
            x = e.sim.data.body_xpos[body_ids]
            disp_max = max(disp_max, float(np.linalg.norm(x - x0, axis=1).max()))
            pen, pair = _max_penetration(e.sim)
            if pen > pen_max:
                pen_max, pen_pair = pen, pair
            if art_qpos:
                jdisp = max(jdisp, float(np.abs(e.sim.data.qpos[art_qpos] - q0).max()))
        step_time += time.perf_counter() - t0
        x = e.sim.data.body_xpos[body_ids].copy()
        qvel = e.sim.data.qvel
        vlin = max((float(np.linalg.norm(qvel[a : a + 3])) for a in free_dofs), default=0.0)
        vang = max((float(np.linalg.norm(qvel[a + 3 : a + 6])) for a in free_dofs), default=0.0)
        pen_final, pair_final = _max_penetration(e.sim)
        dots = np.abs(np.sum(e.sim.data.body_xquat[body_ids] * quat0, axis=1)).clip(0.0, 1.0)
        tilt = float(np.degrees(2.0 * np.arccos(dots)).max())
        goal_any = any(bool(e._eval_predicate(c)) for c in e.parsed_problem["goal_state"])
        rows.append(
            dict(
                init=i,
                disp_max=disp_max,
                disp_final=float(np.linalg.norm(x - x0, axis=1).max()),
                dxy_final=float(np.linalg.norm((x - x0)[:, :2], axis=1).max()),
                rot_final=tilt,
                pen_max=pen_max,
                pen_pair=pen_pair,
                pen_final=pen_final,
                pen_final_pair=pair_final,
                vlin=vlin,
                vang=vang,
                joint_disp=jdisp,
                goal_any=goal_any,
            )
        )
        settled.append(x)
    env.close()
    n = len(idx)
    summary = dict(
        suite=suite_name,
        task_id=task_id,
        language=task.language,
        objects=movable,
        build_s=build_s,
        reset_s=reset_time / n,
        settle_steps_per_s=SETTLE_STEPS * n / step_time,
        rows=rows,
    )
    return summary, np.stack(settled)


def run_check(args: argparse.Namespace) -> None:
    import mujoco

    out = Path(args.out)
    result = dict(
        mujoco=mujoco.__version__,
        numpy=np.__version__,
        python=sys.version.split()[0],
        seed=args.seed,
        tasks=[],
    )
    arrays = {}
    t_start = time.perf_counter()
    for suite in args.suites:
        task_ids = args.tasks if args.tasks is not None else range(10)
        for tid in task_ids:
            summary, pos = check_task(suite, tid, args.seed, args.inits)
            result["tasks"].append(summary)
            arrays[f"{suite}/{tid}"] = pos
            worst = max(summary["rows"], key=lambda r: r["dxy_final"])
            print(
                f"{suite} {tid}: slide max {worst['dxy_final'] * 1000:.1f} mm (init {worst['init']}), "
                f"rotation max {max(r['rot_final'] for r in summary['rows']):.1f} deg, "
                f"pen_final max {max(r['pen_final'] for r in summary['rows']) * 1000:.2f} mm, "
                f"vlin max {max(r['vlin'] for r in summary['rows']):.4f} m/s, "
                f"{summary['settle_steps_per_s']:.0f} steps/s",
                flush=True,
            )
    result["wall_s"] = time.perf_counter() - t_start
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out)
    np.savez_compressed(out.with_suffix(".npz"), **arrays)
    print(f"wrote {out} and {out.with_suffix('.npz')} in {result['wall_s']:.0f} s")


def _stats(rows: list[dict], key: str) -> float:
    return max(r[key] for r in rows)


def compare(
    paths: list[str], disp_tol: float, rot_tol: float, pen_tol: float, vel_tol: float, ref_tol: float
) -> None:
    """Print, per version and suite, the worst numbers and the distance to the reference's settled scene."""
    results = [json.loads(Path(p).read_text()) for p in paths]
    arrays = [np.load(Path(p).with_suffix(".npz")) for p in paths]
    ref, ref_arr = results[0], arrays[0]
    print(f"reference: mujoco {ref['mujoco']} ({paths[0]})")
    header = (
        "| mujoco | suite | drop+slide max (mm) | slide max (mm) | rotation max (deg) | pen final max (mm) "
        "| v_lin max (m/s) "
        "| Δ settled vs ref: max (mm) | inits > tol | goal at start | settle steps/s |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for res, arr in zip(results, arrays, strict=True):
        by_suite: dict[str, list] = {}
        for t in res["tasks"]:
            by_suite.setdefault(t["suite"], []).append(t)
        for suite, tasks in by_suite.items():
            rows = [r for t in tasks for r in t["rows"]]
            deltas, bad = [], []
            for t in tasks:
                key = f"{suite}/{t['task_id']}"
                if key in ref_arr.files:
                    d = np.linalg.norm(arr[key] - ref_arr[key], axis=-1).max(axis=-1)  # (n_inits,)
                    deltas.append(d.max())
                    bad += [
                        (t["task_id"], int(r["init"]))
                        for r, di in zip(t["rows"], d, strict=True)
                        if di > ref_tol
                    ]
            fails = [
                (t["task_id"], r["init"])
                for t in tasks
                for r in t["rows"]
                if r["dxy_final"] > disp_tol
                or r["rot_final"] > rot_tol
                or r["pen_final"] > pen_tol
                or r["vlin"] > vel_tol
            ]
            rate = np.median([t["settle_steps_per_s"] for t in tasks])
            print(
                f"| {res['mujoco']} | {suite} | {_stats(rows, 'disp_final') * 1e3:.1f} | "
                f"{_stats(rows, 'dxy_final') * 1e3:.1f} | {_stats(rows, 'rot_final'):.1f} | "
                f"{_stats(rows, 'pen_final') * 1e3:.2f} | "
                f"{_stats(rows, 'vlin'):.4f} | {max(deltas) * 1e3 if deltas else float('nan'):.2f} | "
                f"{len(bad)} | {sum(r['goal_any'] for r in rows)} | {rate:.0f} |"
            )
            if fails:
                print(
                    f"    {len(fails)} over tolerance (slide {disp_tol} m, rotation {rot_tol} deg, "
                    f"pen {pen_tol} m, v {vel_tol} m/s): {fails[:12]}"
                )
            if bad:
                print(f"    settled scene > {ref_tol * 1e3:.0f} mm from reference: {bad[:12]}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES))
    p.add_argument("--tasks", nargs="+", type=int, default=None, help="task ids (default: all 10)")
    p.add_argument("--inits", nargs="+", type=int, default=None, help="init indices (default: all)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", default="init_states.json")
    p.add_argument("--compare", nargs="+", default=None, help="JSON files to compare; first = reference")
    p.add_argument("--disp-tol", type=float, default=0.01, help="m, horizontal slide during settling")
    p.add_argument("--rot-tol", type=float, default=10.0, help="deg, rotation during settling")
    p.add_argument("--pen-tol", type=float, default=0.005, help="m, contact penetration after settling")
    p.add_argument("--vel-tol", type=float, default=0.05, help="m/s, free-joint speed after settling")
    p.add_argument("--ref-tol", type=float, default=0.005, help="m, settled position vs reference version")
    args = p.parse_args()
    if args.compare:
        compare(args.compare, args.disp_tol, args.rot_tol, args.pen_tol, args.vel_tol, args.ref_tol)
    else:
        run_check(args)


if __name__ == "__main__":
    main()
