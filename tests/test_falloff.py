"""The resculptor's falloff profiles G and h against the design page's formulas."""
import numpy as np
import pytest

from nodes.algo.falloff import SIGMA_G, donut, shifted_gaussian


def test_shifted_gaussian_values():
    assert shifted_gaussian(0.0) == 1.0
    assert shifted_gaussian(1.0) == 0.0
    assert np.all(shifted_gaussian([1.0, 1.5, 10.0, np.inf, np.nan]) == 0.0)
    # the formula itself at an interior point
    x, s = 0.4, SIGMA_G
    expected = (np.exp(-x * x / (2 * s * s)) - np.exp(-1 / (2 * s * s))) / (1 - np.exp(-1 / (2 * s * s)))
    assert shifted_gaussian(x) == pytest.approx(expected, rel=1e-14)


def test_shifted_gaussian_continuous_and_decreasing():
    x = np.linspace(0.0, 1.2, 120001)
    g = shifted_gaussian(x)
    assert np.all(np.diff(g) <= 0.0)
    assert np.max(np.abs(np.diff(g))) < 1e-4  # no jump anywhere, including at 1
    assert np.all(g[x < 1.0] > 0.0)
    assert shifted_gaussian(1.0 - 1e-9) < 1e-8


@pytest.mark.parametrize("sigma", [0.2, 0.5, 0.8])
def test_donut_peak_and_ends(sigma):
    assert donut(0.0, sigma) == 0.0
    assert donut(sigma, sigma) == pytest.approx(1.0, abs=1e-14)
    assert np.all(donut([1.0, 1.1, 5.0, np.inf, np.nan], sigma) == 0.0)
    x = np.linspace(0.0, 1.2, 120001)
    h = donut(x, sigma)
    assert x[np.argmax(h)] == pytest.approx(sigma, abs=2e-5)
    assert h.max() <= 1.0 + 1e-12
    assert np.max(np.abs(np.diff(h))) < 1e-3
    assert np.all(np.diff(h[x <= sigma]) >= 0.0) and np.all(np.diff(h[x >= sigma]) <= 0.0)
    # below the peak it is Equation (1) normalized
    xi = sigma * 0.5
    assert donut(xi, sigma) == pytest.approx(xi**2 * np.exp(-xi**2 / sigma**2) / (sigma**2 * np.exp(-1)))


def test_donut_refuses_bad_width():
    with pytest.raises(ValueError, match="volume_width"):
        donut(0.5, 1.0)
