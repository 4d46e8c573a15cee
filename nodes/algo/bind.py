"""Resculptor bind: per-vertex curve parameters, distances, curvature and weights.

Computed once from the reference mesh ``M0``, the reference curve ``R0`` and the bind
parameters (``shared/design/RESCULPTOR.md``, Bind). What depends on the mesh alone (the
:class:`~nodes.algo.geodesic.GeodesicSolver`: adjacency, normals, k-d tree) is built apart and
passed in again, so a bind-parameter change re-binds without it. Everything else is restricted to
the vertices within ``max(falloff_distance, volume_distance)`` of the curve, found by the
geodesic marcher (which stops there) or by a k-d tree of curve samples (Euclidean).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from rigraph.values import readonly
from nodes.algo import curve as curves
from nodes.algo.curvature import accumulated_curvature
from nodes.algo.falloff import donut, shifted_gaussian
from nodes.algo.geodesic import GeodesicSolver
from nodes.values import Curve

#: Footprint samples per mean edge length along the curve (geodesic mode).
SAMPLES_PER_EDGE = 4
_MAX_SAMPLES = 50_000


@dataclass(frozen=True, eq=False)
class ResculptorBinding:
    """Result of :func:`bind_resculptor` for a #V-vertex reference mesh and a curve ``R0``.

    Per vertex (#V arrays, read-only): ``u`` (parameter of the closest point of ``R0``; NaN
    outside the region searched), ``s`` (its normalized arclength on ``R0``), ``distance``
    (``d_i``, surface or Euclidean; ``inf`` beyond the falloff), ``curvature`` (``c_i`` in
    radians; 0 in Euclidean mode, ``inf`` where not reached), ``weights`` (``w_i``) and
    ``volume_weights`` (``h_i``).

    Per active vertex (the #A vertices with ``w > 0`` or ``h > 0``, the only ones apply
    touches): ``active`` (#A indices), ``active_u``, ``active_s``, ``active_weights``,
    ``active_volume_weights`` (#A), ``basis`` and ``basis_derivative`` (#A by #P CSR: the
    B-spline basis of ``R0`` at ``u_i`` and its ``u``-derivative, so ``basis @ curve.points`` is
    ``C(u_i)`` for any curve with ``R0``'s control point count and degree) and ``bind_speed``
    (#A ``|R0'(u_i)|``).

    The curve: ``curve`` (``R0``), ``table`` (its arclength table), ``length`` (``L_R0``).
    The parameters it was bound with: ``falloff_distance``, ``falloff_curvature``,
    ``distance_metric``, ``volume_distance``, ``volume_width``.
    """

    vertex_count: int
    u: np.ndarray
    s: np.ndarray
    distance: np.ndarray
    curvature: np.ndarray
    weights: np.ndarray
    volume_weights: np.ndarray
    active: np.ndarray
    active_u: np.ndarray
    active_s: np.ndarray
    active_weights: np.ndarray
    active_volume_weights: np.ndarray
    basis: scipy.sparse.csr_matrix
    basis_derivative: scipy.sparse.csr_matrix
    bind_speed: np.ndarray
    curve: Curve
    table: curves.ArclengthTable
    length: float
    falloff_distance: float
    falloff_curvature: float
    distance_metric: str
    volume_distance: float
    volume_width: float

    @property
    def active_count(self) -> int:
        return len(self.active)

    def __repr__(self):
        return (f"ResculptorBinding({self.active_count} of {self.vertex_count} vertices active, "
                f"{self.distance_metric}, D={self.falloff_distance:g})")


def curve_samples(curve: Curve, spacing: float, table=None) -> np.ndarray:
    """Points of ``curve`` evenly spaced in arclength, at most ``spacing`` apart (#S by 3)."""
    table = curves.arclength_table(curve) if table is None else table
    count = int(np.clip(np.ceil(table.length / max(spacing, 1e-300)) + 1, 64, _MAX_SAMPLES))
    return curves.evaluate(curve, table.u_of_s(np.linspace(0.0, 1.0, count)))


def bind_resculptor(points, faces, curve: Curve, falloff_distance: float, falloff_curvature: float,
                    distance_metric: str = "geodesic", volume_distance: float = 1.0,
                    volume_width: float = 0.5, solver: GeodesicSolver | None = None,
                    where: str = "resculptor bind") -> ResculptorBinding:
    """Bind a resculptor curve to a reference mesh.

    - ``points``: #V by 3 reference mesh positions; ``faces``: #F by 3 triangles (needed for
      geodesic distance); ``curve``: ``R0``, in the same space.
    - ``falloff_distance`` (``D``) and ``falloff_curvature`` (``K``, radians): the primary
      weight is ``w = G(d / D) G(c / K)``; in Euclidean mode ``c = 0``.
    - ``volume_distance`` (``Dv``) and ``volume_width`` (``sigma`` in (0, 1)): the secondary
      weight is ``h = donut(d / Dv, sigma)``.
    - ``solver``: a :class:`GeodesicSolver` of the same mesh to reuse (built when None).
    - ``where``: names the caller in error messages.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{where}: reference points must be #V by 3, got shape {points.shape}")
    for name, value in (("falloff_distance", falloff_distance), ("falloff_curvature", falloff_curvature),
                        ("volume_distance", volume_distance)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{where}: {name} must be a finite number > 0, got {value}")
    if not 0.0 < volume_width < 1.0:
        raise ValueError(f"{where}: volume_width must be in (0, 1), got {volume_width}")
    if distance_metric not in ("geodesic", "euclidean"):
        raise ValueError(f"{where}: distance_metric must be 'geodesic' or 'euclidean', got {distance_metric!r}")
    if not np.all(np.isfinite(curve.points)):
        raise ValueError(f"{where}: the curve has NaN or infinite control points")
    count = len(points)
    reach = max(falloff_distance, volume_distance)
    table = curves.arclength_table(curve)

    if distance_metric == "geodesic":
        if solver is None:
            solver = GeodesicSolver(points, faces)
        elif solver.vertex_count != count:
            raise ValueError(f"{where}: the geodesic solver is for {solver.vertex_count} vertices, "
                             f"the mesh has {count}")
        spacing = solver.mean_edge / SAMPLES_PER_EDGE if solver.mean_edge > 0 else table.length / 1024
        field = solver.solve(curve_samples(curve, spacing, table), reach, max_offset=reach)
        distance = np.array(field.distance)
        curvature = np.array(accumulated_curvature(field, solver.vertex_normals))
        region = np.sort(field.order)
        u_region, _ = curves.closest_parameters(curve, points[region])
        if len(region) == 0:
            u_region = np.zeros(0)
    else:
        samples = curve_samples(curve, table.length / 2048, table)
        spacing = np.max(np.linalg.norm(np.diff(samples, axis=0), axis=1)) if len(samples) > 1 else 0.0
        near, _ = cKDTree(samples).query(points, k=1, distance_upper_bound=reach + spacing)
        region = np.flatnonzero(np.isfinite(near))
        u_region, d_region = curves.closest_parameters(curve, points[region])
        u_region, d_region = np.asarray(u_region, float), np.asarray(d_region, float)
        distance = np.full(count, np.inf)
        distance[region] = d_region
        curvature = np.zeros(count)

    d_region = distance[region]
    w_region = shifted_gaussian(d_region / falloff_distance) * shifted_gaussian(curvature[region] / falloff_curvature)
    h_region = donut(d_region / volume_distance, volume_width)
    keep = (w_region > 0) | (h_region > 0)
    active = region[keep]
    active_u = u_region[keep]
    active_s = table.s_of_u(active_u) if len(active_u) else np.zeros(0)

    u = np.full(count, np.nan)
    u[region] = u_region
    s = np.full(count, np.nan)
    s[active] = active_s
    weights = np.zeros(count)
    weights[region] = w_region
    volume_weights = np.zeros(count)
    volume_weights[region] = h_region

    basis = curves.basis_matrix(curve, active_u).tocsr()
    basis_derivative = curves.basis_matrix(curve, active_u, order=1).tocsr()
    for matrix in (basis, basis_derivative):
        matrix.sort_indices()
        for array in (matrix.data, matrix.indices, matrix.indptr):
            array.flags.writeable = False
    bind_speed = basis_speed(basis_derivative, np.asarray(curve.points))

    return ResculptorBinding(
        vertex_count=count,
        u=readonly(u), s=readonly(s), distance=readonly(distance), curvature=readonly(curvature),
        weights=readonly(weights), volume_weights=readonly(volume_weights),
        active=readonly(active.astype(np.int64)), active_u=readonly(active_u),
        active_s=readonly(active_s), active_weights=readonly(w_region[keep]),
        active_volume_weights=readonly(h_region[keep]),
        basis=basis, basis_derivative=basis_derivative, bind_speed=readonly(bind_speed),
        curve=curve, table=table, length=float(table.length),
        falloff_distance=float(falloff_distance), falloff_curvature=float(falloff_curvature),
        distance_metric=distance_metric, volume_distance=float(volume_distance),
        volume_width=float(volume_width),
    )


def basis_speed(basis_derivative, control_points) -> np.ndarray:
    """``|B' @ P|`` per row (#A), summed in the same order as the apply kernel, so that an
    unchanged curve gives a length ratio of exactly 1."""
    return _row_norms(basis_derivative.indptr, basis_derivative.indices, basis_derivative.data,
                      np.ascontiguousarray(control_points, dtype=np.float64))


@numba.njit(cache=True)
def _row_norms(indptr, indices, data, control_points):
    rows = indptr.shape[0] - 1
    out = np.empty(rows)
    for j in range(rows):
        x = 0.0
        y = 0.0
        z = 0.0
        for k in range(indptr[j], indptr[j + 1]):
            p = indices[k]
            x += data[k] * control_points[p, 0]
            y += data[k] * control_points[p, 1]
            z += data[k] * control_points[p, 2]
        out[j] = np.sqrt(x * x + y * y + z * z)
    return out
