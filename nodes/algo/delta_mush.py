"""Delta mush (Mancewicz, Derksen, Rijpkema and Wilson, DreamWorks Animation, SIGGRAPH 2014
talk), as ``../shared/design/PEERS.md`` pins it.

Smoothing the skinned mesh removes its folds and creases but also its detail; delta mush stores
that detail once, as each vertex's offset from the smoothed reference expressed in a local frame,
and adds it back onto the smoothed deformed mesh every frame.

Everything happens on the *welded* surface (:mod:`nodes.algo.topology`): the copies of one point
that glTF exporters write along UV and normal seams are one point, so the seams smooth together
and stay closed; results are spread back to every copy. Spaces: the reference (bind) mesh and the
deformed input share one space (world space for the nodes).

- Smoothing ``S(X)``: ``iterations`` steps of ``x_i <- x_i + step (mean of x_j over the one-ring
  - x_i)``, all points at once (each step reads the previous one); a boundary point averages its
  boundary neighbours only; a point without neighbours stays.
- Frame of a smoothed point ``i``: ``n_i`` the area-weighted vertex normal (the sum of its faces'
  edge cross products, normalized); ``t_i`` the direction to its first one-ring neighbour (in
  ascending welded index; *the page's choice*) projected onto the plane perpendicular to
  ``n_i``; ``b_i = n_i x t_i``. Where that projection vanishes the next neighbour is used, and
  where every one does (or the point has no area around it) the world axes stand in.
- Bind: ``delta_i = F0_i^T (p0_i - S(P0)_i)`` (``F`` the 3 by 3 matrix of columns ``t, b, n``).
  Deform: ``p'_i = S(P)_i + F_i delta_i``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np

from rigraph.values import readonly

from .compiled import bound_points, serial_and_threaded, use_threads
from .topology import SurfaceTopology, weld_surface


@dataclass(frozen=True, eq=False)
class DeltaMushBinding:
    """Delta mush's bind data on its reference mesh.

    - ``topology``: the reference's welded surface (#V vertices, #W welded points).
    - ``smooth_indptr``, ``smooth_indices``: CSR (#W + 1, int32) of the points each welded point
      averages (its one-ring; a boundary point's boundary neighbours only).
    - ``ring_indptr``, ``ring_indices``: CSR (int32) of the full one-ring, ascending (for the
      tangents); ``faces``: #F' by 3 welded corners of the faces with area (int32);
      ``face_indptr``, ``face_indices``: CSR of the faces around each welded point.
    - ``deltas``: #W by 3 the rest offsets in the smoothed reference's frames.
    - ``iterations``, ``step``: the smoothing.
    """

    topology: SurfaceTopology
    smooth_indptr: np.ndarray
    smooth_indices: np.ndarray
    ring_indptr: np.ndarray
    ring_indices: np.ndarray
    faces: np.ndarray
    face_indptr: np.ndarray
    face_indices: np.ndarray
    deltas: np.ndarray
    iterations: int
    step: float

    def __post_init__(self):
        for name in ("smooth_indptr", "smooth_indices", "ring_indptr", "ring_indices", "faces", "face_indptr",
                     "face_indices", "deltas"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    @property
    def vertex_count(self) -> int:
        return self.topology.vertex_count

    def __repr__(self):
        return (f"DeltaMushBinding({self.topology.vertex_count} vertices on {self.topology.welded_count} welded "
                f"points, {self.iterations} iterations of step {self.step:g})")


def smoothing_neighbours(topology: SurfaceTopology) -> tuple[np.ndarray, np.ndarray]:
    """CSR (indptr #W + 1, indices) of the points each welded point averages: its one-ring, or
    for a boundary point its boundary neighbours only."""
    rows = np.repeat(np.arange(topology.welded_count), np.diff(topology.neighbors_indptr))
    columns = topology.neighbors
    keep = ~topology.boundary[rows] | topology.boundary[columns]
    counts = np.bincount(rows[keep], minlength=topology.welded_count)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), columns[keep].astype(np.int32)


def _smooth_step(x, indptr, indices, step, out):
    for i in numba.prange(x.shape[0]):
        start, stop = indptr[i], indptr[i + 1]
        if stop == start:
            out[i, 0], out[i, 1], out[i, 2] = x[i, 0], x[i, 1], x[i, 2]
            continue
        mx, my, mz = 0.0, 0.0, 0.0
        for e in range(start, stop):
            j = indices[e]
            mx += x[j, 0]
            my += x[j, 1]
            mz += x[j, 2]
        inverse = 1.0 / (stop - start)
        out[i, 0] = x[i, 0] + step * (mx * inverse - x[i, 0])
        out[i, 1] = x[i, 1] + step * (my * inverse - x[i, 1])
        out[i, 2] = x[i, 2] + step * (mz * inverse - x[i, 2])


def _face_cross_body(x, faces, out):
    for f in numba.prange(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ux, uy, uz = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
        vx, vy, vz = x[c, 0] - x[a, 0], x[c, 1] - x[a, 1], x[c, 2] - x[a, 2]
        out[f, 0] = uy * vz - uz * vy
        out[f, 1] = uz * vx - ux * vz
        out[f, 2] = ux * vy - uy * vx


@numba.njit(error_model="numpy", inline="always", cache=True)
def _first_frame(i, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices):
    """t and n of welded point ``i`` from its first neighbour, and whether that frame is usable
    (the point has area around it and the neighbour is not along the normal); straight-line code,
    which keeps the loop over points fast."""
    nx, ny, nz = 0.0, 0.0, 0.0
    for e in range(face_indptr[i], face_indptr[i + 1]):
        f = face_indices[e]
        nx += crosses[f, 0]
        ny += crosses[f, 1]
        nz += crosses[f, 2]
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / length, ny / length, nz / length
    j = ring_indices[min(ring_indptr[i], ring_indices.shape[0] - 1)]
    dx, dy, dz = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1], x[j, 2] - x[i, 2]
    along = dx * nx + dy * ny + dz * nz
    px, py, pz = dx - along * nx, dy - along * ny, dz - along * nz
    size = math.sqrt(px * px + py * py + pz * pz)
    usable = length > 0.0 and ring_indptr[i + 1] > ring_indptr[i] and size > 1e-12 * math.sqrt(dx * dx + dy * dy + dz * dz)
    return px / size, py / size, pz / size, nx, ny, nz, usable


@numba.njit(error_model="numpy", cache=True)
def _frame_at(i, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices):
    """The frame of welded point ``i`` in full (see the module docstring): t and n, the next
    neighbours tried where the first one lies along the normal, the world axes where none does."""
    tx, ty, tz, nx, ny, nz, usable = _first_frame(i, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices)
    if usable:
        return tx, ty, tz, nx, ny, nz
    if nx == nx and ring_indptr[i + 1] > ring_indptr[i]:  # the normal exists (not 0 / 0)
        for e in range(ring_indptr[i] + 1, ring_indptr[i + 1]):
            j = ring_indices[e]
            dx, dy, dz = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1], x[j, 2] - x[i, 2]
            along = dx * nx + dy * ny + dz * nz
            px, py, pz = dx - along * nx, dy - along * ny, dz - along * nz
            size = math.sqrt(px * px + py * py + pz * pz)
            if size > 1e-12 * math.sqrt(dx * dx + dy * dy + dz * dz):
                return px / size, py / size, pz / size, nx, ny, nz
    return 1.0, 0.0, 0.0, 0.0, 0.0, 1.0  # no area or no usable neighbour: the world axes


def _write_frame(i, tx, ty, tz, nx, ny, nz, out):
    out[i, 0, 0], out[i, 1, 0], out[i, 2, 0] = tx, ty, tz
    out[i, 0, 1], out[i, 1, 1], out[i, 2, 1] = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    out[i, 0, 2], out[i, 1, 2], out[i, 2, 2] = nx, ny, nz


_write_frame_compiled = numba.njit(inline="always", cache=True)(_write_frame)


def _frames_body(x, crosses, face_indptr, face_indices, ring_indptr, ring_indices, out):
    """#W by 3 by 3 frames: columns t, b = n x t, n."""
    for i in numba.prange(x.shape[0]):
        tx, ty, tz, nx, ny, nz = _frame_at(i, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices)
        _write_frame_compiled(i, tx, ty, tz, nx, ny, nz, out)


def _rebuild_point(i, x, tx, ty, tz, nx, ny, nz, deltas, out):
    bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    d0, d1, d2 = deltas[i, 0], deltas[i, 1], deltas[i, 2]
    out[i, 0] = x[i, 0] + tx * d0 + bx * d1 + nx * d2
    out[i, 1] = x[i, 1] + ty * d0 + by * d1 + ny * d2
    out[i, 2] = x[i, 2] + tz * d0 + bz * d1 + nz * d2


_rebuild_point_compiled = numba.njit(inline="always", cache=True)(_rebuild_point)


def _rebuild_body(x, crosses, face_indptr, face_indices, ring_indptr, ring_indices, deltas, out, unusable):
    """``S(P)_i + F_i delta_i`` for every welded point whose first-neighbour frame is usable; the
    others are marked in ``unusable`` for :func:`_rebuild_rest`."""
    for i in numba.prange(x.shape[0]):
        tx, ty, tz, nx, ny, nz, usable = _first_frame(i, x, crosses, face_indptr, face_indices, ring_indptr,
                                                      ring_indices)
        unusable[i] = not usable
        _rebuild_point_compiled(i, x, tx, ty, tz, nx, ny, nz, deltas, out)


@numba.njit(error_model="numpy", cache=True)
def _rebuild_rest(points, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices, deltas, out):
    for i in points:
        tx, ty, tz, nx, ny, nz = _frame_at(i, x, crosses, face_indptr, face_indices, ring_indptr, ring_indices)
        _rebuild_point_compiled(i, x, tx, ty, tz, nx, ny, nz, deltas, out)


_smooth_kernels = serial_and_threaded(_smooth_step, "_mush_smooth")
_cross_kernels = serial_and_threaded(_face_cross_body, "_mush_cross")
_frame_kernels = serial_and_threaded(_frames_body, "_mush_frames")
_rebuild_kernels = serial_and_threaded(_rebuild_body, "_mush_rebuild")


def smooth_points(points, indptr, indices, iterations: int, step: float, threaded: bool = False) -> np.ndarray:
    """``S(X)``: #W by 3 ``points`` after ``iterations`` smoothing steps over the CSR neighbours."""
    kernel = _smooth_kernels[threaded]
    x = np.array(points, dtype=np.float64, order="C")
    scratch = np.empty_like(x)
    for _ in range(int(iterations)):
        kernel(x, indptr, indices, float(step), scratch)
        x, scratch = scratch, x
    return x


def _face_crosses(binding: DeltaMushBinding, points, threaded: bool) -> np.ndarray:
    crosses = np.empty((len(binding.faces), 3))
    _cross_kernels[threaded](points, binding.faces, crosses)
    return crosses


def point_frames(binding: DeltaMushBinding, points, threaded: bool = False) -> np.ndarray:
    """#W by 3 by 3 frames (columns t, b, n) of #W by 3 welded ``points``."""
    frames = np.empty((len(points), 3, 3))
    _frame_kernels[threaded](points, _face_crosses(binding, points, threaded), binding.face_indptr,
                             binding.face_indices, binding.ring_indptr, binding.ring_indices, frames)
    return frames


def bind_delta_mush(points, faces, iterations: int = 10, step: float = 0.5,
                    topology: SurfaceTopology | None = None) -> DeltaMushBinding:
    """Bind delta mush on the reference mesh: #V by 3 ``points``, #F by 3 ``faces`` (bind space).

    ``topology`` may pass the mesh's :func:`~nodes.algo.topology.weld_surface` when the caller
    has it already.
    """
    if int(iterations) < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if not 0.0 < float(step) <= 1.0:
        raise ValueError(f"step must be in (0, 1], got {step}")
    topology = weld_surface(points, faces) if topology is None else topology
    smooth_indptr, smooth_indices = smoothing_neighbours(topology)
    proper = topology.faces[topology.proper].astype(np.int32)
    binding = DeltaMushBinding(
        topology, smooth_indptr, smooth_indices, topology.neighbors_indptr.astype(np.int32),
        topology.neighbors.astype(np.int32), np.ascontiguousarray(proper),
        topology.vertex_faces_indptr.astype(np.int32), _proper_face_numbers(topology), np.zeros((0, 3)),
        int(iterations), float(step))
    rest = np.ascontiguousarray(np.asarray(points, dtype=np.float64)[topology.representatives])
    smoothed = smooth_points(rest, smooth_indptr, smooth_indices, iterations, step)
    frames = point_frames(binding, smoothed)
    deltas = np.einsum("wji,wj->wi", frames, rest - smoothed)  # F^T (p0 - S(P0))
    return dataclasses.replace(binding, deltas=np.ascontiguousarray(deltas))


def _proper_face_numbers(topology: SurfaceTopology) -> np.ndarray:
    """The faces around each welded point, renumbered among the proper faces only (int32)."""
    number = np.cumsum(topology.proper) - 1
    return number[topology.vertex_faces].astype(np.int32)


def deform_delta_mush(binding: DeltaMushBinding, points, threaded: bool | None = None) -> np.ndarray:
    """Delta mush of the #V by 3 input ``points`` (the deformed mesh, same vertices as the
    reference): #V by 3 new points, identical on every copy of a welded point."""
    points = bound_points(points, binding.vertex_count, "delta mush")
    topology = binding.topology
    parallel = use_threads(topology.welded_count, threaded)
    welded = points[topology.representatives] if topology.has_copies else points  # smooth_points copies
    smoothed = smooth_points(welded, binding.smooth_indptr, binding.smooth_indices, binding.iterations,
                             binding.step, parallel)
    out = np.empty_like(smoothed)
    unusable = np.empty(len(smoothed), dtype=np.bool_)
    crosses = _face_crosses(binding, smoothed, parallel)
    csr = (binding.face_indptr, binding.face_indices, binding.ring_indptr, binding.ring_indices)
    _rebuild_kernels[parallel](smoothed, crosses, *csr, binding.deltas, out, unusable)
    if unusable.any():  # points without area, or whose first neighbour lies along the normal
        _rebuild_rest(np.flatnonzero(unusable), smoothed, crosses, *csr, binding.deltas, out)
    return out[topology.weld] if topology.has_copies else out


def deform_delta_mush_reference(binding: DeltaMushBinding, points) -> np.ndarray:
    """Plain numpy version of :func:`deform_delta_mush` (same contract), for the tests."""
    points = bound_points(points, binding.vertex_count, "delta mush")
    topology = binding.topology
    x = points[topology.representatives].copy()
    counts = np.diff(binding.smooth_indptr)
    rows = np.repeat(np.arange(len(x)), counts)
    for _ in range(binding.iterations):
        total = np.zeros_like(x)
        np.add.at(total, rows, x[binding.smooth_indices])
        mean = np.where(counts[:, None] > 0, total / np.maximum(counts, 1)[:, None], x)
        x = x + binding.step * (mean - x)
    frames = frames_reference(binding, x)
    rebuilt = x + np.einsum("wij,wj->wi", frames, binding.deltas)
    return rebuilt[topology.weld]


def frames_reference(binding: DeltaMushBinding, x) -> np.ndarray:
    """Plain numpy version of :func:`point_frames`."""
    a, b, c = (x[binding.faces[:, k]] for k in range(3))
    crosses = np.cross(b - a, c - a)
    normals = np.zeros_like(x)
    for corner in range(3):
        np.add.at(normals, binding.faces[:, corner], crosses)
    length = np.linalg.norm(normals, axis=1)
    frames = np.tile(np.eye(3), (len(x), 1, 1))
    for i in np.flatnonzero(length > 0):  # a loop over points: this is the slow reference
        n = normals[i] / length[i]
        for j in binding.ring_indices[binding.ring_indptr[i]:binding.ring_indptr[i + 1]]:
            d = x[j] - x[i]
            t = d - np.dot(d, n) * n
            if np.linalg.norm(t) > 1e-12 * np.linalg.norm(d):
                t = t / np.linalg.norm(t)
                frames[i] = np.stack([t, np.cross(n, t), n], axis=1)
                break
    return frames
