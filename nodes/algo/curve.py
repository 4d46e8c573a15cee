"""Curves: evaluation, derivatives, arclength, closest points and rotation-minimizing frames.

Pure functions on :class:`nodes.values.Curve`: a cubic B-spline with clamped, uniform knots, or
a polyline (degree 1), with parameter ``u`` in [0, 1]. Every span ``j`` of a curve with #P
control points and degree ``p`` covers ``u`` in ``[j / n, (j + 1) / n]`` (``n = #P - p`` spans);
inside it the curve is a polynomial of degree ``p`` in the local parameter ``t = u n - j``.
:func:`span_coefficients` gives those polynomials (a power basis in ``t``), which is what the fast
paths evaluate; :func:`basis_matrix` gives the B-spline basis itself (``points = B @ P``) for
fitting and for evaluating fixed parameters many times.

Spaces: a curve's points are in whatever space its producer says (world space for the nodes);
every function here returns points and vectors in that same space.

Per-frame paths (:func:`evaluate`, :func:`derivative`, :class:`ArclengthTable`) have no Python
loop over samples; above a few thousand parameters they run compiled numba kernels, each with the
plain numpy code kept as its reference (``*_reference`` functions, compared in the tests).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from rigraph.values import readonly
from nodes.values import Curve

#: Above this many parameters, evaluation uses the compiled kernels.
_COMPILED_FROM = 2048

#: Arclength table sub-intervals per span (cubic). See :class:`ArclengthTable` for the accuracy.
DEFAULT_SAMPLES_PER_SPAN = 32

_GAUSS_T, _GAUSS_W = np.polynomial.legendre.leggauss(6)
_GAUSS_T = readonly(0.5 * (_GAUSS_T + 1.0))  # nodes on [0, 1]
_GAUSS_W = readonly(0.5 * _GAUSS_W)


# ----------------------------------------------------------------------------------------------
# Knots and basis


@lru_cache(maxsize=256)
def _knots(count: int, degree: int) -> np.ndarray:
    spans = count - degree
    interior = np.arange(1, spans) / spans
    return readonly(np.concatenate([np.zeros(degree + 1), interior, np.ones(degree + 1)]))


def knots(curve: Curve) -> np.ndarray:
    """The clamped uniform knot vector: #P + degree + 1 values (read-only).

    ``degree + 1`` zeros, the interior knots ``j / n`` for ``j = 1..n-1`` (``n = #P - degree``
    spans) and ``degree + 1`` ones. A polyline (degree 1) puts control point ``j`` at
    ``u = j / (#P - 1)``.
    """
    return _knots(len(curve.points), curve.degree)


def span_count(curve: Curve) -> int:
    """Number of polynomial spans: #P - degree."""
    return len(curve.points) - curve.degree


def _basis_functions(knot_vector, degree, u, span=None):
    """Nonzero B-spline basis functions at ``u`` (Cox-de Boor, Piegl & Tiller A2.2, vectorized).

    Returns ``first`` (#S, index of the first nonzero basis function) and ``values``
    (#S by degree + 1). ``span`` (#S knot-span indices) may force the span (for sampling a span
    up to its end).
    """
    u = np.asarray(u, dtype=np.float64)
    count = len(knot_vector) - degree - 1
    if span is None:
        span = np.searchsorted(knot_vector, u, side="right") - 1
    span = np.clip(span, degree, count - 1)
    values = np.zeros((len(u), degree + 1))
    values[:, 0] = 1.0
    left = np.zeros((len(u), degree + 1))
    right = np.zeros((len(u), degree + 1))
    for j in range(1, degree + 1):
        left[:, j] = u - knot_vector[span + 1 - j]
        right[:, j] = knot_vector[span + j] - u
        saved = np.zeros(len(u))
        for r in range(j):
            temp = values[:, r] / (right[:, r + 1] + left[:, j - r])
            values[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        values[:, j] = saved
    return span - degree, values


def _as_parameters(u):
    u = np.asarray(u, dtype=np.float64)
    scalar = u.ndim == 0
    u = np.atleast_1d(u).ravel()
    if len(u) and not np.isfinite(u.sum()):
        raise ValueError("curve parameters must be finite numbers")
    if len(u) and (u.min() < 0.0 or u.max() > 1.0):
        u = np.clip(u, 0.0, 1.0)
    return u, scalar


def basis_matrix(curve: Curve, u, order: int = 0) -> scipy.sparse.csr_matrix:
    """The B-spline basis at parameters ``u``: #S by #P sparse (CSR), ``B @ curve.points``
    is #S by 3 points (``order`` 0) or ``order``-th derivatives with respect to ``u``.

    It depends only on ``u``, the control point count and the degree, so a caller evaluating the
    same parameters on a changing curve builds it once (bind time) and multiplies per frame.
    Parameters are clamped to [0, 1].
    """
    u, _ = _as_parameters(u)
    count, degree = len(curve.points), curve.degree
    if order < 0:
        raise ValueError(f"derivative order must be >= 0, got {order}")
    if order > degree:
        return scipy.sparse.csr_matrix((len(u), count))
    # The derivative of a B-spline is a B-spline of degree p - 1 on the inner knots, whose
    # control points are differences of the original ones: B^(k) = B_{p-k} @ D_k ... D_1.
    chain = scipy.sparse.identity(count, format="csr")
    knot_vector, p = _knots(count, degree), degree
    for _ in range(order):
        n = chain.shape[0]
        scale = p / (knot_vector[p + 1:p + n] - knot_vector[1:n])
        diff = scipy.sparse.diags([-scale, scale], [0, 1], shape=(n - 1, n), format="csr")
        chain = diff @ chain
        knot_vector, p = knot_vector[1:-1], p - 1
    first, values = _basis_functions(knot_vector, p, u)
    rows = np.repeat(np.arange(len(u)), p + 1)
    cols = (first[:, None] + np.arange(p + 1)).ravel()
    basis = scipy.sparse.csr_matrix((values.ravel(), (rows, cols)), shape=(len(u), chain.shape[0]))
    return (basis @ chain).tocsr()


@lru_cache(maxsize=256)
def _span_matrices(count: int, degree: int) -> np.ndarray:
    """#spans by (degree + 1) powers by (degree + 1) local control points: the power-basis
    coefficients (in the span's local ``t``) of the basis functions nonzero on each span."""
    spans = count - degree
    knot_vector = _knots(count, degree)
    # Chebyshev nodes inside (0, 1): well-conditioned, and never on a span's end.
    t = 0.5 * (1.0 - np.cos((2 * np.arange(degree + 1) + 1) * np.pi / (2 * (degree + 1))))
    vandermonde = t[:, None] ** np.arange(degree + 1)
    span_index = np.repeat(np.arange(spans), degree + 1)
    u = (span_index + np.tile(t, spans)) / spans
    _, values = _basis_functions(knot_vector, degree, u, span=span_index + degree)
    values = values.reshape(spans, degree + 1, degree + 1)
    matrices = np.linalg.solve(vandermonde[None], values)
    matrices[np.abs(matrices) < 1e-14] = 0.0
    return readonly(matrices)


def span_coefficients(curve: Curve) -> np.ndarray:
    """#spans by (degree + 1) by 3: span ``j`` is ``C(u) = sum_k c[j, k] t^k`` with
    ``t = u * #spans - j`` in [0, 1] (for compiled kernels elsewhere; see :func:`evaluate`).
    Compiled (each resculptor apply asks for two a frame); :func:`span_coefficients_reference`
    is the numpy version."""
    matrices = _span_matrices(len(curve.points), curve.degree)
    return _span_products(matrices, curve.points)


def span_coefficients_reference(curve: Curve) -> np.ndarray:
    """Plain numpy :func:`span_coefficients`."""
    matrices = _span_matrices(len(curve.points), curve.degree)
    spans, degree = matrices.shape[0], curve.degree
    local = curve.points[np.arange(spans)[:, None] + np.arange(degree + 1)]
    return np.einsum("skj,sjd->skd", matrices, local)


@numba.njit(error_model="numpy", cache=True)
def _span_products(matrices, points):
    """``c[s, k, d] = sum_j matrices[s, k, j] points[s + j, d]`` (#spans by #terms by #terms
    ``matrices``, #P by 3 ``points``), summed over ``j`` in order."""
    spans, terms = matrices.shape[0], matrices.shape[1]
    out = np.zeros((spans, terms, 3))
    for s in range(spans):
        for k in range(terms):
            for j in range(terms):
                m = matrices[s, k, j]
                for d in range(3):
                    out[s, k, d] += m * points[s + j, d]
    return out


@numba.njit(error_model="numpy", cache=True)
def _cubic_products(matrices, points):
    """:func:`_span_products` padded with zero terms to a cubic's four (#spans by 4 by 3), so one
    kernel evaluates polylines and cubics alike (``0 t + c`` is ``c``: every value as it is)."""
    products = _span_products(matrices, points)
    padded = np.zeros((products.shape[0], 4, 3))
    padded[:, :products.shape[1]] = products
    return padded

def _derivative_coefficients(coefficients: np.ndarray, order: int) -> np.ndarray:
    """Coefficients of the ``order``-th derivative with respect to ``u`` (same layout; a new
    array). Compiled, as each resculptor apply asks for one a frame;
    :func:`_derivative_coefficients_reference` is the numpy version."""
    coefficients = np.ascontiguousarray(coefficients, dtype=np.float64)
    if order >= coefficients.shape[1]:
        return np.zeros((coefficients.shape[0], 1, 3))
    return _differentiated(coefficients, int(order))


def _derivative_coefficients_reference(coefficients: np.ndarray, order: int) -> np.ndarray:
    """Plain numpy :func:`_derivative_coefficients`."""
    spans, terms, _ = coefficients.shape
    result = np.array(coefficients, dtype=np.float64)
    for _ in range(order):
        if result.shape[1] == 1:
            return np.zeros((spans, 1, 3))
        powers = np.arange(1, result.shape[1])
        result = result[:, 1:] * powers[None, :, None] * spans
    return result


@numba.njit(error_model="numpy", cache=True)
def _differentiated(coefficients, order):
    """``order`` < #terms times: term ``k`` becomes term ``k - 1`` times ``k`` times #spans
    (``(c k) spans``, the numpy version's order of operations)."""
    spans, terms = coefficients.shape[0], coefficients.shape[1]
    result = coefficients.copy()
    for step in range(order):
        width = terms - step - 1
        next_result = np.empty((spans, width, 3))
        for s in range(spans):
            for k in range(width):
                power = float(k + 1)
                for d in range(3):
                    next_result[s, k, d] = result[s, k + 1, d] * power * spans
        result = next_result
    return result


# ----------------------------------------------------------------------------------------------
# Evaluation


def _locate(spans: int, u: np.ndarray):
    x = u * spans
    span = np.minimum(np.floor(x), spans - 1).astype(np.int64)
    return span, x - span


def _horner_reference(coefficients, u):
    span, t = _locate(coefficients.shape[0], u)
    gathered = coefficients[span]
    result = gathered[:, -1].copy()
    for k in range(coefficients.shape[1] - 2, -1, -1):
        result *= t[:, None]
        result += gathered[:, k]
    return result


@numba.njit(cache=True)
def horner_kernel(coefficients, u, out):
    """Compiled evaluation of span polynomials (see :func:`span_coefficients`) at #S
    parameters in [0, 1] into ``out`` (#S by 3). Callable from other numba kernels."""
    spans = coefficients.shape[0]
    terms = coefficients.shape[1]
    for i in range(u.shape[0]):
        x = u[i] * spans
        j = int(np.floor(x))
        if j > spans - 1:
            j = spans - 1
        if j < 0:
            j = 0
        t = x - j
        for d in range(3):
            value = coefficients[j, terms - 1, d]
            for k in range(terms - 2, -1, -1):
                value = value * t + coefficients[j, k, d]
            out[i, d] = value


def _evaluate_coefficients(coefficients, u):
    if len(u) >= _COMPILED_FROM:
        out = np.empty((len(u), 3))
        horner_kernel(np.ascontiguousarray(coefficients), u, out)
        return out
    return _horner_reference(coefficients, u)


def evaluate(curve: Curve, u) -> np.ndarray:
    """Points of the curve at parameters ``u`` (a scalar or #S array, clamped to [0, 1]):
    #S by 3 (3 for a scalar ``u``), in the curve's space."""
    u, scalar = _as_parameters(u)
    result = _evaluate_coefficients(span_coefficients(curve), u)
    return result[0] if scalar else result


def derivative(curve: Curve, u, order: int = 1) -> np.ndarray:
    """The ``order``-th derivative ``d^k C / du^k`` at ``u``: #S by 3 (3 for a scalar ``u``).

    At a knot the derivative is the right-hand one (the left-hand one at ``u = 1``); that only
    matters where the curve is not smooth (a polyline's corners, a cubic's third derivative).
    """
    if order < 0:
        raise ValueError(f"derivative order must be >= 0, got {order}")
    u, scalar = _as_parameters(u)
    coefficients = _derivative_coefficients(span_coefficients(curve), order)
    result = _evaluate_coefficients(coefficients, u)
    return result[0] if scalar else result


def evaluate_reference(curve: Curve, u) -> np.ndarray:
    """Slow reference: de Boor's algorithm, one parameter at a time (for tests)."""
    u, scalar = _as_parameters(u)
    knot_vector, p, points = knots(curve), curve.degree, curve.points
    count = len(points)
    result = np.empty((len(u), 3))
    for i, x in enumerate(u):
        k = int(np.searchsorted(knot_vector, x, side="right") - 1)
        k = min(max(k, p), count - 1)
        d = [points[j + k - p].copy() for j in range(p + 1)]
        for r in range(1, p + 1):
            for j in range(p, r - 1, -1):
                denominator = knot_vector[j + 1 + k - r] - knot_vector[j + k - p]
                alpha = (x - knot_vector[j + k - p]) / denominator
                d[j] = (1.0 - alpha) * d[j - 1] + alpha * d[j]
        result[i] = d[p]
    return result[0] if scalar else result


# ----------------------------------------------------------------------------------------------
# Arclength


@dataclass(frozen=True, eq=False)
class ArclengthTable:
    """Arclength of a curve as a function of ``u``, and its inverse.

    The table has ``N = #spans * samples`` intervals of equal width in ``u``. At every node it
    stores the normalized arclength ``s`` (integrated with 6-point Gauss-Legendre over each
    interval: error far below 1e-12 of the length), and per interval the exact first and second
    derivatives of ``s(u)`` at both ends, taken from inside the interval (so a polyline's corners
    are exact). ``s(u)`` is the quintic Hermite interpolant of these: its error is
    ``O((1 / N)^6)``; with the default 32 samples per span it is ~1e-12 of the length on smooth
    curves and within a few 1e-9 even on a jagged 64-point random walk whose speed dips to a
    tenth of its mean (the tests check 1e-9 and 1e-8 against a 4096-per-span reference; 64
    samples per span bring the walk to ~1e-10), and exact for polylines, whose default is one sample per span.
    ``u(s)`` inverts that same interpolant by Newton's method to rounding, so
    ``u_of_s(s_of_u(u)) == u`` to ~1e-15 and re-parameterizing an unchanged curve by arclength
    moves nothing visible.

    Fields: ``length`` (in the curve's units), ``s`` (N + 1 normalized arclengths at
    ``u = k / N``, from 0 to 1), ``poly`` (N by 6: interval ``k`` is
    ``s = sum_m poly[k, m] t^m`` with ``t = u N - k``), ``inverse`` (N by 4: a monotone cubic
    ``t(sigma)``, ``sigma`` the position of ``s`` within the interval, the inverse's first
    guess), ``bucket`` (4 N + 1: for ``s`` in ``[j / 4N, (j + 1) / 4N)`` the first interval to
    search, for the compiled inverse). A curve of
    zero length gets ``s = u``.
    """

    length: float
    s: np.ndarray
    poly: np.ndarray
    inverse: np.ndarray
    bucket: np.ndarray

    @property
    def intervals(self) -> int:
        return len(self.poly)

    @property
    def u(self) -> np.ndarray:
        """The N + 1 table nodes in ``u``."""
        return np.linspace(0.0, 1.0, self.intervals + 1)

    def s_of_u(self, u) -> np.ndarray:
        """Normalized arclength in [0, 1] at parameters ``u`` (scalar or #S)."""
        u, scalar = _as_parameters(u)
        if len(u) >= _COMPILED_FROM:
            result = np.empty(len(u))
            _s_of_u_kernel(self.poly, u, result)
        else:
            result = _s_of_u_reference(self.poly, u)
        return result[0] if scalar else result

    def u_of_s(self, s) -> np.ndarray:
        """Parameters ``u`` whose normalized arclength is ``s`` (scalar or #S, clamped to [0, 1])."""
        s, scalar = _as_parameters(s)
        if len(s) >= _COMPILED_FROM:
            result = np.empty(len(s))
            kernel = _u_of_s_parallel if len(s) >= _THREADED_FROM else _u_of_s_kernel
            kernel(self.s, self.poly, self.inverse, self.bucket, s, result)
        else:
            result = _u_of_s_reference(self.s, self.poly, s)
        return result[0] if scalar else result

    def speed_ratio(self, u) -> np.ndarray:
        """``ds/du`` at ``u``: the curve's speed divided by its length (scalar or #S)."""
        u, scalar = _as_parameters(u)
        n = self.intervals
        k, t = _locate(n, u)
        result = _poly_slope(self.poly[k], t) * n
        return result[0] if scalar else result


# Quintic Hermite: [s0, h m0, h^2 a0, s1, h m1, h^2 a1] -> power coefficients in t.
_QUINTIC = np.array([
    [1, 0, 0, -10, 15, -6],
    [0, 1, 0, -6, 8, -3],
    [0, 0, 0.5, -1.5, 1.5, -0.5],
    [0, 0, 0, 10, -15, 6],
    [0, 0, 0, -4, 7, -3],
    [0, 0, 0, 0.5, -1, 0.5],
], dtype=np.float64)


def _poly_value(poly, t):
    result = poly[:, 5].copy()
    for m in range(4, -1, -1):
        result = result * t + poly[:, m]
    return result


def _poly_slope(poly, t):
    result = 5 * poly[:, 5]
    for m in range(4, 0, -1):
        result = result * t + m * poly[:, m]
    return result


def _s_of_u_reference(poly, u):
    k, t = _locate(len(poly), u)
    return np.where(u >= 1.0, 1.0, _poly_value(poly[k], t))


def _u_of_s_reference(s, poly, query):
    n = len(poly)
    k = np.clip(np.searchsorted(s, query, side="right") - 1, 0, n - 1)
    local = poly[k]
    width = s[k + 1] - s[k]
    t = np.where(width > 0, (query - s[k]) / np.where(width > 0, width, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    for _ in range(6):
        value = _poly_value(local, t) - query
        slope = _poly_slope(local, t)
        ok = slope > 1e-300
        t = np.clip(t - np.where(ok, value / np.where(ok, slope, 1.0), 0.0), 0.0, 1.0)
    return np.where(query >= 1.0, 1.0, np.minimum((k + t) / n, 1.0))


@numba.njit(cache=True)
def _s_of_u_kernel(poly, u, out):
    n = poly.shape[0]
    for i in range(u.shape[0]):
        x = min(max(u[i], 0.0), 1.0) * n
        k = int(np.floor(x))
        if k > n - 1:
            k = n - 1
        t = x - k
        value = poly[k, 5]
        for m in range(4, -1, -1):
            value = value * t + poly[k, m]
        out[i] = 1.0 if x >= n else value


#: From this many queries ``u_of_s`` runs on numba's threads (arclength mode on big meshes).
_THREADED_FROM = 8192

#: The inverse's bucket grid is this many times finer than the table (fewer searching steps).
_BUCKETS_PER_INTERVAL = 4


@numba.njit(cache=True)
def _u_of_s_kernel(s, poly, inverse, bucket, query, out):
    for i in range(query.shape[0]):
        out[i] = _u_of_s_one(s, poly, inverse, bucket, query[i])


@numba.njit(cache=True, parallel=True)
def _u_of_s_parallel(s, poly, inverse, bucket, query, out):
    for i in numba.prange(query.shape[0]):
        out[i] = _u_of_s_one(s, poly, inverse, bucket, query[i])


@numba.njit(cache=True)
def _u_of_s_one(s, poly, inverse, bucket, query):
    n = poly.shape[0]
    grid = bucket.shape[0] - 1
    q = min(max(query, 0.0), 1.0)
    if q >= 1.0:
        return 1.0
    k = bucket[min(int(q * grid), grid)]
    while k < n - 1 and s[k + 1] <= q:
        k += 1
    while k > 0 and s[k] > q:
        k -= 1
    width = s[k + 1] - s[k]
    t = 0.0
    if width > 0:
        sigma = min(max((q - s[k]) / width, 0.0), 1.0)
        t = ((inverse[k, 3] * sigma + inverse[k, 2]) * sigma + inverse[k, 1]) * sigma
        t = min(max(t, 0.0), 1.0)
    for _ in range(6):
        p5, p4, p3, p2, p1 = poly[k, 5], poly[k, 4], poly[k, 3], poly[k, 2], poly[k, 1]
        value = ((((p5 * t + p4) * t + p3) * t + p2) * t + p1) * t + poly[k, 0] - q
        slope = (((5.0 * p5 * t + 4.0 * p4) * t + 3.0 * p3) * t + 2.0 * p2) * t + p1
        if not slope > 1e-300:
            break
        step = value / slope
        t = min(max(t - step, 0.0), 1.0)
        # Newton converges quadratically: after a step below 1e-6 (in t), the error left is
        # ~1e-12 of an interval's width, below 1e-15 in u.
        if abs(step) < 1e-6:
            break
    return min((k + t) / n, 1.0)


def arclength_table(curve: Curve, samples: int | None = None) -> ArclengthTable:
    """The :class:`ArclengthTable` of ``curve`` with ``samples`` intervals per span (default
    32 for a cubic, 1 for a polyline, which is then exact)."""
    if samples is None:
        samples = DEFAULT_SAMPLES_PER_SPAN if curve.degree > 1 else 1
    if samples < 1:
        raise ValueError(f"arclength samples per span must be >= 1, got {samples}")
    coefficients = span_coefficients(curve)
    first = _derivative_coefficients(coefficients, 1)  # d C / d u, per span
    second = _derivative_coefficients(coefficients, 2)
    spans = first.shape[0]
    n = spans * samples

    def at(local_t, coef):  # local_t: #T in [0, 1] of a span -> #spans by #T by 3
        powers = local_t[:, None] ** np.arange(coef.shape[1])
        flat = coef.transpose(1, 0, 2).reshape(coef.shape[1], -1)
        return (powers @ flat).reshape(len(local_t), spans, 3).transpose(1, 0, 2)

    # Gauss-Legendre on every sub-interval of every span.
    offsets = np.arange(samples) / samples
    gauss_t = (offsets[:, None] + _GAUSS_T[None] / samples).ravel()
    speeds = np.linalg.norm(at(gauss_t, first), axis=2)
    lengths = (speeds.reshape(spans, samples, -1) @ _GAUSS_W).ravel() / n
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(cumulative[-1])
    ends_t = np.arange(samples + 1) / samples
    d1, d2 = at(ends_t, first), at(ends_t, second)  # #spans by samples + 1 by 3
    speed = np.linalg.norm(d1, axis=2)
    accel = np.einsum("std,std->st", d1, d2) / np.where(speed > 0, speed, np.inf)
    if total > 0:
        s = cumulative / total
        speed, accel = speed / total, accel / total
    else:
        s = np.linspace(0.0, 1.0, n + 1)
        speed, accel = np.ones_like(speed), np.zeros_like(accel)
    s[-1] = 1.0
    h = 1.0 / n
    hermite = np.stack([
        s[:-1], h * speed[:, :-1].ravel(), h * h * accel[:, :-1].ravel(),
        s[1:], h * speed[:, 1:].ravel(), h * h * accel[:, 1:].ravel(),
    ], axis=1)
    poly = hermite @ _QUINTIC
    # First guess of the inverse: the cubic Hermite t(sigma) with slopes width / (ds/dt),
    # limited to 3 so that it stays monotone (Fritsch-Carlson).
    width = s[1:] - s[:-1]
    ends_slope = np.stack([poly[:, 1], poly[:, 1:] @ np.arange(1, 6)], axis=1)
    ok = ends_slope > 0
    dt = np.clip(np.where(ok, width[:, None] / np.where(ok, ends_slope, 1.0), 3.0), 0.0, 3.0)
    inverse = np.stack([np.zeros(n), dt[:, 0], 3 - 2 * dt[:, 0] - dt[:, 1], dt[:, 0] + dt[:, 1] - 2], axis=1)
    grid = np.arange(n * _BUCKETS_PER_INTERVAL + 1) / (n * _BUCKETS_PER_INTERVAL)
    bucket = np.clip(np.searchsorted(s, grid, side="right") - 1, 0, n - 1)
    return ArclengthTable(
        length=total,
        s=readonly(s),
        poly=readonly(poly),
        inverse=readonly(inverse),
        bucket=readonly(bucket.astype(np.int64)),
    )


def curve_length(curve: Curve) -> float:
    """Length of the curve, in its units."""
    return arclength_table(curve).length


def resample(curve: Curve, count: int, table: ArclengthTable | None = None) -> np.ndarray:
    """``count`` points (#count by 3) evenly spaced in arclength, from the start to the end."""
    if count < 2:
        raise ValueError(f"resample needs at least 2 points, got {count}")
    table = arclength_table(curve) if table is None else table
    return evaluate(curve, table.u_of_s(np.linspace(0.0, 1.0, count)))


# ----------------------------------------------------------------------------------------------
# Closest points


def closest_parameters(curve: Curve, points, samples_per_span: int = 16, iterations: int = 12):
    """Closest point of the curve to each query point.

    - ``points``: #V by 3 query points, in the curve's space.
    - Returns ``u`` (#V parameters in [0, 1]) and ``distance`` (#V distances to the curve).

    The curve is sampled densely (``samples_per_span`` per span), each point is projected exactly
    onto the few sampled segments nearest to it (exact for a polyline), and for a cubic the
    parameter is refined by a clamped Newton iteration on ``C'(u) . (C(u) - x) = 0``, which
    converges to ~1e-12 in ``u`` on smooth curves. The ends are handled by the clamping: a point
    beyond an end gets ``u = 0`` or ``1``. Ties between equally near branches of the curve go to
    either one.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0), np.zeros(0)
    spans = span_count(curve)
    per_span = samples_per_span if curve.degree > 1 else 1
    grid = np.linspace(0.0, 1.0, spans * per_span + 1)
    samples = evaluate(curve, grid)
    k = min(4, len(grid))
    _, nearest = cKDTree(samples).query(points, k=k)
    nearest = np.asarray(nearest).reshape(len(points), k)
    # Candidate segments: both neighbours of each nearest sample.
    segments = np.concatenate([nearest - 1, nearest], axis=1)
    segments = np.clip(segments, 0, len(grid) - 2)
    a, b = samples[segments], samples[segments + 1]
    ab = b - a
    length2 = np.einsum("vkd,vkd->vk", ab, ab)
    along = np.einsum("vkd,vkd->vk", points[:, None] - a, ab)
    t = np.clip(np.where(length2 > 0, along / np.where(length2 > 0, length2, 1.0), 0.0), 0.0, 1.0)
    foot = a + t[..., None] * ab
    distance2 = np.einsum("vkd,vkd->vk", points[:, None] - foot, points[:, None] - foot)
    best = np.argmin(distance2, axis=1)
    rows = np.arange(len(points))
    seg, tb = segments[rows, best], t[rows, best]
    u = grid[seg] + tb * (grid[seg + 1] - grid[seg])
    if curve.degree > 1:
        u = _newton_closest(curve, points, u, iterations)
    distance = np.linalg.norm(evaluate(curve, u) - points, axis=1)
    return u, distance


def _newton_closest(curve, points, u, iterations):
    coefficients = span_coefficients(curve)
    first = _derivative_coefficients(coefficients, 1)
    second = _derivative_coefficients(coefficients, 2)
    start = u.copy()
    start_distance = np.linalg.norm(_evaluate_coefficients(coefficients, start) - points, axis=1)
    for _ in range(iterations):
        delta = _evaluate_coefficients(coefficients, u) - points
        d1 = _evaluate_coefficients(first, u)
        d2 = _evaluate_coefficients(second, u)
        f = np.einsum("vd,vd->v", d1, delta)
        fp = np.einsum("vd,vd->v", d2, delta) + np.einsum("vd,vd->v", d1, d1)
        ok = fp > 0
        step = np.where(ok, f / np.where(ok, fp, 1.0), 0.0)
        # Keep Newton local: at most half a span per step.
        limit = 0.5 / span_count(curve)
        u = np.clip(u - np.clip(step, -limit, limit), 0.0, 1.0)
    distance = np.linalg.norm(_evaluate_coefficients(coefficients, u) - points, axis=1)
    return np.where(distance <= start_distance, u, start)


# ----------------------------------------------------------------------------------------------
# Frames


def unit_tangents(curve: Curve, u) -> np.ndarray:
    """#S by 3 unit tangents at ``u``. Where the first derivative vanishes (coincident control
    points) the direction of the second, then third derivative is used."""
    u, scalar = _as_parameters(u)
    coefficients = span_coefficients(curve)
    scale = max(float(np.ptp(curve.points, axis=0).max()), 1e-300)
    tangent = _evaluate_coefficients(_derivative_coefficients(coefficients, 1), u)
    norm = np.linalg.norm(tangent, axis=1)
    for order in range(2, curve.degree + 1):
        weak = norm <= 1e-12 * scale
        if not np.any(weak):
            break
        fallback = _evaluate_coefficients(_derivative_coefficients(coefficients, order), u[weak])
        # Near u = 1 the curve arrives from the left: the odd-order derivatives point backward.
        sign = np.where((u[weak] > 0.5) & (order % 2 == 0), -1.0, 1.0)
        tangent[weak] = fallback * sign[:, None]
        norm[weak] = np.linalg.norm(tangent[weak], axis=1)
    weak = norm <= 0
    if np.any(weak):  # a curve collapsed to a point: any direction
        tangent[weak] = [1.0, 0.0, 0.0]
        norm[weak] = 1.0
    tangent = tangent / norm[:, None]
    return tangent[0] if scalar else tangent


def default_normal(tangent) -> np.ndarray:
    """The initial normal used when none is given: the world axis least aligned with the
    tangent (the first of x, y, z on a tie), made perpendicular to it and normalized."""
    tangent = np.asarray(tangent, dtype=np.float64)
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(tangent)))] = 1.0
    normal = axis - np.dot(axis, tangent) * tangent
    return normal / np.linalg.norm(normal)


def _reflections(v, c):
    """#S by 3 by 3 Householder reflections ``I - 2 v v^T / c`` (identity where ``c`` is 0)."""
    ok = c > 1e-300
    factor = np.where(ok, 2.0 / np.where(ok, c, 1.0), 0.0)
    return np.eye(3)[None] - factor[:, None, None] * v[:, :, None] * v[:, None, :]


def rotation_minimizing_frames(curve: Curve, u, initial_normal=None):
    """Rotation-minimizing frames at increasing parameters ``u`` (#S), by the double
    reflection method (Wang, Juettler, Zheng and Liu 2008).

    - ``initial_normal``: the normal at ``u[0]`` (3; made perpendicular to the tangent there);
      by default :func:`default_normal` of the first tangent (deterministic: it depends only on
      that tangent).
    - Returns ``tangent``, ``normal``, ``binormal``: each #S by 3, orthonormal and right-handed
      (``binormal = tangent x normal``).

    The frames are propagated from sample to sample, so their quality follows the sampling
    (error O(h^4) per unit length in the step h); pass a few samples per span or more. The
    sequential propagation is a product of per-step rotations, computed as a parallel prefix
    product (log2 #S batched steps, no loop over samples).
    """
    u, _ = _as_parameters(u)
    positions = evaluate(curve, u).reshape(-1, 3)
    tangents = unit_tangents(curve, u).reshape(-1, 3)
    if initial_normal is None:
        r0 = default_normal(tangents[0])
    else:
        r0 = np.asarray(initial_normal, dtype=np.float64).reshape(3)
        r0 = r0 - np.dot(r0, tangents[0]) * tangents[0]
        norm = np.linalg.norm(r0)
        if not norm > 1e-12:
            raise ValueError("initial_normal must not be parallel to the curve's tangent at its start")
        r0 = r0 / norm
    count = len(u)
    normals = np.empty((count, 3))
    normals[0] = r0
    if count > 1:
        v1 = positions[1:] - positions[:-1]
        c1 = np.einsum("sd,sd->s", v1, v1)
        first = _reflections(v1, c1)
        t_left = np.einsum("sij,sj->si", first, tangents[:-1])
        v2 = tangents[1:] - t_left
        c2 = np.einsum("sd,sd->s", v2, v2)
        steps = np.einsum("sij,sjk->sik", _reflections(v2, c2), first)  # #S-1 by 3 by 3
        # Inclusive prefix products: prefix[i] = steps[i] @ ... @ steps[0] (Hillis-Steele).
        prefix = steps.copy()
        shift = 1
        while shift < len(prefix):
            prefix[shift:] = np.einsum("sij,sjk->sik", prefix[shift:], prefix[:-shift])
            shift *= 2
        normals[1:] = prefix @ r0
    normals -= np.einsum("sd,sd->s", normals, tangents)[:, None] * tangents
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    binormals = np.cross(tangents, normals)
    return tangents, normals, binormals


# ----------------------------------------------------------------------------------------------
# Building curves


def chord_parameters(points) -> np.ndarray:
    """#M parameters in [0, 1] proportional to the cumulative chord length of #M points
    (uniform when the points all coincide)."""
    points = np.asarray(points, dtype=np.float64)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    total = steps.sum()
    if len(points) < 2 or total <= 0:
        return np.linspace(0.0, 1.0, len(points))
    u = np.concatenate([[0.0], np.cumsum(steps)]) / total
    u[-1] = 1.0
    return u


def fit_cubic_through(points, count: int | None = None, parameters=None) -> Curve:
    """A cubic curve through (or near) #M ``points``, with ``count`` control points.

    - ``count``: None for an interpolating curve (``max(#M, 4)`` control points); fewer than #M
      for a least-squares fit. The ends are always exact (a clamped curve starts and ends on its
      end control points).
    - ``parameters``: #M increasing parameters of the points in [0, 1]; chord length by default.

    Solves ``B(u) P = points`` in the least-squares sense with a tiny second-difference
    regularization (1e-10 relative), which only matters where the system is under-determined
    (fewer points than control points, or points bunched within a knot span).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 2:
        raise ValueError(f"fitting a curve needs at least 2 points, got {len(points)}")
    count = max(len(points), 4) if count is None else int(count)
    if count < 4:
        raise ValueError(f"a cubic curve needs at least 4 control points, got {count}")
    u = chord_parameters(points) if parameters is None else np.asarray(parameters, dtype=np.float64)
    if u.shape != (len(points),):
        raise ValueError(f"fit parameters must be #M = {len(points)} values, got shape {u.shape}")
    template = Curve(np.zeros((count, 3)), 3)
    basis = basis_matrix(template, u).toarray()
    # Pin the ends: P_0 = first point, P_last = last point; solve for the interior.
    fixed = basis[:, [0, -1]] @ points[[0, -1]]
    a = basis[:, 1:-1]
    rhs = points - fixed
    second = np.diff(np.eye(count), n=2, axis=0)  # (count - 2) by count
    reg_a = second[:, 1:-1]
    reg_rhs = -(second[:, [0, -1]] @ points[[0, -1]])
    weight = 1e-5 * max(1.0, np.linalg.norm(a, 2))
    system = np.vstack([a, weight * reg_a])
    target = np.vstack([rhs, weight * reg_rhs])
    interior, *_ = np.linalg.lstsq(system, target, rcond=None)
    control = np.vstack([points[:1], interior, points[-1:]])
    return Curve(control, 3)
