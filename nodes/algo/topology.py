"""Welded surface topology: coincident vertices are one surface point.

glTF and most exporters duplicate a vertex wherever an attribute is discontinuous (a UV seam, a
hard normal): CesiumMan is 138 face-connected pieces, and every triangle of the Fox is its own
piece. Anything that walks the surface (geodesic distance, accumulated curvature, surface paths,
smoothing) must walk the *welded* surface, where the copies of one point are one vertex, or it
tears the mesh along its seams. This module computes that welded view once per reference mesh;
results computed on it are spread back to every copy (``values[topology.weld]``), so the copies
of one point get identical values and move identically.

Tolerance: two vertices are one surface point when they lie within ``WELD_TOLERANCE`` (1e-6)
of the mesh's bounding-box diagonal of each other (chains of such pairs weld too). Exporters
write seam copies bit for bit equal (measured on every shared model), so this only has to absorb
rounding, and it stays far below any real edge (the shortest edge of the shared models is 2.5e-3
of their diagonal).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from rigraph.values import readonly

#: Vertices closer than this fraction of the bounding-box diagonal are one surface point.
WELD_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class SurfaceTopology:
    """The welded view of a #V-vertex, #F-face triangle mesh (#W welded points, #W <= #V).

    - ``weld``: #V welded point index of every vertex (copies of one point share it). Welded
      indices are numbered in order of each point's first vertex, so a mesh without copies has
      ``weld == arange(#V)``.
    - ``representatives``: #W the first (lowest) vertex index of each welded point.
    - ``points``: #W by 3 positions of the welded points (their representatives' positions).
    - ``faces``: #F by 3 faces over welded indices; ``proper``: #F mask of the faces whose three
      welded corners are distinct (a face whose corners weld together has no area to walk).
    - ``vertex_faces_indptr``, ``vertex_faces``: CSR of the proper faces around each welded
      point (#W + 1 and #proper-face-corners), face indices ascending.
    - ``neighbors_indptr``, ``neighbors``: CSR of each welded point's one-ring (the points it
      shares a proper face's edge with), ascending.
    - ``boundary``: #W mask of the points on a boundary edge (an edge of only one proper face).
    - ``tolerance``: the weld distance used, in mesh units.
    """

    weld: np.ndarray
    representatives: np.ndarray
    points: np.ndarray
    faces: np.ndarray
    proper: np.ndarray
    vertex_faces_indptr: np.ndarray
    vertex_faces: np.ndarray
    neighbors_indptr: np.ndarray
    neighbors: np.ndarray
    boundary: np.ndarray
    tolerance: float

    @property
    def vertex_count(self) -> int:
        return len(self.weld)

    @property
    def welded_count(self) -> int:
        return len(self.representatives)

    @property
    def has_copies(self) -> bool:
        return self.welded_count < self.vertex_count

    def one_ring(self, point: int) -> np.ndarray:
        """The welded neighbours of welded point ``point`` (ascending)."""
        return self.neighbors[self.neighbors_indptr[point]:self.neighbors_indptr[point + 1]]

    def spread(self, welded_values) -> np.ndarray:
        """Per-welded-point values (#W by ...) as per-vertex values (#V by ...): every copy of a
        point gets its point's value."""
        return np.asarray(welded_values)[self.weld]

    def __repr__(self):
        return (f"SurfaceTopology({self.vertex_count} vertices welded to {self.welded_count} points, "
                f"{int(self.proper.sum())} of {len(self.faces)} faces proper)")


def weld_tolerance(points) -> float:
    """The weld distance of a mesh: ``WELD_TOLERANCE`` times its bounding-box diagonal."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return 0.0
    extent = points.max(axis=0) - points.min(axis=0)
    largest = float(np.max(extent))
    if largest == 0.0 or not np.isfinite(largest):
        return 0.0
    return WELD_TOLERANCE * largest * float(np.linalg.norm(extent / largest))  # no overflow near 1e200


def weld_surface(points, faces, tolerance: float | None = None) -> SurfaceTopology:
    """The welded topology of a triangle mesh.

    - ``points``: #V by 3 vertex positions (any space; the reference mesh's bind space in
      practice); ``faces``: #F by 3 vertex indices.
    - ``tolerance``: the weld distance in mesh units (default :func:`weld_tolerance`); 0 welds
      only bit-for-bit equal positions.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be #V by 3, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or infinite values")
    count = len(points)
    if len(faces) and (faces.min() < 0 or faces.max() >= count):
        raise ValueError(f"face indices must be in [0, {count}), got [{faces.min()}, {faces.max()}]")
    tolerance = weld_tolerance(points) if tolerance is None else float(tolerance)
    weld, representatives = weld_points(points, tolerance)
    welded_count = len(representatives)
    welded_faces = weld[faces] if len(faces) else np.zeros((0, 3), np.int64)
    proper = ((welded_faces[:, 0] != welded_faces[:, 1]) & (welded_faces[:, 1] != welded_faces[:, 2])
              & (welded_faces[:, 0] != welded_faces[:, 2]))
    vf_indptr, vf_faces, others = _vertex_faces(welded_faces, proper, welded_count)
    nb_indptr, neighbors, boundary = _one_rings(vf_indptr, others, welded_count)
    return SurfaceTopology(
        weld=readonly(weld), representatives=readonly(representatives),
        points=readonly(points[representatives]), faces=readonly(welded_faces), proper=readonly(proper),
        vertex_faces_indptr=readonly(vf_indptr), vertex_faces=readonly(vf_faces),
        neighbors_indptr=readonly(nb_indptr), neighbors=readonly(neighbors),
        boundary=readonly(boundary), tolerance=tolerance,
    )


def weld_points(points, tolerance: float | None = None):
    """The weld alone, without the surface: (#V welded index of every vertex, #W first vertex of
    each welded point), as :func:`weld_surface` numbers them. For work that needs no adjacency
    (Euclidean binds); ``points`` #V by 3, finite; ``tolerance`` as for :func:`weld_surface`."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    tolerance = weld_tolerance(points) if tolerance is None else float(tolerance)
    weld = _weld_indices(points, tolerance)
    count = len(points)
    representatives = np.zeros(int(weld.max()) + 1 if count else 0, np.int64)
    representatives[weld[::-1]] = np.arange(count - 1, -1, -1)  # the first vertex of each point
    return weld, representatives


def _weld_indices(points, tolerance) -> np.ndarray:
    """#V welded index per vertex, numbered in order of first vertex.

    Points are swept in order of their projection on a generic direction: two points within the
    tolerance project within it of each other, and bit-for-bit copies project identically, so
    only neighbours in that order are compared, and each copy only with the distinct positions
    of its run (the work stays near-linear however many copies a point has)."""
    count = len(points)
    if count == 0:
        return np.zeros(0, np.int64)
    direction = np.array([0.5783502691896258, 0.5753502691896257, 0.5783502691896259])
    projection = points @ (direction / np.linalg.norm(direction))
    return _weld_kernel(points, np.argsort(projection, kind="stable"), projection, float(tolerance))


@numba.njit(cache=True)
def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        parent[i], i = root, parent[i]
    return root


@numba.njit(cache=True)
def _union(parent, i, j):
    ri = _find(parent, i)
    rj = _find(parent, j)
    if ri != rj:
        parent[max(ri, rj)] = min(ri, rj)


@numba.njit(cache=True)
def _same(points, i, j):
    return points[i, 0] == points[j, 0] and points[i, 1] == points[j, 1] and points[i, 2] == points[j, 2]


@numba.njit(cache=True)
def _weld_kernel(points, order, projection, tolerance):
    count = points.shape[0]
    parent = np.arange(count)
    # 1. Bit-for-bit copies: within each run of equal projections, against the run's distinct
    #    positions so far.
    distinct = np.empty(count, np.int64)
    distinct_count = 0
    run_start = 0
    for k in range(count):
        i = order[k]
        if k > 0 and projection[i] != projection[order[k - 1]]:
            run_start = distinct_count
        copy = False
        for m in range(run_start, distinct_count):
            if _same(points, i, distinct[m]):
                _union(parent, i, distinct[m])
                copy = True
                break
        if not copy:
            distinct[distinct_count] = i
            distinct_count += 1
    # 2. Distinct positions within the tolerance: neighbours along the projection.
    if tolerance > 0.0:
        t2 = tolerance * tolerance
        for a in range(distinct_count):
            i = distinct[a]
            for b in range(a + 1, distinct_count):
                j = distinct[b]
                if projection[j] - projection[i] > tolerance:
                    break
                d0 = points[i, 0] - points[j, 0]
                d1 = points[i, 1] - points[j, 1]
                d2 = points[i, 2] - points[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= t2:
                    _union(parent, i, j)
    # 3. Number the points in order of their first vertex.
    label = np.full(count, -1, np.int64)
    weld = np.empty(count, np.int64)
    next_label = 0
    for i in range(count):
        r = _find(parent, i)
        if label[r] < 0:
            label[r] = next_label
            next_label += 1
        weld[i] = label[r]
    return weld


@numba.njit(cache=True)
def _vertex_faces(faces, proper, count):
    """CSR of the proper faces around each welded point (face indices ascending), and for each
    entry the face's two other corners (so one-rings read memory in order)."""
    indptr = np.zeros(count + 1, np.int64)
    for f in range(faces.shape[0]):
        if proper[f]:
            for k in range(3):
                indptr[faces[f, k] + 1] += 1
    for v in range(count):
        indptr[v + 1] += indptr[v]
    fill = indptr[:-1].copy()
    out = np.empty(indptr[count], np.int64)
    others = np.empty((indptr[count], 2), np.int64)
    for f in range(faces.shape[0]):
        if proper[f]:
            for k in range(3):
                v = faces[f, k]
                out[fill[v]] = f
                others[fill[v], 0] = faces[f, (k + 1) % 3]
                others[fill[v], 1] = faces[f, (k + 2) % 3]
                fill[v] += 1
    return indptr, out, others


@numba.njit(cache=True)
def _one_rings(vf_indptr, others, count):
    """CSR of each welded point's one-ring (ascending) and the boundary mask (points on an edge
    of only one proper face)."""
    seen = np.full(count, -1, np.int64)
    uses = np.zeros(count, np.int64)
    indptr = np.zeros(count + 1, np.int64)
    neighbors = np.empty(others.shape[0] * 2, np.int64)
    boundary = np.zeros(count, np.bool_)
    n = 0
    for v in range(count):
        start = n
        for j in range(vf_indptr[v], vf_indptr[v + 1]):
            for k in range(2):
                w = others[j, k]
                if seen[w] != v:
                    seen[w] = v
                    uses[w] = 0
                    neighbors[n] = w
                    n += 1
                uses[w] += 1
        for m in range(start, n):
            if uses[neighbors[m]] == 1:
                boundary[v] = True
        for m in range(start + 1, n):  # insertion sort: one-rings are short
            w = neighbors[m]
            q = m - 1
            while q >= start and neighbors[q] > w:
                neighbors[q + 1] = neighbors[q]
                q -= 1
            neighbors[q + 1] = w
        indptr[v + 1] = n
    return indptr, neighbors[:n].copy(), boundary
