"""What the per-frame kernels share: serial and threaded builds of one numba kernel body,
and the check of the points a bound deformer is given.

A per-frame kernel is written once as a plain function whose outer loop is ``numba.prange``;
:func:`serial_and_threaded` compiles it twice (``prange`` is a plain ``range`` in the serial
build), under two names so each gets its own on-disk cache file. Callers pick the threaded
build for big meshes only (:func:`use_threads`).

numba's threads are OpenMP's (libgomp), whose idle workers spin for a while after every
parallel loop before they sleep. A frame runs many short loops, and on a shared two-core
machine the spinning worker takes the core the next loop's main thread needs: measured on this
project's machine, a threaded 100k-vertex LBS took 8 to 12 ms a frame with the default spin
and 0.8 to 1.1 ms with none (serial: 0.8 to 1.0 ms). So unless the environment says otherwise,
the workers sleep at once (``GOMP_SPINCOUNT=0``, set here before numba starts its threads).
"""
from __future__ import annotations

import os
import types

os.environ.setdefault("GOMP_SPINCOUNT", "0")

import numba  # noqa: E402
import numpy as np  # noqa: E402


def serial_and_threaded(body, name: str, fastmath=False) -> dict:
    """``{False: serial, True: threaded}`` compiled copies of ``body``.

    ``fastmath`` (numba's: a bool or a set of flags) stays off for kernels with identity cases
    that must hold bit for bit: contracting ``a * b - b * a`` into a fused multiply-add does
    not give 0.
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
