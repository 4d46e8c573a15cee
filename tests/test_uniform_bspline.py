"""Clamped cubic curves as USD's uniform B-splines: the same curve, exactly."""
import numpy as np
import pytest

from nodes.algo.curve import evaluate
from nodes.algo.uniform_bspline import evaluate_uniform_bspline, uniform_bspline_basis, uniform_bspline_points
from nodes.values import Curve


@pytest.mark.parametrize("count", [4, 5, 9, 30])
def test_the_converted_control_points_draw_the_same_curve(count):
    curve = Curve(np.random.default_rng(count).normal(size=(count, 3)), degree=3)
    control = uniform_bspline_points(curve)
    t = np.linspace(0.0, count - 3, 501)
    assert np.abs(evaluate_uniform_bspline(control, t) - evaluate(curve, t / (count - 3))).max() < 1e-10
    # the ends are where the clamped curve starts and stops (USD's own points would not reach them)
    assert np.allclose(evaluate_uniform_bspline(control, [0.0, count - 3]), curve.points[[0, -1]])


def test_the_basis_is_a_partition_of_unity_and_matches_a_segment_by_hand():
    basis = uniform_bspline_basis(6, np.linspace(0.0, 3.0, 40))
    assert np.allclose(basis.sum(axis=1), 1.0) and np.all(basis >= -1e-15)
    assert np.allclose(uniform_bspline_basis(6, [1.0])[0], [0.0, 1 / 6, 4 / 6, 1 / 6, 0.0, 0.0])


def test_only_cubic_curves_convert():
    with pytest.raises(ValueError, match="not degree 1"):
        uniform_bspline_points(Curve(np.eye(3), degree=1))
