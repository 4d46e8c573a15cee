"""numba's threads: the threading layer the node library picks, and the threaded copy a
deformer's first working buffer is made with."""
import subprocess
import sys
import textwrap

import numba
import numpy as np
import pytest

from nodes.algo import compiled
from nodes.algo.compiled import COPY_ROWS, copy_points
from rigraph.graph import working_points
from rigraph.node import Inputs


def layer_in_a_fresh_process(layer=None) -> list[str]:
    """[the threading layer, cheap_threads(), the apply's choice at 46k active vertices] in a new
    process (the layer is chosen once, when numba first starts its threads), with
    NUMBA_THREADING_LAYER set to ``layer`` or unset."""
    script = textwrap.dedent("""
        import numpy as np, numba
        import nodes
        from nodes.algo.compiled import COPY_ROWS, cheap_threads, copy_points
        from nodes.resculpt_nodes import threaded_apply
        copy_points(np.zeros((4 * COPY_ROWS, 3)), threaded=True)
        print(numba.threading_layer(), cheap_threads(), threaded_apply(46_000))
    """)
    env = {"PATH": "/usr/bin:/bin"}
    if layer:
        env["NUMBA_THREADING_LAYER"] = layer
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                          env=env).stdout.split()[-3:]


@pytest.mark.skipif(compiled.TBB_LIBRARY is None, reason="the tbb package is not installed here")
@pytest.mark.parametrize("layer", [None, "tbb"])
def test_threads_run_on_tbb_where_the_tbb_package_is_installed(layer):
    assert layer_in_a_fresh_process(layer) == ["tbb", "True", "True"]


def test_on_another_layer_the_apply_keeps_to_one_thread_below_openmps_threshold():
    assert layer_in_a_fresh_process("workqueue") == ["workqueue", "False", "False"]


def test_thread_count_follows_set_num_threads_in_each_thread():
    """The kernels' choice of build and task size read numba's thread count without its locks:
    it must still be the count numba.set_num_threads set, for the thread that asks."""
    import threading

    launched = numba.config.NUMBA_NUM_THREADS
    assert compiled.thread_count() == numba.get_num_threads() == launched
    seen = {}
    try:
        numba.set_num_threads(1)
        assert compiled.thread_count() == 1
        assert not compiled.use_threads(10**6, True) and compiled.task_block(400, True) == 8

        def other():  # another thread keeps numba's default
            seen["other"] = (compiled.thread_count(), numba.get_num_threads())

        worker = threading.Thread(target=other)
        worker.start()
        worker.join()
    finally:
        numba.set_num_threads(launched)
    assert seen["other"] == (launched, launched)
    assert compiled.thread_count() == launched
    assert compiled.use_threads(10**6, True) == (launched > 1)


@pytest.mark.parametrize("rows", [0, 5, 2 * COPY_ROWS - 1, 2 * COPY_ROWS, 3 * COPY_ROWS + 17])
@pytest.mark.parametrize("threaded", [False, True])
def test_copy_points_is_a_writeable_copy_bit_for_bit(rows, threaded, monkeypatch):
    ran = spy_on_the_threaded_copy(monkeypatch)
    points = np.random.default_rng(rows).normal(size=(rows, 3))
    points[::7] = -0.0
    points.flags.writeable = False
    copied = copy_points(points, threaded)
    assert copied.flags.writeable and copied.flags.c_contiguous and copied.dtype == np.float64
    assert not np.shares_memory(copied, points)
    assert np.array_equal(copied.view(np.uint64), points.view(np.uint64))  # signs of zero too
    assert ran == ([rows] if threaded and rows >= 2 * COPY_ROWS and numba.get_num_threads() > 1 else [])


def spy_on_the_threaded_copy(monkeypatch) -> list:
    """The row counts the threaded copy kernel is called with, from now on."""
    ran, kernel = [], compiled._copy_kernels[True]
    monkeypatch.setitem(compiled._copy_kernels, True, lambda points, out: (ran.append(len(points)),
                                                                            kernel(points, out)))
    return ran


@pytest.mark.skipif(numba.get_num_threads() < 2, reason="one numba thread: the copy never runs threaded")
def test_copy_points_copies_strided_rows_on_threads_and_converts_other_types(monkeypatch):
    ran = spy_on_the_threaded_copy(monkeypatch)
    strided = np.arange(3 * 6 * COPY_ROWS, dtype=np.float64).reshape(-1, 3)[::2]  # 3 * COPY_ROWS rows, a view
    copied = copy_points(strided, True)
    assert ran == [3 * COPY_ROWS] and np.array_equal(copied, strided) and copied.flags.c_contiguous
    points = np.arange(3 * 3 * COPY_ROWS, dtype=np.float32).reshape(-1, 3)
    assert np.array_equal(copy_points(points, True), points.astype(np.float64)) and ran == [3 * COPY_ROWS]


def test_working_points_makes_its_copy_with_the_copy_it_is_given():
    mesh = type("M", (), {})()
    mesh.points = np.ones((4, 3))
    made = []
    inputs = Inputs(mesh=mesh)  # no engine: nothing is granted, so it copies
    result = working_points(inputs, copy=lambda p: made.append(p) or np.zeros((4, 3)))
    assert made == [mesh.points] and np.array_equal(result, np.zeros((4, 3)))
    default = working_points(inputs)
    assert np.array_equal(default, mesh.points) and not np.shares_memory(default, mesh.points)


@pytest.mark.skipif(compiled.TBB_LIBRARY is None, reason="the tbb package is not installed here")
def test_tbb_keeps_its_symbols_to_itself():
    """Loaded with local symbols: usd-core's bundled TBB goes on binding to its own."""
    script = textwrap.dedent("""
        import ctypes, numpy as np
        import nodes
        from nodes.algo.compiled import COPY_ROWS, copy_points
        copy_points(np.zeros((4 * COPY_ROWS, 3)), threaded=True)
        print(hasattr(ctypes.CDLL(None), "TBB_runtime_interface_version"))
    """)
    assert subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                          env={"PATH": "/usr/bin:/bin"}).stdout.split()[-1] == "False"
