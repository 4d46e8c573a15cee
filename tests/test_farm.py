"""The pieces farm runs stand on: states handed between graphs, values that travel between
processes, chunked writing, temporaries of other machines."""
from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import rigraph
import tests.engine_nodes  # noqa: F401
from rigraph import Graph, GraphError
from rigraph.formats import HOST_TAG, assembler_for, remove_stale_temporaries, staging_folder

from .helpers import ROOT

RIGS = ROOT / "rigs"


# ----------------------------------------------------------------------------------------------
# States handed from one graph to another (no cluster)


def counting_graph():
    graph = Graph()
    graph.add_node("clock", "test_clock")
    graph.add_node("sum", "test_accumulate", {"start_frame": 3.0})
    graph.connect("clock.out", "sum.x")
    return graph


def test_a_graph_continues_from_imported_states_as_if_it_had_simulated():
    serial = counting_graph()
    expected = [serial.pull("sum.out", frame) for frame in range(1, 31)]
    source = counting_graph()
    exported = source.export_states(20)  # simulates 3..20 (nothing was evaluated)
    assert exported["sum"][1:] == (20.0, sum(range(3, 21)))
    assert source.compute_counts()["sum"] == 18
    target = counting_graph()
    target.import_states(pickle.loads(pickle.dumps(exported)))
    assert [target.pull("sum.out", frame) for frame in range(21, 31)] == expected[20:]
    assert target.compute_counts()["sum"] == 10  # stepped from frame 20, not re-simulated from 3
    assert target.pull("sum.out", 7) == expected[6]  # before the imported state: from the start
    assert source.export_states(20) == exported  # kept: nothing computed again
    assert source.compute_counts()["sum"] == 18


def test_states_of_another_definition_are_refused_whole():
    exported = counting_graph().export_states(10)
    other = counting_graph()
    other.add_node("offset", "test_add", {"b": 1.0})
    other.connect("clock.out", "offset.a")
    other.connect("offset.out", "sum.x")
    with pytest.raises(GraphError, match="sum: the state to import was simulated with other inputs"):
        other.import_states(exported)
    assert other.pull("sum.out", 11) == sum(range(4, 13))  # simulated itself, from the start
    with pytest.raises(GraphError, match="clock is not a stateful node"):
        counting_graph().import_states({"clock": exported["sum"]})
    with pytest.raises(GraphError, match="no node named 'summ'"):
        counting_graph().import_states({"summ": exported["sum"]})


def test_dynamics_continue_bitwise_from_a_state_exported_by_another_rig():
    serial = rigraph.load(RIGS / "layered.yaml", persistent=False)
    expected = [serial.evaluate(frame)["mesh"].points for frame in range(1, 10)]
    source = rigraph.load(RIGS / "layered.yaml", persistent=False)
    states = pickle.loads(pickle.dumps(source.graph.export_states(6)))
    assert list(states) == ["jiggle/curve_dynamics"]
    target = rigraph.load(RIGS / "layered.yaml", persistent=False)
    target.graph.import_states(states)
    for frame in range(7, 10):
        assert np.array_equal(target.evaluate(frame)["mesh"].points, expected[frame - 1])
    assert target.compute_counts()["jiggle/curve_dynamics"] == 3


def test_a_mesh_pickles_with_its_primvars_and_stays_read_only():
    mesh = rigraph.load(RIGS / "neck.yaml", persistent=False).evaluate(1)["mesh"]
    back = pickle.loads(pickle.dumps(mesh, protocol=5))
    assert np.array_equal(back.points, mesh.points) and np.array_equal(back.faces, mesh.faces)
    assert back.name == mesh.name and set(back.primvars) == set(mesh.primvars) == {"bulge_weight", "bulge_volume_weight"}
    for array in (back.points, back.faces, *back.primvars.values()):
        assert not array.flags.writeable
    assert np.array_equal(back.primvars["bulge_weight"], mesh.primvars["bulge_weight"])


# ----------------------------------------------------------------------------------------------
# Chunked writing and temporaries (no cluster)


def test_usd_parts_merge_by_value_over_time(tmp_path):
    """At every frame the assembled layer holds what its chunk's part held: a default that is the
    same in every part stays one; defaults that differ become samples at their chunks' frames."""
    from pxr import Sdf

    chunks = [[1.0, 2.0], [3.0, 4.0], [5.0]]
    values = {"same": [7.0, 7.0, 7.0], "differs": [1.0, 2.0, 2.0], "sampled": [None, None, None]}
    parts = []
    for index, chunk in enumerate(chunks):
        layer = Sdf.Layer.CreateNew(str(tmp_path / f"part{index}.usda"))
        layer.startTimeCode, layer.endTimeCode = 1.0, 5.0
        prim = Sdf.PrimSpec(layer, "rig", Sdf.SpecifierDef, "Xform")
        for name, defaults in values.items():
            attribute = Sdf.AttributeSpec(prim, name, Sdf.ValueTypeNames.Double)
            if defaults[index] is not None:
                attribute.default = defaults[index]
            else:
                for frame in chunk:
                    layer.SetTimeSample(attribute.path, frame, 10.0 * frame)
        layer.Save()
        parts.append(tmp_path / f"part{index}.usda")
    final = tmp_path / "final.usda"
    assembler_for(final).assemble(final, parts, chunks, 24.0)
    merged = Sdf.Layer.FindOrOpen(str(final))
    same, differs, sampled = (merged.GetAttributeAtPath(f"/rig.{name}") for name in values)
    assert same.default == 7.0 and not merged.ListTimeSamplesForPath(same.path)
    assert not differs.HasDefaultValue()
    assert {t: merged.QueryTimeSample(differs.path, t) for t in merged.ListTimeSamplesForPath(differs.path)} == {
        1.0: 1.0, 2.0: 1.0, 3.0: 2.0, 4.0: 2.0, 5.0: 2.0}
    assert [merged.QueryTimeSample(sampled.path, t) for t in merged.ListTimeSamplesForPath(sampled.path)] == [
        10.0, 20.0, 30.0, 40.0, 50.0]
    assert (merged.startTimeCode, merged.endTimeCode) == (1.0, 5.0)
    Sdf.AttributeSpec(Sdf.Layer.FindOrOpen(str(parts[2])).GetPrimAtPath("/rig"), "extra", Sdf.ValueTypeNames.Int)
    Sdf.Layer.FindOrOpen(str(parts[2])).Save()
    with pytest.raises(ValueError, match="part 2 .* differ in their attributes .*extra"):
        assembler_for(final).assemble(final, parts, chunks, 24.0)


def test_stale_temporaries_are_removed_only_for_this_machine(tmp_path):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    names = {
        "dead_here": f".a.rigraph-{HOST_TAG}-{gone}-0123abcd.obj",
        "alive_here": f".b.rigraph-{HOST_TAG}-{os.getpid()}-0123abcd.obj",
        "other_machine": f".c.rigraph-{'0' * 8 if HOST_TAG != '0' * 8 else '1' * 8}-{gone}-0123abcd.obj",
        "older_rigraph": f".d.rigraph-{gone}-0123abcd.obj",
    }
    for name in names.values():
        (tmp_path / name).write_text("x")
    dead_staging = tmp_path / f".e.rigraph-{HOST_TAG}-{gone}-0123abcd.parts"
    (dead_staging / "inner").mkdir(parents=True)
    (dead_staging / "inner" / "f.0001.obj").write_text("x")
    live_staging = staging_folder(tmp_path / "g.####.obj")
    assert "#" not in live_staging.name and live_staging.is_dir()
    removed = {p.name for p in remove_stale_temporaries(tmp_path)}
    assert removed == {names["dead_here"], names["older_rigraph"], dead_staging.name}
    assert {p.name for p in tmp_path.iterdir()} == {names["alive_here"], names["other_machine"], live_staging.name}
