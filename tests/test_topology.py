"""Welded surface topology (nodes/algo/topology.py) against a slow, obvious reference."""
from __future__ import annotations

import numpy as np
import pytest

from nodes.algo.topology import WELD_TOLERANCE, weld_surface

from .helpers import MODELS, needs_models


def grid(n=6):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    points = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel()
    return points, np.r_[np.c_[a, b, c], np.c_[b, d, c]]


def split_every_face(points, faces, jitter=0.0, seed=0):
    """Every triangle its own piece (as the Fox is), copies moved by up to ``jitter``."""
    rng = np.random.default_rng(seed)
    split = points[faces].reshape(-1, 3) + rng.uniform(-jitter, jitter, (faces.size, 3))
    return split, np.arange(faces.size).reshape(-1, 3)


def reference_weld(points, tolerance):
    """Union of every pair within the tolerance, by brute force; numbered by first vertex."""
    parent = list(range(len(points)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(len(points)):
        for j in range(i + 1, len(points)):
            if np.linalg.norm(points[i] - points[j]) <= tolerance:
                ri, rj = find(i), find(j)
                parent[max(ri, rj)] = min(ri, rj)
    roots = [find(i) for i in range(len(points))]
    numbering = {root: k for k, root in enumerate(dict.fromkeys(roots))}
    return np.array([numbering[r] for r in roots])


def test_a_mesh_without_copies_welds_to_itself():
    points, faces = grid()
    topology = weld_surface(points, faces)
    assert np.array_equal(topology.weld, np.arange(len(points)))
    assert np.array_equal(topology.faces, faces)
    assert topology.proper.all() and not topology.has_copies


@pytest.mark.parametrize("jitter", [0.0, 1e-8])
def test_split_faces_weld_back_as_the_reference_says(jitter):
    points, faces = grid(5)
    split, split_faces = split_every_face(points, faces, jitter)
    tolerance = WELD_TOLERANCE * np.linalg.norm(split.max(0) - split.min(0))
    topology = weld_surface(split, split_faces)
    assert np.array_equal(topology.weld, reference_weld(split, tolerance))
    assert topology.welded_count == len(points)
    # The welded faces are the grid's faces, renumbered by first appearance.
    first_seen = {}
    for vertex in faces.ravel():
        first_seen.setdefault(int(vertex), len(first_seen))
    assert np.array_equal(topology.faces, np.vectorize(first_seen.get)(faces))


def test_one_ring_and_boundary_match_a_plain_edge_walk():
    points, faces = grid(5)
    split, split_faces = split_every_face(points, faces)
    topology = weld_surface(split, split_faces)
    welded = topology.faces
    for point in range(topology.welded_count):
        ring = set()
        edge_uses = {}
        for face in welded:
            if point in face:
                ring |= set(face.tolist()) - {point}
            for k in range(3):
                edge = tuple(sorted((face[k], face[(k + 1) % 3])))
                edge_uses[edge] = edge_uses.get(edge, 0) + 1
        assert topology.one_ring(point).tolist() == sorted(ring)
        on_boundary = any(uses == 1 and point in edge for edge, uses in edge_uses.items())
        assert topology.boundary[point] == on_boundary
        around = topology.vertex_faces[topology.vertex_faces_indptr[point]:topology.vertex_faces_indptr[point + 1]]
        assert around.tolist() == [f for f in range(len(welded)) if point in welded[f]]


def test_faces_that_weld_together_are_not_proper():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-9, 0, 0]], float)
    faces = np.array([[0, 1, 2], [0, 3, 2]])
    topology = weld_surface(points, faces)
    assert topology.proper.tolist() == [True, False]
    assert topology.weld[3] == topology.weld[0]


def test_spread_gives_every_copy_its_point_value():
    points, faces = grid(4)
    split, split_faces = split_every_face(points, faces)
    topology = weld_surface(split, split_faces)
    values = np.arange(topology.welded_count) * 1.5
    spread = topology.spread(values)
    same = (split[:, None, :] == split[None, :, :]).all(axis=2)
    assert np.array_equal(spread[:, None] == spread[None, :], same)


@needs_models()
@pytest.mark.parametrize("model, welded", [("Fox/glTF-Binary/Fox.glb", 290), ("CesiumMan/glTF-Binary/CesiumMan.glb", 2338)])
def test_real_characters_weld_into_one_closed_piece(model, welded):
    import scipy.sparse
    import scipy.sparse.csgraph

    from nodes.io.gltf import load_gltf

    document = load_gltf(MODELS / model)
    mesh = document.mesh(document.find_mesh(""))
    topology = weld_surface(mesh.points, mesh.faces)
    assert topology.welded_count == welded
    faces = topology.faces[topology.proper]
    n = topology.welded_count
    graph = scipy.sparse.coo_matrix((np.ones(faces.size), (faces.ravel(), np.roll(faces, 1, axis=1).ravel())), shape=(n, n))
    assert scipy.sparse.csgraph.connected_components(graph, directed=False)[0] == 1
    assert not topology.boundary.any()
