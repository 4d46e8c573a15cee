"""Per-frame kinematic work against UsdSkel.SkinPoints (C++), measured in the same run.

1. 100k vertices, 4 influences, 60 joints (a chain animated by a LINEAR clip on every joint):
   our per-frame work, ``evaluate_frame`` (clip sampling, world matrices, skinning matrices,
   skinning), against ``UsdSkel.SkinPoints`` alone on the same joint transforms and influences,
   for LBS and DQS.
   Ours runs serial and threaded (numba, all threads) against UsdSkel serial and threaded. The
   character's vertices are listed along the chain, as a limb's are in a file; the same
   vertices in random order are measured too (the layout sorts vertices by their joint sets,
   so the order costs only the scattered reads and writes; what costs is the number of sets).
2. The number of distinct joint sets, our serial skinning alone against UsdSkel serial and
   against our per-vertex path (every vertex single, ``influence_layout(..., grouped_min=#V + 1)``)
   on the same data: one set, the chain's sets, 1k, 5k and 20k random sets of 4 of the 60
   joints, and a set per vertex (painted weights are the last cases: a few vertices per set).
   Groups smaller than ``GROUPED_MIN`` go per vertex, so no case should be slower than that path.
3. Loading CesiumMan and evaluating every frame of its walk at 24 fps through the nodes.

4. The issue's measure: the same character written as a .glb and a whole ``Rig.evaluate(time=t)``
   of ``gltf_mesh -> gltf_animation -> skin`` at a new time per call (engine overhead included),
   serial against UsdSkel serial and threaded against UsdSkel threaded.

Run: ``python benchmarks/bench_skinning.py``.
"""
from __future__ import annotations

import os

# Single-threaded OpenBLAS: its idle threads spin after each small matmul/SVD and, on a busy
# two-core machine, keep numba's workers off the cores for a whole scheduler quantum (~8 ms).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import itertools
import time
from pathlib import Path

import numpy as np

from nodes.algo.keyframes import local_matrices, make_channel_group, make_clip, sample_clip, world_matrices, hierarchy_levels
from nodes.algo.skinning import (GROUPED_MIN, influence_layout, skin_points_dqs, skin_points_lbs,
                                 skinning_matrices)
from nodes.algo.transforms import euler_to_quat, trs_to_matrix

VERTICES, INFLUENCES, JOINTS, KEYS = 100_000, 4, 60, 48
MODELS = Path(__file__).resolve().parent.parent.parent / "shared" / "models"


def synthetic_character(seed=0, shuffled=False):
    """The chain and its mesh: points around the chain's axis, listed by height (``shuffled``:
    in random order), each weighted to the four joints nearest its height."""
    rng = np.random.default_rng(seed)
    parents = np.arange(-1, JOINTS - 1)
    translation = np.tile([0.0, 1.0 / JOINTS, 0.0], (JOINTS, 1))
    rotation = np.tile([0.0, 0.0, 0.0, 1.0], (JOINTS, 1))
    scale = np.ones((JOINTS, 3))
    rest_local = trs_to_matrix(translation, rotation, scale)
    levels = hierarchy_levels(parents)
    rest_world = world_matrices(rest_local, parents, levels)
    times = np.linspace(0.0, 2.0, KEYS)
    rotations = [euler_to_quat(rng.uniform(-30, 30, size=(KEYS, 3))) for _ in range(JOINTS)]
    translations = [translation[j] + rng.normal(scale=0.01, size=(KEYS, 3)) for j in range(JOINTS)]
    clip = make_clip("bench", [
        make_channel_group("rotation", "LINEAR", np.arange(JOINTS), [times] * JOINTS, rotations),
        make_channel_group("translation", "LINEAR", np.arange(JOINTS), [times] * JOINTS, translations),
    ])
    heights = rng.uniform(0.0, 1.0, VERTICES)
    if not shuffled:
        heights = np.sort(heights)
    points = np.stack([rng.normal(scale=0.1, size=VERTICES), heights, rng.normal(scale=0.1, size=VERTICES)], axis=1)
    nearest = np.clip((heights * JOINTS).astype(np.int64), 0, JOINTS - 1)
    indices = np.clip(nearest[:, None] + np.arange(-1, INFLUENCES - 1), 0, JOINTS - 1)
    weights = rng.uniform(0.1, 1.0, size=(VERTICES, INFLUENCES))
    weights /= weights.sum(axis=1, keepdims=True)
    layout = influence_layout(indices, weights)               # bind-time, as the skin node does
    return dict(parents=parents, levels=levels, translation=translation, rotation=rotation, scale=scale,
                rest_local=rest_local, inverse_bind=np.linalg.inv(rest_world), clip=clip,
                points=points, indices=indices, weights=weights, layout=layout)


def evaluate_frame(character, seconds, method, parallel=False):
    """Our whole per-frame work: sample the clip, compose the hierarchy, skin."""
    t, r, s, animated = sample_clip(character["clip"], seconds, character["translation"], character["rotation"],
                                    character["scale"])
    world = world_matrices(local_matrices(character["rest_local"], t, r, s, animated), character["parents"],
                           character["levels"])
    matrices = skinning_matrices(world, np.arange(JOINTS), character["inverse_bind"])
    skin = skin_points_dqs if method == "dual_quaternion" else skin_points_lbs
    return skin(character["points"], matrices, character["indices"], character["weights"], parallel=parallel,
                layout=character["layout"]), matrices


def write_glb(character, path):
    """A chain character as a .glb: its joints (``translation``: #J rest offsets, each joint the
    child of the one before), one skinned mesh (``points``, ``indices``, ``weights`` and
    ``faces``, or degenerate triangles when it has none: the synthetic points are no surface)
    and one LINEAR clip (``clip``)."""
    import pygltflib as g

    joint_count = len(character["translation"])

    chunks, views, accessors = [], [], []

    def add(array, component, kind, target=None):
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target))
        count = len(array)
        extra = {}
        if kind == "VEC3" and component == g.FLOAT:
            extra = dict(min=np.min(array, 0).tolist(), max=np.max(array, 0).tolist())
        accessors.append(g.Accessor(bufferView=len(views) - 1, componentType=component, count=count, type=kind, **extra))
        return len(accessors) - 1

    position = add(character["points"].astype(np.float32), g.FLOAT, "VEC3")
    joints = add(character["indices"].astype(np.uint8), g.UNSIGNED_BYTE, "VEC4")
    weights = add(character["weights"].astype(np.float32), g.FLOAT, "VEC4")
    triangles = character.get("faces")
    triangles = np.arange(len(character["points"]) // 3 * 3) if triangles is None else np.ravel(triangles)
    faces = add(np.asarray(triangles, dtype=np.uint32), g.UNSIGNED_INT, "SCALAR")
    inverse_bind = add(np.swapaxes(character["inverse_bind"], 1, 2).reshape(-1, 16).astype(np.float32), g.FLOAT, "MAT4")
    channels, samplers = [], []
    for group in character["clip"].groups:
        for row, node in enumerate(group.targets):
            times = add(group.times[row].astype(np.float32), g.FLOAT, "SCALAR")
            values = add(group.values[row].astype(np.float32), g.FLOAT, "VEC4" if group.path == "rotation" else "VEC3")
            samplers.append(g.AnimationSampler(input=times, output=values, interpolation="LINEAR"))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=int(node), path=group.path)))
    nodes = [g.Node(name=f"joint{j}", translation=character["translation"][j].tolist(),
                    children=[j + 1] if j + 1 < joint_count else []) for j in range(joint_count)]
    nodes.append(g.Node(name="body", mesh=0, skin=0))
    blob = b"".join(chunks)
    document = g.GLTF2(
        scene=0, scenes=[g.Scene(nodes=[0, joint_count])], nodes=nodes,
        meshes=[g.Mesh(name="body", primitives=[g.Primitive(attributes=g.Attributes(POSITION=position, JOINTS_0=joints, WEIGHTS_0=weights), indices=faces)])],
        skins=[g.Skin(joints=list(range(joint_count)), inverseBindMatrices=inverse_bind)],
        animations=[g.Animation(name="bench", channels=channels, samplers=samplers)],
        accessors=accessors, bufferViews=views, buffers=[g.Buffer(byteLength=len(blob))])
    document.set_binary_blob(blob)
    document.save_binary(str(path))


RIG = """
rigraph: 1
name: bench
nodes:
  body: {{type: gltf_mesh, params: {{path: {path}}}}}
  anim: {{type: gltf_animation, params: {{path: {path}}}}}
stacks:
  skinned:
    mesh: body.mesh
    deformers:
      - skin: {{type: skin, inputs: {{binding: body.binding, pose: anim.pose}}, params: {{method: {method}, parallel: {parallel}}}}}
outputs: {{mesh: skinned.out}}
"""


def bench_engine(repeats=30, warm=40, rounds=8):
    """The issue's measure: a whole ``Rig.evaluate(time=t)`` of gltf_mesh -> gltf_animation -> skin
    at a new time each call, against UsdSkel.SkinPoints alone on the same data. Timed in steady
    playback, after ``warm`` new times: the first few outputs take memory the process never
    touched; from then on each frame writes into the memory that the cache's recent pool gives
    back (see rigraph.cache.MemoryCache). UsdSkel writes into buffers made just before.

    Ours and the peer take turns, ``rounds`` blocks of ``repeats`` calls each, so that both see
    the same machine (on a shared two-core VM a threaded run's second core comes and goes); each
    side's time is the median of its blocks' medians, and the range of the blocks' ratios is
    printed too."""
    import tempfile

    from pxr import Gf, UsdSkel, Vt
    from rigraph.rig import loads

    character = synthetic_character()
    every = np.linspace(0.013, 1.97, warm + rounds * repeats + 2)
    first_times, times = every[:warm], every[warm:]
    usd_indices = Vt.IntArray.FromNumpy(character["indices"].astype(np.int32).ravel())
    usd_weights = Vt.FloatArray.FromNumpy(character["weights"].astype(np.float32).ravel())
    points32 = character["points"].astype(np.float32)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.glb"
        write_glb(character, path)
        print(f"Rig.evaluate(time=t) of gltf_mesh -> gltf_animation -> skin, {VERTICES} vertices "
              f"({rounds} alternating blocks of {repeats} calls)")
        for (method, token), parallel in itertools.product(
                (("linear", "classicLinear"), ("dual_quaternion", "dualQuaternion")), ("false", "true")):
            rig = loads(RIG.format(path=path, method=method, parallel=parallel), persistent=False)
            rig.evaluate(time=0.0)                              # bind-time work: load, compile
            for seconds in first_times:
                rig.evaluate(time=seconds)
            mesh = rig.evaluate(time=times[0])["mesh"]
            binding = rig.pull("body.binding")  # the peer skins the very transforms the rig sampled from the file
            matrices = skinning_matrices(rig.pull("anim.pose", times[0] * rig.fps).matrices, binding.joint_nodes,
                                         binding.inverse_bind)
            usd_matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2)))
            buffers = [Vt.Vec3fArray.FromNumpy(points32) for _ in range(repeats + 1)]

            serial = parallel == "false"

            def usd(k=0):
                UsdSkel.SkinPoints(token, Gf.Matrix4d(1.0), usd_matrices, usd_indices, usd_weights,
                                   INFLUENCES, buffers[k], serial)

            ours, peer = [], []
            for block in range(rounds):
                chunk = times[1 + block * repeats:]
                # (the warm-up call, k = -1, takes the time before: every timed call is a new time)
                ours.append(median_time(lambda k=-1, chunk=chunk: rig.evaluate(time=chunk[k + 1]), repeats))
                peer.append(median_time(usd, repeats))
            ratios = np.array(ours) / np.array(peer)
            ours, peer = float(np.median(ours)), float(np.median(peer))
            check = Vt.Vec3fArray.FromNumpy(points32)
            UsdSkel.SkinPoints(token, Gf.Matrix4d(1.0), usd_matrices, usd_indices, usd_weights, INFLUENCES, check)
            error = np.abs(np.asarray(check) - mesh.points).max()
            threads = "serial" if serial else "threaded"
            print(f"  {method:16s} {threads:8s} ours {ours * 1e3:6.2f} ms, UsdSkel.SkinPoints ({threads}) {peer * 1e3:6.2f} ms, "
                  f"ratio {ours / peer:.2f}x (target <= 0.5x; blocks {ratios.min():.2f}x to {ratios.max():.2f}x) | "
                  f"max difference {error:.1e}")


def median_time(function, repeats):
    function()
    samples = []
    for k in range(repeats):
        start = time.perf_counter()
        function(k)
        samples.append(time.perf_counter() - start)
    return float(np.median(samples))


def bench_synthetic(repeats=30, shuffled=False):
    from pxr import Gf, UsdSkel, Vt

    character = synthetic_character(shuffled=shuffled)
    times = np.linspace(0.013, 1.97, repeats + 1)
    usd_indices = Vt.IntArray.FromNumpy(character["indices"].astype(np.int32).ravel())
    usd_weights = Vt.FloatArray.FromNumpy(character["weights"].astype(np.float32).ravel())
    points32 = character["points"].astype(np.float32)
    print(f"{VERTICES} vertices, {INFLUENCES} influences, {JOINTS} joints, {'in random order' if shuffled else 'along the chain'} "
          f"(median of {repeats} frames)")
    for method, token in (("linear", "classicLinear"), ("dual_quaternion", "dualQuaternion")):
        ours = median_time(lambda k=0: evaluate_frame(character, times[k], method), repeats)
        threaded = median_time(lambda k=0: evaluate_frame(character, times[k], method, True), repeats)
        _, matrices = evaluate_frame(character, times[0], method)
        usd_matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2)))
        results = {}
        for serial in (True, False):
            buffers = [Vt.Vec3fArray.FromNumpy(points32) for _ in range(repeats + 1)]

            def usd(k=0, serial=serial, buffers=buffers):
                UsdSkel.SkinPoints(token, Gf.Matrix4d(1.0), usd_matrices, usd_indices, usd_weights,
                                   INFLUENCES, buffers[k], serial)

            results[serial] = median_time(usd, repeats)
        ours_points, _ = evaluate_frame(character, times[0], method)
        check = Vt.Vec3fArray.FromNumpy(points32)
        UsdSkel.SkinPoints(token, Gf.Matrix4d(1.0), usd_matrices, usd_indices, usd_weights, INFLUENCES, check)
        error = np.abs(np.asarray(check) - ours_points).max()
        print(f"  {method:16s} serial: ours {ours * 1e3:6.2f} ms, UsdSkel {results[True] * 1e3:6.2f} ms, "
              f"ratio {ours / results[True]:.2f}x | threaded: ours {threaded * 1e3:6.2f} ms, UsdSkel "
              f"{results[False] * 1e3:6.2f} ms, ratio {threaded / results[False]:.2f}x | max difference {error:.1e}")



def joint_sets(rng, sets, heights):
    """#V by 4 joint indices: ``sets`` random sets of 4 of the joints, each vertex drawn from one
    (listed set by set, as a mesh sorted by region); "chain": the four joints nearest each
    vertex's height; "every vertex": a random set per vertex."""
    if sets == "chain":
        nearest = np.clip((heights * JOINTS).astype(np.int64), 0, JOINTS - 1)
        return np.clip(nearest[:, None] + np.arange(-1, INFLUENCES - 1), 0, JOINTS - 1)
    if sets == "every vertex":
        return np.argsort(rng.uniform(size=(VERTICES, JOINTS)), axis=1)[:, :INFLUENCES]
    pool = np.stack([rng.choice(JOINTS, INFLUENCES, replace=False) for _ in range(sets)])
    return pool[np.sort(rng.integers(0, sets, VERTICES))]


def bench_group_counts(repeats=30):
    from pxr import Gf, UsdSkel, Vt

    character = synthetic_character()
    rng = np.random.default_rng(1)
    _, matrices = evaluate_frame(character, 0.7, "linear")
    usd_matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2)))
    points, points32 = character["points"], character["points"].astype(np.float32)
    print(f"{VERTICES} vertices, {INFLUENCES} influences, {JOINTS} joints, by number of joint sets: serial skinning "
          f"only, grouped layout (groups of {GROUPED_MIN}+ vertices) against the per-vertex path and UsdSkel "
          f"(median of {repeats})")
    for sets in (1, "chain", 1000, 5000, 20000, "every vertex"):
        indices = joint_sets(rng, sets, points[:, 1])
        weights = rng.uniform(0.1, 1.0, size=(VERTICES, INFLUENCES))
        weights /= weights.sum(axis=1, keepdims=True)
        layout = influence_layout(indices, weights)
        single = influence_layout(indices, weights, VERTICES + 1)
        usd_indices = Vt.IntArray.FromNumpy(indices.astype(np.int32).ravel())
        usd_weights = Vt.FloatArray.FromNumpy(weights.astype(np.float32).ravel())
        line = []
        for skin, token in ((skin_points_lbs, "classicLinear"), (skin_points_dqs, "dualQuaternion")):
            ours = median_time(lambda k=0: skin(points, matrices, indices, weights, layout=layout), repeats)
            vertexwise = median_time(lambda k=0: skin(points, matrices, indices, weights, layout=single), repeats)
            buffers = [Vt.Vec3fArray.FromNumpy(points32) for _ in range(repeats + 1)]
            peer = median_time(lambda k=0: UsdSkel.SkinPoints(token, Gf.Matrix4d(1.0), usd_matrices, usd_indices,
                                                               usd_weights, INFLUENCES, buffers[k], True), repeats)
            line.append(f"{'LBS' if token == 'classicLinear' else 'DQS'} ours {ours * 1e3:5.2f} ms, per-vertex "
                        f"{vertexwise * 1e3:5.2f} ms ({ours / vertexwise:.2f}x), UsdSkel {peer * 1e3:5.2f} ms "
                        f"({ours / peer:.2f}x)")
        grouped = VERTICES - len(layout.single_joints)
        print(f"  {str(sets):12s} sets: {len(layout.joints):5d} groups ({grouped:6d} vertices), "
              f"{len(layout.single_joints):6d} single | " + " | ".join(line))

def bench_cesium_man():
    import rigraph

    path = MODELS / "CesiumMan" / "glTF-Binary" / "CesiumMan.glb"
    if not path.is_file():
        print(f"CesiumMan not found at {path}; skipped")
        return
    text = (f"rigraph: 1\nname: cesium\nnodes:\n  body: {{type: gltf_mesh, params: {{path: '{path}'}}}}\n"
            f"  walk: {{type: gltf_animation, params: {{path: '{path}'}}}}\n"
            f"  skin: {{type: skin, inputs: {{mesh: body.mesh, binding: body.binding, pose: walk.pose}}, "
            f"params: {{method: dual_quaternion}}}}\noutputs: {{mesh: skin.out}}\n")
    start = time.perf_counter()
    rig = rigraph.loads(text, persistent=False)
    for frame in range(0, 48):
        rig.evaluate(frame)
    elapsed = time.perf_counter() - start
    print(f"CesiumMan: load and 48 frames at 24 fps (DQS) in {elapsed * 1e3:.0f} ms")


def bench_recent_budgets(budgets_mib=(1, 2, 4, 8), repeats=40, rounds=24):
    """The choice of rigraph.cache.RECENT_BYTES: the same ``Rig.evaluate(time=t)`` of LBS as
    :func:`bench_engine` with the cache's recent pool at each budget in turn, ``rounds`` blocks of
    ``repeats`` new times each, in one process (so the budgets see the same machine); each
    budget's time is the median of its blocks' medians, the first quarter of each block left out
    (the pool settles)."""
    import tempfile

    from rigraph.cache import RECENT_BYTES
    from rigraph.rig import loads

    character = synthetic_character()
    times = iter(np.linspace(0.013, 1.97, 2 * rounds * repeats * len(budgets_mib) + 4))
    print(f"the recent pool's budget (default {RECENT_BYTES >> 20} MiB): LBS Rig.evaluate, {VERTICES} vertices "
          f"({rounds} alternating blocks of {repeats} new times)")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.glb"
        write_glb(character, path)
        for parallel in ("false", "true"):
            rig = loads(RIG.format(path=path, method="linear", parallel=parallel), persistent=False)
            rig.evaluate(time=next(times))
            blocks = {mib: [] for mib in budgets_mib}
            for _ in range(rounds):
                for mib in budgets_mib:
                    rig.graph.cache.recent_budget = mib << 20
                    samples = []
                    for _ in range(repeats):
                        seconds = next(times)
                        start = time.perf_counter()
                        rig.evaluate(time=seconds)
                        samples.append(time.perf_counter() - start)
                    blocks[mib].append(np.median(samples[repeats // 4:]))
            print(f"  {'serial' if parallel == 'false' else 'threaded':8s} " + ", ".join(
                f"{mib} MiB {np.median(medians) * 1e3:.3f} ms" for mib, medians in blocks.items()))


def main():
    bench_engine()      # first: UsdSkel's threaded run below leaves TBB workers competing for cores
    bench_recent_budgets()
    bench_synthetic()
    bench_synthetic(shuffled=True)
    bench_group_counts()
    bench_cesium_man()


if __name__ == "__main__":
    main()
