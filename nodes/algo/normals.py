"""Vertex normals of deformed meshes, for writers (USD, glTF, OBJ).

Which vertices share a normal is bind-time work (:func:`normal_groups`); each frame's normals
are then a few vectorized sums (:func:`vertex_normals`).

What a DCC or engine expects, and the choice made here: glTF (and most exporters) split a vertex
wherever an attribute is discontinuous. A split at a UV seam is not a crease: both copies carry
the same normal in the source, and the seam must not show. A split with two different source
normals is a hard edge: each side keeps its own. So the copies of one welded surface point
(:func:`~nodes.algo.topology.weld_surface`) whose source normals agree within
``SHARED_NORMAL_DEGREES`` form one group and get one normal, the area-weighted mean of the face
normals around all of them; copies whose source normals differ keep separate groups. Without
source normals a split vertex is taken as the glTF specification reads a file without normals
(faceted where split: the Fox, every triangle of which is its own piece, comes out flat), so each
vertex is its own group; meshes that are not split (the procedural characters) come out smooth
either way.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from .topology import SurfaceTopology, weld_surface

#: Copies of a surface point whose source normals differ by less than this share a normal.
SHARED_NORMAL_DEGREES = 1.0


def normal_groups(points, faces, source_normals=None, topology: SurfaceTopology | None = None) -> np.ndarray:
    """#V group labels (0 .. #G - 1): vertices with one label get one normal.

    - ``points``: #V by 3 positions (bind space, or any frame where seam copies coincide);
      ``faces``: #F by 3 vertex indices.
    - ``source_normals``: #V by 3 normals the source gave (None: every vertex is its own group).
    - ``topology``: the welded topology of the mesh if already computed.
    """
    points = np.asarray(points, dtype=np.float64)
    count = len(points)
    if source_normals is None or count == 0:
        return np.arange(count, dtype=np.int64)
    normals = np.asarray(source_normals, dtype=np.float64)
    if normals.shape != (count, 3):
        raise ValueError(f"source normals must be #V by 3 for {count} vertices, got shape {normals.shape}")
    topology = weld_surface(points, faces) if topology is None else topology
    if not topology.has_copies:
        return np.arange(count, dtype=np.int64)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    unit = normals / np.where(lengths > 0.0, lengths, 1.0)
    # Pairs of copies of one welded point: sorted by welded index, each vertex with the ones after it.
    order = np.argsort(topology.weld, kind="stable")
    welded = topology.weld[order]
    firsts = []
    seconds = []
    offset = 1
    while True:
        same = welded[offset:] == welded[:-offset]
        if not same.any():
            break
        firsts.append(order[:-offset][same])
        seconds.append(order[offset:][same])
        offset += 1
    a, b = np.concatenate(firsts), np.concatenate(seconds)
    agree = np.sum(unit[a] * unit[b], axis=1) >= np.cos(np.radians(SHARED_NORMAL_DEGREES))
    graph = scipy.sparse.coo_matrix((np.ones(int(agree.sum()), np.int8), (a[agree], b[agree])), shape=(count, count))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    first_vertex = np.unique(labels, return_index=True)[1]
    rank = np.empty_like(first_vertex)
    rank[np.argsort(first_vertex, kind="stable")] = np.arange(len(first_vertex))
    return rank[labels].astype(np.int64)


def vertex_normals(points, faces, groups) -> np.ndarray:
    """#V by 3 unit normals: per group, the area-weighted mean of the normals of the faces
    around its vertices (faces counter-clockwise seen from outside give outward normals).

    ``points``: #V by 3 (any space; the normals are in the same space); ``faces``: #F by 3;
    ``groups``: #V labels from :func:`normal_groups`. A vertex on no face (or on faces of no
    area only) gets +Y, so that every normal written is a unit vector.
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    groups = np.asarray(groups, dtype=np.int64)
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    face_normals = np.cross(b - a, c - a)                      # length: twice the area
    corner_groups = groups[faces].ravel()
    group_count = int(groups.max()) + 1 if len(groups) else 0
    summed = np.empty((group_count, 3))
    for axis in range(3):
        summed[:, axis] = np.bincount(corner_groups, weights=np.repeat(face_normals[:, axis], 3),
                                      minlength=group_count)
    normals = summed[groups]
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    tiny = lengths[:, 0] <= 1e-300
    normals = normals / np.where(tiny[:, None], 1.0, lengths)
    normals[tiny] = (0.0, 1.0, 0.0)
    return normals


def vertex_normals_reference(points, faces, groups) -> np.ndarray:
    """Plain loop version of :func:`vertex_normals`, for the tests."""
    points = np.asarray(points, dtype=np.float64)
    groups = np.asarray(groups)
    summed = {}
    for face in np.asarray(faces).reshape(-1, 3):
        a, b, c = points[face]
        normal = np.cross(b - a, c - a)
        for vertex in face:
            summed[groups[vertex]] = summed.get(groups[vertex], np.zeros(3)) + normal
    result = np.tile([0.0, 1.0, 0.0], (len(points), 1))
    for vertex in range(len(points)):
        total = summed.get(groups[vertex])
        if total is not None and np.linalg.norm(total) > 1e-300:
            result[vertex] = total / np.linalg.norm(total)
    return result


def normals_function(points, faces, source_normals=None):
    """Bind-time work for a mesh's normals: returns ``normals(points) -> #V by 3`` for the
    frames of a mesh with these ``faces`` (see :func:`normal_groups` for the arguments)."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    groups = normal_groups(points, faces, source_normals)

    def normals(frame_points) -> np.ndarray:
        return vertex_normals(frame_points, faces, groups)

    return normals


def mesh_normals(mesh):
    """:func:`normals_function` of a :class:`~rigraph.values.Mesh` at its bind pose (its
    ``normals`` primvar, if any, as the source normals)."""
    return normals_function(mesh.points, mesh.faces, mesh.primvars.get("normals"))
