"""One episode's trajectory, read from the live simulator at the control rate, and its ``.npz`` file.

:class:`TrajectoryRecorder` samples, after the reset and after every executed control step (dt = 0.05 s):
the end-effector position (robosuite's grip site, world frame, m), the arm's joint positions (rad) and
velocities (rad/s), and the arm actuators' forces (``sim.data.actuator_force``, N m: the torques the
controller applied in the step's last physics substep). It also keeps the executed actions and, per
action, which chunk and chunk position it came from.

``--save-trajectories`` writes ``OUT/trajectories/<suite>/taskNN_trialNN.npz`` (atomically) with:

=================  ===========  ==============================================================
``eef_pos``        (T+1, 3)     float64; row 0 = the start (after settling), row t = after step t-1
``joint_pos``      (T+1, J)     float64, J = 7 arm joints
``joint_vel``      (T+1, J)     float64
``torques``        (T+1, J)     float64
``actions``        (T, 7)       float32, the executed actions
``chunk_id``       (T,)         int32, the chunk each action came from (queries in order), -1: hold
``chunk_index``    (T,)         int32, its position in that chunk, -1: hold
``query_steps``    (Q,)         int32, the control step whose observation chunk q was queried with
``delays``         (Q,)         int32, chunk q's delay in control steps
``chunks``         (Q, H, 7)    float32, chunk q as the policy returned it (NaN past a shorter one)
=================  ===========  ==============================================================

T is the number of executed steps. The samples have one row more than the actions (the start), so a
path length or a jerk covers the first step's motion too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wam.core.fileio import atomic_write


class TrajectoryRecorder:
    """Samples a live ``eval.libero_env.LiberoEnv`` (module docstring)."""

    def __init__(self, env):
        dom = env.domain
        robot = dom.robots[0]
        self._data = dom.sim.data
        self._site = robot.eef_site_id
        self._qpos = np.asarray(robot._ref_joint_pos_indexes)
        self._qvel = np.asarray(robot._ref_joint_vel_indexes)
        self._act = np.asarray(robot._ref_joint_actuator_indexes)
        self.reset()

    def reset(self) -> None:
        self.eef_pos: list[np.ndarray] = []
        self.joint_pos: list[np.ndarray] = []
        self.joint_vel: list[np.ndarray] = []
        self.torques: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.chunk_id: list[int] = []
        self.chunk_index: list[int] = []

    def sample(self) -> None:
        """Append the live state (call after the reset and after every executed step)."""
        d = self._data
        self.eef_pos.append(np.array(d.site_xpos[self._site], dtype=np.float64))
        self.joint_pos.append(np.array(d.qpos[self._qpos], dtype=np.float64))
        self.joint_vel.append(np.array(d.qvel[self._qvel], dtype=np.float64))
        self.torques.append(np.array(d.actuator_force[self._act], dtype=np.float64))

    def executed(self, action: np.ndarray, source: tuple[int, int]) -> None:
        """Record one executed action and its ``(chunk_id, index)``."""
        self.actions.append(np.asarray(action, dtype=np.float32))
        self.chunk_id.append(int(source[0]))
        self.chunk_index.append(int(source[1]))

    def arrays(self, query_steps=(), delays=(), chunks=()) -> dict[str, np.ndarray]:
        """Everything as arrays (the ``.npz`` layout of the module docstring)."""
        j = len(self._qpos)

        def stack(rows, width, dtype):
            return np.asarray(rows, dtype=dtype).reshape(len(rows), width)

        return {
            "eef_pos": stack(self.eef_pos, 3, np.float64),
            "joint_pos": stack(self.joint_pos, j, np.float64),
            "joint_vel": stack(self.joint_vel, j, np.float64),
            "torques": stack(self.torques, len(self._act), np.float64),
            "actions": stack(self.actions, 7, np.float32),
            "chunk_id": np.asarray(self.chunk_id, dtype=np.int32),
            "chunk_index": np.asarray(self.chunk_index, dtype=np.int32),
            "query_steps": np.asarray(query_steps, dtype=np.int32),
            "delays": np.asarray(delays, dtype=np.int32),
            "chunks": _stack_chunks(chunks),
        }


def _stack_chunks(chunks) -> np.ndarray:
    """``(Q, H, 7) float32``; a policy whose chunks differ in length is padded with NaN to the longest."""
    if not len(chunks):
        return np.zeros((0, 0, 7), np.float32)
    out = np.full((len(chunks), max(len(c) for c in chunks), 7), np.nan, np.float32)
    for q, c in enumerate(chunks):
        out[q, : len(c)] = c
    return out


def trajectory_path(out: str | Path, suite: str, task_id: int, trial: int) -> Path:
    """``OUT/trajectories/<suite>/taskNN_trialNN.npz``."""
    return Path(out) / "trajectories" / suite / f"task{task_id:02d}_trial{trial:02d}.npz"


def save_trajectory(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` to ``path`` as an uncompressed ``.npz``, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a bare name
            np.savez(f, **arrays)

    return atomic_write(path, write)


def load_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory file back (every array of the module docstring)."""
    with np.load(Path(path)) as f:
        return {k: f[k] for k in f.files}
