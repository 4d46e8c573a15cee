"""Wire deformer (PEERS.md, "Wires"): every "Must hold" line, checked against a plain numpy
reference of the page's formula written here, plus the compiled kernel against its reference."""
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from nodes.algo import procedural
from nodes.algo.curve import derivative, evaluate, evaluate_reference
from nodes.algo.wire import bind_wire, closest_on_curve, deform_wire, deform_wire_reference
from nodes.values import Curve

RNG = np.random.default_rng(14)


def arm():
    return procedural.arm()


def capsule():
    return procedural.capsule(radius=0.1, length=1.0, rings=40, segments=24)


MESHES = {"arm": arm, "capsule": capsule}


def base_curves(part):
    """A cubic and a polyline near each part (both on or inside the mesh)."""
    if "bicep" in part.curves:
        cubic = Curve(part.curves["bicep"], 3)
    else:  # the capsule: its axis moved toward one side of the wall
        cubic = Curve(part.curves["axis"] + [0.06, 0.0, 0.0], 3)
    polyline = Curve(part.curves["axis"] + [0.0, 0.01, 0.0], 1)
    return {"cubic": cubic, "polyline": polyline}


def closest_slow(curve, point, samples=4000):
    """The page's exact closest point: the best of a dense sampling, refined
    by a root of ``C'(u) . (C(u) - p)`` in the samples around it (or kept at an end)."""
    u = np.linspace(0.0, 1.0, samples + 1)
    best = int(np.argmin(np.linalg.norm(evaluate(curve, u) - point, axis=1)))
    candidates = [u[best]]
    for low, high in ((max(best - 1, 0), best), (best, min(best + 1, samples))):
        g = lambda x: np.dot(derivative(curve, x), evaluate_reference(curve, np.array([x]))[0] - point)  # noqa: E731
        if low != high and g(u[low]) * g(u[high]) < 0:
            candidates.append(brentq(g, u[low], u[high], xtol=1e-15))
    distances = [np.linalg.norm(evaluate_reference(curve, np.array([c]))[0] - point) for c in candidates]
    return candidates[int(np.argmin(distances))]


def page_wire(points, reference, base: Curve, wire: Curve, r, s, rotation, envelope, indices):
    """PEERS.md's wire, vertex by vertex: bind on the reference, then scale, rotate, translate."""
    out = np.array(points, dtype=np.float64)
    for i in indices:
        u = closest_slow(base, reference[i])
        c = evaluate_reference(base, np.array([u]))[0]
        x = np.linalg.norm(reference[i] - c) / r
        f = (1 - x * x) ** 2 if x < 1 else 0.0
        p = points[i]
        p1 = c + (1 + (s - 1) * f) * (p - c)
        rb, wb = derivative(base, u), derivative(wire, u)
        axis = np.cross(rb, wb)
        if np.linalg.norm(axis) > 0:
            theta = np.arccos(np.clip(np.dot(rb, wb) / np.linalg.norm(rb) / np.linalg.norm(wb), -1, 1))
            turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rotation * f * theta)
            p2 = c + turn.apply(p1 - c)
        else:
            p2 = p1
        moved = p2 + f * (evaluate_reference(wire, np.array([u]))[0] - c)
        out[i] = p + envelope * (moved - p)
    return out


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("kind", ["cubic", "polyline"])
def test_bind_finds_the_exact_closest_point_on_the_base(mesh, kind):
    part = MESHES[mesh]()
    curve = base_curves(part)[kind]
    chosen = RNG.choice(len(part.points), 40, replace=False)
    u, distance = closest_on_curve(curve, part.points[chosen])
    slow = np.array([closest_slow(curve, part.points[i]) for i in chosen])
    slow_distance = np.linalg.norm(evaluate_reference(curve, slow) - part.points[chosen], axis=1)
    assert np.abs(distance - slow_distance).max() < 1e-9
    assert np.abs(np.linalg.norm(evaluate(curve, u) - part.points[chosen], axis=1) - distance).max() < 1e-12


def test_polyline_closest_point_is_not_the_nearest_vertex_s_segments():
    # a long middle segment passes close to the query while four short ones bunch far away
    curve = Curve([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0], [10, 0, 0], [10.01, 0, 0]], 1)
    u, distance = closest_on_curve(curve, [[5.0, 0.1, 0.0]])
    assert distance[0] == pytest.approx(0.1, abs=1e-12)
    assert evaluate(curve, u)[0] == pytest.approx([5.0, 0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("kind", ["cubic", "polyline"])
def test_an_unchanged_wire_at_scale_1_leaves_the_mesh_bit_for_bit(mesh, kind):
    part = MESHES[mesh]()
    base = base_curves(part)[kind]
    binding = bind_wire(part.points, base, 0.2)
    assert binding.affected_count > 50
    deformed = part.points + RNG.normal(scale=0.01, size=part.points.shape)  # an input below the wire
    for rotation in (0.0, 0.4, 1.0):
        out = deform_wire(binding, deformed, base.with_points(base.points.copy()), 1.0, rotation, 1.0)
        assert np.array_equal(out, deformed)


@pytest.mark.parametrize("mesh", sorted(MESHES))
@pytest.mark.parametrize("kind", ["cubic", "polyline"])
def test_a_translated_wire_moves_every_point_by_exactly_f_t(mesh, kind):
    part = MESHES[mesh]()
    base = base_curves(part)[kind]
    r = 0.15
    binding = bind_wire(part.points, base, r)
    t = np.array([0.03, -0.02, 0.05])
    out = deform_wire(binding, part.points, base.with_points(base.points + t), 1.0, 1.0, 1.0)
    # F from the page's formula on exact closest distances, written here
    _, distance = closest_on_curve(base, part.points)
    x = distance / r
    f = np.where(x < 1, (1 - x ** 2) ** 2, 0.0)
    diagonal = np.linalg.norm(np.ptp(part.points, axis=0))
    assert np.abs(out - (part.points + f[:, None] * t)).max() <= 1e-12 * diagonal


@pytest.mark.parametrize("mesh", sorted(MESHES))
def test_points_beyond_the_dropoff_distance_are_bit_for_bit_unchanged(mesh):
    part = MESHES[mesh]()
    base = base_curves(part)["cubic"]
    r = 0.08
    binding = bind_wire(part.points, base, r)
    wire = base.with_points(base.points + RNG.normal(scale=0.05, size=base.points.shape))
    deformed = part.points + RNG.normal(scale=0.01, size=part.points.shape)
    out = deform_wire(binding, deformed, wire, 1.7, 1.0, 0.8)
    _, distance = closest_on_curve(base, part.points)
    beyond = distance >= r
    assert beyond.sum() > 100 and (~beyond).sum() > 50
    assert np.array_equal(out[beyond], deformed[beyond])
    assert np.all(np.any(out[~beyond] != deformed[~beyond], axis=1)[distance[~beyond] < 0.9 * r])


@pytest.mark.parametrize("kind", ["cubic", "polyline"])
def test_scale_rotation_and_translation_follow_the_page_vertex_by_vertex(kind):
    part = arm()
    base = base_curves(part)[kind]
    r, s, rotation, envelope = 0.12, 1.4, 0.7, 0.9
    wire = base.with_points(base.points + RNG.normal(scale=0.03, size=base.points.shape))
    deformed = part.points + RNG.normal(scale=0.005, size=part.points.shape)
    binding = bind_wire(part.points, base, r)
    chosen = RNG.choice(binding.indices, 60, replace=False)
    expected = page_wire(deformed, part.points, base, wire, r, s, rotation, envelope, chosen)
    out = deform_wire(binding, deformed, wire, s, rotation, envelope)
    assert np.abs(out[chosen] - expected[chosen]).max() < 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_compiled_kernel_matches_its_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    part = procedural.capsule(rings=100, segments=48)  # enough vertices for the threaded build
    base = Curve(part.curves["axis"] + rng.normal(scale=0.01, size=(5, 3)), 3)
    binding = bind_wire(part.points, base, rng.uniform(0.12, 0.3))
    assert binding.affected_count >= 4096
    wire = base.with_points(base.points + rng.normal(scale=0.05, size=base.points.shape))
    points = part.points + rng.normal(scale=0.01, size=part.points.shape)
    args = (binding, points, wire, rng.uniform(0, 2), rng.uniform(0, 1), rng.uniform(0, 1))
    for threaded in (False, True):
        assert np.abs(deform_wire(*args, threaded=threaded) - deform_wire_reference(*args)).max() < 1e-13


def test_curves_that_do_not_match_are_refused():
    part = capsule()
    base = base_curves(part)["cubic"]
    binding = bind_wire(part.points, base, 0.2)
    with pytest.raises(ValueError, match="6 control points of degree 3 but the base curve has 5"):
        deform_wire(binding, part.points, Curve(np.zeros((6, 3)) + [0, np.arange(6)[0], 0], 3))
    with pytest.raises(ValueError, match="dropoff_distance must be > 0"):
        bind_wire(part.points, base, 0.0)
    with pytest.raises(ValueError, match="bound to a reference mesh of"):
        deform_wire(binding, part.points[:-1], base)
