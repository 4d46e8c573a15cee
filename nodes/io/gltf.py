"""glTF 2.0 reading (``.glb``, and ``.gltf`` with external or data-URI buffers) with pygltflib.

:func:`load_gltf` parses a file and returns a :class:`GltfFile`, which reads on demand (and
keeps) meshes, skin bindings and clips:

- Nodes are reordered parents first (:attr:`GltfFile.node_names` etc. use that order); a
  :class:`~nodes.values.Pose` of the file holds the world matrices of all its nodes.
- A mesh is all its triangle primitives merged (strips and fans are triangulated; points and
  lines are skipped with a warning), in its own coordinates: for a skinned mesh these are the
  bind-pose positions the inverse bind matrices apply to (the mesh node's transform is ignored,
  as the spec says).
- A skinned instance is a (node, mesh, skin) triple; one mesh under several skins gives one
  instance per skin.

Every problem with a file raises :class:`GltfError` (a ``ValueError``) naming the file.
"""
from __future__ import annotations

import base64
import os
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigraph.values import Mesh

from ..algo.keyframes import (PATHS, Clip, hierarchy_levels, local_matrices, make_channel_group, make_clip,
                              sample_clip, world_matrices)
from ..algo.transforms import matrix_to_trs, trs_to_matrix
from ..values import Binding, Pose, Skeleton


class GltfError(ValueError):
    """A glTF file that cannot be read as asked; the message names the file and the problem."""


_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZERS = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}

def load_gltf(path) -> "GltfFile":
    """The parsed file at ``path`` (nodes keep it in the engine's cache, per file content)."""
    _, resolved = file_key(path, GltfError, "glTF")
    return GltfFile(resolved)


def file_key(path, error, kind) -> tuple:
    """((path, mtime, size), Path) of a file to read; ``error`` (an exception type) if missing."""
    name = os.fspath(path)
    try:
        stat = os.stat(name)
    except OSError as problem:
        raise error(f"{name}: cannot open {kind} file: {problem.strerror or problem}") from None
    return (name, stat.st_mtime_ns, stat.st_size), Path(name)


@dataclass(frozen=True)
class SkinnedInstance:
    """A node that draws ``mesh`` deformed by ``skin`` (indices into the file's lists)."""

    node: int
    mesh: int
    skin: int


class GltfFile:
    """One parsed glTF file (see the module docstring). Use :func:`load_gltf` to get one."""

    def __init__(self, path: Path):
        import pygltflib

        self.path = Path(path)
        try:
            self.document = pygltflib.GLTF2().load(str(path))
        except Exception as error:  # pygltflib raises anything from struct.error to JSONDecodeError
            raise GltfError(f"{path}: not a readable glTF file (truncated or corrupt?): {error}") from None
        if self.document is None:
            raise GltfError(f"{path}: not a readable glTF file (unknown suffix or empty)")
        self._buffers: dict[int, bytes] = {}
        self._meshes: dict = {}
        self._bindings: dict = {}
        self._clips: dict = {}
        self._read_nodes()
        self.instances = [
            SkinnedInstance(self.order_of[n], node.mesh, node.skin)
            for n, node in enumerate(self.document.nodes)
            if node.mesh is not None and node.skin is not None
        ]
        self.instances.sort(key=lambda s: s.node)

    # -- nodes ---------------------------------------------------------------------------------

    def _read_nodes(self):
        nodes = self.document.nodes or []
        count = len(nodes)
        parents = np.full(count, -1, dtype=np.int64)
        for n, node in enumerate(nodes):
            for child in node.children or []:
                if not 0 <= child < count:
                    raise GltfError(f"{self.path}: node {n} has child {child}, but the file has {count} nodes")
                if parents[child] >= 0:
                    raise GltfError(f"{self.path}: node {child} has two parents ({parents[child]} and {n})")
                parents[child] = n
        try:
            levels = hierarchy_levels(parents)
        except ValueError as error:
            raise GltfError(f"{self.path}: {error}") from None
        order = np.concatenate(levels) if levels else np.zeros(0, np.int64)  # new index -> old index
        self.order_of = np.empty(count, dtype=np.int64)                      # old index -> new index
        self.order_of[order] = np.arange(count)
        self.parents = np.where(parents[order] >= 0, self.order_of[np.maximum(parents[order], 0)], -1)
        self.levels = hierarchy_levels(self.parents)

        names, seen = [], {}
        for old in order:
            name = nodes[old].name or f"node{old}"
            if name in seen:
                name = f"{name}#{old}"
            seen[name] = old
            names.append(name)
        self.node_names = tuple(names)

        t = np.zeros((count, 3))
        r = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1))
        s = np.ones((count, 3))
        local = np.empty((count, 4, 4))
        for new, old in enumerate(order):
            node = nodes[old]
            if node.matrix is not None:
                matrix = np.asarray(node.matrix, dtype=np.float64)
                if matrix.shape != (16,):
                    raise GltfError(f"{self.path}: node {old} ({names[new]!r}) has a matrix of {matrix.size} numbers, not 16")
                local[new] = matrix.reshape(4, 4).T                      # glTF stores column-major
                t[new], r[new], s[new] = matrix_to_trs(local[new])
            else:
                if node.translation is not None:
                    t[new] = node.translation
                if node.rotation is not None:
                    r[new] = node.rotation
                if node.scale is not None:
                    s[new] = node.scale
                local[new] = trs_to_matrix(t[new], r[new], s[new])
        if not np.all(np.isfinite(local)):
            raise GltfError(f"{self.path}: a node transform holds a non-finite number")
        self.rest_translation, self.rest_rotation, self.rest_scale = t, r, s
        self.rest_local = local
        self.rest_world = world_matrices(local, self.parents, self.levels)

    def skeleton(self) -> Skeleton:
        """Every node of the file as a skeleton (parents first), at its rest transforms."""
        return Skeleton(self.node_names, self.parents, self.rest_local)

    # -- buffers and accessors -----------------------------------------------------------------

    def _buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buffers = self.document.buffers or []
        if not 0 <= index < len(buffers):
            raise GltfError(f"{self.path}: a bufferView refers to buffer {index}, but the file has {len(buffers)}")
        buffer = buffers[index]
        uri = buffer.uri
        if uri is None:
            data = self.document.binary_blob()
            if data is None:
                raise GltfError(f"{self.path}: buffer {index} has no uri and the file has no binary chunk")
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=False)
            except Exception as error:
                raise GltfError(f"{self.path}: buffer {index} has a bad data URI: {error}") from None
        else:
            external = self.path.parent / urllib.parse.unquote(uri)
            try:
                data = external.read_bytes()
            except OSError as error:
                raise GltfError(
                    f"{self.path}: buffer {index} is the external file {uri!r}, which cannot be read "
                    f"({error.strerror or error}); keep it beside the .gltf"
                ) from None
        byte_length = buffer.byteLength or 0
        if len(data) < byte_length:
            raise GltfError(f"{self.path}: buffer {index} holds {len(data)} bytes but declares {byte_length} (truncated?)")
        self._buffers[index] = data
        return data

    def _view_array(self, view_index, offset, count, dtype, width, what) -> np.ndarray:
        views = self.document.bufferViews or []
        if not 0 <= view_index < len(views):
            raise GltfError(f"{self.path}: {what} refers to bufferView {view_index}, but the file has {len(views)}")
        view = views[view_index]
        data = self._buffer(view.buffer)
        start = view.byteOffset or 0
        if start + view.byteLength > len(data):
            raise GltfError(
                f"{self.path}: bufferView {view_index} (bytes {start} to {start + view.byteLength}) "
                f"lies beyond its buffer {view.buffer} ({len(data)} bytes)"
            )
        itemsize = np.dtype(dtype).itemsize
        element = itemsize * width
        stride = view.byteStride or element
        needed = offset + stride * (count - 1) + element if count else 0
        if needed > view.byteLength:
            raise GltfError(
                f"{self.path}: {what} needs {needed} bytes of bufferView {view_index}, which has "
                f"{view.byteLength} (an accessor larger than its buffer)"
            )
        if count == 0:
            return np.zeros((0, width), dtype)
        return np.ndarray((count, width), dtype, buffer=data, offset=start + offset,
                          strides=(stride, itemsize)).copy()

    def accessor(self, index, what: str) -> np.ndarray:
        """Accessor ``index`` as a #count by width array (float64 for floats and normalized
        integers, int64 otherwise). ``what`` names its use in messages."""
        accessors = self.document.accessors or []
        if index is None or not 0 <= index < len(accessors):
            raise GltfError(f"{self.path}: {what} refers to accessor {index}, but the file has {len(accessors)} accessors")
        accessor = accessors[index]
        what = f"accessor {index} ({what})"
        dtype = _COMPONENTS.get(accessor.componentType)
        width = _WIDTHS.get(accessor.type)
        if dtype is None or width is None or accessor.count is None:
            raise GltfError(f"{self.path}: {what} has an unknown type {accessor.type!r}/{accessor.componentType!r}")
        if accessor.bufferView is None:
            array = np.zeros((accessor.count, width), dtype)
        else:
            array = self._view_array(accessor.bufferView, accessor.byteOffset or 0, accessor.count, dtype, width, what)
        sparse = accessor.sparse
        if sparse is not None and sparse.count:
            index_dtype = _COMPONENTS.get(sparse.indices.componentType)
            where = self._view_array(sparse.indices.bufferView, sparse.indices.byteOffset or 0, sparse.count,
                                     index_dtype, 1, f"{what} sparse indices")[:, 0].astype(np.int64)
            if where.size and (where.min() < 0 or where.max() >= accessor.count):
                raise GltfError(f"{self.path}: {what} has sparse indices beyond its {accessor.count} elements")
            array = array.copy()
            array[where] = self._view_array(sparse.values.bufferView, sparse.values.byteOffset or 0, sparse.count,
                                            dtype, width, f"{what} sparse values")
        if dtype is np.float32:
            result = array.astype(np.float64)
            if not np.all(np.isfinite(result)):
                raise GltfError(f"{self.path}: {what} holds non-finite numbers")
            return result
        if accessor.normalized:
            return np.maximum(array.astype(np.float64) / _NORMALIZERS[dtype], -1.0)
        return array.astype(np.int64)

    # -- meshes and skins ----------------------------------------------------------------------

    def mesh_names(self) -> list[str]:
        return [m.name or f"mesh{k}" for k, m in enumerate(self.document.meshes or [])]

    def find_mesh(self, name) -> int:
        """Index of a mesh given by name or index (str or int); ``None`` or "" is the first
        skinned mesh (or the first mesh when none is skinned)."""
        names = self.mesh_names()
        if not names:
            raise GltfError(f"{self.path}: the file has no meshes")
        if name is None or name == "":
            return self.instances[0].mesh if self.instances else 0
        if isinstance(name, int) or (isinstance(name, str) and name.isdigit() and name not in names):
            index = int(name)
            if not 0 <= index < len(names):
                raise GltfError(f"{self.path}: no mesh {index}; the file has {len(names)} meshes: {', '.join(names)}")
            return index
        if name not in names:
            raise GltfError(f"{self.path}: no mesh named {name!r}; the meshes are: {', '.join(names)}")
        return names.index(name)

    def mesh(self, index: int) -> Mesh:
        """Mesh ``index``, its primitives merged, in its own (bind-pose) coordinates."""
        if index not in self._meshes:
            self._meshes[index] = self._read_mesh(index)[0]
        return self._meshes[index]

    def _read_mesh(self, index):
        gltf_mesh = self.document.meshes[index]
        name = self.mesh_names()[index]
        points, faces, joints, weights = [], [], [], []
        offset = 0
        for p, primitive in enumerate(gltf_mesh.primitives):
            what = f"mesh {name!r} primitive {p}"
            mode = 4 if primitive.mode is None else primitive.mode
            if mode not in (4, 5, 6):
                warnings.warn(f"{self.path}: {what} draws points or lines (mode {mode}); skipped", stacklevel=3)
                continue
            attributes = primitive.attributes
            if attributes.POSITION is None:
                raise GltfError(f"{self.path}: {what} has no POSITION attribute")
            position = self.accessor(attributes.POSITION, f"{what} POSITION")
            count = len(position)
            if primitive.indices is not None:
                corners = self.accessor(primitive.indices, f"{what} indices")[:, 0]
            else:
                corners = np.arange(count, dtype=np.int64)
            if corners.size and (corners.min() < 0 or corners.max() >= count):
                raise GltfError(f"{self.path}: {what} has vertex index {int(corners.max())} but {count} vertices")
            points.append(position)
            faces.append(_triangles(corners, mode) + offset)
            joints.append([self._influence(attributes, f"JOINTS_{k}", what) for k in (0, 1)])
            weights.append([self._influence(attributes, f"WEIGHTS_{k}", what) for k in (0, 1)])
            offset += count
        if not points:
            raise GltfError(f"{self.path}: mesh {name!r} has no triangle primitives")
        mesh = Mesh(np.concatenate(points), np.concatenate(faces), name=name)
        return mesh, joints, weights

    def _influence(self, attributes, key, what):
        index = getattr(attributes, key, None)
        return None if index is None else self.accessor(index, f"{what} {key}")

    def instances_of(self, mesh_index: int) -> list[SkinnedInstance]:
        return [s for s in self.instances if s.mesh == mesh_index]

    def binding(self, mesh_index: int, skin: int = 0) -> Binding:
        """The binding of mesh ``mesh_index`` under its ``skin``-th skinned instance (in node
        order; a mesh used by several skins has several)."""
        key = (mesh_index, skin)
        if key not in self._bindings:
            self._bindings[key] = self._read_binding(mesh_index, skin)
        return self._bindings[key]

    def _read_binding(self, mesh_index, skin):
        name = self.mesh_names()[mesh_index]
        instances = self.instances_of(mesh_index)
        if not instances:
            raise GltfError(f"{self.path}: mesh {name!r} is not skinned (no node uses it with a skin)")
        if not 0 <= skin < len(instances):
            raise GltfError(f"{self.path}: mesh {name!r} has {len(instances)} skinned instances; skin {skin} does not exist")
        instance = instances[skin]
        skins = self.document.skins or []
        if not 0 <= instance.skin < len(skins):
            raise GltfError(f"{self.path}: a node uses skin {instance.skin}, but the file has {len(skins)} skins")
        gltf_skin = skins[instance.skin]
        joints_old = np.asarray(gltf_skin.joints or [], dtype=np.int64)
        if joints_old.size == 0 or joints_old.min() < 0 or joints_old.max() >= len(self.order_of):
            raise GltfError(f"{self.path}: skin {instance.skin} lists joints {joints_old.tolist()[:8]} outside the {len(self.order_of)} nodes")
        joint_nodes = self.order_of[joints_old]
        if gltf_skin.inverseBindMatrices is not None:
            data = self.accessor(gltf_skin.inverseBindMatrices, f"skin {instance.skin} inverseBindMatrices")
            if data.shape != (len(joints_old), 16):
                raise GltfError(f"{self.path}: skin {instance.skin} has {len(data)} inverse bind matrices for {len(joints_old)} joints")
            inverse_bind = data.reshape(-1, 4, 4).transpose(0, 2, 1)
        else:
            inverse_bind = np.tile(np.eye(4), (len(joints_old), 1, 1))

        _, joints, weights = self._read_mesh(mesh_index)
        indices, values = [], []
        for p, (jp, wp) in enumerate(zip(joints, weights)):
            if jp[0] is None or wp[0] is None:
                raise GltfError(f"{self.path}: mesh {name!r} primitive {p} has no JOINTS_0/WEIGHTS_0 but is skinned")
            pair_j = [a for a in jp if a is not None]
            pair_w = [a for a in wp if a is not None]
            if len(pair_j) != len(pair_w):
                raise GltfError(f"{self.path}: mesh {name!r} primitive {p} has {len(pair_j)} JOINTS sets but {len(pair_w)} WEIGHTS sets")
            indices.append(np.concatenate(pair_j, axis=1))
            values.append(np.concatenate(pair_w, axis=1))
        width = max(a.shape[1] for a in indices)
        indices = np.concatenate([np.pad(a, ((0, 0), (0, width - a.shape[1]))) for a in indices])
        values = np.concatenate([np.pad(a, ((0, 0), (0, width - a.shape[1]))) for a in values])
        bad = (values != 0.0) & ((indices < 0) | (indices >= len(joints_old)))
        if bad.any():
            vertex = int(np.flatnonzero(bad.any(axis=1))[0])
            raise GltfError(
                f"{self.path}: mesh {name!r} vertex {vertex} uses joint {int(indices[bad][0])}, but skin "
                f"{instance.skin} has {len(joints_old)} joints (joint index out of range)"
            )
        indices = np.where(values != 0.0, indices, 0)
        values = normalize_weights(values, f"{self.path}: mesh {name!r}")
        joint_names = tuple(self.node_names[n] for n in joint_nodes)
        return Binding(joint_names, joint_nodes, inverse_bind, indices, values, name)

    # -- animations ----------------------------------------------------------------------------

    def clip_names(self) -> list[str]:
        return [a.name or f"clip{k}" for k, a in enumerate(self.document.animations or [])]

    def find_clip(self, clip) -> int:
        names = self.clip_names()
        if not names:
            raise GltfError(f"{self.path}: the file has no animations")
        if isinstance(clip, int) or (isinstance(clip, str) and clip.isdigit() and clip not in names):
            index = int(clip)
            if not 0 <= index < len(names):
                raise GltfError(f"{self.path}: no animation {index}; the clips are: {', '.join(names)}")
            return index
        if clip not in names:
            raise GltfError(f"{self.path}: no animation named {clip!r}; the clips are: {', '.join(names)}")
        return names.index(clip)

    def clip(self, index: int) -> Clip:
        """Animation ``index`` parsed into a :class:`~nodes.algo.keyframes.Clip` (kept)."""
        if index not in self._clips:
            self._clips[index] = self._read_clip(index)
        return self._clips[index]

    def _read_clip(self, index):
        animation = self.document.animations[index]
        name = self.clip_names()[index]
        grouped: dict = {}
        for c, channel in enumerate(animation.channels):
            target = channel.target
            if target is None or target.node is None or target.path not in PATHS:
                continue  # morph target weights and extension targets are not supported
            what = f"animation {name!r} channel {c}"
            if not 0 <= target.node < len(self.order_of):
                raise GltfError(f"{self.path}: {what} targets node {target.node}, but the file has {len(self.order_of)} nodes")
            if not 0 <= channel.sampler < len(animation.samplers):
                raise GltfError(f"{self.path}: {what} uses sampler {channel.sampler}, but the animation has {len(animation.samplers)}")
            sampler = animation.samplers[channel.sampler]
            interpolation = sampler.interpolation or "LINEAR"
            if interpolation not in ("STEP", "LINEAR", "CUBICSPLINE"):
                raise GltfError(f"{self.path}: {what} has unknown interpolation {interpolation!r}")
            times = self.accessor(sampler.input, f"{what} input")[:, 0]
            values = self.accessor(sampler.output, f"{what} output")
            width = 4 if target.path == "rotation" else 3
            if values.shape[1] != width:
                raise GltfError(f"{self.path}: {what} animates {target.path} with {values.shape[1]} numbers per key, not {width}")
            per_key = 3 if interpolation == "CUBICSPLINE" else 1
            if len(times) == 0 or len(values) != per_key * len(times):
                raise GltfError(f"{self.path}: {what} has {len(times)} key times but {len(values)} values")
            if np.any(np.diff(times) < 0):
                raise GltfError(f"{self.path}: {what} has key times that decrease")
            if per_key == 3:
                values = values.reshape(len(times), 3, width)
            key = (target.path, interpolation)
            entry = grouped.setdefault(key, ([], [], []))
            entry[0].append(int(self.order_of[target.node]))
            entry[1].append(times)
            entry[2].append(values)
        groups = [make_channel_group(path, interpolation, *entry) for (path, interpolation), entry in grouped.items()]
        return make_clip(name, groups)

    def pose(self, clip_index: int | None, time: float) -> Pose:
        """World matrices of every node at ``time`` seconds of a clip (clamped to its range);
        ``clip_index`` None gives the rest pose."""
        if clip_index is None:
            return Pose(self.node_names, self.rest_world)
        t, r, s, animated = sample_clip(self.clip(clip_index), time, self.rest_translation,
                                        self.rest_rotation, self.rest_scale)
        local = local_matrices(self.rest_local, t, r, s, animated)
        return Pose(self.node_names, world_matrices(local, self.parents, self.levels))


def _triangles(corners, mode) -> np.ndarray:
    if mode == 4:
        if len(corners) % 3:
            raise GltfError(f"a triangle list has {len(corners)} indices, not a multiple of 3")
        return corners.reshape(-1, 3)
    k = np.arange(max(len(corners) - 2, 0))
    if mode == 5:  # strip: every other triangle is flipped to keep the winding
        even = k % 2 == 0
        a = np.where(even, corners[k], corners[k + 1])
        b = np.where(even, corners[k + 1], corners[k])
        return np.stack([a, b, corners[k + 2]], axis=1)
    return np.stack([np.full(len(k), corners[0]), corners[k + 1], corners[k + 2]], axis=1)


def normalize_weights(weights, where: str, tolerance: float = 1e-5) -> np.ndarray:
    """#V by N weights scaled to sum to 1 per vertex; warns once (naming ``where``) when some
    vertex was off by more than ``tolerance``; raises on a vertex with no weight."""
    weights = np.asarray(weights, dtype=np.float64)
    if np.any(weights < 0.0):
        raise GltfError(f"{where}: negative skin weights at vertex {int(np.flatnonzero((weights < 0).any(axis=1))[0])}")
    sums = weights.sum(axis=1, keepdims=True)
    empty = sums[:, 0] <= 0.0
    if empty.any():
        raise GltfError(f"{where}: vertex {int(np.flatnonzero(empty)[0])} has no skin weight ({int(empty.sum())} such vertices)")
    off = np.abs(sums[:, 0] - 1.0) > tolerance
    if off.any():
        warnings.warn(
            f"{where}: skin weights of {int(off.sum())} vertices do not sum to 1 (worst "
            f"{float(sums[off][np.argmax(np.abs(sums[off] - 1.0))][0]):.6g}); normalized",
            stacklevel=3,
        )
    return weights / sums


# -- surface attributes, materials and morph targets (for export and round trips) --------------
# Kept apart from GltfFile: each reads what it needs through GltfFile.accessor, in the order in
# which GltfFile merges a mesh's primitives (triangle primitives only).

def _triangle_primitives(document: GltfFile, mesh_index: int) -> list:
    primitives = document.document.meshes[mesh_index].primitives
    return [p for p in primitives if (4 if p.mode is None else p.mode) in (4, 5, 6)]


def primitive_ranges(document: GltfFile, mesh_index: int) -> list[tuple[int, int, int | None]]:
    """(first vertex, end vertex, material index or None) of each triangle primitive of a mesh,
    as ranges of the merged mesh's vertices."""
    ranges, start = [], 0
    for primitive in _triangle_primitives(document, mesh_index):
        count = document.document.accessors[primitive.attributes.POSITION].count
        ranges.append((start, start + count, primitive.material))
        start += count
    return ranges


def surface_mesh(document: GltfFile, mesh_index: int) -> Mesh:
    """Mesh ``mesh_index`` (as :meth:`GltfFile.mesh`) with the source's facts attached:
    primvars ``st`` (TEXCOORD_0 with v flipped, origin at the bottom left) and ``normals``
    (NORMAL), each only when every triangle primitive has it, and metadata ``up_axis`` "Y" and
    ``meters_per_unit`` 1.0 (what glTF states), ``source`` and ``source_mesh``."""
    mesh = document.mesh(mesh_index)
    primitives = _triangle_primitives(document, mesh_index)
    name = document.mesh_names()[mesh_index]
    primvars = {}
    for key, attribute, width in (("st", "TEXCOORD_0", 2), ("normals", "NORMAL", 3)):
        indices = [getattr(p.attributes, attribute, None) for p in primitives]
        if not indices or any(index is None for index in indices):
            continue
        values = np.concatenate([document.accessor(index, f"mesh {name!r} primitive {p} {attribute}")
                                 for p, index in enumerate(indices)])
        if values.shape != (mesh.vertex_count, width):
            raise GltfError(f"{document.path}: mesh {name!r} {attribute} has shape {values.shape}, expected "
                            f"({mesh.vertex_count}, {width})")
        if key == "st":
            values = np.column_stack([values[:, 0], 1.0 - values[:, 1]])
        primvars[key] = values
    metadata = {"up_axis": "Y", "meters_per_unit": 1.0, "source": str(document.path), "source_mesh": int(mesh_index)}
    return Mesh(mesh.points, mesh.faces, primvars, mesh.name, metadata)


def morph_targets(document: GltfFile, mesh_index: int) -> np.ndarray:
    """#K by #V by 3 POSITION displacements of a mesh's morph targets (bind space), merged over
    its triangle primitives; #K = 0 when it has none."""
    primitives = _triangle_primitives(document, mesh_index)
    name = document.mesh_names()[mesh_index]
    counts = {len(p.targets or []) for p in primitives}
    if len(counts) > 1:
        raise GltfError(f"{document.path}: mesh {name!r} has primitives with different numbers of morph targets "
                        f"({sorted(counts)})")
    count = counts.pop() if counts else 0
    parts = []
    for p, primitive in enumerate(primitives):
        size = document.document.accessors[primitive.attributes.POSITION].count
        rows = []
        for k, target in enumerate(primitive.targets or []):
            index = target.get("POSITION") if isinstance(target, dict) else getattr(target, "POSITION", None)
            rows.append(np.zeros((size, 3)) if index is None else
                        document.accessor(index, f"mesh {name!r} primitive {p} target {k} POSITION"))
        parts.append(np.stack(rows) if rows else np.zeros((0, size, 3)))
    return np.concatenate(parts, axis=1) if parts else np.zeros((count, 0, 3))


def morph_weights(document: GltfFile, clip_index: int | None, mesh_index: int, time: float) -> np.ndarray:
    """#K morph target weights of mesh ``mesh_index`` at ``time`` seconds of a clip: the first
    ``weights`` channel of the clip that animates a node drawing the mesh (STEP, LINEAR or
    CUBICSPLINE, clamped to its keys), else the node's or the mesh's default weights, else 0."""
    from ..algo.keyframes import sample_group

    primitives = _triangle_primitives(document, mesh_index)
    count = len(primitives[0].targets or []) if primitives else 0
    if count == 0:
        return np.zeros(0)
    nodes = [n for n, node in enumerate(document.document.nodes or []) if node.mesh == mesh_index]
    if clip_index is not None:
        animation = document.document.animations[clip_index]
        for c, channel in enumerate(animation.channels):
            target = channel.target
            if target is None or target.path != "weights" or target.node not in nodes:
                continue
            what = f"animation {document.clip_names()[clip_index]!r} channel {c} (weights)"
            sampler = animation.samplers[channel.sampler]
            interpolation = sampler.interpolation or "LINEAR"
            times = document.accessor(sampler.input, f"{what} input")[:, 0]
            values = document.accessor(sampler.output, f"{what} output")[:, 0]
            per_key = 3 if interpolation == "CUBICSPLINE" else 1
            if len(times) == 0 or count == 0 or len(values) != per_key * count * len(times):
                raise GltfError(f"{document.path}: {what} has {len(values)} values for {len(times)} keys of "
                                f"{count} targets")
            shape = (len(times), 3, count) if per_key == 3 else (len(times), count)
            group = make_channel_group("weights", interpolation, [0], [times], [values.reshape(shape)])
            return sample_group(group, float(time))[0]
    for n in nodes:
        if getattr(document.document.nodes[n], "weights", None):
            return np.asarray(document.document.nodes[n].weights, dtype=np.float64)
    defaults = document.document.meshes[mesh_index].weights
    return np.asarray(defaults, dtype=np.float64) if defaults else np.zeros(count)



def image_bytes(document: GltfFile, image_index: int) -> tuple[bytes, str | None]:
    """(the encoded bytes, the MIME type or None) of image ``image_index``: from its bufferView,
    its data URI or the external file beside the glTF."""
    image = document.document.images[image_index]
    if image.bufferView is not None:
        view = document.document.bufferViews[image.bufferView]
        data = document._buffer(view.buffer)
        start = view.byteOffset or 0
        return bytes(data[start:start + view.byteLength]), image.mimeType
    uri = image.uri or ""
    if uri.startswith("data:"):
        header, _, payload = uri.partition(",")
        mime = header[5:].split(";", 1)[0] or image.mimeType
        return base64.b64decode(payload), mime
    external = document.path.parent / urllib.parse.unquote(uri)
    try:
        data = external.read_bytes()
    except OSError as error:
        raise GltfError(f"{document.path}: image {image_index} is the external file {uri!r}, which cannot be read "
                        f"({error.strerror or error}); keep it beside the .gltf") from None
    mime = image.mimeType or {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}.get(external.suffix.lower())
    return data, mime
