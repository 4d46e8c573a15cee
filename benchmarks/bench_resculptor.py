"""Resculptor bind and apply on a 100k-vertex mesh, against peers measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_resculptor.py [vertex_count]``

- bind (weld, geodesic distance, curvature, weights) cold, and re-bind after a falloff_distance
  change with the mesh-only solver reused (targets: <= 1.5 s each; issue 9: no slower than
  0.34 s cold and 71 ms re-bind, measured before the weld and exact footprints);
- geodesic accuracy and time against scipy.sparse.csgraph's edge-graph Dijkstra, on an exact
  great-circle arc source (mean relative error against the exact distance);
- apply per frame (target <= 1 ms) against the plain numpy reference, both modes.
"""
from __future__ import annotations

import os

# On this 2-core machine OpenBLAS's worker threads keep spinning after a BLAS call (ConvexHull,
# norms) and take the cores from numba's parallel kernels: a 0.4 ms apply measured 5 ms. A rig
# process would set the same (or use threadpoolctl); it must be set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.csgraph as csgraph  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

from nodes.algo.apply import apply_resculptor, apply_resculptor_reference
from nodes.algo.bind import bind_resculptor
from nodes.algo.geodesic import GeodesicSolver
from nodes.algo.topology import weld_surface
from nodes.values import Curve


def sphere(count):
    i = np.arange(count) + 0.5
    phi = np.arccos(1 - 2 * i / count)
    theta = np.pi * (1 + 5**0.5) * i
    points = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    faces = ConvexHull(points).simplices.copy()
    normal = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    flip = np.einsum("ij,ij->i", normal, points[faces].mean(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    return points, faces


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def main(count=100_000):
    points, faces = sphere(count)
    angle = np.linspace(-0.6, 0.9, 10)
    curve = Curve(np.c_[np.cos(angle), np.sin(angle), 0.15 * np.sin(3 * angle)] * 1.0, 3)
    params = dict(falloff_curvature=1.5, volume_distance=0.4, volume_width=0.5)
    print(f"mesh: {len(points)} vertices, {len(faces)} faces; curve: {len(curve.points)} control points")

    # warm the compiled kernels on a small mesh first (numba caches them on disk)
    small_p, small_f = sphere(2000)
    bind_resculptor(small_p, small_f, curve, 0.3, **params)

    t_weld, _ = best_of(lambda: weld_surface(points, faces), 3)
    t_solver, solver = best_of(lambda: GeodesicSolver(points, faces), 3)
    t_cold, binding = best_of(lambda: bind_resculptor(points, faces, curve, 0.5, **params), 3)
    t_rebind, rebound = best_of(lambda: bind_resculptor(points, faces, curve, 0.35, solver=solver, **params), 3)
    print(f"bind, cold (solver included):        {t_cold * 1e3:8.1f} ms  ({binding.active_count} active vertices)"
          f"  target <= 1500 ms")
    print(f"  of which the mesh-only solver:     {t_solver * 1e3:8.1f} ms (its weld alone: {t_weld * 1e3:.1f} ms)")
    print(f"re-bind, falloff_distance 0.5->0.35: {t_rebind * 1e3:8.1f} ms  ({rebound.active_count} active)"
          f"  target <= 1500 ms")

    # geodesic accuracy: exact equator arc source
    lon0, lon1 = -0.5, 0.8
    lon = np.linspace(lon0, lon1, 3000)
    arc = np.c_[np.cos(lon), np.sin(lon), np.zeros_like(lon)]
    lat = np.arcsin(np.clip(points[:, 2], -1, 1))
    plon = np.arctan2(points[:, 1], points[:, 0])
    ends = [np.array([np.cos(a), np.sin(a), 0.0]) for a in (lon0, lon1)]
    exact = np.where((plon >= lon0) & (plon <= lon1), np.abs(lat),
                     np.minimum(*(np.arccos(np.clip(points @ e, -1, 1)) for e in ends)))
    t_fmm, field = best_of(lambda: solver.solve(arc, 0.5), 3)
    e = np.r_[faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]
    w = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    graph = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(points),) * 2).tocsr()
    foot = solver.footprint(arc)  # (the sphere has no seams: welded indices are vertex indices)
    seeds = np.unique(foot.corners.ravel())
    seed_d = np.full(len(points), np.inf)
    np.minimum.at(seed_d, foot.corners.ravel(),
                  np.linalg.norm(points[foot.corners] - foot.points[:, None], axis=2).ravel())
    # csgraph: a virtual source joined to the footprint vertices by their exact distances
    n = len(points)
    extra = sp.coo_matrix((seed_d[seeds], (np.full(len(seeds), n), seeds)), shape=(n + 1, n + 1))
    big = (sp.block_diag([graph, sp.csr_matrix((1, 1))]) + extra).tocsr()
    t_dij, dij = best_of(lambda: csgraph.dijkstra(big, directed=False, indices=n, limit=1.0)[:n], 3)
    mask = (exact > 0.02) & (exact < 0.45)
    err_fmm = np.mean(np.abs(field.distance[mask] - exact[mask]) / exact[mask])
    err_dij = np.mean(np.abs(dij[mask] - exact[mask]) / exact[mask])
    print(f"geodesic (footprint + fast marching): {t_fmm * 1e3:7.1f} ms, mean relative error {100 * err_fmm:.2f}%")
    print(f"csgraph Dijkstra (edge graph, same start): {t_dij * 1e3:7.1f} ms, mean relative error "
          f"{100 * err_dij:.2f}%  -> {err_dij / err_fmm:.1f}x the error, {t_dij / t_fmm:.2f}x the time")

    # apply per frame
    rng = np.random.default_rng(0)
    rk = curve.with_points(curve.points + 0.02 * rng.normal(size=curve.points.shape))
    rr = rk.with_points(rk.points + 0.05 * rng.normal(size=curve.points.shape))
    vin = np.array(points)
    for mode in ("parametric", "arclength"):
        apply_resculptor(binding, vin, rk, rr, mode)
        t_fast, fast = best_of(lambda: apply_resculptor(binding, vin, rk, rr, mode), 50)
        t_ref, slow = best_of(lambda: apply_resculptor_reference(binding, vin, rk, rr, mode), 5)
        print(f"apply {mode:10s} ({binding.active_count} active of {len(points)}): {t_fast * 1e3:6.2f} ms "
              f"(target <= 1 ms); numpy reference {t_ref * 1e3:6.2f} ms -> {t_ref / t_fast:.1f}x; "
              f"max difference {np.abs(fast - slow).max():.1e}")
    copy_time, _ = best_of(lambda: vin.copy(), 50)
    print(f"  (copying the #V by 3 output array alone: {copy_time * 1e3:.2f} ms)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
