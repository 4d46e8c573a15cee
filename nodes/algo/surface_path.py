"""Shortest paths over a mesh's edges, for placing curves on a surface.

The path between two vertices is the shortest chain of mesh edges (Dijkstra on the edge graph
weighted by edge length, ``scipy.sparse.csgraph``): it lies on the surface and stays within
its shell, though it zig-zags along the triangulation (up to ~8% longer than the true geodesic
on a regular mesh); :func:`nodes.algo.curve.fit_cubic_through` smooths it into a curve.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra


def edge_graph(points, faces) -> scipy.sparse.csr_matrix:
    """#V by #V symmetric sparse matrix of edge lengths (``points`` #V by 3, ``faces`` #F by 3)."""
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    edges = edges[edges[:, 0] != edges[:, 1]]
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    # A zero-length edge must still connect: csgraph treats explicit zeros as missing edges.
    length = np.maximum(length, np.finfo(float).tiny)
    n = len(points)
    graph = scipy.sparse.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (graph + graph.T).tocsr()


def shortest_path(graph, start: int, end: int) -> np.ndarray:
    """Vertex indices of the shortest edge path from ``start`` to ``end`` (both included).

    Raises ``ValueError`` when they are on separate shells."""
    distances, predecessors = dijkstra(graph, directed=False, indices=int(start), return_predecessors=True)
    if not np.isfinite(distances[end]):
        raise ValueError(f"vertex {end} cannot be reached from vertex {start} over the surface "
                         f"(they are on separate shells); pick vertices on one connected piece")
    path = [int(end)]
    while path[-1] != start:
        path.append(int(predecessors[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def surface_path(points, faces, vertices, graph=None) -> np.ndarray:
    """Vertex indices of the shortest edge paths joining consecutive ``vertices`` (each junction
    listed once). ``graph`` may pass a precomputed :func:`edge_graph`."""
    vertices = [int(v) for v in vertices]
    if len(vertices) < 2:
        raise ValueError(f"a surface path needs at least 2 vertices, got {len(vertices)}")
    graph = edge_graph(points, faces) if graph is None else graph
    legs = [np.array(vertices[:1], dtype=np.int64)]
    for start, end in zip(vertices, vertices[1:]):
        if start == end:
            continue
        legs.append(shortest_path(graph, start, end)[1:])
    return np.concatenate(legs)


def path_length(points, path) -> float:
    """Length of the polyline through ``points[path]``."""
    chain = np.asarray(points, dtype=np.float64)[np.asarray(path, dtype=np.int64)]
    return float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum())
