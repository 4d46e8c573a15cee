"""Linear blend and dual quaternion skinning.

Spaces: ``points`` are the mesh at its bind pose, in the space the inverse bind matrices map
from (glTF: the POSITION values; USD: the geomBindTransform applied). A skinning matrix
``M_j = world_j @ inverse_bind_j`` maps a bind-pose point to where joint ``j`` carries it,
in world space, so skinned points come out in world space.

Influences are ``indices`` (#V by N ints into the #J skinning matrices) and ``weights`` (#V by N,
summing to 1 per vertex); zero weights are skipped.

Dual quaternion skinning follows UsdSkel (``UsdSkelSkinPoints`` with ``dualQuaternion``):

- each skinning matrix's 3 by 3 part is split by a right polar decomposition ``A = R S``
  (``S`` symmetric: scale and shear, applied first; ``R`` a rotation);
- the stretches ``S`` are blended linearly (``Σ w S p``), only when some ``S`` differs from the
  identity by more than 1e-6, like UsdSkel;
- the rigid parts ``(R, t)`` become unit dual quaternions and are blended, each one flipped to
  the hemisphere of the vertex's pivot: the influence with the largest weight (the first one
  on ties); the sum is normalized and applied to the blended stretched point.

The numba kernels are the per-frame code; ``*_reference`` are plain numpy versions the tests
compare against.
"""
from __future__ import annotations

import numba
import numpy as np

from .transforms import dual_quat_from_rt, matrix_to_quat, polar_decompose, quat_multiply, quat_conjugate


class SkinningError(ValueError):
    """Influences that do not fit the joints (an index out of range, mismatched shapes)."""


def skinning_matrices(pose_world, joint_nodes, inverse_bind) -> np.ndarray:
    """#J by 4 by 4 skinning matrices ``pose_world[joint_nodes[j]] @ inverse_bind[j]``.

    ``pose_world``: #N by 4 by 4 world matrices of every node; ``joint_nodes``: #J indices into
    them; ``inverse_bind``: #J by 4 by 4 (world to joint space at bind time).
    """
    pose_world = np.asarray(pose_world, dtype=np.float64)
    joint_nodes = np.asarray(joint_nodes, dtype=np.int64)
    if len(joint_nodes) and (joint_nodes.min() < 0 or joint_nodes.max() >= len(pose_world)):
        raise SkinningError(
            f"the binding's joints refer to pose entries up to {int(joint_nodes.max())}, but the pose "
            f"has {len(pose_world)} matrices: connect the pose of the same file as the binding"
        )
    return pose_world[joint_nodes] @ np.asarray(inverse_bind, dtype=np.float64)


def _check_shapes(points, matrices, indices, weights):
    if points.ndim != 2 or points.shape[1] != 3:
        raise SkinningError(f"points must be #V by 3, got {points.shape}")
    if matrices.ndim != 3 or matrices.shape[1:] != (4, 4):
        raise SkinningError(f"skinning matrices must be #J by 4 by 4, got {matrices.shape}")
    if indices.shape != weights.shape or indices.ndim != 2 or len(indices) != len(points):
        raise SkinningError(
            f"influences must be #V by N for {len(points)} points: indices {indices.shape}, weights {weights.shape}"
        )


def _out_of_range(bad, indices, joint_count):
    flat = indices.ravel()
    where = int(np.flatnonzero((flat < 0) | (flat >= joint_count))[0])
    return SkinningError(
        f"out of range joint index {int(flat[where])} at vertex {where // indices.shape[1]} "
        f"(influence {where % indices.shape[1]}; {joint_count} joints; {bad} bad vertices)"
    )


# ---------------------------------------------------------------------------------------------
# Linear blend skinning
# ---------------------------------------------------------------------------------------------

@numba.njit(parallel=True, fastmath=True, cache=True)
def _lbs_kernel(points, matrices, indices, weights, out):
    joint_count = matrices.shape[0]
    bad = 0
    for v in numba.prange(points.shape[0]):
        px, py, pz = points[v, 0], points[v, 1], points[v, 2]
        x = 0.0
        y = 0.0
        z = 0.0
        for k in range(indices.shape[1]):
            w = weights[v, k]
            j = indices[v, k]
            if j < 0 or j >= joint_count:
                bad += 1
                continue
            if w == 0.0:
                continue
            m = matrices[j]
            x += w * (m[0, 0] * px + m[0, 1] * py + m[0, 2] * pz + m[0, 3])
            y += w * (m[1, 0] * px + m[1, 1] * py + m[1, 2] * pz + m[1, 3])
            z += w * (m[2, 0] * px + m[2, 1] * py + m[2, 2] * pz + m[2, 3])
        out[v, 0] = x
        out[v, 1] = y
        out[v, 2] = z
    return bad


def skin_points_lbs(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Linear blend skinning: ``p' = Σ_k w_k M_{i_k} p``.

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``: #V by N. Returns #V by 3 skinned points (world space).
    """
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    out = np.empty_like(points)
    bad = _lbs_kernel(points, matrices, indices, weights, out)
    if bad:
        raise _out_of_range(bad, indices, len(matrices))
    return out


def skin_points_lbs_reference(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Plain numpy linear blend skinning (same contract as :func:`skin_points_lbs`)."""
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    if indices.size and (indices.min() < 0 or indices.max() >= len(matrices)):
        raise _out_of_range(1, indices, len(matrices))
    gathered = matrices[indices]                                   # #V by N by 4 by 4
    moved = np.einsum("vnij,vj->vni", gathered[..., :3, :3], points) + gathered[..., :3, 3]
    return np.einsum("vn,vni->vi", weights, moved)


# ---------------------------------------------------------------------------------------------
# Dual quaternion skinning
# ---------------------------------------------------------------------------------------------

def dual_quaternion_joints(skinning_matrices):
    """Per-joint DQS data of #J by 4 by 4 skinning matrices.

    Returns ``real`` (#J by 4, unit quaternions of ``R``), ``dual`` (#J by 4), ``stretch``
    (#J by 3 by 3, the ``S`` of ``A = R S``) and ``has_stretch`` (whether any ``S`` differs from
    the identity by more than 1e-6).
    """
    matrices = np.asarray(skinning_matrices, dtype=np.float64)
    rotation, stretch = polar_decompose(matrices[:, :3, :3])
    real, dual = dual_quat_from_rt(matrix_to_quat(rotation), matrices[:, :3, 3])
    has_stretch = bool(np.any(np.abs(stretch - np.eye(3)) > 1e-6))
    return real, dual, stretch, has_stretch


@numba.njit(parallel=True, fastmath=True, cache=True)
def _dqs_kernel(points, real, dual, stretch, has_stretch, indices, weights, out):
    joint_count = real.shape[0]
    influence_count = indices.shape[1]
    bad = 0
    for v in numba.prange(points.shape[0]):
        px, py, pz = points[v, 0], points[v, 1], points[v, 2]
        pivot = -1
        best = -1.0
        for k in range(influence_count):
            j = indices[v, k]
            if j >= 0 and j < joint_count and (pivot < 0 or weights[v, k] > best):
                best = weights[v, k]
                pivot = j
        if pivot < 0:
            bad += 1
            continue
        r0, r1, r2, r3 = 0.0, 0.0, 0.0, 0.0
        d0, d1, d2, d3 = 0.0, 0.0, 0.0, 0.0
        sx, sy, sz = 0.0, 0.0, 0.0
        for k in range(influence_count):
            j = indices[v, k]
            if j < 0 or j >= joint_count:
                bad += 1
                continue
            w = weights[v, k]
            if w == 0.0:
                continue
            if has_stretch:
                s = stretch[j]
                sx += w * (s[0, 0] * px + s[0, 1] * py + s[0, 2] * pz)
                sy += w * (s[1, 0] * px + s[1, 1] * py + s[1, 2] * pz)
                sz += w * (s[2, 0] * px + s[2, 1] * py + s[2, 2] * pz)
            dot = (real[j, 0] * real[pivot, 0] + real[j, 1] * real[pivot, 1]
                   + real[j, 2] * real[pivot, 2] + real[j, 3] * real[pivot, 3])
            if dot < 0.0:
                w = -w
            r0 += w * real[j, 0]
            r1 += w * real[j, 1]
            r2 += w * real[j, 2]
            r3 += w * real[j, 3]
            d0 += w * dual[j, 0]
            d1 += w * dual[j, 1]
            d2 += w * dual[j, 2]
            d3 += w * dual[j, 3]
        if not has_stretch:
            sx, sy, sz = px, py, pz
        norm2 = r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3
        inv = 1.0 / np.sqrt(norm2)
        qx, qy, qz, qw = r0 * inv, r1 * inv, r2 * inv, r3 * inv
        # translation = 2 Im(dual * conj(real)) / |real|^2
        tx = 2.0 * (-d3 * r0 + d0 * r3 - d1 * r2 + d2 * r1) / norm2
        ty = 2.0 * (-d3 * r1 + d1 * r3 - d2 * r0 + d0 * r2) / norm2
        tz = 2.0 * (-d3 * r2 + d2 * r3 - d0 * r1 + d1 * r0) / norm2
        # rotate (sx, sy, sz) by q: v + w t + u x t with t = 2 u x v
        cx = 2.0 * (qy * sz - qz * sy)
        cy = 2.0 * (qz * sx - qx * sz)
        cz = 2.0 * (qx * sy - qy * sx)
        out[v, 0] = sx + qw * cx + (qy * cz - qz * cy) + tx
        out[v, 1] = sy + qw * cy + (qz * cx - qx * cz) + ty
        out[v, 2] = sz + qw * cz + (qx * cy - qy * cx) + tz
    return bad


def skin_points_dqs(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Dual quaternion skinning with UsdSkel's choices (see the module docstring).

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``: #V by N. Returns #V by 3 skinned points (world space).
    """
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    real, dual, stretch, has_stretch = dual_quaternion_joints(matrices)
    out = np.empty_like(points)
    bad = _dqs_kernel(points, real, dual, stretch, has_stretch, indices, weights, out)
    if bad:
        raise _out_of_range(bad, indices, len(matrices))
    return out


def skin_points_dqs_reference(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Plain numpy dual quaternion skinning (same contract as :func:`skin_points_dqs`)."""
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    if indices.size and (indices.min() < 0 or indices.max() >= len(matrices)):
        raise _out_of_range(1, indices, len(matrices))
    real, dual, stretch, has_stretch = dual_quaternion_joints(matrices)
    pivot = indices[np.arange(len(indices)), np.argmax(weights, axis=1)]
    sign = np.where(np.sum(real[indices] * real[pivot][:, None, :], axis=-1) < 0.0, -1.0, 1.0)
    signed = weights * sign                                            # #V by N
    blend_real = np.einsum("vn,vnk->vk", signed, real[indices])
    blend_dual = np.einsum("vn,vnk->vk", signed, dual[indices])
    if has_stretch:
        stretched = np.einsum("vn,vnij,vj->vi", weights, stretch[indices], points)
    else:
        stretched = points
    norm2 = np.sum(blend_real * blend_real, axis=1, keepdims=True)
    translation = 2.0 * quat_multiply(blend_dual, quat_conjugate(blend_real))[:, :3] / norm2
    q = blend_real / np.sqrt(norm2)
    u, w = q[:, :3], q[:, 3:]
    c = 2.0 * np.cross(u, stretched)
    return stretched + w * c + np.cross(u, c) + translation


def _as_arrays(points, matrices, indices, weights):
    points = np.ascontiguousarray(points, dtype=np.float64)
    matrices = np.ascontiguousarray(matrices, dtype=np.float64)
    indices = np.ascontiguousarray(indices, dtype=np.int64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    _check_shapes(points, matrices, indices, weights)
    return points, matrices, indices, weights
