"""Lattice FFD (PEERS.md, "Lattice FFD"): every "Must hold" line, against a plain numpy reference
of the trivariate Bernstein formula written here, plus the compiled kernel against its reference."""
from math import comb

import numpy as np
import pytest

from nodes.algo import procedural
from nodes.algo.lattice import (bind_lattice, default_frame, deform_lattice, deform_lattice_reference,
                                flatness_problem, rest_control_points)

RNG = np.random.default_rng(86)

MESHES = {
    "arm": lambda: procedural.arm().points,
    "capsule": lambda: procedural.capsule(rings=30, segments=20).points,
    "bust": lambda: procedural.head_on_neck(rings=40, segments=24).points,
}
DIVISIONS = [(1, 1, 1), (2, 3, 1), (3, 2, 4)]


def tilted_frame(points):
    """A sheared, rotated lattice around the middle of the points (some points stay outside)."""
    centre = points.mean(axis=0)
    size = np.ptp(points, axis=0).max()
    axes = size * np.array([[0.8, 0.1, 0.0], [-0.1, 0.5, 0.2], [0.05, -0.1, 0.6]])
    return centre - 0.45 * axes.sum(axis=0), axes


def page_ffd(p0, p, divisions, origin, axes, offsets):
    """PEERS.md: local coordinates by solving p0 = origin + s S + t T + u U, and
    p' = p + sum B_i(s) B_j(t) B_k(u) offset_ijk inside [0, 1]^3, vertex by vertex."""
    l, m, n = divisions
    out = np.array(p, dtype=np.float64)
    for v in range(len(p0)):
        s, t, u = np.linalg.solve(np.asarray(axes).T, p0[v] - origin)
        if not (0 <= s <= 1 and 0 <= t <= 1 and 0 <= u <= 1):
            continue
        total = np.zeros(3)
        for k in range(n + 1):
            for j in range(m + 1):
                for i in range(l + 1):
                    b = (comb(l, i) * s ** i * (1 - s) ** (l - i) * comb(m, j) * t ** j * (1 - t) ** (m - j)
                         * comb(n, k) * u ** k * (1 - u) ** (n - k))
                    total += b * offsets[i + (l + 1) * (j + (m + 1) * k)]
        out[v] = p[v] + total
    return out


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("divisions", DIVISIONS)
def test_zero_offsets_leave_the_mesh_bit_for_bit(mesh, divisions):
    p0 = MESHES[mesh]()
    binding = bind_lattice(p0, divisions, *tilted_frame(p0))
    deformed = p0 + RNG.normal(scale=0.01, size=p0.shape)
    count = np.prod(np.add(divisions, 1))
    assert np.array_equal(deform_lattice(binding, deformed, np.zeros((count, 3))), deformed)
    assert np.array_equal(deform_lattice(binding, deformed, []), deformed)


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("divisions", DIVISIONS)
def test_equal_offsets_translate_the_inside_and_leave_the_outside(mesh, divisions):
    p0 = MESHES[mesh]()
    origin, axes = tilted_frame(p0)
    binding = bind_lattice(p0, divisions, origin, axes)
    local = np.linalg.solve(axes.T, (p0 - origin).T).T
    inside = np.all((local >= 0) & (local <= 1), axis=1)
    assert inside.sum() > 20 and (~inside).sum() > 20
    offset = np.array([0.03, -0.01, 0.02])
    count = np.prod(np.add(divisions, 1))
    deformed = p0 + RNG.normal(scale=0.01, size=p0.shape)
    out = deform_lattice(binding, deformed, np.tile(offset, (count, 1)))
    diagonal = np.linalg.norm(np.ptp(p0, axis=0))
    assert np.abs(out[inside] - (deformed[inside] + offset)).max() <= 1e-12 * diagonal
    assert np.array_equal(out[~inside], deformed[~inside])


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("divisions", DIVISIONS)
def test_affinely_moved_control_points_move_the_reference_by_that_map(mesh, divisions):
    p0 = MESHES[mesh]()
    origin, axes = tilted_frame(p0)
    binding = bind_lattice(p0, divisions, origin, axes)
    linear = np.eye(3) + RNG.normal(scale=0.3, size=(3, 3))
    shift = RNG.normal(scale=0.1, size=3)
    # control points at rest, written here: origin + i/l S + j/m T + k/n U, i fastest
    l, m, n = divisions
    rest = np.array([origin + i / l * axes[0] + j / m * axes[1] + k / n * axes[2]
                     for k in range(n + 1) for j in range(m + 1) for i in range(l + 1)])
    assert np.allclose(rest, rest_control_points(divisions, origin, axes))
    offsets = rest @ linear.T + shift - rest
    out = deform_lattice(binding, p0, offsets)
    inside = binding.indices
    diagonal = np.linalg.norm(np.ptp(p0, axis=0))
    assert np.abs(out[inside] - (p0[inside] @ linear.T + shift)).max() <= 1e-9 * diagonal


@pytest.mark.parametrize("divisions", DIVISIONS)
def test_random_offsets_follow_the_page_vertex_by_vertex(divisions):
    p0 = MESHES["arm"]()
    origin, axes = tilted_frame(p0)
    binding = bind_lattice(p0, divisions, origin, axes)
    offsets = RNG.normal(scale=0.02, size=(np.prod(np.add(divisions, 1)), 3))
    deformed = p0 + RNG.normal(scale=0.01, size=p0.shape)
    chosen = RNG.choice(len(p0), 150, replace=False)
    expected = page_ffd(p0[chosen], deformed[chosen], divisions, origin, axes, offsets)
    assert np.abs(deform_lattice(binding, deformed, offsets)[chosen] - expected).max() < 1e-12


@pytest.mark.parametrize("seed", range(4))
def test_compiled_kernel_matches_its_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    p0 = procedural.capsule(rings=100, segments=48).points  # enough vertices for the threaded build
    divisions = tuple(rng.integers(1, 5, size=3))
    binding = bind_lattice(p0, divisions)
    offsets = rng.normal(scale=0.02, size=(np.prod(np.add(divisions, 1)), 3))
    offsets[rng.random(len(offsets)) < 0.5] = 0.0  # the kernel skips control points that stay
    deformed = p0 + rng.normal(scale=0.01, size=p0.shape)
    envelope = rng.uniform(0, 1)
    reference = deform_lattice_reference(binding, deformed, offsets, envelope)
    for threaded in (False, True):
        assert np.abs(deform_lattice(binding, deformed, offsets, envelope, threaded) - reference).max() < 1e-14


def test_the_default_lattice_is_the_bounding_box_grown_by_one_percent_of_its_diagonal():
    p0 = MESHES["bust"]()
    origin, axes = default_frame(p0)
    low, high = p0.min(axis=0), p0.max(axis=0)
    margin = 0.01 * np.linalg.norm(high - low)
    assert np.allclose(origin, low - margin) and np.allclose(np.diag(axes), high - low + 2 * margin)
    assert np.count_nonzero(axes - np.diag(np.diag(axes))) == 0
    binding = bind_lattice(p0, (2, 2, 2))
    assert len(binding.indices) == len(p0)  # everything is inside
    assert binding.local.min() > 0.0 and binding.local.max() < 1.0


def test_flat_lattices_and_bad_offsets_are_refused():
    p0 = MESHES["capsule"]()
    assert flatness_problem([[1, 0, 0], [0, 1, 0], [1, 1, 0]])  # three edges in one plane
    assert flatness_problem([[1, 0, 0], [0, 0, 0], [0, 0, 1]])
    assert flatness_problem(np.eye(3)) is None
    with pytest.raises(ValueError, match="span no volume"):
        bind_lattice(p0, (2, 2, 2), [0, 0, 0], [[1, 0, 0], [0, 1, 0], [2, 2, 0]])
    with pytest.raises(ValueError, match="divisions must be three whole numbers >= 1"):
        bind_lattice(p0, (2, 0, 2))
    binding = bind_lattice(p0, (2, 2, 2))
    with pytest.raises(ValueError, match=r"\(2\+1\)\(2\+1\)\(2\+1\) = 27 control points"):
        deform_lattice(binding, p0, np.zeros((8, 3)))
    with pytest.raises(ValueError, match="no points to fit a lattice"):
        bind_lattice(np.zeros((0, 3)), (1, 1, 1))
    single = np.zeros((4, 3))  # a mesh collapsed to one point: its bounding box has no volume
    with pytest.raises(ValueError, match="span no volume"):
        bind_lattice(single, (1, 1, 1))
