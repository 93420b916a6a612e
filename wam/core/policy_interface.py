"""The policy interface shared by the evaluation runner, data collection and checkpoints.

A policy maps an :class:`Observation` to an action chunk ``(H, 7) float32`` in LIBERO's OSC-delta
convention (3 position deltas, 3 axis-angle rotation deltas, 1 gripper command; all in [-1, 1],
gripper -1 = open, +1 = close), unnormalised. The runner decides how much of each chunk runs
(see :mod:`wam.core.execution`).

Built-in policies live where their dependencies live: the scripted ``oracle`` needs the simulator
and so lives in ``eval`` (``wam`` never touches the simulator); checkpoint policies are built by
:func:`wam.core.policy_types.load_checkpoint_policy`, which dispatches on the ``model_type`` field of the
checkpoint's ``model_config.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = [
    "ACTION_DIM", "CAMERAS", "ENV_STATE_FIELDS", "MAX_ENV_OBJECTS", "STATE_DIM", "FlowPolicy", "FlowSampler",
    "Observation", "Policy", "ZeroPolicy", "sample_flow",
]

ACTION_DIM = 7
STATE_DIM = 8
CAMERAS = ("agentview", "wrist")
#: Per-object fields of the privileged scene state (``Observation.environment_state``; units and order in
#: ``eval.environment_state``): world position (m), w-first unit quaternion, up to three joint positions.
ENV_STATE_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz", "joint_0", "joint_1", "joint_2")
#: Object slots of a dataset's ``observation.environment_state`` column (LIBERO's scenes hold <= 8).
MAX_ENV_OBJECTS = 16


@dataclass
class Observation:
    """One control-step observation.

    images: camera name -> ``(H, W, 3) uint8``, upright (already rotated 180° from MuJoCo's render);
        only the cameras the policy asked for are present.
    state: ``(8,) float32``: eef position (3, m), eef axis-angle (3, rad), gripper finger qpos (2, m).
    task: the natural-language instruction.
    step: index of this control step within the episode (settle steps excluded).
    environment_state: privileged scene state ``(K, F) float32``, one row per scene object (LeRobot's
        ``observation.environment_state``; fields and units in ``eval.environment_state``), or None when
        the policy did not ask for it (``Policy.environment_state = True`` asks).
    environment_objects: the K object names, row by row (constant over an episode).
    goal_progress: ``(J,) float32`` in [0, 1], one value per goal conjunct of the task: its latched stage
        over its stage count (``M_j / K_j`` of the progress tracker, :mod:`eval.progress`), as of this
        observation; None unless the policy asked for it (``Policy.goal_progress = True``). Privileged,
        like the scene state.
    extras: what an execution policy or a wrapper adds (e.g. the committed prefix of real-time chunking).
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    task: str
    step: int = 0
    extras: dict = field(default_factory=dict)
    environment_state: np.ndarray | None = None
    environment_objects: tuple[str, ...] = ()
    goal_progress: np.ndarray | None = None


@runtime_checkable
class Policy(Protocol):
    """Anything with ``reset(task)`` and ``infer(obs) -> (H, 7)`` is a policy.

    Optional attributes the runner honours:
      ``cameras``: tuple of camera names to render (default: both; ``()`` disables rendering).
      ``image_size``: ``(height, width)`` per camera (default 128 x 128).
      ``environment_state``: True to receive the privileged scene state in every observation.
      ``goal_progress``: True to receive the goal conjuncts' progress in every observation.
      ``horizon``: the chunk length H, when fixed (execution policies validate against it up front).
      ``attach(env)``: called with the live ``eval.libero_env.LiberoEnv`` before every ``reset(task)``
        (privileged policies such as the scripted oracle read the simulator through it).
    """

    def reset(self, task: str) -> None: ...

    def infer(self, obs: Observation) -> np.ndarray: ...


class FlowSampler(Protocol):
    """One query's flow-matching sampler, in the policy's own (normalised) action space.

    The project's convention (:mod:`wam.core.flow_matching`): ``x_tau = (1 - tau) x0 + tau x1``, tau = 0
    noise, tau = 1 data, ``dx/dtau = v(x, tau)``. Latency-aware samplers (real-time chunking) guide
    :meth:`velocity` without knowing the model behind it.
    """

    horizon: int  # H, actions per chunk
    action_dim: int  # D, the model's action width (7 for LIBERO)
    steps: int  # Euler steps of the policy's own sampler

    def noise(self) -> torch.Tensor:
        """``(H, D)`` float32 initial noise x0, drawn from the policy's seeded generator."""

    def velocity(self, x: torch.Tensor, tau: float) -> torch.Tensor:
        """``(H, D) -> (H, D)`` velocity at time ``tau``; differentiable with respect to ``x``."""

    def time_grid(self) -> torch.Tensor:
        """``(steps + 1,)`` increasing times from 0 to 1 for the Euler sampler."""

    def normalize(self, actions: np.ndarray) -> torch.Tensor:
        """``(n, 7)`` unnormalised actions -> ``(n, D)`` in the sampler's space (for guidance targets)."""

    def unnormalize(self, x: torch.Tensor) -> np.ndarray:
        """``(H, D)`` sample -> ``(H, 7) float32`` executable actions (clipped to the controller bounds)."""


@runtime_checkable
class FlowPolicy(Policy, Protocol):
    """A policy that exposes its velocity function: ``flow_sampler(obs)`` prepares one query.

    ``infer(obs)`` must equal :func:`sample_flow` of ``flow_sampler(obs)`` (plain Euler integration).
    """

    def flow_sampler(self, obs: Observation) -> FlowSampler: ...


def sample_flow(sampler: FlowSampler) -> np.ndarray:
    """Plain Euler integration of ``sampler`` from its noise to data: the unguided ``(H, 7)`` chunk."""
    import torch

    from wam.core.flow_matching import euler_integrate

    with torch.no_grad():
        x = euler_integrate(sampler)
    return sampler.unnormalize(x)


class ZeroPolicy:
    """Holds still with the gripper open: a floor for every metric. Renders nothing."""

    cameras: tuple[str, ...] = ()

    def __init__(self, horizon: int = 8):
        self.horizon = horizon

    def reset(self, task: str) -> None:
        pass

    def infer(self, obs: Observation) -> np.ndarray:
        chunk = np.zeros((self.horizon, ACTION_DIM), dtype=np.float32)
        chunk[:, -1] = -1.0
        return chunk
