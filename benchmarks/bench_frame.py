"""A whole frame of a 100k-vertex rig: DQS skinning and three resculptors (issue 4's goal: 6 ms).

Also the bind of each resculptor on that mesh (goal: 1.5 s each) and a re-bind after
``falloff_distance`` changes. The peer, measured in the same run, is UsdSkel.SkinPoints (C++)
doing the DQS skinning alone on the same mesh and joint transforms: the whole rig (skinning,
three wraps, methods and applies, engine) against the skinning alone of a production library.
"""
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import rigraph  # noqa: E402
from rigraph.cli import quiet_blas_threads  # noqa: E402

RIG = """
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


def median_ms(function, count):
    times = []
    for k in range(count):
        started = time.perf_counter()
        function(k)
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def main():
    quiet_blas_threads()  # as the CLI does (see README)
    rig = rigraph.loads(RIG)
    started = time.perf_counter()
    rig.evaluate(1)
    first = time.perf_counter() - started
    vertices = rig.pull("tube.mesh").vertex_count
    seconds = rig.compute_seconds()
    print(f"{vertices} vertices, DQS + 3 resculptors")
    print(f"  first frame (build, bind, compile): {first:.2f} s")
    for entry in ("core", "ridge", "slide"):
        print(f"  bind {entry:6s}: {seconds[f'{entry}/bind']:.3f} s (goal <= 1.5 s)")
    rig.set("ridge.falloff_distance", 0.18)
    started = time.perf_counter()
    rig.pull("ridge/bind.binding")
    print(f"  re-bind ridge after falloff_distance changed: {time.perf_counter() - started:.3f} s")
    rig.evaluate(2)
    frames = iter(range(3, 200))
    ours = median_ms(lambda k: rig.evaluate(next(frames)), 60)

    from pxr import Gf, UsdSkel, Vt
    from nodes.algo.skinning import skinning_matrices

    binding, mesh = rig.pull("tube.binding"), rig.pull("tube.mesh")
    matrices = skinning_matrices(rig.pull("anim.pose", 100).matrices, binding.joint_nodes, binding.inverse_bind)
    usd_matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2)))
    indices = Vt.IntArray.FromNumpy(binding.indices.astype(np.int32).ravel())
    weights = Vt.FloatArray.FromNumpy(binding.weights.astype(np.float32).ravel())
    buffers = [Vt.Vec3fArray.FromNumpy(mesh.points.astype(np.float32)) for _ in range(60)]
    peer = median_ms(lambda k: UsdSkel.SkinPoints("dualQuaternion", Gf.Matrix4d(1.0), usd_matrices, indices,
                                                   weights, binding.indices.shape[1], buffers[k]), 60)
    print(f"  whole frame: {ours:.2f} ms (goal <= 6 ms); UsdSkel.SkinPoints DQS alone: {peer:.2f} ms "
          f"(rig / UsdSkel skinning = {ours / peer:.2f}x)")
    per_node = {name: 1e3 * s / max(c, 1) for (name, s), c in
                zip(rig.compute_seconds().items(), rig.compute_counts().values()) if c > 50}
    print("  per node (ms): " + ", ".join(f"{n} {t:.2f}" for n, t in sorted(per_node.items(), key=lambda x: -x[1])))


if __name__ == "__main__":
    main()
