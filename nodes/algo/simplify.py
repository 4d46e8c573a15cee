"""Curve simplification: a least-squares refit with fewer control points, blended back.

The input curve (#P control points, degree p) is sampled at ``SAMPLES`` uniform parameters and
fitted by least squares with a curve of ``control_points`` (#M < #P) control points of the
same degree and the same ends; that simpler curve is then expressed again with #P control
points (a second least-squares fit, near exact) so that it can be blended with the input:
``out = in + amount * (simplified - in)``. Both fits are linear in the control points, so the
whole refit is one #P by #P matrix, built once per (#P, degree, #M) and cached. With #M >= #P
the curve is unchanged.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from rigraph.values import readonly

from .sampling import curve_samples_matrix

SAMPLES = 512


def _pinned_fit(basis: np.ndarray) -> np.ndarray:
    """#K by #S operator fitting #S samples with #K control points, first and last exact."""
    count, samples = basis.shape[1], basis.shape[0]
    pick = np.zeros((2, samples))
    pick[0, 0] = pick[1, -1] = 1.0
    residual = np.eye(samples) - basis[:, [0, -1]] @ pick
    fit = np.zeros((count, samples))
    fit[[0, -1]] = pick
    fit[1:-1] = np.linalg.pinv(basis[:, 1:-1]) @ residual
    return fit


@lru_cache(maxsize=64)
def simplify_operator(count: int, degree: int, control_points: int, samples: int = SAMPLES) -> np.ndarray:
    """The #P by #P matrix taking the input's control points to the simplified curve's."""
    if control_points >= count:
        return readonly(np.eye(count))
    full = curve_samples_matrix(count, degree, samples)
    coarse = curve_samples_matrix(control_points, degree, samples)
    return readonly(_pinned_fit(full) @ coarse @ _pinned_fit(coarse) @ full)


def simplify_points(points, degree: int, control_points: int, amount: float = 1.0,
                    samples: int = SAMPLES) -> np.ndarray:
    """#P by 3 control points blended by ``amount`` in [0, 1] toward the refit (module doc).

    ``control_points`` must be at least ``degree + 1``.
    """
    points = np.asarray(points, dtype=np.float64)
    if control_points < degree + 1:
        raise ValueError(f"a degree-{degree} curve needs at least {degree + 1} control points, "
                         f"got control_points {control_points}")
    if amount == 0.0 or control_points >= len(points):
        return points.copy()
    simplified = simplify_operator(len(points), degree, int(control_points), samples) @ points
    return points + amount * (simplified - points)
