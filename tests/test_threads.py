"""numba's threads: the threading layer the node library picks, and the threaded copy a
deformer's first working buffer is made with."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from nodes.algo import compiled
from nodes.algo.compiled import COPY_ROWS, copy_points
from rigraph.graph import working_points
from rigraph.node import Inputs


@pytest.mark.skipif(compiled.TBB_LIBRARY is None, reason="the tbb package is not installed here")
def test_threads_run_on_tbb_where_the_tbb_package_is_installed():
    # a fresh process: the layer is chosen once, when numba first starts its threads
    script = textwrap.dedent("""
        import numpy as np, numba
        import nodes
        from nodes.algo.compiled import copy_points, COPY_ROWS
        copy_points(np.zeros((4 * COPY_ROWS, 3)), threaded=True)
        print(numba.threading_layer())
    """)
    layer = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                           env={"PATH": "/usr/bin:/bin"}).stdout.split()[-1]
    assert layer == "tbb"


def test_a_layer_named_in_the_environment_is_left_to_numba():
    script = "import os; os.environ['NUMBA_THREADING_LAYER'] = 'workqueue'\n" \
             "from nodes.algo import compiled; print(compiled.TBB_LIBRARY)"
    assert subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          check=True).stdout.split()[-1] == "None"


@pytest.mark.parametrize("rows", [0, 5, 2 * COPY_ROWS - 1, 2 * COPY_ROWS, 3 * COPY_ROWS + 17])
@pytest.mark.parametrize("threaded", [False, True])
def test_copy_points_is_a_writeable_copy_bit_for_bit(rows, threaded):
    points = np.random.default_rng(rows).normal(size=(rows, 3))
    points[::7] = -0.0
    points.flags.writeable = False
    copied = copy_points(points, threaded)
    assert copied.flags.writeable and copied.flags.c_contiguous and copied.dtype == np.float64
    assert not np.shares_memory(copied, points)
    assert np.array_equal(copied.view(np.uint64), points.view(np.uint64))  # signs of zero too


def test_copy_points_converts_what_is_not_float64_rows():
    points = np.arange(12, dtype=np.float32).reshape(4, 3)
    assert np.array_equal(copy_points(points, True), points.astype(np.float64))
    strided = np.arange(6 * COPY_ROWS, dtype=np.float64).reshape(-1, 3)[::2]
    assert np.array_equal(copy_points(strided, True), strided)


def test_working_points_makes_its_copy_with_the_copy_it_is_given():
    mesh = type("M", (), {})()
    mesh.points = np.ones((4, 3))
    made = []
    inputs = Inputs(mesh=mesh)  # no engine: nothing is granted, so it copies
    result = working_points(inputs, copy=lambda p: made.append(p) or np.zeros((4, 3)))
    assert made == [mesh.points] and np.array_equal(result, np.zeros((4, 3)))
    default = working_points(inputs)
    assert np.array_equal(default, mesh.points) and not np.shares_memory(default, mesh.points)
