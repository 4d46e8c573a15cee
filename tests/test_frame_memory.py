"""What the cache keeps of a frame, and that no value anyone holds ever changes: the per-frame
kernels hand over fresh read-only arrays, and a pull's intermediate meshes are transient (a
small pool of recent values, so their memory is reused while it is warm) and what is asked for
again after it left is kept with the frames around it."""
import numpy as np
import pytest

import rigraph
import tests.engine_nodes  # noqa: F401  (registers the test node types)
from rigraph import Graph
from rigraph.cache import MISSING, MemoryCache
from tests.test_resculptor_rig import TUBE

RIG = """
rigraph: 1
name: frames
nodes:
  arm: {type: arm_character, params: {rings: 40, segments: 16}}
  anim:
    type: pose
    inputs: {skeleton: arm.skeleton}
    params: {keyframes: {elbow: {rotate: [[1, [0, 0, 0]], [30, [0, 0, 90]]]}}}
  lifted:
    type: curve_sculpt
    inputs: {curve: arm.bicep_curve}
    params: {offsets: {keys: [[1, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]],
                              [30, [[0, 0, 0], [0, 0.02, 0], [0, 0.03, 0], [0, 0.02, 0], [0, 0, 0]]]]}}
stacks:
  body:
    mesh: arm.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: dual_quaternion}}
      - bicep:
          type: resculptor
          inputs: {curve: arm.bicep_curve}
          methods: [{type: curve_relax, params: {iterations: 2}}]
          params: {falloff_distance: 0.15, volume_distance: 0.12}
      - bicep_wire: {type: wire, inputs: {curve: lifted.out, base: arm.bicep_curve}, params: {dropoff_distance: 0.1}}
      - mush: {type: delta_mush, params: {iterations: 4}}
outputs: {mesh: body.out}
"""
PLUGS = ["body.out", "skin.out", "bicep/apply.out", "bicep_wire/apply.out", "bicep/wrap.out"]


def held(values):
    """Copies of every array the values hold (points of meshes, control points of curves)."""
    return [np.array(value.points) for value in values]


def test_values_pulled_at_a_frame_never_change_after_later_frames():
    rig = rigraph.loads(RIG, persistent=False)
    values = [rig.pull(plug, 5.0) for plug in PLUGS]  # the output and intermediates, kept by us
    copies = held(values)
    assert all(not value.points.flags.writeable for value in values)
    for frame in range(6, 21):
        rig.evaluate(frame)
    for plug, value, copy in zip(PLUGS, values, copies):
        assert np.array_equal(value.points, copy), plug
    # and frame 5 again, from the cache or recomputed, gives the very same numbers
    fresh = rigraph.loads(RIG, persistent=False)
    for plug, value in zip(PLUGS, values):
        assert np.array_equal(rig.pull(plug, 5.0).points, value.points), plug
        assert np.array_equal(fresh.pull(plug, 5.0).points, value.points), plug


def test_a_frame_played_once_stays_recent_and_one_asked_for_again_after_it_left_is_kept():
    rig = rigraph.loads(RIG, persistent=False)
    graph = rig.graph
    cache = graph.cache
    rig.evaluate(5)
    output = (graph._entries["mush/apply"].digests["out"], 5.0)
    resculpted = (graph._entries["bicep/apply"].digests["out"], 5.0)  # the wire below copies it
    assert output in cache._pools[2] and resculpted in cache._pools[2] and not cache._pools[1]
    counts = graph.compute_counts()
    rig.pull("bicep/apply.out", 5.0)  # still there: no compute, and not promoted by a second look
    assert graph.compute_counts() == counts and resculpted in cache._pools[2] and not cache._pools[1]
    cache.recent_budget = 1  # only the frame put last stays recent
    rig.evaluate(6)
    assert output not in cache and output in cache._ghosts
    assert {key[1] for key in cache._pools[2]} == {6.0}
    rig.evaluate(5)  # asked for again after it left: computed once more, then kept
    assert graph.compute_counts()["mush/apply"] == counts["mush/apply"] + 2
    assert output in cache._pools[1] and output not in cache._ghosts
    for frame in range(7, 12):
        rig.evaluate(frame)
    counts = graph.compute_counts()
    rig.evaluate(5)
    assert graph.compute_counts() == counts


def test_played_frames_pass_through_the_recent_pool_and_a_second_pass_keeps_them():
    graph = Graph(cache_bytes=100_000, frame_cache_bytes=40_000)  # 38 frames of 3 values: about 30 kB
    graph.cache.recent_budget = 1_000  # about three of these values
    graph.add_node("clock", "test_clock")
    graph.add_node("a", "test_add", {"b": 1.0})
    graph.add_node("b", "test_add", {"b": 2.0})
    graph.connect("clock.out", "a.a")
    graph.connect("a.out", "b.a")
    for frame in range(1, 40):
        assert graph.pull("b.out", frame) == frame + 3.0
        older = sum(entry[1] for key, entry in graph.cache._pools[2].items() if key[1] != frame)
        assert older <= 1_000  # the recent budget counts the frames before the one put last
    assert not graph.cache._pools[1]  # played once: nothing kept beyond the recent frames
    counts = graph.compute_counts()
    assert graph.pull("b.out", 39) == 42.0 and graph.compute_counts() == counts  # the frame just played
    for frame in range(1, 39):  # scrubbing back: each frame computed once more, then kept
        assert graph.pull("b.out", frame) == frame + 3.0
    assert graph.compute_counts()["b"] == counts["b"] + 38
    kept = {key[1] for key in graph.cache._pools[1]}
    assert kept == set(map(float, range(1, 39)))
    counts = graph.compute_counts()
    for frame in range(1, 39):
        assert graph.pull("b.out", frame) == frame + 3.0
    assert graph.compute_counts() == counts


def test_memory_cache_recent_pool_and_ghosts():
    from rigraph.cache import ENTRY_OVERHEAD

    size = lambda nbytes: nbytes - ENTRY_OVERHEAD  # noqa: E731  (what to ask for an entry of nbytes)
    cache = MemoryCache(10_000, frame_budget=1_000, recent_budget=400)
    for frame in range(4):  # the frame put last, and two frames before it, fit the recent pool
        cache.put(("t", frame), np.zeros(1), nbytes=size(190))
        cache.put(("in", frame), np.zeros(1), nbytes=size(10), transient=True)  # an intermediate
    assert list(cache._pools[2]) == [(name, frame) for frame in (1, 2, 3) for name in ("t", "in")]
    assert not cache._pools[1] and cache._bytes[2] == 600 and cache._newest_bytes == 200
    assert list(cache._ghosts) == [("t", 0)]  # the intermediates are not remembered
    assert cache.get(("t", 2)) is not MISSING and ("t", 2) in cache._pools[2]  # a hit does not promote
    cache.put(("t", 0), np.zeros(1), nbytes=size(190))  # back after it left: kept
    assert ("t", 0) in cache._pools[1] and ("t", 0) not in cache._ghosts
    # frame 3 is no longer the one put last: the recent pool keeps 400 bytes of frames 1 to 3,
    # the oldest out first ((t, 2) was refreshed)
    assert list(cache._pools[2]) == [("in", 2), ("t", 3), ("in", 3), ("t", 2)] and cache._newest_bytes == 0
    assert list(cache._ghosts) == [("t", 1)]
    cache.put(("t", 0), np.zeros(1), nbytes=size(190))  # and put again, it stays kept (one entry per key)
    assert ("t", 0) in cache._pools[1] and cache._bytes[1] == 190
    cache.put(("in", 4), np.zeros(1), nbytes=size(10), transient=True)
    cache.keep(("in", 4))  # asked for after all: remembered when it leaves
    cache.put(("t", 5), np.zeros(1), nbytes=size(395))
    cache.put(("t", 6), np.zeros(1), nbytes=size(10))  # frame 5 now counts: 4 and the ones before leave
    assert list(cache._pools[2]) == [("t", 5), ("t", 6)]
    assert {("in", 4), ("t", 3), ("t", 2)} <= set(cache._ghosts) and ("in", 3) not in cache._ghosts
    cache.put(("big", 7), np.zeros(1), nbytes=size(700))  # the frame put last: however big, it stays
    assert list(cache._pools[2]) == [("t", 6), ("big", 7)] and cache._bytes[1] + cache._bytes[2] <= 1_000
    cache.put(("bind", None), np.zeros(1), nbytes=size(9_000))  # bind-time values are never recent
    assert ("bind", None) in cache._pools[0] and ("big", 7) in cache._pools[2]
    # the values of the frame put last stay, however big; the next frame's push them out
    cache = MemoryCache(10_000, frame_budget=2_000, recent_budget=300)
    cache.put(("kept", 1), np.zeros(1), nbytes=size(100))
    cache.put(("x", 2), np.zeros(1), nbytes=size(350))
    cache.put(("y", 3), np.zeros(1), nbytes=size(10))
    cache.put(("kept", 1), np.zeros(1), nbytes=size(100))
    assert list(cache._pools[1]) == [("kept", 1)] and list(cache._pools[2]) == [("y", 3)]
    for name in ("a", "b", "c"):
        cache.put((name, 5), np.zeros(1), nbytes=size(300))
    assert list(cache._pools[2]) == [("y", 3), ("a", 5), ("b", 5), ("c", 5)] and cache._newest_bytes == 900
    cache.put(("d", 6), np.zeros(1), nbytes=size(300))
    assert list(cache._pools[2]) == [("c", 5), ("d", 6)] and {("a", 5), ("b", 5)} <= set(cache._ghosts)
    cache.put(("e", 7), np.zeros(1), nbytes=size(1_950))  # the frame pool's pressure takes the kept ones
    assert list(cache._pools[2]) == [("e", 7)] and not cache._pools[1]
    cache.put(("huge", 8), np.zeros(1), nbytes=size(2_001))  # bigger than the frame budget: not kept
    assert ("huge", 8) not in cache and ("e", 7) in cache
    taken = cache.take(("e", 7))  # taken out (a deformer writes into it): counted out
    assert taken[1] == 1_950 and cache._bytes[2] == 0 and cache._newest_bytes == 0
    # under the frame budget's pressure, an older frame's value refreshed after the newest
    # frame's still leaves before them (they move last as they are met)
    spare = MemoryCache(10_000, frame_budget=1_000, recent_budget=1_000)
    spare.put(("x", 2), np.zeros(1), nbytes=size(300))
    spare.put(("a", 5), np.zeros(1), nbytes=size(300))
    assert spare.get(("x", 2)) is not MISSING
    spare.put(("b", 5), np.zeros(1), nbytes=size(300))
    spare.put(("c", 5), np.zeros(1), nbytes=size(300))
    assert list(spare._pools[2]) == [("b", 5), ("c", 5), ("a", 5)] and list(spare._ghosts) == [("x", 2)]
    # under the frame budget's pressure, the kept frames leave before the values a pull asked
    # for at the frame put last, and the value just put last of all
    pressed = MemoryCache(10_000, frame_budget=1_000, recent_budget=0)
    pressed.put(("old", 1), np.zeros(1), nbytes=size(400))
    pressed.put(("x", 2), np.zeros(1), nbytes=size(10))  # (old, 1) leaves the recent pool
    pressed.put(("old", 1), np.zeros(1), nbytes=size(400))  # and is kept
    pressed.put(("p", 7), np.zeros(1), nbytes=size(400))
    pressed.put(("q", 7), np.zeros(1), nbytes=size(400))
    assert ("old", 1) not in pressed and ("p", 7) in pressed and ("q", 7) in pressed
    pressed.put(("k", 7), np.zeros(1), nbytes=size(300), transient=True)
    assert ("k", 7) not in pressed and ("p", 7) in pressed  # an intermediate: the first to go
    pressed.put(("k", 5), np.zeros(1), nbytes=size(600))
    pressed.put(("y", 6), np.zeros(1), nbytes=size(10))  # (k, 5) leaves, remembered
    pressed.put(("a", 5), np.zeros(1), nbytes=size(600))
    pressed.put(("k", 5), np.zeros(1), nbytes=size(600))  # kept, and (a, 5) of its frame makes room
    assert ("k", 5) in pressed._pools[1] and ("a", 5) not in pressed
    # taken and given back (a refused in-place grant): where it was, as it was
    back = MemoryCache(10_000, frame_budget=2_000, recent_budget=1_000)
    back.put(("v", 1), np.zeros(1), nbytes=size(100))
    back.restore(("v", 1), back.take(("v", 1)))
    assert back._pools[2][("v", 1)][2] is True  # still asked for: remembered when it leaves
    back.put(("w", 2), np.zeros(1), nbytes=size(100))
    entry = back.take(("v", 1))
    back.put(("v", 1), np.zeros(1), nbytes=size(100))  # put again meanwhile, and pushed out
    back.put(("x", 3), np.zeros(1), nbytes=size(1_950))
    assert ("v", 1) in back._ghosts
    back.take(("x", 3))  # (room for it)
    back.restore(("v", 1), entry)  # an older frame's value now: counted with the older ones
    assert ("v", 1) not in back._ghosts and back._pools[2][("v", 1)][3] != back._generation
    assert back._bytes[1] + back._bytes[2] <= 2_000  # and room was made for it
    back.put(("y", 4), np.zeros(1), nbytes=size(100))
    entry = back.take(("y", 4))
    back.put(("z", 4), np.zeros(1), nbytes=size(100))  # (the same frame: the frame put last)
    back.restore(("y", 4), entry)
    assert back._pools[2][("y", 4)][3] == back._generation
    # over the total budget the per-frame values leave before what was bound once
    total = MemoryCache(3_000, frame_budget=3_000, recent_budget=3_000)
    total.put(("bound", None), np.zeros(1), nbytes=size(1_000))
    for frame in range(10):
        total.put(("f", frame), np.zeros(1), nbytes=size(1_500))
    assert ("bound", None) in total and total.nbytes <= 3_000
    cache.GHOSTS = 3  # only the last few keys are remembered
    for frame in range(10, 20):
        cache.put(("g", frame), np.zeros(1), nbytes=size(300))
    assert list(cache._ghosts) == [("g", 15), ("g", 16), ("g", 17)]  # (18 and 19 are recent)
    cache.clear()
    assert not cache._ghosts and len(cache) == 0 and cache.nbytes == 0 and cache._newest_bytes == 0


def test_a_frame_of_many_values_over_the_recent_budget_costs_no_more_a_put():
    """The values of the frame put last are not counted against the recent budget, so putting
    them never walks them again (it did once: each put moved all of them to the end)."""
    from collections import OrderedDict

    class Counted(OrderedDict):
        pops = 0

        def popitem(self, last=True):
            Counted.pops += 1
            return super().popitem(last)

    cache = MemoryCache(1 << 30)
    cache._pools = cache._pools[:2] + (Counted(),)
    for frame in range(1, 6):
        cache.put(("big", frame), np.zeros(1), nbytes=10 << 20)  # more than the recent budget alone
        for k in range(400):
            cache.put((k, frame), 1.0, transient=True)
    assert Counted.pops <= 4 * 401  # each value leaves once at most, and none is moved instead
    assert cache._bytes[2] - cache._newest_bytes <= cache.recent_budget and cache._newest_bytes > 10 << 20
    # the same with the kept frames filling the frame budget (a loop played twice): each put
    # makes room by dropping what it must, not by walking the frame's other values
    cache = MemoryCache(1 << 30, frame_budget=40_000_000)
    cache._pools = cache._pools[:2] + (Counted(),)
    for _ in range(2):
        for frame in range(1_950):
            cache.put((b"loop", float(frame)), np.zeros(1), nbytes=20_000)
    assert cache._bytes[1] > 30_000_000
    Counted.pops = 0
    for frame in range(2_000, 2_004):
        for k in range(1_600):
            cache.put((k, float(frame)), np.zeros(1), nbytes=10_000)
            cache.put((k, -1, float(frame)), np.zeros(1), nbytes=100, transient=True)
    assert Counted.pops <= 2 * 4 * 1_600 * 2


def test_a_deformer_passing_through_is_kept_under_its_inputs_key():
    """A deformer whose envelope is connected (0 here) hands out its input's value, held under
    the input's key: asked for again after later frames pushed it out, it is computed once more
    and kept, so that the frames of another stack do not push it out again."""
    graph = Graph(cache_bytes=40_000_000, frame_cache_bytes=20_000_000)
    graph.cache.recent_budget = 200_000  # two or three of these meshes; the frame pool holds them all
    graph.add_node("grid", "test_grid", {"size": 40})
    graph.add_node("clock", "test_clock")
    graph.add_node("lift", "test_lift")
    graph.connect("grid.mesh", "lift.mesh")
    graph.connect("clock.out", "lift.amount")
    graph.add_node("zero", "test_add", {"a": 0.0, "b": 0.0})
    graph.add_node("scale", "test_scale", {"factor": 2.0})
    graph.connect("lift.out", "scale.mesh")
    graph.connect("zero.out", "scale.envelope")
    graph.add_node("other", "test_lift")  # a second stack whose frames fill the recent pool
    graph.connect("grid.mesh", "other.mesh")
    graph.connect("clock.out", "other.amount")
    graph.add_node("other_scale", "test_scale", {"factor": 3.0})
    graph.connect("other.out", "other_scale.mesh")
    first = graph.pull("scale.out", 1.0)
    held_under = (graph._entries["lift"].digests["out"], 1.0)
    assert held_under in graph.cache._pools[2]
    for frame in range(2, 30):
        graph.pull("other_scale.out", float(frame))
    assert held_under in graph.cache._ghosts
    assert np.array_equal(graph.pull("scale.out", 1.0).points, first.points)
    assert held_under in graph.cache._pools[1]
    for frame in range(30, 60):
        graph.pull("other_scale.out", float(frame))
    counts = graph.compute_counts()
    assert np.array_equal(graph.pull("scale.out", 1.0).points, first.points)
    assert graph.compute_counts() == counts  # from the cache: nothing recomputed


# ------------------------------------------------------------------------------------------------
# A run of resculptors passing one buffer along (rigraph.graph.working_points)

# test_resculptor_rig's tube (two resculptors wrapped onto their input) and a third, wrapped onto
# the skin, in arclength mode
RUN = TUBE.replace("outputs:", """      - slide:
          type: resculptor
          inputs: {curve: back.out}
          methods: [{type: curve_linearize, params: {amount: 0.3}}]
          params: {falloff_distance: 0.15, volume_distance: 0.12, parameterization: arclength}
outputs:""")
RUN_PLUGS = ["body.out", "skin.out", "first/apply.out", "second/apply.out", "second/wrap.out", "slide/wrap.out"]


def copied_run(monkeypatch):
    """The RUN rig with every apply copying its input (no deformer works in place)."""
    from nodes.resculpt_nodes import ResculptorApply

    monkeypatch.setattr(ResculptorApply, "works_in_place", None)
    return rigraph.loads(RUN, persistent=False)


def test_a_run_of_resculptors_in_one_buffer_gives_the_copies_results_bit_for_bit(monkeypatch):
    import gc

    rig = rigraph.loads(RUN, persistent=False)
    ours = {1: rig.evaluate(1)["mesh"].points}
    # (numba compiling on a cold cache leaves garbage holding frame 1's meshes: those copy)
    gc.collect()
    reused = rig.graph.buffers_reused
    ours.update({frame: rig.evaluate(frame)["mesh"].points for frame in range(2, 13)})
    # first writes into the skin's output once slide's wrap, which reads it too, has run; second
    # and slide write into that buffer
    assert rig.graph.buffers_reused - reused == 3 * 11
    reference = copied_run(monkeypatch)
    for frame, points in ours.items():
        assert np.array_equal(points, reference.evaluate(frame)["mesh"].points), frame
        assert not points.flags.writeable
    assert reference.graph.buffers_reused == 0


def test_values_never_change_when_a_later_deformer_writes_into_its_input(monkeypatch):
    rig = rigraph.loads(RUN, persistent=False)
    final = rig.evaluate(5)["mesh"]
    parts = [rig.pull(plug, 5.0) for plug in RUN_PLUGS]  # recomputed where their memory went on
    together = rig.graph.pull_many([rig.resolve(plug) for plug in RUN_PLUGS], 6.0)  # asked for together: kept, none written into
    copies = held([final] + parts + together)
    for frame in list(range(6, 20)) + [5, 6]:
        rig.evaluate(frame)
    assert all(np.array_equal(value.points, copy) for value, copy in zip([final] + parts + together, copies))
    reference = copied_run(monkeypatch)
    for plug, value in zip(RUN_PLUGS, parts):
        assert np.array_equal(value.points, reference.pull(plug, 5.0).points), plug
    for plug, value in zip(RUN_PLUGS, together):
        assert np.array_equal(value.points, reference.pull(plug, 6.0).points), plug
    assert final.points is not parts[2].points and not np.shares_memory(final.points, parts[3].points)


def test_threads_playing_a_run_of_in_place_deformers_agree_with_copies(monkeypatch):
    import threading

    rig = rigraph.loads(RUN, persistent=False)
    results, errors = {}, []

    def play(offset):
        try:
            for frame in range(1, 16):
                for plug in (RUN_PLUGS[0], RUN_PLUGS[3]) if frame % 3 == offset else (RUN_PLUGS[0],):
                    results.setdefault((plug, frame), []).append(np.array(rig.pull(plug, frame).points))
        except Exception as error:  # noqa: BLE001  (reported below)
            errors.append(error)

    workers = [threading.Thread(target=play, args=(k,)) for k in range(3)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert not errors
    reference = copied_run(monkeypatch)
    for (plug, frame), values in results.items():
        expected = reference.pull(plug, frame).points
        assert all(np.array_equal(value, expected) for value in values), (plug, frame)


LEAKED = []


def waving_grid():
    """grid -> wave: a 4 by 4 grid lifted to z = frame (a new mesh every frame)."""
    graph = Graph()
    graph.add_node("grid", "test_grid", {"size": 4})
    graph.add_node("clock", "test_clock")
    graph.add_node("wave", "test_lift")
    graph.connect("grid.mesh", "wave.mesh")
    graph.connect("clock.out", "wave.amount")
    return graph


def test_a_mesh_someone_else_holds_is_never_written_into():
    """The engine checks who holds a mesh before it lets a deformer write into it: a producer that
    keeps its own reference to its output (here a test node that leaks it) gets a copy made."""
    from rigraph import Deformer, Mesh, register_node
    from rigraph import working_points
    from rigraph.values import frozen

    @register_node("test_leaky_lift")
    class LeakyLift(Deformer):
        """Moves every point up by 1 and keeps a reference to its result (which it must not)."""

        applies_envelope = True
        works_in_place = "mesh"

        def deform(self, i):
            points = working_points(i)
            points[:, 2] += 1.0
            if self.name != "tidy":
                LEAKED.append(frozen(points))
            return {"out": Mesh(frozen(points), i.mesh.faces)}

    graph = waving_grid()
    graph.add_node("first", "test_leaky_lift")
    graph.add_node("second", "test_leaky_lift")
    graph.connect("wave.out", "first.mesh")
    graph.connect("first.out", "second.mesh")
    LEAKED.clear()
    out = graph.pull("second.out", 3.0)
    first, second = LEAKED
    # first writes into wave's output (no one else reads it); first's result is held by LEAKED,
    # so second gets a copy of it
    assert graph.buffers_reused == 1
    assert np.array_equal(first[:, 2], np.full(16, 4.0)) and np.array_equal(out.points[:, 2], np.full(16, 5.0))
    assert second is out.points and not np.shares_memory(first, second)
    counts = graph.compute_counts()
    assert graph.pull("first.out", 3.0).points is first  # refused, it stayed cached
    assert graph.compute_counts() == counts
    graph.add_node("tidy", "test_leaky_lift")  # one that keeps nothing: the next one may write into it
    graph.add_node("third", "test_leaky_lift")
    graph.connect("second.out", "tidy.mesh")
    graph.connect("tidy.out", "third.mesh")
    assert graph.pull("third.out", 3.0).points[0, 2] == 7.0 and graph.buffers_reused == 2


def lifted_grids(count: int, frame_cache_bytes: int) -> Graph:
    """A 60 by 60 grid (3,600 points: about 170 kB with its faces) under ``count`` test_lift
    deformers, ``lift0`` to ``lift<count - 1>``, each lifting it by the frame (about 87 kB a
    lifted mesh: its points; the faces are the grid's, counted with it)."""
    graph = Graph(cache_bytes=100_000_000, frame_cache_bytes=frame_cache_bytes)
    graph.add_node("grid", "test_grid", {"size": 60})
    graph.add_node("clock", "test_clock")
    upstream = "grid.mesh"
    for k in range(count):
        graph.add_node(f"lift{k}", "test_lift")
        graph.connect(upstream, f"lift{k}.mesh")
        graph.connect("clock.out", f"lift{k}.amount")
        upstream = f"lift{k}.out"
    return graph


def test_a_stack_bigger_than_the_recent_pool_keeps_its_last_frame_and_a_second_pass_its_outputs():
    """Each mesh of this stack is bigger than the recent pool (as a 1M-vertex mesh is than the
    default one): the frame pulled last stays whole, so an edit of the last deformer there finds
    its input; scrubbed back, each frame asked for is computed once more and then kept, without
    its intermediates, so the frame pool holds every frame."""
    graph = lifted_grids(4, frame_cache_bytes=3_000_000)  # 20 frames, not their intermediates
    graph.cache.recent_budget = 50_000
    for frame in range(1, 21):
        graph.pull("lift3.out", float(frame))
    assert {key[1] for key in graph.cache._pools[2]} == {20.0} and not graph.cache._pools[1]
    counts = graph.compute_counts()
    graph.set("lift3.envelope", 0.5)  # an edit of the last deformer at the last frame finds its input
    graph.pull("lift3.out", 20.0)
    assert graph.compute_counts()["lift2"] == counts["lift2"]
    graph.set("lift3.envelope", 1.0)
    for frame in range(1, 21):
        graph.pull("lift3.out", float(frame))
    counts = graph.compute_counts()
    assert len(graph.cache._pools[1]) >= 20  # the outputs (and the clock's values)
    for frame in range(1, 21):
        graph.pull("lift3.out", float(frame))
    assert graph.compute_counts() == counts


# ------------------------------------------------------------------------------------------------
# Who else reads the mesh a deformer is about to write into (Graph._grant)

def _register_readers():
    from rigraph import Deformer, In, Mesh, Node, Out, register_node, working_points
    from rigraph.values import frozen

    @register_node("test_in_place_lift")
    class InPlaceLift(Deformer):
        """Moves every point up by ``amount``, in its input's memory where the engine allows."""

        applies_envelope = True
        works_in_place = "mesh"
        amount = In(float, default=1.0, doc="Distance along +z.")

        def deform(self, i):
            points = working_points(i)
            points[:, 2] += i.amount
            return {"out": Mesh(frozen(points), i.mesh.faces)}

    @register_node("test_first_z")
    class FirstZ(Node):
        """The z of a mesh's first point (a reader of the mesh, as a wrap is)."""

        mesh = In(Mesh, doc="The mesh.")
        out = Out(float, doc="Its first point's z.")

        def compute(self, i):
            return {"out": float(i.mesh.points[0, 2])}

    @register_node("test_z_difference")
    class ZDifference(Node):
        """z of a's first point minus b's."""

        a = In(Mesh, doc="The first mesh.")
        b = In(Mesh, doc="The second mesh.")
        out = Out(float, doc="The difference.")

        def compute(self, i):
            return {"out": float(i.a.points[0, 2] - i.b.points[0, 2])}

    @register_node("test_z_trail")
    class ZTrail(Node):
        """The running sum over frames of a mesh's first z (a stateful reader)."""

        stateful = True
        mesh = In(Mesh, doc="The mesh.")
        out = Out(float, doc="The sum.")

        def compute(self, i, previous):
            total = (0.0 if previous is None else previous) + float(i.mesh.points[0, 2])
            return {"out": total}, total


_register_readers()


def lifted_wave():
    """:func:`waving_grid` -> lift (+1, in place)."""
    graph = waving_grid()
    graph.add_node("lift", "test_in_place_lift")
    graph.connect("wave.out", "lift.mesh")
    return graph


def test_a_reader_the_pull_needs_runs_before_the_deformer_writes_into_its_mesh():
    graph = lifted_wave()
    graph.add_node("reader", "test_first_z")
    graph.connect("wave.out", "reader.mesh")
    graph.add_node("top", "test_lift")  # lifted again by what the reader read: it needs both
    graph.connect("lift.out", "top.mesh")
    graph.connect("reader.out", "top.amount")
    for frame in (3.0, 4.0):
        # wave z = frame; lift + 1; top + the reader's z of the wave, read before lift wrote into it
        assert graph.pull("top.out", frame).points[0, 2] == 2 * frame + 1
    counts = graph.compute_counts()
    # and the wave once a frame: the reader did not find it gone (which would recompute it)
    assert graph.buffers_reused == 2 and counts["reader"] == 2 and counts["wave"] == 2


def test_a_reader_the_pull_does_not_need_neither_runs_nor_blocks_the_buffer():
    graph = lifted_wave()
    graph.add_node("reader", "test_first_z")
    graph.connect("wave.out", "reader.mesh")
    assert graph.pull("lift.out", 3.0).points[0, 2] == 4.0
    counts = graph.compute_counts()
    assert graph.buffers_reused == 1 and counts["reader"] == 0 and counts["wave"] == 1
    assert graph.pull("reader.out", 3.0) == 3.0  # the wave's mesh went on: computed again, intact
    assert graph.compute_counts()["wave"] == 2


def test_a_reader_below_the_deformer_or_with_state_gets_the_mesh_intact():
    graph = lifted_wave()
    graph.add_node("both", "test_z_difference")  # reads lift's output first, then the wave's
    graph.connect("lift.out", "both.a")
    graph.connect("wave.out", "both.b")
    assert graph.pull("both.out", 3.0) == 1.0  # no recursion into lift, no lifted wave
    assert graph.buffers_reused == 0
    graph = lifted_wave()
    graph.add_node("trail", "test_z_trail")
    graph.connect("wave.out", "trail.mesh")
    graph.add_node("top", "test_lift")
    graph.connect("lift.out", "top.mesh")
    graph.connect("trail.out", "top.amount")
    for frame in (1.0, 2.0, 3.0):
        expected = frame + 1 + sum(range(1, int(frame) + 1))  # the trail of the wave's z
        assert graph.pull("top.out", frame).points[0, 2] == expected
    assert graph.buffers_reused == 0  # a stateful reader is not run ahead of its turn


def test_two_in_place_deformers_reading_one_mesh_share_it_without_running_each_other_forever():
    graph = lifted_wave()
    graph.add_node("other", "test_in_place_lift", {"amount": 2.0})
    graph.connect("wave.out", "other.mesh")
    one, two = graph.pull_many(["lift.out", "other.out"], 3.0)
    assert one.points[0, 2] == 4.0 and two.points[0, 2] == 5.0 and not np.shares_memory(one.points, two.points)
    assert graph.compute_counts()["wave"] == 1
    graph.add_node("both", "test_z_difference")
    graph.connect("lift.out", "both.a")
    graph.connect("other.out", "both.b")
    assert graph.pull("both.out", 4.0) == -1.0
    # one of them wrote into the wave's mesh, the other ran first and copied it
    assert graph.buffers_reused == 1 + 1 and graph.compute_counts()["wave"] == 2


def test_two_stacks_on_one_skin_each_get_the_skinned_mesh():
    from tests.test_resculptor_rig import TUBE

    text = TUBE.replace("outputs: {mesh: body.out}", """  variant:
    mesh: skin.out
    deformers:
      - third:
          type: resculptor
          inputs: {curve: side.out}
          methods: [{type: curve_sculpt, params: {offsets: [[0, 0, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0, 0]]}}]
          params: {falloff_distance: 0.3, volume_distance: 0.2}
outputs: {mesh: body.out, variant: variant.out}""")
    assert "variant.out" in text
    rig = rigraph.loads(text, persistent=False)
    both = rig.evaluate(12)
    copied = rigraph.loads(text, persistent=False)
    copied.graph._grant = lambda *args: None  # every deformer copies
    reference = copied.evaluate(12)
    for name in ("mesh", "variant"):
        assert np.array_equal(both[name].points, reference[name].points), name
    assert rig.compute_counts()["skin"] == 1 and rig.graph.buffers_reused >= 1


def _register_broken_reader():
    from rigraph import Node, Out, register_node

    @register_node("test_broken_reader")
    class BrokenReader(Node):
        """Fails on any mesh (a reader that is why its deformer was disabled)."""

        mesh = rigraph.In(rigraph.Mesh, doc="The mesh.")
        out = Out(float, doc="Never made.")

        def compute(self, i):
            raise ValueError("cannot read this mesh")


_register_broken_reader()


def test_a_reader_that_only_feeds_a_deformer_passing_through_is_never_run():
    graph = lifted_wave()
    graph.add_node("reader", "test_broken_reader")
    graph.connect("wave.out", "reader.mesh")
    graph.add_node("off", "test_lift", {"enabled": False})
    graph.connect("lift.out", "off.mesh")
    graph.connect("reader.out", "off.amount")
    assert graph.pull("off.out", 3.0).points[0, 2] == 4.0
    assert graph.compute_counts()["reader"] == 0 and graph.buffers_reused == 1
    graph.set("off.envelope", 0.0)
    graph.set("off.enabled", True)
    assert graph.pull("off.out", 4.0).points[0, 2] == 5.0 and graph.compute_counts()["reader"] == 0


def test_an_envelope_read_from_the_deformed_mesh_is_not_computed_while_looking_for_readers():
    """A corrective whose envelope reads the in-place deformer's own output: finding the mesh's
    readers must not compute that envelope (it would need the deformer, whose grant is asking)."""
    graph = lifted_wave()
    graph.add_node("probe", "test_first_z")
    graph.connect("lift.out", "probe.mesh")
    graph.add_node("fix", "test_lift", {"amount": 1.0})
    graph.connect("lift.out", "fix.mesh")
    graph.connect("probe.out", "fix.envelope")
    graph.add_node("other", "test_first_z")  # another reader of the wave's mesh
    graph.connect("wave.out", "other.mesh")
    # wave z = 3, lift + 1, fix + 1 scaled by the envelope 4 (the lifted z)
    assert graph.pull("fix.out", 3.0).points[0, 2] == 8.0
    assert graph.compute_counts()["other"] == 0 and graph.buffers_reused == 1


def test_a_reader_behind_a_deformer_keyed_or_driven_to_zero_envelope_is_never_run():
    """Passing through decided per frame: an envelope keyed to 0, or driven to 0 by a node that
    reads the deformed mesh (not known when the grant looks for readers: it is not computed
    there, and the reader behind it is not run ahead)."""
    from rigraph import Animated

    for driven in (False, True):
        graph = lifted_wave()
        graph.add_node("reader", "test_broken_reader")
        graph.connect("wave.out", "reader.mesh")
        graph.add_node("off", "test_lift")
        graph.connect("lift.out", "off.mesh")
        graph.connect("reader.out", "off.amount")
        if driven:
            graph.add_node("probe", "test_z_difference")  # 0: the lifted mesh minus itself
            graph.connect("lift.out", "probe.a")
            graph.connect("lift.out", "probe.b")
            graph.connect("probe.out", "off.envelope")
        else:
            graph.set("off.envelope", Animated([[1, 0.0], [10, 0.0]]))
        assert graph.pull("off.out", 3.0).points[0, 2] == 4.0, driven
        assert graph.compute_counts()["reader"] == 0 and graph.buffers_reused == 1, driven


# ------------------------------------------------------------------------------------------------
# The recent pool's invariants, over random operations

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_KEYS = st.tuples(st.integers(0, 2), st.one_of(st.none(), st.integers(0, 2).map(float)))
_OPERATIONS = st.lists(st.one_of(
    st.tuples(st.just("put"), _KEYS, st.integers(0, 900), st.booleans()),
    st.tuples(st.just("get"), _KEYS), st.tuples(st.just("keep"), _KEYS),
    st.tuples(st.just("take"), _KEYS), st.tuples(st.just("clear")),
    st.tuples(st.just("begin"), st.integers(0, 2).map(float))), max_size=60)


@pytest.mark.filterwarnings("ignore:a bind-time value")  # budgets of a few hundred bytes
@settings(max_examples=1000, deadline=None, suppress_health_check=list(HealthCheck))
@given(_OPERATIONS, st.integers(300, 6_000), st.integers(0, 100), st.integers(0, 100), st.integers(1, 6))
def test_the_memory_cache_keeps_its_budgets_and_counts_whatever_is_done(operations, budget, frame_percent,
                                                                     recent_percent, ghosts):
    from rigraph.cache import ENTRY_OVERHEAD

    frame_budget = budget * frame_percent // 100
    cache = MemoryCache(budget, frame_budget=frame_budget, recent_budget=frame_budget * recent_percent // 100)
    cache.GHOSTS = ghosts
    taken = []
    for operation in operations:
        kind, key = operation[0], operation[1] if len(operation) > 1 else None
        if kind == "put":
            nbytes, transient = operation[2], operation[3]
            cache.put(key, np.zeros(1), nbytes=nbytes, transient=transient)
            size = nbytes + ENTRY_OVERHEAD
            fits = size <= (frame_budget if key[1] is not None else budget) and cache._bytes[0] + size <= budget
            if not transient and fits and key[1] is not None and key[1] == cache._newest:
                assert key in cache, "a value a pull asked for, just put and fitting its budget, is kept"
        elif kind == "get":
            cache.get(key)
        elif kind == "keep" and key[1] is not None:
            cache.keep(key)
        elif kind == "take" and key[1] is not None:
            entry = cache.take(key)
            if entry is not None:
                taken.append((key, entry))
        elif kind == "clear":
            cache.clear()
        elif kind == "begin":
            newest, generation = cache._newest, cache._generation
            cache.begin(operation[1])  # nothing moves until the pull puts a value of its frame
            assert (cache._newest, cache._generation) == (newest, generation)
        if taken and (len(taken) + len(operations)) % 3 == 0:  # give some back, later, as a refused grant does
            cache.restore(*taken.pop(0))
        pools = cache._pools
        assert [sum(entry[1] for entry in pool.values()) for pool in pools] == cache._bytes
        assert cache._newest_bytes == sum(entry[1] for entry in pools[2].values() if entry[3] == cache._generation)
        # (the frame's values put before another frame was put, or by a pull of another frame, count as older)
        assert all(key[1] == cache._newest for key, entry in pools[2].items() if entry[3] == cache._generation)
        assert not set(pools[1]) & set(pools[2]) and not set(cache._ghosts) & (set(pools[1]) | set(pools[2]))
        assert cache.nbytes <= budget and cache._bytes[1] + cache._bytes[2] <= frame_budget
        assert cache._bytes[2] - cache._newest_bytes <= cache.recent_budget
        assert len(cache._ghosts) <= ghosts and sum(cache._ghosts.values()) == cache._ghost_bytes <= frame_budget


def test_the_recent_pool_takes_its_default_unless_the_frame_budget_is_small():
    from rigraph.cache import RECENT_BYTES

    assert MemoryCache(1 << 30).recent_budget == RECENT_BYTES  # (chosen in benchmarks/bench_skinning.py)
    small = MemoryCache(8 * RECENT_BYTES)  # a frame budget of 2 recent budgets
    assert small.recent_budget == small.frame_budget // 8 == RECENT_BYTES // 4


def test_a_loop_longer_than_the_recent_pool_plays_from_the_cache_from_its_third_pass():
    """Keys of 10,000 frames (more than a count of 8,192 once allowed) are remembered as long
    as the values they stand for fit the frame budget."""
    cache = MemoryCache(1 << 30)
    misses = []
    for _ in range(3):
        missed = 0
        for frame in range(10_000):
            if cache.get((b"clip", float(frame))) is MISSING:
                missed += 1
                cache.put((b"clip", float(frame)), np.zeros(1), nbytes=16_000)
        misses.append(missed)
    assert misses[0] == 10_000 and misses[1] > 9_000 and misses[2] == 0  # (the second: all but the recent pool's)
    small = MemoryCache(1 << 30, frame_budget=1_000_000)  # the keys of at most the frame budget's bytes
    for frame in range(1_000):
        small.put((b"clip", float(frame)), np.zeros(1), nbytes=16_000)
    assert small._ghost_bytes <= 1_000_000 and len(small._ghosts) == 1_000_000 // 16_200


def test_an_edit_at_the_frame_pulled_last_finds_its_input_while_kept_frames_fill_the_budget():
    graph = lifted_grids(4, frame_cache_bytes=3_000_000)
    graph.cache.recent_budget = 50_000
    for _ in range(2):  # a loop played twice: its frames are kept, up to the budget
        for frame in range(1, 34):
            graph.pull("lift3.out", float(frame))
    graph.pull("lift3.out", 40.0)
    assert graph.cache._bytes[1] > 2_500_000
    counts = graph.compute_counts()
    for envelope in (0.5, 0.6, 0.7):  # a slider dragged on the last deformer
        graph.set("lift3.envelope", envelope)
        graph.pull("lift3.out", 40.0)
    assert graph.compute_counts()["lift2"] == counts["lift2"] and graph.compute_counts()["lift3"] == counts["lift3"] + 3


def test_scrubbing_over_frames_heavier_than_the_recent_pool_settles():
    """Each frame here is ten meshes of 87 kB, half the frame budget: scrubbed back and
    forth, every frame asked for ends up kept (the frame just put no longer pushes the kept
    frames out, nor the value just asked for)."""
    graph = lifted_grids(10, frame_cache_bytes=2_000_000)
    upstream = "lift9.out"
    passes = []
    for frames in (range(1, 9), range(8, 0, -1), range(1, 9), range(8, 0, -1), range(1, 9)):
        before = graph.compute_counts()["lift9"]
        for frame in frames:
            graph.pull(upstream, float(frame))
        passes.append(graph.compute_counts()["lift9"] - before)
    assert passes[0] == 8 and passes[-2:] == [0, 0], passes
    assert {key[1] for key in graph.cache._pools[1]} >= set(map(float, range(1, 9)))


def test_a_stateful_node_stepping_to_the_pulled_frame_leaves_that_frame_the_one_put_last():
    """A pull at frame 6 computes the lifted mesh at 6, then the running sum re-simulates
    frames 1 to 5 to reach 6: the values of those frames count as older, and the mesh at 6 stays
    with the frame pulled (an edit there finds it)."""
    graph = waving_grid()
    graph.add_node("sum", "test_accumulate")
    graph.connect("clock.out", "sum.x")
    mesh, total = graph.pull_many(["wave.out", "sum.out"], 6.0)
    assert total == sum(range(1, 7)) and mesh.points[0, 2] == 6.0
    cache = graph.cache
    recent = cache._pools[2]
    assert cache._newest == 6.0 and {key[1] for key in recent} == set(map(float, range(1, 7)))
    assert recent[(graph._entries["wave"].digests["out"], 6.0)][3] == cache._generation
    assert all((entry[3] == cache._generation) == (key[1] == 6.0) for key, entry in recent.items())


def test_a_clear_that_runs_while_a_put_waits_leaves_that_put_alone_counted_once():
    """clear() runs while a put waits for the lock (forced here: the put's first acquisition
    clears first): the put's value is then the one entry, counted once, and the frame it was
    put at the newest. (The put reads the counts under the lock, so it cannot hold the ones
    clear() replaced; this checks what a waiting put finds.)"""
    import threading

    from rigraph.cache import ENTRY_OVERHEAD

    cache = MemoryCache(1 << 20, frame_budget=1 << 18)
    for frame in range(3):
        cache.put(("a", float(frame)), np.zeros(1), nbytes=1000)
    cache.put(("bind", None), np.zeros(1), nbytes=500)

    class ClearingFirst:
        """The cache's lock, that lets a clear() in before the first put that takes it."""

        def __init__(self):
            self.lock, self.armed = threading.Lock(), True

        def __enter__(self):
            if self.armed:
                self.armed = False
                cache.clear()
            self.lock.acquire()

        def __exit__(self, *exc):
            self.lock.release()

    cache._lock = ClearingFirst()
    cache.put(("b", 7.0), np.zeros(1), nbytes=300)
    assert not cache._lock.armed and list(cache._pools[2]) == [("b", 7.0)] and len(cache) == 1
    assert cache._bytes == [0, 0, 300 + ENTRY_OVERHEAD] and cache.nbytes == 300 + ENTRY_OVERHEAD
    assert cache._newest == 7.0 and cache._newest_bytes == 300 + ENTRY_OVERHEAD


def test_pulls_at_the_same_frame_keep_its_values_the_newest_and_a_cleared_cache_forgets_the_pulls():
    cache = MemoryCache(1 << 20, frame_budget=1 << 18, recent_budget=0)
    cache.begin(4.0)
    cache.put(("a", 4.0), np.zeros(1), nbytes=100, transient=True)
    generation = cache._generation
    cache.begin(4.0)  # a second pull at the frame (an edit at it): its values stay the newest
    assert cache._generation == generation and ("a", 4.0) in cache and cache._newest_bytes > 0
    cache.put(("b", 3.0), np.zeros(1), nbytes=100, transient=True)  # another frame's, on the way: older
    assert cache._newest == 4.0 and ("b", 3.0) not in cache
    cache.clear()
    cache.put(("c", 9.0), np.zeros(1), nbytes=100, transient=True)  # no pull since: the put says the frame
    assert cache._newest == 9.0 and ("c", 9.0) in cache


@pytest.mark.parametrize("puller", ["this thread", "another thread"])
def test_a_pull_that_puts_nothing_of_its_frame_leaves_the_frame_pulled_last_whole(puller, monkeypatch):
    """Pulling a bind-time plug (at the rig's first frame, as Rig.pull does by default) between
    two edits at the frame played last: that frame's intermediates are still there. From
    another thread (a viewer's) it happens while the frame is pulled, before its first value
    is put: the other thread's pull says nothing of this one's frame."""
    import threading

    from tests.engine_nodes import TestClock

    graph = lifted_grids(4, frame_cache_bytes=3_000_000)
    graph.cache.recent_budget = 50_000
    for frame in range(1, 20):
        graph.pull("lift3.out", float(frame))
    if puller == "another thread":
        clock = TestClock.compute

        def meanwhile(self, i):
            if i.context.frame == 20.0:
                viewer = threading.Thread(target=lambda: graph.pull("grid.mesh", 1.0))
                viewer.start()
                viewer.join()
            return clock(self, i)

        monkeypatch.setattr(TestClock, "compute", meanwhile)
    graph.pull("lift3.out", 20.0)
    monkeypatch.undo()
    if puller == "this thread":
        graph.pull("grid.mesh", 1.0)  # bind-time: nothing per-frame put
    counts = graph.compute_counts()
    graph.set("lift3.envelope", 0.5)
    graph.pull("lift3.out", 20.0)
    after = graph.compute_counts()
    assert [after[f"lift{k}"] - counts[f"lift{k}"] for k in range(4)] == [0, 0, 0, 1]
    graph.pull("lift3.out", 20.0)  # and pulled again, nothing
    assert graph.compute_counts() == after
