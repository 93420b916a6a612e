"""The robot state rolled forward through committed delta actions: VLASH's execution-time state on LIBERO.

LIBERO's arm runs robosuite's ``OSC_POSE`` controller with ``control_delta``: an action's first three values,
in [-1, 1], scale to a position delta of up to :data:`OSC_POSITION_SCALE` = 0.05 m per control step (the
controller's ``output_max``; 0.5 rad for the orientation), added to the *current* end-effector pose as the
step's goal. The impedance controller does not reach that goal within the step: over the demonstrations of
libero_spatial the end effector moves on average :data:`OSC_POSITION_GAIN` ≈ 0.215 of the commanded delta per
step (least squares of ``p[t + d] - p[t]`` on ``0.05 * sum a[t : t + d, :3]``, d = 1 … 8, nearly the same for
every d; ``benchmarks/vlash_rollforward.py``, results in ``benchmarks/results/latency.md``). So

    p[t + d] ≈ p[t] + OSC_POSITION_GAIN * OSC_POSITION_SCALE * sum_{j < d} a[t + j, :3]

and the orientation and the fingers are held: the demonstrations turn the gripper by ~0.3° a step, and a
fitted world-frame gain does not beat holding; the fingers follow the gripper command over several steps. The
error of this estimate against the simulator is measured, not assumed (the benchmark, and
``tests/test_vlash.py`` against LIBERO itself).

State layout (LIBERO's ``observation.state``, 8): eef position (m, 3), eef axis-angle (3), fingers (2).
"""

from __future__ import annotations

import numpy as np

#: robosuite OSC_POSE ``output_max`` for the position (m per control step at action 1).
OSC_POSITION_SCALE = 0.05
#: The fraction of the commanded position delta reached per control step, fitted on libero_spatial's
#: demonstrations (module docstring).
OSC_POSITION_GAIN = 0.215


def roll_forward(state: np.ndarray, actions: np.ndarray, gain: float = OSC_POSITION_GAIN) -> np.ndarray:
    """``state (8,)`` after the ``(d, 7)`` delta ``actions`` (module docstring); ``d = 0``: unchanged."""
    state = np.asarray(state, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32).reshape(-1, 7)
    if state.shape != (8,):
        raise ValueError(f"state must have shape (8,) (LIBERO's observation.state), got {state.shape}")
    out = state.copy()
    out[:3] += gain * OSC_POSITION_SCALE * actions[:, :3].sum(0)
    return out
