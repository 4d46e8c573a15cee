"""Accumulated curvature along geodesic paths (resculptor bind, step 3).

``c_i`` is the total turning angle of the surface normal along the geodesic path from the curve's
footprint to vertex ``i``, in radians. It stops a resculptor's influence from wrapping around
sharp features (from the neck round the underside of the jaw).

How it is measured: the geodesic marcher (``nodes/algo/geodesic.py``) records, for every vertex
``C`` it reaches, the mesh edge ``AB`` through which its distance arrived and where on that edge
the path crossed (``t``, 0 at ``A``). Vertices are visited in the order the marcher accepted them
(increasing distance), so ``A`` and ``B`` are done before ``C``, and

    c_C = (1 - t) c_A + t c_B + angle(n_X, n_C),   n_X = normalize((1 - t) n_A + t n_B)

with angle-weighted vertex normals ``n``: the turning accumulated up to the crossing point ``X``
(interpolated along the edge, as the normal is) plus the turning of the normal from ``X`` to
``C`` along the last straight piece of the path. A fixed start vertex (a corner of a footprint
face) starts from the angle between the normal at its footprint point and its own normal. On a
sphere of radius ``r`` this gives ``d / r``; over a sharp crease of angle ``a`` it adds ``a``
(the vertex normals on the crease are halfway, so it is added in two halves), which is what
makes ``falloff_curvature`` cut the influence there. Why not steepest descent of the distance
field: the marcher's own upwind edges *are* the discrete path, so no second tracing (and its
step-size choice) is needed, and the work is one compiled pass over the reached vertices.
"""
from __future__ import annotations

import numba
import numpy as np

from rigraph.values import readonly


def accumulated_curvature(field, vertex_normals) -> np.ndarray:
    """#V accumulated normal turning (radians) along the geodesic paths of ``field`` (a
    :class:`nodes.algo.geodesic.GeodesicField`), with ``vertex_normals`` #V by 3 unit normals;
    ``inf`` where the field did not reach."""
    normals = np.ascontiguousarray(vertex_normals, dtype=np.float64)
    seed_normals = np.ascontiguousarray(field.seed_normals, dtype=np.float64).reshape(-1, 3)
    result = _accumulate(np.ascontiguousarray(field.order), np.ascontiguousarray(field.parent_a),
                         np.ascontiguousarray(field.parent_b), np.ascontiguousarray(field.parent_t),
                         np.ascontiguousarray(field.seeds), seed_normals, normals)
    return readonly(result)


@numba.njit(cache=True)
def _angle(n1, n2):
    cx = n1[1] * n2[2] - n1[2] * n2[1]
    cy = n1[2] * n2[0] - n1[0] * n2[2]
    cz = n1[0] * n2[1] - n1[1] * n2[0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), n1 @ n2)


@numba.njit(cache=True)
def _accumulate(order, parent_a, parent_b, parent_t, seeds, seed_normals, normals):
    count = normals.shape[0]
    c = np.full(count, np.inf)
    seed_index = np.full(count, -1, np.int64)
    for k in range(seeds.shape[0]):
        seed_index[seeds[k]] = k
    for j in range(order.shape[0]):
        v = order[j]
        k = seed_index[v]
        if k >= 0:
            c[v] = _angle(seed_normals[k], normals[v])
            continue
        a = parent_a[v]
        b = parent_b[v]
        t = parent_t[v]
        nx = (1.0 - t) * normals[a] + t * normals[b]
        length = np.sqrt(nx @ nx)
        turn = 0.0
        if length > 0.0:
            turn = _angle(nx / length, normals[v])
        c[v] = (1.0 - t) * c[a] + t * c[b] + turn
    return c
