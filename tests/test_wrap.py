"""Wrap (bind curve points to a mesh, rebuild on a deformed mesh) and surface paths."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation

from nodes.algo import surface_path as sp
from nodes.algo.closest import closest_points_on_triangles
from nodes.algo.wrap import apply_wrap, apply_wrap_reference, bind_wrap


def grid_faces(rows, cols, wrap_cols=False):
    """Triangles of a rows by cols vertex grid (columns wrapping around for a tube)."""
    faces = []
    last = cols if wrap_cols else cols - 1
    for r in range(rows - 1):
        for c in range(last):
            a, b = r * cols + c, r * cols + (c + 1) % cols
            d, e = a + cols, b + cols
            faces += [[a, b, e], [a, e, d]]
    return np.array(faces, dtype=np.int64)


def sheet(n=21):
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    z = 0.2 * np.sin(2 * x) * np.cos(1.5 * y)
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1), grid_faces(n, n)


def tube(rows=20, cols=24, radius=0.5, height=3.0):
    angle = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    z = np.linspace(0, height, rows)
    a, zz = np.meshgrid(angle, z)
    points = np.stack([radius * np.cos(a).ravel(), radius * np.sin(a).ravel(), zz.ravel()], axis=1)
    return points, grid_faces(rows, cols, wrap_cols=True)


def sphere(rows=16, cols=24):
    theta = np.linspace(0, np.pi, rows)[1:-1]
    phi = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=2).reshape(-1, 3)
    points = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    faces = (grid_faces(rows - 2, cols, wrap_cols=True) + 1).tolist()
    bottom = len(points) - 1
    for c in range(cols):
        faces.append([0, 1 + c, 1 + (c + 1) % cols])
        base = 1 + (rows - 3) * cols
        faces.append([bottom, base + (c + 1) % cols, base + c])
    return points, np.array(faces, dtype=np.int64)


def _curve_points(kind):
    t = np.linspace(0, 1, 9)
    if kind == "sheet":  # above, on and below the sheet
        return np.stack([t * 1.6 - 0.8, 0.3 * np.sin(3 * t), 0.25 * np.cos(5 * t)], axis=1)
    if kind == "tube":  # the axis (inside) and a spiral outside
        axis = np.stack([0.05 * t, 0.0 * t, 0.2 + 2.5 * t], axis=1)
        spiral = np.stack([0.8 * np.cos(5 * t), 0.8 * np.sin(5 * t), 0.3 + 2 * t], axis=1)
        return np.vstack([axis, spiral])
    return 0.6 * np.stack([np.cos(4 * t), np.sin(4 * t), t - 0.5], axis=1)  # inside the unit sphere


MESHES = {"sheet": sheet(), "tube": tube(), "sphere": sphere()}
# Inside the sphere (0.6 radius) and outside it (1.4 radius).
SPHERE_POINTS = np.vstack([_curve_points("sphere"), 1.4 / 0.6 * _curve_points("sphere")])


def _points_for(kind):
    return SPHERE_POINTS if kind == "sphere" else _curve_points(kind)


def _brute_closest(points, faces, queries):
    best = np.full(len(queries), np.inf)
    for i, q in enumerate(queries):
        corners = points[faces]
        foot, _ = closest_points_on_triangles(np.repeat(q[None], len(faces), 0), corners[:, 0], corners[:, 1], corners[:, 2])
        best[i] = np.linalg.norm(foot - q, axis=1).min()
    return best


@pytest.mark.parametrize("kind", sorted(MESHES))
@pytest.mark.parametrize("blend_radius", [0.0, 0.3])
def test_wrap_is_exact_on_the_reference_and_rigid(kind, blend_radius):
    points, faces = MESHES[kind]
    curve_points = _points_for(kind)
    binding = bind_wrap(points, faces, curve_points, blend_radius=blend_radius)
    assert np.allclose(binding.distance, _brute_closest(points, faces, curve_points), atol=1e-12)
    scale = np.ptp(points, axis=0).max()
    assert np.abs(apply_wrap(binding, points) - curve_points).max() < 1e-12 * scale
    rotation = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    shift = np.array([3.0, -2.0, 0.5])
    moved = apply_wrap(binding, points @ rotation.T + shift)
    assert np.abs(moved - (curve_points @ rotation.T + shift)).max() < 1e-12 * scale
    # The compiled kernel against its numpy reference, on a non-rigid deformation.
    bent = points + 0.1 * np.sin(3 * points[:, [1, 2, 0]])
    assert np.abs(apply_wrap(binding, bent) - apply_wrap_reference(binding, bent)).max() < 1e-13 * scale
    if blend_radius > 0:
        assert len(binding.owner) > len(curve_points)  # several faces per point
        assert np.allclose(np.bincount(binding.owner, binding.weights), 1)


def test_wrap_follows_a_deformation_smoothly():
    """Points above a sheet that bends follow its normal; blending makes the result smoother."""
    points, faces = sheet(31)
    flat = points * [1, 1, 0]
    curve_points = np.stack([np.linspace(-0.7, 0.7, 40), np.full(40, 0.1), np.full(40, 0.2)], axis=1)
    bent = flat.copy()
    bent[:, 2] = 0.5 * flat[:, 0] ** 2  # a parabolic bend: z = x^2 / 2
    results = {}
    for radius in (0.0, 0.25):
        binding = bind_wrap(flat, faces, curve_points, blend_radius=radius)
        wrapped = apply_wrap(binding, bent)
        x = curve_points[:, 0]
        # Close to 0.2 along the bent sheet's normal above the point's foot.
        foot = np.stack([x, np.full_like(x, 0.1), 0.5 * x ** 2], axis=1)
        normal = np.stack([-x, np.zeros_like(x), np.ones_like(x)], axis=1) / np.sqrt(1 + x ** 2)[:, None]
        assert np.abs(wrapped - (foot + 0.2 * normal)).max() < 0.01
        results[radius] = np.abs(np.diff(wrapped, n=2, axis=0)).max()
    assert results[0.25] < results[0.0]


def test_wrap_refuses_a_mesh_of_another_size():
    points, faces = sheet()
    binding = bind_wrap(points, faces, _curve_points("sheet"))
    with pytest.raises(ValueError, match="vertices"):
        apply_wrap(binding, points[:-1])


@pytest.mark.parametrize("kind", ["sheet", "sphere"])
def test_surface_path_is_a_shortest_connected_path(kind):
    points, faces = MESHES[kind]
    graph = sp.edge_graph(points, faces)
    picks = [0, len(points) // 2, len(points) - 1]
    path = sp.surface_path(points, faces, picks, graph=graph)
    edges = set(map(tuple, np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)))
    assert all(tuple(sorted(pair)) in edges for pair in zip(path[:-1], path[1:]))
    assert path[0] == picks[0] and path[-1] == picks[-1] and picks[1] in path
    distances = dijkstra(graph, directed=False, indices=picks)
    expected = distances[0, picks[1]] + distances[1, picks[2]]
    assert abs(sp.path_length(points, path) - expected) < 1e-12 * expected


def test_surface_path_between_separate_shells_is_refused():
    p1, f1 = sheet(5)
    points = np.vstack([p1, p1 + [0, 0, 1]])
    faces = np.vstack([f1, f1 + len(p1)])
    with pytest.raises(ValueError, match="separate shells"):
        sp.surface_path(points, faces, [0, len(p1) + 3])
