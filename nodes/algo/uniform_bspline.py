"""A clamped cubic B-spline as the control points of a uniform one (USD's ``bspline`` basis).

rigraph's cubic curves have clamped uniform knots (they start at their first control point and
end at their last); USD's ``BasisCurves`` with ``basis = bspline`` and ``wrap = nonperiodic``
have uniform knots everywhere, so the same control points would draw another, shorter curve.
Both are C2 piecewise cubics over the same #P - 3 equal spans, which is a space of dimension
#P that each basis spans: the conversion is exact, a #P by #P linear solve.
"""
from __future__ import annotations

import numpy as np

from .curve import evaluate

#: USD's cubic B-spline basis: a segment ``[Q0 Q1 Q2 Q3]`` at ``t`` in [0, 1] is
#: ``[t^3 t^2 t 1] @ BSPLINE @ [Q0 Q1 Q2 Q3]``.
BSPLINE = np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [1.0, 4.0, 1.0, 0.0]]) / 6.0

_SAMPLES = np.linspace(0.0, 1.0, 4)


def uniform_bspline_basis(count: int, t) -> np.ndarray:
    """#T by ``count`` basis matrix of a nonperiodic uniform cubic B-spline with ``count``
    control points at parameters ``t`` in [0, count - 3] (segment ``floor(t)``)."""
    t = np.asarray(t, dtype=np.float64)
    segments = count - 3
    segment = np.clip(np.floor(t).astype(np.int64), 0, segments - 1)
    local = t - segment
    powers = np.stack([local ** 3, local ** 2, local, np.ones_like(local)], axis=1)
    weights = powers @ BSPLINE                                 # #T by 4
    basis = np.zeros((len(t), count))
    rows = np.arange(len(t))
    for k in range(4):
        basis[rows, segment + k] = weights[:, k]
    return basis


def evaluate_uniform_bspline(points, t) -> np.ndarray:
    """#T by 3 points of the uniform cubic B-spline with #P by 3 control ``points`` at ``t``."""
    points = np.asarray(points, dtype=np.float64)
    return uniform_bspline_basis(len(points), t) @ points


def uniform_bspline_points(curve) -> np.ndarray:
    """#P by 3 control points of the uniform cubic B-spline that draws the same curve as the
    clamped cubic ``curve`` (rigraph's ``u`` in [0, 1] is ``t / (#P - 3)``)."""
    count = len(curve.points)
    if curve.degree != 3:
        raise ValueError(f"only cubic curves convert to B-spline control points, not degree {curve.degree}")
    segments = count - 3
    t = (np.arange(segments)[:, None] + _SAMPLES[None, :]).ravel()
    samples = evaluate(curve, t / segments)
    solution, *_ = np.linalg.lstsq(uniform_bspline_basis(count, t), samples, rcond=None)
    return solution
