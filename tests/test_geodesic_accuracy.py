"""Geodesic distance on poor meshes against exact polyhedral geodesics (MMP, ``pygeodesic``).

The meshes: a jittered lattice, rotated and stretched, so that its triangles are skinny and
obtuse, with a measured largest aspect ratio (longest edge over the height onto it) of about 4
or of up to 10; flat, or bumped into a height field. The oracle measures from the very footprint
our solver starts from: each footprint point is inserted into the mesh as a vertex (its face split
in three, so the surface is unchanged) and pygeodesic's exact algorithm runs from those vertices.
"""
from __future__ import annotations

import numpy as np
import pytest

from nodes.algo import curve as curves
from nodes.algo.bind import SAMPLES_PER_EDGE, bind_resculptor, curve_samples
from nodes.algo.geodesic import GeodesicSolver
from nodes.values import Curve
from rigraph.values import sample_curve
from tests.test_geodesic import grid_faces

pygeodesic = pytest.importorskip("pygeodesic.geodesic", reason="pygeodesic (the exact oracle) is in the test extra")


def aspect_ratios(points, faces):
    """#F longest edge over the height onto it (1.15 for an equilateral triangle)."""
    corners = points[faces]
    edges = corners[:, [1, 2, 0]] - corners
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    area2 = np.linalg.norm(np.cross(edges[:, 0], edges[:, 1]), axis=1)
    return longest ** 2 / area2


def poor_sheet(n=40, stretch=2.5, jitter=0.2, bumps=0.0, angle=0.5, seed=0):
    """An n by n lattice jittered by ``jitter`` of its spacing, rotated by ``angle`` and
    stretched ``stretch`` times along x (skinny, obtuse triangles), bumped by
    ``bumps * sin(3x) cos(3y)``."""
    rng = np.random.default_rng(seed)
    lattice = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2).astype(float)
    lattice += rng.uniform(-jitter, jitter, lattice.shape)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    xy = lattice @ rotation.T
    xy[:, 0] *= stretch
    xy /= n
    z = bumps * np.sin(3 * xy[:, 0]) * np.cos(3 * xy[:, 1])
    return np.c_[xy, z], grid_faces(n, n)


def curve_on(points, bumps):
    """A wavy cubic across the middle of the sheet, 0.01 above its height field."""
    low, high = points.min(axis=0), points.max(axis=0)
    t = np.linspace(0, 1, 6)
    control = low + (high - low) * np.c_[0.25 + 0.5 * t, 0.3 + 0.4 * t + 0.1 * np.sin(6 * t), 0 * t]
    control[:, 2] = bumps * np.sin(3 * control[:, 0]) * np.cos(3 * control[:, 1]) + 0.01
    return Curve(control, 3)


def insert_points(points, faces, face_of, barycentric, inset=1e-4):
    """The mesh with an extra vertex at each (face, barycentric) surface point: each point splits
    the piece of its face that holds it in three, so the surface is unchanged. Points are moved
    ``inset`` (barycentric) inside their face so that no triangle is flat. Returns the points,
    faces and the indices of the new vertices."""
    out = np.empty((len(points) + len(face_of), 3))
    out[:len(points)] = points
    count = len(points)
    pieces = {}
    for face, weights in zip(face_of, barycentric):
        weights = np.clip(np.asarray(weights, float), inset, None)
        q = (weights / weights.sum()) @ points[faces[face]]
        triangles = pieces.setdefault(int(face), [list(faces[face])])
        inside = []
        for a, b, c in triangles:
            lam = np.linalg.lstsq(np.c_[out[b] - out[a], out[c] - out[a]], q - out[a], rcond=None)[0]
            inside.append(min(lam[0], lam[1], 1 - lam[0] - lam[1]))
        a, b, c = triangles.pop(int(np.argmax(inside)))
        out[count] = q
        triangles += [[a, b, count], [b, c, count], [c, a, count]]
        count += 1
    kept = [f for index, f in enumerate(faces.tolist()) if index not in pieces]
    new_faces = kept + [t for triangles in pieces.values() for t in triangles]
    return out, np.array(new_faces, np.int64), np.arange(len(points), count)


def exact_distance(points, faces, footprint):
    """#V exact polyhedral geodesic distances from the footprint points (pygeodesic's MMP)."""
    refined, refined_faces, sources = insert_points(points, faces, footprint.faces, footprint.barycentric)
    algorithm = pygeodesic.PyGeodesicAlgorithmExact(refined, refined_faces.astype(np.int32))
    distance, _ = algorithm.geodesicDistances(sources.astype(np.int32), None)
    return np.asarray(distance)[:len(points)]


CASES = [  # (stretch, jitter, bumps, seed, the range of the mesh's largest aspect ratio)
    (2.5, 0.2, 0.0, 0, (3.5, 5)), (2.5, 0.2, 0.3, 1, (3.5, 5)),
    (6.0, 0.2, 0.0, 0, (9, 10)), (6.0, 0.2, 0.0, 2, (9, 10)), (6.0, 0.2, 0.15, 4, (9, 10)),
    (6.0, 0.2, 0.3, 0, (9, 10)),
]


@pytest.mark.parametrize("stretch, jitter, bumps, seed, aspect", CASES)
def test_geodesics_on_skinny_obtuse_triangles_match_exact_geodesics(stretch, jitter, bumps, seed, aspect):
    points, faces = poor_sheet(stretch=stretch, jitter=jitter, bumps=bumps, seed=seed)
    ratios = aspect_ratios(points, faces)
    assert aspect[0] <= ratios.max() <= aspect[1]
    solver = GeodesicSolver(points, faces)
    curve = curve_on(points, bumps)
    samples = curve_samples(curve, solver.mean_edge / SAMPLES_PER_EDGE)  # as the resculptor samples it
    exact = exact_distance(points, faces, solver.footprint(samples))
    falloff = np.percentile(exact, 40)
    found = solver.solve(samples, max_distance=1.5 * falloff).distance
    inside = (exact < falloff) & (exact > 0)
    assert inside.sum() > 500
    error = np.abs(found[inside] - exact[inside]) / exact[inside]
    assert error.mean() <= 0.02, f"mean relative error {error.mean():.2%}"
    # nothing well inside the falloff is pushed out of it, so nothing there loses its weight
    assert not np.any((exact < 0.9 * falloff) & ~(found < falloff))
    binding = bind_resculptor(points, faces, curve, falloff, falloff_curvature=50.0, volume_distance=falloff)
    assert np.all(binding.weights[exact < 0.9 * falloff] > 0.0)


def test_the_oracle_is_exact_on_a_plane():
    """On a flat sheet the exact geodesic distance from surface points is the straight one, so
    the oracle itself is checked against it."""
    points, faces = poor_sheet(stretch=6.0, seed=0)
    solver = GeodesicSolver(points, faces)
    curve = curve_on(points, 0.0)
    foot = solver.footprint(sample_curve(curve, 120))
    exact = exact_distance(points, faces, foot)
    straight = np.min(np.linalg.norm(points[:, None, :2] - foot.points[None, :, :2], axis=2), axis=1)
    assert np.abs(exact - straight).max() < 1e-3 * curves.arclength_table(curve).length
