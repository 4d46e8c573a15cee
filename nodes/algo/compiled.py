"""What the peers' per-frame kernels share: serial and threaded builds of one numba kernel body,
and the check of the points a bound deformer is given.

A per-frame kernel is written once as a plain function whose outer loop is ``numba.prange``;
:func:`serial_and_threaded` compiles it twice (``prange`` is a plain ``range`` in the serial
build), under two names so each gets its own on-disk cache file. Callers pick the threaded
build for big meshes only: under CPU contention numba's workers can stall a frame by a
scheduler quantum, which costs more than they give: measured on this project's shared two-core
machine, delta mush on 100k vertices took 17 ms serial and 21 to 100 ms threaded. So the
deformers run serial unless asked.
"""
from __future__ import annotations

import types

import numba
import numpy as np

def serial_and_threaded(body, name: str, fastmath: bool = False) -> dict:
    """``{False: serial, True: threaded}`` compiled copies of ``body``.

    ``fastmath`` stays off for kernels with identity cases that must hold bit for bit:
    contracting ``a * b - b * a`` into a fused multiply-add does not give 0.
    """
    kernels = {}
    for threaded in (False, True):
        label = f"{name}_{'threaded' if threaded else 'serial'}"
        function = types.FunctionType(body.__code__, body.__globals__, label)
        function.__qualname__ = label
        # numpy's error model: a division by zero gives inf instead of a check that keeps loops scalar
        kernels[threaded] = numba.njit(parallel=threaded, fastmath=fastmath, error_model="numpy",
                                       cache=True)(function)
    return kernels


def use_threads(count: int, threaded: bool | None = None) -> bool:
    """Whether to run the threaded build on ``count`` items: only when ``threaded`` is true, the
    work is big enough to share (4096 items) and numba has more than one thread."""
    return bool(threaded) and count >= 4096 and numba.get_num_threads() > 1


def bound_points(points, vertex_count: int, deformer: str) -> np.ndarray:
    """``points`` as a contiguous #V by 3 float array, or a ``ValueError`` when the mesh does not
    have the #V vertices of the reference ``deformer`` was bound on."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape != (vertex_count, 3):
        raise ValueError(f"the mesh has {points.shape[0] if points.ndim == 2 else '?'} points but {deformer} was "
                         f"bound to a reference mesh of {vertex_count}: bind it on the same mesh")
    return points
