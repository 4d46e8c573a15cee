"""Resculpt methods: RBF, pose drivers, relax, simplify, linearize, dynamics, sculpt (issue 5)."""
from __future__ import annotations

import itertools
import random

import numpy as np
import pytest

from nodes.algo import curve as curve_algo
from nodes.algo.curve_offsets import control_frames, control_frames_reference, offsets_to_world, \
    offsets_to_world_reference
from nodes.algo.dynamics import DynamicsState, dynamics_energy, dynamics_rest, dynamics_step, \
    dynamics_step_reference
from nodes.algo.linearize import linearize_points
from nodes.algo.pose_drivers import matrix_from_quaternion, pose_driver, rotation_driver
from nodes.algo.rbf import KERNELS, RBFError, rbf_bind, rbf_evaluate, rbf_evaluate_reference
from nodes.algo.relax import relax_operator, relax_points
from nodes.algo.simplify import simplify_points
from nodes.algo.sampling import control_parameters
from nodes.methods import CurveDynamics, CurveLinearize, CurveRelax, CurveSculpt, CurveSimplify, PoseSpaceOffset
from nodes.values import Curve, Pose
from rigraph.registry import get_node_type
from tests.helpers import node_inputs, run_node

METHODS = {"pose_space_offset": PoseSpaceOffset, "curve_relax": CurveRelax, "curve_simplify": CurveSimplify,
           "curve_linearize": CurveLinearize, "curve_dynamics": CurveDynamics, "curve_sculpt": CurveSculpt}


def rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return matrix_from_quaternion([np.cos(angle / 2), *(np.sin(angle / 2) * axis)])


def uneven_curves():
    """A few unevenly spaced, bent curves (#P by 3 control points)."""
    rng = np.random.default_rng(7)
    curves = []
    for count in (6, 12, 40):
        u = np.sort(np.concatenate([[0.0, 1.0], rng.random(count - 2)]))
        curves.append(np.c_[np.cos(3 * u), np.sin(3 * u), u ** 2])
    zigzag = np.c_[np.linspace(0, 1, 9) ** 2, 0.1 * (-1.0) ** np.arange(9), np.zeros(9)]
    curves.append(zigzag)
    return curves


def spacing_variation(points) -> float:
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return float(steps.std() / steps.mean())


def neck_curve(count=8, degree=3) -> Curve:
    t = np.linspace(0.0, 1.0, count)
    return Curve(np.c_[0.2 * np.sin(2 * t), t, 0.1 * t ** 2], degree)


inputs_for = node_inputs


# ---------------------------------------------------------------------------------------------- contract


def test_node_types_are_registered_under_their_public_names():
    for name, node_type in METHODS.items():
        assert get_node_type(name) is node_type


@pytest.mark.parametrize("degree", [1, 3])
def test_every_method_keeps_degree_and_count(degree):
    curve = neck_curve(9, degree)
    examples = [{"pose": [1.0], "offsets": [[0.0, 0.1, 0.0]] * 9}]
    cases = {
        "pose_space_offset": dict(examples=examples, driver_values=[0.5]),
        "curve_relax": {}, "curve_simplify": dict(control_points=5), "curve_linearize": dict(amount=0.5),
        "curve_sculpt": dict(offsets=[[0.1, 0.0, 0.0]] * 9),
    }
    for name, values in cases.items():
        out = run_node(METHODS[name], curve=curve, **values)["out"]
        assert out.degree == degree and out.points.shape == curve.points.shape, name
        assert not out.points.flags.writeable
        assert not np.allclose(out.points, curve.points), f"{name} did nothing"
    outputs, _ = CurveDynamics("d").compute(inputs_for(CurveDynamics, curve=curve), None)
    assert outputs["out"].degree == degree and outputs["out"].points.shape == curve.points.shape


@pytest.mark.parametrize("name", ["curve_relax", "curve_simplify", "curve_linearize", "curve_sculpt",
                                  "pose_space_offset"])
def test_amount_zero_passes_the_curve_through(name):
    curve = neck_curve(9)
    values = {"curve_sculpt": dict(offsets=[[0.1, 0.0, 0.0]] * 9),
              "pose_space_offset": dict(examples=[{"pose": [1.0], "offsets": [[0.0, 0.1, 0.0]] * 9}],
                                        driver_values=[0.5])}.get(name, {})
    assert run_node(METHODS[name], curve=curve, amount=0.0, **values)["out"] is curve


# ---------------------------------------------------------------------------------------------- RBF


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("count,dimension", [(1, 1), (2, 3), (5, 2), (9, 4), (3, 6)])
def test_rbf_is_exact_at_examples_and_zero_at_rest(kernel, count, dimension):
    rng = np.random.default_rng(count * 10 + dimension)
    drivers = rng.standard_normal((count, dimension))
    values = rng.standard_normal((count, 12))
    rbf = rbf_bind(drivers, values, kernel)
    assert np.allclose(rbf_evaluate(rbf, drivers), values, atol=1e-9)
    assert np.allclose(rbf_evaluate(rbf, np.zeros(dimension)), 0.0, atol=1e-9)
    probe = rng.standard_normal(dimension)
    assert np.allclose(rbf_evaluate(rbf, probe), rbf_evaluate_reference(rbf, probe), atol=1e-12)


def test_rbf_gaussian_falls_back_to_rest_far_away_and_radius_matters():
    drivers, values = np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([[1.0], [2.0]])
    narrow, wide = rbf_bind(drivers, values, radius=0.3), rbf_bind(drivers, values, radius=3.0)
    assert abs(rbf_evaluate(narrow, [50.0, 50.0])[0]) < 1e-12
    assert not np.isclose(rbf_evaluate(narrow, [0.5, 0.5])[0], rbf_evaluate(wide, [0.5, 0.5])[0])


def test_rbf_singular_example_sets_are_refused_by_name():
    drivers = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(RBFError, match=r"examples\[0\] and examples\[2\]"):
        rbf_bind(drivers, np.ones((3, 3)))
    with pytest.raises(RBFError, match=r"examples\[1\] is at the rest pose"):
        rbf_bind(np.array([[1.0, 0.0], [0.0, 0.0]]), np.ones((2, 3)))
    rbf = rbf_bind(np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[1.0], [0.0]]))  # a zero rest example is fine
    assert abs(rbf_evaluate(rbf, [0.0, 0.0])[0]) < 1e-12


# ---------------------------------------------------------------------------------------------- drivers


def test_rotation_drivers_measure_angles_swing_and_twist():
    axis = np.array([0.0, 1.0, 0.0])
    twist, swing = rotation(axis, 0.6), rotation([1.0, 0.0, 0.3], 0.4)  # swing axis not perpendicular...
    swing = rotation(np.cross(axis, [0.3, 0.0, 1.0]), 0.4)  # ...use a perpendicular one
    assert np.isclose(rotation_driver(twist, "angle", axis)[0], 0.6)
    assert np.isclose(rotation_driver(rotation(axis, -2.5), "angle", axis)[0], -2.5)
    values = rotation_driver(swing @ twist, "swing_twist", axis)
    assert np.isclose(values[2], 0.6) and np.isclose(np.linalg.norm(values[:2]), 0.4)
    assert np.allclose(rotation_driver(swing, "swing_twist", axis)[2], 0.0, atol=1e-12)
    vector = rotation_driver(swing @ twist, "quaternion")
    cosine = (np.trace(swing @ twist) - 1) / 2
    assert np.isclose(np.linalg.norm(vector), np.arccos(cosine))
    for mode in ("angle", "swing_twist", "quaternion"):
        assert np.allclose(rotation_driver(np.eye(3), mode, axis), 0.0)


def test_pose_drivers_are_relative_to_parent_and_rest():
    def world(parent_rotation, child_local):
        parent = np.eye(4)
        parent[:3, :3] = parent_rotation
        child = np.eye(4)
        child[:3, :3] = child_local
        child[:3, 3] = [0, 1, 0]
        return np.stack([parent, parent @ child])

    rest_local = rotation([1, 0, 0], 0.3)
    rest = Pose(("spine", "neck"), world(np.eye(3), rest_local))
    bent = rotation([0, 0, 1], 0.5)
    for parent_rotation in (np.eye(3), rotation([0, 1, 1], 1.1)):  # the parent's motion does not count
        pose = Pose(("spine", "neck"), world(parent_rotation, rest_local @ bent))
        values = pose_driver(pose, "neck", "quaternion", parent="spine", rest_pose=rest)
        assert np.allclose(values, [0.0, 0.0, 0.5])
    assert np.allclose(pose_driver(rest, "neck", "swing_twist", parent="spine", rest_pose=rest), 0.0)
    with pytest.raises(ValueError, match="'head' is not in the pose"):
        pose_driver(rest, "head", "angle")


# ---------------------------------------------------------------------------------------------- pose space


def pose_examples(count):
    rng = np.random.default_rng(3)
    return [{"pose": list(pose), "offsets": (0.05 * rng.standard_normal((count, 3))).tolist()}
            for pose in ([1.0, 0.0], [0.0, 1.0], [0.7, 0.7], [-1.0, 0.2])]


@pytest.mark.parametrize("kernel", KERNELS)
def test_pose_space_offset_reproduces_examples_and_is_zero_at_rest(kernel):
    curve = neck_curve(10)
    examples = pose_examples(10)
    for example in examples:
        out = run_node(PoseSpaceOffset, curve=curve, examples=examples, kernel=kernel,
                       driver_values=example["pose"])["out"]
        expected = curve.points + offsets_to_world(curve, np.array(example["offsets"]), "local")
        assert np.allclose(out.points, expected, atol=1e-9)
    rest = run_node(PoseSpaceOffset, curve=curve, examples=examples, kernel=kernel, driver_values=[0.0, 0.0])
    assert np.allclose(rest["out"].points, curve.points, atol=1e-12)
    assert rest["driver_vector"] == [0.0, 0.0]


def test_pose_space_offsets_follow_a_rotating_curve():
    curve = neck_curve(10)
    examples = pose_examples(10)
    base = run_node(PoseSpaceOffset, curve=curve, examples=examples, driver_values=[0.4, 0.5])["out"].points
    for axis, angle in (([1, 0, 0], 0.9), ([0.3, 1, -0.2], 2.4), ([0, 0, 1], -1.3)):
        turn, shift = rotation(axis, angle), np.array([0.5, -2.0, 1.0])
        moved = curve.with_points(curve.points @ turn.T + shift)
        out = run_node(PoseSpaceOffset, curve=moved, examples=examples, driver_values=[0.4, 0.5])["out"].points
        assert np.allclose(out, base @ turn.T + shift, atol=1e-9)
        # world-space offsets would not have turned: the test can tell the difference
        assert not np.allclose(out - moved.points, base - curve.points, atol=1e-3)


def test_pose_space_offset_reads_joint_rotations():
    curve = neck_curve(6)
    names = ("spine", "neck")

    def pose_for(angle):
        matrices = np.tile(np.eye(4), (2, 1, 1))
        matrices[1, :3, :3] = rotation([1, 0, 0], angle)
        return Pose(names, matrices)

    offsets = [[0.0, 0.1, 0.0]] * 6
    common = dict(curve=curve, drivers=[{"joint": "neck", "parent": "spine", "mode": "angle", "axis": [1, 0, 0]}],
                  examples=[{"pose": [0.8], "offsets": offsets}], rest_pose=pose_for(0.0))
    result = run_node(PoseSpaceOffset, pose=pose_for(0.8), **common)
    assert np.isclose(result["driver_vector"][0], 0.8)
    assert np.allclose(result["out"].points - curve.points, offsets_to_world(curve, np.array(offsets)), atol=1e-9)
    assert np.allclose(run_node(PoseSpaceOffset, pose=pose_for(0.0), **common)["out"].points, curve.points)
    with pytest.raises(ValueError, match="no pose is connected"):
        run_node(PoseSpaceOffset, **common)


def test_pose_space_offset_errors_name_the_problem():
    curve = neck_curve(6)
    with pytest.raises(ValueError, match="has 10 offsets but the curve has 6 control points"):
        run_node(PoseSpaceOffset, curve=curve, examples=pose_examples(10), driver_values=[0.1, 0.1])
    duplicated = pose_examples(6) + [pose_examples(6)[1]]
    problems = PoseSpaceOffset.check({"examples": duplicated, "drivers": [], "kernel": "gaussian", "radius": 0.0})
    assert any("examples[1] and examples[4]" in message for _, message in problems)
    with pytest.raises(ValueError, match="driver values"):
        PoseSpaceOffset.input("examples").validate([{"pose": [1.0], "offsets": [[0, 0, 0]]},
                                                    {"pose": [1.0, 2.0], "offsets": [[0, 0, 0]]}])
    with pytest.raises(ValueError, match="mode must be one of"):
        PoseSpaceOffset.input("drivers").validate([{"joint": "neck", "mode": "euler"}])


def test_methods_compose_in_order():
    curve = Curve(uneven_curves()[1], 3)
    examples = pose_examples(12)
    pose_values = dict(examples=examples, driver_values=[0.7, 0.7])
    relax_first = run_node(PoseSpaceOffset, curve=run_node(CurveRelax, curve=curve)["out"], **pose_values)["out"]
    pose_first = run_node(CurveRelax, curve=run_node(PoseSpaceOffset, curve=curve, **pose_values)["out"])["out"]
    assert np.abs(relax_first.points - pose_first.points).max() > 1e-3


# ---------------------------------------------------------------------------------------------- frames, sculpt


@pytest.mark.parametrize("degree", [1, 3])
def test_fast_frames_match_the_curve_module(degree):
    for points in uneven_curves():
        curve = Curve(points, degree)
        fast, reference = control_frames(curve), control_frames_reference(curve)
        for a, b in zip(fast, reference):
            assert np.allclose(a, b, atol=1e-10)
        offsets = np.random.default_rng(1).standard_normal(points.shape)
        assert np.allclose(offsets_to_world(curve, offsets), offsets_to_world_reference(curve, offsets), atol=1e-10)


def test_curve_sculpt_world_and_local_offsets():
    curve = neck_curve(7)
    offsets = np.random.default_rng(2).standard_normal((7, 3)) * 0.1
    world = run_node(CurveSculpt, curve=curve, offsets=offsets.tolist())["out"]
    assert np.array_equal(world.points, curve.points + offsets)
    local = run_node(CurveSculpt, curve=curve, offsets=offsets.tolist(), space="local")["out"]
    tangent, normal, binormal = control_frames(curve)
    assert np.allclose(local.points - curve.points, offsets[:, :1] * tangent + offsets[:, 1:2] * normal
                       + offsets[:, 2:] * binormal)
    turn = rotation([1, 2, 3], 0.7)
    turned = run_node(CurveSculpt, curve=curve.with_points(curve.points @ turn.T), offsets=offsets.tolist(),
                      space="local")["out"]
    assert np.allclose(turned.points, local.points @ turn.T, atol=1e-10)
    assert CurveSculpt.input("offsets").animatable
    with pytest.raises(ValueError, match="3 offsets but the curve has 7 control points"):
        run_node(CurveSculpt, curve=curve, offsets=[[0, 0, 0]] * 3)
    with pytest.raises(ValueError, match=r"offsets\[1\] has 2 values"):
        CurveSculpt.input("offsets").validate([[0, 0, 0], [1, 2]])


# ---------------------------------------------------------------------------------------------- relax


@pytest.mark.parametrize("strength", [0.25, 0.5, 1.0])
def test_relax_evens_spacing_every_iteration_and_pins_the_ends(strength):
    for points in uneven_curves()[:3]:  # the unevenly spaced ones (the zigzag's steps are even)
        variations = [spacing_variation(relax_points(points, k, strength)) for k in range(12)]
        assert all(b < a for a, b in zip(variations, variations[1:])), variations
        relaxed = relax_points(points, 25, strength)
        assert np.array_equal(relaxed[[0, -1]], points[[0, -1]])


def test_relax_operator_equals_passes_one_by_one():
    points = uneven_curves()[2]
    current = points.copy()
    for _ in range(7):
        midpoints = 0.5 * (current[:-2] + current[2:])
        current[1:-1] += 0.25 * (midpoints - current[1:-1])
    assert np.allclose(relax_operator(len(points), 7, 0.5) @ points, current, atol=1e-13)


@pytest.mark.parametrize("degree", [1, 3])
def test_relax_preserves_length_within_a_tenth_of_a_percent(degree):
    for points in uneven_curves():
        curve = Curve(points, degree)
        length = curve_algo.curve_length(curve)
        for iterations in (1, 10, 200):
            out = run_node(CurveRelax, curve=curve, iterations=iterations, preserve_length=True)["out"]
            assert abs(curve_algo.curve_length(out) / length - 1.0) < 1e-3
            assert np.array_equal(out.points[[0, -1]], points[[0, -1]])
        shorter = run_node(CurveRelax, curve=curve, iterations=50)["out"]
        assert curve_algo.curve_length(shorter) < 0.999 * length


# ---------------------------------------------------------------------------------------------- linearize


@pytest.mark.parametrize("degree,tolerance", [(1, 1e-9), (3, 5e-3)])
def test_linearize_at_one_is_straight_with_the_same_arclength_distribution(degree, tolerance):
    u = np.linspace(0.0, 1.0, 801)
    for points in uneven_curves()[:3]:
        curve = Curve(points, degree)
        out = run_node(CurveLinearize, curve=curve, amount=1.0)["out"]
        direction = (points[-1] - points[0]) / np.linalg.norm(points[-1] - points[0])
        relative = out.points - points[0]
        assert np.abs(relative - np.outer(relative @ direction, direction)).max() < 1e-12
        s_in = curve_algo.arclength_table(curve).s_of_u(u)
        s_out = curve_algo.arclength_table(out).s_of_u(u)
        assert np.abs(s_in - s_out).max() < tolerance
        assert run_node(CurveLinearize, curve=curve, amount=0.0)["out"] is curve
        half = run_node(CurveLinearize, curve=curve, amount=0.5)["out"]
        assert np.allclose(half.points, 0.5 * (points + out.points))


def test_linearize_leaves_a_straight_curve_where_it_is():
    t = np.linspace(0, 1, 8) ** 1.7
    straight = Curve(np.outer(t, [1.0, 2.0, -0.5]), 1)
    assert np.allclose(linearize_points(straight.points, 1), straight.points, atol=1e-14)


@pytest.mark.parametrize("count", [4, 6, 11])
def test_linearize_fractions_are_the_fit_of_the_sampled_curves_chord_lengths(count):
    """The per-frame fractions (compiled) against the plain formula: sample the curve, measure
    its chords, fit s(u) by the least-squares operator; and against the numpy version."""
    from nodes.algo.linearize import SAMPLES, _fit, arclength_fractions, arclength_fractions_reference
    from nodes.algo.sampling import curve_samples_matrix

    rng = np.random.default_rng(count)
    for _ in range(5):
        points = np.cumsum(rng.normal(size=(count, 3)), axis=0) + rng.normal(scale=1e3, size=3)
        sampled = curve_samples_matrix(count, 3, SAMPLES) @ points
        lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(sampled, axis=0), axis=1))])
        interior, last = _fit(count, 3, SAMPLES)
        expected = np.concatenate([[0.0], interior @ (lengths / lengths[-1] - last), [1.0]])
        fractions = arclength_fractions(points, 3)
        assert fractions.shape == (count,)
        assert np.allclose(fractions, expected, rtol=0, atol=1e-11)
        assert np.allclose(arclength_fractions(points - points[0], 3), expected, rtol=0, atol=1e-11)
        far = points + 1e6  # chords measured from the first point: the same fractions, bit for bit
        assert np.array_equal(arclength_fractions(far, 3), arclength_fractions(far - far[0], 3))
        assert np.allclose(fractions, arclength_fractions_reference(points, 3), rtol=0, atol=1e-13)
    for degenerate in (np.zeros((count, 3)), np.full((count, 3), np.nan)):
        assert arclength_fractions(degenerate, 3) is None and arclength_fractions_reference(degenerate, 3) is None


# ---------------------------------------------------------------------------------------------- simplify


@pytest.mark.parametrize("degree", [1, 3])
def test_simplify_amount_zero_changes_nothing_and_ends_stay(degree):
    for points in uneven_curves():
        curve = Curve(points, degree)
        assert run_node(CurveSimplify, curve=curve, amount=0.0)["out"] is curve
        assert run_node(CurveSimplify, curve=curve, control_points=len(points))["out"] is curve
        simple = simplify_points(points, degree, 4, 1.0)
        assert np.allclose(simple[[0, -1]], points[[0, -1]], atol=1e-12)
        half = simplify_points(points, degree, 4, 0.5)
        assert np.allclose(half, 0.5 * (points + simple))


def test_simplify_reproduces_what_fewer_points_can_express():
    # a curve linear in u (control points at their Greville abscissae on a line) is in every
    # spline space, so the refit must give it back; a bent one must change
    count = 12
    line = np.outer(control_parameters(count, 3), [1.0, 0.5, -2.0])
    assert np.allclose(simplify_points(line, 3, 4, 1.0), line, atol=1e-9)
    bent = uneven_curves()[1]
    assert np.abs(simplify_points(bent, 3, 4, 1.0) - bent).max() > 1e-2
    with pytest.raises(ValueError, match="too few for a degree-3 curve"):
        run_node(CurveSimplify, curve=Curve(bent, 3), control_points=3)


# ---------------------------------------------------------------------------------------------- dynamics

CHAIN = np.c_[np.zeros(12), np.linspace(0.0, 1.0, 12), np.zeros(12)]


def swinging_goal(frame, stop=24):
    f = min(frame, stop)
    angle = 1.2 * np.sin(f / stop * np.pi / 2)
    return CHAIN @ rotation([0, 0, 1], angle).T + [0.05 * f, 0.0, 0.0]


PARAMETERS = [
    dict(),
    dict(stiffness=0.0, damping=0.0, pin_root=True, gravity=(0.0, -9.8, 0.0)),
    dict(stiffness=1e6, damping=0.0, mass=1e-6),
    dict(stiffness=1e6, damping=1e4, mass=1e-6, substeps=1),
    dict(stiffness=1.0, damping=0.0, mass=1e4, substeps=1, gravity=(0.0, -9.8, 0.0)),
    dict(stiffness=10.0, damping=0.0, length_strength=0.5, pin_root=False),
    dict(stiffness=300.0, damping=1e4, substeps=64, iterations=64),
]


@pytest.mark.parametrize("params", PARAMETERS)
def test_dynamics_kernel_matches_numpy_reference(params):
    fast = slow = dynamics_rest(swinging_goal(0))
    frames = 20 if params.get("substeps", 4) * params.get("iterations", 4) <= 64 else 4  # the reference is slow
    for frame in range(1, frames):
        goal = swinging_goal(frame)
        fast = dynamics_step(fast, goal, 1 / 24, **params)
        slow = dynamics_step_reference(slow, goal, 1 / 24, **params)
        assert np.allclose(fast.positions, slow.positions, rtol=1e-10, atol=1e-10)
        assert np.allclose(fast.velocities, slow.velocities, rtol=1e-8, atol=1e-8)


def test_dynamics_at_rest_on_a_still_goal_stays_put():
    state = dynamics_rest(CHAIN)
    for _ in range(48):
        state = dynamics_step(state, CHAIN, 1 / 24)
    assert np.array_equal(state.positions, CHAIN) and not np.any(state.velocities)


@pytest.mark.parametrize("params", [
    dict(), dict(stiffness=1e6, damping=0.0, mass=1e-6), dict(stiffness=1e6, damping=1e4, mass=1e-6, substeps=1),
    dict(stiffness=300.0, damping=20.0, substeps=16, iterations=16),
    dict(stiffness=10.0, damping=2.0, length_strength=0.5, pin_root=False),
])
def test_dynamics_settles_on_the_goal_after_it_stops(params):
    state = dynamics_rest(swinging_goal(0))
    for frame in range(1, 24):
        state = dynamics_step(state, swinging_goal(frame), 1 / 24, **params)
    assert np.abs(state.positions - swinging_goal(24)).max() > 1e-3 or params.get("stiffness") == 1e6
    for frame in range(24, 24 + 24 * 30):
        state = dynamics_step(state, swinging_goal(frame), 1 / 24, **params)
    assert np.abs(state.positions - swinging_goal(24)).max() < 1e-6


def test_dynamics_under_gravity_comes_to_rest_hanging_from_its_root():
    params = dict(stiffness=1.0, damping=0.5, mass=10.0, gravity=(0.0, -9.8, 0.0))
    state = dynamics_rest(swinging_goal(0))
    for frame in range(1, 24 * 60):
        state = dynamics_step(state, swinging_goal(frame), 1 / 24, **params)
    assert np.abs(state.velocities).max() < 1e-3
    steps = np.linalg.norm(np.diff(state.positions, axis=0), axis=1)
    assert np.allclose(steps, np.linalg.norm(np.diff(CHAIN, axis=0), axis=1), rtol=1e-6)  # taut, not stretched
    assert np.all(np.diff(state.positions[:, 1]) < 0)  # hanging down from the pinned root


def test_dynamics_energy_never_grows_without_input_and_nothing_blows_up():
    grid = itertools.product([0.0, 100.0, 1e6], [0.0, 1e4], [1e-6, 1.0, 1e4], [1, 16], [0.0, 1.0], [True, False],
                             [(0.0, 0.0, 0.0), (0.0, -9.8, 0.0)])
    for k, c, m, substeps, strength, pin, gravity in grid:
        params = dict(stiffness=k, damping=c, mass=m, substeps=substeps, length_strength=strength, pin_root=pin,
                      gravity=gravity)
        state = dynamics_rest(swinging_goal(0))
        for frame in range(1, 25):  # input: the goal swings, then stops at frame 24
            state = dynamics_step(state, swinging_goal(frame), 1 / 24, **params)
            assert np.all(np.isfinite(state.positions)) and np.abs(state.positions).max() < 100, params
        energy = dynamics_energy(state, k, m, gravity)
        for frame in range(25, 73):
            state = dynamics_step(state, swinging_goal(frame), 1 / 24, **params)
            now = dynamics_energy(state, k, m, gravity)
            assert now <= energy + 1e-12 * max(abs(energy), 1.0), (params, frame, energy, now)
            energy = now


def simulate(frames, params, fps=24.0, goal_at=swinging_goal, seed=0):
    """Evaluate the curve_dynamics node at ``frames`` in the given order, like the engine does:
    a state cache per frame (randomly dropped now and then), re-simulating from the start frame
    (or the last cached state) whenever the previous state is missing."""
    node, states, rng = CurveDynamics("dyn"), {}, random.Random(seed)
    start = params.get("start_frame", 1.0)

    def state_at(frame):
        if frame not in states:
            previous = None if frame <= start else state_at(frame - 1)[0]
            curve = Curve(goal_at(frame), 3)
            outputs, state = node.compute(inputs_for(CurveDynamics, frame=frame, fps=fps, curve=curve, **params),
                                          previous)
            states[frame] = (state, outputs["out"])
        return states[frame]

    out = {}
    for frame in frames:
        out[frame] = state_at(frame)[1].points
        if rng.random() < 0.3:
            for key in rng.sample(sorted(states), k=len(states) // 2):
                del states[key]
    return out


def test_dynamics_frames_in_any_order_give_identical_arrays():
    params = dict(stiffness=40.0, damping=2.0, gravity=[0.0, -9.8, 0.0], substeps=4)
    frames = list(range(1, 49))
    forward = simulate(frames, params)
    shuffled_frames = frames.copy()
    random.Random(5).shuffle(shuffled_frames)
    shuffled = simulate(shuffled_frames, params, seed=3)
    again = simulate([30, 30, 12, 48, 1, 30], params, seed=4)
    for frame in frames:
        assert np.array_equal(forward[frame], shuffled[frame]), frame
    for frame, points in again.items():
        assert np.array_equal(points, forward[frame])
    assert np.array_equal(forward[1], swinging_goal(1))  # at the start frame it rests on the goal
    assert not np.allclose(forward[20], swinging_goal(20))  # and then it lags behind


def test_dynamics_node_amount_and_count_change():
    curve = Curve(CHAIN, 3)
    outputs, state = CurveDynamics("d").compute(inputs_for(CurveDynamics, frame=1, curve=curve), None)
    moved = Curve(CHAIN + [0.3, 0.0, 0.0], 3)
    full, _ = CurveDynamics("d").compute(inputs_for(CurveDynamics, frame=2, curve=moved), state)
    half, _ = CurveDynamics("d").compute(inputs_for(CurveDynamics, frame=2, curve=moved, amount=0.5), state)
    assert np.allclose(half["out"].points, 0.5 * (moved.points + full["out"].points))
    with pytest.raises(ValueError, match="now has 5 control points"):
        CurveDynamics("d").compute(inputs_for(CurveDynamics, frame=2, curve=Curve(CHAIN[:5], 3)), state)
    assert isinstance(state, DynamicsState) and not state.positions.flags.writeable


# ---------------------------------------------------------------------------------------------- plugin example


def test_third_party_noise_method_registers_and_is_a_pure_function_of_the_frame(monkeypatch):
    from pathlib import Path
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent.parent / "examples" / "rigraph-noise-method"))
    import rigraph_noise_method as plugin

    assert get_node_type("curve_noise") is plugin.CurveNoise
    curve = neck_curve(8)
    first = run_node(plugin.CurveNoise, curve=curve, frame=5)["out"]
    assert np.array_equal(first.points, run_node(plugin.CurveNoise, curve=curve, frame=5)["out"].points)
    assert not np.array_equal(first.points, run_node(plugin.CurveNoise, curve=curve, frame=6)["out"].points)
    assert np.array_equal(first.points[[0, -1]], curve.points[[0, -1]])
    assert np.abs(first.points - curve.points).max() <= 0.01 + 1e-12
    chained = run_node(CurveRelax, curve=first)["out"]  # chains with the built-in methods
    assert chained.points.shape == curve.points.shape
