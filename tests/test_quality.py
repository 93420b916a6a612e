"""eval.quality: the trajectory-quality metrics on trajectories with known answers."""

import math

import numpy as np
import pytest

from eval.quality import (
    UA_POST_UNITS,
    accel_uniformity,
    actuator_energy,
    completion_time,
    ee_oscillation,
    episode_quality,
    jerk,
    joint_rotation,
    path_length,
)

DT = 0.05


def test_jerk_of_a_cubic_is_six_a():
    t = np.arange(40) * DT
    a, b, c = np.array([0.3, -0.2, 0.1]), np.array([1.0, 0.5, -2.0]), np.array([0.1, 0.2, 0.3])
    p = a * t[:, None] ** 3 + b * t[:, None] ** 2 + c * t[:, None] + 0.4
    assert jerk(p, DT) == pytest.approx(6 * np.linalg.norm(a), rel=1e-6)
    assert jerk(np.ones((10, 3)) * 0.7, DT) == 0.0
    assert math.isnan(jerk(p[:3], DT))  # needs 4 samples


def test_ee_oscillation_of_a_circle_is_its_radius():
    r, k = 0.02, 10
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    circle = np.stack([0.5 + r * np.cos(ang), 0.1 + r * np.sin(ang), np.full(k, 0.9)], axis=1)
    far = np.tile([[3.0, 3.0, 3.0]], (25, 1))  # earlier samples are outside the window
    assert ee_oscillation(np.concatenate([far, circle]), k) == pytest.approx(r)
    assert ee_oscillation(np.tile([[1.0, 2.0, 3.0]], (15, 1))) == 0.0


def test_accel_uniformity_of_a_constant_acceleration_joint_is_zero():
    t = np.arange(30, dtype=float)
    q = np.stack([0.5 * 0.01 * t**2, -0.3 * t, np.full_like(t, 0.2)], axis=1)  # const accel, const vel, still
    assert accel_uniformity(q) == pytest.approx(0.0, abs=1e-20)
    # one joint alternating its acceleration +a / -a: second differences +-2a... variance known
    bump = np.zeros(30)
    bump[::2] = 0.01
    q2 = np.stack([q[:, 0], bump], axis=1)
    alpha = np.diff(bump, n=2)
    assert accel_uniformity(q2) == pytest.approx(alpha.var())
    assert accel_uniformity(q2, scale=DT**-4) == pytest.approx(alpha.var() / DT**4)


def test_path_length_joint_rotation_energy_completion():
    p = np.array([[0, 0, 0], [0.3, 0.4, 0], [0.3, 0.4, 1.0]], float)
    assert path_length(p) == pytest.approx(1.5)
    q = np.array([[0.0, 1.0], [0.5, 0.5], [0.0, 0.7]])
    assert joint_rotation(q) == pytest.approx(0.5 + 0.5 + 0.5 + 0.2)
    tau = np.array([[2.0, -1.0], [1.0, 3.0]])
    qd = np.array([[0.5, 2.0], [-1.0, 1.0]])
    # |2*0.5| + |-1*2| + |1*-1| + |3*1| = 1 + 2 + 1 + 3 (a braking joint spends energy too)
    assert actuator_energy(tau, qd, DT) == pytest.approx(7 * DT)
    assert completion_time(True, 87) == 87 and completion_time(False, 220) is None


def test_ua_in_the_posts_units():
    """A joint whose acceleration alternates +-1 deg/s^2 has U_a = 1 deg^2/s^4 = 1e-3 x 10^3 deg^2/s^4."""
    a = np.deg2rad(1.0) * DT**2  # 1 deg/s^2 as rad/step^2 at the control rate
    q = np.cumsum(np.cumsum(np.tile([a, -a], 20)))[:, None]  # second differences: +-a, mean 0
    assert accel_uniformity(q) == pytest.approx(a**2)
    assert accel_uniformity(q) * UA_POST_UNITS == pytest.approx(1e-3)


def test_bad_arrays_are_named():
    with pytest.raises(ValueError, match=r"eef_pos must have shape \(T, 3\)"):
        jerk(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="joint_pos holds NaN"):
        joint_rotation(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="same shape"):
        actuator_energy(np.zeros((3, 7)), np.zeros((3, 6)))


def test_episode_quality_uses_every_sample_and_nulls_what_it_cannot_compute():
    t = np.arange(6) * DT
    eef = np.stack([t**3, 0 * t, 0 * t], axis=1)
    joints = np.zeros((6, 7))
    q = episode_quality(eef, joints, joints, joints, success=True, steps=5)
    assert q["jerk"] == pytest.approx(6.0) and q["completion_steps"] == 5 and q["energy"] == 0.0
    short = episode_quality(eef[:2], joints[:2], joints[:2], joints[:2], success=False, steps=1)
    assert short["jerk"] is None and short["accel_uniformity"] is None and short["completion_steps"] is None
