"""Curve math: evaluation, derivatives, arclength, closest points, frames, fitting."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
from scipy.interpolate import BSpline
from scipy.spatial import cKDTree

from nodes.algo import curve as cv
from nodes.values import Curve


def _random_walk(count, seed, degree=3):
    rng = np.random.default_rng(seed)
    return Curve(np.cumsum(rng.normal(size=(count, 3)), axis=0), degree)


def _smooth(count=12, degree=3):
    t = np.linspace(0, 2 * np.pi, count)
    return Curve(np.stack([np.cos(t) * (2 + t), np.sin(1.5 * t), 0.3 * t], axis=1), degree)


CURVES = {
    "cubic4": Curve([[0, 0, 0], [1, 2, 0], [3, -1, 1], [4, 0, 0]], 3),
    "cubic_walk64": _random_walk(64, 1),
    "cubic_smooth": _smooth(),
    "polyline": _random_walk(9, 2, degree=1),
    "polyline2": Curve([[0, 0, 0], [2, 0, 0]], 1),
}


@pytest.fixture(params=sorted(CURVES))
def curve(request):
    return CURVES[request.param]


def _parameters(count=500, seed=0):
    u = np.random.default_rng(seed).random(count)
    return np.concatenate([[0.0, 1.0, 0.5], u])


def test_evaluate_matches_de_boor_and_scipy(curve):
    u = _parameters()
    reference = cv.evaluate_reference(curve, u)
    scale = np.abs(curve.points).max()
    assert np.abs(cv.evaluate(curve, u) - reference).max() < 1e-12 * scale
    spline = BSpline(cv.knots(curve), curve.points, curve.degree)
    assert np.abs(spline(u) - reference).max() < 1e-12 * scale
    # Compiled path (many parameters) agrees with the numpy path.
    many = np.random.default_rng(1).random(5000)
    coefficients = cv.span_coefficients(curve)
    assert np.abs(cv.evaluate(curve, many) - cv._horner_reference(coefficients, many)).max() < 1e-12 * scale
    reference_coefficients = cv.span_coefficients_reference(curve)
    assert coefficients.shape == reference_coefficients.shape == (len(curve.points) - curve.degree,
                                                                  curve.degree + 1, 3)
    assert np.abs(coefficients - reference_coefficients).max() <= 1e-14 * scale
    for order in range(curve.degree + 2):  # past the degree: zero
        derivative = cv._derivative_coefficients(coefficients, order)
        assert np.array_equal(derivative, cv._derivative_coefficients_reference(coefficients, order))
        assert derivative is not coefficients and derivative.flags.writeable
    # Basis matrix reproduces the points, rows sum to 1; clamped ends hit the end points.
    basis = cv.basis_matrix(curve, u)
    assert np.abs(basis @ curve.points - reference).max() < 1e-12 * scale
    assert np.allclose(np.asarray(basis.sum(axis=1)).ravel(), 1.0)
    assert np.allclose(cv.evaluate(curve, 0.0), curve.points[0], atol=1e-14 * scale)
    assert np.allclose(cv.evaluate(curve, 1.0), curve.points[-1], atol=1e-14 * scale)


def test_knots_are_clamped_uniform():
    curve = CURVES["cubic_walk64"]
    k = cv.knots(curve)
    assert len(k) == 64 + 4
    assert np.all(k[:4] == 0) and np.all(k[-4:] == 1)
    assert np.allclose(np.diff(k[3:-3]), 1 / 61)


def test_derivatives_match_finite_differences_and_basis(curve):
    u = np.random.default_rng(3).uniform(0.01, 0.99, 300)
    # Stay away from polyline corners, where the derivative jumps.
    spans = cv.span_count(curve)
    u = u[np.abs(u * spans - np.round(u * spans)) > 1e-3]
    scale = np.abs(curve.points).max()
    for order in (1, 2):
        h = 1e-5
        lower = cv.derivative(curve, u - h, order - 1)
        upper = cv.derivative(curve, u + h, order - 1)
        numeric = (upper - lower) / (2 * h)
        exact = cv.derivative(curve, u, order)
        assert np.abs(exact - numeric).max() < 1e-5 * scale * spans ** order
        assert np.abs(cv.basis_matrix(curve, u, order) @ curve.points - exact).max() < 1e-9 * scale * spans ** order
    # A polyline has no curvature; a cubic's fourth derivative vanishes.
    if curve.degree == 1:
        assert np.all(cv.derivative(curve, u, 2) == 0)
    assert np.all(cv.derivative(curve, u, 4) == 0)


def test_arclength_matches_fine_integration(curve):
    table = cv.arclength_table(curve)
    speed = lambda x: np.linalg.norm(cv.derivative(curve, x))  # noqa: E731
    breaks = np.linspace(0, 1, cv.span_count(curve) + 1)
    exact = sum(scipy.integrate.quad(speed, a, b, epsabs=1e-13, epsrel=1e-13)[0] for a, b in zip(breaks, breaks[1:]))
    assert abs(table.length - exact) < 1e-11 * exact
    assert abs(cv.curve_length(curve) - exact) < 1e-11 * exact
    if curve.degree == 1:
        assert abs(table.length - np.linalg.norm(np.diff(curve.points, axis=0), axis=1).sum()) < 1e-12 * exact
    # s(u) against a very fine table, and against direct integration at a few parameters.
    u = _parameters(20000, seed=4)
    fine = cv.arclength_table(curve, samples=4096)
    # 1e-9 of the length on smooth curves; a jagged random walk (speed dipping to a tenth of its
    # mean) is within a few 1e-9.
    tolerance = 1e-8 if curve is CURVES["cubic_walk64"] else 1e-9
    assert np.abs(table.s_of_u(u) - fine.s_of_u(u)).max() < tolerance
    for x in (0.123, 0.5, 0.777):
        whole = [b for b in breaks if b < x] + [x]
        part = sum(scipy.integrate.quad(speed, a, b, epsabs=1e-13)[0] for a, b in zip(whole, whole[1:]))
        assert abs(table.s_of_u(x) - part / exact) < 1e-9
    assert table.s_of_u(0.0) == 0.0 and table.s_of_u(1.0) == 1.0


def test_too_coarse_table_is_caught_by_the_same_check():
    """The accuracy check above is sharp: a 21-sample table with linear interpolation fails it."""
    curve = CURVES["cubic_smooth"]
    fine = cv.arclength_table(curve, samples=4096)
    u = np.linspace(0, 1, 21)
    coarse = np.interp(np.linspace(0, 1, 2001), u, fine.s_of_u(u))
    assert np.abs(coarse - fine.s_of_u(np.linspace(0, 1, 2001))).max() > 1e-4


def test_inverse_arclength_round_trips(curve):
    table = cv.arclength_table(curve)
    for count in (30, 3000, 20000):  # the numpy, compiled and threaded paths
        u = np.random.default_rng(count).random(count)
        assert np.abs(table.u_of_s(table.s_of_u(u)) - u).max() < 1e-12
        s = np.random.default_rng(count + 1).random(count)
        assert np.abs(table.s_of_u(table.u_of_s(s)) - s).max() < 1e-13
    s = np.random.default_rng(7).random(20000)
    assert np.abs(table.u_of_s(s) - cv._u_of_s_reference(table.s, table.poly, s)).max() < 1e-13
    assert table.u_of_s(0.0) == 0.0 and table.u_of_s(1.0) == 1.0


def test_unchanged_curve_reparameterization_moves_nothing_visible(curve):
    """A vertex bound at u, moved to u(s(u)) on the same curve, moves < 1e-9 of the length."""
    table = cv.arclength_table(curve)
    u = np.random.default_rng(5).random(20000)
    moved = cv.evaluate(curve, table.u_of_s(table.s_of_u(u)))
    assert np.linalg.norm(moved - cv.evaluate(curve, u), axis=1).max() < 1e-9 * table.length


def test_resample_is_even_in_arclength(curve):
    points = cv.resample(curve, 41)
    table = cv.arclength_table(curve)
    # Distances along the curve between consecutive samples are equal.
    u, _ = cv.closest_parameters(curve, points)
    s = table.s_of_u(u)
    assert np.allclose(np.diff(s), 1 / 40, atol=1e-9)
    assert np.allclose(points[0], curve.points[0]) and np.allclose(points[-1], curve.points[-1])


def test_closest_parameters_match_brute_force(curve):
    rng = np.random.default_rng(6)
    spread = 0.3 * np.ptp(curve.points, axis=0).max()
    queries = curve.points[rng.integers(0, len(curve.points), 400)] + rng.normal(size=(400, 3)) * spread
    queries = np.vstack([queries, cv.evaluate(curve, [0.2, 0.6])])  # points on the curve
    u, distance = cv.closest_parameters(curve, queries)
    grid = np.linspace(0, 1, 400001)
    dense_distance, index = cKDTree(cv.evaluate(curve, grid)).query(queries)
    assert np.all((u >= 0) & (u <= 1))
    assert np.allclose(np.linalg.norm(cv.evaluate(curve, u) - queries, axis=1), distance)
    # Never farther than the dense sampling, and at most what the sampling resolution allows nearer.
    assert np.all(distance <= dense_distance + 1e-12)
    step = np.linalg.norm(cv.derivative(curve, grid[index]), axis=1) / 400000
    assert np.all(dense_distance - distance <= step)
    assert np.allclose(u[-2:], [0.2, 0.6], atol=1e-10) and np.all(distance[-2:] < 1e-10)
    # Where the minimum is interior, u is stationary to ~1e-10 (the foot is perpendicular).
    interior = (u > 1e-9) & (u < 1 - 1e-9) & (distance > 1e-6)
    tangent = cv.unit_tangents(curve, u[interior])
    offset = queries[interior] - cv.evaluate(curve, u[interior])
    if curve.degree == 3:
        assert np.abs(np.einsum("vd,vd->v", tangent, offset)).max() < 1e-9 * spread


def test_closest_parameters_at_the_ends():
    curve = CURVES["cubic4"]
    start_tangent = cv.unit_tangents(curve, 0.0)
    end_tangent = cv.unit_tangents(curve, 1.0)
    queries = np.array([curve.points[0] - 2 * start_tangent, curve.points[-1] + 3 * end_tangent])
    u, distance = cv.closest_parameters(curve, queries)
    assert np.array_equal(u, [0.0, 1.0])
    assert np.allclose(distance, [2, 3])


def _check_frames(tangent, normal, binormal):
    frames = np.stack([tangent, normal, binormal], axis=2)
    assert np.allclose(np.einsum("sji,sjk->sik", frames, frames), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(frames), 1.0)


def test_rotation_minimizing_frames_are_orthonormal_and_follow_the_tangent(curve):
    u = np.linspace(0, 1, 50 * cv.span_count(curve) + 1)
    tangent, normal, binormal = cv.rotation_minimizing_frames(curve, u)
    _check_frames(tangent, normal, binormal)
    d = cv.derivative(curve, u)
    assert np.allclose(tangent, d / np.linalg.norm(d, axis=1)[:, None], atol=1e-12)
    # Deterministic default normal, and the option to pass one.
    assert np.allclose(normal[0], cv.default_normal(tangent[0]))
    given = np.cross(tangent[0], [0.3, -0.5, 0.8])
    _, normal2, _ = cv.rotation_minimizing_frames(curve, u, initial_normal=given)
    assert np.allclose(normal2[0], given / np.linalg.norm(given))


@pytest.mark.parametrize("in_plane", [True, False])
def test_rmf_on_a_planar_curve_does_not_twist(in_plane):
    t = np.linspace(0, 3, 10)
    curve = Curve(np.stack([t, np.sin(2 * t), np.zeros_like(t)], axis=1), 3)
    u = np.linspace(0, 1, 400)
    start = cv.unit_tangents(curve, 0.0)
    initial = np.cross([0, 0, 1], start) if in_plane else np.array([0.0, 0.0, 1.0])
    tangent, normal, binormal = cv.rotation_minimizing_frames(curve, u, initial_normal=initial)
    _check_frames(tangent, normal, binormal)
    if in_plane:
        assert np.abs(normal[:, 2]).max() < 1e-12
    else:
        assert np.allclose(normal, [0, 0, 1], atol=1e-12)


def test_rmf_on_a_helix_minimizes_rotation():
    """On a rotation-minimizing frame, d normal / ds has no binormal component."""
    angle = np.linspace(0, 4 * np.pi, 40)
    curve = Curve(np.stack([np.cos(angle), np.sin(angle), 0.3 * angle], axis=1), 3)
    u = np.linspace(0, 1, 4001)
    tangent, normal, binormal = cv.rotation_minimizing_frames(curve, u)
    _check_frames(tangent, normal, binormal)
    d_normal = np.gradient(normal, u, axis=0)
    speed = np.linalg.norm(cv.derivative(curve, u), axis=1)
    twist = np.einsum("sd,sd->s", d_normal, binormal) / speed
    curvature = np.linalg.norm(np.gradient(tangent, u, axis=0), axis=1) / speed
    assert np.abs(twist[2:-2]).max() < 1e-4 * curvature.max()
    # The Frenet frame of a helix twists: the check would catch a Frenet-like frame.
    frenet_normal = np.gradient(tangent, u, axis=0)
    frenet_normal /= np.linalg.norm(frenet_normal, axis=1)[:, None]
    frenet_binormal = np.cross(tangent, frenet_normal)
    frenet_twist = np.einsum("sd,sd->s", np.gradient(frenet_normal, u, axis=0), frenet_binormal) / speed
    assert np.abs(frenet_twist[2:-2]).min() > 1e-2 * curvature.max()


def test_tangent_with_coincident_end_control_points():
    curve = Curve([[0, 0, 0], [0, 0, 0], [1, 1, 0], [2, 0, 0], [3, 0, 0], [3, 0, 0]], 3)
    tangent = cv.unit_tangents(curve, np.array([0.0, 1.0]))
    near = cv.evaluate(curve, np.array([1e-4, 1 - 1e-4]))
    chord = np.array([near[0] - curve.points[0], curve.points[-1] - near[1]])
    chord /= np.linalg.norm(chord, axis=1)[:, None]
    assert np.allclose(tangent, chord, atol=1e-3)


def test_fit_cubic_interpolates_and_approximates():
    rng = np.random.default_rng(8)
    points = np.cumsum(rng.uniform(0.5, 1.5, size=(7, 3)), axis=0)
    fit = cv.fit_cubic_through(points)
    assert fit.degree == 3 and len(fit.points) == 7
    u = cv.chord_parameters(points)
    assert np.abs(cv.evaluate(fit, u) - points).max() < 1e-8
    # Least squares: a dense sampling of a cubic is recovered by a fit with its control count.
    source = _smooth(10)
    dense = cv.evaluate(source, np.linspace(0, 1, 300))
    refit = cv.fit_cubic_through(dense, count=10, parameters=np.linspace(0, 1, 300))
    assert np.abs(refit.points - source.points).max() < 1e-6
    # Two points give a straight cubic with 4 control points.
    line = cv.fit_cubic_through([[0, 0, 0], [3, 0, 0]])
    assert len(line.points) == 4 and np.allclose(cv.evaluate(line, np.linspace(0, 1, 9))[:, 1:], 0)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="finite"):
        cv.evaluate(CURVES["cubic4"], [0.5, np.nan])
    assert np.allclose(cv.evaluate(CURVES["cubic4"], [-1.0, 2.0]), CURVES["cubic4"].points[[0, -1]])


@pytest.mark.parametrize("degree, count", [(3, 4), (3, 9), (1, 2), (1, 7)])
def test_the_cores_sampling_agrees_with_the_curve_module(degree, count):
    from rigraph.values import sample_curve

    rng = np.random.default_rng(count)
    curve = Curve(rng.normal(size=(count, 3)), degree)
    assert np.allclose(sample_curve(curve, 101), cv.evaluate(curve, np.linspace(0, 1, 101)), atol=1e-12)
