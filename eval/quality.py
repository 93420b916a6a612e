"""Trajectory quality ([LIBERO-LQ] Appendix A; U_a of [ACTSmooth]): pure functions on arrays.

Inputs are sampled at the control rate, ``dt = 0.05 s`` at LIBERO's 20 Hz: ``eef_pos (T, 3)`` metres,
``joint_pos`` / ``joint_vel`` ``(T, J)`` rad and rad/s, ``torques (T, J)`` N m. A metric that needs more
samples than it gets returns ``nan`` (stored as null in metrics.json).

* :func:`jerk` ([LIBERO-LQ] Eq. 5-6): ``j_t = (p_t - 3 p_{t-1} + 3 p_{t-2} - p_{t-3}) / dt^3``,
  ``J = 1/(T-3) sum_t ||j_t||``, m/s^3. A cubic ``p(t) = a t^3 + ...`` has ``J = 6 ||a||``.
* :func:`ee_oscillation` ([LIBERO-LQ] A.3): over the last ``K`` samples (``K = 10`` by default, all if fewer),
  ``mean_i ||p_i - mean(p)||``, metres. Samples on a circle of radius ``r`` around their mean give ``r``.
* :func:`path_length`: ``sum_t ||p_t - p_{t-1}||``, metres.
* :func:`joint_rotation`: total absolute arm-joint rotation ``sum_t sum_j |q_{t,j} - q_{t-1,j}|``, rad.
* :func:`actuator_energy`: ``sum_t sum_j |tau_{t,j} * qdot_{t,j}| * dt``, joules: the absolute mechanical
  work of each joint's actuator (a motor braking a joint spends energy too, so per-joint magnitudes are
  summed; nothing is regenerated). From control-rate samples this is an estimate, as in [LIBERO-LQ].
* :func:`accel_uniformity` ([ACTSmooth]'s U_a): ``v_t = q_t - q_{t-1}``, ``alpha_t = v_t - v_{t-1}``,
  ``s_a[j] = Var_t(alpha_{t,j})`` (population variance), ``U_a = max_j s_a[j]``; rad^2/step^4 unless
  ``scale`` is given (``scale = dt**-4`` gives rad^2/s^4). A joint at constant acceleration has 0.
  :data:`UA_POST_UNITS` converts rad^2/step^4 at the control rate to [ACTSmooth]'s 10^3 deg^2/s^4.
* :func:`completion_time`: control steps to success (None for a failure).

The trajectory and joint efficiencies of [LIBERO-LQ] A.4 divide a fixed reference (the scripted oracle's path
on the same init state) by these path lengths: :mod:`eval.efficiency_reference`.
"""

from __future__ import annotations

import math

import numpy as np

DT = 0.05  # s, LIBERO's control period
EE_OSC_WINDOW = 10  # K of [LIBERO-LQ] Appendix A.3
#: U_a from rad^2/step^4 at the control rate to [ACTSmooth]'s units, 10^3 deg^2/s^4: (180/pi)^2 / dt^4 / 1e3.
UA_POST_UNITS = (180.0 / math.pi) ** 2 / DT**4 / 1e3


def _points(x, name: str, width: int | None = None) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or (width is not None and arr.shape[1] != width):
        shape = f"(T, {width})" if width is not None else "(T, J)"
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds NaN/inf")
    return arr


def jerk(eef_pos, dt: float = DT) -> float:
    """Mean norm of the third finite difference of ``eef_pos (T, 3)`` divided by ``dt^3`` (m/s^3)."""
    p = _points(eef_pos, "eef_pos", 3)
    if len(p) < 4:
        return math.nan
    third = p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]
    return float(np.linalg.norm(third, axis=1).mean() / dt**3)


def ee_oscillation(eef_pos, k: int = EE_OSC_WINDOW) -> float:
    """Mean distance of the last ``k`` positions of ``eef_pos (T, 3)`` from their mean (m)."""
    if k < 1:
        raise ValueError(f"ee_oscillation: k must be >= 1, got {k}")
    p = _points(eef_pos, "eef_pos", 3)
    if len(p) == 0:
        return math.nan
    w = p[-k:]
    return float(np.linalg.norm(w - w.mean(0), axis=1).mean())


def path_length(eef_pos) -> float:
    """Total distance travelled by ``eef_pos (T, 3)`` (m); 0 for fewer than 2 samples."""
    p = _points(eef_pos, "eef_pos", 3)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def joint_rotation(joint_pos) -> float:
    """Total absolute rotation of every arm joint of ``joint_pos (T, J)`` (rad)."""
    q = _points(joint_pos, "joint_pos")
    return float(np.abs(np.diff(q, axis=0)).sum()) if len(q) > 1 else 0.0


def actuator_energy(torques, joint_vel, dt: float = DT) -> float:
    """``sum |tau * qdot| * dt`` over samples and joints, ``torques`` / ``joint_vel`` ``(T, J)`` (J)."""
    tau = _points(torques, "torques")
    qd = _points(joint_vel, "joint_vel")
    if tau.shape != qd.shape:
        raise ValueError(f"torques {tau.shape} and joint_vel {qd.shape} must have the same shape")
    return float(np.abs(tau * qd).sum() * dt)


def accel_uniformity(joint_pos, scale: float = 1.0) -> float:
    """U_a: the largest per-joint variance of second differences of ``joint_pos (T, J)``, times ``scale``."""
    q = _points(joint_pos, "joint_pos")
    if len(q) < 3:
        return math.nan
    alpha = np.diff(q, n=2, axis=0)
    return float(alpha.var(axis=0).max() * scale)


def completion_time(success: bool, steps: int) -> int | None:
    """Control steps to success, or None for a failed episode."""
    return int(steps) if success else None


def episode_quality(
    eef_pos, joint_pos, joint_vel, torques, success: bool, steps: int, dt: float = DT
) -> dict:
    """The per-episode metrics of metrics.json from one episode's samples (``T + 1`` rows: the start,
    then after each of the ``T`` executed steps). Energy counts the ``T`` executed steps (rows 1..T)."""
    return {
        "jerk": _json(jerk(eef_pos, dt)),
        "ee_osc": _json(ee_oscillation(eef_pos)),
        "path_length": _json(path_length(eef_pos)),
        "joint_rotation": _json(joint_rotation(joint_pos)),
        "energy": _json(actuator_energy(np.asarray(torques)[1:], np.asarray(joint_vel)[1:], dt)),
        "accel_uniformity": _json(accel_uniformity(joint_pos)),
        "completion_steps": completion_time(success, steps),
    }


def _json(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


#: The per-episode metric keys, in report order, with their units.
QUALITY_KEYS = {
    "jerk": "m/s^3",
    "ee_osc": "m",
    "path_length": "m",
    "joint_rotation": "rad",
    "energy": "J",
    "accel_uniformity": "rad^2/step^4",
    "completion_steps": "steps",
}
