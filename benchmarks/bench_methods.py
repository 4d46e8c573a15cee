"""Resculpt methods on a 64-point curve, per frame, against naive peers in the same run.

Targets (issue 5): each method under 0.2 ms per frame; dynamics for 240 frames of a 64-point
curve with 4 substeps under 0.1 s in all. Run: ``python benchmarks/bench_methods.py``.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import RBFInterpolator

import rigraph
from nodes.algo import curve as curve_algo
from nodes.algo.curve_offsets import rest_offset
from nodes.algo.relax import relax_curve_points
from nodes.algo.dynamics import dynamics_rest, dynamics_step, dynamics_step_reference
from nodes.algo.sampling import control_parameters
from nodes.methods import CurveDynamics, CurveLinearize, CurveRelax, CurveSculpt, CurveSimplify, PoseSpaceOffset
from nodes.values import Curve
from rigraph.node import Context, Inputs
from rigraph.plugs import REQUIRED

COUNT = 64

#: A resculptor with three relative methods on a small skinned tube (bench of rest-relative methods).
CHAIN = """
rigraph: 1
name: chain
nodes:
  tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2, rings: 8, segments: 8}}
  anim:
    type: pose
    inputs: {skeleton: tube.skeleton}
    params: {keyframes: {joint_1: {rotate: [[1, [0, 0, 0]], [24, [0, 0, 60]]]}}}
  side: {type: curve, params: {points: [[0.1, 0.2, 0], [0.1, 0.35, 0.01], [0.1, 0.5, -0.01], [0.1, 0.65, 0.01], [0.1, 0.8, 0]]}}
stacks:
  body:
    mesh: tube.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}}
      - bump:
          type: resculptor
          inputs: {curve: side.out}
          methods:
            - {type: curve_relax, params: {iterations: 10, relative: RELATIVE}}
            - {type: curve_simplify, params: {control_points: 4, amount: 0.5, relative: RELATIVE}}
            - {type: curve_linearize, params: {amount: 0.3, relative: RELATIVE}}
          params: {falloff_distance: 0.3, volume_distance: 0.2}
"""


def best_of(function, repeat=5, number=200) -> float:
    """Best mean time of one call in seconds."""
    function()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            function()
        times.append((time.perf_counter() - start) / number)
    return min(times)


def inputs(node_type, **values) -> Inputs:
    result = Inputs({name: plug.default for name, plug in node_type.inputs.items() if plug.default is not REQUIRED})
    result.update({name: node_type.inputs[name].validate(v) if node_type.inputs[name].settable else v
                   for name, v in values.items()})
    result["context"] = Context(10.0, 24.0)
    return result


def curve_points(frame=0.0) -> np.ndarray:
    t = np.linspace(0.0, 1.0, COUNT)
    return np.c_[0.3 * np.sin(3 * t + 0.1 * frame), t, 0.1 * np.cos(5 * t)]


# ---- naive peers: the obvious code, recomputing everything each frame


def naive_relax(points, iterations=10, strength=0.5):
    points = points.copy()
    for _ in range(iterations):
        for k in range(1, len(points) - 1):
            points[k] += 0.5 * strength * (0.5 * (points[k - 1] + points[k + 1]) - points[k])
    return points


def naive_simplify(curve, control_points=8):
    u = np.linspace(0, 1, 512)
    samples = curve_algo.evaluate(curve, u)
    coarse = curve_algo.basis_matrix(Curve(np.zeros((control_points, 3)), 3), u).toarray()
    simple = np.linalg.lstsq(coarse, samples, rcond=None)[0]
    full = curve_algo.basis_matrix(curve, u).toarray()
    return np.linalg.lstsq(full, coarse @ simple, rcond=None)[0]


def naive_linearize(curve):
    u = np.linspace(0, 1, 512)
    s = curve_algo.arclength_table(curve).s_of_u(u)
    basis = curve_algo.basis_matrix(curve, u).toarray()
    x = np.linalg.lstsq(basis, s, rcond=None)[0]
    return curve.points[0] + np.outer(x, curve.points[-1] - curve.points[0])


def naive_local_offsets(curve, offsets):
    t, n, b = curve_algo.rotation_minimizing_frames(curve, control_parameters(COUNT, 3))
    return curve.points + offsets[:, :1] * t + offsets[:, 1:2] * n + offsets[:, 2:] * b


def main():
    curve = Curve(curve_points(), 3)
    rng = np.random.default_rng(0)
    offsets = 0.02 * rng.standard_normal((COUNT, 3))
    examples = [{"pose": list(rng.standard_normal(3)), "offsets": (0.02 * rng.standard_normal((COUNT, 3))).tolist()}
                for _ in range(8)]
    rows = []

    def row(name, ours, peer, peer_name):
        rows.append((name, ours, peer, peer_name))

    node = PoseSpaceOffset("pso")
    i = inputs(PoseSpaceOffset, curve=curve, examples=examples, driver_values=[0.3, -0.2, 0.5])
    drivers = np.array([e["pose"] for e in examples])
    values = np.array([np.ravel(e["offsets"]) for e in examples])

    def naive_pose_space():
        rbf = RBFInterpolator(np.vstack([np.zeros(3), drivers]), np.vstack([np.zeros(COUNT * 3), values]),
                              kernel="gaussian", epsilon=1.0)
        return naive_local_offsets(curve, rbf(np.array([[0.3, -0.2, 0.5]]))[0].reshape(COUNT, 3))

    row("pose_space_offset (8 examples)", best_of(lambda: node.compute(i)), best_of(naive_pose_space, number=50),
        "scipy RBFInterpolator per frame + curve-module frames")
    node, i = CurveRelax("r"), inputs(CurveRelax, curve=curve, iterations=10)
    row("curve_relax (10 iterations)", best_of(lambda: node.compute(i)), best_of(lambda: naive_relax(curve.points)),
        "per-point Python passes")
    i2 = inputs(CurveRelax, curve=curve, iterations=10, preserve_length=True)
    row("curve_relax (preserve_length)", best_of(lambda: node.compute(i2)),
        best_of(lambda: (naive_relax(curve.points), curve_algo.curve_length(curve))), "passes + curve_length")
    node, i = CurveSimplify("s"), inputs(CurveSimplify, curve=curve, control_points=8, amount=0.5)
    row("curve_simplify (to 8)", best_of(lambda: node.compute(i)), best_of(lambda: naive_simplify(curve), number=50),
        "two lstsq fits per frame")
    node, i = CurveLinearize("l"), inputs(CurveLinearize, curve=curve, amount=0.5)
    row("curve_linearize", best_of(lambda: node.compute(i)), best_of(lambda: naive_linearize(curve), number=50),
        "arclength table + lstsq per frame")
    node, i = CurveSculpt("c"), inputs(CurveSculpt, curve=curve, offsets=offsets.tolist(), space="local")
    row("curve_sculpt (local)", best_of(lambda: node.compute(i)),
        best_of(lambda: naive_local_offsets(curve, offsets), number=50), "curve-module rotation_minimizing_frames")
    node, i = CurveDynamics("d"), inputs(CurveDynamics, curve=curve)
    state = dynamics_rest(curve.points)
    row("curve_dynamics (one frame)", best_of(lambda: node.compute(i, state)),
        best_of(lambda: dynamics_step_reference(state, curve.points, 1 / 24), number=5), "numpy reference step")

    print(f"{'method (64 control points)':34s} {'ours ms':>9s} {'peer ms':>9s} {'ratio':>7s}  peer")
    for name, ours, peer, peer_name in rows:
        flag = "" if ours < 2e-4 else "  (over the 0.2 ms target)"
        print(f"{name:34s} {ours * 1e3:9.4f} {peer * 1e3:9.4f} {peer / ours:6.1f}x  {peer_name}{flag}")

    rest_relative_costs(curve)

    goals = [curve_points(frame) for frame in range(240)]
    node = CurveDynamics("d")

    def run_240(step):
        state = None
        for frame, goal in enumerate(goals, start=1):
            g = Curve(goal, 3)
            if step is None:
                i = inputs(CurveDynamics, curve=g)
                i["context"] = Context(frame, 24.0)
                _, state = node.compute(i, state if frame > 1 else None)
            else:
                state = dynamics_rest(goal) if state is None else step(state, goal, 1 / 24)
        return state

    run_240(None)
    start = time.perf_counter()
    run_240(None)
    node_time = time.perf_counter() - start
    start = time.perf_counter()
    run_240(dynamics_step_reference)
    reference_time = time.perf_counter() - start
    start = time.perf_counter()
    run_240(dynamics_step)
    kernel_time = time.perf_counter() - start
    print(f"\ncurve_dynamics, 240 frames, 64 points, 4 substeps: node {node_time:.4f} s "
          f"(kernel alone {kernel_time:.4f} s), numpy reference {reference_time:.3f} s "
          f"({reference_time / kernel_time:.0f}x); target < 0.1 s")


def rest_relative_costs(curve):
    """What a rest-relative method adds per frame (issue 9): the compute of its curve_rest_relative
    node beside a curve_relax compute on the same curve (measured alternately, medians of 15
    rounds), and the per-frame time of a chain of relax, simplify and linearize in a rig whose
    pose changes every frame, all relative against all absolute (relative: false; the rest nodes
    are bind-time either way), measured alternately, best and median of 15 rounds of 100 frames."""
    from nodes.resculptor import CurveRestRelative

    print(f"\n{'rest-relative methods':34s} {'median us':>10s} {'relax us':>10s}")
    for count in (8, COUNT):
        rest = Curve(curve_points()[np.linspace(0, COUNT - 1, count).astype(int)], 3)
        posed = rest.with_points(rest.points + 0.05 * np.sin(np.arange(count))[:, None])
        relaxed = rest.with_points(relax_curve_points(rest.points, 3, 10, 0.5, False))
        node, relax = CurveRestRelative("r"), CurveRelax("x")
        i = inputs(CurveRestRelative, curve=posed, result=posed, rest_offset=rest_offset(rest, relaxed))
        j = inputs(CurveRelax, curve=posed, iterations=10)
        ours, theirs = [], []
        for _ in range(15):
            ours.append(best_of(lambda: node.compute(i), repeat=1, number=400))
            theirs.append(best_of(lambda: relax.compute(j), repeat=1, number=400))
        print(f"{f'curve_rest_relative, {count} points':34s} {np.median(ours) * 1e6:10.1f} {np.median(theirs) * 1e6:10.1f}")

    rigs = {relative: rigraph.loads(CHAIN.replace("RELATIVE", relative)) for relative in ("false", "true")}
    plugs = {relative: rig.resolve("bump.resculpted_curve") for relative, rig in rigs.items()}
    times = {relative: [] for relative in rigs}
    frame = 1.0
    for relative, rig in rigs.items():
        rig.graph.pull(plugs[relative], frame)
    for _ in range(15):
        for relative, rig in rigs.items():
            start = time.perf_counter()
            for _ in range(100):
                frame += 1.0
                rig.graph.pull(plugs[relative], frame)
            times[relative].append((time.perf_counter() - start) / 100)
    for relative, values in times.items():
        print(f"{f'chain of 3 methods, relative: {relative}':34s} {np.median(values) * 1e6:10.1f}  "
              f"(best {min(values) * 1e6:.1f}; skin of a {rigs[relative].pull('tube.mesh').vertex_count}-vertex "
              f"tube, wrap and methods)")
    extra = (np.median(times["true"]) - np.median(times["false"])) / 3
    print(f"{'  per relative method (medians)':34s} {extra * 1e6:10.1f}")


if __name__ == "__main__":
    main()
