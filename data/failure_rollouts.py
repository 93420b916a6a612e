"""Stage-annotated LIBERO episodes with an injected partial drop and the oracle's recovery, recorded in the
simulator: the held-out data of the Stage Advantage measurements (``benchmarks/advantage_libero_data.py``,
``tests/test_advantage_sim.py``).

Real simulator, scripted oracle (:class:`eval.oracle.OraclePolicy`), stage annotations from
:class:`eval.progress.ProgressTracker`: the ``stage_index`` column holds the *latched* stage of each goal
conjunct (what ``wam-data collect`` writes as ``stage_max``; collect's ``stage_index`` is the instantaneous
one), latched from each episode's first frame; ``stage_counts`` and ``success`` are in the episode
metadata. Three kinds of episode of one task:

* **nominal**: the oracle from LIBERO init state ``trial``;
* **failure**: the oracle until it has held the object for ``drop_after`` steps, then a *partial drop*:
  for ``fail_steps`` steps the oracle's own motion is executed with the gripper forced open, so the
  object falls and the arm carries on empty; then the oracle re-plans from the live state (``reset``)
  and recovers: grasps again and places. Metadata ``failure_start`` / ``failure_end`` /
  ``recovery_end`` (frames: the last frame before the gripper opens, the last forced frame, the first
  frame at the terminal stage) mark the failure and recovery segments; ``failure_type = partial_drop``;
* **recovery**: a failure episode cut at ``failure_end`` and re-latched from there: it starts in the
  dropped state and holds only the corrective demonstration (a heuristic-DAgger episode).

:func:`build` writes ``train/`` (nominal + recovery, disjoint init states) and ``eval/`` (nominal +
failure, other init states). ``wam-data dagger`` (``data.dagger``) records recovery episodes too, but
not the failure that precedes them; this module is the source of the *failure* segments.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from data.features import ACTION, AGENTVIEW, STAGE_INDEX, STATE, WRIST, Schema, libero_features, stage_feature
from data.writer import DatasetWriter, Episode
from wam.core.fileio import write_json_atomic

HOLD_ACTION = np.array([0, 0, 0, 0, 0, 0, -1.0], np.float32)


def rollout(
    env, tracker, trial: int, drop_after: int | None = None, fail_steps: int = 15, seed: int = 7
) -> dict:
    """One episode: per-frame images, state, action, instantaneous stages; the drop injected if asked.

    Frame t is the observation the action t was chosen from; the observation after the last step is
    appended with the hold action, so a successful episode ends at its terminal stage.
    """
    from eval.oracle import OraclePolicy

    oracle = OraclePolicy()
    obs = env.reset(trial, seed=seed)
    oracle.attach(env)
    oracle.reset(env.language)
    tracker.reset()
    frames: dict[str, list] = {"agentview": [], "wrist": []}
    states, actions, sigma = [], [], []
    held, forced, marks = 0, 0, {"failure_start": -1, "failure_end": -1, "recovery_end": -1}
    done = False
    for t in range(env.max_steps + (fail_steps if drop_after is not None else 0) + 60):
        s = tracker.update()  # the stages of the state in this frame
        for cam in frames:
            frames[cam].append(obs.images[cam])
        states.append(obs.state)
        sigma.append(list(s))
        if done:
            actions.append(HOLD_ACTION)
            break
        a = np.asarray(oracle.infer(obs)[0], np.float32)
        if drop_after is not None and marks["failure_start"] < 0:
            held = held + 1 if 2 <= s[0] < tracker.stage_counts[0] else 0  # grasped, not yet placed
            if held > drop_after:
                marks["failure_start"] = t  # the last frame before the gripper opens
        if marks["failure_start"] >= 0 and marks["failure_end"] < 0:
            a = a.copy()
            a[6] = -1.0  # the oracle's motion, gripper forced open: the object drops, the arm carries on
            forced += 1
            if forced == fail_steps:
                marks["failure_end"] = t + 1  # the first frame after the forced steps
                oracle.reset(env.language)  # re-plan from the live state: the recovery
        actions.append(a)
        obs, done = env.step(a)
        if done and marks["failure_end"] >= 0 and marks["recovery_end"] < 0:
            marks["recovery_end"] = t + 1
    return {
        "frames": {k: np.stack(v) for k, v in frames.items()},
        "state": np.stack(states),
        "action": np.stack(actions),
        "sigma": np.asarray(sigma, np.int64),
        "success": bool(done),
        **marks,
    }


def to_episode(r: dict, task: str, counts: list[int], start: int = 0, **meta) -> Episode:
    """A dataset episode from frame ``start`` on, stages latched from there (a fresh tracker's view)."""
    sig = r["sigma"][start:]
    rows = np.full((len(sig), stage_feature().shape[0]), -1, np.int64)
    rows[:, : sig.shape[1]] = np.maximum.accumulate(sig, axis=0)
    marks = {
        k: (r[k] - start if r[k] >= start else -1) for k in ("failure_start", "failure_end", "recovery_end")
    }
    if start:
        marks["failure_start"] = marks["failure_end"] = -1
    return Episode(
        task=task,
        frames={AGENTVIEW: r["frames"]["agentview"][start:], WRIST: r["frames"]["wrist"][start:]},
        columns={STATE: r["state"][start:], ACTION: r["action"][start:], STAGE_INDEX: rows},
        meta={"success": r["success"], "stage_counts": counts, **marks, **meta},
    )


def build(
    out: Path,
    suite: str,
    task_id: int,
    n_nominal: int,
    n_failure: int,
    n_eval_nominal: int,
    n_eval_failure: int,
    size: int,
    drop_after: int,
    fail_steps: int,
) -> dict:
    """Record ``train/`` (``n_nominal`` nominal + ``n_failure`` recovery episodes) and ``eval/``
    (``n_eval_nominal`` nominal + ``n_eval_failure`` failure episodes) of LIBERO ``suite`` task ``task_id``
    under ``out``, cameras ``size`` x ``size``; failed rollouts are dropped and the next init state tried.
    Returns the build log (also written to ``out/build.json``)."""
    from eval.libero_env import LiberoEnv
    from eval.progress import ProgressTracker

    feats = libero_features((size, size))
    feats[STAGE_INDEX] = stage_feature()
    env = LiberoEnv(suite, task_id, cameras=("agentview", "wrist"), image_size=(size, size))
    tracker = ProgressTracker(env)
    counts = list(tracker.stage_counts)
    plan = {
        "train": [("nominal", n_nominal), ("recovery", n_failure)],
        "eval": [("nominal", n_eval_nominal), ("failure", n_eval_failure)],
    }
    trial, log = 0, {"suite": suite, "task_id": task_id, "stage_counts": counts, "episodes": []}
    rng = np.random.default_rng(task_id)
    for split, kinds in plan.items():
        with DatasetWriter(out / split, Schema(feats), resume=False, publish_every=4) as writer:
            for kind, n in kinds:
                made = 0
                while made < n:
                    t0 = time.perf_counter()
                    after = int(rng.integers(drop_after // 2, drop_after + 1)) if kind != "nominal" else None
                    r = rollout(env, tracker, trial, after, fail_steps)
                    entry = {
                        "split": split,
                        "kind": kind,
                        "trial": trial,
                        "success": r["success"],
                        "frames": len(r["state"]),
                        "seconds": round(time.perf_counter() - t0, 1),
                        **{k: r[k] for k in ("failure_start", "failure_end", "recovery_end")},
                    }
                    trial += 1
                    ok = r["success"] and (kind == "nominal" or r["recovery_end"] > 0)
                    log["episodes"].append({**entry, "kept": ok})
                    print(json.dumps(entry), flush=True)
                    if not ok:
                        continue
                    meta = {
                        "trial": entry["trial"],
                        "failure_type": "none" if kind == "nominal" else "partial_drop",
                    }
                    start = r["failure_end"] if kind == "recovery" else 0
                    writer.add(to_episode(r, env.language, counts, start, **meta))
                    made += 1
    env.close()
    write_json_atomic(out / "build.json", log, indent=1)
    return log
