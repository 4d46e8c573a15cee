"""A third-party resculpt method: ``curve_noise``, smooth animated noise on a curve.

Importing this module registers the node type; rigraph imports it through the ``rigraph.nodes``
entry point declared in ``pyproject.toml``.
"""
from __future__ import annotations

import numpy as np

from nodes.values import Curve
from rigraph.node import Node
from rigraph.plugs import In, Out
from rigraph.registry import register_node


def curve_noise_offsets(count: int, time: float, frequency: float, seed: int) -> np.ndarray:
    """#P by 3 smooth offsets in [-1, 1]: sums of sines with seeded phases, in time and along u.

    Pure function of its arguments (no hidden state), so any frame can be evaluated alone.
    """
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(3, 3))
    rates = rng.uniform(0.5, 1.5, size=(3, 3))
    u = np.linspace(0.0, 1.0, count)[:, None]
    offsets = np.zeros((count, 3))
    for octave in range(3):
        scale = 2.0 ** octave
        offsets += np.sin(2.0 * np.pi * (scale * u * 2.0 + rates[octave] * frequency * scale * time)
                          + phases[octave]) / scale
    return offsets / 1.75


@register_node("curve_noise", version=1)
class CurveNoise(Node):
    """Add smooth, animated noise to a curve's control points (its ends can stay put)."""

    curve = In(Curve, doc="The curve to disturb.")
    amplitude = In(float, default=0.01, ge=0.0, doc="Largest offset, in world units.")
    frequency = In(float, default=1.0, ge=0.0, doc="How fast the noise changes, in cycles per second.")
    seed = In(int, default=0, ge=0, doc="Which noise pattern.")
    pin_ends = In(bool, default=True, doc="Keep the first and last control points where they are.")
    out = Out(Curve, doc="The noisy curve (same degree and control point count).")

    time_dependent = True  # the output changes with the frame even when no input does

    def compute(self, i):
        if i.amplitude == 0.0:
            return {"out": i.curve}
        offsets = i.amplitude * curve_noise_offsets(len(i.curve.points), i.context.time, i.frequency, i.seed)
        if i.pin_ends:
            offsets[[0, -1]] = 0.0
        return {"out": i.curve.with_points(i.curve.points + offsets)}
