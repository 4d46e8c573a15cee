"""Graph behaviour: what recomputes after which edit, cycles, types, batching, state."""
import random

import numpy as np
import pytest

import tests.engine_nodes  # noqa: F401  (registers the test node types)
from rigraph import Animated, ComputeError, Graph, GraphError


def chain(length=4):
    graph = Graph()
    graph.add_node("clock", "test_clock")
    graph.add_node("static", "test_add", {"a": 1.0, "b": 2.0})
    graph.add_node("n0", "test_add")
    graph.connect("static.out", "n0.a")
    previous = "n0"
    for index in range(1, length):
        graph.add_node(f"n{index}", "test_add", {"b": 1.0})
        graph.connect(f"{previous}.out", f"n{index}.a")
        previous = f"n{index}"
    return graph, previous


def test_pull_computes_each_node_once_and_caches():
    graph, last = chain()
    assert graph.pull(f"{last}.out") == 3.0 + 3.0
    assert graph.pull(f"{last}.out") == 6.0
    assert set(graph.compute_counts().values()) <= {0, 1}
    assert graph.compute_counts()["clock"] == 0  # not upstream of what was pulled


def test_value_change_recomputes_only_downstream():
    graph, last = chain(5)
    graph.pull(f"{last}.out")
    graph.set("n2.b", 10.0)
    assert graph.pull(f"{last}.out") == 3.0 + 10.0 + 3.0
    counts = graph.compute_counts()
    assert counts["static"] == counts["n0"] == counts["n1"] == 1
    assert counts["n2"] == counts["n3"] == counts["n4"] == 2


def test_frame_change_recomputes_only_time_dependent_nodes():
    graph, last = chain(3)
    graph.connect("clock.out", "n1.b")
    for frame in (1, 2, 3):
        assert graph.pull(f"{last}.out", frame) == 3.0 + frame + 1.0
    counts = graph.compute_counts()
    assert counts["static"] == 1 and counts["n0"] == 1  # bind-time work is never redone
    assert counts["clock"] == counts["n1"] == counts["n2"] == 3
    graph.pull(f"{last}.out", 2)  # cached per frame
    assert graph.compute_counts()["n2"] == 3


def test_keyframed_param_makes_its_node_and_downstream_vary():
    graph, last = chain(3)
    graph.set("n1.b", Animated([[1, 0.0], [11, 10.0]]))
    assert graph.pull(f"{last}.out", 6) == 3.0 + 5.0 + 1.0
    graph.pull(f"{last}.out", 7)
    assert graph.is_varying("n1") and graph.is_varying("n2") and not graph.is_varying("n0")
    assert graph.compute_counts()["n0"] == 1 and graph.compute_counts()["n2"] == 2


def test_connection_change_recomputes_only_downstream_of_the_target():
    graph, last = chain(4)
    graph.add_node("other", "test_add", {"a": 100.0})
    graph.pull(f"{last}.out")
    graph.connect("other.out", "n2.b")
    assert graph.pull(f"{last}.out") == 3.0 + 1.0 + 100.0 + 1.0
    counts = graph.compute_counts()
    assert (counts["n0"], counts["n1"], counts["n2"], counts["n3"]) == (1, 1, 2, 2)
    graph.disconnect("n2.b")
    assert graph.pull(f"{last}.out") == 3.0 + 1.0 + 0.0 + 1.0  # back to the default
    assert graph.compute_counts()["n1"] == 1


def test_batch_recomputes_hashes_once_and_gives_the_same_result():
    graph, last = chain(4)
    graph.pull(f"{last}.out")
    before = graph.refreshes
    with graph.batch():
        graph.set("n1.b", 5.0)
        graph.set("n3.b", 7.0)
        graph.set("n2.b", 2.0)
    assert graph.pull(f"{last}.out") == 3.0 + 5.0 + 2.0 + 7.0
    assert graph.refreshes == before + 1
    assert graph.compute_counts()["n1"] == 2 and graph.compute_counts()["n0"] == 1


def test_setting_a_plug_to_its_current_value_recomputes_nothing():
    graph, last = chain(4)
    graph.pull(f"{last}.out")
    graph.set("n2.b", 1.0)
    graph.pull(f"{last}.out")
    assert set(graph.compute_counts().values()) <= {0, 1}
    graph.set("n2.b", 4.0)
    graph.pull(f"{last}.out")
    graph.set("n2.b", 1.0)  # back to a value computed before: its results are still cached
    assert graph.pull(f"{last}.out") == 6.0
    assert graph.compute_counts()["n3"] == 2


def test_cycles_are_refused_naming_the_cycle():
    graph, last = chain(3)
    with pytest.raises(GraphError, match=r"cycle: n0 -> n1 -> n2 -> n0"):
        graph.connect("n2.out", "n0.b")
    with pytest.raises(GraphError, match="cycle"):
        graph.connect("n1.out", "n1.b")
    assert graph.pull(f"{last}.out") == 5.0  # the graph is unchanged


def test_type_mismatch_names_both_plugs_and_types():
    graph = Graph()
    graph.add_node("grid", "test_grid")
    graph.add_node("sum", "test_add")
    with pytest.raises(GraphError, match=r"grid\.mesh \(Mesh\) to sum\.a \(float\)"):
        graph.connect("grid.mesh", "sum.a")


def test_unknown_names_suggest_close_ones():
    graph, _ = chain(2)
    with pytest.raises(GraphError, match="did you mean 'b'"):
        graph.set("n1.bb", 1.0)
    with pytest.raises(GraphError, match="did you mean 'n1'"):
        graph.set("n11.b", 1.0)
    with pytest.raises(KeyError, match="did you mean 'test_add'"):
        graph.add_node("x", "test_ad")


def test_values_are_validated_against_the_declaration():
    graph = Graph()
    graph.add_node("grid", "test_grid")
    with pytest.raises(GraphError, match=r"grid\.size: must be >= 2"):
        graph.set("grid.size", 1)
    with pytest.raises(GraphError, match="finite"):
        graph.add_node("s", "test_add", {"a": float("nan")})


def test_compute_failure_starts_with_node_plug_and_keeps_the_cause():
    graph = Graph()
    graph.add_node("thrower", "test_fail")
    with pytest.raises(ComputeError, match=r"^thrower\.out: RuntimeError: Eeek!") as info:
        graph.pull("thrower.out")
    assert isinstance(info.value.__cause__, RuntimeError)


def test_outputs_are_read_only_and_disabled_deformer_passes_its_input_through():
    graph = Graph()
    graph.add_node("grid", "test_grid")
    graph.add_node("lift", "test_lift", {"amount": 2.0, "enabled": False})
    graph.connect("grid.mesh", "lift.mesh")
    source, out = graph.pull_many(["grid.mesh", "lift.out"])
    assert out is source  # shares the input's cache entry
    graph.set("lift.enabled", True)
    graph.set("lift.envelope", 0.0)
    assert graph.pull("lift.out") is source
    graph.set("lift.envelope", 0.25)
    lifted = graph.pull("lift.out")
    assert np.allclose(lifted.points[:, 2], 0.5)
    with pytest.raises(ValueError):
        lifted.points[0, 0] = 1.0


def stateful_graph():
    graph = Graph()
    graph.add_node("clock", "test_clock")
    graph.add_node("sum", "test_accumulate", {"start_frame": 3.0})
    graph.connect("clock.out", "sum.x")
    return graph


def test_stateful_results_do_not_depend_on_evaluation_order():
    forward = stateful_graph()
    expected = {frame: forward.pull("sum.out", frame) for frame in range(1, 49)}
    assert expected[3] == 3.0 and expected[5] == 3.0 + 4.0 + 5.0 and expected[1] == 1.0
    frames = list(range(1, 49))
    random.Random(7).shuffle(frames)
    shuffled = stateful_graph()
    assert {frame: shuffled.pull("sum.out", frame) for frame in frames} == expected
    jumped = stateful_graph()
    assert jumped.pull("sum.out", 48) == expected[48]
    assert jumped.pull("sum.out", 48) == expected[48]  # re-evaluating changes nothing


def test_edit_upstream_of_a_stateful_node_invalidates_its_states():
    graph = stateful_graph()
    graph.add_node("offset", "test_add", {"b": 0.0})
    graph.connect("clock.out", "offset.a")
    graph.connect("offset.out", "sum.x")
    before = graph.pull("sum.out", 10)
    graph.set("offset.b", 1.0)
    assert graph.pull("sum.out", 10) == before + 8  # frames 3..10 each add 1


def test_remove_node_drops_its_connections():
    graph, last = chain(3)
    graph.pull(f"{last}.out")
    graph.remove_node("n1")
    assert graph.source("n2.a") is None
    assert graph.pull("n2.out") == 1.0


def test_a_long_re_simulation_does_not_lose_the_frame_being_evaluated():
    graph = Graph(cache_bytes=300)  # room for about four values
    graph.add_node("clock", "test_clock")
    graph.add_node("lift", "test_add")
    graph.connect("clock.out", "lift.a")
    graph.add_node("sum", "test_accumulate")
    graph.connect("lift.out", "sum.x")
    graph.add_node("after", "test_add")
    graph.connect("sum.out", "after.a")
    graph.connect("lift.out", "after.b")  # read again after sum re-simulated frames 1..29
    assert graph.pull("after.out", 30) == sum(range(1, 31)) + 30


# ----------------------------------------------------------------------------------------------
# The graph's read-write lock (a pull takes it every frame without context managers)

def _finishes(function, seconds=5.0) -> bool:
    """Whether ``function()`` returns within ``seconds`` in another thread (a deadlock: False)."""
    import threading

    done = []
    worker = threading.Thread(target=lambda: done.append(function()), daemon=True)
    worker.start()
    worker.join(seconds)
    return bool(done)


def test_nested_reads_keep_their_depth_and_a_writer_waits_for_the_outer_one():
    import threading
    import time

    from rigraph.graph import _ReadWriteLock

    lock = _ReadWriteLock()
    outer = lock.acquire_read()
    wrote = threading.Event()

    def write():
        with lock.writing():
            wrote.set()

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    time.sleep(0.1)  # the writer waits for the outer read
    inner = lock.acquire_read()  # a nested read goes ahead of the waiting writer
    deeper = lock.acquire_read()
    lock.release_read(deeper)
    lock.release_read(inner)
    assert lock._local.reads == 1 and lock._readers == 1 and not wrote.is_set()
    lock.release_read(outer)
    writer.join(5.0)
    assert wrote.is_set() and lock._readers == 0 and lock._local.reads == 0


def test_a_batch_may_pull_and_edit_again():
    """Inside an edit (a batch holds the write lock) a pull reads without waiting for itself."""
    graph = Graph()
    graph.add_node("add", "test_add", {"a": 1.0, "b": 2.0})

    def batch():
        with graph.batch():
            graph.set("add.a", 5.0)
            first = graph.pull("add.out")
            graph.set("add.b", 1.0)  # still the writer after the read
            return first, graph.pull("add.out")

    assert _finishes(batch) and graph.pull("add.out") == 6.0 and graph._lock._readers == 0


def test_a_failure_while_a_pull_checks_its_hashes_gives_the_lock_back(monkeypatch):
    graph = Graph()
    graph.add_node("add", "test_add", {"a": 1.0})
    monkeypatch.setattr(graph, "_needs_refresh", lambda: (_ for _ in ()).throw(OSError("a file vanished")))
    with pytest.raises(OSError, match="vanished"):
        graph.pull("add.out")
    monkeypatch.undo()
    assert graph._lock._readers == 0 and _finishes(lambda: graph.set("add.a", 2.0)) and graph.pull("add.out") == 2.0
