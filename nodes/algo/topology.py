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

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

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
    return WELD_TOLERANCE * float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def weld_surface(points, faces, tolerance: float | None = None) -> SurfaceTopology:
    """The welded topology of a triangle mesh.

    - ``points``: #V by 3 vertex positions (any space; the reference mesh's bind space in
      practice); ``faces``: #F by 3 vertex indices.
    - ``tolerance``: the weld distance in mesh units (default :func:`weld_tolerance`); 0 welds
      only bit-for-bit equal positions.
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be #V by 3, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or infinite values")
    count = len(points)
    if len(faces) and (faces.min() < 0 or faces.max() >= count):
        raise ValueError(f"face indices must be in [0, {count}), got [{faces.min()}, {faces.max()}]")
    tolerance = weld_tolerance(points) if tolerance is None else float(tolerance)
    weld = _weld_indices(points, tolerance)
    welded_count = int(weld.max()) + 1 if count else 0
    representatives = np.unique(weld, return_index=True)[1].astype(np.int64)

    welded_faces = weld[faces] if len(faces) else np.zeros((0, 3), np.int64)
    proper = ((welded_faces[:, 0] != welded_faces[:, 1]) & (welded_faces[:, 1] != welded_faces[:, 2])
              & (welded_faces[:, 0] != welded_faces[:, 2]))
    kept = np.flatnonzero(proper)
    corners = welded_faces[kept]

    vf_rows = corners.ravel()
    vf_faces = np.repeat(kept, 3)
    order = np.argsort(vf_rows, kind="stable")  # vf_faces ascend already
    vf_indptr = np.concatenate([[0], np.cumsum(np.bincount(vf_rows, minlength=welded_count))])

    edges = np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]])
    low, high = np.minimum(edges[:, 0], edges[:, 1]), np.maximum(edges[:, 0], edges[:, 1])
    keys, uses = np.unique(low * max(welded_count, 1) + high, return_counts=True)
    unique_edges = np.stack([keys // max(welded_count, 1), keys % max(welded_count, 1)], axis=1)
    boundary = np.zeros(welded_count, bool)
    boundary[unique_edges[uses == 1].ravel()] = True
    both = np.concatenate([unique_edges, unique_edges[:, ::-1]])
    both = both[np.argsort(both[:, 0] * max(welded_count, 1) + both[:, 1])]
    nb_indptr = np.concatenate([[0], np.cumsum(np.bincount(both[:, 0], minlength=welded_count))])

    return SurfaceTopology(
        weld=readonly(weld), representatives=readonly(representatives),
        points=readonly(points[representatives]), faces=readonly(welded_faces), proper=readonly(proper),
        vertex_faces_indptr=readonly(vf_indptr.astype(np.int64)), vertex_faces=readonly(vf_faces[order]),
        neighbors_indptr=readonly(nb_indptr.astype(np.int64)), neighbors=readonly(both[:, 1].copy()),
        boundary=readonly(boundary), tolerance=tolerance,
    )


def _weld_indices(points, tolerance) -> np.ndarray:
    """#V welded index per vertex, numbered in order of first vertex."""
    count = len(points)
    if count == 0:
        return np.zeros(0, np.int64)
    if tolerance > 0:
        pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    else:
        _, first, inverse = np.unique(points, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        pairs = np.stack([np.arange(count), first[inverse]], axis=1)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if len(pairs) == 0:
        return np.arange(count, dtype=np.int64)
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])),
                                    shape=(count, count))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    # Renumber by first vertex, whatever order the component search labelled them in.
    first_vertex = np.unique(labels, return_index=True)[1]
    rank = np.empty_like(first_vertex)
    rank[np.argsort(first_vertex, kind="stable")] = np.arange(len(first_vertex))
    return rank[labels].astype(np.int64)
