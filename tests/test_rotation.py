"""wam.core.rotation: round trips, agreement with MuJoCo's and robosuite's own conversions, the near-pi
rule."""

import mujoco
import numpy as np
import pytest

from wam.core.rotation import (
    NEAR_PI_W,
    axis_angle_to_matrix,
    axis_angle_to_quat,
    canonical_quat,
    matrix_to_axis_angle,
    matrix_to_quat,
    quat_multiply,
    quat_to_axis_angle,
    quat_to_matrix,
    rot_z,
    rotation_about,
    rotation_angle,
)


def random_rotvecs(n: int, seed: int = 0, max_angle: float = np.pi) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def test_round_trips_over_random_rotations():
    w = random_rotvecs(2000)
    r = axis_angle_to_matrix(w)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(r), w, atol=1e-9)
    q = axis_angle_to_quat(w)
    np.testing.assert_allclose(quat_to_axis_angle(q), w, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat(r), q, atol=1e-12)
    assert np.all(q[:, 0] >= 0.0)


def test_agrees_with_mujoco():
    """MuJoCo's mju_quat2Mat / mju_mat2Quat / mju_quat2Vel (the simulator's own conversions)."""
    for w in random_rotvecs(200, seed=1):
        q = axis_angle_to_quat(w)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        np.testing.assert_allclose(quat_to_matrix(q), mat.reshape(3, 3), atol=1e-12)
        back = np.zeros(4)
        mujoco.mju_mat2Quat(back, mat)
        np.testing.assert_allclose(canonical_quat(back), q, atol=1e-9)
        vel = np.zeros(3)
        mujoco.mju_quat2Vel(vel, q, 1.0)
        np.testing.assert_allclose(quat_to_axis_angle(q), vel, atol=1e-12)


def test_robosuite_state_convention_is_the_same_for_canonical_quaternions():
    """The eef state's axis-angle comes from robosuite's quat2axisangle (x, y, z, w order): equal here
    wherever w >= 0, i.e. for every canonical quaternion."""
    from robosuite.utils.transform_utils import quat2axisangle

    for w in random_rotvecs(200, seed=2):
        q = axis_angle_to_quat(w)
        np.testing.assert_allclose(quat2axisangle(np.roll(q, -1)), w, atol=1e-7)


def test_small_angles_keep_full_precision():
    for angle in (0.0, 1e-14, 1e-9, 1e-6, 1e-5, 2e-4):
        w = np.array([0.6, -0.8, 0.0]) * angle
        r = axis_angle_to_matrix(w)
        np.testing.assert_allclose(matrix_to_axis_angle(r), w, atol=1e-15, rtol=1e-8)
        np.testing.assert_allclose(quat_to_axis_angle(axis_angle_to_quat(w)), w, atol=1e-18, rtol=1e-10)
    np.testing.assert_allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("gap", [1e-3, 1e-5, 1e-7])
def test_near_pi_keeps_the_sign_of_the_axis(gap):
    """Just below a half turn the rotation vector is unique; the conversions must not flip it."""
    axis = np.array([0.3, -0.5, 0.81])
    axis /= np.linalg.norm(axis)
    for s in (1.0, -1.0):
        w = s * axis * (np.pi - gap)
        r = axis_angle_to_matrix(w)
        np.testing.assert_allclose(matrix_to_axis_angle(r), w, atol=1e-9)
        np.testing.assert_allclose(quat_to_axis_angle(axis_angle_to_quat(w)), w, atol=1e-12)


def test_exact_half_turn_follows_the_near_pi_rule():
    """At pi, n and -n are the same rotation: the result has its largest axis component positive,
    whichever sign it came in with, from a matrix or a quaternion."""
    for axis in ([0.0, 0.0, 1.0], [0.3, -0.9, 0.2], [-0.8, 0.1, 0.5], [1.0, 1.0, 0.0]):
        n = np.asarray(axis) / np.linalg.norm(axis)
        want = n if n[np.argmax(np.abs(n))] > 0 else -n
        for s in (1.0, -1.0):
            got = matrix_to_axis_angle(axis_angle_to_matrix(s * n * np.pi))
            np.testing.assert_allclose(got, want * np.pi, atol=1e-9)
            q = np.array([0.0, *(s * n)])
            np.testing.assert_allclose(quat_to_axis_angle(q), want * np.pi, atol=1e-12)
            q[0] = 0.5 * NEAR_PI_W  # rounding-level w of either sign: still the rule
            np.testing.assert_allclose(quat_to_axis_angle(q), want * np.pi, atol=1e-8)
            q[0] = -0.5 * NEAR_PI_W
            np.testing.assert_allclose(quat_to_axis_angle(q), want * np.pi, atol=1e-8)
    np.testing.assert_allclose(matrix_to_axis_angle(np.diag([-1.0, -1.0, 1.0])), [0.0, 0.0, np.pi])


def test_composition_and_helpers():
    a, b = random_rotvecs(2, seed=3)
    qa, qb = axis_angle_to_quat(a), axis_angle_to_quat(b)
    np.testing.assert_allclose(
        quat_to_matrix(quat_multiply(qa, qb)), axis_angle_to_matrix(a) @ axis_angle_to_matrix(b), atol=1e-12
    )
    np.testing.assert_allclose(rot_z(0.7), axis_angle_to_matrix([0.0, 0.0, 0.7]), atol=1e-15)
    np.testing.assert_allclose(rotation_about([0.0, 2.0, 0.0], -0.4), axis_angle_to_matrix([0, -0.4, 0]))
    assert rotation_angle(rot_z(-2.5)) == pytest.approx(2.5)
    assert rotation_angle(rot_z(4.0)) == pytest.approx(2 * np.pi - 4.0)
    with pytest.raises(ValueError, match="zero"):
        rotation_about(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="zero"):
        canonical_quat(np.zeros(4))
