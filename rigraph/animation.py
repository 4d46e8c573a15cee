"""Keyframed parameter values.

In a rig file any numeric param (a number, or a nested list of numbers such as a list of
offsets) may be animated::

    envelope: {keys: [[1, 0.0], [24, 1.0]], interpolation: smooth}

``linear`` interpolates straight between keys, ``smooth`` uses monotone cubic (PCHIP) segments,
which never overshoot the keyed values, and ``step`` holds each key until the next. Before the
first key and after the last the value is held.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.interpolate import PchipInterpolator

Interpolation = Literal["linear", "smooth", "step"]


class Animated:
    """A keyframed value: ``value = animated(frame)``.

    - ``frames``: #K increasing key frames; ``values``: #K keyed values (all of one shape).
    """

    __slots__ = ("frames", "values", "interpolation", "_shape", "_flat", "_pchip", "_scalar", "_int")

    def __init__(self, keys, interpolation: Interpolation = "linear"):
        if interpolation not in ("linear", "smooth", "step"):
            raise ValueError(f"interpolation must be linear, smooth or step, not {interpolation!r}")
        if not keys:
            raise ValueError("an animated value needs at least one key")
        frames, values = [], []
        for index, key in enumerate(keys):
            if not isinstance(key, (list, tuple)) or len(key) != 2:
                raise ValueError(f"key {index} must be [frame, value], got {key!r}")
            frames.append(key[0])
            values.append(key[1])
        try:
            frames = np.asarray(frames, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("key frames must be numbers") from None
        if not np.all(np.isfinite(frames)):
            raise ValueError("key frames must be finite numbers")
        if np.any(np.diff(frames) <= 0):
            raise ValueError(f"key frames must increase strictly, got {frames.tolist()}")
        try:
            stacked = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("keyed values must be numbers (or lists of numbers) of one shape") from None
        if stacked.dtype == object or not np.all(np.isfinite(stacked)):
            raise ValueError("keyed values must be finite numbers of one shape")
        self.frames = frames
        self.values = stacked
        self.interpolation = interpolation
        self._shape = stacked.shape[1:]
        self._scalar = stacked.ndim == 1
        self._int = all(isinstance(v, int) and not isinstance(v, bool) for v in values)
        self._flat = stacked.reshape(len(frames), -1)
        self._pchip = PchipInterpolator(frames, self._flat, axis=0, extrapolate=False) if (
            interpolation == "smooth" and len(frames) > 1) else None

    @property
    def keys(self) -> list:
        return [[_plain(f), _plain(v)] for f, v in zip(self.frames, self.values)]

    def __call__(self, frame: float):
        frames = self.frames
        if frame <= frames[0]:
            flat = self._flat[0]
        elif frame >= frames[-1]:
            flat = self._flat[-1]
        elif self.interpolation == "step":
            flat = self._flat[np.searchsorted(frames, frame, side="right") - 1]
        elif self._pchip is not None:
            flat = self._pchip(frame)
        else:
            k = np.searchsorted(frames, frame, side="right") - 1
            t = (frame - frames[k]) / (frames[k + 1] - frames[k])
            flat = self._flat[k] * (1.0 - t) + self._flat[k + 1] * t
        if self._scalar:
            value = float(flat[0])
            return int(round(value)) if self._int else value
        return flat.reshape(self._shape).tolist()

    def to_spec(self) -> dict:
        return {"keys": self.keys, "interpolation": self.interpolation}

    def __repr__(self):
        return f"Animated({len(self.frames)} keys, {self.interpolation})"


def _plain(value):
    value = np.asarray(value)
    if value.ndim == 0:
        number = float(value)
        return int(number) if number.is_integer() else number
    return value.tolist()


def is_animation_spec(value) -> bool:
    return isinstance(value, dict) and "keys" in value and set(value) <= {"keys", "interpolation"}
