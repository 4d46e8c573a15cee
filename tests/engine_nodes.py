"""Tiny node types for engine tests (registered on import, names start with test_)."""
from __future__ import annotations

import numpy as np

from rigraph import Deformer, FilePath, In, Mesh, Node, Out, register_node


@register_node("test_grid")
class TestGrid(Node):
    """A flat n by n grid of points in the xy plane."""

    size = In(int, default=3, ge=2, doc="Points along each side.")
    mesh = Out(Mesh, doc="The grid.")

    def compute(self, i):
        n = i.size
        x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
        faces = [[r * n + c, r * n + c + 1, (r + 1) * n + c] for r in range(n - 1) for c in range(n - 1)]
        return {"mesh": Mesh(np.c_[x.ravel(), y.ravel(), np.zeros(n * n)], faces)}


@register_node("test_lift")
class TestLift(Deformer):
    """Moves every point up by ``amount``."""

    amount = In(float, default=0.0, doc="Distance along +z.")

    def deform(self, i):
        return {"out": i.mesh.with_points(i.mesh.points + [0.0, 0.0, i.amount])}


@register_node("test_scale")
class TestScale(Deformer):
    """Scales every point about the origin by ``factor``."""

    factor = In(float, default=1.0, doc="Scale factor.")

    def deform(self, i):
        return {"out": i.mesh.with_points(i.mesh.points * i.factor)}


@register_node("test_add")
class TestAdd(Node):
    """a + b."""

    a = In(float, default=0.0, doc="First term.")
    b = In(float, default=0.0, doc="Second term.")
    out = Out(float, doc="The sum.")

    def compute(self, i):
        return {"out": i.a + i.b}


@register_node("test_clock")
class TestClock(Node):
    """The current frame, as a float."""

    time_dependent = True
    out = Out(float, doc="The frame.")

    def compute(self, i):
        return {"out": float(i.context.frame)}


@register_node("test_accumulate")
class TestAccumulate(Node):
    """Sums its input over frames from start_frame (a stateful node)."""

    stateful = True
    x = In(float, default=0.0, doc="Value added each frame.")
    start_frame = In(float, default=1.0, animatable=False, doc="Frame where the sum starts at x.")
    out = Out(float, doc="The running sum.")

    def compute(self, i, previous):
        total = (0.0 if previous is None else previous) + i.x
        return {"out": total}, total


@register_node("test_fail")
class TestFail(Node):
    """Always fails, to test error reporting."""

    x = In(float, default=0.0, doc="Ignored.")
    out = Out(float, doc="Never produced.")

    def compute(self, i):
        raise RuntimeError("Eeek!")


@register_node("test_file")
class TestFile(Node):
    """Reads the first number of a text file."""

    path = In(FilePath, doc="A text file holding a number.")
    out = Out(float, doc="The number.")

    def compute(self, i):
        with open(i.path) as stream:
            return {"out": float(stream.read().split()[0])}


@register_node("test_scaled_file")
class TestScaledFile(Node):
    """The first number of a text file times ``scale``, kept as a memo of both plugs (a parse
    that depends on a setting)."""

    path = In(FilePath, doc="A text file holding a number.")
    scale = In(float, default=1.0, doc="The factor.")
    out = Out(float, doc="The number times the factor.")

    def compute(self, i):
        def parse():
            with open(i.path) as stream:
                return float(stream.read().split()[0]) * i.scale
        return {"out": i.memo("scaled", parse)}


@register_node("test_slow_square")
class TestSlowSquare(Node):
    """x squared, slowly (long enough for the persistent cache to keep it)."""

    x = In(float, default=0.0, doc="The number.")
    out = Out(float, doc="x * x.")

    def compute(self, i):
        import time

        time.sleep(0.05)
        return {"out": i.x * i.x}


@register_node("test_fail_at")
class TestFailAt(Node):
    """Passes x through, and fails at one frame (a bad value deep in a clip)."""

    x = In(float, default=0.0, doc="The value.")
    frame = In(float, default=3.0, doc="The frame that fails.")
    out = Out(float, doc="x, passed through.")

    def compute(self, i):
        if i.context.frame == i.frame:
            raise ValueError(f"frame {i.frame:g} is bad")
        return {"out": i.x}


@register_node("test_parsed_file")
class TestParsedFile(Node):
    """Reads the first number of a text file, parsed once per file content (Inputs.memo), as
    the glTF and USD readers keep their parsed documents."""

    path = In(FilePath, doc="A text file holding a number.")
    scale = In(float, default=1.0, doc="What the number is multiplied by.")
    persist = In(bool, default=False, doc="Whether the persistent cache may keep the parsed number.")
    out = Out(float, doc="The number times scale.")

    def compute(self, i):
        def parse():
            with open(i.path) as stream:
                return float(stream.read().split()[0])

        return {"out": i.memo("parsed", parse, "path", persist=i.persist) * i.scale}


@register_node("test_sequence")
class TestSequence(Node):
    """A size by size grid made anew every frame (its own faces, and a velocity primvar), as a
    mesh sequence reader would."""

    time_dependent = True
    size = In(int, default=3, ge=2, doc="Points along each side.")
    mesh = Out(Mesh, doc="The grid at z = frame.")

    def compute(self, i):
        n = i.size
        x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
        corner = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
        faces = np.concatenate([np.c_[corner, corner + 1, corner + n], np.c_[corner + 1, corner + n + 1, corner + n]])
        points = np.c_[x.ravel(), y.ravel(), np.full(n * n, float(i.context.frame))]
        return {"mesh": Mesh(points, faces, {"velocity": np.ones((n * n, 3))})}


def held_bytes(values) -> int:
    """The bytes the arrays of ``values`` (meshes and arrays) hold, each buffer once."""
    seen, total = set(), 0

    def count(array):
        nonlocal total
        while isinstance(array.base, np.ndarray):
            array = array.base
        if id(array) not in seen:
            seen.add(id(array))
            total += array.nbytes

    for value in values:
        if isinstance(value, Mesh):
            for array in (value.points, value.faces, *value.primvars.values()):
                count(array)
        elif isinstance(value, np.ndarray):
            count(value)
    return total


@register_node("test_parsed_sum")
class TestParsedSum(Node):
    """Adds a text file's first number every frame from frame 1 (a stateful node that reads a
    file, parsed once per file content and kept on disk)."""

    stateful = True
    path = In(FilePath, doc="A text file holding a number.")
    out = Out(float, doc="The running sum.")

    def compute(self, i, previous):
        def parse():
            with open(i.path) as stream:
                return float(stream.read().split()[0])

        total = (0.0 if previous is None else previous) + i.memo("parsed", parse, "path")
        return {"out": total}, total


@register_node("test_reading_sum")
class TestReadingSum(Node):
    """Adds a text file's first number every frame from frame 1, reading the file at each step
    (a stateful node that reads a file)."""

    stateful = True
    path = In(FilePath, doc="A text file holding a number.")
    out = Out(float, doc="The running sum.")

    def compute(self, i, previous):
        with open(i.path) as stream:
            total = (0.0 if previous is None else previous) + float(stream.read().split()[0])
        return {"out": total}, total
