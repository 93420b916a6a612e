"""Rotations: axis-angle (rotation vector) <-> unit quaternion <-> rotation matrix, pure numpy.

Conventions, used everywhere in the project that converts rotations:

* a rotation vector ``w`` ``(..., 3)`` (rad) is ``angle * axis`` with ``angle = |w|``; the functions
  here return it with ``angle`` in ``[0, pi]``;
* a quaternion ``q`` ``(..., 4)`` is scalar first, ``(w, x, y, z)`` (MuJoCo's order: ``qpos`` of a free
  joint, ``body_xquat``); robosuite's observations are scalar last (``robot0_eef_quat``), convert with
  ``np.roll(q, 1, axis=-1)``. ``q`` and ``-q`` are the same rotation; the canonical one has ``w >= 0``;
* a rotation matrix ``R`` ``(..., 3, 3)`` maps body to world coordinates (columns: the body axes).

**The near-pi rule.** A rotation by ``pi`` about ``n`` is also the rotation by ``pi`` about ``-n``, so at
``angle = pi`` a rotation vector has two valid values. Every conversion to a rotation vector or a
canonical quaternion here goes through :func:`canonical_quat`: ``w >= 0`` (angle in ``[0, pi]``), and where
``w`` is within ``NEAR_PI_W`` of 0 (``angle`` within ``2 * NEAR_PI_W`` rad of ``pi``, where rounding
decides the sign of ``w``) the axis component of largest magnitude is made positive. Matrices are
converted by Shepperd's method (largest of ``trace``, ``R_00``, ``R_11``, ``R_22`` first), which keeps full
precision near ``pi``, where the antisymmetric part of ``R`` vanishes.

Inputs are broadcast over leading dimensions; outputs are float64.
"""

from __future__ import annotations

import numpy as np

NEAR_PI_W = 1e-9  # |w| below this: the rotation is a half turn up to rounding (see the module docstring)
_SMALL = 1e-12  # |x| of a quaternion below this: first-order formulas (angle ~ 0)


def skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices: ``skew(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2)


def axis_angle_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors ``(..., 3)`` (rad) -> matrices ``(..., 3, 3)``."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    # sin(t)/t and (1 - cos(t))/t^2, by their series below 1e-4 rad (where the quotients lose digits)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    return np.eye(3) + a * k + b * (k @ k)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """The ``(3, 3)`` rotation by ``angle`` (rad) about ``axis`` ``(3,)`` (any length > 0)."""
    axis = np.asarray(axis, dtype=np.float64)
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        raise ValueError("rotation_about: the axis is the zero vector")
    return axis_angle_to_matrix(axis / norm * angle)


def rot_z(angle: float) -> np.ndarray:
    """The ``(3, 3)`` rotation by ``angle`` (rad) about the world z axis (a yaw)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` ``(w, x, y, z)`` -> unit, ``w >= 0``; at a half turn by the near-pi rule."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0.0):
        raise ValueError("canonical_quat: a quaternion is zero")
    q = q / norm
    v = q[..., 1:]
    lead = np.take_along_axis(v, np.argmax(np.abs(v), axis=-1)[..., None], axis=-1)[..., 0]
    sign = np.where(np.abs(q[..., 0]) > NEAR_PI_W, np.sign(q[..., 0]), np.where(lead < 0, -1.0, 1.0))
    return q * sign[..., None]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` ``(w, x, y, z)`` (normalised here) -> matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> canonical quaternions ``(..., 4)`` ``(w, x, y, z)`` (Shepperd)."""
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    # 4 * (each quaternion component times the pivot component), for each choice of pivot
    cand = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, d21, d02, d10], -1),  # pivot w
            np.stack([d21, 1 + m00 - m11 - m22, s01, s02], -1),  # pivot x
            np.stack([d02, s01, 1 - m00 + m11 - m22, s12], -1),  # pivot y
            np.stack([d10, s02, s12, 1 - m00 - m11 + m22], -1),  # pivot z
        ],
        -2,
    )
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    pick = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    return canonical_quat(q)


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` ``(w, x, y, z)`` -> rotation vectors ``(..., 3)``, angle in ``[0, pi]``."""
    q = canonical_quat(q)
    w, v = q[..., 0], q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s > _SMALL, angle / np.where(s > _SMALL, s, 1.0), 2.0 / np.maximum(w, _SMALL))
    return v * scale[..., None]


def axis_angle_to_quat(w: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (rad) -> canonical quaternions ``(..., 4)`` ``(w, x, y, z)``."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)
    half = 0.5 * theta
    small = theta < 1e-4
    sinc = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return canonical_quat(np.concatenate([np.cos(half)[..., None], w * sinc[..., None]], -1))


def matrix_to_axis_angle(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> rotation vectors ``(..., 3)``, angle in ``[0, pi]``."""
    return quat_to_axis_angle(matrix_to_quat(r))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(..., 4)`` ``(w, x, y, z)`` quaternions (``b`` first, then ``a``)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], -1)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """The angle (rad, in ``[0, pi]``) of rotation matrices ``(..., 3, 3)``."""
    return np.linalg.norm(matrix_to_axis_angle(r), axis=-1)
