"""glTF 2.0 out: ``rigraph run RIG --out x.glb`` (or ``x.gltf``, one file with its buffer as a
data URI).

For every Mesh-valued rig output the file holds the bind mesh (POSITION; NORMAL; TEXCOORD_0
and the source's materials, textures and images where the source is a glTF file that has
them), the skeleton (the skin's joints and their ancestors, as nodes named after the rig's
joints) and skin (JOINTS_n/WEIGHTS_n, inverse bind matrices), the joints' animation sampled at
every frame of the run (LINEAR; a channel whose value never changes is written once, as the
node's transform) and ``K`` morph targets (``--bake-targets``; default 8, or one per frame
for a shorter run) with animated
weights that carry everything glTF's linear blend skinning does not do: see
:mod:`nodes.io.character` (what is read from the rig) and :mod:`nodes.algo.bake` (the fit).
Morph targets move the NORMALs too (each target's normal deltas are fitted to the normals of
the morphed bind mesh, :mod:`nodes.algo.normals`).

Times are the rig's (``frame / fps`` seconds), so ``gltf_animation`` reading the file back at
a frame samples exactly that frame. An output with no skin upstream (a procedural mesh without
a skeleton) is written as morph targets alone on an unskinned mesh. Curves are not written
(glTF has no curves).

Memory: the joint transforms and one float32 correction per vertex and frame are kept until
the run ends, when the fit is made and the file written (see :mod:`nodes.algo.bake`).
"""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from rigraph.formats import OutputWriter, atomic_path, remove_stale_temporaries

from ..algo.transforms import matrix_to_trs, trs_to_matrix
from .character import BakedMesh, BakeRecorder
from .gltf import image_bytes, load_gltf, primitive_ranges

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class _Builder:
    """A glTF document and its one binary buffer, built up accessor by accessor."""

    def __init__(self):
        self.blob = bytearray()
        self.document = {"asset": {"version": "2.0", "generator": "rigraph"}, "scene": 0, "scenes": [{"nodes": []}],
                         "nodes": [], "meshes": [], "accessors": [], "bufferViews": []}

    def add(self, kind: str, item: dict) -> int:
        self.document.setdefault(kind, []).append(item)
        return len(self.document[kind]) - 1

    def view(self, data: bytes, target: int | None = None) -> int:
        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.blob.extend(data)
        return self.add("bufferViews", view)

    def accessor(self, array, component: int = _FLOAT, target: int | None = None, bounds: bool = False) -> int:
        dtype = {_FLOAT: np.float32, _UBYTE: np.uint8, _USHORT: np.uint16, _UINT: np.uint32}[component]
        array = np.ascontiguousarray(array, dtype=dtype)
        rows = array.reshape(len(array), -1)
        accessor = {"bufferView": self.view(rows.tobytes(), target), "componentType": component,
                    "count": len(rows), "type": _TYPES[rows.shape[1]]}
        if bounds:
            accessor["min"] = [float(v) for v in rows.min(axis=0)]
            accessor["max"] = [float(v) for v in rows.max(axis=0)]
        return self.add("accessors", accessor)

    def glb(self) -> bytes:
        self.document["buffers"] = [{"byteLength": len(self.blob)}]
        text = json.dumps(self.document, separators=(",", ":")).encode("utf-8")
        text += b" " * (-len(text) % 4)
        blob = bytes(self.blob) + b"\0" * (-len(self.blob) % 4)
        chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(blob), b"BIN\0") + blob
        return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks

    def gltf(self) -> bytes:
        encoded = base64.b64encode(bytes(self.blob)).decode("ascii")
        self.document["buffers"] = [{"byteLength": len(self.blob),
                                     "uri": f"data:application/octet-stream;base64,{encoded}"}]
        return json.dumps(self.document, indent=1).encode("utf-8")


def influences(binding) -> tuple[np.ndarray, np.ndarray]:
    """#V by 4n joint indices and float32 weights for JOINTS_n/WEIGHTS_n: a joint named twice
    on a vertex merged, largest weight first, unused slots joint 0 with weight 0, and each row
    summing to 1 in float32."""
    indices = np.asarray(binding.indices, dtype=np.int64)
    weights = np.asarray(binding.weights, dtype=np.float64)
    order = np.argsort(indices, axis=1, kind="stable")
    indices = np.take_along_axis(indices, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)
    for n in range(1, indices.shape[1]):               # a repeated joint's weights gather in its last slot
        repeat = indices[:, n] == indices[:, n - 1]
        weights[repeat, n] += weights[repeat, n - 1]
        weights[repeat, n - 1] = 0.0
    order = np.argsort(-weights, axis=1, kind="stable")
    indices = np.take_along_axis(indices, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)
    width = -(-indices.shape[1] // 4) * 4
    indices = np.pad(indices, ((0, 0), (0, width - indices.shape[1])))
    weights = np.pad(weights, ((0, 0), (0, width - weights.shape[1])))
    indices = np.where(weights > 0.0, indices, 0)
    weights = (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)
    return indices, weights


def joint_trs(local, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Translations (#F by #H by 3), rotations (#F by #H by 4, each joint's kept in one
    hemisphere from frame to frame) and scales of #F by #H by 4 by 4 local joint transforms;
    ``ValueError`` naming the joint where one has a shear, which glTF's TRS cannot hold."""
    translation, rotation, scale = matrix_to_trs(local)
    rebuilt = trs_to_matrix(translation, rotation, scale)
    size = np.maximum(np.abs(local).max(axis=(-1, -2)), 1.0)
    error = np.abs(rebuilt - local).max(axis=(-1, -2)) / size
    if error.max() > 1e-5:
        frame, joint = np.unravel_index(int(np.argmax(error)), error.shape)
        raise ValueError(f"joint {names[joint]!r} has a sheared transform at the run's frame {frame + 1} (off by "
                         f"{error.max():.2g}): glTF animates translation, rotation and scale only")
    for f in range(1, len(rotation)):                  # frames, not vertices
        flip = np.sum(rotation[f] * rotation[f - 1], axis=-1) < 0.0
        rotation[f][flip] *= -1.0
    return translation, rotation, scale


class _Materials:
    """Copies materials (with their textures, samplers and images) of a source glTF file."""

    def __init__(self, builder: _Builder):
        self.builder = builder
        self.copied: dict = {}

    def material(self, document, index: int) -> int:
        key = (str(document.path), "material", index)
        if key not in self.copied:
            source = _plain(document.document.materials[index].to_dict())
            self.copied[key] = self.builder.add("materials", self._remap(document, source))
            self._extensions(document, source)
        return self.copied[key]

    def _remap(self, document, value):
        if isinstance(value, dict):
            result = {}
            for key, item in value.items():
                if key.endswith("Texture") and isinstance(item, dict) and "index" in item:
                    item = {**item, "index": self._texture(document, item["index"])}
                result[key] = self._remap(document, item)
            return result
        if isinstance(value, list):
            return [self._remap(document, item) for item in value]
        return value

    def _texture(self, document, index: int) -> int:
        key = (str(document.path), "texture", index)
        if key not in self.copied:
            texture = document.document.textures[index]
            copy = {}
            if texture.sampler is not None:
                copy["sampler"] = self._sampler(document, texture.sampler)
            if texture.source is not None:
                copy["source"] = self._image(document, texture.source)
            self.copied[key] = self.builder.add("textures", copy)
        return self.copied[key]

    def _sampler(self, document, index: int) -> int:
        key = (str(document.path), "sampler", index)
        if key not in self.copied:
            self.copied[key] = self.builder.add("samplers", _plain(document.document.samplers[index].to_dict()))
        return self.copied[key]

    def _image(self, document, index: int) -> int:
        key = (str(document.path), "image", index)
        if key not in self.copied:
            data, mime = image_bytes(document, index)
            image = {"bufferView": self.builder.view(data), "mimeType": mime or "image/png"}
            name = document.document.images[index].name
            if name:
                image["name"] = name
            self.copied[key] = self.builder.add("images", image)
        return self.copied[key]

    def _extensions(self, document, material):
        used = set(document.document.extensionsUsed or [])
        found = _extension_names(material) & used
        if found:
            names = self.builder.document.setdefault("extensionsUsed", [])
            names.extend(sorted(found - set(names)))
            required = found & set(document.document.extensionsRequired or [])
            if required:
                names = self.builder.document.setdefault("extensionsRequired", [])
                names.extend(sorted(required - set(names)))


def _plain(value):
    """A pygltflib ``to_dict()`` without its None and empty entries."""
    if isinstance(value, dict):
        items = {k: _plain(v) for k, v in value.items() if v is not None}
        return {k: v for k, v in items.items() if v != {} and v != []}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _extension_names(value) -> set:
    names = set()
    if isinstance(value, dict):
        names |= set(value.get("extensions", {}) or {})
        for item in value.values():
            names |= _extension_names(item)
    elif isinstance(value, list):
        for item in value:
            names |= _extension_names(item)
    return names


def _source_primitives(mesh) -> tuple[object, list] | None:
    """(the source glTF file, its primitive ranges) when ``mesh`` came from a glTF mesh with as
    many vertices; None otherwise."""
    source, index = mesh.metadata.get("source"), mesh.metadata.get("source_mesh")
    if not source or index is None or Path(source).suffix.lower() not in (".glb", ".gltf"):
        return None
    try:
        document = load_gltf(source)
        ranges = primitive_ranges(document, int(index))
    except (ValueError, IndexError, TypeError):
        return None
    if not ranges or ranges[-1][1] != mesh.vertex_count:
        return None
    return document, ranges


def _add_mesh(builder: _Builder, materials: _Materials, baked: BakedMesh) -> int:
    """The mesh of one baked output, its primitives split as the source's were (one material
    each), sharing one set of vertex attributes."""
    mesh, fit = baked.mesh, baked.fit
    lengths = np.linalg.norm(baked.normals, axis=1, keepdims=True)
    normals = np.where(lengths > 0.0, baked.normals / np.where(lengths > 0.0, lengths, 1.0), [0.0, 1.0, 0.0])
    attributes = {"POSITION": builder.accessor(mesh.points, target=_ARRAY_BUFFER, bounds=True),
                  "NORMAL": builder.accessor(normals, target=_ARRAY_BUFFER)}
    if "st" in mesh.primvars:
        st = np.asarray(mesh.primvars["st"], dtype=np.float64)
        attributes["TEXCOORD_0"] = builder.accessor(np.column_stack([st[:, 0], 1.0 - st[:, 1]]), target=_ARRAY_BUFFER)
    if baked.binding is not None:
        indices, weights = influences(baked.binding)
        component = _UBYTE if len(baked.binding.joint_names) <= 256 else _USHORT
        for n in range(indices.shape[1] // 4):
            attributes[f"JOINTS_{n}"] = builder.accessor(indices[:, 4 * n:4 * n + 4], component, _ARRAY_BUFFER)
            attributes[f"WEIGHTS_{n}"] = builder.accessor(weights[:, 4 * n:4 * n + 4], target=_ARRAY_BUFFER)
    targets = [{"POSITION": builder.accessor(fit.targets[k], target=_ARRAY_BUFFER, bounds=True),
                "NORMAL": builder.accessor(baked.normal_deltas[k], target=_ARRAY_BUFFER)}
               for k in range(len(fit.targets))]
    source = _source_primitives(mesh)
    ranges = source[1] if source else [(0, mesh.vertex_count, None)]
    component = _USHORT if mesh.vertex_count < 65535 else _UINT
    primitives = []
    for start, end, material in ranges:
        faces = mesh.faces[(mesh.faces[:, 0] >= start) & (mesh.faces[:, 0] < end)]
        if len(faces) == 0:
            continue
        primitive = {"attributes": attributes, "indices": builder.accessor(faces.ravel(), component,
                                                                           _ELEMENT_ARRAY_BUFFER),
                     "mode": 4, "targets": targets}
        if material is not None:
            primitive["material"] = materials.material(source[0], material)
        primitives.append(primitive)
    names = [f"bake_{k}" for k in range(len(targets))]
    return builder.add("meshes", {"name": baked.name, "primitives": primitives, "weights": [0.0] * len(targets),
                                  "extras": {"targetNames": names}})


def _channel(builder: _Builder, animation: dict, times: int, node: int, path: str, values) -> None:
    sampler = len(animation["samplers"])
    animation["samplers"].append({"input": times, "output": builder.accessor(values), "interpolation": "LINEAR"})
    animation["channels"].append({"sampler": sampler, "target": {"node": node, "path": path}})


def build_document(baked_meshes: list[BakedMesh], fps: float) -> _Builder:
    """A glTF document (with its buffer) holding every baked output and one animation."""
    builder = _Builder()
    materials = _Materials(builder)
    animation = {"name": "rig", "channels": [], "samplers": []}
    roots = builder.document["scenes"][0]["nodes"]
    times = None
    for baked in baked_meshes:
        if times is None:
            times = builder.accessor(baked.frames / float(fps), bounds=True)
        mesh_node = {"name": baked.name, "mesh": _add_mesh(builder, materials, baked)}
        if baked.binding is not None:
            joints = baked.joints
            translation, rotation, scale = joint_trs(baked.local, joints.names)
            first = len(builder.document["nodes"])
            for h, name in enumerate(joints.names):
                node = {"name": name}
                for key, values in (("translation", translation), ("rotation", rotation), ("scale", scale)):
                    node[key] = [float(v) for v in values[0, h].astype(np.float32)]
                children = [first + c for c in np.flatnonzero(joints.parents == h)]
                if children:
                    node["children"] = [int(c) for c in children]
                builder.add("nodes", node)
                for key, values in (("translation", translation), ("rotation", rotation), ("scale", scale)):
                    track = values[:, h].astype(np.float32)
                    if np.any(track != track[0]):
                        _channel(builder, animation, times, first + h, key, track)
            top = [first + int(r) for r in np.flatnonzero(joints.parents < 0)]
            roots.extend(top)
            skin = {"joints": [first + int(r) for r in joints.skin_rows],
                    "inverseBindMatrices": builder.accessor(
                        np.swapaxes(np.asarray(baked.binding.inverse_bind), -1, -2).reshape(-1, 16))}
            if len(top) == 1:
                skin["skeleton"] = top[0]
            mesh_node["skin"] = builder.add("skins", skin)
        node = builder.add("nodes", mesh_node)
        roots.append(node)
        _channel(builder, animation, times, node, "weights", baked.fit.weights.ravel())
    builder.add("animations", animation)
    return builder


class GltfWriter(OutputWriter):
    """Writes the run as one .glb or .gltf (see the module docstring). Frames are recorded as
    they come (:class:`~nodes.io.character.BakeRecorder`); ``commit`` fits the morph targets,
    writes a temporary and renames it into place."""

    #: The keyword options this writer takes (the CLI's ``--bake-targets``).
    options = ("bake_targets",)

    def __init__(self, path, frames, fps, rig=None, bake_targets: int | None = None):
        self.path = Path(path)
        self.fps = float(fps)
        self.recorder = BakeRecorder(rig, frames, bake_targets)
        remove_stale_temporaries(self.path.parent)

    def write(self, frame, outputs):
        self.recorder.record(frame, outputs)

    def commit(self):
        baked = self.recorder.finish()
        builder = build_document(baked, self.fps)
        data = builder.glb() if self.path.suffix.lower() == ".glb" else builder.gltf()
        with atomic_path(self.path) as temporary:
            temporary.write_bytes(data)

    def abort(self):
        self.recorder = None

