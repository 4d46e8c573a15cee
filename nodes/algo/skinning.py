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

import types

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
    flat = indices.ravel().astype(np.int64)
    where = int(np.flatnonzero((flat < 0) | (flat >= joint_count))[0])
    return SkinningError(
        f"out of range joint index {int(flat[where])} at vertex {where // indices.shape[1]} "
        f"(influence {where % indices.shape[1]}; {joint_count} joints; {bad} bad vertices)"
    )


# ---------------------------------------------------------------------------------------------
# Linear blend skinning
# ---------------------------------------------------------------------------------------------

def _lbs_body(points, matrices, indices, weights, out):
    joint_count = matrices.shape[0]
    bad = 0
    for v in numba.prange(points.shape[0]):
        px, py, pz = points[v, 0], points[v, 1], points[v, 2]
        x = 0.0
        y = 0.0
        z = 0.0
        for k in range(indices.shape[1]):
            j = np.int64(indices[v, k])
            if j < 0 or j >= joint_count:
                bad += 1
                continue
            w = np.float64(weights[v, k])
            if w == 0.0:
                continue
            x += w * (matrices[j, 0] * px + matrices[j, 1] * py + matrices[j, 2] * pz + matrices[j, 3])
            y += w * (matrices[j, 4] * px + matrices[j, 5] * py + matrices[j, 6] * pz + matrices[j, 7])
            z += w * (matrices[j, 8] * px + matrices[j, 9] * py + matrices[j, 10] * pz + matrices[j, 11])
        out[v, 0] = x
        out[v, 1] = y
        out[v, 2] = z
    return bad


def skin_points_lbs(points, skinning_matrices, indices, weights, parallel=False) -> np.ndarray:
    """Linear blend skinning: ``p' = Σ_k w_k M_{i_k} p``.

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``: #V by N (any integer type; float64 or float32, see :func:`compact_influences`).
    Returns #V by 3 skinned points (world space). ``parallel``: use every numba thread (from 4096
    vertices up; it pays on an idle multi-core machine, but under CPU contention numba's OpenMP
    workers can stall a frame by a scheduler quantum, so it is off by default).
    """
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    out = np.empty_like(points)
    rows = np.ascontiguousarray(matrices[:, :3, :].reshape(-1, 12))
    bad = _lbs_kernels[_threaded(parallel, len(points))](points, rows, indices, weights, out)
    if bad:
        raise _out_of_range(bad, indices, len(matrices))
    return out


def _check_indices(indices, joint_count: int) -> None:
    if indices.size and (indices.min() < 0 or indices.max() >= joint_count):
        raise _out_of_range(1, indices, joint_count)


def skin_points_lbs_reference(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Plain numpy linear blend skinning (same contract as :func:`skin_points_lbs`)."""
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    _check_indices(indices, len(matrices))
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


def _dqs_body(points, dq, stretch, has_stretch, indices, weights, out):
    joint_count = dq.shape[0]
    influence_count = indices.shape[1]
    bad = 0
    for v in numba.prange(points.shape[0]):
        px, py, pz = points[v, 0], points[v, 1], points[v, 2]
        pivot = -1
        best = -1.0
        for k in range(influence_count):
            j = np.int64(indices[v, k])
            if j >= 0 and j < joint_count and (pivot < 0 or weights[v, k] > best):
                best = np.float64(weights[v, k])
                pivot = j
        if pivot < 0:
            bad += 1
            continue
        a0, a1, a2, a3 = dq[pivot, 0], dq[pivot, 1], dq[pivot, 2], dq[pivot, 3]
        r0, r1, r2, r3 = 0.0, 0.0, 0.0, 0.0
        d0, d1, d2, d3 = 0.0, 0.0, 0.0, 0.0
        sx, sy, sz = 0.0, 0.0, 0.0
        for k in range(influence_count):
            j = np.int64(indices[v, k])
            if j < 0 or j >= joint_count:
                bad += 1
                continue
            w = np.float64(weights[v, k])
            if w == 0.0:
                continue
            if has_stretch:
                sx += w * (stretch[j, 0, 0] * px + stretch[j, 0, 1] * py + stretch[j, 0, 2] * pz)
                sy += w * (stretch[j, 1, 0] * px + stretch[j, 1, 1] * py + stretch[j, 1, 2] * pz)
                sz += w * (stretch[j, 2, 0] * px + stretch[j, 2, 1] * py + stretch[j, 2, 2] * pz)
            q0, q1, q2, q3 = dq[j, 0], dq[j, 1], dq[j, 2], dq[j, 3]
            if q0 * a0 + q1 * a1 + q2 * a2 + q3 * a3 < 0.0:
                w = -w
            r0 += w * q0
            r1 += w * q1
            r2 += w * q2
            r3 += w * q3
            d0 += w * dq[j, 4]
            d1 += w * dq[j, 5]
            d2 += w * dq[j, 6]
            d3 += w * dq[j, 7]
        if not has_stretch:
            sx, sy, sz = px, py, pz
        inv2 = 1.0 / (r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3)
        inv = np.sqrt(inv2)
        qx, qy, qz, qw = r0 * inv, r1 * inv, r2 * inv, r3 * inv
        # translation = 2 Im(dual * conj(real)) / |real|^2
        tx = 2.0 * (-d3 * r0 + d0 * r3 - d1 * r2 + d2 * r1) * inv2
        ty = 2.0 * (-d3 * r1 + d1 * r3 - d2 * r0 + d0 * r2) * inv2
        tz = 2.0 * (-d3 * r2 + d2 * r3 - d0 * r1 + d1 * r0) * inv2
        # rotate (sx, sy, sz) by q: s + w c + u x c with c = 2 u x s
        cx = 2.0 * (qy * sz - qz * sy)
        cy = 2.0 * (qz * sx - qx * sz)
        cz = 2.0 * (qx * sy - qy * sx)
        out[v, 0] = sx + qw * cx + (qy * cz - qz * cy) + tx
        out[v, 1] = sy + qw * cy + (qz * cx - qx * cz) + ty
        out[v, 2] = sz + qw * cz + (qx * cy - qy * cx) + tz
    return bad


def _compiled(body, name, parallel):
    """``body`` compiled serial or threaded; a renamed copy, so the two get their own cache files."""
    function = types.FunctionType(body.__code__, body.__globals__, name)
    function.__qualname__ = name
    return numba.njit(parallel=parallel, fastmath=True, cache=True)(function)


_lbs_kernels = {False: _compiled(_lbs_body, "_lbs_serial", False), True: _compiled(_lbs_body, "_lbs_parallel", True)}
_dqs_kernels = {False: _compiled(_dqs_body, "_dqs_serial", False), True: _compiled(_dqs_body, "_dqs_parallel", True)}


def _threaded(parallel, vertex_count) -> bool:
    return bool(parallel) and vertex_count >= 4096 and numba.get_num_threads() > 1


def skin_points_dqs(points, skinning_matrices, indices, weights, parallel=False) -> np.ndarray:
    """Dual quaternion skinning with UsdSkel's choices (see the module docstring).

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``: #V by N (as :func:`skin_points_lbs`). ``parallel`` as :func:`skin_points_lbs`.
    Returns #V by 3 skinned points (world space).
    """
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    real, dual, stretch, has_stretch = dual_quaternion_joints(matrices)
    packed = np.ascontiguousarray(np.concatenate([real, dual], axis=1))
    out = np.empty_like(points)
    bad = _dqs_kernels[_threaded(parallel, len(points))](points, packed, stretch, has_stretch, indices, weights, out)
    if bad:
        raise _out_of_range(bad, indices, len(matrices))
    return out


def skin_points_dqs_reference(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Plain numpy dual quaternion skinning (same contract as :func:`skin_points_dqs`)."""
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    _check_indices(indices, len(matrices))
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


def compact_influences(indices, weights) -> tuple[np.ndarray, np.ndarray]:
    """Bind-time: the joint indices in the smallest integer type that holds them (uint8 up to
    256 joints) and the weights as contiguous float64, read-only. Skinning is memory-bound and
    int64 indices are a third of its traffic. (float32 weights would save another fifth but
    break "the bind pose gives the bind mesh" beyond 1e-7.)"""
    indices = np.asarray(indices)
    top = int(indices.max()) if indices.size else 0
    low = int(indices.min()) if indices.size else 0
    dtype = np.int32 if low < 0 or top >= 65536 else (np.uint16 if top >= 256 else np.uint8)
    compact = np.ascontiguousarray(indices, dtype=dtype), np.array(weights, dtype=np.float64)
    for array in compact:
        array.flags.writeable = False
    return compact


def _as_arrays(points, matrices, indices, weights):
    points = np.ascontiguousarray(points, dtype=np.float64)
    matrices = np.ascontiguousarray(matrices, dtype=np.float64)
    indices = np.asarray(indices)
    indices = np.ascontiguousarray(indices, dtype=indices.dtype if indices.dtype.kind in "iu" else np.int64)
    weights = np.asarray(weights)
    weights = np.ascontiguousarray(weights, dtype=np.float32 if weights.dtype == np.float32 else np.float64)
    _check_shapes(points, matrices, indices, weights)
    return points, matrices, indices, weights


# ---------------------------------------------------------------------------------------------
# Offset curve skinning
# ---------------------------------------------------------------------------------------------

def _offset_curve_body(points, vertices, chains, split, parameters, curve_points, positions, rotations, out):
    for e in numba.prange(vertices.shape[0]):
        v = vertices[e]
        a, b, c = chains[v, 0], chains[v, 1], chains[v, 2]
        u = parameters[v]
        bx, by, bz, bw = rotations[b, 0], rotations[b, 1], rotations[b, 2], rotations[b, 3]
        ax, ay, az, aw = rotations[a, 0], rotations[a, 1], rotations[a, 2], rotations[a, 3]
        if ax * bx + ay * by + az * bz + aw * bw < 0.0:
            ax, ay, az, aw = -ax, -ay, -az, -aw
        if c < 0:  # a segment from a to b
            wa, wb = 1.0 - u, u
            x = wa * positions[a, 0] + wb * positions[b, 0]
            y = wa * positions[a, 1] + wb * positions[b, 1]
            z = wa * positions[a, 2] + wb * positions[b, 2]
            qx, qy, qz, qw = wa * ax + wb * bx, wa * ay + wb * by, wa * az + wb * bz, wa * aw + wb * bw
        else:  # the quadratic through a, b (at t) and c
            t = split[v]
            wa, wb, wc = (1.0 - u) * (1.0 - u), 2.0 * u * (1.0 - u), u * u
            ka, kc, km = (1.0 - t) * (1.0 - t), t * t, 1.0 / (2.0 * t * (1.0 - t))
            mx = (positions[b, 0] - ka * positions[a, 0] - kc * positions[c, 0]) * km
            my = (positions[b, 1] - ka * positions[a, 1] - kc * positions[c, 1]) * km
            mz = (positions[b, 2] - ka * positions[a, 2] - kc * positions[c, 2]) * km
            x = wa * positions[a, 0] + wb * mx + wc * positions[c, 0]
            y = wa * positions[a, 1] + wb * my + wc * positions[c, 1]
            z = wa * positions[a, 2] + wb * mz + wc * positions[c, 2]
            cx, cy, cz, cw = rotations[c, 0], rotations[c, 1], rotations[c, 2], rotations[c, 3]
            if cx * bx + cy * by + cz * bz + cw * bw < 0.0:
                cx, cy, cz, cw = -cx, -cy, -cz, -cw
            qx = wa * ax + wb * bx + wc * cx
            qy = wa * ay + wb * by + wc * cy
            qz = wa * az + wb * bz + wc * cz
            qw = wa * aw + wb * bw + wc * cw
        inverse = 1.0 / np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        qx, qy, qz, qw = qx * inverse, qy * inverse, qz * inverse, qw * inverse
        vx = points[v, 0] - curve_points[v, 0]
        vy = points[v, 1] - curve_points[v, 1]
        vz = points[v, 2] - curve_points[v, 2]
        # rotate (vx, vy, vz) by q: v + w s + u x s with s = 2 u x v
        sx = 2.0 * (qy * vz - qz * vy)
        sy = 2.0 * (qz * vx - qx * vz)
        sz = 2.0 * (qx * vy - qy * vx)
        out[v, 0] = x + vx + qw * sx + (qy * sz - qz * sy)
        out[v, 1] = y + vy + qw * sy + (qz * sx - qx * sz)
        out[v, 2] = z + vz + qw * sz + (qx * sy - qy * sx)


_ocs_kernels = {False: _compiled(_offset_curve_body, "_ocs_serial", False),
                True: _compiled(_offset_curve_body, "_ocs_parallel", True)}


def offset_curve_joints(skinning_matrices, bind_positions) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame joint data of offset curve skinning: #J by 3 posed joint positions (each joint's
    skinning matrix applied to its bind position, in world space) and #J by 4 unit quaternions
    of the rotation parts ``R`` of the matrices (``A = R S``, as for DQS)."""
    matrices = np.asarray(skinning_matrices, dtype=np.float64)
    positions = np.einsum("jik,jk->ji", matrices[:, :3, :3], bind_positions) + matrices[:, :3, 3]
    rotation, _ = polar_decompose(matrices[:, :3, :3])
    return np.ascontiguousarray(positions), np.ascontiguousarray(matrix_to_quat(rotation))


def skin_points_offset_curve(points, skinning_matrices, binding, parallel=False) -> np.ndarray:
    """Offset curve skinning (``../shared/design/PEERS.md``): ``p' = C(u) + Q(u) (p - C0(u))``.

    - ``points``: #V by 3 input points in bind space (the reference mesh, or a correction of it).
    - ``skinning_matrices``: #J by 4 by 4 (as for LBS).
    - ``binding``: an :class:`~nodes.algo.offset_curve.OffsetCurveBinding` (the bind data).

    ``C`` is each vertex's influence curve through the posed joints and ``Q`` the normalized blend
    of the chain joints' rotations (quaternions in the hemisphere of the bending joint's) by the
    curve's Bernstein basis at ``u``; vertices without a chain are skinned by DQS. Returns #V by 3
    points in world space.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    matrices = np.ascontiguousarray(skinning_matrices, dtype=np.float64)
    _check_shapes(points, matrices, np.asarray(binding.indices), np.asarray(binding.weights))
    if binding.chains.size and binding.chains.max() >= len(matrices):
        raise SkinningError(f"the offset curve chains use joint {int(binding.chains.max())} but there are "
                            f"{len(matrices)} skinning matrices: connect the pose of the binding's skeleton")
    out = np.empty_like(points)
    unchained = binding.unchained
    if len(unchained):
        out[unchained] = skin_points_dqs(points[unchained], matrices, *binding.unchained_influences,
                                         parallel=parallel)
    if len(binding.chained):
        positions, rotations = offset_curve_joints(matrices, binding.bind_positions)
        kernel = _ocs_kernels[_threaded(parallel, len(binding.chained))]
        kernel(points, binding.chained, binding.chains, binding.split, binding.parameters, binding.curve_points,
               positions, rotations, out)
    return out


def skin_points_offset_curve_reference(points, skinning_matrices, binding) -> np.ndarray:
    """Plain numpy offset curve skinning (same contract as :func:`skin_points_offset_curve`)."""
    points = np.asarray(points, dtype=np.float64)
    matrices = np.asarray(skinning_matrices, dtype=np.float64)
    out = np.empty_like(points)
    unchained, chained = binding.unchained, binding.chained
    if len(unchained):
        out[unchained] = skin_points_dqs_reference(points[unchained], matrices, binding.indices[unchained],
                                                   binding.weights[unchained])
    positions, rotations = offset_curve_joints(matrices, binding.bind_positions)
    a, b, c = binding.chains[chained].T
    u = binding.parameters[chained][:, None]
    segment = c < 0
    c = np.where(segment, b, c)
    t = np.where(segment, 0.5, binding.split[chained])[:, None]
    pa, pb, pc = positions[a], positions[b], positions[c]
    middle = (pb - (1 - t) ** 2 * pa - t ** 2 * pc) / (2 * t * (1 - t))
    quadratic = np.where(segment[:, None], 0.0, 1.0)
    basis = np.concatenate([(1 - u) ** 2, 2 * u * (1 - u), u ** 2], axis=1) * quadratic
    basis += np.concatenate([1 - u, u, 0 * u], axis=1) * (1 - quadratic)
    curve = basis[:, :1] * pa + basis[:, 1:2] * np.where(segment[:, None], pb, middle) + basis[:, 2:] * pc
    qb = rotations[b]
    flip = lambda q: np.where(np.sum(q * qb, axis=1, keepdims=True) < 0, -q, q)  # noqa: E731
    q = basis[:, :1] * flip(rotations[a]) + basis[:, 1:2] * qb + basis[:, 2:] * flip(rotations[c])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    offsets = points[chained] - binding.curve_points[chained]
    u_part, w_part = q[:, :3], q[:, 3:]
    s = 2.0 * np.cross(u_part, offsets)
    out[chained] = curve + offsets + w_part * s + np.cross(u_part, s)
    return out
