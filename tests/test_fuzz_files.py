"""Fuzzing the readers: mutations of a valid .glb (its bytes: flips, truncations, splices; and its
JSON: values replaced by other JSON values, keys removed, huge numbers), of an OBJ file and of
curve files. Every outcome is a correct result (finite values, indices in range, weights
summing to 1) or a clean error (the reader's own ``ValueError`` subclass, one line naming the
file), never another exception, a hang or a memory blow-up.

The reads run in a worker process (spawned once per module) whose address space is limited
(``RLIMIT_AS``, its size after start-up plus :data:`MEMORY_MARGIN`), so an allocation that the
file's few kilobytes do not justify fails as ``MemoryError`` instead of exhausting the machine,
and each read has :data:`TIMEOUT` seconds. Examples are drawn at random locally and from a
fixed seed on CI (``CI`` set), so a CI run is reproducible.
"""
from __future__ import annotations

import copy
import json
import multiprocessing
import os
import shutil
import tempfile
import traceback
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_hostile_files import POINTS, TRIANGLES, glb_bytes, small_gltf

MEMORY_MARGIN = 512 << 20
TIMEOUT = 20.0

FUZZ = settings(max_examples=int(os.environ.get("RIGRAPH_FUZZ_EXAMPLES", "1000")), deadline=None,
                derandomize=bool(os.environ.get("CI")), database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# -- the worker ----------------------------------------------------------------------------------

def _vm_size() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


def _read_gltf(path):
    from nodes.io import gltf

    loaded = gltf.load_gltf(path)
    problems = []
    for index in range(len(loaded.mesh_names())):
        mesh = loaded.mesh(index)
        problems += _mesh_problems(mesh)
        for skin in range(len(loaded.instances_of(index))):
            binding = loaded.binding(index, skin)
            problems += _binding_problems(binding, mesh, len(loaded.node_names))
    for clip in range(len(loaded.clip_names())):
        for time in (-1.0, 0.0, 0.4, 0.75, 3.0):
            if not np.isfinite(loaded.pose(clip, time).matrices).all():
                problems.append(f"clip {clip} at {time}: non-finite pose")
    return problems


def _mesh_problems(mesh):
    problems = []
    if mesh.points.ndim != 2 or mesh.points.shape[1] != 3 or not np.isfinite(mesh.points).all():
        problems.append(f"mesh {mesh.name!r}: points of shape {mesh.points.shape}, or non-finite")
    if mesh.faces.size and (mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.points)):
        problems.append(f"mesh {mesh.name!r}: face index outside its {len(mesh.points)} points")
    return problems


def _binding_problems(binding, mesh, nodes):
    problems = []
    if binding.weights.shape != binding.indices.shape or len(binding.weights) != len(mesh.points):
        problems.append(f"binding rows {binding.weights.shape} for {len(mesh.points)} points")
    elif not np.isfinite(binding.weights).all() or not np.allclose(binding.weights.sum(axis=1), 1.0):
        problems.append("weights non-finite or not summing to 1")
    elif binding.indices.size and (binding.indices.min() < 0 or binding.indices.max() >= len(binding.joint_nodes)):
        problems.append("joint index outside the skin")
    if len(binding.joint_nodes) and (binding.joint_nodes.min() < 0 or binding.joint_nodes.max() >= nodes):
        problems.append("joint node outside the file")
    if binding.inverse_bind.shape != (len(binding.joint_nodes), 4, 4) or not np.isfinite(binding.inverse_bind).all():
        problems.append("inverse bind matrices of the wrong shape or non-finite")
    return problems


def _read_obj(path):
    from nodes.io.obj import read_obj

    return _mesh_problems(read_obj(path))


def _read_curve(path):
    from nodes.curves import read_curve_file

    curve = read_curve_file(path)
    if curve.degree not in (1, 3) or len(curve.points) < curve.degree + 1 or not np.isfinite(curve.points).all():
        return [f"curve of degree {curve.degree} with points {curve.points.shape}, or non-finite"]
    return []


def _readers():
    from nodes.curves import CurveFileError
    from nodes.io.gltf import GltfError
    from nodes.io.obj import ObjError

    return {"gltf": (_read_gltf, GltfError), "obj": (_read_obj, ObjError), "curve": (_read_curve, CurveFileError),
            "probe": (_probe, ValueError)}


def _probe(path):
    """For the harness's own test: the file says ``allocate BYTES`` or ``sleep SECONDS``."""
    import time

    action, amount = open(path).read().split()
    if action == "allocate":
        np.ones(int(amount), np.uint8)
    else:
        time.sleep(float(amount))
    return []


def _worker(connection):
    """Read the files the test sends, in a limited address space; answer each with an outcome."""
    import resource

    readers = _readers()
    warnings.simplefilter("ignore")                      # a warning is a valid outcome here
    folder = tempfile.mkdtemp(prefix="rigraph-fuzz-")
    resource.setrlimit(resource.RLIMIT_AS, (_vm_size() + MEMORY_MARGIN, resource.RLIM_INFINITY))
    count = 0
    try:
        while True:
            try:
                kind, suffix, data = connection.recv()
            except EOFError:
                break
            count += 1
            path = os.path.join(folder, f"fuzz{count}{suffix}")  # a new name: no reader cache can answer
            with open(path, "wb") as handle:
                handle.write(data)
            read, error_type = readers[kind]
            try:
                problems = read(path)
                outcome = ("wrong", "; ".join(problems)) if problems else ("ok", "")
            except error_type as error:
                message = str(error)
                named = path in message
                outcome = ("clean", message) if named and "\n" not in message else ("unclear", message)
            except BaseException as error:  # noqa: BLE001 - what the test is looking for
                outcome = ("crash", f"{type(error).__name__}: {error}\n{traceback.format_exc()}")
            finally:
                os.unlink(path)
            connection.send(outcome)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


class Worker:
    """The worker process and the round trip to it; restarted after a hang or a death."""

    def __init__(self):
        self.context = multiprocessing.get_context("spawn")
        self.process = None
        self.start()

    def start(self):
        self.connection, child = self.context.Pipe()
        self.process = self.context.Process(target=_worker, args=(child,), daemon=True)
        self.process.start()
        child.close()

    def stop(self):
        if self.process is not None:
            self.connection.close()
            self.process.join(5)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()
            self.process = None

    def read(self, kind, suffix, data, timeout=TIMEOUT) -> tuple:
        self.connection.send((kind, suffix, bytes(data)))
        if not self.connection.poll(timeout):
            self.process.kill()
            self.process.join()
            self.start()
            return ("hang", f"no answer within {timeout} s")
        try:
            return self.connection.recv()
        except EOFError:
            code = self.process.exitcode
            self.process.join()
            self.start()
            return ("crash", f"the worker died (exit code {code})")


@pytest.fixture(scope="module")
def worker():
    running = Worker()
    yield running
    running.stop()


def expect_clean(outcome, data):
    """A correct result or a clean error; anything else fails naming what was read."""
    kind, detail = outcome
    assert kind in ("ok", "clean"), f"{kind}: {detail}\n(input: {bytes(data)[:300]!r}...)"


# -- glTF: bytes ---------------------------------------------------------------------------------

BASE_GLB = glb_bytes(*small_gltf())


@st.composite
def byte_mutations(draw, base: bytes):
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "set", "truncate", "delete", "duplicate", "insert"]))
        position = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[position] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set" and data:
            data[position] = draw(st.sampled_from([0, 0xFF, 0x7F, 0x80, ord("["), ord('"'), ord("9")]))
        elif kind == "truncate":
            del data[position:]
        elif kind == "delete":
            del data[position:position + draw(st.integers(1, 64))]
        elif kind == "duplicate":
            size = draw(st.integers(1, 64))
            data[position:position] = data[position:position + size]
        else:
            data[position:position] = draw(st.binary(min_size=1, max_size=16))
    return bytes(data)


@FUZZ
@given(data=byte_mutations(BASE_GLB))
def test_mutated_glb_bytes(worker, data):
    expect_clean(worker.read("gltf", ".glb", data), data)


# -- glTF: JSON ----------------------------------------------------------------------------------

HUGE = [2**31 - 1, 2**31, 2**32, 2**53 + 1, 2**63, 2**64, 10**30, 10**400, -(2**63), 1e308, -1e308, 3.5e38, 1e-320]
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 40) | st.integers() | st.sampled_from(HUGE)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8)
    | st.sampled_from(["VEC3", "MAT4", "SCALAR", "LINEAR", "CUBICSPLINE", "rotation", "../x.bin", "data:,", "2.0"]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=8)


def _paths(value, prefix=()):
    """Every place in a JSON value, as key/index tuples."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, prefix + (key,))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _paths(item, prefix + (index,))


BASE_DOCUMENT, BASE_BINARY = small_gltf()
DOCUMENT_PATHS = [p for p in _paths(BASE_DOCUMENT) if p]


def _parent(document, path):
    target = document
    for key in path[:-1]:
        target = target[key]
    return target


@st.composite
def json_mutations(draw, base, places):
    document = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(places))
        try:
            parent = _parent(document, path)
            parent[path[-1]]
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced this place
        if not isinstance(parent, (dict, list)):
            continue  # replaced by a string, which indexes but cannot be edited
        action = draw(st.sampled_from(["replace", "replace", "remove", "huge"]))
        if action == "remove":
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(st.sampled_from(HUGE) if action == "huge" else JSON_VALUES)
    return document


@FUZZ
@given(document=json_mutations(BASE_DOCUMENT, DOCUMENT_PATHS))
def test_mutated_gltf_json(worker, document):
    data = glb_bytes(document, BASE_BINARY)
    expect_clean(worker.read("gltf", ".glb", data), data)


def test_the_fuzzed_files_start_valid(worker):
    """The unmutated inputs read correctly, so the fuzzing starts from files that work."""
    assert worker.read("gltf", ".glb", BASE_GLB) == ("ok", "")
    assert worker.read("obj", ".obj", BASE_OBJ) == ("ok", "")
    for suffix, data in BASE_CURVES.items():
        assert worker.read("curve", suffix, data) == ("ok", ""), suffix


def test_the_worker_catches_blow_ups_and_hangs(worker):
    """The harness itself: an allocation beyond the margin fails as MemoryError, a read that
    does not finish is reported as a hang, and the worker goes on after both."""
    assert worker.read("probe", ".txt", b"allocate 1000000") == ("ok", "")
    kind, detail = worker.read("probe", ".txt", f"allocate {MEMORY_MARGIN + (64 << 20)}".encode())
    assert kind == "crash" and detail.startswith("MemoryError")
    assert worker.read("probe", ".txt", b"sleep 30", timeout=1.0)[0] == "hang"
    kind, detail = worker.read("curve", ".txt", b"0 0 0\n" * 10)
    assert kind == "clean" and "distinct" in detail


# -- OBJ -----------------------------------------------------------------------------------------

BASE_OBJ = ("# a strip\no strip\n" + "".join(f"v {x:.6g} {y:.6g} {z:.6g}\n" for x, y, z in POINTS)
            + "vt 0 0\nvt 1 0\nvn 0 0 1\ng body\n"
            + "".join(f"f {a + 1}/1/1 {b + 1}/2/1 {c + 1}//1\n" for a, b, c in TRIANGLES[:4].tolist())
            + "".join(f"f {a - len(POINTS)} {b - len(POINTS)} {c - len(POINTS)}\n" for a, b, c in TRIANGLES[4:].tolist())
            + "f 1 2 5 4\n").encode()
OBJ_TOKENS = ["v", "f", "vt", "#", "0", "-1", "-99", "1", "13", "99999999999999999999", "nan", "inf", "1e999",
              "-0", "1/2/3", "1//", "/", "", "x", "1.5", "\x00", "\xf5", "1e-400", "v 1 2", "f 1 2"]


@st.composite
def text_mutations(draw, base: bytes, tokens):
    lines = base.decode().split("\n")
    for _ in range(draw(st.integers(1, 4))):
        row = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["token", "token", "delete", "duplicate", "swap"]))
        fields = lines[row].split(" ")
        if action == "token":
            fields[draw(st.integers(0, len(fields) - 1))] = draw(st.sampled_from(tokens))
            lines[row] = " ".join(fields)
        elif action == "delete":
            del lines[row]
            lines = lines or [""]
        elif action == "duplicate":
            lines.insert(row, lines[row])
        else:
            other = draw(st.integers(0, len(lines) - 1))
            lines[row], lines[other] = lines[other], lines[row]
    return "\n".join(lines).encode("utf-8", errors="surrogateescape")


@FUZZ
@given(data=text_mutations(BASE_OBJ, OBJ_TOKENS) | byte_mutations(BASE_OBJ))
def test_mutated_obj(worker, data):
    expect_clean(worker.read("obj", ".obj", data), data)


# -- curve files ---------------------------------------------------------------------------------

CURVE_POINTS = [[0.0, 0.0, 0.0], [0.1, 0.5, 0.0], [0.3, 1.0, 0.1], [0.2, 1.5, 0.2], [0.0, 2.0, 0.2]]
CURVE_DOCUMENT = {"degree": 3, "points": CURVE_POINTS}
BASE_CURVES = {
    ".json": json.dumps(CURVE_DOCUMENT).encode(),
    ".yaml": ("degree: 3\npoints:\n" + "".join(f"  - [{x}, {y}, {z}]\n" for x, y, z in CURVE_POINTS)).encode(),
    ".txt": ("# a curve\n" + "".join(f"{x} {y} {z}\n" for x, y, z in CURVE_POINTS)).encode(),
}
CURVE_PATHS = [p for p in _paths(CURVE_DOCUMENT) if p]
CURVE_TOKENS = ["nan", "inf", "1e999", "-0", "x", "", "1,", "[", "]", "{", ":", "- ", "&a", "*a", "!!python/object",
                "9" * 400, "true", "null", "'", "#"]


@st.composite
def curve_files(draw):
    suffix = draw(st.sampled_from(sorted(BASE_CURVES)))
    how = draw(st.sampled_from(["structure", "text", "bytes"]))
    if how == "structure" and suffix != ".txt":
        document = draw(json_mutations(CURVE_DOCUMENT, CURVE_PATHS))
        if suffix == ".json":
            return suffix, json.dumps(document).encode()
        import yaml

        return suffix, yaml.safe_dump(document).encode()
    if how == "text":
        return suffix, draw(text_mutations(BASE_CURVES[suffix], CURVE_TOKENS))
    return suffix, draw(byte_mutations(BASE_CURVES[suffix]))


@FUZZ
@given(file=curve_files())
def test_mutated_curve_files(worker, file):
    suffix, data = file
    expect_clean(worker.read("curve", suffix, data), data)
