"""The comparison's measures on shapes whose answers are known in closed form."""
import numpy as np
import pytest

from nodes.algo import procedural
from nodes.algo.measure import (crease_depth, mesh_volume, penetration_depth, slab_volume, solid_volume,
                                solid_volume_reference, winding_numbers, winding_numbers_reference)


def box(low, high):
    """A closed axis-aligned box, wound counter-clockwise seen from outside."""
    (x0, y0, z0), (x1, y1, z1) = low, high
    points = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                       [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=float)
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    return points, faces


def two_boxes(overlap):
    """Two unit cubes, the second shifted along x by 1 - overlap: one mesh passing through itself."""
    a, fa = box([0, 0, 0], [1, 1, 1])
    b, fb = box([1 - overlap, 0.2, 0.1], [2 - overlap, 1.2, 1.1])
    return np.vstack([a, b]), np.vstack([fa, fb + 8])


def test_volumes_of_a_capsule_and_a_slab_of_it():
    part = procedural.capsule(radius=0.1, length=1.0, rings=200, segments=256)
    exact = np.pi * 0.01 * 1.0 + 4.0 / 3.0 * np.pi * 0.001
    assert mesh_volume(part.points, part.faces) == pytest.approx(exact, rel=2e-3)
    assert solid_volume(part.points, part.faces, 0.002) == pytest.approx(exact, rel=2e-3)
    # a slab of the tube: a cylinder of the polygon's area
    polygon = 0.5 * 256 * 0.01 * np.sin(2 * np.pi / 256)
    assert slab_volume(part.points, part.faces, [0, 1, 0], 0.2, 0.6) == pytest.approx(polygon * 0.4, rel=1e-9)
    assert slab_volume(part.points, part.faces, [0, -2, 0], -0.6, -0.2) == pytest.approx(polygon * 0.4, rel=1e-9)


@pytest.mark.parametrize("overlap", [0.0, 0.3, 0.7])
def test_the_solid_volume_counts_an_overlap_once_where_the_signed_volume_counts_it_twice(overlap):
    points, faces = two_boxes(overlap)
    shared = overlap * 0.8 * 0.9  # the intersection of the two cubes
    assert mesh_volume(points, faces) == pytest.approx(2.0, rel=1e-12)
    assert solid_volume(points, faces, 0.01) == pytest.approx(2.0 - shared, abs=0.02)
    assert solid_volume(points, faces, 0.05) == pytest.approx(solid_volume_reference(points, faces, 0.05), rel=1e-12)


def test_compiled_winding_numbers_match_their_reference():
    part = procedural.arm(rings=20, segments=12)
    queries = np.random.default_rng(3).uniform(part.points.min(0) - 0.05, part.points.max(0) + 0.05, (300, 3))
    fast = winding_numbers(part.points, part.faces, queries)
    assert np.abs(fast - winding_numbers_reference(part.points, part.faces, queries)).max() < 1e-12
    assert np.all((np.abs(fast) < 1e-9) | (np.abs(fast - 1) < 1e-9))  # a closed mesh: inside or out


def test_penetration_depth_of_overlapping_cubes():
    points, faces = two_boxes(0.3)
    depth, count = penetration_depth(points, faces, points, exclusion=0.05)
    assert count == 2  # (1, 1, 1) inside the second cube, (0.7, 0.2, 0.1) inside the first
    assert depth == pytest.approx(0.1, abs=1e-9)  # the corner (0.7, 0.2, 0.1) is 0.1 from the face y = 0
    apart, _ = two_boxes(-0.1)
    assert penetration_depth(apart, faces, apart, exclusion=0.05) == (0.0, 0)


def test_crease_depth_is_zero_at_rest_and_one_at_the_joint():
    part = procedural.arm()
    elbow = part.rest_world[1, :3, 3]
    assert crease_depth(part.points, part.points, elbow, elbow, [0, 1, 0], 0.1) == 0.0
    squashed = part.points.copy()
    squashed[:, 1] = np.where(squashed[:, 1] > 0, 0.5 * squashed[:, 1], squashed[:, 1])
    assert crease_depth(squashed, part.points, elbow, elbow, [0, 1, 0], 0.1) == pytest.approx(0.5, abs=0.05)
    with pytest.raises(ValueError, match="no vertex within"):
        crease_depth(part.points, part.points, elbow, elbow, [0, 1, 0], 1e-6)
