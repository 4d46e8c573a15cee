"""The command line: exit codes, messages, outputs, no partial files."""
import json
import textwrap

import pytest

import tests.engine_nodes  # noqa: F401
from rigraph.cli import main

RIG = textwrap.dedent("""\
    rigraph: 1
    name: lift
    frames: [1, 3]
    nodes:
      grid: {type: test_grid, params: {size: 3}}
    stacks:
      body:
        mesh: grid.mesh
        deformers:
          - up: {type: test_lift, params: {amount: {keys: [[1, 0.0], [3, 2.0]]}}}
    outputs: {mesh: body.out}
    """)


@pytest.fixture
def rig_file(tmp_path):
    path = tmp_path / "lift.yaml"
    path.write_text(RIG)
    return path


def test_run_writes_one_obj_per_frame(rig_file, tmp_path, capsys):
    assert main(["run", str(rig_file), "--frames", "1-3", "--out", str(tmp_path / "o" / "lift.####.obj")]) == 0
    written = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert written == ["lift.0001.obj", "lift.0002.obj", "lift.0003.obj"]
    third = (tmp_path / "o" / "lift.0003.obj").read_text().splitlines()
    vertices = [line for line in third if line.startswith("v ")]
    assert len(vertices) == 9 and all(line.endswith(" 2") for line in vertices)
    assert "wrote" in capsys.readouterr().out


def test_run_profile_prints_each_node(rig_file, capsys):
    assert main(["run", str(rig_file), "--profile"]) == 0
    out = capsys.readouterr().out
    assert "grid" in out and "up" in out and "computes" in out


def test_inverted_frames_are_an_error(rig_file, capsys):
    assert main(["run", str(rig_file), "--frames", "5-2"]) == 2
    assert "inverted" in capsys.readouterr().err


def test_a_bad_rig_file_gives_one_line_per_problem_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(RIG.replace("size: 3", "size: 1").replace("test_lift", "test_lfit"))
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith(f"{bad}:") for line in err)
    assert "Traceback" not in "\n".join(err)


def test_validate_accepts_good_files(rig_file, capsys):
    assert main(["validate", str(rig_file)]) == 0
    assert "ok" in capsys.readouterr().out


def test_a_failed_run_leaves_no_output(tmp_path, capsys):
    rig = tmp_path / "fail.yaml"
    rig.write_text("rigraph: 1\nname: f\nnodes:\n  grid: {type: test_grid}\n  boom: {type: test_fail}\n"
                   "outputs: {mesh: grid.mesh, x: boom.out}\n")
    out = tmp_path / "never.####.obj"
    assert main(["run", str(rig), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "rigraph run: boom.out at frame 1: RuntimeError: Eeek!" in err
    assert f"the node is defined at {rig}:5: nodes.boom" in err
    assert list(tmp_path.iterdir()) == [rig]


def test_unknown_output_format_is_an_error_before_evaluating(rig_file, tmp_path, capsys):
    assert main(["run", str(rig_file), "--out", str(tmp_path / "x.xyz")]) == 2
    assert "unknown format '.xyz'" in capsys.readouterr().err


def test_graph_text_and_dot(rig_file, capsys):
    assert main(["graph", str(rig_file)]) == 0
    text = capsys.readouterr().out
    assert "up  [test_lift" in text and "mesh <- grid.mesh" in text and "stack body: grid.mesh -> up -> out" in text
    assert main(["graph", str(rig_file), "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.startswith("digraph") and '"grid" -> "up"' in dot


def test_schema_is_json_listing_node_types(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "test_grid" in json.dumps(schema) and schema["title"] == "rigraph rig file"


def test_schema_accepts_every_showcase_rig_and_catches_a_bad_param(capsys):
    from pathlib import Path

    import jsonschema
    import yaml

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    rigs = sorted((Path(__file__).resolve().parent.parent / "rigs").glob("*.yaml"))
    for path in rigs:
        assert not list(validator.iter_errors(yaml.safe_load(path.read_text()))), path
    document = yaml.safe_load(RIG)
    document["nodes"]["grid"]["params"]["size"] = 1  # test_grid.size >= 2
    assert any("minimum" in str(error) or "less than" in error.message for error in validator.iter_errors(document))
    document["nodes"]["grid"]["params"] = {"sise": 3}
    assert list(validator.iter_errors(document))


def test_nodes_lists_plugs_defaults_and_docs(capsys):
    assert main(["nodes", "test_lift"]) == 0
    out = capsys.readouterr().out
    assert "test_lift" in out and "amount: float, default 0.0" in out and "Distance along +z." in out
    assert "envelope: float, default 1.0, >= 0.0, <= 1.0" in out
