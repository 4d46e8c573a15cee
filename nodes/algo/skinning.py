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
compare against. The kernels read the influences from an :class:`InfluenceLayout` made once at
bind time: vertices grouped by the joints they are weighted to, so each group's loop holds its
joints' data in registers and vectorizes over the group's vertices; the vertices of small groups
(fewer than :data:`GROUPED_MIN`) are skinned one by one, to the same bits.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from rigraph.values import readonly

from .compiled import gather_rows, scatter_rows, serial_and_threaded, task_block, use_threads
from .transforms import dual_quat_from_rt, matrix_to_quat, polar_decompose, quat_multiply, quat_conjugate


#: The floating-point freedom the kernels take: fused multiply-adds, never reordered sums (so a
#: vectorized loop and its scalar remainder give the same bits).
_CONTRACT = {"contract"}


class SkinningError(ValueError):
    """Influences that do not fit the joints (an index out of range, mismatched shapes)."""


def skinning_matrices(pose_world, joint_nodes, inverse_bind) -> np.ndarray:
    """#J by 4 by 4 skinning matrices ``pose_world[joint_nodes[j]] @ inverse_bind[j]``.

    ``pose_world``: #N by 4 by 4 world matrices of every node; ``joint_nodes``: #J indices into
    them; ``inverse_bind``: #J by 4 by 4 (world to joint space at bind time).
    """
    pose_world = np.ascontiguousarray(pose_world, dtype=np.float64)
    joint_nodes = np.ascontiguousarray(joint_nodes, dtype=np.int64)
    inverse_bind = np.ascontiguousarray(inverse_bind, dtype=np.float64)
    if (pose_world.ndim != 3 or pose_world.shape[1:] != (4, 4) or joint_nodes.ndim != 1
            or inverse_bind.shape != (len(joint_nodes), 4, 4)):
        raise SkinningError(f"skinning matrices need #N by 4 by 4 world matrices, #J joint nodes and #J by 4 by 4 "
                            f"inverse bind matrices, got {pose_world.shape}, {joint_nodes.shape} and "
                            f"{inverse_bind.shape}: pass a pose's matrices with the joint_nodes and inverse_bind "
                            f"of one binding")
    out = np.empty((len(joint_nodes), 4, 4))
    if _skinning_matrices_into(pose_world, joint_nodes, inverse_bind, out) >= 0:  # once a frame: compiled
        raise SkinningError(
            f"the binding's joints refer to pose entries from {int(joint_nodes.min())} to {int(joint_nodes.max())}, "
            f"but the pose has {len(pose_world)} matrices: connect the pose of the same file as the binding"
        )
    return out


def skinning_matrices_reference(pose_world, joint_nodes, inverse_bind) -> np.ndarray:
    """Plain numpy :func:`skinning_matrices` (without its checks)."""
    return np.asarray(pose_world, dtype=np.float64)[np.asarray(joint_nodes)] @ np.asarray(inverse_bind, np.float64)


@numba.njit(error_model="numpy", cache=True)
def _skinning_matrices_into(pose_world, joint_nodes, inverse_bind, out) -> int:
    """``out[j] <- pose_world[joint_nodes[j]] @ inverse_bind[j]`` (each entry summed over k in
    order); the first ``j`` whose node is not in ``pose_world``, or -1."""
    nodes = pose_world.shape[0]
    for j in range(joint_nodes.shape[0]):
        node = joint_nodes[j]
        if node < 0 or node >= nodes:
            return j
        for r in range(4):
            a0, a1, a2, a3 = pose_world[node, r, 0], pose_world[node, r, 1], pose_world[node, r, 2], pose_world[node, r, 3]
            for c in range(4):
                out[j, r, c] = (a0 * inverse_bind[j, 0, c] + a1 * inverse_bind[j, 1, c] + a2 * inverse_bind[j, 2, c]
                                + a3 * inverse_bind[j, 3, c])
    return -1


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
# The influence layout (bind-time)
# ---------------------------------------------------------------------------------------------

#: Most vertices per task of the per-frame kernels: a task's vertices belong to one group and
#: are gathered into buffers of this length that stay in the first-level cache.
CHUNK = 512

#: Fewest vertices of a group the grouped kernels take: a task costs about as much as skinning
#: this many vertices one by one (its buffer, its per-joint loops), so smaller groups (painted
#: weights: a few vertices per joint set) are skinned vertex by vertex instead. Measured at 100k
#: vertices, 4 influences: groups of 100 are faster grouped (LBS 0.8 against 1.1 ms, DQS 2.2
#: against 3.4), of 50 even, of 38 slower (DQS 7.7 against 3.4 ms).
GROUPED_MIN = 64


@dataclass(frozen=True, eq=False)
class InfluenceLayout:
    """A skin's influences laid out for the per-frame kernels (bind-time, from
    :func:`influence_layout`).

    Vertices are grouped by the joints they are weighted to (their non-zero weights, in
    ascending joint order) and by their DQS pivot (the joint of their largest weight, the first
    on ties). Within a group every vertex reads the same few joints, so the kernels hold those
    joints' matrices or dual quaternions in registers and run over the group's vertices in
    loops that vectorize, with the weights stored group by group. Groups of fewer than
    :data:`GROUPED_MIN` vertices would spend more on their tasks than they save: their
    vertices ("single") are skinned one by one, each with its own joints.

    - ``vertex_count``: #V; ``order``: #V vertex indices (int32): the grouped vertices, group
      after group and ascending within a group, then the #S single vertices, ascending.
    - ``chunks``: #C + 1 positions in ``order`` where each task starts (a group is one or more
      tasks of at most :data:`CHUNK` vertices; the last entry is #V - #S, where the single
      vertices start); ``chunk_group``: #C the group of each task.
    - ``joints``: #G by K joint indices of each group's slots (K: the most non-zero weights of
      any vertex; -1 past a group's ``widths``); ``pivots``: #G the pivot joint.
    - ``weights``: K by #V - #S: ``weights[k, p]`` is the weight of slot ``k`` of vertex
      ``order[p]``.
    - ``single_joints``, ``single_weights``: #S by K, row ``s`` the joints (in the smallest
      unsigned type that holds them) and weights of vertex ``order[#V - #S + s]``, padded past
      its non-zero weights with its pivot at weight 0, so every vertex runs all K slots and the
      joints take a quarter of the memory traffic of int32; ``single_pivots``: #S.
    - ``low``, ``high``: the smallest and largest joint index of all influences (zero weights
      included), checked against the number of skinning matrices every frame.
    """

    vertex_count: int
    order: np.ndarray
    chunks: np.ndarray
    chunk_group: np.ndarray
    joints: np.ndarray
    widths: np.ndarray
    pivots: np.ndarray
    weights: np.ndarray
    single_joints: np.ndarray
    single_weights: np.ndarray
    single_pivots: np.ndarray
    low: int
    high: int

    def __post_init__(self):
        for name in ("order", "chunks", "chunk_group", "joints", "widths", "pivots", "weights", "single_joints",
                     "single_weights", "single_pivots"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    def __repr__(self):
        return (f"InfluenceLayout({self.vertex_count} vertices: {self.vertex_count - len(self.single_joints)} in "
                f"{len(self.joints)} groups, {len(self.single_joints)} single; up to {self.weights.shape[0]} joints)")


def influence_layout(indices, weights, grouped_min: int = GROUPED_MIN) -> InfluenceLayout:
    """Bind-time: the :class:`InfluenceLayout` of #V by N joint ``indices`` (any integer type)
    and ``weights`` (float64 or float32; zeros are dropped); groups of fewer than
    ``grouped_min`` vertices are laid out as single vertices. The kernels compute with the same
    weights in ascending joint order, so results equal a per-vertex blend up to rounding."""
    indices = np.asarray(indices)
    weights = np.asarray(weights)
    if indices.shape != weights.shape or indices.ndim != 2:
        raise SkinningError(f"influences must be #V by N: indices {indices.shape}, weights {weights.shape}")
    if indices.dtype.kind not in "iu":
        indices = indices.astype(np.int64)
    count, width = indices.shape
    joints = indices.astype(np.int64)
    weights = weights.astype(np.float64)
    low, high = (int(joints.min()), int(joints.max())) if joints.size else (0, -1)
    nonzero = weights != 0.0
    pivot = (joints[np.arange(count), np.argmax(weights, axis=1)] if width else np.full(count, -1, np.int64))
    past = high + 1                                             # sorts after every joint
    slots = np.argsort(np.where(nonzero, joints, past), axis=1, kind="stable")
    used = int(nonzero.sum(axis=1).max()) if count else 0
    slots = slots[:, :used]
    slot_joints = np.where(np.take_along_axis(nonzero, slots, 1), np.take_along_axis(joints, slots, 1), -1)
    slot_weights = np.take_along_axis(weights, slots, 1)        # 0 where a vertex has fewer joints
    keys = np.concatenate([slot_joints, pivot[:, None]], axis=1)
    groups, group_of = np.unique(keys, axis=0, return_inverse=True)
    group_of = group_of.ravel()
    sizes = np.bincount(group_of, minlength=len(groups))
    kept = sizes >= grouped_min
    renumber = np.cumsum(kept) - 1                              # new number of each kept group
    single = ~kept[group_of]
    # grouped vertices by their group, then the single ones by vertex index
    order = np.lexsort((np.arange(count), np.where(single, len(groups), renumber[group_of])))
    groups, sizes = groups[kept], sizes[kept]
    tasks = -(-sizes // CHUNK)                                  # tasks per group
    chunk_group = np.repeat(np.arange(len(groups)), tasks)
    within = np.arange(len(chunk_group)) - np.repeat(np.cumsum(tasks) - tasks, tasks)
    starts = np.repeat(np.cumsum(sizes) - sizes, tasks) + within * CHUNK
    first = count - int(single.sum())
    grouped, singles = order[:first], order[first:]
    padded = np.where(slot_joints[singles] < 0, pivot[singles, None], slot_joints[singles])
    compact = np.int32 if low < 0 or high >= 65536 else (np.uint16 if high >= 256 else np.uint8)
    return InfluenceLayout(
        count, order.astype(np.int32), np.append(starts, first).astype(np.int64), chunk_group.astype(np.int64),
        np.ascontiguousarray(groups[:, :used], dtype=np.int64), (groups[:, :used] >= 0).sum(axis=1).astype(np.int64),
        np.ascontiguousarray(groups[:, used], dtype=np.int64), np.ascontiguousarray(slot_weights[grouped].T),
        np.ascontiguousarray(padded, dtype=compact), np.ascontiguousarray(slot_weights[singles]),
        pivot[singles].astype(np.int32), low, high)


def _checked_layout(points, matrices, indices, weights, layout) -> InfluenceLayout:
    """The layout to skin with (made from the influences when none is given), checked against
    the points and the number of skinning matrices. The kernels index rows 0 to 2 of C-ordered
    float64 points without bounds checks, so anything else is refused here."""
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype != np.float64 or not points.flags.c_contiguous:
        raise SkinningError(f"points must be a contiguous #V by 3 float64 array, got {points.dtype} {points.shape}"
                            f"{'' if points.flags.c_contiguous else ' (not contiguous)'}: pass x, y, z per vertex")
    if layout is None:
        _check_shapes(points, matrices, np.asarray(indices), np.asarray(weights))
        layout = influence_layout(indices, weights)
    elif layout.vertex_count != len(points):
        raise SkinningError(f"the influence layout is for {layout.vertex_count} vertices, the points are "
                            f"{len(points)}: make it from the same binding")
    if matrices.ndim != 3 or matrices.shape[1:] != (4, 4):
        raise SkinningError(f"skinning matrices must be #J by 4 by 4, got {matrices.shape}")
    if layout.vertex_count and (layout.low < 0 or layout.high >= len(matrices)):
        if indices is None:
            raise SkinningError(f"joint indices {layout.low} to {layout.high} but {len(matrices)} joints")
        indices = np.asarray(indices)
        bad = int(np.any((indices < 0) | (indices >= len(matrices)), axis=1).sum())
        raise _out_of_range(bad, indices, len(matrices))
    return layout


# ---------------------------------------------------------------------------------------------
# Linear blend skinning
# ---------------------------------------------------------------------------------------------

@numba.njit(error_model="numpy", inline="always", cache=True)
def _load(points, ordered, order, start, count, buffer):
    """Rows 0, 1, 2 of ``buffer`` <- the x, y, z of vertices ``order[start:start + count]``: from
    ``ordered`` (3 by #V - #S, :func:`ordered_points`), contiguous, or gathered from ``points``
    where ``ordered`` is empty (3 by 0)."""
    if ordered.shape[1] == 0:
        gather_rows(points, order, start, count, buffer)
        return
    x, y, z = ordered[0], ordered[1], ordered[2]
    for i in range(count):
        buffer[0, i] = x[start + i]
        buffer[1, i] = y[start + i]
        buffer[2, i] = z[start + i]


@numba.njit(error_model="numpy", inline="always", cache=True)
def _gather(points, ordered, order, start, count, buffer, first, stop):
    """:func:`_load`, and rows ``first`` to ``stop - 1`` of ``buffer`` <- 0 (the sums)."""
    _load(points, ordered, order, start, count, buffer)
    for row in range(first, stop):
        for i in range(count):
            buffer[row, i] = 0.0


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _lbs_slot(buffer, weights, count, m):
    """Rows 3, 4, 5 of ``buffer`` += ``w (M p)`` for the points in rows 0, 1, 2: one joint's
    12-entry ``m`` (the rows of its 3 by 4 matrix) for a task's vertices."""
    m0, m1, m2, m3, m4, m5, m6, m7, m8, m9, m10, m11 = m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10], m[11]
    px, py, pz, x, y, z = buffer[0], buffer[1], buffer[2], buffer[3], buffer[4], buffer[5]
    for i in range(count):
        w = weights[i]
        a, b, c = px[i], py[i], pz[i]
        x[i] += w * (m0 * a + m1 * b + m2 * c + m3)
        y[i] += w * (m4 * a + m5 * b + m6 * c + m7)
        z[i] += w * (m8 * a + m9 * b + m10 * c + m11)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _lbs_four(buffer, count, weights, start, m):
    """Rows 3, 4, 5 of ``buffer`` <- ``sum_k w_k (M_k p)`` for the points in rows 0, 1, 2 and up to
    four joints' 12-entry ``m`` (4 by 12; zeros past the group's joints, whose weights are zeros
    too; ``weights``: 4 by #V, the task's from ``start``): one pass, the sums in
    :func:`_lbs_slot`'s order."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = (m[0, 0], m[0, 1], m[0, 2], m[0, 3], m[0, 4], m[0, 5],
                                                        m[0, 6], m[0, 7], m[0, 8], m[0, 9], m[0, 10], m[0, 11])
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = (m[1, 0], m[1, 1], m[1, 2], m[1, 3], m[1, 4], m[1, 5],
                                                        m[1, 6], m[1, 7], m[1, 8], m[1, 9], m[1, 10], m[1, 11])
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11 = (m[2, 0], m[2, 1], m[2, 2], m[2, 3], m[2, 4], m[2, 5],
                                                        m[2, 6], m[2, 7], m[2, 8], m[2, 9], m[2, 10], m[2, 11])
    e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11 = (m[3, 0], m[3, 1], m[3, 2], m[3, 3], m[3, 4], m[3, 5],
                                                        m[3, 6], m[3, 7], m[3, 8], m[3, 9], m[3, 10], m[3, 11])
    px, py, pz, x, y, z = buffer[0], buffer[1], buffer[2], buffer[3], buffer[4], buffer[5]
    for i in range(count):
        a, b, c = px[i], py[i], pz[i]
        w = weights[0, start + i]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        sx += w * (a0 * a + a1 * b + a2 * c + a3)
        sy += w * (a4 * a + a5 * b + a6 * c + a7)
        sz += w * (a8 * a + a9 * b + a10 * c + a11)
        w = weights[1, start + i]
        sx += w * (b0 * a + b1 * b + b2 * c + b3)
        sy += w * (b4 * a + b5 * b + b6 * c + b7)
        sz += w * (b8 * a + b9 * b + b10 * c + b11)
        w = weights[2, start + i]
        sx += w * (c0 * a + c1 * b + c2 * c + c3)
        sy += w * (c4 * a + c5 * b + c6 * c + c7)
        sz += w * (c8 * a + c9 * b + c10 * c + c11)
        w = weights[3, start + i]
        sx += w * (e0 * a + e1 * b + e2 * c + e3)
        sy += w * (e4 * a + e5 * b + e6 * c + e7)
        sz += w * (e8 * a + e9 * b + e10 * c + e11)
        x[i], y[i], z[i] = sx, sy, sz


def _lbs_body(points, ordered, rows, order, chunks, chunk_group, joints, widths, weights, out, per_block):
    slots = weights.shape[0]
    tasks = chunk_group.shape[0]
    for block in numba.prange((tasks + per_block - 1) // per_block):
        buffer = np.empty((6, CHUNK))
        matrices = np.empty((4, 12))
        for task in range(block * per_block, min(tasks, (block + 1) * per_block)):
            start = chunks[task]
            count = chunks[task + 1] - start
            group = chunk_group[task]
            if slots == 4:  # one pass (the common case); a slot past the group's joints adds nothing
                _load(points, ordered, order, start, count, buffer)
                matrices[:] = 0.0
                for k in range(widths[group]):
                    matrices[k] = rows[joints[group, k]]
                _lbs_four(buffer, count, weights, start, matrices)
            else:
                _gather(points, ordered, order, start, count, buffer, 3, 6)
                for k in range(widths[group]):
                    _lbs_slot(buffer, weights[k, start:start + count], count, rows[joints[group, k]])
            scatter_rows(buffer, order, start, count, out, 3)


def _lbs_single_body(points, rows, order, first, joints, weights, out):
    """The single vertices (``order[first:]``, their #S by K ``joints`` and ``weights``), one by one."""
    for s in numba.prange(joints.shape[0]):
        v = order[first + s]
        a, b, c = points[v, 0], points[v, 1], points[v, 2]
        x, y, z = 0.0, 0.0, 0.0
        for k in range(joints.shape[1]):
            j = joints[s, k]
            w = weights[s, k]
            x += w * (rows[j, 0] * a + rows[j, 1] * b + rows[j, 2] * c + rows[j, 3])
            y += w * (rows[j, 4] * a + rows[j, 5] * b + rows[j, 6] * c + rows[j, 7])
            z += w * (rows[j, 8] * a + rows[j, 9] * b + rows[j, 10] * c + rows[j, 11])
        out[v, 0] = x
        out[v, 1] = y
        out[v, 2] = z


def skin_points_lbs(points, skinning_matrices, indices, weights, parallel=False, layout=None,
                    ordered=None, ordered_from_these=False) -> np.ndarray:
    """Linear blend skinning: ``p' = Σ_k w_k M_{i_k} p``.

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``: #V by N (any integer type; float64 or float32). ``layout``: their
    :func:`influence_layout`, made once at bind time (made here when not given).
    ``ordered``: :func:`ordered_points` of these very ``points`` and ``layout``, made once where
    the points do not change between calls (a bind mesh), so each task loads its points
    contiguously instead of gathering them (the result is the same bit for bit). They are
    compared with ``points`` at 64 vertices, unless ``ordered_from_these`` says the caller made
    them from these very points and holds both since (the skin node, frame after frame: the
    comparison took 11 us of its 650 us 100k-vertex frame, measured in alternating blocks).
    Returns #V by 3 skinned points (world space). ``parallel``: use every numba thread (from 4096
    vertices up; it pays on an idle multi-core machine, but under CPU contention numba's OpenMP
    workers can stall a frame by a scheduler quantum, so it is off by default).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    matrices = np.ascontiguousarray(skinning_matrices, dtype=np.float64)
    layout = _checked_layout(points, matrices, indices, weights, layout)
    ordered = _checked_ordered(points, layout, ordered, compare=not ordered_from_these)
    out = np.empty_like(points)
    rows = np.ascontiguousarray(matrices[:, :3, :].reshape(-1, 12))
    grouped, single = _parts(layout, parallel)
    if grouped is not None:
        _lbs_kernels[grouped](points, ordered, rows, layout.order, layout.chunks, layout.chunk_group, layout.joints,
                              layout.widths, layout.weights, out, task_block(len(layout.chunk_group), grouped))
    if single is not None:
        _lbs_single_kernels[single](points, rows, layout.order, layout.chunks[-1], layout.single_joints,
                                    layout.single_weights, out)
    return out


def ordered_points(points, layout: InfluenceLayout) -> np.ndarray:
    """Bind-time: the grouped vertices' #V by 3 ``points`` in ``layout``'s order, as a read-only
    3 by #V - #S array of x, y and z rows (``points[layout.order[:#V - #S]].T``), for the
    ``ordered`` argument of :func:`skin_points_lbs` and :func:`skin_points_dqs`."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape != (layout.vertex_count, 3):
        raise SkinningError(f"the influence layout is for {layout.vertex_count} vertices, the points are "
                            f"{points.shape}: make it from the same binding")
    return readonly(np.ascontiguousarray(points[layout.order[:layout.chunks[-1]]].T))


_NOT_ORDERED = readonly(np.zeros((3, 0)))


#: How many grouped vertices (evenly spread, the first and last among them) :func:`_checked_ordered`
#: compares bit for bit: a sanity check against ordered points of another mesh, not a proof.
ORDERED_CHECKS = 64


def _checked_ordered(points, layout, ordered, compare: bool = True) -> np.ndarray:
    """``ordered`` checked against ``layout`` and ``points`` (its shape, and unless ``compare``
    is false the points of :data:`ORDERED_CHECKS` grouped vertices, bit for bit), or an empty 3
    by 0 array (gather instead)."""
    if ordered is None:
        return _NOT_ORDERED
    grouped = int(layout.chunks[-1])
    if (not isinstance(ordered, np.ndarray) or ordered.shape != (3, grouped) or ordered.dtype != np.float64
            or not ordered.flags.c_contiguous):
        raise SkinningError(f"ordered points must be the contiguous 3 by {grouped} float64 array ordered_points makes "
                            f"of this layout, got {getattr(ordered, 'dtype', type(ordered).__name__)} "
                            f"{getattr(ordered, 'shape', '')}")
    if compare and grouped and not _same_bits(points.view(np.int64), ordered.view(np.int64), layout.order,
                                              _ordered_sample(grouped)):
        raise SkinningError("the ordered points were made from other points than these: make them with "
                            "ordered_points(points, layout) of the points you skin")
    return ordered


@lru_cache(maxsize=64)
def _ordered_sample(grouped: int) -> np.ndarray:
    """The distinct positions :func:`_checked_ordered` compares among ``grouped`` vertices."""
    return readonly(np.linspace(0, grouped - 1, min(grouped, ORDERED_CHECKS)).astype(np.int64))


def _same_bits_reference(points, ordered, order, sample) -> bool:
    """Plain numpy :func:`_same_bits` (the bytes of the sampled points, compared)."""
    return ordered[:, sample].T.tobytes() == points[order[sample]].tobytes()


@numba.njit(cache=True)
def _same_bits(points, ordered, order, sample) -> bool:
    """Whether ``ordered[:, p]`` is ``points[order[p]]`` bit for bit (both viewed as int64, so a
    NaN equals itself) at each position ``p`` of ``sample`` (once a frame: compiled)."""
    for p in sample:
        v = order[p]
        if ordered[0, p] != points[v, 0] or ordered[1, p] != points[v, 1] or ordered[2, p] != points[v, 2]:
            return False
    return True


def _parts(layout, parallel):
    """Which builds (threaded or not) skin the grouped and the single vertices of ``layout``
    (None: that part is empty)."""
    single = len(layout.single_joints)
    grouped = layout.vertex_count - single
    return (use_threads(grouped, parallel) if grouped else None, use_threads(single, parallel) if single else None)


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

def dual_quaternion_joints_reference(skinning_matrices):
    """Per-joint DQS data of #J by 4 by 4 skinning matrices (plain numpy: an SVD per joint).

    Returns ``real`` (#J by 4, unit quaternions of ``R``, ``w >= 0``), ``dual`` (#J by 4),
    ``stretch`` (#J by 3 by 3, the ``S`` of ``A = R S``) and ``has_stretch`` (whether any ``S``
    differs from the identity by more than 1e-6).
    """
    matrices = np.asarray(skinning_matrices, dtype=np.float64)
    rotation, stretch = polar_decompose(matrices[:, :3, :3])
    real, dual = dual_quat_from_rt(matrix_to_quat(rotation), matrices[:, :3, 3])
    has_stretch = bool(np.any(np.abs(stretch - np.eye(3)) > 1e-6))
    return real, dual, stretch, has_stretch


@numba.njit(error_model="numpy", inline="always", cache=True)
def _det3(x):
    return (x[0, 0] * (x[1, 1] * x[2, 2] - x[1, 2] * x[2, 1]) - x[0, 1] * (x[1, 0] * x[2, 2] - x[1, 2] * x[2, 0])
            + x[0, 2] * (x[1, 0] * x[2, 1] - x[1, 1] * x[2, 0]))


@numba.njit(error_model="numpy", cache=True)
def _polar(a, r):
    """``r`` <- the rotation ``R`` of the right polar decomposition ``a = R S`` of a 3 by 3 ``a``
    (as :func:`~nodes.algo.transforms.polar_decompose`: for ``det a < 0`` the negated orthogonal
    factor). Higham's scaled Newton iteration ``X <- (g X + X^-T / g) / 2``, quadratically
    convergent; an SVD where ``a`` is close to singular."""
    x = a.copy()
    size = np.sqrt(np.sum(x * x))
    if not abs(_det3(x)) > 1e-9 * size * size * size:
        u, _, vt = np.linalg.svd(np.ascontiguousarray(a))
        r[:, :] = u @ vt
    else:
        cof = np.empty((3, 3))
        for _ in range(64):
            for i in range(3):
                i1, i2 = (i + 1) % 3, (i + 2) % 3
                for k in range(3):
                    k1, k2 = (k + 1) % 3, (k + 2) % 3
                    cof[i, k] = x[i1, k1] * x[i2, k2] - x[i1, k2] * x[i2, k1]  # X^-T = cof / det
            det = x[0, 0] * cof[0, 0] + x[0, 1] * cof[0, 1] + x[0, 2] * cof[0, 2]
            gamma = np.sqrt(np.sqrt(np.sum(cof * cof)) / abs(det) / np.sqrt(np.sum(x * x)))
            change = 0.0
            for i in range(3):
                for k in range(3):
                    value = 0.5 * (gamma * x[i, k] + cof[i, k] / (gamma * det))
                    change = max(change, abs(value - x[i, k]))
                    x[i, k] = value
            if change < 1e-15:
                break
        r[:, :] = x
    if _det3(r) < 0.0:
        r[:, :] = -r


@numba.njit(error_model="numpy", cache=True)
def _dual_quaternion_joints(matrices, packed, stretch):
    """Compiled :func:`dual_quaternion_joints_reference` into ``packed`` (#J by 8: real, dual)
    and ``stretch`` (#J by 3 by 3); returns ``has_stretch``."""
    has_stretch = False
    r = np.empty((3, 3))
    for j in range(matrices.shape[0]):
        a = matrices[j, :3, :3]
        _polar(a, r)
        for i in range(3):  # S = R^T A, symmetrized
            for k in range(3):
                stretch[j, i, k] = r[0, i] * a[0, k] + r[1, i] * a[1, k] + r[2, i] * a[2, k]
        for i in range(3):
            for k in range(i + 1, 3):
                value = 0.5 * (stretch[j, i, k] + stretch[j, k, i])
                stretch[j, i, k] = value
                stretch[j, k, i] = value
        for i in range(3):
            for k in range(3):
                if abs(stretch[j, i, k] - (1.0 if i == k else 0.0)) > 1e-6:
                    has_stretch = True
        # Shepperd's method, as matrix_to_quat: the largest of four denominators
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        if trace >= r[0, 0] and trace >= r[1, 1] and trace >= r[2, 2]:
            s = np.sqrt(max(1.0 + trace, 1e-300)) * 2.0
            qx, qy, qz, qw = (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s
        elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
            s = np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-300)) * 2.0
            qx, qy, qz, qw = 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s
        elif r[1, 1] >= r[2, 2]:
            s = np.sqrt(max(1.0 - r[0, 0] + r[1, 1] - r[2, 2], 1e-300)) * 2.0
            qx, qy, qz, qw = (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s
        else:
            s = np.sqrt(max(1.0 - r[0, 0] - r[1, 1] + r[2, 2], 1e-300)) * 2.0
            qx, qy, qz, qw = (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s
        length = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        sign = -1.0 / length if qw < 0.0 else 1.0 / length
        qx, qy, qz, qw = qx * sign, qy * sign, qz * sign, qw * sign
        tx, ty, tz = matrices[j, 0, 3], matrices[j, 1, 3], matrices[j, 2, 3]
        packed[j, 0], packed[j, 1], packed[j, 2], packed[j, 3] = qx, qy, qz, qw
        # dual = (t, 0) * real / 2
        packed[j, 4] = 0.5 * (tx * qw + ty * qz - tz * qy)
        packed[j, 5] = 0.5 * (-tx * qz + ty * qw + tz * qx)
        packed[j, 6] = 0.5 * (tx * qy - ty * qx + tz * qw)
        packed[j, 7] = 0.5 * (-tx * qx - ty * qy - tz * qz)
    return has_stretch


def dual_quaternion_joints(skinning_matrices):
    """Per-joint DQS data of #J by 4 by 4 skinning matrices, compiled (the same contract as
    :func:`dual_quaternion_joints_reference`, which the tests compare it with): ``real``,
    ``dual``, ``stretch`` and ``has_stretch``."""
    matrices = np.ascontiguousarray(skinning_matrices, dtype=np.float64)
    packed = np.empty((len(matrices), 8))
    stretch = np.empty((len(matrices), 3, 3))
    has_stretch = _dual_quaternion_joints(matrices, packed, stretch)
    return packed[:, :4], packed[:, 4:], stretch, bool(has_stretch)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _dqs_slot(buffer, weights, count, q, s, has_stretch):
    """Rows 3 to 10 of ``buffer`` += ``w q`` (the 8 numbers of one joint's dual quaternion, already
    in the hemisphere of the group's pivot) and, with a stretch, rows 11 to 13 += ``w (S p)``."""
    q0, q1, q2, q3, q4, q5, q6, q7 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7]
    r0, r1, r2, r3, d0, d1, d2, d3 = buffer[3], buffer[4], buffer[5], buffer[6], buffer[7], buffer[8], buffer[9], buffer[10]
    for i in range(count):
        w = weights[i]
        r0[i] += w * q0
        r1[i] += w * q1
        r2[i] += w * q2
        r3[i] += w * q3
        d0[i] += w * q4
        d1[i] += w * q5
        d2[i] += w * q6
        d3[i] += w * q7
    if has_stretch:
        px, py, pz, sx, sy, sz = buffer[0], buffer[1], buffer[2], buffer[11], buffer[12], buffer[13]
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = s[0, 0], s[0, 1], s[0, 2], s[1, 0], s[1, 1], s[1, 2], s[2, 0], s[2, 1], s[2, 2]
        for i in range(count):
            w = weights[i]
            a, b, c = px[i], py[i], pz[i]
            sx[i] += w * (s0 * a + s1 * b + s2 * c)
            sy[i] += w * (s3 * a + s4 * b + s5 * c)
            sz[i] += w * (s6 * a + s7 * b + s8 * c)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", inline="always", cache=True)
def _dq_moved(r0, r1, r2, r3, d0, d1, d2, d3, sx, sy, sz):
    """Point ``(sx, sy, sz)`` moved by the blended dual quaternion ``(r, d)`` (not normalized)."""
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
    return (sx + qw * cx + (qy * cz - qz * cy) + tx, sy + qw * cy + (qz * cx - qx * cz) + ty,
            sz + qw * cz + (qx * cy - qy * cx) + tz)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _dqs_finish(buffer, count, has_stretch, order, start, out):
    """The blended dual quaternions of a task (rows 3 to 10) applied to its (stretched) points."""
    for i in range(count):
        if has_stretch:
            sx, sy, sz = buffer[11, i], buffer[12, i], buffer[13, i]
        else:
            sx, sy, sz = buffer[0, i], buffer[1, i], buffer[2, i]
        buffer[3, i], buffer[4, i], buffer[5, i] = _dq_moved(
            buffer[3, i], buffer[4, i], buffer[5, i], buffer[6, i], buffer[7, i], buffer[8, i], buffer[9, i],
            buffer[10, i], sx, sy, sz)
    scatter_rows(buffer, order, start, count, out, 3)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _dqs_four(buffer, count, weights, start, q):
    """Rows 3 to 5 of ``buffer`` <- the points of rows 0 to 2 moved by the blend of up to four
    joints' dual quaternions (``q``: 4 by 8, already in the pivot's hemisphere, zeros past the
    group's joints, whose weights are zeros too; ``weights``: 4 by #V, the task's from ``start``): one pass holding the blend in registers, with
    the sums in :func:`_dqs_slot`'s order and :func:`_dqs_finish`'s arithmetic (no stretch)."""
    a0, a1, a2, a3, a4, a5, a6, a7 = q[0, 0], q[0, 1], q[0, 2], q[0, 3], q[0, 4], q[0, 5], q[0, 6], q[0, 7]
    b0, b1, b2, b3, b4, b5, b6, b7 = q[1, 0], q[1, 1], q[1, 2], q[1, 3], q[1, 4], q[1, 5], q[1, 6], q[1, 7]
    c0, c1, c2, c3, c4, c5, c6, c7 = q[2, 0], q[2, 1], q[2, 2], q[2, 3], q[2, 4], q[2, 5], q[2, 6], q[2, 7]
    e0, e1, e2, e3, e4, e5, e6, e7 = q[3, 0], q[3, 1], q[3, 2], q[3, 3], q[3, 4], q[3, 5], q[3, 6], q[3, 7]
    px, py, pz, ox, oy, oz = buffer[0], buffer[1], buffer[2], buffer[3], buffer[4], buffer[5]
    for i in range(count):
        u0, u1, u2, u3 = weights[0, start + i], weights[1, start + i], weights[2, start + i], weights[3, start + i]
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
        r3 = 0.0
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        d3 = 0.0
        r0 += u0 * a0
        r1 += u0 * a1
        r2 += u0 * a2
        r3 += u0 * a3
        d0 += u0 * a4
        d1 += u0 * a5
        d2 += u0 * a6
        d3 += u0 * a7
        r0 += u1 * b0
        r1 += u1 * b1
        r2 += u1 * b2
        r3 += u1 * b3
        d0 += u1 * b4
        d1 += u1 * b5
        d2 += u1 * b6
        d3 += u1 * b7
        r0 += u2 * c0
        r1 += u2 * c1
        r2 += u2 * c2
        r3 += u2 * c3
        d0 += u2 * c4
        d1 += u2 * c5
        d2 += u2 * c6
        d3 += u2 * c7
        r0 += u3 * e0
        r1 += u3 * e1
        r2 += u3 * e2
        r3 += u3 * e3
        d0 += u3 * e4
        d1 += u3 * e5
        d2 += u3 * e6
        d3 += u3 * e7
        ox[i], oy[i], oz[i] = _dq_moved(r0, r1, r2, r3, d0, d1, d2, d3, px[i], py[i], pz[i])


def _dqs_body(points, ordered, dq, stretch, has_stretch, order, chunks, chunk_group, joints, widths, pivots, weights,
              out, per_block):
    slots = weights.shape[0]
    tasks = chunk_group.shape[0]
    for block in numba.prange((tasks + per_block - 1) // per_block):
        buffer = np.empty((14, CHUNK))
        signed = np.empty((slots, 8))  # each joint's dual quaternion in the pivot's hemisphere
        for task in range(block * per_block, min(tasks, (block + 1) * per_block)):
            _dqs_task(points, ordered, dq, stretch, has_stretch, order, chunks, chunk_group, joints, widths, pivots,
                      weights, out, task, buffer, signed)


@numba.njit(fastmath=_CONTRACT, error_model="numpy", cache=True)
def _dqs_task(points, ordered, dq, stretch, has_stretch, order, chunks, chunk_group, joints, widths, pivots, weights,
              out, task, buffer, signed):
    """One task of :func:`_dqs_body`, in the block's ``buffer`` (14 by CHUNK) and ``signed``."""
    slots = weights.shape[0]
    start = chunks[task]
    count = chunks[task + 1] - start
    group = chunk_group[task]
    a = dq[pivots[group]]
    signed[:] = 0.0
    for k in range(widths[group]):
        j = joints[group, k]
        sign = -1.0 if dq[j, 0] * a[0] + dq[j, 1] * a[1] + dq[j, 2] * a[2] + dq[j, 3] * a[3] < 0.0 else 1.0
        for e in range(8):
            signed[k, e] = sign * dq[j, e]
    if not has_stretch and slots == 4:
        # one pass (the common case: four joints a vertex, no scale); a slot past the group's
        # joints has a zero weight and a zero quaternion: it adds nothing
        _load(points, ordered, order, start, count, buffer)
        _dqs_four(buffer, count, weights, start, signed)
        scatter_rows(buffer, order, start, count, out, 3)
        return
    _gather(points, ordered, order, start, count, buffer, 3, 14 if has_stretch else 11)
    for k in range(widths[group]):
        _dqs_slot(buffer, weights[k, start:start + count], count, signed[k], stretch[joints[group, k]],
                  has_stretch)
    _dqs_finish(buffer, count, has_stretch, order, start, out)


def _dqs_single_body(points, dq, stretch, has_stretch, order, first, joints, pivots, weights, out):
    """The single vertices (``order[first:]``, their #S by K ``joints`` and ``weights`` and #S
    ``pivots``), one by one."""
    for s in numba.prange(joints.shape[0]):
        v = order[first + s]
        a, b, c = points[v, 0], points[v, 1], points[v, 2]
        pivot = pivots[s]
        r0, r1, r2, r3, d0, d1, d2, d3 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        sx, sy, sz = (0.0, 0.0, 0.0) if has_stretch else (a, b, c)
        for k in range(joints.shape[1]):
            j = joints[s, k]
            w = weights[s, k]
            sign = -1.0 if (dq[j, 0] * dq[pivot, 0] + dq[j, 1] * dq[pivot, 1] + dq[j, 2] * dq[pivot, 2]
                            + dq[j, 3] * dq[pivot, 3]) < 0.0 else 1.0
            r0 += w * (sign * dq[j, 0])
            r1 += w * (sign * dq[j, 1])
            r2 += w * (sign * dq[j, 2])
            r3 += w * (sign * dq[j, 3])
            d0 += w * (sign * dq[j, 4])
            d1 += w * (sign * dq[j, 5])
            d2 += w * (sign * dq[j, 6])
            d3 += w * (sign * dq[j, 7])
            if has_stretch:
                sx += w * (stretch[j, 0, 0] * a + stretch[j, 0, 1] * b + stretch[j, 0, 2] * c)
                sy += w * (stretch[j, 1, 0] * a + stretch[j, 1, 1] * b + stretch[j, 1, 2] * c)
                sz += w * (stretch[j, 2, 0] * a + stretch[j, 2, 1] * b + stretch[j, 2, 2] * c)
        out[v, 0], out[v, 1], out[v, 2] = _dq_moved(r0, r1, r2, r3, d0, d1, d2, d3, sx, sy, sz)


_lbs_kernels = serial_and_threaded(_lbs_body, "_lbs", fastmath=_CONTRACT)
_dqs_kernels = serial_and_threaded(_dqs_body, "_dqs", fastmath=_CONTRACT)
_lbs_single_kernels = serial_and_threaded(_lbs_single_body, "_lbs_single", fastmath=_CONTRACT)
_dqs_single_kernels = serial_and_threaded(_dqs_single_body, "_dqs_single", fastmath=_CONTRACT)


def skin_points_dqs(points, skinning_matrices, indices, weights, parallel=False, layout=None,
                    ordered=None, ordered_from_these=False) -> np.ndarray:
    """Dual quaternion skinning with UsdSkel's choices (see the module docstring).

    ``points``: #V by 3 bind-pose points; ``skinning_matrices``: #J by 4 by 4; ``indices``,
    ``weights``, ``layout``, ``ordered`` and ``parallel`` as :func:`skin_points_lbs`.
    Returns #V by 3 skinned points (world space).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    matrices = np.ascontiguousarray(skinning_matrices, dtype=np.float64)
    layout = _checked_layout(points, matrices, indices, weights, layout)
    ordered = _checked_ordered(points, layout, ordered, compare=not ordered_from_these)
    real, dual, stretch, has_stretch = dual_quaternion_joints(matrices)
    packed = np.ascontiguousarray(np.concatenate([real, dual], axis=1))
    out = np.empty_like(points)
    stretch = np.ascontiguousarray(stretch)
    grouped, single = _parts(layout, parallel)
    if grouped is not None:
        _dqs_kernels[grouped](points, ordered, packed, stretch, has_stretch, layout.order, layout.chunks,
                              layout.chunk_group, layout.joints, layout.widths, layout.pivots, layout.weights, out,
                              task_block(len(layout.chunk_group), grouped))
    if single is not None:
        _dqs_single_kernels[single](points, packed, stretch, has_stretch, layout.order, layout.chunks[-1],
                                    layout.single_joints, layout.single_pivots, layout.single_weights, out)
    return out


def skin_points_dqs_reference(points, skinning_matrices, indices, weights) -> np.ndarray:
    """Plain numpy dual quaternion skinning (same contract as :func:`skin_points_dqs`)."""
    points, matrices, indices, weights = _as_arrays(points, skinning_matrices, indices, weights)
    _check_indices(indices, len(matrices))
    real, dual, stretch, has_stretch = dual_quaternion_joints_reference(matrices)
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


_ocs_kernels = serial_and_threaded(_offset_curve_body, "_ocs", fastmath=True)


def offset_curve_joints(skinning_matrices, bind_positions) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame joint data of offset curve skinning: #J by 3 posed joint positions (each joint's
    skinning matrix applied to its bind position, in world space) and #J by 4 unit quaternions
    of the rotation parts ``R`` of the matrices (``A = R S``, as for DQS)."""
    matrices = np.asarray(skinning_matrices, dtype=np.float64)
    positions = np.einsum("jik,jk->ji", matrices[:, :3, :3], bind_positions) + matrices[:, :3, 3]
    rotation, _ = polar_decompose(matrices[:, :3, :3])
    return np.ascontiguousarray(positions), np.ascontiguousarray(matrix_to_quat(rotation))


def skin_points_offset_curve(points, skinning_matrices, binding, parallel=False, unchained_layout=None) -> np.ndarray:
    """Offset curve skinning (``../shared/design/PEERS.md``): ``p' = C(u) + Q(u) (p - C0(u))``.

    - ``points``: #V by 3 input points in bind space (the reference mesh, or a correction of it).
    - ``skinning_matrices``: #J by 4 by 4 (as for LBS).
    - ``binding``: an :class:`~nodes.algo.offset_curve.OffsetCurveBinding` (the bind data).

    ``C`` is each vertex's influence curve through the posed joints and ``Q`` the normalized blend
    of the chain joints' rotations (quaternions in the hemisphere of the bending joint's) by the
    curve's Bernstein basis at ``u``; vertices without a chain are skinned by DQS
    (``unchained_layout``: the :func:`influence_layout` of their influences, made once at bind
    time; made here when not given). Returns #V by 3 points in world space.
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
                                         parallel=parallel, layout=unchained_layout)
    if len(binding.chained):
        positions, rotations = offset_curve_joints(matrices, binding.bind_positions)
        kernel = _ocs_kernels[use_threads(len(binding.chained), parallel)]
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
