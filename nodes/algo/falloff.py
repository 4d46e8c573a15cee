"""Falloff profiles of the resculptor (see ``shared/design/RESCULPTOR.md``, Bind steps 4 and 5).

Both take a normalized distance ``x`` (distance divided by the falloff's maximum distance), as
a scalar or an array of any shape, and return float64 weights of the same shape.
"""
from __future__ import annotations

import numpy as np

#: sigma of the primary falloff's shifted Gaussian.
SIGMA_G = 1.0 / 3.0


def shifted_gaussian(x, sigma: float = SIGMA_G) -> np.ndarray:
    """The primary falloff ``G``: 1 at 0, smooth, exactly 0 at and beyond 1, no jump.

    ``G(x) = (exp(-x^2 / (2 sigma^2)) - exp(-1 / (2 sigma^2))) / (1 - exp(-1 / (2 sigma^2)))``
    for ``|x| < 1``, 0 otherwise. ``x`` is a normalized distance or curvature (``d / D``,
    ``c / K``); NaN and infinite inputs give 0.
    """
    x = np.abs(np.asarray(x, dtype=np.float64))
    floor = np.exp(-1.0 / (2.0 * sigma * sigma))
    with np.errstate(invalid="ignore", over="ignore"):
        value = (np.exp(-(x * x) / (2.0 * sigma * sigma)) - floor) / (1.0 - floor)
    return np.where(x < 1.0, value, 0.0)


def donut(x, sigma: float) -> np.ndarray:
    """The secondary (volume) falloff ``h``: the talk's Equation (1), normalized and cut at 1.

    ``Hn(x) = x^2 exp(-x^2 / sigma^2) / (sigma^2 / e)`` peaks at 1 for ``x = sigma``; ``h = Hn``
    up to the peak, ``Hn * (1 - smoothstep((x - sigma) / (1 - sigma)))`` between the peak and 1
    (the smoothstep has zero slope at the peak, so the peak stays where it is), and 0 at and
    beyond 1. It is 0 on the curve (``x = 0``). ``sigma`` must be in (0, 1); NaN and infinite
    inputs give 0.
    """
    if not 0.0 < sigma < 1.0:
        raise ValueError(f"donut: sigma (volume_width) must be in (0, 1), got {sigma}")
    x = np.abs(np.asarray(x, dtype=np.float64))
    with np.errstate(invalid="ignore", over="ignore"):
        hn = (x * x) * np.exp(-(x * x) / (sigma * sigma)) * (np.e / (sigma * sigma))
        t = np.clip((x - sigma) / (1.0 - sigma), 0.0, 1.0)
        cut = 1.0 - t * t * (3.0 - 2.0 * t)
        value = hn * cut
    return np.where(x < 1.0, value, 0.0)
