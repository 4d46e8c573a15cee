"""What the per-frame kernels share: serial and threaded builds of one numba kernel body,
and the check of the points a bound deformer is given.

A per-frame kernel is written once as a plain function whose outer loop is ``numba.prange``;
:func:`serial_and_threaded` compiles it twice (``prange`` is a plain ``range`` in the serial
build), under two names so each gets its own on-disk cache file. Callers pick the threaded
build for big meshes only (:func:`use_threads`).

numba's threads come from Intel TBB (the ``tbb`` package; UsdSkel's threads are TBB's too)
where it is installed, else from OpenMP (libgomp). The choice matters on a two-core machine
that other work shares, which is where TDs play rigs. Measured on this project's machine, on
the 100k-vertex production limb (``benchmarks/bench_frame.py``):

- **Idle machine.** Waking a sleeping worker costs about 20 us with TBB and 80 to 150 us with
  OpenMP. A frame runs a few parallel loops a few hundred microseconds apart. With TBB, running
  the resculptor applies on both cores cut the frame from 3.8 to 3.1 ms (frames of two rigs
  alternating in one process). With OpenMP it cut the frame only from 4.3 to 4.0 ms.
- **Busy machine** (a busy loop on the other core). Here a loop must not wait for a worker the
  scheduler has not run yet. A TBB loop's calling thread takes every task no worker has taken,
  so the threaded frame took what the serial one did (4.6 ms). OpenMP's static schedule hands
  the worker its half regardless: 6.5 ms with sleeping workers, with frames up to 17 ms. With
  workers spinning after each loop (``GOMP_SPINCOUNT=100000``) it took 15 ms, because a
  spinning worker holds the core the next loop's main thread needs.

The ``tbb`` wheel puts its library (``libtbb.so.12`` on Linux) in the environment's ``lib``
folder, where a virtual environment's loader does not look (numba issue 6108). So it is loaded
here by its path, with its symbols kept to itself (a library that links it by name, numba's TBB
pool, finds it loaded; usd-core's own TBB keeps binding to itself), before numba starts its
threads. numba then picks TBB first unless ``NUMBA_THREADING_LAYER`` names another layer. Where
threads are not TBB's (no ``tbb`` package, another layer chosen, threads started before the node
library was imported), :func:`cheap_threads` is false and callers keep to their OpenMP-era
thresholds. With OpenMP, the workers sleep as soon as a loop ends (``GOMP_SPINCOUNT=0``, unless
``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY`` is set; set in the process's environment when the
node library is imported, it holds for numba's threads if they start after that, for the
process's other OpenMP libraries and for its subprocesses).
"""
from __future__ import annotations

import ctypes
import os
import types
from importlib import metadata


#: The file of the ``tbb`` package's library, per platform.
_TBB_FILES = ("libtbb.so.12", "libtbb.12.dylib", "tbb12.dll")


def _load_tbb() -> str | None:
    """Load the ``tbb`` package's library; its path, or None where the package or the library
    is not there."""
    try:
        files = metadata.files("tbb") or ()
    except metadata.PackageNotFoundError:
        return None
    for file in files:
        if file.name in _TBB_FILES:
            path = str(file.locate())
            try:
                ctypes.CDLL(path)
            except OSError:
                return None
            return path
    return None


#: The path of the TBB library loaded for numba's threads, or None.
TBB_LIBRARY = _load_tbb()

if "GOMP_SPINCOUNT" not in os.environ and "OMP_WAIT_POLICY" not in os.environ:
    # (a GOMP_SPINCOUNT would override the user's OMP_WAIT_POLICY, so either one leaves it alone)
    os.environ["GOMP_SPINCOUNT"] = "0"

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba.np.ufunc import parallel as _numba_parallel  # noqa: E402


#: Tasks a kernel's thread takes at a time, their scratch buffers allocated once: at one
#: allocation a task (a few hundred a frame), a 100k-vertex LBS took 13% longer.
BLOCK = 8


def task_block(tasks: int, threaded: bool) -> int:
    """Tasks per block for a kernel of ``tasks`` tasks: :data:`BLOCK`, or fewer on threads where
    that would leave under four blocks a thread (a small mesh's few tasks still shared)."""
    if not threaded:
        return BLOCK
    return max(1, min(BLOCK, tasks // (4 * thread_count())))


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


_layer: list = []


def threading_layer() -> str:
    """The threading layer numba's threads run on (``"tbb"``, ``"omp"`` or ``"workqueue"``),
    starting them if they have not started yet."""
    if not _layer:
        numba.get_num_threads()  # starts them, without running a parallel loop
        _layer.append(numba.threading_layer())
    return _layer[0]


def thread_count() -> int:
    """``numba.get_num_threads()``: the threads a parallel loop started from this thread runs on
    (``numba.set_num_threads`` lowers it), starting them if they have not started.

    Once they run it is read straight from the threading layer: numba's own function takes two
    locks each call (one of them process-wide), 0.66 us on an idle machine and, measured in
    alternating blocks, 19 us of a 100k-vertex LBS frame's 650 (its three calls run after the
    kernel's pass has emptied the processor's caches)."""
    if _layer:
        count = getattr(_numba_parallel, "_get_num_threads", None)
        if callable(count):
            count = count()
            if count > 0:
                return count
        return numba.get_num_threads()
    threading_layer()
    return numba.get_num_threads()


def cheap_threads() -> bool:
    """Whether a parallel loop pays from a few thousand items: the threads are TBB's, whose
    workers wake in about 20 us and whose calling thread takes the tasks a descheduled worker
    has not (module docstring); and there are two or more."""
    return thread_count() > 1 and threading_layer() == "tbb"


def use_threads(count: int, threaded: bool | None = None) -> bool:
    """Whether to run the threaded build on ``count`` items: only when ``threaded`` is true, the
    work is big enough to share (4096 items) and numba has more than one thread."""
    return bool(threaded) and count >= 4096 and thread_count() > 1


#: Rows per task of :func:`copy_points`'s threaded build (a task of 128 KiB of float64 rows).
COPY_ROWS = 1 << 14


def _copy_body(points, out):
    rows = points.shape[0]
    for task in numba.prange((rows + COPY_ROWS - 1) // COPY_ROWS):
        for v in range(task * COPY_ROWS, min(rows, (task + 1) * COPY_ROWS)):
            out[v, 0] = points[v, 0]
            out[v, 1] = points[v, 1]
            out[v, 2] = points[v, 2]


_copy_kernels = serial_and_threaded(_copy_body, "_copy_points")


def copy_points(points, threaded: bool = False) -> np.ndarray:
    """A writeable C-ordered float64 copy of #V by 3 ``points``; with ``threaded``, written on
    numba's threads from 2 tasks up (a deformer's first copy of a 100k-vertex mesh: memory
    bound, and one core alone does not reach the machine's bandwidth)."""
    points = np.asarray(points)
    if (not threaded or points.ndim != 2 or points.shape[1] != 3 or points.dtype != np.float64
            or len(points) < 2 * COPY_ROWS or thread_count() < 2):
        return np.array(points, dtype=np.float64, order="C")
    out = np.empty(points.shape)
    _copy_kernels[True](points, out)
    return out


def cubic_coefficients(curve) -> np.ndarray:
    """#spans by 4 by 3 span polynomials of a curve (:func:`nodes.algo.curve.span_coefficients`)
    padded with zero terms to a cubic's, so one kernel evaluates polylines and cubics alike; the
    padding leaves every value exactly as it is (``0 t + c`` is ``c``)."""
    from .curve import _cubic_products, _span_matrices

    return _cubic_products(_span_matrices(len(curve.points), curve.degree), np.ascontiguousarray(curve.points))


@numba.njit(error_model="numpy", inline="always", cache=True)
def horner_cubic(c, span, t, d):
    """Component ``d`` of span ``span`` of #spans by 4 by 3 polynomials ``c`` at ``t``: Horner's
    rule in the order of :func:`nodes.algo.curve.evaluate`."""
    return ((c[span, 3, d] * t + c[span, 2, d]) * t + c[span, 1, d]) * t + c[span, 0, d]


@numba.njit(error_model="numpy", inline="always", cache=True)
def horner_quadratic(c, span, t, d):
    """:func:`horner_cubic` for #spans by 3 by 3 polynomials (a padded cubic's derivative)."""
    return (c[span, 2, d] * t + c[span, 1, d]) * t + c[span, 0, d]


def span_tasks(span, spans: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Tasks of at most ``size`` consecutive items all on one span, for items sorted by their
    #A ``span`` (of ``spans``): #T + 1 start positions (the last is #A) and #T spans."""
    starts = np.searchsorted(span, np.arange(spans + 1))
    per_span = -(-np.diff(starts) // size)
    task_span = np.repeat(np.arange(spans), per_span)
    within = np.arange(len(task_span)) - np.repeat(np.cumsum(per_span) - per_span, per_span)
    return np.append(np.repeat(starts[:-1], per_span) + within * size, len(span)).astype(np.int64), task_span


@numba.njit(error_model="numpy", inline="always", cache=True)
def gather_rows(points, index, start, count, buffer):
    """Rows 0, 1, 2 of ``buffer`` <- x, y, z of #V by 3 ``points`` at ``index[start:start + count]``
    (a kernel task's vertices, into buffers its vectorized loops read)."""
    for i in range(count):
        v = index[start + i]
        buffer[0, i] = points[v, 0]
        buffer[1, i] = points[v, 1]
        buffer[2, i] = points[v, 2]


@numba.njit(error_model="numpy", inline="always", cache=True)
def scatter_rows(buffer, index, start, count, out, first=0):
    """#V by 3 ``out`` at ``index[start:start + count]`` <- rows ``first`` to ``first + 2`` of
    ``buffer`` (a kernel task's results)."""
    for i in range(count):
        v = index[start + i]
        out[v, 0] = buffer[first, i]
        out[v, 1] = buffer[first + 1, i]
        out[v, 2] = buffer[first + 2, i]


def bound_points(points, vertex_count: int, deformer: str) -> np.ndarray:
    """``points`` as a contiguous #V by 3 float array, or a ``ValueError`` when the mesh does not
    have the #V vertices of the reference ``deformer`` was bound on."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.shape != (vertex_count, 3):
        raise ValueError(f"the mesh has {points.shape[0] if points.ndim == 2 else '?'} points but {deformer} was "
                         f"bound to a reference mesh of {vertex_count}: bind it on the same mesh")
    return points
