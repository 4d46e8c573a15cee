"""Rigid and affine transforms: TRS, quaternions, polar decomposition, dual quaternions.

Conventions used throughout the node library:

- Matrices act on column vectors: ``p' = M @ p`` (``M[:3, 3]`` is the translation).
- Quaternions are stored ``(x, y, z, w)`` (glTF's order), scalar last, and are unit length
  when they describe rotations.
- Every function is vectorized over leading dimensions (``...`` below): ``#J by 4`` quaternions,
  ``#J by 4 by 4`` matrices, and so on.
"""
from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------------------------------------
# Quaternions
# ---------------------------------------------------------------------------------------------

def quat_normalize(q) -> np.ndarray:
    """``...`` by 4 quaternions scaled to unit length (a zero quaternion becomes the identity)."""
    q = np.asarray(q, dtype=np.float64)
    length = np.linalg.norm(q, axis=-1, keepdims=True)
    identity = np.zeros_like(q)
    identity[..., 3] = 1.0
    safe = np.where(length > 0.0, length, 1.0)
    return np.where(length > 0.0, q / safe, identity)


def quat_conjugate(q) -> np.ndarray:
    """``...`` by 4: the conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of ``...`` by 4 quaternions (``b`` is applied first)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]  # views (moveaxis costs more than the math)
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_rotate(q, v) -> np.ndarray:
    """Rotate ``...`` by 3 vectors ``v`` by unit quaternions ``q`` (``...`` by 4)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_matrix(q) -> np.ndarray:
    """``...`` by 3 by 3 rotation matrices of unit quaternions ``q`` (``...`` by 4)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1.0 - 2.0 * (yy + zz)
    m[..., 0, 1] = 2.0 * (xy - wz)
    m[..., 0, 2] = 2.0 * (xz + wy)
    m[..., 1, 0] = 2.0 * (xy + wz)
    m[..., 1, 1] = 1.0 - 2.0 * (xx + zz)
    m[..., 1, 2] = 2.0 * (yz - wx)
    m[..., 2, 0] = 2.0 * (xz - wy)
    m[..., 2, 1] = 2.0 * (yz + wx)
    m[..., 2, 2] = 1.0 - 2.0 * (xx + yy)
    return m


def matrix_to_quat(m) -> np.ndarray:
    """Unit quaternions (``...`` by 4, ``w >= 0``) of ``...`` by 3 by 3 rotation matrices.

    Shepperd's method: each matrix uses the numerically largest of the four candidate
    denominators, so it is accurate for every rotation angle.
    """
    m = np.asarray(m, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    candidates = np.stack([trace, m00, m11, m22], axis=-1)
    choice = np.argmax(candidates, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    # w largest
    s = np.sqrt(np.maximum(1.0 + trace, 1e-300)) * 2.0
    qw = np.stack([(m[..., 2, 1] - m[..., 1, 2]) / s, (m[..., 0, 2] - m[..., 2, 0]) / s,
                   (m[..., 1, 0] - m[..., 0, 1]) / s, 0.25 * s], axis=-1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2.0
    qx = np.stack([0.25 * s, (m[..., 0, 1] + m[..., 1, 0]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s,
                   (m[..., 2, 1] - m[..., 1, 2]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 1e-300)) * 2.0
    qy = np.stack([(m[..., 0, 1] + m[..., 1, 0]) / s, 0.25 * s, (m[..., 1, 2] + m[..., 2, 1]) / s,
                   (m[..., 0, 2] - m[..., 2, 0]) / s], axis=-1)
    s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 1e-300)) * 2.0
    qz = np.stack([(m[..., 0, 2] + m[..., 2, 0]) / s, (m[..., 1, 2] + m[..., 2, 1]) / s, 0.25 * s,
                   (m[..., 1, 0] - m[..., 0, 1]) / s], axis=-1)
    for index, candidate in enumerate((qw, qx, qy, qz)):
        mask = choice == index
        q[mask] = candidate[mask]
    q = quat_normalize(q)
    return np.where(q[..., 3:] < 0.0, -q, q)


def quat_slerp(a, b, t) -> np.ndarray:
    """Spherical interpolation from ``a`` to ``b`` (``...`` by 4 unit quaternions) along the
    shorter arc (``b`` is negated where ``a . b < 0``); ``t`` broadcasts against ``...``.

    Nearly parallel pairs fall back to a normalized linear interpolation.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    close = dot > 0.9995
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    safe = np.where(close, 1.0, sin_theta)
    wa = np.where(close, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(close, t, np.sin(t * theta) / safe)
    return quat_normalize(wa * a + wb * b)


def euler_to_quat(degrees, order: str = "xyz") -> np.ndarray:
    """Quaternions (``...`` by 4) of Euler angles in degrees (``...`` by 3, as x, y, z).

    ``order`` names the axes in the order they are applied: "xyz" rotates about X first, then
    Y, then Z (the matrix is ``Rz @ Ry @ Rx``), Maya's default.
    """
    angles = np.radians(np.asarray(degrees, dtype=np.float64))
    half = 0.5 * angles
    axis_quats = {}
    for k, axis in enumerate("xyz"):
        q = np.zeros(angles.shape[:-1] + (4,))
        q[..., k] = np.sin(half[..., k])
        q[..., 3] = np.cos(half[..., k])
        axis_quats[axis] = q
    result = axis_quats[order[0]]
    for axis in order[1:]:
        result = quat_multiply(axis_quats[axis], result)
    return result


# ---------------------------------------------------------------------------------------------
# Matrices
# ---------------------------------------------------------------------------------------------

def trs_to_matrix(translation, rotation, scale) -> np.ndarray:
    """``...`` by 4 by 4 matrices ``T @ R @ S`` from ``...`` by 3 translations, ``...`` by 4
    unit quaternions and ``...`` by 3 scales (glTF's node transform)."""
    translation = np.asarray(translation, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    r = quat_to_matrix(rotation)
    shape = np.broadcast_shapes(translation.shape[:-1], r.shape[:-2], scale.shape[:-1])
    m = np.zeros(shape + (4, 4))
    m[..., :3, :3] = r * scale[..., None, :]
    m[..., :3, 3] = translation
    m[..., 3, 3] = 1.0
    return m


def translation_matrix(translation) -> np.ndarray:
    """``...`` by 4 by 4 pure translations."""
    translation = np.asarray(translation, dtype=np.float64)
    m = np.zeros(translation.shape[:-1] + (4, 4))
    m[..., [0, 1, 2, 3], [0, 1, 2, 3]] = 1.0
    m[..., :3, 3] = translation
    return m


def polar_decompose(a) -> tuple[np.ndarray, np.ndarray]:
    """Right polar decomposition ``A = R @ S`` of ``...`` by 3 by 3 matrices.

    ``R`` is a rotation (det +1) and ``S`` symmetric (the stretch, applied first). For
    ``det A < 0`` (and for a singular ``A`` whose ``U Vᵀ`` is a reflection) both factors are negated so that ``R`` stays a rotation and ``S`` carries the
    reflection, as ``GfMatrix4d::Factor`` does in UsdSkel. Computed by SVD:
    ``A = U Σ Vᵀ``, ``R = U Vᵀ``, ``S = V Σ Vᵀ``.
    """
    a = np.asarray(a, dtype=np.float64)
    u, sigma, vt = np.linalg.svd(a)
    r = u @ vt
    s = np.swapaxes(vt, -1, -2) @ (sigma[..., :, None] * vt)
    # The sign of det(U Vᵀ), not of det(A): equal where A is invertible, and where A is singular
    # (a joint scaled to 0 to hide it) U Vᵀ may still be a reflection, which must be negated too.
    sign = np.where(np.linalg.det(r) < 0.0, -1.0, 1.0)[..., None, None]
    return r * sign, s * sign


def matrix_to_trs(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Translation (``...`` by 3), rotation (``...`` by 4) and scale (``...`` by 3) of
    ``...`` by 4 by 4 matrices ``T @ R @ S``; a shear, if any, is dropped (the stretch's
    diagonal is kept as the scale)."""
    m = np.asarray(m, dtype=np.float64)
    r, s = polar_decompose(m[..., :3, :3])
    return m[..., :3, 3].copy(), matrix_to_quat(r), np.diagonal(s, axis1=-2, axis2=-1).copy()


def rigid_inverse(m) -> np.ndarray:
    """Inverse of ``...`` by 4 by 4 affine matrices (general 3 by 3 part)."""
    return np.linalg.inv(np.asarray(m, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# Dual quaternions
# ---------------------------------------------------------------------------------------------

def dual_quat_from_rt(rotation, translation) -> tuple[np.ndarray, np.ndarray]:
    """Dual quaternion ``(real, dual)`` (each ``...`` by 4) of the rigid motion "rotate by
    ``rotation`` (unit quaternion) then translate by ``translation`` (``...`` by 3)":
    ``dual = ½ (t, 0) * real``."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    t = np.concatenate([translation, np.zeros(translation.shape[:-1] + (1,))], axis=-1)
    return rotation, 0.5 * quat_multiply(t, rotation)


def dual_quat_transform(real, dual, points) -> np.ndarray:
    """Apply (not necessarily normalized) dual quaternions to ``...`` by 3 ``points``.

    The dual quaternion is normalized first: ``q = real / |real|``, translation
    ``t = 2 Im(dual * conj(real)) / |real|²``; result ``q p q* + t``.
    """
    real = np.asarray(real, dtype=np.float64)
    dual = np.asarray(dual, dtype=np.float64)
    norm2 = np.sum(real * real, axis=-1, keepdims=True)
    translation = 2.0 * quat_multiply(dual, quat_conjugate(real))[..., :3] / norm2
    return quat_rotate(real / np.sqrt(norm2), points) + translation
