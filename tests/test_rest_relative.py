"""Rest-relative resculpt methods (issue 9): each method's effect is measured against its own
result on the bind curve, carried along the curve, so at the bind pose nothing moves."""
import textwrap

import numpy as np
import pytest
import yaml

import rigraph
import tests.bind_pose_node  # noqa: F401  (registers test_bind_pose)
from nodes.algo.curve_offsets import RestOffset, carry_rest_offset, carry_rest_offset_reference, rest_offset
from nodes.algo.linearize import linearize_points
from nodes.algo.relax import relax_curve_points
from nodes.algo.simplify import simplify_points
from nodes.values import Curve
from rigraph import In, Node, Out, register_node
from tests.helpers import MODELS, needs_models


def rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def wiggly(count=7, degree=3, seed=0) -> Curve:
    t = np.linspace(0.0, 1.0, count)
    points = np.c_[0.3 * np.sin(3 * t), t, 0.1 * np.cos(5 * t)]
    return Curve(points + 0.02 * np.random.default_rng(seed).standard_normal((count, 3)), degree)


def relaxed(curve: Curve) -> Curve:
    return curve.with_points(relax_curve_points(curve.points, curve.degree, 6, 0.5, False))


# ---------------------------------------------------------------------------------------------- the transport


@pytest.mark.parametrize("degree", [1, 3])
@pytest.mark.parametrize("seed", range(4))
def test_carried_offsets_match_the_plain_reference_and_come_back_on_the_rest_curve(degree, seed):
    rest = wiggly(8, degree, seed)
    offset = rest_offset(rest, relaxed(rest))
    difference = relaxed(rest).points - rest.points
    assert np.abs(carry_rest_offset(offset, rest) - difference).max() < 1e-15
    posed = rest.with_points(rest.points + 0.15 * np.random.default_rng(10 + seed).standard_normal(rest.points.shape))
    assert np.abs(carry_rest_offset(offset, posed) - carry_rest_offset_reference(offset, posed)).max() < 1e-13


@pytest.mark.parametrize("degree", [1, 3])
@pytest.mark.parametrize("axis, angle", [([0, 1, 0], 1.3), ([0.2, 1, 0.1], 2.9), ([1, 0, 0], 0.8), ([1, 2, 3], -2.0)])
def test_a_rigid_motion_of_the_curve_moves_its_rest_offsets_rigidly(degree, axis, angle):
    """Also a turn about the curve's own start tangent (the first case: the curve runs along y),
    which the smallest rotation between the start tangents alone would miss."""
    rest = wiggly(8, degree)
    offset = rest_offset(rest, relaxed(rest))
    q = rotation(axis, angle)
    moved = rest.with_points(rest.points @ q.T + [0.4, -1.0, 2.0])
    expected = (relaxed(rest).points - rest.points) @ q.T
    assert np.abs(carry_rest_offset(offset, moved) - expected).max() < 1e-14


def test_coincident_control_points_take_the_general_path():
    points = wiggly(7).points.copy()
    points[3] = points[2]  # a vanishing derivative at a control parameter
    rest = Curve(points, 3)
    offset = rest_offset(rest, relaxed(rest))
    posed = rest.with_points(rest.points @ rotation([0, 0, 1], 0.4).T)
    assert np.abs(carry_rest_offset(offset, posed) - carry_rest_offset_reference(offset, posed)).max() < 1e-13


def test_a_method_that_changes_the_count_is_refused_by_name():
    rest = wiggly(7)
    with pytest.raises(ValueError, match="must keep the count and degree"):
        rest_offset(rest, Curve(rest.points[:5], 3))
    offset = rest_offset(rest, relaxed(rest))
    with pytest.raises(ValueError, match="rest offsets are for 7"):
        carry_rest_offset(offset, Curve(rest.points[:5], 3))
    assert isinstance(offset, RestOffset) and not offset.offsets.flags.writeable


# ---------------------------------------------------------------------------------------------- in rigs


TUBE = textwrap.dedent("""\
    rigraph: 1
    name: tube
    frames: [1, 24]
    nodes:
      tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 3, rings: 40, segments: 16}}
      anim:
        type: pose
        inputs: {skeleton: tube.skeleton}
        params:
          keyframes:
            joint_0: {rotate: [[1, [0, 0, 0]], [12, [0, ROOT_TWIST, ROOT_TILT]], [24, [0, ROOT_TWIST, ROOT_TILT]]]}
            joint_1: {rotate: [[1, [0, 0, 0]], [12, [0, 0, BEND]], [24, [0, 0, BEND]]]}
      side: {type: curve, params: {points: [[0.1, 0.2, 0], [0.1, 0.32, 0.012], [0.1, 0.45, -0.01], [0.1, 0.58, 0.012], [0.1, 0.7, -0.01], [0.1, 0.8, 0]]}}
    stacks:
      body:
        mesh: tube.mesh
        deformers:
          - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}, params: {method: dual_quaternion}}
          - bump:
              type: resculptor
              inputs: {curve: side.out}
              methods: [METHODS]
              params: {falloff_distance: 0.25, volume_distance: 0.2}
    outputs: {mesh: body.out}
    """)
RELAX = "{type: curve_relax, params: {iterations: 12, strength: 0.6}}"
SIMPLIFY = "{type: curve_simplify, params: {control_points: 4, amount: 0.7}}"
LINEARIZE = "{type: curve_linearize, params: {amount: 0.5}}"
DYNAMICS = "{type: curve_dynamics, params: {stiffness: 60, damping: 2}}"
SCULPT_ZERO = ("{type: curve_sculpt, params: {offsets: {keys: [[1, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], "
               "[0, 0, 0], [0, 0, 0]]], [24, [[0, 0, 0], [0.02, 0, 0], [0.03, 0, 0], [0.03, 0, 0], [0.02, 0, 0], "
               "[0, 0, 0]]]]}}}")  # zero at the bind frame
OFFSET = ("{type: pose_space_offset, inputs: {pose: anim.pose}, params: {drivers: [{joint: joint_1, mode: angle, "
          "axis: [0, 0, 1]}], examples: [{pose: [0.7], offsets: [[0, 0, 0], [0, 0.02, 0], [0, 0.03, 0], "
          "[0, 0.03, 0], [0, 0.02, 0], [0, 0, 0]]}]}}")
EVERY = [RELAX, SIMPLIFY, LINEARIZE, DYNAMICS, OFFSET]


def tube(methods, bend=50, twist=0, tilt=0):
    text = (TUBE.replace("METHODS", ", ".join(methods)).replace("ROOT_TWIST", str(twist))
            .replace("ROOT_TILT", str(tilt)).replace("BEND", str(bend)))
    return rigraph.loads(text)


def moved_at(rig, frame):
    """How far the resculptor moved the skinned mesh, as a fraction of the mesh's diagonal."""
    skinned = rig.pull("skin.out", frame)
    return np.abs(rig.evaluate(frame)["mesh"].points - skinned.points).max() / skinned.bounding_box_diagonal()


@pytest.mark.parametrize("methods", [[m] for m in EVERY] + [EVERY, EVERY[::-1], [LINEARIZE, SCULPT_ZERO, RELAX]],
                         ids=lambda m: "+".join(item.split(",")[0].split(": ")[1] for item in m))
def test_at_the_bind_pose_every_method_and_chain_leaves_the_tube_as_it_is(methods):
    rig = tube(methods)
    assert moved_at(rig, 1) <= 1e-9
    assert moved_at(rig, 24) > 1e-4  # and the methods do act away from it


@pytest.mark.parametrize("method", [RELAX, SIMPLIFY, LINEARIZE])
def test_relative_false_gives_the_absolute_behaviour(method):
    absolute = method.replace("params: {", "params: {relative: false, ")
    assert moved_at(tube([absolute]), 1) > 1e-3
    rig = tube([absolute])
    curve = rig.pull("bump/wrap.out", 24)
    expected = {RELAX: relax_curve_points(curve.points, 3, 12, 0.6, False),
                SIMPLIFY: simplify_points(curve.points, 3, 4, 0.7),
                LINEARIZE: linearize_points(curve.points, 3, 0.5)}[method]
    assert np.allclose(rig.pull("bump.resculpted_curve", 24).points, expected, rtol=0, atol=1e-15)


def test_away_from_the_bind_pose_a_relative_method_is_its_result_minus_its_carried_rest_effect():
    rig = tube([RELAX, LINEARIZE])
    r0 = rig.pull("side.out")
    kinematic = rig.pull("bump/wrap.out", 24)
    first = relaxed_as_in_the_rig = kinematic.with_points(relax_curve_points(kinematic.points, 3, 12, 0.6, False))
    first = first.with_points(first.points - carry_rest_offset_reference(
        rest_offset(r0, r0.with_points(relax_curve_points(r0.points, 3, 12, 0.6, False))), kinematic))
    straight = linearize_points(first.points, 3, 0.5)
    second = straight - carry_rest_offset_reference(
        rest_offset(r0, r0.with_points(linearize_points(r0.points, 3, 0.5))), first)
    result = rig.pull("bump.resculpted_curve", 24).points
    assert np.abs(result - second).max() < 1e-12
    assert np.abs(result - kinematic.points).max() > 1e-3  # it still acts on what the pose did
    assert np.abs(relaxed_as_in_the_rig.points - kinematic.points).max() > 1e-3


@pytest.mark.parametrize("twist, tilt", [(90, 0), (40, 30)])
def test_a_rigid_motion_of_the_whole_character_leaves_the_skinned_mesh_as_it_is(twist, tilt):
    """Relax, simplify and linearize commute with rigid motions, so relative to their result on the
    bind curve they do nothing when the whole tube turns, about its own axis too."""
    rig = tube([RELAX, SIMPLIFY, LINEARIZE], bend=0, twist=twist, tilt=tilt)
    assert moved_at(rig, 24) <= 1e-9
    absolute = tube([m.replace("params: {", "params: {relative: false, ") for m in (RELAX, SIMPLIFY, LINEARIZE)],
                    bend=0, twist=twist, tilt=tilt)
    assert moved_at(absolute, 24) > 1e-3


def test_after_an_absolute_method_the_relative_ones_measure_from_its_result():
    """The rest chain runs through the methods: a relative method's rest input is what the methods
    before it leave at the bind state, so at the bind pose the result is the absolute method's."""
    rig = tube([RELAX.replace("params: {", "params: {relative: false, "), SIMPLIFY, LINEARIZE])
    r0 = rig.pull("side.out")
    expected = relax_curve_points(r0.points, 3, 12, 0.6, False)
    assert np.abs(rig.pull("bump.resculpted_curve", 1).points - expected).max() < 1e-12


def test_the_rest_copies_are_bind_time_work_unless_a_param_is_keyframed():
    rig = tube([RELAX, LINEARIZE])
    for frame in range(1, 25, 3):
        rig.evaluate(frame)
    counts = rig.compute_counts()
    for node in ("bump/curve_relax/rest", "bump/curve_relax/rest_offset", "bump/curve_linearize/rest",
                 "bump/curve_linearize/rest_offset"):
        assert counts[node] == 1 and not rig.graph.is_varying(node), node
    assert counts["bump/curve_relax/relative"] == 8 and counts["bump/curve_relax"] == 8
    keyed = tube([RELAX.replace("strength: 0.6", "strength: {keys: [[1, 0.1], [24, 0.9]]}")], bend=0)
    for frame in range(1, 25, 3):  # the pose stays at rest: whatever the keyed strength, nothing moves
        assert moved_at(keyed, frame) <= 1e-9
    assert keyed.compute_counts()["bump/curve_relax/rest"] == 8


def test_methods_without_a_rest_copy_get_none():
    rig = tube([SCULPT_ZERO, DYNAMICS, OFFSET, RELAX])
    names = rig.composites["bump"]
    assert "bump/curve_relax/rest" in names
    assert not [n for n in names if n.startswith(("bump/curve_sculpt/", "bump/curve_dynamics/",
                                                   "bump/pose_space_offset/"))]


@register_node("test_rest_free_lift")
class RestFreeLift(Node):
    """Lifts a curve's inner control points; declares that its effect is intent (no rest copy)."""

    rest_copy = False
    curve = In(Curve, doc="The curve to lift.")
    height = In(float, default=0.01, doc="How far up.")
    out = Out(Curve, doc="The lifted curve.")

    def compute(self, i):
        points = i.curve.points.copy()
        points[1:-1, 1] += i.height
        return {"out": i.curve.with_points(points)}


def test_a_method_type_declares_it_needs_no_rest_copy_with_a_class_attribute():
    rig = tube(["{type: test_rest_free_lift, params: {height: 0.02, relative: false}}"])
    assert rig.composites["bump"] == ["bump/wrap_bind", "bump/wrap", "bump/test_rest_free_lift", "bump/bind",
                                      "bump/apply"]
    assert moved_at(rig, 1) > 1e-3  # its lift is intent: it shows at the bind pose
    with pytest.raises(rigraph.RigFileError, match="relative must be true or false"):
        tube(["{type: test_rest_free_lift, params: {relative: 3}}"])


def test_rig_set_reaches_both_copies_and_save_keeps_one_value(tmp_path):
    rig = tube([RELAX, LINEARIZE])
    rig.set("bump/curve_relax.iterations", 3)
    rig.set("bump/curve_linearize.amount", {"keys": [[1, 0.2], [24, 0.6]]})
    rig.set("bump/curve_relax.relative", False)
    assert rig.graph.value("bump/curve_relax/rest.iterations") == 3 == rig.get("bump/curve_relax.iterations")
    assert rig.graph.value("bump/curve_linearize/rest.amount").to_spec() == rig.get("bump/curve_linearize.amount").to_spec()
    assert rig.get("bump/curve_relax.relative") is False
    expected = {frame: rig.evaluate(frame)["mesh"].points for frame in (1, 12)}
    rig.save(tmp_path / "saved.yaml")
    methods = yaml.safe_load((tmp_path / "saved.yaml").read_text())["stacks"]["body"]["deformers"][1]["bump"]["methods"]
    assert methods[0]["params"] == {"iterations": 3, "strength": 0.6, "relative": False}
    assert methods[1]["params"]["amount"]["keys"] == [[1, 0.2], [24, 0.6]]
    again = rigraph.load(tmp_path / "saved.yaml")
    for frame, points in expected.items():
        assert np.array_equal(again.evaluate(frame)["mesh"].points, points)
    assert moved_at(again, 1) > 1e-3  # the absolute relax is back


def test_a_bad_method_param_is_reported_once_at_its_line():
    with pytest.raises(rigraph.RigFileError) as caught:
        tube([RELAX.replace("iterations: 12", "iterations: -1")])
    problems = [p for p in caught.value.problems if "iterations" in p.path]
    line = TUBE.splitlines().index("          methods: [METHODS]") + 1
    assert len(problems) == 1 and problems[0].line == line and "methods[0].params.iterations" in problems[0].path
    with pytest.raises(rigraph.RigFileError, match="relative.*(bool|true|false)"):
        tube([RELAX.replace("params: {", "params: {relative: maybe, ")])


def test_graph_shows_the_rest_nodes(tmp_path, capsys):
    from rigraph.cli import main

    path = tmp_path / "tube.yaml"
    path.write_text(TUBE.replace("METHODS", RELAX).replace("ROOT_TWIST", "0").replace("ROOT_TILT", "0")
                    .replace("BEND", "50"))
    assert main(["graph", str(path)]) == 0
    text = capsys.readouterr().out
    assert "bump/curve_relax/rest  [curve_relax v1, static]" in text
    assert "bump/curve_relax/rest_offset  [curve_rest_offset v1, static]" in text
    assert "bump/curve_relax/relative  [curve_rest_relative v1, varies with time]" in text


def test_the_schema_takes_relative_on_methods_only(capsys):
    import json

    import jsonschema

    from rigraph.cli import main

    assert main(["schema"]) == 0
    validator = jsonschema.Draft202012Validator(json.loads(capsys.readouterr().out))
    document = yaml.safe_load(TUBE.replace("METHODS", RELAX.replace("params: {", "params: {relative: false, ")))
    assert not list(validator.iter_errors(document))
    document["nodes"]["side"]["params"]["relative"] = False
    assert list(validator.iter_errors(document))


# ---------------------------------------------------------------------------------------------- the noise plugin


def test_the_noise_plugin_method_is_relative_without_code_of_its_own():
    from rigraph_noise_method import CurveNoise

    assert "rest_copy" not in vars(CurveNoise) and "relative" not in CurveNoise.inputs
    text = TUBE.replace("joint_1: {rotate: [[1, [0, 0, 0]], [12, [0, 0, BEND]], [24, [0, 0, BEND]]]}", "")
    noise = "{type: curve_noise, params: {amplitude: 0.02, frequency: 2.0}}"
    relative = rigraph.loads(text.replace("METHODS", f"{RELAX}, {noise}").replace("ROOT_TWIST", "0")
                             .replace("ROOT_TILT", "0"))
    assert "bump/curve_noise/rest" in relative.composites["bump"]
    for frame in (1, 7, 12):  # at the bind pose its noise is its own result on the bind curve: cancelled
        assert moved_at(relative, frame) <= 1e-9
    absolute = rigraph.loads(text.replace("METHODS", f"{RELAX}, {noise.replace('{amplitude', '{relative: false, amplitude')}")
                             .replace("ROOT_TWIST", "0").replace("ROOT_TILT", "0"))
    assert moved_at(absolute, 7) > 1e-3 and moved_at(absolute, 12) > 1e-3


# ---------------------------------------------------------------------------------------------- real characters


CHARACTER = textwrap.dedent("""\
    rigraph: 1
    name: bind
    nodes:
      body: {type: gltf_mesh, params: {path: PATH}}
      still: {type: test_bind_pose, inputs: {skeleton: body.skeleton}}
      line: {type: curve_on_mesh, inputs: {mesh: body.mesh}, params: {vertices: VERTICES, surface_path: SURFACE}}
    stacks:
      walker:
        mesh: body.mesh
        deformers:
          - skin: {type: skin, inputs: {binding: body.binding, pose: still.pose}, params: {method: dual_quaternion}}
          - knee:
              type: resculptor
              inputs: {curve: line.out}
              methods: [METHODS]
              params: {distance_metric: euclidean, falloff_distance: 0.12, volume_distance: 0.06,
                       volume_envelope: 0.6, parameterization: arclength}
    outputs: {mesh: walker.out}
    """)
THIGH = "CesiumMan/glTF-Binary/CesiumMan.glb", [250, 2335, 201, 426], "true"
ARM = "RiggedFigure/glTF-Binary/RiggedFigure.glb", [55, 50, 72, 208], "false"  # its seams split the arm
CHARACTER_METHODS = {
    "relax": "{type: curve_relax, params: {iterations: 6, strength: 0.5, preserve_length: true}}",
    "simplify": "{type: curve_simplify, params: {control_points: 4}}",
    "linearize": "{type: curve_linearize, params: {amount: 0.6}}",
    "dynamics": "{type: curve_dynamics, params: {stiffness: 80, damping: 2}}",
    "pose_space_offset": ("{type: pose_space_offset, inputs: {pose: still.pose}, params: {drivers: [{joint: JOINT, "
                          "mode: quaternion}], examples: [{pose: [0.5, 0, 0], offsets: OFFSETS}]}}"),
}


def character(model, methods):
    path, vertices, surface = model
    text = (CHARACTER.replace("PATH", str(MODELS / path)).replace("VERTICES", str(vertices))
            .replace("SURFACE", surface))
    bare = rigraph.loads(text.replace("METHODS", ""))
    count = len(bare.pull("line.out").points)
    joint = bare.pull("body.binding").joint_names[-1]
    offsets = str([[0, 0.01 * (0 < k < count - 1), 0] for k in range(count)])
    return rigraph.loads(text.replace("METHODS", methods.replace("JOINT", joint).replace("OFFSETS", offsets)))


def moved_from_bind(rig, frame=1):
    reference = rig.pull("body.mesh")
    return np.abs(rig.evaluate(frame)["mesh"].points - reference.points).max() / reference.bounding_box_diagonal()


@needs_models()
@pytest.mark.parametrize("model", [THIGH, ARM], ids=["CesiumMan", "RiggedFigure"])
@pytest.mark.parametrize("method", [*CHARACTER_METHODS, "all"])
def test_at_the_bind_pose_each_built_in_method_leaves_a_real_character_unchanged(model, method):
    methods = ", ".join(CHARACTER_METHODS.values()) if method == "all" else CHARACTER_METHODS[method]
    rig = character(model, methods)
    for frame in (1, 6):  # dynamics at its start frame, and after it (its goal never moves)
        assert moved_from_bind(rig, frame) <= 1e-9


@needs_models()
@pytest.mark.parametrize("model, at_least", [(THIGH, 3e-3), (ARM, 1e-2)], ids=["CesiumMan", "RiggedFigure"])
def test_with_relative_false_relax_moves_a_real_character_at_its_bind_pose(model, at_least):
    """The behaviour before rest-relative methods: CesiumMan's thigh moved by 4.2 mm."""
    rig = character(model, CHARACTER_METHODS["relax"].replace("params: {", "params: {relative: false, "))
    moved = np.linalg.norm(rig.evaluate(1)["mesh"].points - rig.pull("body.mesh").points, axis=1).max()
    assert moved > at_least
