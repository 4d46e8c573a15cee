"""Vertex normals and accumulated curvature (nodes/algo/curvature.py): compiled kernels against
their plain references, and curvature that normal noise does not cut short while a crease still
stops the falloff."""
from __future__ import annotations

import numpy as np
import pytest

from nodes.algo.bind import bind_resculptor
from nodes.algo.curvature import (CURVATURE_STEPS, accumulated_curvature, accumulated_curvature_reference,
                                  vertex_normals, vertex_normals_reference)
from nodes.algo.geodesic import GeodesicSolver
from rigraph.values import sample_curve
from tests.test_bind import line_curve
from tests.test_geodesic import crease, grid, sphere


def test_vertex_normals_match_the_reference_with_flat_faces_among_them():
    points, faces = sphere(500)
    points = points * [1.0, 2.0, 0.5]
    faces = np.r_[faces, [[0, 0, 1]], [[3, 4, 3]]]  # faces with repeated corners add nothing
    fast, slow = vertex_normals(points, faces), vertex_normals_reference(points, faces)
    assert np.abs(fast - slow).max() < 1e-12
    assert np.allclose(np.linalg.norm(fast, axis=1), 1.0)
    lonely = vertex_normals(np.r_[points, [[9.0, 9.0, 9.0]]], faces)
    assert np.all(lonely[-1] == 0.0)  # a vertex in no face


@pytest.mark.parametrize("mesh, scale", [("sphere", 0.0), ("sphere", 0.2), ("crease", 0.0), ("crease", 0.15)])
def test_the_curvature_kernel_matches_its_reference(mesh, scale):
    if mesh == "sphere":
        points, faces = sphere(3000)
        samples = np.c_[np.cos(np.linspace(-1, 1, 300)), np.sin(np.linspace(-1, 1, 300)), np.zeros(300)]
    else:
        points, faces = crease()
        samples = np.c_[np.full(200, -0.2), np.linspace(0, 1, 200), np.zeros(200)]
    solver = GeodesicSolver(points, faces)
    field = solver.solve(samples, max_distance=1.0)
    fast = accumulated_curvature(field, solver.vertex_normals, scale)
    slow = accumulated_curvature_reference(field, solver.vertex_normals, scale)
    assert np.array_equal(np.isinf(fast), np.isinf(slow))
    finite = np.isfinite(fast)
    assert finite.sum() > 100 and np.abs(fast[finite] - slow[finite]).max() < 1e-12


def noisy_sheet(noise, seed=0, h=0.05):
    """A flat sheet of edge h with a height noise of ``noise`` edge lengths."""
    points, faces = grid(81, 41, h)
    points[:, 2] += np.random.default_rng(seed).uniform(-noise * h, noise * h, len(points))
    return points, faces


@pytest.mark.parametrize("seed", [0, 1])
def test_height_noise_of_5_percent_of_an_edge_changes_the_reached_set_by_under_10_percent(seed):
    h = 0.05
    curve = line_curve([0.2, 0.1, 0.0], [0.2, 1.9, 0.0])
    params = dict(falloff_distance=30 * h, falloff_curvature=0.6, volume_distance=h)
    clean = bind_resculptor(*noisy_sheet(0.0), curve, **params)
    noisy = bind_resculptor(*noisy_sheet(0.05, seed), curve, **params)
    reached_clean, reached_noisy = clean.weights > 0, noisy.weights > 0
    assert reached_clean.sum() > 1000
    changed = np.count_nonzero(reached_clean != reached_noisy) / reached_clean.sum()
    assert changed < 0.10
    # Summed edge by edge (no anchors), the same noise adds up to most of a radian over 30 edges
    # and cuts the falloff short: the reason for anchors.
    points, faces = noisy_sheet(0.05, seed)
    solver = GeodesicSolver(points, faces)
    field = solver.solve(sample_curve(curve, 400), max_distance=30 * h + 0.2)
    at_falloff = np.isfinite(field.distance) & (np.abs(field.distance - 30 * h) < h / 2)
    by_edge = accumulated_curvature(field, solver.vertex_normals, 0.0)[at_falloff]
    anchored = accumulated_curvature(field, solver.vertex_normals, 30 * h / CURVATURE_STEPS)[at_falloff]
    assert by_edge.mean() > 0.6 > 3 * anchored.mean()


def test_a_noisy_crease_still_stops_the_falloff():
    points, faces = crease()
    h = 0.05
    noise = np.random.default_rng(2).uniform(-0.05 * h, 0.05 * h, len(points))
    wall = points[:, 2] > 0
    points[~wall, 2] += noise[~wall]  # along each side's normal
    points[wall, 0] += noise[wall]
    curve = line_curve([-0.15, 0.0, 0.0], [-0.15, 1.0, 0.0])
    binding = bind_resculptor(points, faces, curve, falloff_distance=0.8, falloff_curvature=1.2)
    past = points[:, 2] > 0.03
    assert binding.distance[past].min() < 0.3  # the wall is well inside the distance falloff
    assert np.all(binding.weights[past] == 0.0)
    before = (points[:, 0] < -0.03) & (binding.distance < 0.7)
    assert np.all(binding.weights[before] > 0.0)
