"""Pose drivers: numbers that describe how a joint is rotated, for pose-space interpolation.

A joint's rotation is measured relative to its rest: with ``R(pose)`` the rotation of the joint
(its world matrix with scale removed), relative to its ``parent`` joint when one is given
(``R_parent^T R_joint``, the local rotation), or in world space otherwise, the driver rotation is
``D = R(rest)^T R(pose)``: the rotation since the rest pose, expressed in the joint's own rest
axes. The rest pose is the one given (a ``rest_pose``), else the bind pose the pose carries
(``Pose.bind_matrices``: a glTF or USD character's, from its skin's inverse bind matrices, or a
procedural skeleton's rest), else the identity (a hand-built pose that knows no bind pose). At
the rest pose every driver is zero.

Modes (``axis`` in the joint's rest axes, normalized):

- ``angle``: the twist angle of ``D`` about ``axis``, in radians, in (-pi, pi]. 1 value.
- ``swing_twist``: ``D = swing * twist`` with ``twist`` about ``axis`` and ``swing`` about an axis
  perpendicular to it; the swing's rotation vector in the basis ``swing_basis(axis)``, then the
  twist angle. 3 values.
- ``quaternion``: the rotation vector of ``D`` (axis times angle, angle in [0, pi]); its length
  is the quaternion (geodesic) distance from rest, and the Euclidean distance between two of
  them approximates the geodesic distance between the rotations. 3 values.
"""
from __future__ import annotations

import numpy as np

MODES = {"angle": 1, "swing_twist": 3, "quaternion": 3}


def rotation_of(matrix) -> np.ndarray:
    """The 3 by 3 rotation of a 4 by 4 (or 3 by 3) matrix, its columns' scale removed.

    Assumes no shear (joint matrices). Column-vector convention.
    """
    m = np.asarray(matrix, dtype=np.float64)[:3, :3]
    norms = np.linalg.norm(m, axis=0)
    if np.any(norms <= 1e-12):
        raise ValueError("joint matrix has a zero-scale axis; its rotation is undefined")
    return m / norms


def quaternion_from_matrix(rotation) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` (w >= 0) of a 3 by 3 rotation matrix."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    else:
        k = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[k, k] - r[i, i] - r[j, j], 1e-300))
        q = np.empty(4)
        q[0] = (r[j, i] - r[i, j]) / s
        q[1 + k] = 0.25 * s
        q[1 + i] = (r[i, k] + r[k, i]) / s
        q[1 + j] = (r[j, k] + r[k, j]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def matrix_from_quaternion(q) -> np.ndarray:
    """3 by 3 rotation matrix of a unit quaternion ``[w, x, y, z]``."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_vector(q) -> np.ndarray:
    """Axis times angle (angle in [0, pi]) of a unit quaternion ``[w, x, y, z]``."""
    q = np.asarray(q, dtype=np.float64)
    if q[0] < 0.0:
        q = -q
    sine = np.linalg.norm(q[1:])
    if sine < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * np.arctan2(sine, q[0]) / sine)


def swing_basis(axis) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit ``axis`` to a right-handed frame ``(b1, b2, axis)``.

    ``b1`` is perpendicular to ``axis`` and to the world axis least aligned with it.
    """
    axis = np.asarray(axis, dtype=np.float64)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    b1 = np.cross(helper, axis)
    b1 /= np.linalg.norm(b1)
    return b1, np.cross(axis, b1)


def swing_twist(q, axis) -> tuple[np.ndarray, float]:
    """Decompose a unit quaternion ``q = swing * twist`` with ``twist`` about unit ``axis``.

    Returns the swing quaternion and the signed twist angle in (-pi, pi].
    """
    q = np.asarray(q, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    projection = float(q[1:] @ axis)
    twist = np.array([q[0], *(projection * axis)])
    norm = np.linalg.norm(twist)
    if norm < 1e-12:  # a half-turn swing: the twist is undefined, take none
        return q.copy(), 0.0
    twist /= norm
    angle = 2.0 * np.arctan2(float(twist[1:] @ axis), twist[0])
    if angle > np.pi:
        angle -= 2.0 * np.pi
    elif angle <= -np.pi:
        angle += 2.0 * np.pi
    conjugate = twist * np.array([1.0, -1.0, -1.0, -1.0])
    return quaternion_multiply(q, conjugate), float(angle)


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions ``[w, x, y, z]``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def rotation_driver(rotation, mode: str, axis=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Driver values (1 or 3, see the module doc) of a 3 by 3 rotation since rest."""
    if mode not in MODES:
        raise ValueError(f"unknown driver mode {mode!r}; expected one of {', '.join(MODES)}")
    q = quaternion_from_matrix(rotation)
    if mode == "quaternion":
        return rotation_vector(q)
    axis = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(axis)
    if not norm > 1e-12:
        raise ValueError(f"driver axis {axis.tolist()} has zero length")
    axis = axis / norm
    swing, angle = swing_twist(q, axis)
    if mode == "angle":
        return np.array([angle])
    b1, b2 = swing_basis(axis)
    vector = rotation_vector(swing)
    return np.array([vector @ b1, vector @ b2, angle])


def joint_rotation(matrices, joint: int, parent: int | None = None, rest_matrices=None) -> np.ndarray:
    """The rotation of a joint since rest, ``D = R(rest)^T R(pose)`` (module doc).

    - ``matrices``: #N by 4 by 4 world matrices of the pose; ``joint``, ``parent``: indices.
    - ``rest_matrices``: #N by 4 by 4 world matrices of the rest pose, or None (identity rest).
    """
    def measured(all_matrices):
        rotation = rotation_of(all_matrices[joint])
        if parent is not None:
            rotation = rotation_of(all_matrices[parent]).T @ rotation
        return rotation

    current = measured(matrices)
    if rest_matrices is None:
        return current
    return measured(rest_matrices).T @ current


def pose_driver(pose, joint: str, mode: str, axis=(0.0, 1.0, 0.0), parent: str | None = None,
                rest_pose=None) -> np.ndarray:
    """Driver values of joint ``joint`` of a ``Pose`` (by name), relative to ``rest_pose``, or to
    the bind pose ``pose`` carries when ``rest_pose`` is None (module doc).

    Raises ``ValueError`` naming the missing joint and the pose's joints when a name is unknown.
    """
    index = _index(pose, joint)
    parent_index = None if parent is None else _index(pose, parent)
    rest = pose.bind_matrices
    if rest_pose is not None:
        rest = _reordered(rest_pose, pose)
    return rotation_driver(joint_rotation(pose.matrices, index, parent_index, rest), mode, axis)


def _index(pose, name: str) -> int:
    try:
        return pose.names.index(name)
    except ValueError:
        shown = ", ".join(pose.names[:12]) + (" ..." if len(pose.names) > 12 else "")
        raise ValueError(f"joint {name!r} is not in the pose (joints: {shown})") from None


def _reordered(rest_pose, pose) -> np.ndarray:
    if rest_pose.names == pose.names:
        return rest_pose.matrices
    lookup = {name: k for k, name in enumerate(rest_pose.names)}
    missing = [name for name in pose.names if name not in lookup]
    if missing:
        raise ValueError(f"rest pose lacks joints {missing[:5]} of the pose")
    return rest_pose.matrices[[lookup[name] for name in pose.names]]
