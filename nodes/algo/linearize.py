"""Curve linearization: a blend toward the straight segment between the ends.

At ``amount`` 1 the control points lie on the segment from the first to the last control
point, placed so that the straight curve has the input's normalized arclength distribution
``s(u)``: the points of the curve at every parameter keep their fraction of the length. For a
polyline this is exact (each vertex goes to its fraction of the length). For a cubic the
straight curve's ``s(u)`` is a cubic spline in ``u``, fitted to the input's ``s(u)`` by least
squares over ``SAMPLES`` parameters with both ends exact; it is exact when the input's ``s(u)``
is such a spline (a straight input stays where it is) and otherwise off by the fit's residual
(well under 1% of the length for smooth curves). At ``amount`` 0 the input comes back
unchanged; in between, control points move linearly toward their straight positions.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from rigraph.values import readonly

from .sampling import curve_samples_matrix, curve_steps_matrix

SAMPLES = 512


@lru_cache(maxsize=128)
def _fit(count: int, degree: int, samples: int):
    """(#P-2 by #S least-squares operator, #S last-basis column) for fitting a scalar s(u)."""
    basis = curve_samples_matrix(count, degree, samples)
    interior = np.linalg.pinv(basis[:, 1:-1])
    return readonly(interior), readonly(np.array(basis[:, -1]))


def arclength_fractions(points, degree: int, samples: int = SAMPLES) -> np.ndarray | None:
    """#P positions in [0, 1] along the straight segment that reproduce ``s(u)`` (module doc).

    Returns None for a curve of zero length.
    """
    points = np.asarray(points, dtype=np.float64)
    if degree == 1:
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        total = steps.sum()
        return np.concatenate([[0.0], np.cumsum(steps) / total]) if total > 0.0 else None
    # #S-1 by 3 chords of the sampled curve (the steps' rows sum to 0: measured from the first
    # point, a curve far from the origin keeps its digits)
    chords = curve_steps_matrix(len(points), degree, samples) @ (points - points[0])
    steps = np.sqrt(np.einsum("ij,ij->i", chords, chords))
    total = steps.sum()
    if not total > 0.0:
        return None
    s = np.empty(samples)
    s[0] = 0.0
    np.cumsum(steps, out=s[1:])
    s /= total
    return _fitted(s, len(points), degree, samples)


def _fitted(s, count, degree, samples):
    interior, last = _fit(count, degree, samples)
    fractions = np.empty(count)
    fractions[0], fractions[-1] = 0.0, 1.0
    fractions[1:-1] = interior @ (s - last)
    return fractions


def linearize_points(points, degree: int, amount: float = 1.0, samples: int = SAMPLES) -> np.ndarray:
    """#P by 3 control points blended by ``amount`` in [0, 1] toward the straight curve."""
    points = np.asarray(points, dtype=np.float64)
    if amount == 0.0:
        return points.copy()
    fractions = arclength_fractions(points, degree, samples)
    if fractions is None:
        return points.copy()
    straight = points[0] + fractions[:, None] * (points[-1] - points[0])
    return points + amount * (straight - points)
