"""Fixed-parameter sampling of curves, cached per control point count and degree.

The B-spline basis at fixed parameters depends only on the count of control points and the
degree (not on where the points are), so methods that sample a changing curve at the same
parameters every frame build the dense matrix once and multiply: ``samples = B @ points``.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from nodes.values import Curve
from rigraph.values import readonly

from .curve import basis_matrix, knots


@lru_cache(maxsize=256)
def curve_samples_matrix(count: int, degree: int, samples: int) -> np.ndarray:
    """#S by #P dense basis at ``samples`` uniform parameters ``u = linspace(0, 1, #S)``."""
    template = Curve(np.zeros((count, 3)), degree)
    return readonly(basis_matrix(template, np.linspace(0.0, 1.0, samples)).toarray())


@lru_cache(maxsize=256)
def control_parameters(count: int, degree: int) -> np.ndarray:
    """The #P parameters "of" the control points: their Greville abscissae.

    The mean of the ``degree`` knots after each point's first knot; for a polyline the
    parameters of its vertices, for a clamped cubic 0 and 1 at the ends and the points of the
    curve each control point pulls on most, in between.
    """
    template = Curve(np.zeros((count, 3)), degree)
    knot_vector = knots(template)
    index = np.arange(count)[:, None] + 1 + np.arange(degree)[None, :]
    return readonly(np.clip(knot_vector[index].mean(axis=1), 0.0, 1.0))


@lru_cache(maxsize=256)
def curve_steps_matrix(count: int, degree: int, samples: int) -> np.ndarray:
    """#S-1 by #P: the differences of consecutive samples of :func:`curve_samples_matrix`
    (``steps @ points`` are the chords of the sampled curve; rows sum to 0)."""
    return readonly(np.diff(curve_samples_matrix(count, degree, samples), axis=0))


@lru_cache(maxsize=256)
def control_basis(count: int, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """#P by #P dense bases (positions, first derivatives) at the :func:`control_parameters`."""
    template = Curve(np.zeros((count, 3)), degree)
    u = control_parameters(count, degree)
    return (readonly(basis_matrix(template, u).toarray()), readonly(basis_matrix(template, u, 1).toarray()))
