"""States handed from one graph to another (Graph.export_states / import_states), the way farm
chunks start mid-shot, and values that travel between processes."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

import rigraph
import tests.engine_nodes  # noqa: F401
from rigraph import Graph, GraphError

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
