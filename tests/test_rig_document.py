"""One source of truth in Rig: the document is read back from the graph, however it was edited;
Rig.set checks what loading checks."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

import rigraph
import tests.engine_nodes  # noqa: F401
from rigraph import GraphError

from .helpers import ROOT
from .test_rigfile import GOOD


def round_trip(rig, tmp_path, name="saved.yaml"):
    path = tmp_path / name
    rig.save(path)
    return rigraph.load(path), yaml.safe_load(path.read_text())


def test_edits_through_the_graph_survive_save(tmp_path):
    rig = rigraph.loads(GOOD)
    rig.graph.set("twice.factor", 5.0)
    rig.graph.set("grid.size", 6)
    rig.graph.add_node("offset", "test_add", {"a": 0.25})
    rig.graph.connect("offset.out", "up.amount")  # replaces up's keyframes
    expected = rig.evaluate(3)["mesh"].points
    again, document = round_trip(rig, tmp_path)
    assert np.array_equal(again.evaluate(3)["mesh"].points, expected)
    assert document["nodes"]["offset"] == {"type": "test_add", "params": {"a": 0.25}}
    entry = document["stacks"]["body"]["deformers"][0]["up"]
    assert entry["inputs"] == {"amount": "offset.out"} and "amount" not in entry.get("params", {})
    assert np.allclose(expected[:, 2], 0.25 * 5.0) and len(expected) == 36


def test_unset_and_disconnect_through_the_graph_are_saved_too(tmp_path):
    rig = rigraph.loads(GOOD)
    rig.graph.unset("twice.factor")  # back to the default 1.0
    rig.graph.unset("up.amount")
    again, document = round_trip(rig, tmp_path)
    assert "params" not in document["stacks"]["body"]["deformers"][1]["twice"]
    assert np.array_equal(again.evaluate(4)["mesh"].points, rig.evaluate(4)["mesh"].points)
    rig.graph.add_node("offset", "test_add", {"a": 1.0})
    rig.graph.connect("offset.out", "up.amount")
    rig.graph.disconnect("up.amount")
    rig.graph.remove_node("offset")
    _, document = round_trip(rig, tmp_path, "second.yaml")
    assert "offset" not in document["nodes"] and "inputs" not in document["stacks"]["body"]["deformers"][0]["up"]


def test_a_graph_edit_a_rig_file_cannot_hold_is_refused_at_save_naming_it(tmp_path):
    rig = rigraph.load(ROOT / "rigs" / "arm.yaml")
    rig.graph.set("bicep/wrap.blend_radius", 0.1)  # the wrap node's own plug, not the entry's param
    with pytest.raises(GraphError, match=r"bicep/wrap\.blend_radius .* inner node of a composite entry"):
        rig.save(tmp_path / "x.yaml")
    assert not (tmp_path / "x.yaml").exists()


def test_entry_params_set_through_the_graph_are_saved_as_entry_params(tmp_path):
    rig = rigraph.load(ROOT / "rigs" / "arm.yaml")
    rig.graph.set("bicep/bind.falloff_distance", 0.2)
    again, document = round_trip(rig, tmp_path)
    assert document["stacks"]["body"]["deformers"][1]["bicep"]["params"]["falloff_distance"] == 0.2
    assert again.get("bicep.falloff_distance") == 0.2


def test_set_checks_what_loading_checks_and_changes_nothing_on_a_problem(tmp_path):
    rig = rigraph.load(ROOT / "rigs" / "arm.yaml")
    before = rig.evaluate(10)["mesh"].points
    with pytest.raises(GraphError, match=r"bicep\.falloff_distance: must be > 0"):
        rig.set("bicep.falloff_distance", 0.0)
    with pytest.raises(GraphError, match=r"key frames must increase"):
        rig.set("bicep.envelope", {"keys": [[5, 1.0], [1, 0.0]]})
    curve = tmp_path / "rig.yaml"
    curve.write_text(GOOD)
    plain = rigraph.load(curve)
    plain.graph.add_node("c", "curve")
    with pytest.raises(GraphError, match=r"c\.path: file not found: 'missing\.json'"):
        plain.set("c.path", "missing.json")
    with pytest.raises(GraphError, match="give either points or a path, not both"):
        (tmp_path / "c.txt").write_text("0 0 0\n1 0 0\n")
        plain.set("c.points", [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0]])
        plain.set("c.path", "c.txt")
    assert rig.get("bicep.falloff_distance") == 0.14
    assert np.array_equal(rig.evaluate(10)["mesh"].points, before)
