"""Curve relaxation: smoothing toward even spacing and less bending, ends pinned.

Each pass moves every interior control point ``strength / 2`` of the way toward the midpoint
of its two neighbours (Laplacian smoothing of the control polygon); the first and last control
points, which are the curve's ends for both degrees, never move. ``strength`` 1 is the fastest
step that still damps every wiggle of the polygon (each pass multiplies each of its modes by a
factor in [0, 1]), so spacing evens out and bends flatten monotonically. The passes are linear,
so ``iterations`` passes are one #P by #P matrix, built once per (count, iterations, strength)
and cached: a frame costs one small matrix product whatever the iteration count.

With ``preserve_length``, the result's deviation from the straight segment between its ends is
then scaled so that the curve's arclength equals the input's (relaxation shortens a curve
whose ends are pinned); the length is a polyline's own, or measured on ``LENGTH_SAMPLES`` points
of a cubic.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from rigraph.values import readonly

from .sampling import curve_steps_matrix

LENGTH_SAMPLES = 256


@lru_cache(maxsize=128)
def relax_operator(count: int, iterations: int, strength: float) -> np.ndarray:
    """The #P by #P matrix of ``iterations`` relaxation passes over ``count`` control points."""
    step = np.eye(count)
    if count > 2:
        interior = np.arange(1, count - 1)
        half = 0.5 * float(strength)
        step[interior, interior] -= half
        step[interior, interior - 1] += 0.5 * half
        step[interior, interior + 1] += 0.5 * half
    return readonly(np.linalg.matrix_power(step, int(iterations)))


def relax_points(points, iterations: int = 10, strength: float = 0.5) -> np.ndarray:
    """Relaxed #P by 3 control points (module doc); ``strength`` in [0, 1], ``iterations`` >= 0."""
    points = np.asarray(points, dtype=np.float64)
    if iterations <= 0 or strength <= 0.0:
        return points.copy()
    return relax_operator(len(points), int(iterations), float(strength)) @ points


@lru_cache(maxsize=128)
def _steps(count: int, degree: int, samples: int) -> np.ndarray:
    """Chords of the curve as a matrix on its control points: a polyline's own segments (exact),
    or those of ``samples`` points of a cubic."""
    if degree == 1:
        return readonly(np.diff(np.eye(count), axis=0))
    return curve_steps_matrix(count, degree, samples)


def curve_length_of(points, degree: int, samples: int = LENGTH_SAMPLES) -> float:
    """Arclength of the curve with #P by 3 control ``points``, on ``samples`` points of it."""
    steps = _steps(len(points), degree, samples) @ points
    return float(np.sqrt(np.einsum("sd,sd->s", steps, steps)).sum())


def match_length(points, degree: int, length: float, samples: int = LENGTH_SAMPLES) -> np.ndarray:
    """#P by 3 control points whose curve has arclength ``length``, ends fixed.

    The deviation of each control point from the straight segment between the ends (its part
    perpendicular to that segment) is scaled by one factor, found by a safeguarded Newton
    search; a straight curve, or a target below what the straight part alone gives, is returned
    as close as scaling allows.
    """
    points = np.asarray(points, dtype=np.float64)
    start, chord = points[0], points[-1] - points[0]
    chord_length2 = float(chord @ chord)
    if chord_length2 <= 1e-300:
        return points.copy()
    along = ((points - start) @ chord / chord_length2)[:, None] * chord
    deviation = points - start - along
    steps = _steps(len(points), degree, samples)
    fixed = steps @ along
    moving = steps @ deviation
    if not np.any(moving):
        return points.copy()

    def length_and_slope(alpha):
        segments = fixed + alpha * moving
        norms = np.maximum(np.sqrt(np.einsum("sd,sd->s", segments, segments)), 1e-300)
        return float(norms.sum()), float((np.einsum("sd,sd->s", segments, moving) / norms).sum())

    low, high, alpha = 0.0, None, 1.0
    for _ in range(60):
        value, slope = length_and_slope(alpha)
        if abs(value - length) <= 1e-10 * length:
            break
        if value < length:
            low = alpha
        else:
            high = alpha
        candidate = alpha - (value - length) / slope if slope > 0.0 else np.inf
        if not (low < candidate and (high is None or candidate < high)):
            candidate = 2.0 * alpha + 1.0 if high is None else 0.5 * (low + high)
        alpha = candidate
    return start + along + alpha * deviation


def relax_curve_points(points, degree: int, iterations: int = 10, strength: float = 0.5,
                       preserve_length: bool = False) -> np.ndarray:
    """Relax #P by 3 control points of a degree-``degree`` curve, optionally keeping its length."""
    relaxed = relax_points(points, iterations, strength)
    if preserve_length and iterations > 0 and strength > 0.0:
        relaxed = match_length(relaxed, degree, curve_length_of(points, degree))
    return relaxed
