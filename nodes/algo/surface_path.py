"""Shortest paths over a mesh's edges, for placing curves on a surface.

The path between two vertices is the shortest chain of mesh edges (Dijkstra on the edge graph
weighted by edge length, ``scipy.sparse.csgraph``) over the *welded* surface
(``nodes/algo/topology.py``): a path crosses UV and normal seams, where exporters split the
vertices, as the surface does. It lies on the surface and stays within its shell, though it
zig-zags along the triangulation (up to ~8% longer than the true geodesic on a regular mesh);
:func:`nodes.algo.curve.fit_cubic_through` smooths it into a curve.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra

from nodes.algo.topology import SurfaceTopology, weld_surface


def edge_graph(points, faces, topology: SurfaceTopology | None = None) -> scipy.sparse.csr_matrix:
    """#W by #W symmetric sparse matrix of the welded surface's edge lengths (``points`` #V by 3,
    ``faces`` #F by 3; ``topology`` their welded topology, computed when None)."""
    topology = weld_surface(points, faces) if topology is None else topology
    rows = np.repeat(np.arange(topology.welded_count), np.diff(topology.neighbors_indptr))
    length = np.linalg.norm(topology.points[rows] - topology.points[topology.neighbors], axis=1)
    # A zero-length edge must still connect: csgraph treats explicit zeros as missing edges.
    length = np.maximum(length, np.finfo(float).tiny)
    n = topology.welded_count
    return scipy.sparse.csr_matrix((length, topology.neighbors.copy(), topology.neighbors_indptr.copy()), shape=(n, n))


def shortest_path(graph, start: int, end: int) -> np.ndarray | None:
    """Indices of the shortest path over ``graph`` from ``start`` to ``end`` (both included), or
    None when they are on separate shells."""
    distances, predecessors = dijkstra(graph, directed=False, indices=int(start), return_predecessors=True)
    if not np.isfinite(distances[end]):
        return None
    path = [int(end)]
    while path[-1] != start:
        path.append(int(predecessors[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def surface_path(points, faces, vertices, graph=None, topology: SurfaceTopology | None = None) -> np.ndarray:
    """Vertex indices of the shortest edge paths joining consecutive ``vertices`` (each junction
    listed once, as the vertex picked there; between them, the first vertex of each welded
    point). ``graph`` and ``topology`` may pass a precomputed :func:`edge_graph` and welded
    topology of the same mesh.

    Raises ``ValueError`` when two consecutive vertices are on separate shells."""
    vertices = [int(v) for v in vertices]
    if len(vertices) < 2:
        raise ValueError(f"a surface path needs at least 2 vertices, got {len(vertices)}")
    topology = weld_surface(points, faces) if topology is None else topology
    graph = edge_graph(points, faces, topology) if graph is None else graph
    legs = [np.array(vertices[:1], dtype=np.int64)]
    for start, end in zip(vertices, vertices[1:]):
        leg = shortest_path(graph, topology.weld[start], topology.weld[end])
        if leg is None:
            raise ValueError(f"vertex {end} cannot be reached from vertex {start} over the surface (they are "
                             f"on separate shells); pick vertices on one connected piece")
        if len(leg) < 2:
            continue
        inner = topology.representatives[leg[1:-1]]
        legs.append(np.concatenate([inner, [end]]).astype(np.int64))
    return np.concatenate(legs)


def path_length(points, path) -> float:
    """Length of the polyline through ``points[path]``."""
    chain = np.asarray(points, dtype=np.float64)[np.asarray(path, dtype=np.int64)]
    return float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum())
