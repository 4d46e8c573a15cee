"""Wire deformers (Singh and Fiume, "Wires", SIGGRAPH 1998; Maya's ``wire``), as
``../shared/design/PEERS.md`` pins them.

A wire curve ``W`` (animated) moves the mesh near a base curve ``R`` (its bind state). Spaces:
the reference mesh, ``R`` and ``W`` are in one space (world space for the nodes); the mesh being
deformed is in that space too.

- Bind (once, on the reference mesh ``P0``): for every vertex ``u_p``, the parameter of the point
  of ``R`` closest to ``p0`` (exact: the curve is projected onto, not sampled), and the density
  ``F = f(|p0 - R(u_p)| / r)`` with ``f(x) = (1 - x^2)^2`` below 1 and 0 beyond (``r`` the
  dropoff distance). Only the vertices with ``F > 0`` are kept; the rest are never touched.
- Deform, with ``c = R(u_p)``: scale about the curve, ``p1 = p + (s - 1) F (p - c)``; rotate
  about ``c`` by ``rotation * F * theta``, ``theta`` the angle from ``R'(u_p)`` to
  ``W'(u_p)`` about their cross product (none when they are parallel); translate by
  ``F (W(u_p) - R(u_p))``; blend ``p + envelope (p' - p)``.

The scale step is written ``p + (s - 1) F (p - c)`` (the page's ``c + (1 + (s - 1) F)(p - c)``
rearranged) and the wire is evaluated as ``R + (W - R)``, the difference curve's control points
being exactly zero when ``W`` equals ``R``: so ``W = R`` with ``s = 1`` gives back every point
bit for bit, as the page requires.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from rigraph.values import readonly
from nodes.values import Curve

from .compiled import bound_points, serial_and_threaded, use_threads
from .curve import closest_parameters, derivative, evaluate, span_coefficients


@dataclass(frozen=True, eq=False)
class WireBinding:
    """A wire's bind data on its reference mesh (bind space).

    - ``vertex_count``: #V of the reference mesh.
    - ``indices``: #A vertices within the dropoff distance of the base curve (``F > 0``), ascending.
    - ``parameters``: #A ``u_p``; ``falloff``: #A densities ``F`` in (0, 1].
    - ``base_points``: #A by 3 ``R(u_p)``; ``base_derivatives``: #A by 3 ``R'(u_p)``.
    - ``base``: the base curve ``R``; ``dropoff_distance``: ``r``.
    """

    vertex_count: int
    indices: np.ndarray
    parameters: np.ndarray
    falloff: np.ndarray
    base_points: np.ndarray
    base_derivatives: np.ndarray
    base: Curve
    dropoff_distance: float

    def __post_init__(self):
        for name in ("indices", "parameters", "falloff", "base_points", "base_derivatives"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    @property
    def affected_count(self) -> int:
        return len(self.indices)

    def __repr__(self):
        return f"WireBinding({self.affected_count} of {self.vertex_count} vertices, r = {self.dropoff_distance:g})"


def wire_density(x) -> np.ndarray:
    """``f(x) = (1 - x^2)^2`` for ``0 <= x < 1``, exactly 0 from 1 on (#V values)."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x < 1.0, (1.0 - x * x) ** 2, 0.0)


def closest_on_curve(curve: Curve, points) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest points of ``curve`` to #V ``points``: ``u`` (#V) and distances (#V).

    A polyline is projected onto every one of its segments (its nearest control points can
    miss the nearest segment); a cubic goes through :func:`nodes.algo.curve.closest_parameters`
    (dense candidates refined by Newton's method to ~1e-12 in ``u``).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if curve.degree != 1:
        return closest_parameters(curve, points)
    a, b = curve.points[:-1], curve.points[1:]
    ab = b - a
    length2 = np.einsum("sd,sd->s", ab, ab)
    best_u = np.zeros(len(points))
    best = np.full(len(points), np.inf)
    segments = len(a)
    for first in range(0, len(points), 4096):  # chunks of vertices, vectorized over segments
        chunk = points[first:first + 4096]
        along = np.einsum("vsd,sd->vs", chunk[:, None] - a[None], ab)
        t = np.clip(np.divide(along, length2, out=np.zeros_like(along), where=length2 > 0), 0.0, 1.0)
        foot = a[None] + t[..., None] * ab[None]
        distance2 = np.einsum("vsd,vsd->vs", chunk[:, None] - foot, chunk[:, None] - foot)
        nearest = np.argmin(distance2, axis=1)
        rows = np.arange(len(chunk))
        best[first:first + 4096] = distance2[rows, nearest]
        best_u[first:first + 4096] = (nearest + t[rows, nearest]) / segments
    return best_u, np.sqrt(best)


def bind_wire(points, base: Curve, dropoff_distance: float) -> WireBinding:
    """Bind a wire on the reference mesh's #V by 3 ``points`` around ``base`` (bind space)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not dropoff_distance > 0.0:
        raise ValueError(f"dropoff_distance must be > 0, got {dropoff_distance}")
    u, distance = closest_on_curve(base, points)
    falloff = wire_density(distance / dropoff_distance)
    affected = np.flatnonzero(falloff > 0.0)
    u = u[affected]
    return WireBinding(len(points), affected, u, falloff[affected], evaluate(base, u).reshape(-1, 3),
                       derivative(base, u).reshape(-1, 3), base, float(dropoff_distance))


def check_wire(binding: WireBinding, wire: Curve) -> None:
    """Raise ``ValueError`` unless ``wire`` has the base curve's degree and control point count."""
    base = binding.base
    if wire.degree != base.degree or wire.points.shape != base.points.shape:
        raise ValueError(f"the wire curve has {len(wire.points)} control points of degree {wire.degree} but the "
                         f"base curve has {len(base.points)} of degree {base.degree}: give both curves the same "
                         f"control point count and degree (the base is the wire's bind state)")


def _difference_coefficients(binding: WireBinding, wire: Curve):
    """Span polynomials of ``W - R`` (#spans by 4 by 3) and of its derivative (#spans by 3 by
    3), padded with zero terms to those of a cubic (which leaves their values exactly as they are)."""
    difference = span_coefficients(Curve(wire.points - binding.base.points, wire.degree))
    spans, terms = difference.shape[:2]
    padded = np.zeros((spans, 4, 3))
    padded[:, :terms] = difference
    powers = np.arange(1, 4)
    return padded, np.ascontiguousarray(padded[:, 1:] * powers[None, :, None] * spans)


@numba.njit(fastmath=True, error_model="numpy", inline="always", cache=True)
def _atan_unit(t):
    """atan(t) for t in [0, 1]: two half-angle reductions (to t <= tan(pi/16)), then the odd
    Taylor series to t^23 (truncation below 1e-18); branch-free, so loops calling it vectorize."""
    u = t / (1.0 + math.sqrt(1.0 + t * t))
    w = u / (1.0 + math.sqrt(1.0 + u * u))
    z = w * w
    s = -1.0 / 23.0
    s = 1.0 / 21.0 + z * s
    s = -1.0 / 19.0 + z * s
    s = 1.0 / 17.0 + z * s
    s = -1.0 / 15.0 + z * s
    s = 1.0 / 13.0 + z * s
    s = -1.0 / 11.0 + z * s
    s = 1.0 / 9.0 + z * s
    s = -1.0 / 7.0 + z * s
    s = 1.0 / 5.0 + z * s
    s = -1.0 / 3.0 + z * s
    s = 1.0 + z * s
    return 4.0 * w * s


@numba.njit(fastmath=True, error_model="numpy", inline="always", cache=True)
def _angle(sine, cosine):
    """atan2(sine, cosine) for sine >= 0, in [0, pi]."""
    r = math.sqrt(sine * sine + cosine * cosine)
    half = 2.0 * _atan_unit(sine / max(r + abs(cosine), 1e-300))
    return half if cosine >= 0.0 else math.pi - half


@numba.njit(fastmath=True, error_model="numpy", inline="always", cache=True)
def _sin_cos(angle):
    """sin and cos of an angle in [0, pi], by Taylor series about pi/2 (to degree 21: truncation
    below 2e-17)."""
    p = angle - 0.5 * math.pi
    z = p * p
    s = 1.0 / 51090942171709440000.0  # the odd terms of sin p, from 1/21! down
    s = -1.0 / 121645100408832000.0 + z * s
    s = 1.0 / 355687428096000.0 + z * s
    s = -1.0 / 1307674368000.0 + z * s
    s = 1.0 / 6227020800.0 + z * s
    s = -1.0 / 39916800.0 + z * s
    s = 1.0 / 362880.0 + z * s
    s = -1.0 / 5040.0 + z * s
    s = 1.0 / 120.0 + z * s
    s = -1.0 / 6.0 + z * s
    s = 1.0 + z * s
    c = 1.0 / 2432902008176640000.0  # the even terms of cos p, from 1/20! down
    c = -1.0 / 6402373705728000.0 + z * c
    c = 1.0 / 20922789888000.0 + z * c
    c = -1.0 / 87178291200.0 + z * c
    c = 1.0 / 479001600.0 + z * c
    c = -1.0 / 3628800.0 + z * c
    c = 1.0 / 40320.0 + z * c
    c = -1.0 / 720.0 + z * c
    c = 1.0 / 24.0 + z * c
    c = -0.5 + z * c
    c = 1.0 + z * c
    return c, -p * s  # sin(angle) = cos(p), cos(angle) = -sin(p)


def _wire_body(points, indices, parameters, falloff, base_points, base_derivatives, difference, slope,
               scale, rotation, envelope, out):
    spans = difference.shape[0]
    for a in numba.prange(indices.shape[0]):
        v = indices[a]
        f = falloff[a]
        x = parameters[a] * spans
        j = min(max(int(math.floor(x)), 0), spans - 1)
        t = x - j
        # (W - R)(u) and its slope: span polynomials padded to cubics, unrolled so the loop over
        # vertices is the innermost one (and vectorizes)
        dx = ((difference[j, 3, 0] * t + difference[j, 2, 0]) * t + difference[j, 1, 0]) * t + difference[j, 0, 0]
        dy = ((difference[j, 3, 1] * t + difference[j, 2, 1]) * t + difference[j, 1, 1]) * t + difference[j, 0, 1]
        dz = ((difference[j, 3, 2] * t + difference[j, 2, 2]) * t + difference[j, 1, 2]) * t + difference[j, 0, 2]
        sx = (slope[j, 2, 0] * t + slope[j, 1, 0]) * t + slope[j, 0, 0]
        sy = (slope[j, 2, 1] * t + slope[j, 1, 1]) * t + slope[j, 0, 1]
        sz = (slope[j, 2, 2] * t + slope[j, 1, 2]) * t + slope[j, 0, 2]
        px, py, pz = points[v, 0], points[v, 1], points[v, 2]
        cx, cy, cz = base_points[a, 0], base_points[a, 1], base_points[a, 2]
        # 1. scale about the curve
        k1 = (scale - 1.0) * f
        x1 = px + k1 * (px - cx)
        y1 = py + k1 * (py - cy)
        z1 = pz + k1 * (pz - cz)
        # 2. rotation from R'(u) to W'(u) = R'(u) + (W - R)'(u), about c
        rx, ry, rz = base_derivatives[a, 0], base_derivatives[a, 1], base_derivatives[a, 2]
        wx, wy, wz = rx + sx, ry + sy, rz + sz
        ax = ry * wz - rz * wy
        ay = rz * wx - rx * wz
        az = rx * wy - ry * wx
        sine = math.sqrt(ax * ax + ay * ay + az * az)
        amount = rotation * f
        # an unchanged slope (W' = R' exactly), parallel slopes or no rotation turn nothing
        if (sx != 0.0 or sy != 0.0 or sz != 0.0) and sine > 0.0 and amount != 0.0:
            sin_angle, cosine = _sin_cos(amount * _angle(sine, rx * wx + ry * wy + rz * wz))
            ax, ay, az = ax / sine, ay / sine, az / sine
            qx, qy, qz = x1 - cx, y1 - cy, z1 - cz
            along = (ax * qx + ay * qy + az * qz) * (1.0 - cosine)
            x1 = cx + qx * cosine + (ay * qz - az * qy) * sin_angle + ax * along
            y1 = cy + qy * cosine + (az * qx - ax * qz) * sin_angle + ay * along
            z1 = cz + qz * cosine + (ax * qy - ay * qx) * sin_angle + az * along
        # 3. translation with the wire
        x1 += f * dx
        y1 += f * dy
        z1 += f * dz
        out[v, 0] = px + envelope * (x1 - px)
        out[v, 1] = py + envelope * (y1 - py)
        out[v, 2] = pz + envelope * (z1 - pz)


_wire_kernels = serial_and_threaded(_wire_body, "_wire", fastmath=True)


def deform_wire(binding: WireBinding, points, wire: Curve, scale: float = 1.0, rotation: float = 1.0,
                envelope: float = 1.0, threaded: bool | None = None) -> np.ndarray:
    """The wire's per-frame deformation of #V by 3 ``points`` (the deformer's input mesh, in the
    bind space of ``binding``) by the wire curve ``wire`` this frame: #V by 3 new points.

    Vertices beyond the dropoff distance are copied bit for bit. ``threaded``: use numba's
    threads (see :func:`nodes.algo.compiled.use_threads`).
    """
    points = bound_points(points, binding.vertex_count, "the wire")
    check_wire(binding, wire)
    out = points.copy()
    if binding.affected_count == 0:
        return out
    difference, slope = _difference_coefficients(binding, wire)
    kernel = _wire_kernels[use_threads(binding.affected_count, threaded)]
    kernel(points, binding.indices, binding.parameters, binding.falloff, binding.base_points,
           binding.base_derivatives, difference, slope, float(scale), float(rotation), float(envelope), out)
    return out


def deform_wire_reference(binding: WireBinding, points, wire: Curve, scale: float = 1.0, rotation: float = 1.0,
                          envelope: float = 1.0) -> np.ndarray:
    """Plain numpy version of :func:`deform_wire` (same contract), for the tests."""
    points = bound_points(points, binding.vertex_count, "the wire")
    check_wire(binding, wire)
    out = points.copy()
    index, f = binding.indices, binding.falloff[:, None]
    if len(index) == 0:
        return out
    difference = Curve(wire.points - binding.base.points, wire.degree)
    d = evaluate(difference, binding.parameters).reshape(-1, 3)
    base_slope = binding.base_derivatives
    wire_slope = base_slope + derivative(difference, binding.parameters).reshape(-1, 3)
    p = points[index]
    c = binding.base_points
    p1 = p + (scale - 1.0) * f * (p - c)
    axis = np.cross(base_slope, wire_slope)
    sine = np.linalg.norm(axis, axis=1)
    angle = rotation * f[:, 0] * np.arctan2(sine, np.einsum("ad,ad->a", base_slope, wire_slope))
    turn = (sine > 0.0) & (angle != 0.0)
    axis = axis[turn] / sine[turn, None]
    q = p1[turn] - c[turn]
    cosine, sin_angle = np.cos(angle[turn])[:, None], np.sin(angle[turn])[:, None]
    rotated = q * cosine + np.cross(axis, q) * sin_angle + axis * np.einsum("ad,ad->a", axis, q)[:, None] * (1 - cosine)
    p1[turn] = c[turn] + rotated
    moved = p1 + f * d
    out[index] = moved if envelope == 1.0 else p + envelope * (moved - p)
    return out
