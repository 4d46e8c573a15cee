"""Hostile and broken files, made here in tmp_path: each is refused with the reader's error type
and a message naming the file and the problem (and no other exception, no hang, no huge
allocation); the valid file they are made from reads back exactly what was written into it.

``small_gltf`` builds that valid file (a skinned, animated strip with an interleaved vertex
buffer, a sparse accessor and three samplers); the fuzz tests mutate it too."""
from __future__ import annotations

import base64
import json
import math
import os
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from nodes.algo.transforms import trs_to_matrix
from nodes.curves import CurveFileError, read_curve_file
from nodes.io.gltf import MAX_IMPLICIT_VALUES, GltfError, check_document, load_gltf
from nodes.io.obj import ObjError, read_obj
from nodes.io.usd import UsdError, load_usd_skel, read_usd_mesh

# -- a small valid glTF, built byte by byte ------------------------------------------------------

ROWS, COLUMNS = 4, 3
POINTS = np.array([[x * 0.5, y * 0.4, 0.1 * x * y] for y in range(ROWS) for x in range(COLUMNS)], np.float32)
NORMALS = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(POINTS), 1))
CELLS = [(r * COLUMNS + c, r * COLUMNS + c + 1, (r + 1) * COLUMNS + c + 1, (r + 1) * COLUMNS + c)
         for r in range(ROWS - 1) for c in range(COLUMNS - 1)]
TRIANGLES = np.array([(a, b, c) for a, b, c, _ in CELLS] + [(a, c, d) for a, _, c, d in CELLS], np.uint16)
UPPER = POINTS[:, 1] / POINTS[:, 1].max()
JOINTS = np.tile(np.array([0, 1, 0, 0], np.uint8), (len(POINTS), 1))
WEIGHTS = np.stack([1.0 - UPPER, UPPER, 0 * UPPER, 0 * UPPER], axis=1).astype(np.float32)
BIND = [trs_to_matrix([0.0, 0.0, 0.0], [0, 0, 0, 1], [1, 1, 1]),
        trs_to_matrix([0.0, 0.6, 0.0], [0, 0, 0, 1], [1, 1, 1])]
INVERSE_BIND = np.array([np.linalg.inv(m) for m in BIND], np.float32)
TIMES = np.array([0.0, 0.5, 1.0], np.float32)
HALF = math.sqrt(0.5)
ROTATIONS = np.array([[0, 0, 0, 1], [0, 0, HALF, HALF], [0, 0, 0, 1]], np.float32)
STEPS = np.array([[0, 0, 0], [0.2, 0, 0], [0.4, 0, 0]], np.float32)
SPARSE_ROWS = np.array([2], np.uint8)                       # key 2 of the translation, replaced
SPARSE_VALUES = np.array([[0.1, 0.3, 0.0]], np.float32)
CUBIC = np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0], [0, 0, 0], [1.5, 1, 1], [0, 0, 0], [0, 0, 0], [1, 1, 1], [0, 0, 0]],
                 np.float32)


def small_gltf():
    """(JSON document as a dict, binary buffer) of a valid skinned, animated glTF 2.0 file."""
    chunks, views = bytearray(), []

    def view(data: bytes, stride=None):
        while len(chunks) % 4:
            chunks.append(0)
        entry = {"buffer": 0, "byteOffset": len(chunks), "byteLength": len(data)}
        if stride:
            entry["byteStride"] = stride
        chunks.extend(data)
        views.append(entry)
        return len(views) - 1

    interleaved = np.concatenate([POINTS, NORMALS], axis=1).astype(np.float32).tobytes()
    vertex_view = view(interleaved, stride=24)
    accessors = [
        {"bufferView": vertex_view, "byteOffset": 0, "componentType": 5126, "count": len(POINTS), "type": "VEC3",
         "min": POINTS.min(0).tolist(), "max": POINTS.max(0).tolist()},                        # 0 POSITION
        {"bufferView": vertex_view, "byteOffset": 12, "componentType": 5126, "count": len(POINTS), "type": "VEC3"},
        {"bufferView": view(TRIANGLES.tobytes()), "componentType": 5123, "count": TRIANGLES.size, "type": "SCALAR"},
        {"bufferView": view(JOINTS.tobytes()), "componentType": 5121, "count": len(POINTS), "type": "VEC4"},
        {"bufferView": view(WEIGHTS.tobytes()), "componentType": 5126, "count": len(POINTS), "type": "VEC4"},
        {"bufferView": view(np.ascontiguousarray(INVERSE_BIND.transpose(0, 2, 1)).tobytes()), "componentType": 5126,
         "count": 2, "type": "MAT4"},                                                           # 5
        {"bufferView": view(TIMES.tobytes()), "componentType": 5126, "count": 3, "type": "SCALAR",
         "min": [0.0], "max": [1.0]},
        {"bufferView": view(ROTATIONS.tobytes()), "componentType": 5126, "count": 3, "type": "VEC4"},
        {"bufferView": view(STEPS.tobytes()), "componentType": 5126, "count": 3, "type": "VEC3",
         "sparse": {"count": 1, "indices": {"bufferView": view(SPARSE_ROWS.tobytes()), "componentType": 5121},
                    "values": {"bufferView": view(SPARSE_VALUES.tobytes())}}},
        {"bufferView": view(CUBIC.tobytes()), "componentType": 5126, "count": 9, "type": "VEC3"},   # 9
    ]
    document = {
        "asset": {"version": "2.0", "generator": "rigraph tests"},
        "scene": 0, "scenes": [{"nodes": [0, 2]}],
        "nodes": [{"name": "root", "children": [1]},
                  {"name": "upper", "translation": [0.0, 0.6, 0.0]},
                  {"name": "body", "mesh": 0, "skin": 0}],
        "meshes": [{"name": "strip", "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "JOINTS_0": 3,
                                                                    "WEIGHTS_0": 4}, "indices": 2}]}],
        "skins": [{"joints": [0, 1], "inverseBindMatrices": 5}],
        "animations": [{"name": "bend",
                        "samplers": [{"input": 6, "output": 7}, {"input": 6, "output": 8, "interpolation": "STEP"},
                                     {"input": 6, "output": 9, "interpolation": "CUBICSPLINE"}],
                        "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}},
                                     {"sampler": 1, "target": {"node": 0, "path": "translation"}},
                                     {"sampler": 2, "target": {"node": 1, "path": "scale"}}]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(chunks)}],
    }
    return document, bytes(chunks)


def glb_bytes(document, binary, version=2) -> bytes:
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    binary = binary + b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", version, 12 + len(body)) + body


def write_glb(path, document=None, binary=None):
    default_document, default_binary = small_gltf()
    path.write_bytes(glb_bytes(document if document is not None else default_document,
                               binary if binary is not None else default_binary))
    return path


def write_gltf(folder, edit=None, uri="strip.bin", binary=None, name="strip.gltf"):
    """A .gltf with an external buffer (``uri``, written beside it when relative), edited."""
    document, default_binary = small_gltf()
    document["buffers"][0]["uri"] = uri
    if uri == "strip.bin":
        (folder / "strip.bin").write_bytes(binary if binary is not None else default_binary)
    if edit:
        edit(document)
    path = folder / name
    path.write_text(json.dumps(document))
    return path


def read_everything(path):
    """Everything the glTF nodes read from a file: meshes, bindings, clips, poses at a few times."""
    loaded = load_gltf(path)
    results = []
    for index in range(len(loaded.mesh_names())):
        mesh = loaded.mesh(index)
        results.append(mesh)
        for skin in range(len(loaded.instances_of(index))):
            results.append(loaded.binding(index, skin))
    for clip in range(len(loaded.clip_names())):
        results.extend(loaded.pose(clip, t) for t in (-1.0, 0.0, 0.3, 0.75, 2.0))
    return loaded, results


def refused(path, *fragments, error=GltfError):
    """The message of ``error`` raised reading everything of ``path``; it names the file and holds
    every fragment."""
    with pytest.raises(error) as caught:
        if error is GltfError:
            read_everything(path)
        elif error is ObjError:
            read_obj(path)
        elif error is CurveFileError:
            read_curve_file(path)
    message = str(caught.value)
    assert str(path) in message or repr(str(path)) in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    assert "\n" not in message
    return message


# -- the valid file ------------------------------------------------------------------------------

@pytest.mark.parametrize("form", ["glb", "external", "embedded"])
def test_the_small_file_reads_back_what_was_written(tmp_path, form):
    document, binary = small_gltf()
    if form == "glb":
        path = write_glb(tmp_path / "strip.glb")
    elif form == "external":
        path = write_gltf(tmp_path)
    else:
        document["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
        path = tmp_path / "strip.gltf"
        path.write_text(json.dumps(document))
    loaded, _ = read_everything(path)
    mesh = loaded.mesh(0)
    assert np.array_equal(mesh.points, POINTS.astype(np.float64))          # through the 24-byte stride
    assert np.array_equal(mesh.faces, TRIANGLES.reshape(-1, 3))
    binding = loaded.binding(0, 0)
    assert np.allclose(binding.weights, WEIGHTS / WEIGHTS.sum(axis=1, keepdims=True))
    assert np.allclose(binding.inverse_bind, INVERSE_BIND, atol=1e-7)
    clip = loaded.clip(0)
    translation = next(g for g in clip.groups if g.path == "translation")
    assert np.allclose(translation.values[0][2], SPARSE_VALUES[0])          # the sparse value replaced key 2
    root = loaded.node_names.index("root")
    assert np.allclose(loaded.pose(0, 0.75).matrices[root][:3, 3], STEPS[1])  # STEP holds key 1
    upper = loaded.node_names.index("upper")
    quarter = loaded.pose(0, 0.5).matrices[upper]
    turn = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])                  # 90 degrees about z, then scale 1.5 in x
    assert np.allclose(quarter[:3, :3], turn @ np.diag([1.5, 1.0, 1.0]), atol=1e-6)


def test_a_buffer_may_be_named_by_an_absolute_path_inside_the_folder(tmp_path):
    path = write_gltf(tmp_path)
    document = json.loads(path.read_text())
    document["buffers"][0]["uri"] = str(tmp_path / "strip.bin")
    (tmp_path / "absolute.gltf").write_text(json.dumps(document))
    assert np.array_equal(load_gltf(tmp_path / "absolute.gltf").mesh(0).points, POINTS.astype(np.float64))
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "strip.bin").write_bytes((tmp_path / "strip.bin").read_bytes())
    document["buffers"][0]["uri"] = "sub/strip%2Ebin"                          # percent-encoded, below the folder
    (tmp_path / "below.gltf").write_text(json.dumps(document))
    assert load_gltf(tmp_path / "below.gltf").mesh(0).vertex_count == len(POINTS)


def test_a_buffer_file_longer_than_declared_is_read_only_as_far_as_declared(tmp_path):
    _, binary = small_gltf()
    path = write_gltf(tmp_path, binary=binary + b"\x7f" * 100_000)
    loaded = load_gltf(path)
    assert np.array_equal(loaded.mesh(0).points, POINTS.astype(np.float64))
    assert len(loaded._buffer(0)) == len(binary)


def test_a_sparse_accessor_without_a_buffer_view_is_zeros_and_its_sparse_values(tmp_path):
    def edit(document):
        steps = document["accessors"][8]
        del steps["bufferView"]
    loaded = load_gltf(write_gltf(tmp_path, edit))
    translation = next(g for g in loaded.clip(0).groups if g.path == "translation")
    assert np.allclose(translation.values[0], [[0, 0, 0], [0, 0, 0], SPARSE_VALUES[0]])


# -- hostile glTF files --------------------------------------------------------------------------

def edited(tmp_path, edit, name="strip.gltf"):
    return write_gltf(tmp_path, edit, name=name)


def set_at(keys, value):
    def edit(document):
        target = document
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value
    return edit


GLTF_CASES = {
    # buffers: where they are, what they are, how long
    "uri up and out": (set_at(["buffers", 0, "uri"], "../../etc/passwd"), ["outside the glTF's folder"]),
    "uri absolute outside": (set_at(["buffers", 0, "uri"], "/etc/passwd"), ["outside the glTF's folder"]),
    "uri /dev/zero": (set_at(["buffers", 0, "uri"], "/dev/zero"), ["outside the glTF's folder"]),
    "uri a URL": (set_at(["buffers", 0, "uri"], "https://example.com/strip.bin"), ["not a relative file path"]),
    "uri file scheme": (set_at(["buffers", 0, "uri"], "file:///etc/passwd"), ["not a relative file path"]),
    "uri a folder": (set_at(["buffers", 0, "uri"], "."), ["is a folder"]),
    "uri missing file": (set_at(["buffers", 0, "uri"], "gone.bin"), ["gone.bin", "cannot open"]),
    "byteLength beyond the file": (set_at(["buffers", 0, "byteLength"], 10**12), ["truncated"]),
    "data URI not base64": (set_at(["buffers", 0, "uri"], "data:text/plain,hello"), ["not base64"]),
    "data URI too short": (set_at(["buffers", 0, "uri"], "data:application/octet-stream;base64,AAAA"),
                           ["declares", "truncated"]),
    # accessors and buffer views
    "huge count, no bufferView": (lambda d: d["accessors"][0].update(count=2**31, bufferView=None),
                                  ["accessors[0].count", "without a bufferView"]),
    "stride smaller than a VEC3": (set_at(["bufferViews", 0, "byteStride"], 4), ["byteStride 4", "at least 12"]),
    "stride not a multiple of 4": (set_at(["bufferViews", 0, "byteStride"], 26), ["byteStride is 26", "multiple of 4"]),
    "stride above 252": (set_at(["bufferViews", 0, "byteStride"], 256), ["byteStride is 256", "from 4 to 252"]),
    "view beyond its buffer": (set_at(["bufferViews", 1, "byteLength"], 10**6), ["bufferView 1", "beyond its buffer"]),
    "misaligned float accessor": (set_at(["accessors", 4, "byteOffset"], 2), ["byte offset of", "aligned"]),
    "count as a string": (set_at(["accessors", 0, "count"], "12"), ["accessors[0].count is '12'", "integer >= 1"]),
    "count too large for its view": (set_at(["accessors", 2, "count"], 10**6), ["larger than its buffer"]),
    "unknown type": (set_at(["accessors", 0, "type"], "VEC5"), ["accessors[0].type is 'VEC5'", "VEC3"]),
    "POSITION of bytes": (set_at(["accessors", 0, "componentType"], 5121),
                          ["POSITION", "is VEC3 of UNSIGNED_BYTE", "must be VEC3 of FLOAT"]),
    "JOINTS of floats": (set_at(["accessors", 3, "componentType"], 5126), ["JOINTS_0", "must be VEC4 of UNSIGNED_BYTE"]),
    "WEIGHTS as VEC3": (set_at(["accessors", 4, "type"], "VEC3"), ["WEIGHTS_0", "must be VEC4"]),
    "normalized indices": (set_at(["accessors", 2, "normalized"], True), ["indices", "normalized UNSIGNED_SHORT"]),
    "normalized floats": (set_at(["accessors", 0, "normalized"], True), ["may be normalized, not FLOAT"]),
    "min of the wrong length": (set_at(["accessors", 0, "min"], [0, 0]), ["accessors[0].min", "array of 3 numbers"]),
    "sparse count above count": (set_at(["accessors", 8, "sparse", "count"], 5), ["sparse.count is 5", "from 1 to"]),
    "sparse indices of floats": (set_at(["accessors", 8, "sparse", "indices", "componentType"], 5126),
                                 ["sparse.indices.componentType is 5126"]),
    "IBM of the wrong type": (set_at(["accessors", 5, "type"], "MAT3"), ["inverseBindMatrices must be MAT4 of FLOAT"]),
    "too few inverse bind matrices": (set_at(["accessors", 5, "count"], 1), ["1 inverse bind matrices for 2 joints"]),
    "key times of bytes": (set_at(["accessors", 6, "componentType"], 5121), ["key times", "SCALAR of FLOAT"]),
    # references and values
    "indices of a VEC3 accessor": (set_at(["meshes", 0, "primitives", 0, "indices"], 1),
                                   ["indices", "is VEC3 of FLOAT", "must be SCALAR"]),
    "accessor index beyond the file": (set_at(["meshes", 0, "primitives", 0, "attributes", "POSITION"], 99),
                                       ["attributes.POSITION is 99", "it must index accessors"]),
    "negative node index": (set_at(["nodes", 0, "children"], [-1]), ["nodes[0].children[0] is -1"]),
    "a joint listed twice": (set_at(["skins", 0, "joints"], [0, 0]), ["index 0 appears twice"]),
    "a node its own child": (set_at(["nodes", 1, "children"], [0]), ["cycle"]),
    "translation too large": (set_at(["nodes", 1, "translation"], [0, 1e999, 0]), ["Infinity is not a JSON number"]),
    "translation a huge integer": (set_at(["nodes", 1, "translation"], [0, 10**400, 0]), ["finite number"]),
    "rotation not unit": (set_at(["nodes", 1, "rotation"], [0, 0, 0, 2]), ["not a unit quaternion"]),
    "projective matrix": (set_at(["nodes", 1, "matrix"], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2]),
                          ["node 1 ('upper')", "last row is [0.0, 0.0, 0.0, 2.0]"]),
    "mode 9": (set_at(["meshes", 0, "primitives", 0, "mode"], 9), ["mode is 9", "from 0 to 6"]),
    "no primitives": (set_at(["meshes", 0, "primitives"], []), ["primitives is []", "non-empty"]),
    "empty attributes": (set_at(["meshes", 0, "primitives", 0, "attributes"], {}), ["at least its POSITION"]),
    "attributes disagree in count": (set_at(["accessors", 3, "count"], 6), ["JOINTS_0", "6 elements but POSITION has 12"]),
    "sampler beyond the animation": (set_at(["animations", 0, "channels", 0, "sampler"], 7), ["has 3 samplers"]),
    "unknown interpolation": (set_at(["animations", 0, "samplers", 0, "interpolation"], "BEZIER"),
                              ["interpolation is 'BEZIER'"]),
    "a future version": (set_at(["asset", "version"], "3.0"), ["asset.version is '3.0'", "2.0"]),
    "no asset": (lambda d: d.pop("asset"), ["no 'asset'"]),
    "compressed": (set_at(["extensionsRequired"], ["KHR_draco_mesh_compression"]), ["KHR_draco_mesh_compression"]),
    "nodes not an array": (set_at(["nodes"], {"a": 1}), ["nodes is {'a': 1}", "JSON array"]),
}


@pytest.mark.parametrize("case", GLTF_CASES)
def test_hostile_gltf_json(tmp_path, case):
    edit, fragments = GLTF_CASES[case]
    refused(edited(tmp_path, edit), *fragments)


def _with_bytes(offset_of, value):
    """The small file's binary with the float32 at ``offset_of(document)`` replaced by ``value``."""
    document, binary = small_gltf()
    raw = bytearray(binary)
    struct.pack_into("<f", raw, offset_of(document), value)
    return document, bytes(raw)


def _accessor_start(document, index, element=0, component=0):
    accessor = document["accessors"][index]
    view = document["bufferViews"][accessor["bufferView"]]
    stride = view.get("byteStride", 4 * {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[accessor["type"]])
    return view["byteOffset"] + accessor.get("byteOffset", 0) + stride * element + 4 * component


@pytest.mark.parametrize("accessor, what", [(0, "POSITION"), (4, "WEIGHTS_0"), (5, "inverseBindMatrices"),
                                            (7, "output"), (6, "input")])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_binary_values_are_refused_where_they_are(tmp_path, accessor, what, value):
    component = 0 if what == "input" else 1
    document, binary = _with_bytes(lambda d: _accessor_start(d, accessor, element=1, component=component), value)
    message = refused(write_glb(tmp_path / "strip.glb", document, binary), what, "non-finite", "element 1")
    assert ("nan" if math.isnan(value) else "inf") in message


def test_sparse_indices_must_increase(tmp_path):
    document, binary = small_gltf()
    document["accessors"][8]["sparse"]["count"] = 2
    rows = np.array([2, 1], np.uint8).tobytes()
    values = np.zeros((2, 3), np.float32).tobytes()
    binary = binary + b"\0" * (-len(binary) % 4)
    document["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": 2})
    document["bufferViews"].append({"buffer": 0, "byteOffset": len(binary) + 4, "byteLength": 24})
    binary += rows + b"\0\0" + values
    document["buffers"][0]["byteLength"] = len(binary)
    sparse = document["accessors"][8]["sparse"]
    sparse["indices"]["bufferView"], sparse["values"]["bufferView"] = len(document["bufferViews"]) - 2, len(document["bufferViews"]) - 1
    refused(write_glb(tmp_path / "strip.glb", document, binary), "sparse index 1 after 2", "increase strictly")


def test_a_zero_rotation_key_is_refused(tmp_path):
    document, binary = _with_bytes(lambda d: _accessor_start(d, 7, element=1, component=3), 0.0)
    raw = bytearray(binary)
    struct.pack_into("<f", raw, _accessor_start(document, 7, element=1, component=2), 0.0)
    refused(write_glb(tmp_path / "strip.glb", document, bytes(raw)), "rotation [0.0, 0.0, 0.0, 0.0] at key 1")


def test_a_vertex_index_beyond_the_vertices(tmp_path):
    document, binary = small_gltf()
    raw = bytearray(binary)
    struct.pack_into("<H", raw, document["bufferViews"][document["accessors"][2]["bufferView"]]["byteOffset"], 500)
    refused(write_glb(tmp_path / "strip.glb", document, bytes(raw)), "vertex index 500 but 12 vertices")


def test_a_joint_index_beyond_the_skin(tmp_path):
    document, binary = small_gltf()
    raw = bytearray(binary)
    raw[document["bufferViews"][document["accessors"][3]["bufferView"]]["byteOffset"] + 4 * 5 + 1] = 9
    refused(write_glb(tmp_path / "strip.glb", document, bytes(raw)), "vertex 5 uses joint 9", "joint index out of range")


def test_triangle_list_not_a_multiple_of_three(tmp_path):
    refused(edited(tmp_path, set_at(["accessors", 2, "count"], 10)), "mesh 'strip' primitive 0", "10 indices")


GLB_CASES = {
    "empty": (lambda raw: b"", ["empty"]),
    "not glTF": (lambda raw: b"PK\x03\x04" + raw[4:], ["starts with b'PK", "not a binary glTF"]),
    "container version 1": (lambda raw: raw[:4] + struct.pack("<I", 1) + raw[8:], ["container version 1"]),
    "header longer than the file": (lambda raw: raw[: len(raw) // 2], ["header declares", "truncated"]),
    "chunk beyond the file": (lambda raw: raw[:12] + struct.pack("<I", 10**9) + raw[16:], ["chunk 0", "declares"]),
    "JSON chunk not text": (lambda raw: raw[:20] + b"\xf5" + raw[21:], ["JSON chunk is not UTF-8", "0xf5"]),
    "JSON chunk not JSON": (lambda raw: raw[:20] + b"[" + raw[21:], ["not valid JSON", "line 1"]),
    "BIN first": (lambda raw: raw[:16] + struct.pack("<I", 0x004E4942) + raw[20:], ["does not start with a JSON chunk"]),
}


@pytest.mark.parametrize("case", GLB_CASES)
def test_broken_glb_containers(tmp_path, case):
    damage, fragments = GLB_CASES[case]
    path = tmp_path / "strip.glb"
    path.write_bytes(damage(glb_bytes(*small_gltf())))
    refused(path, *fragments)


def test_deeply_nested_json(tmp_path):
    path = tmp_path / "deep.gltf"
    path.write_text("[" * 100_000 + "]" * 100_000)
    refused(path, "too deeply")


def test_non_finite_json_numbers(tmp_path):
    path = tmp_path / "nan.gltf"
    path.write_text('{"asset": {"version": "2.0"}, "nodes": [{"translation": [NaN, 0, 0]}]}')
    refused(path, "NaN is not a JSON number")
    path.write_text('{"asset": {"version": "2.0"}, "nodes": [{"scale": [1, 1e999, 1]}]}')  # parses as inf
    refused(path, "nodes[0].scale[1] is inf", "finite number")


def test_special_files_are_refused_before_reading(tmp_path):
    refused(tmp_path, "is a folder")                        # the glTF itself a folder
    refused(Path("/dev/zero"), "is a device")               # read until memory ran out, once
    fifo = tmp_path / "pipe.glb"
    os.mkfifo(fifo)
    refused(fifo, "FIFO")                                    # and opening it does not wait for a writer
    os.mkfifo(tmp_path / "pipe.bin")
    refused(edited(tmp_path, set_at(["buffers", 0, "uri"], "pipe.bin")), "FIFO")
    os.symlink("/dev/zero", tmp_path / "zero.bin")
    refused(edited(tmp_path, set_at(["buffers", 0, "uri"], "zero.bin")), "outside the glTF's folder")
    refused(edited(tmp_path, set_at(["buffers", 0, "uri"], "/dev/zero"), name="zero.gltf"), "outside")


@pytest.mark.parametrize("kind, width", [("SCALAR", 1), ("VEC3", 3), ("MAT4", 16)])
def test_accessors_without_a_buffer_view_are_bounded_at_the_documented_limit(kind, width):
    document, _ = small_gltf()
    largest = MAX_IMPLICIT_VALUES // width
    document["accessors"].append({"componentType": 5126, "count": largest, "type": kind})
    check_document(document, "limit.gltf")                             # at the limit: allowed
    document["accessors"][-1]["count"] = largest + 1
    with pytest.raises(GltfError, match=rf"limit.gltf: accessors\[10\].count is {largest + 1}: .*{MAX_IMPLICIT_VALUES}"):
        check_document(document, "limit.gltf")


# -- USD -----------------------------------------------------------------------------------------

def small_usdskel(path, edit=None):
    """A two-joint UsdSkel strip (the glTF one); ``edit(stage, skeleton, mesh_api, animation)``
    damages it before saving."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    UsdSkel.Root.Define(stage, "/Root")
    skeleton = UsdSkel.Skeleton.Define(stage, "/Root/Skel")
    skeleton.CreateJointsAttr(["root", "root/upper"])
    rows = lambda ms: Vt.Matrix4dArray([Gf.Matrix4d(np.asarray(m, float).T.tolist()) for m in ms])
    skeleton.CreateBindTransformsAttr(rows(BIND))
    skeleton.CreateRestTransformsAttr(rows([BIND[0], np.linalg.inv(BIND[0]) @ BIND[1]]))
    animation = UsdSkel.Animation.Define(stage, "/Root/Skel/Anim")
    animation.CreateJointsAttr(["root", "root/upper"])
    for frame in (1, 2, 3):
        animation.CreateTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (0, 0.6, 0)]), frame)
        animation.CreateRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1, 0, 0, 0)] * 2), frame)
        animation.CreateScalesAttr().Set(Vt.Vec3hArray([(1, 1, 1)] * 2), frame)
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Strip")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(POINTS))
    mesh.CreateFaceVertexCountsAttr([3] * len(TRIANGLES))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(TRIANGLES.astype(np.int32).ravel()))
    api = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    api.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    api.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray.FromNumpy(JOINTS[:, :2].astype(np.int32).ravel()))
    api.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(WEIGHTS[:, :2].ravel()))
    if edit:
        edit(stage, skeleton, api, animation, mesh, rows)
    stage.Save()
    return path


def usd_read_everything(path):
    loaded = load_usd_skel(path)
    mesh, binding, _ = loaded.mesh_and_binding("")
    skel = loaded.skeleton_path("")
    loaded.skeleton(skel)
    return mesh, binding, [loaded.pose(skel, t / 24.0) for t in (1, 2, 3)]


def test_the_small_usdskel_reads_back(tmp_path):
    mesh, binding, poses = usd_read_everything(small_usdskel(tmp_path / "strip.usda"))
    assert np.allclose(mesh.points, POINTS, atol=1e-7)
    assert np.allclose(binding.weights, WEIGHTS[:, :2], atol=1e-7)
    assert np.allclose(binding.inverse_bind, INVERSE_BIND, atol=1e-6)
    assert np.allclose(poses[1].matrices, BIND, atol=1e-6)


def test_a_skeleton_without_rest_transforms_rests_at_its_bind_pose(tmp_path):
    def edit(stage, skeleton, api, animation, mesh, rows):
        skeleton.GetPrim().RemoveProperty("restTransforms")
    path = small_usdskel(tmp_path / "strip.usda", edit)
    with pytest.warns(UserWarning, match="strip.usda: usd-core: size of 'restTransforms'"):  # usd-core's own word, passed on
        skeleton = load_usd_skel(path).skeleton("/Root/Skel")
    assert np.allclose(skeleton.rest_local, [BIND[0], np.linalg.inv(BIND[0]) @ BIND[1]])


def _weights(values):
    from pxr import Vt

    def edit(stage, skeleton, api, animation, mesh, rows):
        weights = WEIGHTS[:, :2].copy()
        weights[3] = values
        api.GetJointWeightsPrimvar().Set(Vt.FloatArray.FromNumpy(weights.ravel()))
    return edit


def _bind(matrices):
    return lambda stage, skeleton, api, animation, mesh, rows: skeleton.GetBindTransformsAttr().Set(rows(matrices))


def _nan_matrix():
    m = np.eye(4)
    m[1, 3] = np.nan
    return m


def _nan_sample(stage, skeleton, api, animation, mesh, rows):
    from pxr import Vt

    animation.GetTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (0, float("nan"), 0)]), 2)


def _nan_point(stage, skeleton, api, animation, mesh, rows):
    from pxr import Vt

    points = POINTS.copy()
    points[4, 2] = np.inf
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points))


USD_CASES = {
    "NaN joint weight": (_weights([np.nan, 1.0]), ["vertex 3", "nan", "finite"]),
    "negative joint weight": (_weights([-1.0, 1.0]), ["negative skin weights at vertex 3"]),
    "NaN bind transform": (_bind([BIND[0], _nan_matrix()]), ["bindTransforms of joint 'root/upper'", "non-finite"]),
    "singular bind transform": (_bind([BIND[0], np.diag([1.0, 0.0, 1.0, 1.0])]), ["'root/upper'", "singular"]),
    "bind transform count": (_bind([BIND[0]]), ["1 bindTransforms for 2 joints"]),
    "NaN animation sample": (_nan_sample, ["time code 2", "non-finite"]),
    "non-finite point": (_nan_point, ["point 4 is", "inf"]),
    "two-corner face": (lambda stage, skeleton, api, animation, mesh, rows:
                        mesh.GetFaceVertexCountsAttr().Set([2] + [3] * (len(TRIANGLES) - 1) + [1]),
                        ["face 0 has 2 vertices"]),
}


@pytest.mark.parametrize("case", USD_CASES)
def test_hostile_usdskel(tmp_path, case):
    edit, fragments = USD_CASES[case]
    path = small_usdskel(tmp_path / "strip.usda", edit)
    with pytest.raises(UsdError) as caught, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*usd-core: size of", category=UserWarning)  # usd-core's, passed on
        usd_read_everything(path)
    message = str(caught.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_usd_special_files(tmp_path):
    for reader in (load_usd_skel, read_usd_mesh):
        with pytest.raises(UsdError, match="is a folder"):
            reader(tmp_path)
    os.mkfifo(tmp_path / "pipe.usda")
    with pytest.raises(UsdError, match="FIFO"):
        read_usd_mesh(tmp_path / "pipe.usda")


# -- OBJ and curve files -------------------------------------------------------------------------

OBJ_CASES = {
    "binary": (b"\x00\x01v 0 0 0\n" * 3, ["zero byte at offset 0", "not a text OBJ"]),
    "bad number": (b"v 0 0 0\nv 1 zero 0\n", ["bad.obj:2", "'zero' is not a number"]),
    "huge number": (b"v 0 0 0\nv 1 1e999 0\n", ["bad.obj:2", "non-finite", "1e999"]),
    "index zero": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", ["bad.obj:4", "face index 0"]),
    "index beyond": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n", ["face index 99 out of range (3 vertices so far)"]),
    "a line, not a face": (b"v 0 0 0\nv 1 0 0\nf 1 2\n", ["at least 3 corners, got 2", "'f 1 2'"]),
    "a point, not a face": (b"v 0 0 0\nf 1\n", ["at least 3 corners, got 1"]),
    "fractional index": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2.5\n", ["bad face corner '2.5'"]),
    "no vertices": (b"# nothing\n", ["no vertices"]),
}


_NAMES = [f"n{k}" for k in range(40)]                       # 3**39 leaves once expanded
CURVE_CASES = {
    "binary text": ("bad.txt", b"0 0 0\n\xf5\xff\n", ["byte 0xf5 at offset 6", "not a text curve file"]),
    "binary json": ("bad.json", b"\x00\x00", ["zero byte"]),
    "deep json": ("bad.json", b"[" * 100_000 + b"]" * 100_000, ["too deeply"]),
    "deep yaml": ("bad.yaml", b"[" * 5_000 + b"]" * 5_000, ["too deeply"]),
    "alias bomb": ("bad.yaml", ("points: [&n0 [1, 2, 3], " + ", ".join(
        f"&{name} [*{previous}, *{previous}, *{previous}]" for previous, name in zip(_NAMES, _NAMES[1:])) + "]\n").encode(),
        ["points[1] is [[1, 2, 3], [1, 2, 3], [1, 2, 3]]", "every control point"]),
    "nested points": ("bad.yaml", b"points: [[[1, 2, 3], [1, 2, 3], [1, 2, 3]]]\n",
                      ["points[0] is", "every control point is [x, y, z]"]),
    "huge integer": ("bad.json", b'{"points": [[1, 2, ' + b"9" * 400 + b"], [0, 0, 0]]}", ["too large"]),
    "boolean degree": ("bad.json", b'{"degree": true, "points": [[0,0,0],[1,1,1]]}', ["degree must be 1 or 3, got True"]),
    "float degree": ("bad.json", b'{"degree": 3.0, "points": [[0,0,0],[1,1,1]]}', ["got 3.0"]),
    "mixed keys": ("bad.yaml", b"1: 2\nx: 3\npoints: []\n", ["unknown keys 'x', 1"]),
    "text line": ("bad.txt", b"0 0 0\n1 one 1\n", ["bad.txt:2", "'1 one 1'"]),
    "text nan": ("bad.txt", b"0 0 0\n1 nan 1\n", ["bad.txt:2", "finite"]),
}


TEXT_CASES = {**{f"obj, {case}": (ObjError, "bad.obj", data, fragments) for case, (data, fragments) in OBJ_CASES.items()},
              **{f"curve, {case}": (CurveFileError, *entry) for case, entry in CURVE_CASES.items()}}


@pytest.mark.parametrize("case", TEXT_CASES)
def test_hostile_obj_and_curve_files(tmp_path, case):
    error, name, data, fragments = TEXT_CASES[case]
    path = tmp_path / name
    path.write_bytes(data)
    refused(path, *fragments, error=error)


@pytest.mark.parametrize("error, suffix", [(ObjError, ".obj"), (CurveFileError, ".txt")])
def test_obj_and_curve_special_files(tmp_path, error, suffix):
    os.mkfifo(tmp_path / f"pipe{suffix}")
    refused(tmp_path / f"pipe{suffix}", "FIFO", error=error)
    refused(tmp_path, "folder", error=error)
    refused(Path("/dev/zero"), "is a device", error=error)


def test_a_gltf_whose_image_buffer_is_missing_still_gives_its_mesh_and_clip(tmp_path):
    """The buffers accessors read are read with the file; one that only images use is not read
    at all (textures can be big, and none of the nodes' outputs need them)."""
    def with_textures(document):
        document["buffers"].append({"uri": "textures.bin", "byteLength": 1000})
        document["bufferViews"].append({"buffer": len(document["buffers"]) - 1, "byteLength": 1000})
        document["images"] = [{"bufferView": len(document["bufferViews"]) - 1, "mimeType": "image/png"}]

    loaded, results = read_everything(write_gltf(tmp_path, with_textures))  # no textures.bin beside it
    assert results and results[0].vertex_count > 0 and loaded.clip_names()
