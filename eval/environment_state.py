"""The privileged scene state of a live LIBERO env: LeRobot's ``observation.environment_state`` ([LeRobot]).

One row per scene object, in the order of LIBERO's ``obj_body_id`` (the BDDL's movable objects, then its
fixtures: cabinets, stoves, racks, the microwave), with the fields
:data:`wam.core.policy_interface.ENV_STATE_FIELDS`:

* ``x, y, z``: the body's world position (m, ``body_xpos``);
* ``qw, qx, qy, qz``: its world orientation (unit quaternion, MuJoCo's w-first order, ``body_xquat``);
* ``joint_0 .. joint_2``: the positions of the object's articulated joints in the order LIBERO lists them
  (a cabinet's drawer slides in m, a stove knob's or a door's hinge in rad), zero where the object has
  fewer (a movable object's free joint is its pose, already above, so it is not repeated here).

Objects differ from task to task, so a dataset stores the rows of each episode in a fixed number of slots
(:data:`wam.core.policy_interface.MAX_ENV_OBJECTS`) and the object names per episode; a policy encodes them as
a set of
tokens with a mask (the row count), never as a fixed vector per suite.
"""

from __future__ import annotations

import numpy as np

from wam.core.policy_interface import ENV_STATE_FIELDS, MAX_ENV_OBJECTS

N_JOINTS = sum(f.startswith("joint_") for f in ENV_STATE_FIELDS)
_FREE_JOINT = 0  # mjJNT_FREE


class EnvironmentStateReader:
    """Reads the ``(K, F)`` rows of one env's objects; built once per env (``sim`` is never rebuilt).

    ``env``: an :class:`eval.libero_env.LiberoEnv`. ``names``: the K object names, row by row.
    """

    def __init__(self, env):
        dom = env.domain
        self.sim = dom.sim
        self.names: tuple[str, ...] = tuple(dom.obj_body_id)
        if len(self.names) > MAX_ENV_OBJECTS:
            raise ValueError(
                f"{env.spec.suite} task {env.spec.task_id}: {len(self.names)} scene objects, more than "
                f"MAX_ENV_OBJECTS={MAX_ENV_OBJECTS}"
            )
        self._body = np.array([dom.obj_body_id[n] for n in self.names], dtype=np.int64)
        model = self.sim.model
        self._qpos_addr = np.full((len(self.names), N_JOINTS), -1, dtype=np.int64)
        for i, name in enumerate(self.names):
            joints = [
                j
                for j in (dom.get_object(name).joints or [])
                if model.jnt_type[model.joint_name2id(j)] != _FREE_JOINT
            ]
            for k, joint in enumerate(joints[:N_JOINTS]):
                self._qpos_addr[i, k] = model.get_joint_qpos_addr(joint)

    def read(self) -> np.ndarray:
        """The current rows ``(K, F) float32`` (see the module docstring for fields and units)."""
        data = self.sim.data
        out = np.zeros((len(self.names), len(ENV_STATE_FIELDS)), dtype=np.float32)
        out[:, 0:3] = data.body_xpos[self._body]
        out[:, 3:7] = data.body_xquat[self._body]
        has = self._qpos_addr >= 0
        out[:, 7:][has] = data.qpos[self._qpos_addr[has]]
        return out
