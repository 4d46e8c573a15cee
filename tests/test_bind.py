"""Resculptor bind: weights, their falloffs, gaps, creases, and the re-bind split."""
import numpy as np
import pytest

from nodes.algo import curve as curves
from nodes.algo.bind import bind_resculptor
from nodes.algo.falloff import donut, shifted_gaussian
from nodes.algo.geodesic import GeodesicSolver
from nodes.values import Curve
from tests.test_geodesic import crease, fold, grid, sphere


def line_curve(a, b, count=6, degree=3):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return Curve(a + np.linspace(0, 1, count)[:, None] * (b - a), degree)


@pytest.mark.parametrize("metric", ["geodesic", "euclidean"])
def test_weights_follow_the_falloffs_and_vanish_at_the_maximum(metric):
    points, faces = grid(41, 41, 0.05, jitter=0.2)
    curve = Curve([[0.5, 0.3, 0.0], [0.8, 0.9, 0.0], [1.2, 1.1, 0.0], [1.5, 1.6, 0.0]], 3)
    b = bind_resculptor(points, faces, curve, falloff_distance=0.4, falloff_curvature=1.0,
                        distance_metric=metric, volume_distance=0.6, volume_width=0.4)
    d = b.distance
    assert np.all(b.weights[d >= 0.4] == 0.0)
    assert np.all(b.weights[d < 0.4] > 0.0)  # flat sheet: no curvature attenuation
    assert np.all(b.volume_weights[d >= 0.6] == 0.0)
    assert np.allclose(b.weights, shifted_gaussian(d / 0.4))
    assert np.allclose(b.volume_weights, donut(d / 0.6, 0.4))
    active = np.zeros(len(points), bool)
    active[b.active] = True
    assert np.array_equal(active, (b.weights > 0) | (b.volume_weights > 0))
    # the parameters are the curve's closest points, s its arclength there
    u, dist = curves.closest_parameters(curve, points[b.active])
    assert np.allclose(b.active_u, u)
    assert np.allclose(b.active_s, curves.arclength_table(curve).s_of_u(u))
    if metric == "euclidean":
        assert np.allclose(d[b.active], dist)
        assert np.all(b.curvature == 0.0)
    else:  # on a plane the surface distance is the Euclidean one, within a few percent
        inner = b.active[dist > 0.05]
        rel = np.abs(d[inner] - np.linalg.norm(points[inner] - curves.evaluate(curve, b.u[inner]), axis=1))
        assert np.mean(rel / d[inner]) < 0.02
    # basis at u_i reproduces the curve
    assert np.allclose(b.basis @ curve.points, curves.evaluate(curve, b.active_u))


def test_far_sheet_of_a_fold_gets_no_weight_though_close_in_space():
    points, faces = fold(gap=0.1)
    curve = line_curve([1.0, 0.0, 0.0], [1.0, 1.0, 0.0])
    b = bind_resculptor(points, faces, curve, falloff_distance=0.5, falloff_curvature=10.0)
    upper = points[:, 2] > 0.09
    lower_near = (points[:, 2] == 0.0) & (np.abs(points[:, 0] - 1.0) < 0.45)
    assert np.all(b.weights[upper] == 0.0)
    assert np.all(b.weights[lower_near] > 0.0)
    # Euclidean distance would reach the upper sheet: the reason for surface distance
    e = bind_resculptor(points, faces, curve, falloff_distance=0.5, falloff_curvature=10.0,
                        distance_metric="euclidean")
    assert np.any(e.weights[upper] > 0.0)


def test_separate_shell_gets_no_weight():
    points, faces = grid(21, 21, 0.05)
    shell_points = points + [0.0, 0.0, 0.03]
    both = np.r_[points, shell_points]
    faces2 = np.r_[faces, faces + len(points)]
    curve = line_curve([0.5, 0.0, 0.0], [0.5, 1.0, 0.0])
    b = bind_resculptor(both, faces2, curve, falloff_distance=0.3, falloff_curvature=1.0)
    assert np.all(b.weights[len(points):] == 0.0) and np.all(np.isinf(b.distance[len(points):]))
    assert np.any(b.weights[: len(points)] > 0.5)


@pytest.mark.parametrize("k, reaches", [(1.2, False), (2.5, True)])
def test_crease_stops_influence_below_its_angle(k, reaches):
    points, faces = crease()
    curve = line_curve([-0.15, 0.0, 0.0], [-0.15, 1.0, 0.0])
    b = bind_resculptor(points, faces, curve, falloff_distance=0.8, falloff_curvature=k)
    past = points[:, 2] > 0.03
    assert b.distance[past].min() < 0.3  # within the distance falloff
    if reaches:
        assert np.all(b.weights[past & (b.distance < 0.7)] > 0.0)
    else:
        assert np.all(b.weights[past] == 0.0)
    before = (points[:, 0] < -0.03) & (b.distance < 0.7)
    assert np.all(b.weights[before] > 0.0)


def test_rebind_reuses_the_mesh_solver_and_matches_a_fresh_bind():
    points, faces = sphere(5000)
    solver = GeodesicSolver(points, faces)
    curve = Curve([[1, 0, 0], [0.9, 0.4, 0.1], [0.6, 0.8, 0.0], [0.3, 0.95, -0.1]], 3)
    first = bind_resculptor(points, faces, curve, 0.3, 1.0, volume_distance=0.2, solver=solver)
    wider = bind_resculptor(points, faces, curve, 0.6, 1.0, volume_distance=0.2, solver=solver)
    fresh = bind_resculptor(points, faces, curve, 0.6, 1.0, volume_distance=0.2)
    assert np.array_equal(wider.weights, fresh.weights)
    assert wider.active_count > first.active_count
    # curvature on a unit sphere is about the distance
    reached = np.isfinite(wider.distance) & (wider.distance > 0.2)
    assert np.allclose(wider.curvature[reached], wider.distance[reached], rtol=0.15)


def test_bad_input_is_refused_with_the_value():
    points, faces = grid(5, 5, 0.1)
    curve = line_curve([0, 0, 0], [0.4, 0.4, 0])
    with pytest.raises(ValueError, match="falloff_distance must be a finite number > 0, got -1"):
        bind_resculptor(points, faces, curve, -1.0, 1.0)
    with pytest.raises(ValueError, match="volume_width"):
        bind_resculptor(points, faces, curve, 1.0, 1.0, volume_width=1.5)
    with pytest.raises(ValueError, match=r"curve: control point 1 is \[nan, 0.0, 0.0\]: coordinates must be finite"):
        bind_resculptor(points, faces, Curve([[0, 0, 0], [np.nan, 0, 0]], 1), 1.0, 1.0)


def test_no_vertex_inside_the_falloff_gives_an_empty_active_set():
    points, faces = grid(5, 5, 0.1)
    b = bind_resculptor(points, faces, line_curve([5, 5, 5], [6, 5, 5]), 0.1, 1.0, distance_metric="euclidean")
    assert b.active_count == 0 and np.all(b.weights == 0.0)


# ---------------------------------------------------------------------------------------------
# The resculptor_bind node


def test_bind_node_outputs_and_reuses_the_mesh_solver():
    from rigraph.values import Mesh
    from nodes import resculpt_nodes
    from nodes.resculpt_nodes import ResculptorBind
    from tests.helpers import run_node

    points, faces = sphere(3000)
    mesh = Mesh(points, faces, name="ball")
    curve = Curve([[1, 0, 0], [0.9, 0.4, 0.1], [0.6, 0.8, 0.0], [0.3, 0.95, -0.1]], 3)
    out = run_node(ResculptorBind, reference=mesh, curve=curve, falloff_distance=0.4)
    solver = resculpt_nodes.cached_solver(mesh)
    again = run_node(ResculptorBind, reference=mesh, curve=curve, falloff_distance=0.6)
    assert resculpt_nodes.cached_solver(mesh) is solver
    assert out["weights"] is out["binding"].weights and not out["weights"].flags.writeable
    assert again["binding"].active_count > 0 and np.count_nonzero(again["weights"]) > np.count_nonzero(out["weights"])
    # a different mesh with the same shape gets its own solver
    other = Mesh(points * 2.0, faces, name="big")
    assert resculpt_nodes.cached_solver(other) is not solver


def test_bind_node_warns_when_nothing_is_in_reach():
    from rigraph.values import Mesh
    from nodes.resculpt_nodes import ResculptorBind
    from tests.helpers import run_node

    points, faces = grid(5, 5, 0.1)
    with pytest.warns(UserWarning, match="resculptor_bind 'resculptor_bind'.*passes the mesh through"):
        out = run_node(ResculptorBind, reference=Mesh(points, faces, name="patch"),
                       curve=line_curve([5, 5, 5], [6, 5, 5]), falloff_distance=0.1, volume_distance=0.1)
    assert out["binding"].active_count == 0


def test_bind_node_refuses_bad_params_by_plug():
    from nodes.resculpt_nodes import ResculptorBind

    with pytest.raises(ValueError, match="> 0"):
        ResculptorBind.input("falloff_distance").validate(0.0)
    with pytest.raises(ValueError, match="< 1"):
        ResculptorBind.input("volume_width").validate(1.0)


def test_curve_far_off_the_surface_reaches_nothing_in_either_metric():
    points, faces = grid(5, 5, 0.1)
    for metric in ("geodesic", "euclidean"):
        b = bind_resculptor(points, faces, line_curve([0, 0, 5], [0.4, 0.4, 5]), 0.5, 1.0, metric, volume_distance=0.5)
        assert b.active_count == 0 and np.all(b.weights == 0.0)
