"""Per-frame cost of the curve functions and of the wrap, against naive peers in the same run.

    python benchmarks/bench_curve.py

A 64-point cubic curve and 100k parameters (one per vertex of a 100k-vertex mesh): evaluation,
derivative, the arclength table and u(s), against scipy's BSpline built per call and a dense
linear arclength table; closest points (bind time); the wrap's per-frame apply of 64 control
points on a 100k-vertex mesh against a per-point Python loop.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import BSpline
from scipy.spatial import cKDTree

from nodes.algo import curve as cv
from nodes.algo.wrap import apply_wrap, bind_wrap, face_frames
from nodes.values import Curve


def best_ms(function, repeat=15):
    function()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * min(times)


def row(name, ours, peer, peer_name, note=""):
    print(f"{name:<34} {ours:9.3f} ms   {peer_name:<28} {peer:9.3f} ms   x{peer / ours:6.1f}  {note}")


def main():
    rng = np.random.default_rng(0)
    angle = np.linspace(0, 3 * np.pi, 64)
    curve = Curve(np.stack([np.cos(angle) * (1 + 0.1 * angle), np.sin(angle), 0.2 * angle], axis=1), 3)
    u = rng.random(100_000)
    s = rng.random(100_000)
    knots = cv.knots(curve)
    print("64-point cubic, 100k parameters (best of 15)")
    row("evaluate", best_ms(lambda: cv.evaluate(curve, u)),
        best_ms(lambda: BSpline(knots, curve.points, 3)(u)), "scipy BSpline per call")
    basis = cv.basis_matrix(curve, u)
    row("evaluate (bind-time basis, B @ P)", best_ms(lambda: basis @ curve.points),
        best_ms(lambda: BSpline(knots, curve.points, 3)(u)), "scipy BSpline per call")
    row("derivative", best_ms(lambda: cv.derivative(curve, u)),
        best_ms(lambda: BSpline(knots, curve.points, 3).derivative()(u)), "scipy BSpline.derivative")

    table = cv.arclength_table(curve)
    fine = cv.arclength_table(curve, samples=4096)

    def naive_table(count=2048):
        grid = np.linspace(0, 1, count)
        points = BSpline(knots, curve.points, 3)(grid)
        lengths = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return grid, lengths / lengths[-1]

    grid, naive_s = naive_table()
    truth = fine.u_of_s(s)
    error_ours = np.abs(table.u_of_s(s) - truth).max()
    error_naive = np.abs(np.interp(s, naive_s, grid) - truth).max()
    row("arclength table (per frame)", best_ms(lambda: cv.arclength_table(curve)),
        best_ms(naive_table), "2048-chord linear table")
    row("s_of_u", best_ms(lambda: table.s_of_u(u)), best_ms(lambda: np.interp(u, grid, naive_s)), "np.interp linear table")
    row("u_of_s", best_ms(lambda: table.u_of_s(s)), best_ms(lambda: np.interp(s, naive_s, grid)), "np.interp linear table",
        f"max u error {error_ours:.1e} vs {error_naive:.1e}")
    row("u_of_s numpy reference", best_ms(lambda: cv._u_of_s_reference(table.s, table.poly, s)),
        best_ms(lambda: table.u_of_s(s)), "compiled u_of_s")

    queries = cv.evaluate(curve, rng.random(100_000)) + rng.normal(scale=0.1, size=(100_000, 3))
    dense = cv.evaluate(curve, np.linspace(0, 1, 200_001))
    row("closest_parameters (bind)", best_ms(lambda: cv.closest_parameters(curve, queries), repeat=3),
        best_ms(lambda: cKDTree(dense).query(queries), repeat=3), "cKDTree, 200k samples",
        "(exact vs 5e-6 in u)")
    samples = np.linspace(0, 1, 256)
    row("rotation_minimizing_frames (256)", best_ms(lambda: cv.rotation_minimizing_frames(curve, samples)),
        best_ms(lambda: _rmf_loop(curve, samples)), "per-sample Python loop")

    # Wrap: 64 control points on a 100k-vertex tube.
    rows, cols = 400, 250
    theta = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    a, z = np.meshgrid(theta, np.linspace(0, 4, rows))
    mesh = np.stack([np.cos(a).ravel(), np.sin(a).ravel(), z.ravel()], axis=1)
    faces = []
    for r in range(rows - 1):
        base = r * cols + np.arange(cols)
        nxt = r * cols + (np.arange(cols) + 1) % cols
        faces += [np.stack([base, nxt, nxt + cols], 1), np.stack([base, nxt + cols, base + cols], 1)]
    faces = np.concatenate(faces)
    control = np.stack([1.1 * np.cos(np.linspace(0, 2, 64)), 1.1 * np.sin(np.linspace(0, 2, 64)),
                        np.linspace(0.5, 3.5, 64)], axis=1)
    print(f"\nwrap: 64 control points on a {len(mesh)}-vertex mesh")
    start = time.perf_counter()
    binding = bind_wrap(mesh, faces, control)
    print(f"{'bind_wrap (once)':<34} {1e3 * (time.perf_counter() - start):9.3f} ms")
    start = time.perf_counter()
    blended = bind_wrap(mesh, faces, control, blend_radius=0.1)
    print(f"{'bind_wrap blend 0.1 (once)':<34} {1e3 * (time.perf_counter() - start):9.3f} ms"
          f"   ({len(blended.owner)} face bindings)")
    deformed = mesh * [1.0, 1.0, 0.8]
    row("apply_wrap", best_ms(lambda: apply_wrap(binding, deformed)),
        best_ms(lambda: _apply_loop(binding, deformed)), "per-point Python loop")
    row("apply_wrap, blended", best_ms(lambda: apply_wrap(blended, deformed)),
        best_ms(lambda: _apply_loop(blended, deformed)), "per-point Python loop")


def _rmf_loop(curve, u):
    x = cv.evaluate(curve, u)
    t = cv.unit_tangents(curve, u)
    r = [cv.default_normal(t[0])]
    for i in range(len(u) - 1):
        v1 = x[i + 1] - x[i]
        c1 = v1 @ v1
        rl = r[-1] - 2 / c1 * (v1 @ r[-1]) * v1
        tl = t[i] - 2 / c1 * (v1 @ t[i]) * v1
        v2 = t[i + 1] - tl
        c2 = v2 @ v2
        r.append(rl - 2 / c2 * (v2 @ rl) * v2)
    return np.array(r)


def _apply_loop(binding, points):
    result = np.zeros((binding.point_count, 3))
    for row_index in range(len(binding.owner)):
        corners = points[binding.face_vertices[row_index]]
        foot = binding.barycentric[row_index] @ corners
        frame = face_frames(corners[None])[0]
        result[binding.owner[row_index]] += binding.weights[row_index] * (foot + frame @ binding.offsets[row_index])
    return result


if __name__ == "__main__":
    main()
