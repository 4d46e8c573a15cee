"""Rig files: shape, errors with lines (all at once), YAML safety, keyframes, save/load."""
import re
import textwrap

import numpy as np
import pytest

import rigraph
import tests.engine_nodes  # noqa: F401
from rigraph import RigFileError
from rigraph.yamlio import load_yaml

GOOD = textwrap.dedent("""\
    rigraph: 1
    name: lift
    fps: 24
    frames: [1, 10]
    nodes:
      grid: {type: test_grid, params: {size: 4}}
      clock: {type: test_clock}
    stacks:
      body:
        mesh: grid.mesh
        deformers:
          - up: {type: test_lift, params: {amount: {keys: [[1, 0.0], [10, 9.0]], interpolation: linear}}}
          - twice: {type: test_scale, params: {factor: 2.0}}
    outputs: {mesh: body.out}
    """)


def problems_of(text, tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(RigFileError) as info:
        rigraph.load(path)
    return [str(p) for p in info.value.problems], path


def test_a_stack_applies_its_deformers_in_order_and_keyframes_interpolate():
    rig = rigraph.loads(GOOD)
    mesh = rig.evaluate(frame=5)["mesh"]
    assert np.allclose(mesh.points[:, 2], 2 * 4.0)
    assert np.allclose(rig.evaluate(time=10 / 24)["mesh"].points[:, 2], 18.0)
    assert not mesh.points.flags.writeable


def test_moving_an_entry_reorders_the_deformation():
    swapped = GOOD.replace(
        "      - up: {type: test_lift, params: {amount: {keys: [[1, 0.0], [10, 9.0]], interpolation: linear}}}\n"
        "      - twice: {type: test_scale, params: {factor: 2.0}}\n",
        "      - twice: {type: test_scale, params: {factor: 2.0}}\n"
        "      - up: {type: test_lift, params: {amount: {keys: [[1, 0.0], [10, 9.0]], interpolation: linear}}}\n")
    assert swapped != GOOD
    assert np.allclose(rigraph.loads(swapped).evaluate(5)["mesh"].points[:, 2], 4.0)


def test_every_problem_is_reported_with_its_line(tmp_path):
    text = textwrap.dedent("""\
        rigraph: 1
        name: broken
        nodes:
          grid: {type: test_gird}
          sum: {type: test_add, params: {a: 1.0, c: 2.0}}
          other: {type: test_add, params: {a: x}, inputs: {b: sum.outt}}
          both: {type: test_add, params: {a: 1.0}, inputs: {a: sum.out}}
        stacks:
          body:
            mesh: grid.mesh
            deformers:
              - up: {type: test_lift, params: {amount: .inf}}
              - sum: {type: test_scale}
        outputs: {mesh: body.out}
        """)
    problems, path = problems_of(text, tmp_path)
    expected = [
        (4, "nodes.grid.type: unknown node type 'test_gird'; did you mean 'test_grid'"),
        (5, "nodes.sum.params.c: test_add has no input plug 'c'"),
        (6, "nodes.other.params.a: input should be a valid number"),
        (6, "nodes.other.inputs.b: sum (test_add) has no output plug 'outt'; did you mean 'out'?"),
        (7, "nodes.both.params.a: 'a' is given both as a connection (inputs) and a value (params)"),
        (12, "stacks.body.deformers[0].up.params.amount: must be a finite number, not inf"),
        (13, "stacks.body.deformers[1].sum: the name 'sum' is already used at line 5"),
    ]
    for line, text_start in expected:
        assert any(p.startswith(f"{path}:{line}: {text_start}") for p in problems), (line, text_start, problems)
    assert len(problems) == len(expected)


def test_shape_problems_name_the_key(tmp_path):
    problems, path = problems_of("rigraph: 2\nname: x\nnodez: {}\n", tmp_path)
    assert f"{path}:1: rigraph: this reader knows rig-file format 1" in problems[0]
    assert any(p.startswith(f"{path}:3: nodez: unknown key 'nodez'; did you mean 'nodes'") for p in problems)


def test_missing_files_name_the_path_as_written_and_resolved(tmp_path):
    text = "rigraph: 1\nname: f\nnodes:\n  n: {type: test_file, params: {path: data/missing.txt}}\noutputs: {x: n.out}\n"
    problems, path = problems_of(text, tmp_path)
    assert problems == [f"{path}:4: nodes.n.params.path: file not found: 'data/missing.txt' "
                        f"(resolved to {tmp_path / 'data' / 'missing.txt'})"]


def test_paths_are_relative_to_the_rig_file_and_survive_save_elsewhere(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "n.txt").write_text("42\n")
    rig_path = tmp_path / "rig.yaml"
    rig_path.write_text("rigraph: 1\nname: f\nnodes:\n  n: {type: test_file, params: {path: data/n.txt}}\n"
                        "outputs: {x: n.out}\n")
    rig = rigraph.load(rig_path)
    assert rig.evaluate()["x"] == 42.0
    (tmp_path / "elsewhere").mkdir()
    rig.save(tmp_path / "elsewhere" / "copy.yaml")
    assert rigraph.load(tmp_path / "elsewhere" / "copy.yaml").evaluate()["x"] == 42.0


@pytest.mark.parametrize("text, message", [
    ("rigraph: 1\nname: !!python/object/apply:os.system [echo hi]\n", "tag"),
    ("rigraph: 1\nname: a\nname: b\n", "duplicate key 'name' (first given on line 2)"),
    ("rigraph: 1\nname: [unclosed\n", "not valid YAML"),
    ("a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
     "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
     "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d, *d]\nf: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e, *e]\n", "more than"),
    ("x: " + "[" * 100 + "]" * 100 + "\n", "deeper"),
])
def test_hostile_or_broken_yaml_fails_fast_with_a_message(text, message):
    with pytest.raises(RigFileError, match=re.escape(message)):
        load_yaml(text, "hostile.yaml")


def test_date_like_words_stay_text():
    data, _ = load_yaml("rigraph: 1\nname: 2024-01-02\n", "dates.yaml")
    assert data["name"] == "2024-01-02"


def test_set_reaches_the_node_and_save_round_trips(tmp_path):
    rig = rigraph.loads(GOOD)
    rig.evaluate(5)
    rig.set("twice.factor", 3.0)
    rig.set("grid.size", 5)
    rig.set("up.amount", {"keys": [[1, 1.0], [10, 1.0]], "interpolation": "step"})
    expected = rig.evaluate(5)["mesh"].points
    assert np.allclose(expected[:, 2], 3.0) and len(expected) == 25
    rig.save(tmp_path / "saved.yaml")
    again = rigraph.load(tmp_path / "saved.yaml")
    assert np.array_equal(again.evaluate(5)["mesh"].points, expected)
    assert again.graph.connections() == rig.graph.connections()
    for name in rig.graph.node_names:
        assert type(again.graph.node(name)) is type(rig.graph.node(name))


def test_compute_counts_after_set_touch_only_downstream():
    rig = rigraph.loads(GOOD)
    rig.evaluate(5)
    rig.set("twice.factor", 3.0)
    rig.evaluate(5)
    assert rig.compute_counts() == {"grid": 1, "clock": 0, "up": 1, "twice": 2}
    rig.evaluate(6)
    assert rig.compute_counts() == {"grid": 1, "clock": 0, "up": 2, "twice": 3}


def test_frames_yields_each_frame_and_refuses_inverted_ranges():
    rig = rigraph.loads(GOOD)
    frames = [frame for frame, _ in rig.frames(2, 4)]
    assert frames == [2, 3, 4]
    with pytest.raises(ValueError, match="inverted"):
        list(rig.frames(4, 2))
