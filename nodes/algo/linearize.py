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

import math
from functools import lru_cache

import numba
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

    Returns None for a curve of zero length. Compiled (a linearize method runs every frame, on
    the curve and on its rest); :func:`arclength_fractions_reference` is the numpy version.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if degree == 1:
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        total = steps.sum()
        return np.concatenate([[0.0], np.cumsum(steps) / total]) if total > 0.0 else None
    interior, last = _fit(len(points), degree, samples)
    fractions = np.empty(len(points))
    if not _fractions(curve_steps_matrix(len(points), degree, samples), interior, last, points, fractions):
        return None
    return fractions


def arclength_fractions_reference(points, degree: int, samples: int = SAMPLES) -> np.ndarray | None:
    """Plain numpy :func:`arclength_fractions`."""
    points = np.asarray(points, dtype=np.float64)
    if degree == 1:
        return arclength_fractions(points, 1, samples)
    # #S-1 by 3 chords of the sampled curve (the steps' rows sum to 0: measured from the first
    # point, a curve far from the origin keeps its digits)
    chords = curve_steps_matrix(len(points), degree, samples) @ (points - points[0])
    steps = np.sqrt(np.einsum("ij,ij->i", chords, chords))
    total = steps.sum()
    if not total > 0.0:
        return None
    interior, last = _fit(len(points), degree, samples)
    s = np.concatenate([[0.0], np.cumsum(steps) / total])
    return np.concatenate([[0.0], interior @ (s - last), [1.0]])


@numba.njit(error_model="numpy", cache=True)
def _fractions(steps, interior, last, points, fractions) -> bool:
    """``fractions`` (#P) <- the fit of ``s(u)``: the cumulated lengths of the chords
    ``steps @ (points - points[0])`` (#S-1 by #P ``steps``) over their total, less ``last``
    (#S), through the #P-2 by #S ``interior`` operator, with 0 and 1 at the ends. False (and
    ``fractions`` unset) for a curve of zero length."""
    count, rows = points.shape[0], steps.shape[0]
    s = np.empty(rows + 1)
    s[0] = 0.0
    total = 0.0
    for r in range(rows):
        x = y = z = 0.0
        for p in range(count):
            w = steps[r, p]
            x += w * (points[p, 0] - points[0, 0])
            y += w * (points[p, 1] - points[0, 1])
            z += w * (points[p, 2] - points[0, 2])
        total += math.sqrt(x * x + y * y + z * z)
        s[r + 1] = total
    if not total > 0.0:
        return False
    fractions[0], fractions[count - 1] = 0.0, 1.0
    for k in range(count - 2):
        f = 0.0
        for j in range(rows + 1):
            f += interior[k, j] * (s[j] / total - last[j])
        fractions[k + 1] = f
    return True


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
