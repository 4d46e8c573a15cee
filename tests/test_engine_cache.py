"""The engine's hashes and cache: eviction, checkpointed states, threads, the persistent cache."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rigraph
import tests.engine_nodes  # noqa: F401  (registers the test node types)
from rigraph import Animated, ComputeError, Graph, GraphError, Mesh
from rigraph.cache import ENTRY_OVERHEAD, DiskCache, MemoryCache
from rigraph.graph import CHECKPOINT_EVERY
from rigraph.node import Node
from rigraph.plugs import In, Out
from rigraph.registry import register_node
from rigraph.values import readonly

from nodes.io.gltf import load_gltf

from .helpers import ROOT

NAMES = [f"n{k}" for k in range(6)]


def build(edits, cache_bytes=None):
    """A graph of a clock, a stateful sum and six adders, with ``edits`` replayed."""
    graph = Graph(cache_bytes=cache_bytes)
    graph.add_node("clock", "test_clock")
    graph.add_node("sum", "test_accumulate", {"start_frame": 2.0})
    graph.connect("clock.out", "sum.x")
    for name in NAMES:
        graph.add_node(name, "test_add")
    for edit in edits:
        apply_edit(graph, edit)
    return graph


def apply_edit(graph, edit):
    kind, target, plug, source, number = edit
    target_name = NAMES[target]
    if kind == "set":
        if graph.source(f"{target_name}.{plug}") is None:
            graph.set(f"{target_name}.{plug}", float(number))
    elif kind == "key":
        if graph.source(f"{target_name}.{plug}") is None:
            graph.set(f"{target_name}.{plug}", Animated([[1, 0.0], [9, float(number)]], "smooth"))
    elif kind == "connect":
        sources = ["clock", "sum"] + NAMES[:target]  # sources come first: no cycles
        graph.connect(f"{sources[source % len(sources)]}.out", f"{target_name}.{plug}")
    elif kind == "disconnect" and graph.source(f"{target_name}.{plug}") is not None:
        graph.disconnect(f"{target_name}.{plug}")


edits = st.tuples(st.sampled_from(["set", "key", "connect", "disconnect"]), st.integers(0, 5),
                  st.sampled_from(["a", "b"]), st.integers(0, 7), st.integers(-4, 4))
steps = st.lists(st.one_of(edits.map(lambda e: ("edit", e)),
                           st.tuples(st.just("pull"), st.integers(-2, 30), st.lists(st.integers(0, 7), min_size=1,
                                                                                    max_size=8))),
                 min_size=1, max_size=30)


@pytest.mark.filterwarnings("ignore:a bind-time value of:UserWarning")  # the tiny budgets are the point
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps, st.sampled_from([200, 600, None]))
def test_any_edits_and_frames_with_a_tiny_cache_equal_a_fresh_graph(history, cache_bytes):
    """Random edits, frames in random order, a stateful node, pull_many of many outputs and a
    cache too small to hold a frame: every pull is bitwise what a fresh graph gives."""
    graph = build([], cache_bytes)
    done = []
    plugs = ["clock.out", "sum.out"] + [f"{name}.out" for name in NAMES]
    for step in history:
        if step[0] == "edit":
            apply_edit(graph, step[1])
            done.append(step[1])
            continue
        _, frame, which = step
        wanted = [plugs[k] for k in which]
        assert graph.pull_many(wanted, frame) == build(done).pull_many(wanted, frame)


def test_an_evicted_value_is_recomputed_and_never_read_back():
    graph = Graph(cache_bytes=1)  # nothing fits: every pull computes what it needs, once
    graph.add_node("clock", "test_clock")
    graph.add_node("a", "test_add", {"b": 1.0})
    graph.connect("clock.out", "a.a")
    graph.add_node("b", "test_add")
    graph.connect("a.out", "b.a")
    graph.connect("a.out", "b.b")  # a read twice in one pull: computed once
    assert graph.pull_many(["b.out", "a.out"], 5) == [12.0, 6.0]
    assert graph.compute_counts()["a"] == 1 and len(graph.cache) == 0


def test_the_layered_rig_with_curve_outputs_runs_from_the_command_line(tmp_path):
    """The repro of a crash: a stateful node re-simulating pushed the pulled frame out of a
    per-frame cache before it was read back."""
    text = (ROOT / "rigs" / "layered.yaml").read_text()
    text = text.replace("outputs: {mesh: body.out}",
                        "outputs: {kin: jiggle.kinematic_curve, res: jiggle.resculpted_curve, mesh: body.out}")
    rig_path = ROOT / "rigs" / "layered_curves_test.yaml"  # beside the original: relative paths hold
    rig_path.write_text(text)
    try:
        result = subprocess.run([sys.executable, "-m", "rigraph", "run", str(rig_path), "--frames", "40-41",
                                 "--out", str(tmp_path / "y.####.obj")], capture_output=True, text=True)
    finally:
        rig_path.unlink()
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["y.0040.obj", "y.0041.obj"]


# ----------------------------------------------------------------------------------------------
# Checkpointed states


def test_checkpoints_bound_the_steps_of_any_jump():
    graph = Graph()
    graph.add_node("clock", "test_clock")
    graph.add_node("sum", "test_accumulate", {"start_frame": 1.0})
    graph.connect("clock.out", "sum.x")
    assert graph.pull("sum.out", 3000) == sum(range(1, 3001))
    for frame in (2990, 3001, 1500, 17, 2999):
        before = graph.compute_counts()["sum"]
        assert graph.pull("sum.out", frame) == sum(range(1, frame + 1))
        assert graph.compute_counts()["sum"] - before <= CHECKPOINT_EVERY
    kept = graph._entries["sum"].states.checkpoints
    assert len(kept) <= 3000 // CHECKPOINT_EVERY + 1


def test_states_start_afresh_after_an_upstream_edit_and_come_back_with_the_value():
    graph = Graph()
    graph.add_node("clock", "test_clock")
    graph.add_node("scale", "test_add", {"b": 0.0})
    graph.connect("clock.out", "scale.a")
    graph.add_node("sum", "test_accumulate")
    graph.connect("scale.out", "sum.x")
    first = graph.pull("sum.out", 50)
    graph.set("scale.b", 1.0)
    assert graph.pull("sum.out", 50) == first + 50
    graph.set("scale.b", 0.0)
    assert graph.pull("sum.out", 50) == first


# ----------------------------------------------------------------------------------------------
# Hashes


def test_hashes_follow_content_not_identity():
    graph = Graph()
    graph.add_node("lift", "test_lift", {"amount": 1.0})
    points = np.zeros((4, 3))
    graph.set("lift.mesh", Mesh(points, [[0, 1, 2], [1, 2, 3]]))
    first = graph.output_hash("lift.out")
    graph.set("lift.mesh", Mesh(points.copy(), [[0, 1, 2], [1, 2, 3]]))
    assert graph.output_hash("lift.out") == first  # equal content, new arrays
    points[0, 0] = 1.0  # the caller writes its own array: the mesh set before does not change
    assert graph.output_hash("lift.out") == first
    assert np.all(graph.pull("lift.out").points[:, 2] == 1.0) and graph.pull("lift.out").points[0, 0] == 0.0
    graph.set("lift.mesh", Mesh(points, [[0, 1, 2], [1, 2, 3]]))
    assert graph.output_hash("lift.out") != first


def test_a_disabled_deformer_shares_its_input_hash_and_is_not_computed():
    graph = Graph()
    graph.add_node("grid", "test_grid")
    graph.add_node("lift", "test_lift", {"amount": 1.0, "enabled": False})
    graph.connect("grid.mesh", "lift.mesh")
    assert graph.output_hash("lift.out") == graph.output_hash("grid.mesh")
    assert graph.pull("lift.out") is graph.pull("grid.mesh")
    graph.set("lift.envelope", Animated([[1, 0.0], [3, 1.0]]))
    graph.set("lift.enabled", True)
    assert graph.pull("lift.out", 1) is graph.pull("grid.mesh", 1)
    assert graph.pull("lift.out", 3).points[0, 2] == 1.0
    assert graph.compute_counts()["lift"] == 1


def test_outputs_that_do_not_depend_on_an_input_keep_their_hash():
    @register_node("test_two_outputs")
    class TwoOutputs(Node):
        """Doubles a and b separately."""

        a = In(float, default=0.0, doc="First.")
        b = In(float, default=0.0, doc="Second.")
        twice_a = Out(float, doc="2a.", depends_on=("a",))
        twice_b = Out(float, doc="2b.", depends_on=("b",))

        def compute(self, i):
            return {"twice_a": 2 * i.a, "twice_b": 2 * i.b}

    graph = Graph()
    graph.add_node("two", "test_two_outputs")
    graph.add_node("after", "test_add")
    graph.connect("two.twice_a", "after.a")
    graph.pull("after.out")
    before = graph.output_hash("two.twice_a")
    graph.set("two.b", 5.0)
    assert graph.output_hash("two.twice_a") == before
    assert graph.pull("after.out") == 0.0 and graph.compute_counts()["after"] == 1
    assert graph.pull("two.twice_b") == 10.0


def test_a_node_types_version_is_part_of_its_hash():
    graph = Graph()
    graph.add_node("add", "test_add", {"a": 1.0})
    before = graph.output_hash("add.out")
    cls = type(graph.node("add"))
    try:
        cls.version += 1
        bumped = Graph()
        bumped.add_node("add", "test_add", {"a": 1.0})
        assert bumped.output_hash("add.out") != before
    finally:
        cls.version -= 1


def test_a_file_plug_hashes_the_files_bytes(tmp_path):
    path = tmp_path / "number.txt"
    path.write_text("2.5")
    graph = Graph()
    graph.add_node("read", "test_file", {"path": str(path)})
    assert graph.pull("read.out") == 2.5
    os.utime(path, ns=(1_000_000_000, 1_000_000_000))
    path.write_text("3.5")  # the same size: only the bytes tell
    assert graph.pull("read.out") == 3.5
    path.write_text("7.25")
    assert graph.pull("read.out") == 7.25
    path.write_text("2.5")
    assert graph.pull("read.out") == 2.5 and graph.compute_counts()["read"] == 3  # 2.5 was still cached


def test_a_gltf_s_external_buffer_is_part_of_its_hash(tmp_path):
    from .test_hostile_files import write_gltf

    gltf = write_gltf(tmp_path)
    graph = Graph()
    graph.add_node("body", "gltf_mesh", {"path": str(gltf)})
    before = graph.output_hash("body.mesh")
    first = graph.pull("body.mesh").points.copy()
    data = bytearray((tmp_path / "strip.bin").read_bytes())
    data[0:4] = np.float32(10.0).tobytes()  # the first vertex's x
    (tmp_path / "strip.bin").write_bytes(bytes(data))
    assert graph.output_hash("body.mesh") != before
    assert graph.pull("body.mesh").points[0, 0] == 10.0 != first[0, 0]


def test_a_parsed_gltf_is_a_snapshot_of_its_file_and_external_buffers(tmp_path):
    """The parsed document the glTF nodes share is checked against the file's hash after the
    compute that parsed it: what it gives later (a mesh read by another node, lazily) must come
    from the bytes of that moment, not from a buffer saved since."""
    from nodes.io.gltf import load_gltf

    from .test_hostile_files import write_gltf

    document = load_gltf(write_gltf(tmp_path))
    data = bytearray((tmp_path / "strip.bin").read_bytes())
    before = np.frombuffer(bytes(data[0:4]), np.float32)[0]
    data[0:4] = np.float32(before + 10.0).tobytes()  # the first vertex's x, saved after the parse
    (tmp_path / "strip.bin").write_bytes(bytes(data))
    assert document.mesh(0).points[0, 0] == before


def test_a_parsed_gltf_holds_the_bytes_of_every_buffer_its_accessors_read(tmp_path):
    """Two external buffers, the second holding every view but the first (the animation's
    among them), saved over after the parse: the document still gives the first bytes."""
    from .test_hostile_files import read_everything, small_gltf, write_gltf

    _, binary = small_gltf()

    def two_buffers(document):
        document["buffers"].append({"uri": "second.bin", "byteLength": len(binary)})
        for view in document["bufferViews"][1:]:
            view["buffer"] = 1

    (tmp_path / "second.bin").write_bytes(binary)
    path = write_gltf(tmp_path, two_buffers)
    parsed, expected = read_everything(path)  # (read while the bytes are the first ones)
    document = load_gltf(path)
    (tmp_path / "second.bin").write_bytes(bytes(len(binary)))  # zeros, saved after the parse
    got = [document.mesh(0), document.binding(0, 0)] + [document.pose(0, t) for t in (-1.0, 0.0, 0.3, 0.75, 2.0)]
    assert np.array_equal(got[0].points, expected[0].points)
    assert all(np.array_equal(a.matrices, b.matrices) for a, b in zip(got[2:], expected[-5:]))


def test_a_file_touched_or_saved_unchanged_keeps_what_was_read_from_it(tmp_path, monkeypatch):
    """A save without a change (a touch, a checkout of the same bytes) changes a file's
    signature, not its digest: nothing is rehashed, parsed or computed again, and the next real
    edit is read."""
    import nodes.kinematics

    from .test_hostile_files import write_gltf

    parses = []
    real = nodes.kinematics.load_gltf
    monkeypatch.setattr(nodes.kinematics, "load_gltf", lambda path: parses.append(path) or real(path))
    path = write_gltf(tmp_path)
    graph = Graph(persistent=False)
    graph.add_node("body", "gltf_mesh", {"path": str(path)})
    graph.add_node("anim", "gltf_animation", {"path": str(path)})
    first = graph.pull("body.mesh").points
    graph.pull("anim.pose", 1.0)
    refreshes = graph.refreshes
    for frame, touched in enumerate((path, tmp_path / "strip.bin"), 2):
        os.utime(touched, ns=(2_000_000_000, 2_000_000_000))
        graph.pull("anim.pose", float(frame))  # (a new frame: the animation asks for the document)
        assert graph.pull("body.mesh").points is first
    assert len(parses) == 1 and graph.refreshes == refreshes and graph.compute_counts()["body"] == 1
    data = bytearray((tmp_path / "strip.bin").read_bytes())
    data[0:4] = np.float32(10.0).tobytes()  # the first vertex's x
    (tmp_path / "strip.bin").write_bytes(bytes(data))
    assert graph.pull("body.mesh").points[0, 0] == 10.0 and len(parses) == 2


def test_what_a_node_parsed_of_a_file_is_remembered_only_while_the_cache_holds_it(tmp_path):
    """A slider dragged over a plug that a file's memo depends on makes a memo per value: the
    engine's record of them (to drop when the file changes) keeps only those still cached, and
    an edit of the file is read."""
    path = tmp_path / "number.txt"
    path.write_text("2")
    graph = Graph(persistent=False, cache_bytes=1 << 16)
    graph.add_node("read", "test_scaled_file", {"path": str(path)})
    for k in range(3000):
        graph.set("read.scale", float(k))
        assert graph.pull("read.out") == 2.0 * k
    assert 0 < len(graph._entries["read"].file_memos) < 1000  # (the cache holds about 120 of the 3,000)
    path.write_text("3")
    assert graph.pull("read.out") == 3.0 * 2999


def test_a_file_changed_while_it_is_read_is_not_cached_under_its_old_hash(tmp_path, monkeypatch):
    from tests.engine_nodes import TestFile

    path = tmp_path / "number.txt"
    path.write_text("1.0")
    original = TestFile.compute

    def saved_meanwhile(self, i):
        path.write_text("2.0")  # an editor saves the file after its hash was taken, before it is read
        return original(self, i)

    monkeypatch.setattr(TestFile, "compute", saved_meanwhile)
    graph = Graph()
    graph.add_node("read", "test_file", {"path": str(path)})
    assert graph.pull("read.out") == 2.0
    monkeypatch.setattr(TestFile, "compute", original)
    path.write_text("1.0")  # back to the bytes the first hash was taken of: 2.0 must not come back
    assert graph.pull("read.out") == 1.0


@pytest.mark.parametrize("persistent", [False, True])
def test_a_document_parsed_while_its_file_was_saved_leaves_the_cache(tmp_path, monkeypatch, persistent):
    """A reader that keeps its parsed file in a memo (as the glTF and USD readers do), while an
    editor saves the file between the hash and the parse: the parse belongs to the new bytes,
    so it must not stay under the old bytes' hash, in memory or on disk. Saved back, the old
    bytes give their own number."""
    from rigraph import graph as engine
    from tests.engine_nodes import TestParsedFile

    monkeypatch.setattr(engine, "PERSIST_SECONDS", 0.0)  # every memo is worth a disk entry
    path = tmp_path / "number.txt"
    path.write_text("1.0")
    original = TestParsedFile.compute

    def saved_meanwhile(self, i):
        path.write_text("2.0")
        return original(self, i)

    disk = DiskCache(tmp_path / "cache") if persistent else None
    monkeypatch.setattr(TestParsedFile, "compute", saved_meanwhile)
    graph = Graph(persistent=disk)
    graph.add_node("read", "test_parsed_file", {"path": str(path), "scale": 3.0, "persist": persistent})
    assert graph.pull("read.out") == 6.0
    monkeypatch.setattr(TestParsedFile, "compute", original)
    path.write_text("1.0")
    assert graph.pull("read.out") == 3.0
    if persistent:
        again = Graph(persistent=DiskCache(tmp_path / "cache"))  # another process, the old bytes
        again.add_node("read", "test_parsed_file", {"path": str(path), "scale": 5.0, "persist": True})
        assert again.pull("read.out") == 5.0


def test_a_document_parsed_while_its_file_was_saved_leaves_the_cache_when_the_compute_then_fails(
        tmp_path, monkeypatch):
    """The same save, and then the compute fails (a parse of half-written bytes would): the
    memo it built still leaves the cache, and the node is hashed again at the next pull."""
    from tests.engine_nodes import TestParsedFile

    path = tmp_path / "number.txt"
    path.write_text("1.0")
    original = TestParsedFile.compute

    def saved_then_failed(self, i):
        path.write_text("2.0")
        original(self, i)  # parses and keeps 2.0 under the hash of "1.0"
        raise RuntimeError("the rest of the file did not parse")

    monkeypatch.setattr(TestParsedFile, "compute", saved_then_failed)
    graph = Graph()
    graph.add_node("read", "test_parsed_file", {"path": str(path)})
    with pytest.raises(ComputeError, match="did not parse"):
        graph.pull("read.out")
    monkeypatch.setattr(TestParsedFile, "compute", original)
    path.write_text("1.0")
    assert graph.pull("read.out") == 1.0


def test_memos_of_a_stateful_reader_and_of_an_inspection_reach_the_disk(tmp_path, monkeypatch):
    """A memo built while a stateful node steps to the frame pulled is checked against the file
    after the step and then written to disk, as a compute's is; one built by an inspection is
    written at once."""
    from rigraph import graph as engine

    monkeypatch.setattr(engine, "PERSIST_SECONDS", 0.0)
    path = tmp_path / "number.txt"
    path.write_text("2.0")
    disk = DiskCache(tmp_path / "cache")
    graph = Graph(persistent=disk)
    graph.add_node("sum", "test_parsed_sum", {"path": str(path)})
    assert graph.pull("sum.out", 5.0) == 10.0  # frames 1 to 4 stepped first
    assert disk.writes >= 1
    parses = []
    monkeypatch.setattr("tests.engine_nodes.open", lambda *args, **kwargs: parses.append(args) or open(*args, **kwargs),
                        raising=False)
    again = Graph(persistent=DiskCache(tmp_path / "cache"))
    again.add_node("sum", "test_parsed_sum", {"path": str(path)})
    assert again.pull("sum.out", 3.0) == 6.0 and parses == []  # the parse came from disk
    inspected = Graph(persistent=DiskCache(tmp_path / "other"))
    inspected.add_node("read", "test_parsed_file", {"path": str(path), "persist": True})
    i = inspected.inspection_inputs("read", 1.0)
    assert i.memo("parsed", lambda: 7.0, "path") == 7.0 and inspected.persistent.writes == 0
    inspected.inspection_done("read", i)  # the file left alone meanwhile: to disk
    assert inspected.persistent.writes == 1
    i = inspected.inspection_inputs("read", 1.0)
    i.memo("parsed", lambda: 8.0, "path", shared=True)  # another entry, built...
    path.write_text("9.0")  # ...while the file was saved
    inspected.inspection_done("read", i)
    assert inspected.persistent.writes == 1 and len(i._built) == 1 and i._built[0][0] not in inspected.cache


def test_states_stepped_while_a_file_was_saved_are_not_kept(tmp_path, monkeypatch):
    """A running sum that reads its file at every step, the file saved while it steps from 1
    to 5 and then saved back: the states of the steps after the save belong to no hash, and
    frames 5 and 6 give the old bytes' sums."""
    from tests.engine_nodes import TestReadingSum

    path = tmp_path / "number.txt"
    path.write_text("2.0")
    original = TestReadingSum.compute

    def saved_at_frame_3(self, i, previous):
        if i.context.frame == 3.0:
            path.write_text("5.0")
        return original(self, i, previous)

    monkeypatch.setattr(TestReadingSum, "compute", saved_at_frame_3)
    graph = Graph()
    graph.add_node("sum", "test_reading_sum", {"path": str(path)})
    assert graph.pull("sum.out", 5.0) == 2.0 + 2.0 + 5.0 + 5.0 + 5.0
    monkeypatch.setattr(TestReadingSum, "compute", original)
    path.write_text("2.0")
    assert graph.pull("sum.out", 4.0) == 8.0  # (the steps' outputs were not kept either)
    assert graph.pull("sum.out", 6.0) == 12.0 and graph.pull("sum.out", 5.0) == 10.0


def test_a_memo_a_stateful_step_parsed_from_a_saved_file_leaves_both_caches(tmp_path, monkeypatch):
    """The file saved before the first step of a re-simulation parses it: that parse is dropped,
    never written to disk; the old bytes saved back give their sums, here and in another
    process reading the same disk cache."""
    from rigraph import graph as engine
    from tests.engine_nodes import TestParsedSum

    monkeypatch.setattr(engine, "PERSIST_SECONDS", 0.0)
    path = tmp_path / "number.txt"
    path.write_text("2.0")
    original = TestParsedSum.compute

    def saved_at_frame_1(self, i, previous):
        if i.context.frame == 1.0:
            path.write_text("5.0")  # before the first step parses it
        return original(self, i, previous)

    monkeypatch.setattr(TestParsedSum, "compute", saved_at_frame_1)
    graph = Graph(persistent=DiskCache(tmp_path / "cache"))
    graph.add_node("sum", "test_parsed_sum", {"path": str(path)})
    assert graph.pull("sum.out", 3.0) == 15.0
    monkeypatch.setattr(TestParsedSum, "compute", original)
    path.write_text("2.0")
    assert graph.pull("sum.out", 3.0) == 6.0
    again = Graph(persistent=DiskCache(tmp_path / "cache"))
    again.add_node("sum", "test_parsed_sum", {"path": str(path)})
    assert again.pull("sum.out", 2.0) == 4.0


def test_discard_forgets_a_key_in_whichever_pool_holds_it_and_its_remembered_size():
    cache = MemoryCache(1 << 20, frame_budget=1 << 16, recent_budget=0)
    cache.put(("bind", None), np.zeros(1), nbytes=100)
    cache.put(("frame", 1.0), np.zeros(1), nbytes=100)  # asked for: remembered when it leaves
    cache.put(("frame", 2.0), np.zeros(1), nbytes=100)  # frame 1 leaves the recent pool
    assert ("frame", 1.0) in cache._ghosts
    cache.put(("frame", 1.0), np.zeros(1), nbytes=100)  # asked for again: kept with the frames
    cache.put(("frame", 3.0), np.zeros(1), nbytes=100)  # frame 2 leaves too
    assert ("frame", 1.0) in cache._pools[1] and ("frame", 2.0) in cache._ghosts
    for key in (("bind", None), ("frame", 1.0), ("frame", 2.0), ("frame", 3.0), ("absent", 4.0)):
        cache.discard(key)
        assert key not in cache and key not in cache._ghosts
    assert len(cache) == 0 and cache._bytes == [0, 0, 0] and cache._ghost_bytes == 0 == cache._newest_bytes


def test_a_document_parsed_from_a_file_left_alone_is_kept_on_disk_after_the_compute(tmp_path, monkeypatch):
    from rigraph import graph as engine

    monkeypatch.setattr(engine, "PERSIST_SECONDS", 0.0)
    path = tmp_path / "number.txt"
    path.write_text("4.0")
    graph = Graph(persistent=DiskCache(tmp_path / "cache"))
    graph.add_node("read", "test_parsed_file", {"path": str(path), "persist": True})
    assert graph.pull("read.out") == 4.0
    again = Graph(persistent=DiskCache(tmp_path / "cache"))
    again.add_node("read", "test_parsed_file", {"path": str(path), "scale": 0.5, "persist": True})
    parses = []
    monkeypatch.setattr("tests.engine_nodes.open", lambda *args, **kwargs: parses.append(args) or open(*args, **kwargs),
                        raising=False)
    assert again.pull("read.out") == 2.0 and parses == []  # the parse came from disk
    alone = Graph(persistent=False)
    alone.add_node("read", "test_parsed_file", {"path": str(path)})
    assert alone.pull("read.out") == 4.0 and len(parses) == 1  # (the spy sees a parse)


def test_two_node_types_of_one_name_from_different_modules_are_refused():
    class Imposter(Node):
        """Another test_add."""

        out = Out(float, doc="Nothing.")

    Imposter.__module__ = "someone_elses_plugin"
    with pytest.raises(ValueError, match=r"test_add.*already registered by tests\.engine_nodes\.TestAdd.*someone_elses_plugin"):
        register_node("test_add")(Imposter)


# ----------------------------------------------------------------------------------------------
# Threads


def test_threads_evaluating_while_another_edits_agree_with_a_fresh_graph():
    def make():
        graph = Graph()
        graph.add_node("grid", "test_grid", {"size": 30})
        graph.add_node("clock", "test_clock")
        graph.add_node("lift", "test_lift")
        graph.connect("grid.mesh", "lift.mesh")
        graph.connect("clock.out", "lift.amount")
        graph.add_node("scale", "test_scale", {"factor": 2.0})
        graph.connect("lift.out", "scale.mesh")
        graph.add_node("sum", "test_accumulate")
        graph.connect("clock.out", "sum.x")
        return graph

    graph = make()
    errors = []
    stop = threading.Event()

    def evaluate(seed):
        rng = np.random.default_rng(seed)
        try:
            while not stop.is_set():
                frame = int(rng.integers(1, 60))
                mesh, total = graph.pull_many(["scale.out", "sum.out"], frame)
                factor = mesh.points[1, 0]  # grid x of vertex 1 is 1: this is the factor of this pull
                if factor not in (2.0, 3.0) or not np.all(mesh.points[:, 2] == factor * frame):
                    errors.append(f"half an edit seen at frame {frame}: factor {factor}")
                if total != frame * (frame + 1) / 2:
                    errors.append(f"sum at {frame} is {total}")
        except Exception as error:  # noqa: BLE001 - any failure is the test's news
            errors.append(repr(error))

    def edit():
        try:
            for k in range(201):  # ends where it started: factor 2
                with graph.batch():
                    graph.set("scale.factor", 3.0 if k % 2 else 2.0)
                    graph.set("lift.enabled", True)
        except Exception as error:  # noqa: BLE001
            errors.append(repr(error))

    workers = [threading.Thread(target=evaluate, args=(seed,)) for seed in range(4)]
    for worker in workers:
        worker.start()
    editor = threading.Thread(target=edit)
    editor.start()
    editor.join()
    stop.set()
    for worker in workers:
        worker.join()
    assert not errors, errors[:5]
    fresh = make()
    for frame in (1, 17, 59):
        ours, theirs = graph.pull_many(["scale.out", "sum.out"], frame), fresh.pull_many(["scale.out", "sum.out"], frame)
        assert np.array_equal(ours[0].points, theirs[0].points) and ours[1] == theirs[1]


def test_no_pull_sees_half_a_batch():
    """A batch sets two plugs that must agree (a + b == 0); pulls from other threads check that
    they do. Without the locks this fails within a few hundred batches."""
    graph = Graph()
    for name in ("a", "b", "diff"):
        graph.add_node(name, "test_add")
    graph.connect("a.out", "diff.a")
    graph.connect("b.out", "diff.b")
    errors, stop = [], threading.Event()

    def reader():
        frame = 0
        while not stop.is_set():
            frame += 1
            total = graph.pull("diff.out", frame)
            if total != 0.0:
                errors.append(f"half a batch seen: a + b = {total}")
                return

    def editor():
        for k in range(1, 1500):
            with graph.batch():
                graph.set("a.a", float(k))
                time.sleep(0.0001)  # let other threads run mid-batch: they must wait
                graph.set("b.a", float(-k))

    readers = [threading.Thread(target=reader) for _ in range(3)]
    for thread in readers:
        thread.start()
    writer = threading.Thread(target=editor)
    writer.start()
    writer.join()
    stop.set()
    for thread in readers:
        thread.join()
    assert not errors, errors


def test_a_compute_cannot_edit_its_own_graph():
    graph = Graph()

    @register_node("test_meddler")
    class Meddler(Node):
        """Edits the graph it runs in."""

        out = Out(float, doc="Nothing.")

        def compute(self, i):
            graph.set("other.a", 1.0)
            return {"out": 0.0}

    graph.add_node("other", "test_add")
    graph.add_node("meddler", "test_meddler")
    with pytest.raises(rigraph.ComputeError, match="cannot be edited from inside one of its own computes"):
        graph.pull("meddler.out")


# ----------------------------------------------------------------------------------------------
# Memory cache and persistent cache


def test_memory_cache_keeps_within_its_budget_least_recently_used_first():
    cache = MemoryCache(1000 + 3 * ENTRY_OVERHEAD)  # room for three entries of 300 bytes
    for k in range(5):
        cache.put(k, np.zeros(10), nbytes=300)
    assert len(cache) == 3 and cache.nbytes <= cache.budget and 0 not in cache and 4 in cache
    cache.get(2)  # recently used: stays
    cache.put(5, np.zeros(10), nbytes=300)
    assert 2 in cache and 3 not in cache


SCRIPT = textwrap.dedent("""\
    import json, sys
    sys.path.insert(0, {root!r})
    from rigraph import Graph
    from tests.engine_nodes import TestAdd, TestClock, TestSlowSquare
    graph = Graph(persistent=True)  # the folder RIGRAPH_CACHE names
    graph.add_node("slow", TestSlowSquare, {{"x": float(sys.argv[1])}})
    graph.add_node("clock", TestClock)
    graph.add_node("after", TestAdd)
    graph.connect("slow.out", "after.a")
    graph.connect("clock.out", "after.b")
    values = [graph.pull("after.out", frame) for frame in (1, 2)]
    print(json.dumps({{"values": values, "computed": graph.compute_counts()["slow"],
                      "read": graph.read_counts()["slow"]}}))
    """)


def slow_graph(folder, x=3.0):
    from tests.engine_nodes import TestAdd, TestClock, TestSlowSquare

    graph = Graph(persistent=DiskCache(folder))
    graph.add_node("slow", TestSlowSquare, {"x": x})
    graph.add_node("clock", TestClock)
    graph.add_node("after", TestAdd)
    graph.connect("slow.out", "after.a")
    graph.connect("clock.out", "after.b")
    return graph


def outcome(graph):
    values = [graph.pull("after.out", frame) for frame in (1, 2)]
    return {"values": values, "computed": graph.compute_counts()["slow"], "read": graph.read_counts()["slow"]}


def start_process(tmp_path, folder, x=3.0):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT.format(root=str(ROOT)))
    env = dict(os.environ, RIGRAPH_CACHE=str(folder))
    return subprocess.Popen([sys.executable, str(script), str(x)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def finish(process):
    import json

    out, err = process.communicate()
    assert process.returncode == 0, err
    return json.loads(out)


def test_a_second_process_reads_bind_time_results_and_an_edit_misses(tmp_path):
    folder = tmp_path / "cache"
    assert finish(start_process(tmp_path, folder)) == {"values": [10.0, 11.0], "computed": 1, "read": 0}
    assert finish(start_process(tmp_path, folder)) == {"values": [10.0, 11.0], "computed": 0, "read": 1}
    assert outcome(slow_graph(folder, 4.0)) == {"values": [17.0, 18.0], "computed": 1, "read": 0}
    assert outcome(slow_graph(folder, 3.0)) == {"values": [10.0, 11.0], "computed": 0, "read": 1}


def test_a_corrupt_or_truncated_entry_is_ignored_and_rewritten(tmp_path):
    folder = tmp_path / "cache"
    outcome(slow_graph(folder))
    (entry,) = folder.glob("*/*.pkl")
    data = entry.read_bytes()
    middle = len(data) // 2
    flipped = data[:middle] + bytes([data[middle] ^ 0x10]) + data[middle + 1:]  # one bit of the payload
    for broken in (data[: len(data) // 2], data[:-5] + b"xxxxx", b"", b"RIGRAPH-CACHE-1\n" + bytes(40),
                   b"RIGRAPH-CACHE-2\n" + bytes(40), flipped):
        entry.write_bytes(broken)
        assert outcome(slow_graph(folder)) == {"values": [10.0, 11.0], "computed": 1, "read": 0}
        assert entry.read_bytes() == data  # rewritten
    assert outcome(slow_graph(folder))["read"] == 1


def test_two_processes_filling_one_cache_at_once(tmp_path):
    folder = tmp_path / "cache"
    running = [start_process(tmp_path, folder) for _ in range(2)]
    assert all(finish(process)["values"] == [10.0, 11.0] for process in running)
    assert len(list(folder.glob("*/*.pkl"))) == 1 and not list(folder.glob("*/.*.tmp"))
    assert outcome(slow_graph(folder))["read"] == 1


def test_a_file_change_misses_the_persistent_cache(tmp_path):
    from tests.engine_nodes import TestFile

    path = tmp_path / "number.txt"
    path.write_text("2.5")
    folder = tmp_path / "cache"

    def graph():
        made = Graph(persistent=DiskCache(folder))
        made.add_node("read", TestFile, {"path": str(path)})
        made.add_node("slow", "test_slow_square")
        made.connect("read.out", "slow.x")
        return made

    first = graph()
    assert first.pull("slow.out") == 6.25
    again = graph()
    assert again.pull("slow.out") == 6.25 and again.compute_counts()["slow"] == 0
    path.write_text("3.0")
    changed = graph()
    assert changed.pull("slow.out") == 9.0 and changed.compute_counts()["slow"] == 1


def test_disk_cache_prunes_the_least_recently_used_entries(tmp_path):
    cache = DiskCache(tmp_path, max_bytes=10_000)
    for k in range(8):
        assert cache.put(f"{k:032x}", np.zeros(300))
        os.utime(cache.path(f"{k:032x}"), (1000 + k, 1000 + k))
    cache.prune()
    kept = sorted(path.stem for path, _, _ in cache.entries())
    assert sum(size for _, size, _ in cache.entries()) <= 10_000
    assert kept == [f"{k:032x}" for k in range(8)][-len(kept):]


@dataclass(frozen=True)
class _BindLike:
    """A node library's bind value: arrays in fields, a tuple and a mapping of them."""

    weights: np.ndarray
    rows: tuple
    named: dict

    table = np.zeros(3)  # the class's own: never frozen by reading a value back


class _Slotted:
    __slots__ = ("array",)

    def __init__(self, array):
        self.array = array


def test_values_read_back_from_the_disk_cache_hold_only_read_only_arrays(tmp_path):
    """Unpickling restores a dataclass's fields without its __post_init__: the arrays of a
    bind value read from disk were writable, so readonly() copied them into every frame's mesh
    that a resculptor gave them to, and the cache counted those copies as the bind's."""
    from rigraph.cache import value_nbytes
    from rigraph.values import is_frozen

    count = 500
    cache = DiskCache(tmp_path)
    weights = np.linspace(0.0, 1.0, count)
    shared = [np.zeros(2)]
    cyclic = {"v": np.arange(4)}
    cyclic["itself"] = cyclic
    deep = np.full(2, 7.0)
    for _ in range(40):
        deep = [deep]
    assert cache.put("ab" * 16, _BindLike(weights, (np.ones(3), shared, shared, deep, _BindLike, _Slotted(np.ones(2))),
                                          cyclic))
    read = cache.get("ab" * 16)
    nested = read.rows[3]
    while isinstance(nested, list):
        nested = nested[0]
    arrays = [read.weights, read.rows[0], read.rows[1][0], read.named["v"], nested, read.rows[5].array]
    assert _BindLike.table.flags.writeable
    assert all(is_frozen(array) for array in arrays) and np.array_equal(read.weights, weights)
    assert read.rows[4] is _BindLike and read.named["itself"] is read.named  # (a class it names: left alone)
    mesh = Mesh(np.zeros((count, 3)), np.zeros((0, 3), np.int64))
    MemoryCache(1 << 20).put(("bind mesh", None), mesh)
    painted = mesh.with_bind_primvars(weights=read.weights)
    assert painted.primvars["weights"] is read.weights  # shared, not copied
    assert value_nbytes(painted.with_points(np.ones((count, 3)))) == value_nbytes(np.ones((count, 3)))
    writable = np.linspace(0.0, 1.0, count)  # an array its owner may still write: copied, so counted
    copied = mesh.with_bind_primvars(weights=writable)
    assert copied.primvars["weights"] is not writable
    assert value_nbytes(copied) == value_nbytes(copied.points) + value_nbytes(copied.primvars["weights"], 2)


def test_a_value_that_cannot_be_hashed_by_content_says_what_it_is():
    from rigraph.hashing import value_digest

    class Opaque:
        def __reduce__(self):
            raise TypeError("no")

    with pytest.raises(TypeError, match="Opaque value cannot be hashed by content"):
        value_digest([1.0, Opaque()])
    assert value_digest({"b": [1, 2.0], "a": "x"}) == value_digest({"a": "x", "b": [1, 2.0]})
    assert value_digest(1) != value_digest(1.0) and value_digest([1]) != value_digest((1,))


def _generic_nbytes(value):
    """value_nbytes as it estimates a dataclass without a fast path of its own."""
    from rigraph.cache import value_nbytes

    return 64 + sum(value_nbytes(getattr(value, name), 1) for name in type(value).__dataclass_fields__)


def test_frames_of_a_mesh_made_every_frame_stay_within_the_frame_budget():
    """A reader that makes a new mesh every frame (its own faces and primvars: a mesh sequence)
    under a deformer: the deformed meshes kept with the frames hold their sources' faces and
    primvars, which must be counted, so the memory the kept frames hold stays near the budget."""
    from tests.engine_nodes import held_bytes

    for frames, kept in ((60, 0), (20, 20)):  # 60 frames do not fit the budget, 20 do
        graph = Graph(cache_bytes=100_000_000, frame_cache_bytes=1_000_000)
        graph.cache.recent_budget = 50_000
        graph.add_node("sequence", "test_sequence", {"size": 20})  # about 37 kB a frame
        graph.add_node("lift", "test_lift", {"amount": 0.5})
        graph.connect("sequence.mesh", "lift.mesh")
        for _ in range(3):  # from the third pass a loop that fits plays from the frames kept
            for frame in range(1, frames + 1):
                graph.pull("lift.out", float(frame))
        cache = graph.cache
        assert len(cache._pools[1]) >= kept
        held = held_bytes(value for pool in cache._pools[1:] for value, *_ in pool.values())
        assert held <= 1.1 * cache.frame_budget, (frames, held)


def test_meshes_and_curves_made_by_with_points_share_what_did_not_change_and_are_estimated_alike():
    from rigraph.cache import value_nbytes
    from rigraph.values import Curve

    mesh = Mesh(np.random.default_rng(0).random((50, 3)), np.zeros((20, 3), np.int64),
                {"weights": np.ones(50), "st": np.zeros((50, 2))}, "body", {"up_axis": "Y"})
    unestimated = mesh.with_points(np.ones((50, 3)))  # made before its source was estimated
    every_frame = Mesh(mesh.points, mesh.faces, dict(mesh.primvars))  # never kept as a bind-time value
    assert value_nbytes(every_frame) == _generic_nbytes(every_frame)
    MemoryCache(1 << 20).put(("bind mesh", None), mesh)  # kept as a bind-time value: estimated, marked
    assert value_nbytes(mesh) == _generic_nbytes(mesh)
    made_every_frame = every_frame.with_points(np.ones((50, 3))).with_primvars(extra=np.ones(50))
    assert value_nbytes(made_every_frame) == _generic_nbytes(made_every_frame)  # its source leaves with it
    mine = np.ones((50, 3))
    moved = mesh.with_points(mine)
    mine[0, 0] = 7.0  # the caller's array stays the caller's: the mesh took a read-only copy
    assert moved.points[0, 0] == 1.0 and not moved.points.flags.writeable
    assert moved.faces is mesh.faces and moved.primvars is mesh.primvars and moved.metadata is mesh.metadata
    assert moved.name == "body" and moved.vertex_count == 50
    painted = moved.with_primvars(weights=np.zeros(50, np.float32), extra=np.ones((50, 4)))
    assert set(painted.primvars) == {"weights", "st", "extra"} and painted.points is moved.points
    assert painted.primvars["weights"].dtype == np.float32 and not painted.primvars["extra"].flags.writeable
    assert set(moved.primvars) == {"weights", "st"} and moved.primvars["weights"].dtype == np.float64
    # What a mesh made from the estimated one adds: its points and the primvars it does not
    # share (its faces, its other primvars, its name and metadata are counted with the first).
    for value in (moved, moved.with_points(np.zeros((50, 3), np.float32)), painted,
                  painted.with_points(np.ones((50, 3))), mesh.with_primvars(st=np.zeros((50, 2)))):
        own = [p for p in value.primvars.values() if not any(p is q for q in mesh.primvars.values())]
        assert value_nbytes(value) == value_nbytes(value.points) + sum(value_nbytes(p) for p in own)
    assert value_nbytes(unestimated) == _generic_nbytes(unestimated)  # whole: it shares nothing counted
    again = unestimated.with_points(np.zeros((50, 3)))  # its source never kept as a bind-time value
    assert value_nbytes(again) == _generic_nbytes(again)
    weights = readonly(np.ones(50))  # a bind's array, given to every frame's mesh
    for source in (moved, again):
        tagged = source.with_bind_primvars(bound=weights).with_points(np.ones((50, 3)))
        assert value_nbytes(tagged) == value_nbytes(source.with_points(np.ones((50, 3))))  # the bind counts it
        assert tagged.primvars["bound"] is weights
    for given in (np.zeros((50, 3), np.float32), np.zeros((50, 3), np.int32), np.zeros((50, 3), ">f8")):
        converted = mesh.with_points(given)
        assert converted.points.dtype == np.float64 and converted.points.dtype.isnative
        assert not converted.points.flags.writeable
    base = np.zeros((50, 3))
    view = base[:]
    view.flags.writeable = False
    shared = mesh.with_points(view)
    base[1, 1] = 5.0  # a read-only view of an array someone still writes is copied too
    assert shared.points[1, 1] == 0.0 and base.flags.writeable
    with pytest.raises(ValueError, match="new points have shape"):
        mesh.with_points(np.zeros((49, 3)))
    curve = Curve(np.zeros((5, 3)), 3)
    bent = curve.with_points(np.ones((5, 3)))
    assert bent.degree == 3 and not bent.points.flags.writeable and np.all(bent.points == 1.0)
    assert value_nbytes(bent) == _generic_nbytes(bent) == value_nbytes(curve)
    theirs = np.full((5, 3), 2.0)
    taken = curve.with_points(theirs)
    theirs[0, 0] = 9.0
    assert taken.points[0, 0] == 2.0 and theirs.flags.writeable and not taken.points.flags.writeable
    assert curve.with_points(np.ones((5, 3), np.float32)).points.dtype == np.float64
    with pytest.raises(ValueError, match="new curve points have shape"):
        curve.with_points(np.zeros((4, 3)))


def test_a_frame_made_from_a_kept_mesh_made_from_another_adds_only_its_points():
    """A bind-time deformer's output (its inputs all bind-time: kept with the reader's mesh)
    holds its own primvar; the meshes made from it every frame share it and add their points."""
    from rigraph.cache import value_nbytes

    count = 1000
    cache = MemoryCache(1 << 30)
    read = Mesh(np.random.default_rng(0).random((count, 3)), np.zeros((2 * count, 3), np.int64))
    cache.put(("reader", None), read)
    bound = read.with_points(read.points + 1.0).with_primvars(rest_normals=np.ones((count, 3)))
    cache.put(("bind-time deformer", None), bound)
    assert value_nbytes(bound) == value_nbytes(bound.points) + value_nbytes(bound.primvars["rest_normals"])
    for frame in (bound.with_points(bound.points * 2.0), bound.with_points(bound.points * 2.0).with_points(bound.points)):
        assert value_nbytes(frame) == value_nbytes(frame.points)
    painted = bound.with_points(bound.points * 2.0).with_primvars(weights=np.ones(count))
    assert value_nbytes(painted) == value_nbytes(painted.points) + value_nbytes(painted.primvars["weights"])


def test_a_poses_size_estimate_counts_its_arrays_and_about_its_names():
    from nodes.values import Pose
    from rigraph.cache import value_nbytes

    names = tuple(f"mixamorig:LeftHandIndex{k}" for k in range(60))
    matrices = np.tile(np.eye(4), (60, 1, 1))
    bare, bound = Pose(names, matrices), Pose(names, matrices, matrices)
    assert value_nbytes(bound) - value_nbytes(bare) == matrices.nbytes + 112
    assert value_nbytes(Pose(names, np.tile(np.eye(4), (61, 1, 1))[:60])) == value_nbytes(bare)
    for pose in (bare, bound, Pose(names[:3], matrices[:3])):
        generic = _generic_nbytes(pose)
        assert 0.8 * generic <= value_nbytes(pose) <= 1.25 * generic, (value_nbytes(pose), generic)


def test_is_frozen_looks_through_views_to_the_memory_they_share():
    from rigraph.values import frozen, is_frozen

    base = np.zeros(4)
    view = base[:2]
    view.flags.writeable = False
    assert not is_frozen(base) and not is_frozen(view)  # its base can still be written
    assert is_frozen(frozen(np.zeros(4))) and not is_frozen([0.0]) and not is_frozen(None)
