"""Whole frames of 100k-vertex rigs (issue 4's scene and issue 12's production limb), and the
limb at 1M vertices, each against peers measured in the same run.

1. Issue 4's scene: a 100k-vertex tube, DQS on a 4-joint hand-keyed pose and three resculptors
   (one reaching every vertex). Goal 6 ms a frame; binds 1.5 s each.
2. Issue 12's production limb: a 100k-vertex glTF tube with 60 joints, animated by a 60-channel
   clip sampled from the file every frame (``gltf_animation``), DQS, and three geodesic
   resculptors each reaching 40 to 60% of the vertices. Goals: 3 ms a frame (never above 4);
   ``gltf_animation`` 0.1 ms; bind 0.5 s per resculptor, re-bind after a ``falloff_distance``
   change 0.2 s. The glTF file is written here, into a temporary folder.
3. The same limb refined to 1M vertices: 30 ms a frame, bind 5 s; peak memory printed.

Peers: UsdSkel.SkinPoints (C++) doing the DQS skinning alone on the same mesh and joints, and
the machine's memory floor: the bytes a frame must touch (every mesh a deformer reads and
writes, the skin's influences, each resculptor's per-vertex bind data) over the copy bandwidth
measured here, so the distance to the limit shows.

Frames are timed in steady playback, after a few dozen new frames: from then on each new
frame's outputs take the memory that the cache's recent pool gave back (rigraph.cache.MemoryCache);
the first frames after the bind, whose outputs take memory the process never touched (a page
fault per 4 KiB) until the pool turns over, are printed too. The memory floor counts every byte
as coming from memory, so a frame whose data stays in the processor's cache can beat it. The
limb then plays 1,000 more new frames in a row, for the tail the goal's "never above 4 ms" is
about. Run: ``python benchmarks/bench_frame.py [--no-million] [--serial]``
(``--serial``: the skin and the resculptor applies on one thread, to compare with).
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see bench_skinning.py

import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import rigraph  # noqa: E402
from bench_skinning import write_glb  # noqa: E402
from nodes.algo import procedural  # noqa: E402
from nodes.algo.geodesic import GeodesicSolver  # noqa: E402
from nodes.algo.topology import weld_surface  # noqa: E402
from nodes.algo.keyframes import make_channel_group, make_clip  # noqa: E402
from nodes.algo.transforms import euler_to_quat  # noqa: E402
from rigraph.cli import quiet_blas_threads  # noqa: E402

TUBE = """
rigraph: 1
name: frame
frames: [1, 200]
nodes:
  tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 4, rings: 790, segments: 128}}
  side: {type: curve, params: {points: [[0.1, 0.3, 0], [0.1, 0.45, 0], [0.1, 0.55, 0], [0.1, 0.7, 0]]}}
  back: {type: curve, params: {points: [[-0.1, 0.2, 0], [-0.1, 0.4, 0], [-0.1, 0.6, 0], [-0.1, 0.8, 0]]}}
  anim:
    type: pose
    inputs: {skeleton: tube.skeleton}
    params: {keyframes: {joint_1: {rotate: [[1, [0, 0, 0]], [200, [0, 20, 60]]]},
                         joint_2: {rotate: [[1, [0, 0, 0]], [200, [0, 0, 40]]]}}}
stacks:
  body:
    mesh: tube.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}, params: {method: dual_quaternion}}
      - core:
          type: resculptor
          inputs: {curve: tube.axis_curve}
          methods: [{type: curve_relax, params: {iterations: 4}}]
          params: {distance_metric: euclidean, falloff_distance: 0.3, volume_distance: 0.2}
      - ridge:
          type: resculptor
          inputs: {curve: side.out}
          methods: [{type: curve_sculpt, params: {offsets: [[0, 0, 0], [0.03, 0, 0], [0.03, 0, 0], [0, 0, 0]]}}]
          params: {falloff_distance: 0.15, volume_distance: 0.12}
      - slide:
          type: resculptor
          inputs: {curve: back.out}
          methods: [{type: curve_linearize, params: {amount: 0.3}}]
          params: {falloff_distance: 0.15, volume_distance: 0.12, wrap_to: input}
outputs: {mesh: body.out}
"""

LIMB = """
rigraph: 1
name: limb
fps: 24
frames: [1, 96]
nodes:
  body: {{type: gltf_mesh, params: {{path: '{path}'}}}}
  anim: {{type: gltf_animation, params: {{path: '{path}'}}}}
  front: {{type: curve, params: {{points: {front}}}}}
  side: {{type: curve, params: {{points: {side}}}}}
  back: {{type: curve, params: {{points: {back}}}}}
stacks:
  limb:
    mesh: body.mesh
    deformers:
      - skin: {{type: skin, inputs: {{binding: body.binding, pose: anim.pose}}, params: {{method: dual_quaternion}}}}
      - bulge:
          type: resculptor
          inputs: {{curve: front.out}}
          methods: [{{type: curve_relax, params: {{iterations: 4}}}}]
          params: {{falloff_distance: {reach}, volume_distance: {volume}}}
      - ridge:
          type: resculptor
          inputs: {{curve: side.out}}
          methods: [{{type: curve_sculpt, params: {{offsets: {offsets}}}}}]
          params: {{falloff_distance: {reach}, volume_distance: {volume}}}
      - slide:
          type: resculptor
          inputs: {{curve: back.out}}
          methods: [{{type: curve_linearize, params: {{amount: 0.3}}}}]
          params: {{falloff_distance: {reach}, volume_distance: {volume}, wrap_to: input}}
outputs: {{mesh: limb.out}}
"""
LIMB_JOINTS, LIMB_KEYS, LIMB_SECONDS = 60, 97, 4.0
ENTRIES = {"tube": ("core", "ridge", "slide"), "limb": ("bulge", "ridge", "slide")}


def copy_bandwidth() -> float:
    """Bytes moved (read plus written) per second by copying 64 MiB, the best of five, on one
    core (numpy) or on numba's threads (:func:`nodes.algo.compiled.copy_points`), whichever is
    faster: the frame's kernels run on the threads too."""
    from nodes.algo.compiled import copy_points

    source = np.ones((8 << 20) // 3 * 3).reshape(-1, 3)
    target = np.empty_like(source)
    serial = min(_seconds(lambda: np.copyto(target, source)) for _ in range(5))
    copy_points(source, threaded=True)  # compiled, the threads started
    threaded = min(_seconds(lambda: copy_points(source, threaded=True)) for _ in range(5))
    return 2 * source.nbytes / min(serial, threaded)


def _seconds(function) -> float:
    started = time.perf_counter()
    function()
    return time.perf_counter() - started


def limb_character(rings, segments):
    """The limb: a capsule of 60 joints along +Y (each vertex weighted to the four joints nearest
    its height, Gaussian weights) and a 4-second wave down the chain (60 LINEAR rotation
    channels of 97 keys)."""
    part = procedural.capsule(radius=0.1, length=1.0, joints=LIMB_JOINTS, rings=rings, segments=segments)
    spacing = 1.0 / LIMB_JOINTS
    heights = part.points[:, 1]
    nearest = np.clip(np.round(heights / spacing).astype(np.int64), 0, LIMB_JOINTS - 1)
    indices = np.clip(nearest[:, None] + np.arange(-1, 3), 0, LIMB_JOINTS - 1)
    weights = np.exp(-0.5 * ((heights[:, None] - indices * spacing) / spacing) ** 2)
    weights /= weights.sum(axis=1, keepdims=True)
    times = np.linspace(0.0, LIMB_SECONDS, LIMB_KEYS)
    phase = 2 * np.pi * times[:, None] / LIMB_SECONDS - np.arange(LIMB_JOINTS)[None, :] / 8.0
    rotations = [euler_to_quat(np.stack([1.5 * np.sin(2 * phase[:, j]), np.zeros(LIMB_KEYS), 3.0 * np.sin(phase[:, j])],
                                        axis=1)) for j in range(LIMB_JOINTS)]
    clip = make_clip("wave", [make_channel_group("rotation", "LINEAR", np.arange(LIMB_JOINTS),
                                                 [times] * LIMB_JOINTS, rotations)])
    translation = np.tile([0.0, spacing, 0.0], (LIMB_JOINTS, 1))
    translation[0] = 0.0
    return dict(points=part.points, faces=part.faces, indices=indices, weights=weights, translation=translation,
                inverse_bind=np.linalg.inv(part.rest_world), clip=clip)


def surface_curve(angle, low=0.2, high=0.8, count=6, radius=0.1) -> list:
    """6 control points on the limb's surface at ``angle`` around +Y, from ``low`` to ``high``."""
    return [[float(radius * np.sin(angle)), float(y), float(radius * np.cos(angle))]
            for y in np.linspace(low, high, count)]


def limb_rig(folder, rings, segments, **cache):
    """The limb's rig (``cache``: ``rigraph.loads``'s cache_bytes and frame_cache_bytes)."""
    path = Path(folder) / f"limb_{rings}.glb"
    write_glb(limb_character(rings, segments), path)
    offsets = [[0, 0, 0], [0.02, 0, 0], [0.03, 0, 0], [0.03, 0, 0], [0.02, 0, 0], [0, 0, 0]]
    return rigraph.loads(LIMB.format(path=path, front=surface_curve(0.0), side=surface_curve(np.pi / 2),
                                     back=surface_curve(np.pi), reach=0.22, volume=0.2, offsets=offsets),
                         persistent=False, **cache)


#: The 1M-vertex limb's bind-time data (the geodesic solver's mesh data, three bindings, the mesh)
#: is about 1.0 GiB, as much as the default cache holds: with it, some bind would be redone
#: every frame. Its rig gets 4 GiB, of which the per-frame values keep the default 256 MiB.
MILLION_CACHE = {"cache_bytes": 4 << 30, "frame_cache_bytes": 256 << 20}


def memory_floor_bytes(rig, skin: str, entries, frame: float) -> int:
    """The bytes one frame must touch, each once: the skin reads the bind points and its
    influences (an index and the non-zero weights per vertex) and writes its output; each
    resculptor apply, working in that buffer, reads and writes its active vertices' points and
    reads their bind data (index, parameter, two weights, bind speed)."""
    vertices = rig.pull(f"{skin}.out", frame).vertex_count
    point = 24 * vertices
    binding = rig.pull(rig.graph.source(f"{skin}.binding"))
    influences = 4 * vertices + 8 * vertices * int(np.max(np.sum(binding.weights != 0, axis=1)))
    total = 2 * point + influences
    for entry in entries:
        active = rig.pull(f"{entry}/bind.binding").active_count
        total += active * (2 * 24 + 4 + 4 * 8)
    return total


def time_frames(rig, frames) -> np.ndarray:
    return np.array([_seconds(lambda f=f: rig.evaluate(float(f))) for f in frames])


def usdskel_dqs(rig, skin: str, frame: float, repeats=30) -> float:
    """ms of UsdSkel.SkinPoints (dualQuaternion, serial and threaded: the better) on the skin's
    mesh, influences and skinning matrices at ``frame``."""
    from pxr import Gf, UsdSkel, Vt

    from nodes.algo.skinning import skinning_matrices

    binding = rig.pull(rig.graph.source(f"{skin}.binding"))
    mesh = rig.pull(rig.graph.source(f"{skin}.mesh"))
    pose = rig.pull(rig.graph.source(f"{skin}.pose"), frame)
    matrices = skinning_matrices(pose.matrices, binding.joint_nodes, binding.inverse_bind)
    usd_matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2)))
    indices = Vt.IntArray.FromNumpy(binding.indices.astype(np.int32).ravel())
    weights = Vt.FloatArray.FromNumpy(binding.weights.astype(np.float32).ravel())
    best = np.inf
    for serial in (True, False):
        buffers = [Vt.Vec3fArray.FromNumpy(mesh.points.astype(np.float32)) for _ in range(repeats)]
        samples = [_seconds(lambda b=b: UsdSkel.SkinPoints("dualQuaternion", Gf.Matrix4d(1.0), usd_matrices,
                                                            indices, weights, binding.indices.shape[1], b, serial))
                   for b in buffers]
        best = min(best, float(np.median(samples)))
    return 1e3 * best


def per_node_ms(rig, before, counts_before) -> dict:
    seconds, counts = rig.graph.compute_seconds(), rig.graph.compute_counts()
    return {name: 1e3 * (seconds[name] - before[name]) / (counts[name] - counts_before[name])
            for name in seconds if counts[name] > counts_before[name]}


def in_place_line(rig, reused_before: int, frames: int) -> str:
    """How many deformers a frame wrote into their input's memory instead of copying it (the
    engine's working buffers: every resculptor apply of the run, the first in the skin's output)."""
    return f"in-place applies per frame {(rig.graph.buffers_reused - reused_before) / frames:.1f}"


def bench_scene(label, rig, skin, entries, warm, timed, bandwidth, goals):
    started = time.perf_counter()
    rig.evaluate(float(warm[0]))
    first = time.perf_counter() - started
    vertices = rig.pull(f"{skin}.out", float(warm[0])).vertex_count
    seconds = rig.compute_seconds()
    print(f"{label}: {vertices} vertices; first frame (load, bind, compile) {first:.2f} s")
    for entry in entries:
        binding = rig.pull(f"{entry}/bind.binding")
        print(f"  bind {entry:6s}: {seconds[f'{entry}/bind']:.3f} s ({binding.active_count} vertices active, "
              f"{100 * binding.active_count / binding.vertex_count:.0f}%)")
    if any(rig.pull(f"{entry}/bind.binding").distance_metric == "geodesic" for entry in entries):
        mesh = rig.pull(rig.graph.source(f"{skin}.mesh"))
        shared = _seconds(lambda: GeodesicSolver(mesh.points, mesh.faces, weld_surface(mesh.points, mesh.faces)))
        print(f"  of which the mesh data the geodesic binds share (weld and solver, built by the first): {shared:.3f} s"
              f" (goal: bind <= {goals['bind']} s per resculptor)")
    for entry in entries:  # the mesh-only data (weld, geodesic solver) stays in the engine's cache
        value = rig.pull(f"{entry}/bind.binding").falloff_distance
        rig.set(f"{entry}.falloff_distance", value * 1.05)
        rebind = _seconds(lambda: rig.pull(f"{entry}/bind.binding"))
        rig.set(f"{entry}.falloff_distance", value)
        back = _seconds(lambda: rig.pull(f"{entry}/bind.binding"))  # the value it had: a cache hit
        goal = f"goal <= {goals['rebind']} s; " if "rebind" in goals else ""
        print(f"  re-bind {entry:6s} after falloff_distance x1.05: {rebind:.3f} s ({goal}setting it back: "
              f"{1e3 * back:.1f} ms)")
    early = time_frames(rig, warm[1:11])
    time_frames(rig, warm[11:])
    before, counts, reused = rig.graph.compute_seconds(), rig.graph.compute_counts(), rig.graph.buffers_reused
    ours = time_frames(rig, timed)
    nodes = per_node_ms(rig, before, counts)
    peer = usdskel_dqs(rig, skin, float(timed[0]))
    floor = 1e3 * memory_floor_bytes(rig, skin, entries, float(timed[0])) / bandwidth
    median = 1e3 * float(np.median(ours))
    print(f"  frame (steady playback, {len(timed)} frames): median {median:.2f} ms, min {1e3 * ours.min():.2f}, "
          f"90th percentile {1e3 * np.percentile(ours, 90):.2f}, max {1e3 * ours.max():.2f} (goal <= {goals['frame']} "
          f"ms); first frames after the bind "
          f"{1e3 * float(np.median(early)):.2f} ms; {in_place_line(rig, reused, len(timed))}")
    print(f"  memory floor {floor:.2f} ms (frame / floor = {median / floor:.1f}x); UsdSkel.SkinPoints DQS "
          f"alone {peer:.2f} ms (frame / UsdSkel skinning = {median / peer:.2f}x)")
    print("  per node (ms): " + ", ".join(f"{n} {t:.3f}" for n, t in sorted(nodes.items(), key=lambda x: -x[1])
                                         if t >= 0.01))
    if "anim" in nodes and "animation" in goals:
        print(f"  gltf_animation ({LIMB_JOINTS} channels): {nodes['anim']:.3f} ms (goal <= {goals['animation']} ms)")
    if "tail" in goals:
        # "never above": a long run of new frames (tenths of a frame, so each is new), for the tail
        long = time_frames(rig, timed[0] + 0.1 * np.arange(1, goals["tail"] + 1)) * 1e3
        print(f"  {len(long)} frames in a row: median {np.median(long):.2f} ms, 99th percentile "
              f"{np.percentile(long, 99):.2f}, max {long.max():.2f}; above {goals['frame'] + 1} ms: "
              f"{int(np.sum(long > goals['frame'] + 1))} frames (goal: none)")


def main(million=True):
    quiet_blas_threads()  # as the CLI does (see README)
    bandwidth = copy_bandwidth()
    print(f"copy bandwidth of this machine: {bandwidth / 1e9:.1f} GB/s (read plus written, the better of one core "
          f"and numba's threads)")
    bench_scene("issue 4's tube (DQS, 4 joints, 3 resculptors)", rigraph.loads(TUBE, persistent=False), "skin",
                ENTRIES["tube"], np.arange(1, 60), np.arange(60, 120), bandwidth, {"frame": 6, "bind": 1.5, "rebind": 1.5})
    with tempfile.TemporaryDirectory() as folder:
        bench_scene("issue 12's limb (glTF, 60 animated joints, DQS, 3 geodesic resculptors)",
                    limb_rig(folder, 780, 128), "skin", ENTRIES["limb"], np.arange(1, 60), np.arange(60, 96),
                    bandwidth, {"frame": 3, "bind": 0.5, "rebind": 0.2, "animation": 0.1, "tail": 1000})
        if million:
            print(f"the limb refined: cache {MILLION_CACHE['cache_bytes'] >> 30} GiB, per-frame values "
                  f"{MILLION_CACHE['frame_cache_bytes'] >> 20} MiB of it")
            bench_scene("the limb refined", limb_rig(folder, 7800, 128, **MILLION_CACHE), "skin", ENTRIES["limb"],
                        np.arange(1, 25), np.arange(25, 45), bandwidth, {"frame": 30, "bind": 5})
    print(f"peak memory: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


def serial_applies() -> None:
    """The resculptor applies and the skin on one thread (``--serial``), to compare with."""
    import nodes.kinematics
    import nodes.resculpt_nodes

    nodes.resculpt_nodes.THREADED_ACTIVE = nodes.resculpt_nodes.THREADED_ACTIVE_OPENMP = 1 << 62
    nodes.kinematics.PARALLEL_VERTICES = 1 << 62


if __name__ == "__main__":
    if "--serial" in sys.argv:
        serial_applies()
    main(million="--no-million" not in sys.argv)
