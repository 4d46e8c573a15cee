"""The resculptor as a rig-file entry: expansion, caching, layering, composition, bad input."""
import random
import textwrap
import warnings

import numpy as np
import pytest

import rigraph
from rigraph import Graph, RigFileError
from rigraph.cli import main

TUBE = textwrap.dedent("""\
    rigraph: 1
    name: tube
    frames: [1, 24]
    nodes:
      tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2, rings: 40, segments: 16}}
      anim:
        type: pose
        inputs: {skeleton: tube.skeleton}
        params: {keyframes: {joint_1: {rotate: [[1, [0, 0, 0]], [24, [0, 0, 60]]]}}}
      side: {type: curve, params: {points: [[0.1, 0.3, 0], [0.1, 0.45, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]}}
      back: {type: curve, params: {points: [[-0.1, 0.2, 0], [-0.1, 0.4, 0], [-0.1, 0.6, 0], [-0.1, 0.8, 0]]}}
    stacks:
      body:
        mesh: tube.mesh
        deformers:
          - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}}
          - first:
              type: resculptor
              inputs: {curve: side.out}
              methods:
                - {type: curve_sculpt, params: {offsets: [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]]}}
              params: {falloff_distance: 0.3, volume_distance: 0.2, wrap_to: input}
          - second:
              type: resculptor
              inputs: {curve: side.out}
              methods:
                - {type: curve_sculpt, params: {offsets: [[0, 0, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0, 0]]}}
              params: {falloff_distance: 0.3, volume_distance: 0.2, wrap_to: input}
    outputs: {mesh: body.out}
    """)


def swap(text):
    lines = text.splitlines(keepends=True)
    start = next(k for k, line in enumerate(lines) if "- first:" in line)
    middle = next(k for k, line in enumerate(lines) if "- second:" in line)
    end = next(k for k, line in enumerate(lines) if line.startswith("outputs:"))
    return "".join(lines[:start] + lines[middle:end] + lines[start:middle] + lines[end:])


def test_the_entry_expands_into_plain_nodes_that_graph_shows(tmp_path, capsys):
    rig = rigraph.loads(TUBE)
    assert rig.composites["first"] == ["first/wrap_bind", "first/wrap", "first/curve_sculpt", "first/bind",
                                       "first/apply"]
    path = tmp_path / "tube.yaml"
    path.write_text(TUBE)
    assert main(["graph", str(path)]) == 0
    text = capsys.readouterr().out
    assert "first/bind  [resculptor_bind" in text and "mesh <- skin.out" in text
    assert "stack body: tube.mesh -> skin -> first -> second -> out" in text


def test_bind_is_cached_across_frames_and_redone_only_for_bind_params():
    rig = rigraph.loads(TUBE)
    for frame in (1, 5, 9):
        rig.evaluate(frame)
    counts = rig.compute_counts()
    assert counts["first/bind"] == 1 and counts["first/wrap_bind"] == 1 and counts["tube"] == 1
    assert counts["first/apply"] == 3 and counts["skin"] == 3
    # second binds the same curve to the same mesh with the same params: one hash, one compute
    assert counts["second/bind"] == 0 and counts["second/wrap_bind"] == 0
    # each frame's skin output became the run's working buffer (first/apply wrote into it once
    # the wraps had read it), so an edit inside the run recomputes the run from the skin
    assert rig.graph.buffers_reused == 2 * 3
    rig.set("first.falloff_distance", 0.25)  # reaches first/bind only
    rig.evaluate(9)
    counts = rig.compute_counts()
    assert counts["first/bind"] == 2 and counts["first/wrap_bind"] == 1 and counts["skin"] == 4
    assert counts["first/apply"] == 4 and counts["second/apply"] == 4 and counts["second/bind"] == 0
    rig.set("second.envelope", 0.5)
    rig.evaluate(9)
    counts = rig.compute_counts()
    # the skin and the run again, on the cached binds and wraps' bind data: nothing else
    assert counts["first/apply"] == 5 and counts["second/apply"] == 5 and counts["second/bind"] == 0
    assert counts["skin"] == 5 and counts["first/bind"] == 2 and counts["first/wrap_bind"] == 1
    assert rig.graph.buffers_reused == 2 * 5


def test_zero_envelope_passes_the_input_mesh_through_bit_for_bit():
    rig = rigraph.loads(TUBE)
    rig.set("second.envelope", 0.0)
    assert rig.evaluate(12)["mesh"] is rig.pull("first.out", 12)
    rig.set("first.envelope", 0.0)
    assert np.array_equal(rig.evaluate(12)["mesh"].points, rig.pull("skin.out", 12).points)


def by_hand(order):
    """The two resculptors wired node by node, in ``order``, without the stack sugar."""
    rig = rigraph.loads(TUBE)
    graph = Graph()
    offsets = {"first": [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]],
               "second": [[0, 0, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0, 0]]}
    graph.add_node("tube", "capsule_character", {"radius": 0.1, "length": 1.0, "joints": 2, "rings": 40,
                                                 "segments": 16})
    graph.add_node("anim", "pose", {"keyframes": {"joint_1": {"rotate": [[1, [0, 0, 0]], [24, [0, 0, 60]]]}}})
    graph.connect("tube.skeleton", "anim.skeleton")
    graph.add_node("side", "curve", {"points": [[0.1, 0.3, 0], [0.1, 0.45, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]})
    graph.add_node("skin", "skin")
    for source, target in (("tube.mesh", "skin.mesh"), ("tube.binding", "skin.binding"), ("anim.pose", "skin.pose")):
        graph.connect(source, target)
    previous = "skin.out"
    for name in order:
        graph.add_node(f"{name}_wrap_bind", "curve_wrap_bind")
        graph.connect("side.out", f"{name}_wrap_bind.curve")
        graph.connect("tube.mesh", f"{name}_wrap_bind.reference")
        graph.add_node(f"{name}_wrap", "curve_wrap")
        graph.connect(f"{name}_wrap_bind.binding", f"{name}_wrap.binding")
        graph.connect(previous, f"{name}_wrap.mesh")
        graph.add_node(f"{name}_sculpt", "curve_sculpt", {"offsets": offsets[name]})
        graph.connect(f"{name}_wrap.out", f"{name}_sculpt.curve")
        graph.add_node(f"{name}_bind", "resculptor_bind", {"falloff_distance": 0.3, "volume_distance": 0.2})
        graph.connect("tube.mesh", f"{name}_bind.reference")
        graph.connect("side.out", f"{name}_bind.curve")
        graph.add_node(f"{name}_apply", "resculptor_apply")
        graph.connect(previous, f"{name}_apply.mesh")
        graph.connect(f"{name}_bind.binding", f"{name}_apply.binding")
        graph.connect(f"{name}_wrap.out", f"{name}_apply.kinematic_curve")
        graph.connect(f"{name}_sculpt.out", f"{name}_apply.resculpted_curve")
        previous = f"{name}_apply.out"
    del rig
    return graph.pull(previous, 12).points


def test_stacked_resculptors_wrapped_to_input_depend_on_order_and_equal_the_hand_wiring():
    forward = rigraph.loads(TUBE).evaluate(12)["mesh"].points
    backward = rigraph.loads(swap(TUBE)).evaluate(12)["mesh"].points
    assert np.abs(forward - backward).max() > 1e-4
    assert np.array_equal(forward, by_hand(["first", "second"]))
    assert np.array_equal(backward, by_hand(["second", "first"]))


METHODS = textwrap.dedent("""\
    rigraph: 1
    name: methods
    nodes:
      tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2, rings: 40, segments: 16}}
      side: {type: curve, params: {points: [[0.1, 0.2, 0], [0.1, 0.3, 0.01], [0.1, 0.5, -0.01], [0.1, 0.6, 0.01], [0.1, 0.8, 0]]}}
    stacks:
      body:
        mesh: tube.mesh
        deformers:
          - bump:
              type: resculptor
              inputs: {curve: side.out}
              methods: [METHODS]
              params: {falloff_distance: 0.3, volume_distance: 0.2}
    outputs: {mesh: body.out}
    """)
RELAX = "{type: curve_relax, params: {iterations: 20, strength: 0.8}}"
OFFSET = ("{type: pose_space_offset, params: {driver_values: [1.0], examples: "
          "[{pose: [1.0], offsets: [[0, 0, 0], [0.03, 0, 0], [0.0, 0.04, 0], [0, 0, 0.03], [0, 0, 0]]}]}}")


def test_methods_compose_in_order_through_a_resculptor():
    first = rigraph.loads(METHODS.replace("METHODS", f"{RELAX}, {OFFSET}")).evaluate(1)["mesh"].points
    second = rigraph.loads(METHODS.replace("METHODS", f"{OFFSET}, {RELAX}")).evaluate(1)["mesh"].points
    rest = rigraph.loads(METHODS.replace("METHODS", "")).evaluate(1)["mesh"].points
    assert np.abs(first - rest).max() > 1e-3 and np.abs(second - rest).max() > 1e-3
    assert np.abs(first - second).max() > 1e-4


DYNAMICS = TUBE.replace("{type: curve_sculpt, params: {offsets: [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]]}}",
                        "{type: curve_dynamics, params: {stiffness: 80, damping: 2}}")


def test_dynamics_in_a_rig_give_identical_arrays_in_any_frame_order():
    forward = rigraph.loads(DYNAMICS)
    expected = {frame: forward.evaluate(frame)["mesh"].points for frame in range(1, 25)}
    assert np.abs(expected[20] - forward.pull("skin.out", 20).points).max() > 1e-4  # it does move
    frames = list(range(1, 25))
    random.Random(3).shuffle(frames)
    shuffled = rigraph.loads(DYNAMICS)
    for frame in frames:
        assert np.array_equal(shuffled.evaluate(frame)["mesh"].points, expected[frame]), frame
    jumped = rigraph.loads(DYNAMICS)
    assert np.array_equal(jumped.evaluate(24)["mesh"].points, expected[24])
    jumped.set("first/curve_dynamics.stiffness", 40.0)  # an edit invalidates the cached states
    assert not np.array_equal(jumped.evaluate(24)["mesh"].points, expected[24])


SIDE = "[[0.1, 0.3, 0], [0.1, 0.45, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]"
FIRST_PARAMS = "params: {falloff_distance: 0.3, volume_distance: 0.2, wrap_to: input}"


@pytest.mark.parametrize("old, new, where, message", [
    (SIDE, "[[0.1, 0.3, 0], [0.1, 0.3, 0], [0.1, 0.7, 0], [0.1, 0.7, 0]]", "nodes.side.params.points", "distinct"),
    (SIDE, "[[0.1, 0.3, 0], [0.1, .nan, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]", "nodes.side.params.points", "finite"),
    (FIRST_PARAMS, "params: {falloff_distance: 0, volume_distance: 0.2}",
     "stacks.body.deformers[1].first.params.falloff_distance", "must be > 0"),
    (FIRST_PARAMS, "params: {falloff_distance: 0.3, volume_distance: -1}",
     "stacks.body.deformers[1].first.params.volume_distance", "must be > 0"),
])
def test_bad_curves_and_falloffs_are_refused_at_load_naming_node_and_value(old, new, where, message, tmp_path,
                                                                           capsys):
    text = TUBE.replace(old, new, 1)
    assert text != TUBE
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}:" in err and where in err and message in err, err


def test_a_curve_out_of_reach_warns_and_passes_the_mesh_through():
    text = TUBE.replace("inputs: {curve: side.out}\n          methods:\n            - {type: curve_sculpt, params: "
                        "{offsets: [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]]}}",
                        "inputs: {curve: far.out}\n          methods:\n            - {type: curve_sculpt, params: "
                        "{offsets: [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]]}}")
    text = text.replace("  back:", "  far: {type: curve, params: {points: [[5, 0, 0], [5, 1, 0], [5, 2, 0], [5, 3, 0]]}}\n  back:")
    rig = rigraph.loads(text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = rig.pull("first.out", 5)
    assert any("no vertex" in str(w.message) for w in caught)
    assert np.array_equal(out.points, rig.pull("skin.out", 5).points)


def test_unknown_resculptor_params_suggest_the_right_one():
    with pytest.raises(RigFileError, match="did you mean 'falloff_distance'"):
        rigraph.loads(TUBE.replace(FIRST_PARAMS, "params: {falof_distance: 0.3}", 1))


def test_edits_of_entry_and_method_params_survive_save_and_load(tmp_path):
    rig = rigraph.loads(TUBE)
    rig.set("first.falloff_distance", 0.22)
    rig.set("first/curve_sculpt.amount", 0.5)
    rig.set("second/bind.volume_width", 0.3)  # an inner plug reaches the entry's param
    expected = rig.evaluate(12)["mesh"].points
    rig.save(tmp_path / "saved.yaml")
    again = rigraph.load(tmp_path / "saved.yaml")
    assert again.get("first.falloff_distance") == 0.22
    assert again.get("first/curve_sculpt.amount") == 0.5
    assert again.get("second.volume_width") == 0.3
    assert sorted(again.graph.connections()) == sorted(rig.graph.connections())
    assert np.array_equal(again.evaluate(12)["mesh"].points, expected)


def test_setting_a_wiring_param_says_to_edit_the_file():
    rig = rigraph.loads(TUBE)
    with pytest.raises(rigraph.GraphError, match="changes how 'first' is wired"):
        rig.set("first.wrap_to", "kinematic")
    with pytest.raises(rigraph.GraphError, match="did you mean 'falloff_distance'"):
        rig.set("first.falloff_distanc", 0.2)


@pytest.mark.parametrize("falloff", ["0.3", "{keys: [[1, 0.25], [10, 0.35]]}"])
def test_the_weights_a_resculptor_attaches_count_in_each_frame_only_when_its_bind_varies(falloff):
    """The weights primvars are the bind's own arrays: with a bind that does not vary they are
    counted with it, not in every frame's mesh; a keyframed falloff rebinds every frame, and
    each frame's mesh then holds weights nothing else counts."""
    from rigraph.cache import value_nbytes

    rig = rigraph.loads(textwrap.dedent(f"""
        rigraph: 1
        name: weights
        nodes:
          tube: {{type: capsule_character, params: {{radius: 0.1, length: 1.0, joints: 2, rings: 24, segments: 12}}}}
          anim: {{type: pose, inputs: {{skeleton: tube.skeleton}}, params: {{keyframes: {{joint_1: {{rotate: [[1, [0, 0, 0]], [10, [0, 0, 40]]]}}}}}}}}
          side: {{type: curve, params: {{points: [[0.1, 0.3, 0], [0.1, 0.45, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]}}}}
        stacks:
          body:
            mesh: tube.mesh
            deformers:
              - skin: {{type: skin, inputs: {{binding: tube.binding, pose: anim.pose}}}}
              - ridge:
                  type: resculptor
                  inputs: {{curve: side.out}}
                  methods: [{{type: curve_sculpt, params: {{offsets: [[0, 0, 0], [0.04, 0, 0], [0.04, 0, 0], [0, 0, 0]]}}}}]
                  params: {{falloff_distance: {falloff}, volume_distance: 0.2, wrap_to: input}}
        outputs: {{mesh: body.out}}
        """), persistent=False)
    mesh = rig.evaluate(5)["mesh"]
    weights = value_nbytes(mesh.primvars["ridge_weight"]) + value_nbytes(mesh.primvars["ridge_volume_weight"])
    counted = value_nbytes(mesh) - value_nbytes(mesh.points)
    assert counted >= weights if "keys" in falloff else counted < weights
