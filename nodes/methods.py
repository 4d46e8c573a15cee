"""Resculpt methods: curve in, curve out nodes, chainable in any order and number.

Each method returns a curve with the input's degree and control point count, so methods can be
stacked freely in a resculptor's ``methods:`` list or wired by hand. The math is in
``nodes/algo`` (relax, simplify, linearize, dynamics, rbf, pose_drivers, curve_offsets); these
nodes only wire plugs to it. Every method has an ``amount`` in [0, 1] blending its result with
its input (0 passes the input curve through unchanged).

In a resculptor each method is made rest-relative by the expansion (``nodes/resculptor.py``):
measured against its own result on the bind curve. Methods whose effect at the bind state is
zero by construction or is the sculpted intent declare ``rest_copy = False`` (sculpt, pose-space
offset, dynamics) and get no rest copy.
"""
from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from rigraph.node import Node
from rigraph.plugs import In, Out
from rigraph.registry import register_node
from rigraph.values import frozen

from nodes.algo.curve_offsets import offsets_to_world
from nodes.algo.dynamics import dynamics_rest, dynamics_step
from nodes.algo.linearize import linearize_points
from nodes.algo.pose_drivers import MODES, pose_driver, rotation_of
from nodes.algo.rbf import RBFError, rbf_bind, rbf_evaluate
from nodes.algo.relax import relax_curve_points
from nodes.algo.simplify import simplify_points
from nodes.values import Curve, Pose


def _amount(doc_what: str) -> In:
    return In(float, default=1.0, ge=0.0, le=1.0,
              doc=f"Blend between the input curve (0, passed through unchanged) and {doc_what} (1).")


def _blend(curve: Curve, points: np.ndarray, amount: float) -> Curve:
    if amount == 1.0:
        return curve.with_points(points)
    return curve.with_points(curve.points + amount * (points - curve.points))


def _finite_vectors(name: str, size: int | None = 3):
    def check(value):
        for k, item in enumerate(value):
            if size is not None and len(item) != size:
                return f"{name}[{k}] has {len(item)} values; each must be [x, y, z]"
            if not all(math.isfinite(x) for x in item):
                return f"{name}[{k}] must hold finite numbers, got {list(item)}"
        return None
    return check


def _count_error(what: str, given: int, curve: Curve) -> ValueError:
    return ValueError(f"{what} has {given} offsets but the curve has {len(curve.points)} control "
                      f"points; give one [x, y, z] per control point")


# ----------------------------------------------------------------------------------------------


@register_node("curve_sculpt", version=1)
class CurveSculpt(Node):
    """Explicit control-point offsets, keyframable, in world space or in the curve's frames."""

    rest_copy = False  # the offsets are the sculpted intent, also at the bind pose

    curve = In(Curve, doc="The curve to sculpt.")
    offsets = In(list[list[float]], default=[], animatable=True, check=_finite_vectors("offsets"),
                 doc="One [x, y, z] offset per control point (keyframable); empty leaves the curve as it is.")
    space = In(Literal["world", "local"], default="world",
               doc="world: offsets in world space; local: [tangent, normal, binormal] components in the "
                   "curve's rotation-minimizing frames at the control points, so they turn with the curve.")
    amount = _amount("the sculpted curve")
    out = Out(Curve, doc="The sculpted curve (same degree and control point count).")

    def compute(self, i):
        if not i.offsets or i.amount == 0.0:
            return {"out": i.curve}
        offsets = np.asarray(i.offsets, dtype=np.float64)
        if offsets.shape != i.curve.points.shape:
            raise _count_error("offsets", len(offsets), i.curve)
        world = offsets_to_world(i.curve, offsets, i.space)
        return {"out": i.curve.with_points(i.curve.points + i.amount * world)}


@register_node("curve_relax", version=1)
class CurveRelax(Node):
    """Smooth a curve toward even spacing and less bending; its ends stay pinned."""

    curve = In(Curve, doc="The curve to relax.")
    iterations = In(int, default=10, ge=0, le=10000,
                    doc="Smoothing passes over the control points (the cost does not grow with it).")
    strength = In(float, default=0.5, ge=0.0, le=1.0,
                  doc="Step of each pass: interior points move strength/2 of the way to their neighbours' midpoint.")
    preserve_length = In(bool, default=False,
                         doc="Scale the result's bend so the curve keeps the input's arclength.")
    amount = _amount("the relaxed curve")
    out = Out(Curve, doc="The relaxed curve (same degree and control point count).")

    def compute(self, i):
        if i.amount == 0.0 or i.iterations == 0 or i.strength == 0.0:
            return {"out": i.curve}
        points = relax_curve_points(i.curve.points, i.curve.degree, i.iterations, i.strength, i.preserve_length)
        return {"out": _blend(i.curve, points, i.amount)}


@register_node("curve_simplify", version=1)
class CurveSimplify(Node):
    """Refit a curve with fewer control points (least squares), blended with the input."""

    curve = In(Curve, doc="The curve to simplify.")
    control_points = In(int, default=6, ge=2, le=100000,
                        doc="Control points of the refit (at least 4 for a cubic); as many as the input or "
                            "more leaves it unchanged.")
    amount = _amount("the refit curve")
    out = Out(Curve, doc="The simplified curve, expressed with the input's control point count.")

    def compute(self, i):
        if i.amount == 0.0 or i.control_points >= len(i.curve.points):
            return {"out": i.curve}
        if i.control_points < i.curve.degree + 1:
            raise ValueError(f"control_points {i.control_points} is too few for a "
                             f"degree-{i.curve.degree} curve; use at least {i.curve.degree + 1}")
        points = simplify_points(i.curve.points, i.curve.degree, i.control_points, 1.0)
        return {"out": _blend(i.curve, points, i.amount)}


@register_node("curve_linearize", version=1)
class CurveLinearize(Node):
    """Blend a curve toward the straight segment between its ends, keeping its arclength distribution."""

    curve = In(Curve, doc="The curve to straighten.")
    amount = _amount("the straight curve with the input's normalized arclength distribution")
    out = Out(Curve, doc="The straightened curve (same degree and control point count).")

    def compute(self, i):
        if i.amount == 0.0:
            return {"out": i.curve}
        return {"out": i.curve.with_points(frozen(linearize_points(i.curve.points, i.curve.degree, i.amount)))}


# ----------------------------------------------------------------------------------------------


def _check_axis(value):
    if len(value) != 3 or not all(math.isfinite(x) for x in value) or not any(value):
        return f"frame_axis must be a non-zero [x, y, z], got {list(value)}"
    return None


def _check_gravity(value):
    if len(value) != 3 or not all(math.isfinite(x) for x in value):
        return f"gravity must be [x, y, z] finite numbers, got {list(value)}"
    return None


@register_node("curve_dynamics", version=1)
class CurveDynamics(Node):
    """Control points that follow the incoming curve as a goal: springs, damping, gravity, length.

    Stable at any fps for every value in the documented ranges (implicit springs, an energy
    clamp while the goal is still); from ``start_frame`` on, where the points rest on the goal.
    """

    stateful = True
    rest_copy = False  # at its start frame it rests on its goal: no effect at the bind state

    curve = In(Curve, doc="The goal curve (the kinematic curve or the previous method's result).")
    stiffness = In(float, default=100.0, ge=0.0, le=1e6,
                   doc="Spring pulling each control point to its goal (per unit mass per second squared at mass 1).")
    damping = In(float, default=5.0, ge=0.0, le=1e4,
                 doc="Damping of each point's velocity relative to its goal's (per second at mass 1).")
    mass = In(float, default=1.0, ge=1e-6, le=1e4, doc="Mass of each control point.")
    gravity = In(list[float], default=[0.0, 0.0, 0.0], check=_check_gravity,
                 doc="Acceleration [x, y, z] in world units per second squared (say [0, -9.81, 0] in metres).")
    preserve_length = In(float, default=1.0, ge=0.0, le=1.0,
                         doc="Strength of the length constraints: segments never stretch beyond the goal's (1), "
                             "or not held (0).")
    length_iterations = In(int, default=4, ge=1, le=64, doc="Constraint passes per substep.")
    substeps = In(int, default=4, ge=1, le=64, doc="Integration steps per frame.")
    pin_root = In(bool, default=True, doc="Keep the first control point on its goal.")
    start_frame = In(float, default=1.0, animatable=False, doc="Frame where the simulation starts, at rest on the goal.")
    amount = _amount("the simulated curve")
    out = Out(Curve, doc="The simulated curve (same degree and control point count).")

    def compute(self, i, previous):
        goal = i.curve.points
        if previous is None or i.context.frame <= i.start_frame:
            state = dynamics_rest(goal)
        else:
            if previous.positions.shape != goal.shape:
                raise ValueError(f"the goal curve now has {len(goal)} control points, "
                                 f"the simulation {len(previous.positions)}; a simulated curve must keep its count")
            state = dynamics_step(previous, goal, 1.0 / i.context.fps, i.stiffness, i.damping, i.mass,
                                  i.gravity, i.preserve_length, i.length_iterations, i.substeps, i.pin_root)
        return {"out": _blend(i.curve, state.positions, i.amount)}, state


# ----------------------------------------------------------------------------------------------

_DRIVER_KEYS = {"joint", "parent", "mode", "axis", "value", "name"}


def _driver_size(spec: dict) -> int:
    return 1 if "value" in spec else MODES[spec.get("mode", "swing_twist")]


def _check_drivers(value):
    for k, spec in enumerate(value):
        unknown = set(spec) - _DRIVER_KEYS
        if unknown:
            return f"drivers[{k}] has unknown keys {sorted(unknown)}; known: {', '.join(sorted(_DRIVER_KEYS))}"
        if ("joint" in spec) == ("value" in spec):
            return f"drivers[{k}] needs either joint: <name> (a joint rotation) or value: <index into driver_values>"
        if "value" in spec:
            if not isinstance(spec["value"], int) or isinstance(spec["value"], bool) or spec["value"] < 0:
                return f"drivers[{k}].value must be an index >= 0 into driver_values, got {spec['value']!r}"
            continue
        if not isinstance(spec["joint"], str) or not isinstance(spec.get("parent", ""), str):
            return f"drivers[{k}].joint and .parent must be joint names"
        if spec.get("mode", "swing_twist") not in MODES:
            return f"drivers[{k}].mode must be one of {', '.join(MODES)}, got {spec.get('mode')!r}"
        axis = spec.get("axis", [0.0, 1.0, 0.0])
        try:
            ok = len(axis) == 3 and all(math.isfinite(float(x)) for x in axis) and any(float(x) for x in axis)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            return f"drivers[{k}].axis must be a non-zero [x, y, z], got {axis!r}"
    return None


def _check_examples(value):
    for k, example in enumerate(value):
        unknown = set(example) - {"pose", "offsets", "name"}
        if unknown or "pose" not in example or "offsets" not in example:
            return f"examples[{k}] must have pose: [driver values...] and offsets: [[x, y, z] per control point]"
        try:
            pose = np.asarray(example["pose"], dtype=np.float64)
            offsets = np.asarray(example["offsets"], dtype=np.float64)
        except (TypeError, ValueError):
            return f"examples[{k}]: pose and offsets must be numbers"
        if pose.ndim != 1 or not np.all(np.isfinite(pose)):
            return f"examples[{k}].pose must be a list of finite driver values"
        if offsets.ndim != 2 or offsets.shape[1] != 3 or not np.all(np.isfinite(offsets)):
            return f"examples[{k}].offsets must be a list of finite [x, y, z], got shape {offsets.shape}"
        first = value[0]
        if len(example["pose"]) != len(first["pose"]) or len(example["offsets"]) != len(first["offsets"]):
            return (f"examples[{k}] has {len(example['pose'])} driver values and {len(example['offsets'])} offsets, "
                    f"examples[0] has {len(first['pose'])} and {len(first['offsets'])}; all must agree")
    return None


def _example_names(examples) -> list[str]:
    return [f"examples[{k}]" + (f" ({e['name']})" if e.get("name") else "") for k, e in enumerate(examples)]


def _bind_examples(examples, kernel: str, radius: float):
    drivers = np.array([e["pose"] for e in examples], dtype=np.float64).reshape(len(examples), -1)
    values = np.array([np.asarray(e["offsets"], dtype=np.float64).ravel() for e in examples])
    return rbf_bind(drivers, values, kernel, radius or None, names=_example_names(examples))


@register_node("pose_space_offset", version=2)
class PoseSpaceOffset(Node):
    """Sculpted control-point offsets at example poses, interpolated over pose drivers by RBFs.

    The driver vector is, in order, the values of ``drivers`` (a joint rotation of ``pose``
    since ``rest_pose``, or since the bind pose ``pose`` carries when ``rest_pose`` is not
    connected, gives 1 or 3 values; ``{value: k}`` takes ``driver_values[k]``), or
    ``driver_values`` as they are when ``drivers`` is empty. Offsets are ``[tangent, normal,
    binormal]`` components in the incoming curve's rotation-minimizing frames at the control
    points, so they follow the curve. Exact at every example; zero at the rest pose (all drivers
    0), which is always an implicit example.
    """

    rest_copy = False  # zero at the rest pose; float drivers set away from 0 are the user's intent

    curve = In(Curve, doc="The curve to offset (the kinematic curve or the previous method's result).")
    pose = In(Pose | None, default=None, doc="World transforms of the joints the drivers read.")
    rest_pose = In(Pose | None, default=None,
                   doc="The rest pose that joint drivers are measured from; when absent, the bind pose the pose "
                       "carries (gltf_animation, usd_animation and pose fill it from the skin), or identity "
                       "rotations for a pose without one.")
    drivers = In(list[dict[str, Any]], default=[], check=_check_drivers,
                 doc="Driver specs: {joint, parent (optional: measure the rotation relative to it), mode: "
                     "angle | swing_twist | quaternion (default swing_twist), axis: [x, y, z] in the joint's "
                     "rest axes (default [0, 1, 0])} or {value: k} for driver_values[k].")
    driver_values = In(list[float], default=[], animatable=True,
                       doc="Float drivers (keyframable); used in order when drivers is empty.")
    examples = In(list[dict[str, Any]], default=[], check=_check_examples,
                  doc="Example poses: {pose: [driver values...], offsets: [[x, y, z] per control point], "
                      "name (optional)}. The rest pose (all drivers 0) has zero offsets.")
    kernel = In(Literal["gaussian", "thin_plate", "linear"], default="gaussian",
                doc="RBF kernel: gaussian (falls back to zero far from all examples), thin_plate or linear "
                    "(with a polynomial term; extrapolate).")
    radius = In(float, default=0.0, ge=0.0,
                doc="Kernel radius in driver units; 0 uses the mean distance from each example to its nearest one.")
    frame_joint = In(str, default="",
                     doc="Optional joint of pose whose frame_axis sets the curve frames' starting normal "
                         "(otherwise the curve's own bend direction).")
    frame_axis = In(list[float], default=[0.0, 0.0, 1.0], check=_check_axis,
                    doc="Axis of frame_joint, in its own axes, used as the starting normal.")
    amount = _amount("the offset curve")
    out = Out(Curve, doc="The offset curve (same degree and control point count).")
    driver_vector = Out(list[float], doc="The driver values this frame (copy them into an example's pose).")

    @classmethod
    def check(cls, values):
        problems = []
        examples, drivers = values.get("examples") or [], values.get("drivers") or []
        if examples and _check_examples(examples) is None:
            expected = None
            if drivers and _check_drivers(drivers) is None:
                expected = sum(_driver_size(d) for d in drivers)
            elif not drivers and isinstance(values.get("driver_values"), list) and values["driver_values"]:
                expected = len(values["driver_values"])
            if expected is not None and len(examples[0]["pose"]) != expected:
                problems.append(("examples", f"each example pose has {len(examples[0]['pose'])} driver values, but "
                                             f"the drivers give {expected}"))
            try:
                _bind_examples(examples, values.get("kernel", "gaussian"), values.get("radius", 0.0))
            except RBFError as error:
                problems.append(("examples", str(error)))
        return problems

    def _bound(self, i):
        """The RBF solve of the examples: bind-time work, kept in the engine's cache."""
        def solve():
            try:
                return _bind_examples(i.examples, i.kernel, i.radius)
            except RBFError as error:
                raise ValueError(f"{error}") from None
        return i.memo("rbf", solve, "examples", "kernel", "radius")

    def _drivers(self, i) -> np.ndarray:
        if not i.drivers:
            return np.asarray(i.driver_values, dtype=np.float64)
        values = []
        for k, spec in enumerate(i.drivers):
            if "value" in spec:
                if spec["value"] >= len(i.driver_values):
                    raise ValueError(f"drivers[{k}] reads driver_values[{spec['value']}] "
                                     f"but driver_values has {len(i.driver_values)} values")
                values.append(float(i.driver_values[spec["value"]]))
                continue
            if i.pose is None:
                raise ValueError(f"drivers[{k}] reads joint {spec['joint']!r} but no "
                                 f"pose is connected; connect a Pose to the pose input")
            try:
                values.extend(pose_driver(i.pose, spec["joint"], spec.get("mode", "swing_twist"),
                                          spec.get("axis", (0.0, 1.0, 0.0)), spec.get("parent"), i.rest_pose))
            except ValueError as error:
                raise ValueError(f"drivers[{k}]: {error}") from None
        return np.asarray(values, dtype=np.float64)

    def _initial_normal(self, i):
        if not i.frame_joint:
            return None
        if i.pose is None:
            raise ValueError(f"frame_joint {i.frame_joint!r} needs a connected pose")
        if i.frame_joint not in i.pose.names:
            raise ValueError(f"frame_joint {i.frame_joint!r} is not in the pose")
        return rotation_of(i.pose.matrices[i.pose.names.index(i.frame_joint)]) @ np.asarray(i.frame_axis, float)

    def compute(self, i):
        x = self._drivers(i)
        vector = [float(v) for v in x]
        if not i.examples or i.amount == 0.0:
            return {"out": i.curve, "driver_vector": vector}
        rbf = self._bound(i)
        if len(x) != rbf.centers.shape[1]:
            raise ValueError(f"the drivers give {len(x)} values but the example "
                             f"poses have {rbf.centers.shape[1]}")
        count = rbf.weights.shape[1] // 3
        if count != len(i.curve.points):
            raise _count_error("each example", count, i.curve)
        local = rbf_evaluate(rbf, x).reshape(count, 3)
        if not np.any(local):
            return {"out": i.curve, "driver_vector": vector}
        world = offsets_to_world(i.curve, local, "local", self._initial_normal(i))
        return {"out": i.curve.with_points(i.curve.points + i.amount * world), "driver_vector": vector}
