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

Every problem with a file raises :class:`GltfError` (a ``ValueError``) naming the file. Files are
not trusted: the .glb container and the JSON are checked (as written, against the glTF 2.0 schema
for every property this reader uses) before pygltflib sees them; a buffer ``uri`` is a ``data:``
URI or a relative path that must resolve inside the glTF's folder, to a regular file of at least
its ``byteLength`` bytes, of which no more are read; accessors are checked against their buffer
views (stride, alignment, size) and against what the spec allows where they are used, before
anything is allocated (an accessor without a bufferView is limited to
:data:`MAX_IMPLICIT_VALUES` numbers); non-finite numbers are refused wherever they are read.
"""
from __future__ import annotations

import base64
import difflib
import json
import math
import os
import re
import reprlib
import struct
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigraph.values import Mesh, frozen

from ..algo.keyframes import (PATHS, Clip, hierarchy_levels, make_channel_group, make_clip, posed_world_matrices,
                              sample_clip, world_matrices)
from ..algo.transforms import matrix_to_trs, trs_to_matrix
from ..values import Binding, Pose, Skeleton, joint_parents
from .files import check_regular, read_regular_file


class GltfError(ValueError):
    """A glTF file that cannot be read as asked; the message names the file and the problem."""


_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZERS = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}
_CODES = {np.dtype(dtype): code for code, dtype in _COMPONENTS.items()}
_URI_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")

@dataclass(frozen=True)
class _Use:
    """What the glTF spec allows an accessor to be where it is used: its ``type`` and, for each
    allowed componentType, whether it must be normalized (True), must not be (False), or is a
    float (None)."""

    role: str
    type: str
    components: tuple

    def check(self, gltf: "GltfFile", accessor, what: str) -> None:
        allowed = dict(self.components)
        component = accessor.componentType
        fits = accessor.type == self.type and component in allowed and (
            allowed[component] is None or bool(accessor.normalized) == allowed[component])
        if not fits:
            seen = f"{accessor.type} of {'normalized ' if accessor.normalized else ''}{_COMPONENT_NAMES[component]}"
            kinds = [f"{'normalized ' if flag else ''}{_COMPONENT_NAMES[c]}" for c, flag in self.components]
            raise GltfError(f"{gltf.path}: {what} is {seen}, but {self.role} must be {self.type} of "
                            f"{' or '.join(kinds)} (glTF 2.0 spec); re-export the file")


USE_POSITION = _Use("a POSITION attribute", "VEC3", ((5126, None),))
USE_POSITION_QUANTIZED = _Use("a POSITION attribute (KHR_mesh_quantization)", "VEC3",
                              ((5126, None), (5120, True), (5120, False), (5121, True), (5121, False),
                               (5122, True), (5122, False), (5123, True), (5123, False)))
USE_INDICES = _Use("a primitive's indices", "SCALAR", ((5121, False), (5123, False), (5125, False)))
USE_JOINTS = _Use("a JOINTS attribute", "VEC4", ((5121, False), (5123, False)))
USE_WEIGHTS = _Use("a WEIGHTS attribute", "VEC4", ((5126, None), (5121, True), (5123, True)))
USE_MATRICES = _Use("inverseBindMatrices", "MAT4", ((5126, None),))
USE_TIMES = _Use("an animation sampler's input (key times)", "SCALAR", ((5126, None),))
USE_VECTOR_KEYS = _Use("the output of a translation or scale channel", "VEC3", ((5126, None),))
USE_ROTATION_KEYS = _Use("the output of a rotation channel", "VEC4",
                         ((5126, None), (5120, True), (5121, True), (5122, True), (5123, True)))


def load_gltf(path) -> "GltfFile":
    """The parsed file at ``path`` (nodes keep it in the engine's cache, per file content)."""
    _, resolved = file_key(path, GltfError, "glTF")
    return GltfFile(resolved)


def file_key(path, error, kind) -> tuple:
    """((path, mtime, size), Path) of a file to read; ``error`` (an exception type) if missing
    or not a regular file (a folder, a device, a FIFO)."""
    name = os.fspath(path)
    try:
        stat = os.stat(name)
    except OSError as problem:
        raise error(f"{name}: cannot open {kind} file: {problem.strerror or problem}") from None
    except ValueError:  # an embedded NUL
        raise error(f"{name!r}: not a file name (it holds a NUL character)") from None
    check_regular(name, stat.st_mode, error, kind)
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
        text, blob = _read_container(self.path)
        try:
            self.document = pygltflib.GLTF2.from_json(text, infer_missing=True)
        except Exception as error:  # a property this reader does not use, of the wrong shape
            raise GltfError(f"{path}: not a readable glTF file: {type(error).__name__}: {error}") from None
        self.document.set_binary_blob(blob)
        self._buffers: dict[int, bytes] = {}
        self._meshes: dict = {}
        self._bindings: dict = {}
        self._clips: dict = {}
        self._bind_poses: dict = {}
        self._read_nodes()
        # Every buffer an accessor reads is read now, with the file: what the document gives
        # later (meshes, clips, lazily) then comes from the bytes of one moment, the one the
        # engine checks against the file's hash after the compute that parsed it. (Buffers of
        # images alone stay unread: textures can be big, and none of the nodes' outputs.)
        for index in self._accessor_buffers():
            self._buffer(index)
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
        self.order = np.arange(count)  # parents first, as renumbered here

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
                if not np.array_equal(local[new][3], [0.0, 0.0, 0.0, 1.0]):
                    raise GltfError(f"{self.path}: node {old} ({names[new]!r}) has a matrix whose last row is "
                                    f"{local[new][3].tolist()}, not [0, 0, 0, 1]: a node matrix is an affine "
                                    f"transform (translation, rotation and scale)")
                t[new], r[new], s[new] = matrix_to_trs(local[new])
            else:
                if node.translation is not None:
                    t[new] = node.translation
                if node.rotation is not None:
                    r[new] = node.rotation
                    if abs(np.linalg.norm(r[new]) - 1.0) > 1e-3:
                        raise GltfError(f"{self.path}: node {old} ({names[new]!r}) has the rotation "
                                        f"{list(node.rotation)}, not a unit quaternion (x, y, z, w)")
                if node.scale is not None:
                    s[new] = node.scale
                local[new] = trs_to_matrix(t[new], r[new], s[new])
        finite = np.isfinite(local).all(axis=(1, 2)) & np.isfinite(np.hstack([t, r, s])).all(axis=1)
        if not finite.all():
            new = int(np.flatnonzero(~finite)[0])
            raise GltfError(f"{self.path}: node {int(order[new])} ({names[new]!r}) has a transform that gives "
                            f"non-finite numbers (a singular matrix?): {local[new].T.ravel().tolist()}")
        self.rest_translation, self.rest_rotation, self.rest_scale = t, r, s
        self.rest_local = local
        self.rest_world = world_matrices(local, self.parents, self.levels)

    def skeleton(self) -> Skeleton:
        """Every node of the file as a skeleton (parents first), at its rest transforms."""
        return Skeleton(self.node_names, self.parents, self.rest_local)

    # -- buffers and accessors -----------------------------------------------------------------

    def _accessor_buffers(self) -> list[int]:
        """The buffers that accessors (and their sparse parts) read, by way of their views."""
        views = self.document.bufferViews or []
        used = set()
        for accessor in self.document.accessors or []:
            sparse = getattr(accessor, "sparse", None)
            for view in (accessor.bufferView, getattr(getattr(sparse, "indices", None), "bufferView", None),
                         getattr(getattr(sparse, "values", None), "bufferView", None)):
                if isinstance(view, int) and 0 <= view < len(views) and isinstance(views[view].buffer, int):
                    used.add(views[view].buffer)
        return sorted(used)

    def _buffer(self, index: int) -> bytes:
        """The bytes of buffer ``index``: at least its ``byteLength`` (only that many are read
        from an external file, and only from a regular file inside the glTF's folder)."""
        if index in self._buffers:
            return self._buffers[index]
        buffers = self.document.buffers or []
        if not 0 <= index < len(buffers):
            raise GltfError(f"{self.path}: a bufferView refers to buffer {index}, but the file has {len(buffers)}")
        buffer = buffers[index]
        uri = buffer.uri
        byte_length = buffer.byteLength
        if uri is None:
            data = self.document.binary_blob()
            if data is None:
                raise GltfError(f"{self.path}: buffer {index} has no uri and the file has no binary chunk")
            where = "the binary chunk"
        elif uri.startswith("data:"):
            header, comma, payload = uri.partition(",")
            if not comma or not header.endswith(";base64"):
                raise GltfError(f"{self.path}: buffer {index} has a data URI that is not base64 "
                                f"({_show(uri[:40])}); embed buffers as data:application/octet-stream;base64,...")
            if len(payload) * 3 // 4 < byte_length:
                raise GltfError(f"{self.path}: buffer {index}'s data URI holds about {len(payload) * 3 // 4} bytes but "
                                f"the buffer declares {byte_length} (truncated?)")
            try:
                data = base64.b64decode(payload, validate=False)
            except Exception as error:
                raise GltfError(f"{self.path}: buffer {index} has a bad data URI: {error}") from None
            where = "its data URI"
        else:
            try:
                data = read_regular_file(self._external(index, uri), GltfError, "buffer", byte_length)
            except GltfError as error:
                if str(error).startswith(f"{self.path}:"):
                    raise
                raise GltfError(f"{self.path}: buffer {index} (uri {_show(uri)}): {error}; keep the buffer's file "
                                f"beside the .gltf") from None
            where = f"the external file {uri!r}"
        if len(data) < byte_length:
            raise GltfError(f"{self.path}: buffer {index} declares {byte_length} bytes but {where} holds "
                            f"{len(data)} (truncated?)")
        self._buffers[index] = data
        return data

    def _external(self, index: int, uri: str) -> Path:
        """The file a buffer's relative ``uri`` names, refused unless it lies in the glTF's folder
        (or below it): a file must not make the reader open ``../../etc/passwd``."""
        relative = urllib.parse.unquote(uri)
        if _URI_SCHEME.match(relative) or relative.startswith("//") or "\0" in relative:
            raise GltfError(f"{self.path}: buffer {index} has uri {_show(uri)}, which is not a relative file path; "
                            f"a buffer is a file beside the .gltf or a data: URI")
        folder = self.path.parent.resolve()
        target = (folder / relative).resolve()
        if not target.is_relative_to(folder):
            raise GltfError(f"{self.path}: buffer {index} has uri {_show(uri)}, which resolves to {target}, outside the "
                            f"glTF's folder {folder}; keep buffers beside the .gltf (or in a folder below it)")
        return target

    def _view_array(self, view_index, offset, count, dtype, width, what) -> np.ndarray:
        views = self.document.bufferViews or []
        if not 0 <= view_index < len(views):
            raise GltfError(f"{self.path}: {what} refers to bufferView {view_index}, but the file has {len(views)}")
        view = views[view_index]
        data = self._buffer(view.buffer)
        declared = self.document.buffers[view.buffer].byteLength
        start = view.byteOffset or 0
        if start + view.byteLength > declared:
            raise GltfError(
                f"{self.path}: bufferView {view_index} (bytes {start} to {start + view.byteLength}) "
                f"lies beyond its buffer {view.buffer} ({declared} bytes)"
            )
        itemsize = np.dtype(dtype).itemsize
        element = itemsize * width
        stride = view.byteStride or element
        layout = f"{width} x {_COMPONENT_NAMES[_CODES[np.dtype(dtype)]]}"
        if stride < element:
            raise GltfError(f"{self.path}: bufferView {view_index} has byteStride {stride}, smaller than the "
                            f"{element}-byte elements ({layout}) of {what}; the stride must be at least {element}")
        if stride % itemsize or (start + offset) % itemsize:
            bad = "byteStride" if stride % itemsize else "byte offset"
            value = stride if stride % itemsize else start + offset
            raise GltfError(f"{self.path}: {what} starts at or steps by a {bad} of {value} in bufferView "
                            f"{view_index}, not a multiple of its {itemsize}-byte components ({layout}); glTF "
                            f"requires aligned data")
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

    def accessor(self, index, what: str, use: "_Use | None" = None) -> np.ndarray:
        """Accessor ``index`` as a #count by width array (float64 for floats and normalized
        integers, int64 otherwise). ``what`` names its use in messages; ``use`` (one of the
        ``USE_*`` constants), when given, is the type and component types the spec allows there."""
        accessors = self.document.accessors or []
        if index is None or not 0 <= index < len(accessors):
            raise GltfError(f"{self.path}: {what} refers to accessor {index}, but the file has {len(accessors)} accessors")
        accessor = accessors[index]
        what = f"accessor {index} ({what})"
        dtype = _COMPONENTS.get(accessor.componentType)
        width = _WIDTHS.get(accessor.type)
        if dtype is None or width is None or accessor.count is None:
            raise GltfError(f"{self.path}: {what} has an unknown type {accessor.type!r}/{accessor.componentType!r}")
        if use is not None:
            use.check(self, accessor, what)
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
                raise GltfError(f"{self.path}: {what} has sparse index {int(where.max())} beyond its "
                                f"{accessor.count} elements")
            if np.any(np.diff(where) <= 0):
                k = int(np.flatnonzero(np.diff(where) <= 0)[0])
                raise GltfError(f"{self.path}: {what} has sparse index {int(where[k + 1])} after {int(where[k])}; "
                                f"sparse indices must increase strictly")
            array = array.copy()
            array[where] = self._view_array(sparse.values.bufferView, sparse.values.byteOffset or 0, sparse.count,
                                            dtype, width, f"{what} sparse values")
        if dtype is np.float32:
            result = array.astype(np.float64)
            if not np.all(np.isfinite(result)):
                row = int(np.flatnonzero(~np.all(np.isfinite(result), axis=1))[0])
                raise GltfError(f"{self.path}: {what} holds non-finite numbers: element {row} is "
                                f"{result[row].tolist()}")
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
            quantized = "KHR_mesh_quantization" in (self.document.extensionsUsed or [])
            position = self.accessor(attributes.POSITION, f"{what} POSITION",
                                     USE_POSITION_QUANTIZED if quantized else USE_POSITION)
            count = len(position)
            if primitive.indices is not None:
                corners = self.accessor(primitive.indices, f"{what} indices", USE_INDICES)[:, 0]
            else:
                corners = np.arange(count, dtype=np.int64)
            if corners.size and (corners.min() < 0 or corners.max() >= count):
                raise GltfError(f"{self.path}: {what} has vertex index {int(corners.max())} but {count} vertices "
                                f"(indices run from 0 to {count - 1})")
            points.append(position)
            faces.append(_triangles(corners, mode, f"{self.path}: {what}") + offset)
            joints.append([self._influence(attributes, f"JOINTS_{k}", what, count, USE_JOINTS) for k in (0, 1)])
            weights.append([self._influence(attributes, f"WEIGHTS_{k}", what, count, USE_WEIGHTS) for k in (0, 1)])
            offset += count
        if not points:
            raise GltfError(f"{self.path}: mesh {name!r} has no triangle primitives")
        mesh = Mesh(np.concatenate(points), np.concatenate(faces), name=name)
        return mesh, joints, weights

    def _influence(self, attributes, key, what, count, use):
        index = getattr(attributes, key, None)
        if index is None:
            return None
        values = self.accessor(index, f"{what} {key}", use)
        if len(values) != count:
            raise GltfError(f"{self.path}: {what} {key} (accessor {index}) has {len(values)} elements but POSITION "
                            f"has {count}; every attribute of a primitive has one element per vertex")
        return values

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
        inverse_bind = self._inverse_bind(instance.skin, gltf_skin, len(joints_old))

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
        return Binding(joint_names, joint_nodes, inverse_bind, indices, values, name,
                       parents=joint_parents(joint_nodes, self.parents))

    def bind_matrices(self, first_skin: int | None = None) -> np.ndarray:
        """#N by 4 by 4 world matrices of every node (parents first) at the bind pose (kept).

        A joint's is the inverse of its inverse bind matrix, so skinning at this pose gives the
        mesh's POSITION values; a node that several skins list takes it from skin ``first_skin``
        when that skin lists it, else from the first skin (in file order) that does. Any other
        node keeps its rest transform relative to its parent (a node under a joint follows the
        joint; a node above every joint keeps its rest world matrix).
        """
        if first_skin not in self._bind_poses:
            self._bind_poses[first_skin] = self._read_bind_matrices(first_skin)
        return self._bind_poses[first_skin]

    def _inverse_bind(self, index, gltf_skin, count) -> np.ndarray:
        """#J by 4 by 4 inverse bind matrices of skin ``index`` for its ``count`` joints
        (identities when the skin gives none, as the spec says)."""
        if gltf_skin.inverseBindMatrices is None:
            return np.tile(np.eye(4), (count, 1, 1))
        data = self.accessor(gltf_skin.inverseBindMatrices, f"skin {index} inverseBindMatrices", USE_MATRICES)
        if len(data) < count:
            raise GltfError(f"{self.path}: skin {index} has {len(data)} inverse bind matrices for "
                            f"{count} joints; it needs one per joint")
        return data[:count].reshape(-1, 4, 4).transpose(0, 2, 1)

    def _read_bind_matrices(self, first_skin):
        skins = list(enumerate(self.document.skins or []))
        if first_skin is not None:
            skins.sort(key=lambda item: item[0] != first_skin)
        world = np.array(self.rest_world)
        fixed = np.zeros(len(world), dtype=bool)
        for index, skin in reversed(skins):  # the preferred skin last, so its matrices win
            joints = np.asarray(skin.joints or [], dtype=np.int64)
            if joints.size == 0:
                continue
            if joints.min() < 0 or joints.max() >= len(self.order_of):
                raise GltfError(f"{self.path}: skin {index} lists joints outside the {len(self.order_of)} nodes")
            inverse_bind = self._inverse_bind(index, skin, len(joints))
            singular = ~(np.abs(np.linalg.det(inverse_bind)) > 0.0)
            if not singular.any():
                bind = np.linalg.inv(inverse_bind)
                singular = ~np.all(np.isfinite(bind), axis=(1, 2))
            if singular.any():
                joint = int(joints[np.flatnonzero(singular)[0]])
                raise GltfError(f"{self.path}: skin {index} has a singular inverse bind matrix for joint {joint} "
                                f"({self.node_names[self.order_of[joint]]!r}); its bind pose is undefined")
            world[self.order_of[joints]] = bind
            fixed[self.order_of[joints]] = True
        for nodes in self.levels[1:]:
            free = nodes[~fixed[nodes]]
            world[free] = world[self.parents[free]] @ self.rest_local[free]
        world.flags.writeable = False
        return world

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
            close = difflib.get_close_matches(str(clip), names, n=3, cutoff=0.5)
            hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
            raise GltfError(f"{self.path}: no animation named {clip!r}{hint}; the clips are: {', '.join(names)}")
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
            times = self.accessor(sampler.input, f"{what} input", USE_TIMES)[:, 0]
            values = self.accessor(sampler.output, f"{what} output",
                                   USE_ROTATION_KEYS if target.path == "rotation" else USE_VECTOR_KEYS)
            width = 4 if target.path == "rotation" else 3
            if values.shape[1] != width:
                raise GltfError(f"{self.path}: {what} animates {target.path} with {values.shape[1]} numbers per key, not {width}")
            per_key = 3 if interpolation == "CUBICSPLINE" else 1
            if len(times) == 0 or len(values) != per_key * len(times):
                raise GltfError(f"{self.path}: {what} has {len(times)} key times but {len(values)} values")
            if np.any(np.diff(times) < 0):
                k = int(np.flatnonzero(np.diff(times) < 0)[0])
                raise GltfError(f"{self.path}: {what} has key times that decrease ({times[k]:g} then "
                                f"{times[k + 1]:g} at key {k + 1})")
            if target.path == "rotation":
                keys = values.reshape(len(times), per_key, width)[:, per_key // 2]
                zero = np.flatnonzero(np.linalg.norm(keys, axis=1) < 1e-12)
                if zero.size:
                    raise GltfError(f"{self.path}: {what} has the rotation {keys[zero[0]].tolist()} at key "
                                    f"{int(zero[0])}, not a unit quaternion")
            if per_key == 3:
                values = values.reshape(len(times), 3, width)
            key = (target.path, interpolation)
            entry = grouped.setdefault(key, ([], [], []))
            entry[0].append(int(self.order_of[target.node]))
            entry[1].append(times)
            entry[2].append(values)
        groups = [make_channel_group(path, interpolation, *entry) for (path, interpolation), entry in grouped.items()]
        return make_clip(name, groups)

    def pose(self, clip_index: int | None, time: float, with_bind: bool = False) -> Pose:
        """World matrices of every node at ``time`` seconds of a clip (clamped to its range);
        ``clip_index`` None gives the rest pose. ``with_bind``: carrying :meth:`bind_matrices`."""
        bind = self.bind_matrices() if with_bind else None
        if clip_index is None:
            return Pose(self.node_names, self.rest_world, bind)
        t, r, s, animated = sample_clip(self.clip(clip_index), time, self.rest_translation,
                                        self.rest_rotation, self.rest_scale)
        world = posed_world_matrices(self.rest_local, t, r, s, animated, self.parents, self.order)
        return Pose.made(self.node_names, frozen(world), bind)


def _triangles(corners, mode, where) -> np.ndarray:
    if mode == 4:
        if len(corners) % 3:
            raise GltfError(f"{where} is a triangle list of {len(corners)} indices, not a multiple of 3")
        return corners.reshape(-1, 3)
    k = np.arange(max(len(corners) - 2, 0))
    if mode == 5:  # strip: every other triangle is flipped to keep the winding
        even = k % 2 == 0
        a = np.where(even, corners[k], corners[k + 1])
        b = np.where(even, corners[k + 1], corners[k])
        return np.stack([a, b, corners[k + 2]], axis=1)
    return np.stack([np.full(len(k), corners[0]), corners[k + 1], corners[k + 2]], axis=1)


def normalize_weights(weights, where: str, tolerance: float = 1e-5, error=GltfError) -> np.ndarray:
    """#V by N weights scaled to sum to 1 per vertex; warns once (naming ``where``) when some
    vertex was off by more than ``tolerance``; raises ``error`` on a vertex with no weight, a
    negative or a non-finite one."""
    weights = np.asarray(weights, dtype=np.float64)
    finite = np.isfinite(weights).all(axis=1)
    if not finite.all():
        vertex = int(np.flatnonzero(~finite)[0])
        raise error(f"{where}: vertex {vertex} has the skin weights {weights[vertex].tolist()}; weights must be "
                    f"finite numbers ({int((~finite).sum())} such vertices)")
    if np.any(weights < 0.0):
        vertex = int(np.flatnonzero((weights < 0).any(axis=1))[0])
        raise error(f"{where}: negative skin weights at vertex {vertex}: {weights[vertex].tolist()}")
    sums = weights.sum(axis=1, keepdims=True)
    empty = sums[:, 0] <= 0.0
    if empty.any():
        raise error(f"{where}: vertex {int(np.flatnonzero(empty)[0])} has no skin weight ({int(empty.sum())} such vertices)")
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

_USE_SURFACE = {"TEXCOORD_0": _Use("a TEXCOORD attribute", "VEC2", ((5126, None), (5121, True), (5123, True))),
                "NORMAL": _Use("a NORMAL attribute", "VEC3", ((5126, None),))}
_USE_TARGET_POSITION = _Use("a morph target's POSITION", "VEC3", ((5126, None),))
_USE_WEIGHT_KEYS = _Use("the output of a weights channel", "SCALAR",
                        ((5126, None), (5120, True), (5121, True), (5122, True), (5123, True)))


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
        values = np.concatenate([document.accessor(index, f"mesh {name!r} primitive {p} {attribute}",
                                                   _USE_SURFACE[attribute]) for p, index in enumerate(indices)])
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
                        document.accessor(index, f"mesh {name!r} primitive {p} target {k} POSITION",
                                          _USE_TARGET_POSITION))
        parts.append(np.stack(rows) if rows else np.zeros((0, size, 3)))
    return np.concatenate(parts, axis=1) if parts else np.zeros((count, 0, 3))


_NO_MORPH_WEIGHTS = frozen(np.zeros(0))


def morph_weights(document: GltfFile, clip_index: int | None, mesh_index: int, time: float) -> np.ndarray:
    """#K morph target weights of mesh ``mesh_index`` at ``time`` seconds of a clip: the first
    ``weights`` channel of the clip that animates a node drawing the mesh (STEP, LINEAR or
    CUBICSPLINE, clamped to its keys), else the node's or the mesh's default weights, else 0."""
    from ..algo.keyframes import sample_group

    primitives = _triangle_primitives(document, mesh_index)
    count = len(primitives[0].targets or []) if primitives else 0
    if count == 0:
        return _NO_MORPH_WEIGHTS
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
            times = document.accessor(sampler.input, f"{what} input", USE_TIMES)[:, 0]
            values = document.accessor(sampler.output, f"{what} output", _USE_WEIGHT_KEYS)[:, 0]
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
    try:  # only a regular file inside the glTF's folder, as for buffers
        external = document._external(image_index, uri)
        data = read_regular_file(external, GltfError, "image")
    except GltfError as error:
        raise GltfError(f"{document.path}: image {image_index} (uri {_show(uri)}) cannot be read: "
                        f"{str(error).removeprefix(f'{document.path}: ')}") from None
    mime = image.mimeType or {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}.get(external.suffix.lower())
    return data, mime


# ---------------------------------------------------------------------------------------------
# The file's container and JSON, checked before pygltflib sees them
# ---------------------------------------------------------------------------------------------

_GLB_MAGIC = b"glTF"
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942


def _read_container(path: Path) -> tuple[str, bytes | None]:
    """(the JSON text, the binary chunk or None) of a .glb or .gltf file, its JSON checked by
    :func:`check_document`."""
    raw = read_regular_file(path, GltfError, "glTF")
    if not raw:
        raise GltfError(f"{path}: the file is empty (not a glTF file)")
    blob = None
    if raw[:4] == _GLB_MAGIC or path.suffix.lower() in (".glb", ".bin"):
        if raw[:4] != _GLB_MAGIC:
            raise GltfError(f"{path}: not a binary glTF file: it starts with {raw[:4]!r}, not b'glTF' "
                            f"(a .gltf text file renamed .glb?)")
        if len(raw) < 20:
            raise GltfError(f"{path}: the binary glTF file has {len(raw)} bytes, too few for a header and a "
                            f"JSON chunk (truncated?)")
        version, length = struct.unpack_from("<II", raw, 4)
        if version != 2:
            raise GltfError(f"{path}: binary glTF container version {version}; this reader reads version 2 "
                            f"(glTF 2.0): convert the file with a current exporter")
        if length > len(raw):
            raise GltfError(f"{path}: the header declares {length} bytes but the file has {len(raw)} (truncated?)")
        chunks, offset = [], 12
        while offset + 8 <= length:
            size, kind = struct.unpack_from("<II", raw, offset)
            if offset + 8 + size > length:
                raise GltfError(f"{path}: chunk {len(chunks)} at byte {offset} declares {size} bytes, beyond "
                                f"the file's {length} (truncated or corrupt)")
            chunks.append((kind, offset + 8, size))
            offset += 8 + size
        if not chunks or chunks[0][0] != _CHUNK_JSON:
            raise GltfError(f"{path}: the binary glTF file does not start with a JSON chunk (corrupt)")
        _, start, size = chunks[0]
        text = raw[start:start + size]
        binary = [c for c in chunks[1:] if c[0] == _CHUNK_BIN]
        if binary:
            _, start, size = binary[0]
            blob = raw[start:start + size]
        where = "its JSON chunk"
    else:
        text = raw
        where = "the file"
    try:
        text = text.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise GltfError(f"{path}: {where} is not UTF-8 text (byte 0x{text[error.start]:02x} at offset "
                        f"{error.start}): not a glTF file, or a corrupt one") from None
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as error:
        raise GltfError(f"{path}: {where} is not valid JSON (line {error.lineno}, column {error.colno}: "
                        f"{error.msg})") from None
    except RecursionError:
        raise GltfError(f"{path}: {where} nests JSON too deeply to be a glTF file") from None
    except ValueError as error:  # NaN/Infinity, or an integer of thousands of digits
        raise GltfError(f"{path}: {where} is not valid JSON: {error}") from None
    if not isinstance(data, dict):
        raise GltfError(f"{path}: {where} holds a JSON {type(data).__name__}, not a glTF object")
    check_document(data, path)
    return text, blob


def _refuse_constant(name):
    raise ValueError(f"{name} is not a JSON number (glTF numbers are finite)")


#: Elements an accessor without a bufferView may have (its values are zeros, or come from its
#: sparse data): counts times components up to this many numbers (128 MiB as float64). Above it,
#: the file is refused instead of asking for memory its bytes do not justify.
MAX_IMPLICIT_VALUES = 1 << 24

_COMPONENT_NAMES = {5120: "BYTE", 5121: "UNSIGNED_BYTE", 5122: "SHORT", 5123: "UNSIGNED_SHORT",
                    5125: "UNSIGNED_INT", 5126: "FLOAT"}
_INDEX_COMPONENTS = (5121, 5123, 5125)


def _show(value) -> str:
    """A short rendering of a JSON value for messages (long lists and strings elided)."""
    return _REPR.repr(value)


_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlist, _REPR.maxdict, _REPR.maxlevel = 60, 60, 6, 4, 3


class _Document:
    """Checks the raw JSON of a glTF file against the constraints the glTF 2.0 schema puts on
    every property this reader uses: JSON types, ranges, enumerations, and that every index
    names an existing element. A wrong value is reported as written, with its place
    (``accessors[3].count``) and what it must be."""

    def __init__(self, data: dict, path):
        self.data, self.path = data, path

    def fail(self, where, value, rule):
        raise GltfError(f"{self.path}: {where} is {_show(value)}: {rule}")

    def array(self, name) -> list:
        value = self.data.get(name, [])
        if not isinstance(value, list):
            self.fail(name, value, "it must be a JSON array")
        return value

    def objects(self, name):
        for k, value in enumerate(self.array(name)):
            if not isinstance(value, dict):
                self.fail(f"{name}[{k}]", value, "it must be a JSON object")
            yield f"{name}[{k}]", value

    def integer(self, where, value, low=0, high=None, rule=None):
        if type(value) is not int or value < low or (high is not None and value > high):
            bound = f"an integer >= {low}" if high is None else f"an integer from {low} to {high}"
            self.fail(where, value, rule or f"it must be {bound}")
        return value

    def index(self, where, value, target):
        count = len(self.array(target))
        if type(value) is not int or not 0 <= value < count:
            self.fail(where, value, f"it must index {target} (the file has {count}: 0 to {count - 1})"
                      if count else f"it refers to {target}, but the file has none")
        return value

    def numbers(self, where, value, lengths):
        if not isinstance(value, list) or len(value) not in lengths:
            self.fail(where, value, f"it must be an array of {' or '.join(map(str, lengths))} numbers")
        for k, number in enumerate(value):
            if type(number) not in (int, float) or not _finite(number):
                self.fail(f"{where}[{k}]", number, "it must be a finite number")
        return value

    def field(self, where, obj, key, check, *args, required=False):
        if key not in obj or obj[key] is None and not required:
            if required:
                raise GltfError(f"{self.path}: {where} has no {key!r}, which glTF requires")
            return None
        return check(f"{where}.{key}", obj[key], *args)

    def string(self, where, value):
        if not isinstance(value, str):
            self.fail(where, value, "it must be a string")
        return value

    def boolean(self, where, value):
        if type(value) is not bool:
            self.fail(where, value, "it must be true or false")
        return value

    def choice(self, where, value, allowed):
        if type(value) not in (int, str) or value not in allowed:
            self.fail(where, value, f"it must be one of {', '.join(map(str, allowed))}")
        return value

    def obj(self, where, value):
        if not isinstance(value, dict):
            self.fail(where, value, "it must be a JSON object")
        return value

    def indices(self, where, value, target, least=0):
        if not isinstance(value, list) or len(value) < least:
            self.fail(where, value, f"it must be an array of{' at least ' + str(least) if least else ''} indices into {target}")
        for k, item in enumerate(value):
            self.index(f"{where}[{k}]", item, target)
        if len(set(value)) != len(value):
            seen = set()
            repeated = next(v for v in value if v in seen or seen.add(v))
            self.fail(where, value, f"{target} index {repeated} appears twice; each may appear once")
        return value

    def check(self):
        asset = self.field("the file", self.data, "asset", self.obj, required=True)
        version = self.field("asset", asset, "version", self.string, required=True)
        for key, text in (("version", version), ("minVersion", asset.get("minVersion"))):
            if text is not None and not _reads_version(text):
                self.fail(f"asset.{key}", text, "this reader reads glTF 2.0 files (version 2.x); convert the file "
                                                 "with a current exporter")
        for key in ("extensionsUsed", "extensionsRequired"):
            names = self.data.get(key) or []
            if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
                self.fail(key, names, "it must be an array of extension names")
        required = self.data.get("extensionsRequired") or []
        unsupported = sorted(set(required) & _UNSUPPORTED_EXTENSIONS)
        if unsupported:
            raise GltfError(f"{self.path}: the file requires {', '.join(unsupported)}, which this reader does not "
                            f"decode; export it without compression (for example with gltf-transform copy)")
        for where, buffer in self.objects("buffers"):
            self.field(where, buffer, "uri", self.string)
            self.field(where, buffer, "byteLength", self.integer, 1, required=True)
        for where, view in self.objects("bufferViews"):
            self.field(where, view, "buffer", self.index, "buffers", required=True)
            self.field(where, view, "byteOffset", self.integer)
            self.field(where, view, "byteLength", self.integer, 1, required=True)
            self.field(where, view, "byteStride", self.integer, 4, 252,
                       "a byteStride must be an integer from 4 to 252, a multiple of 4")
            if view.get("byteStride") is not None and view["byteStride"] % 4:
                self.fail(f"{where}.byteStride", view["byteStride"], "a byteStride must be a multiple of 4")
        for where, accessor in self.objects("accessors"):
            self.accessor(where, accessor)
        for where, mesh in self.objects("meshes"):
            self.field(where, mesh, "name", self.string)
            primitives = self.field(where, mesh, "primitives", self.obj_list, required=True)
            for k, primitive in enumerate(primitives):
                self.primitive(f"{where}.primitives[{k}]", primitive)
        for where, node in self.objects("nodes"):
            self.field(where, node, "name", self.string)
            self.field(where, node, "children", self.indices, "nodes")
            self.field(where, node, "mesh", self.index, "meshes")
            self.field(where, node, "skin", self.index, "skins")
            self.field(where, node, "matrix", self.numbers, (16,))
            for key, width in (("translation", 3), ("rotation", 4), ("scale", 3)):
                self.field(where, node, key, self.numbers, (width,))
        for where, skin in self.objects("skins"):
            self.field(where, skin, "name", self.string)
            self.field(where, skin, "joints", self.indices, "nodes", 1, required=True)
            self.field(where, skin, "inverseBindMatrices", self.index, "accessors")
            self.field(where, skin, "skeleton", self.index, "nodes")
        for where, animation in self.objects("animations"):
            self.field(where, animation, "name", self.string)
            samplers = self.field(where, animation, "samplers", self.obj_list, required=True)
            for k, sampler in enumerate(samplers):
                place = f"{where}.samplers[{k}]"
                self.field(place, sampler, "input", self.index, "accessors", required=True)
                self.field(place, sampler, "output", self.index, "accessors", required=True)
                self.field(place, sampler, "interpolation", self.choice, ("LINEAR", "STEP", "CUBICSPLINE"))
            for k, channel in enumerate(self.field(where, animation, "channels", self.obj_list, required=True)):
                place = f"{where}.channels[{k}]"
                sampler = self.field(place, channel, "sampler", self.integer, required=True)
                if sampler >= len(samplers):
                    self.fail(f"{place}.sampler", sampler, f"the animation has {len(samplers)} samplers")
                target = self.field(place, channel, "target", self.obj, required=True)
                self.field(f"{place}.target", target, "node", self.index, "nodes")
                self.field(f"{place}.target", target, "path", self.string, required=True)

    def obj_list(self, where, value):
        if not isinstance(value, list) or not value:
            self.fail(where, value, "it must be a non-empty array of JSON objects")
        for k, item in enumerate(value):
            self.obj(f"{where}[{k}]", item)
        return value

    def accessor(self, where, accessor):
        self.field(where, accessor, "bufferView", self.index, "bufferViews")
        self.field(where, accessor, "byteOffset", self.integer)
        component = self.field(where, accessor, "componentType", self.choice, tuple(_COMPONENTS), required=True)
        count = self.field(where, accessor, "count", self.integer, 1, required=True)
        kind = self.field(where, accessor, "type", self.choice, tuple(_WIDTHS), required=True)
        width = _WIDTHS[kind]
        if self.field(where, accessor, "normalized", self.boolean) and component in (5125, 5126):
            self.fail(f"{where}.normalized", True, f"only BYTE, UNSIGNED_BYTE, SHORT and UNSIGNED_SHORT accessors may "
                                                   f"be normalized, not {_COMPONENT_NAMES[component]}")
        for key in ("min", "max"):
            self.field(where, accessor, key, self.numbers, (width,))
        sparse = self.field(where, accessor, "sparse", self.obj)
        if sparse is not None:
            place = f"{where}.sparse"
            self.field(place, sparse, "count", self.integer, 1, count,
                       f"a sparse count must be an integer from 1 to the accessor's count ({count})", required=True)
            indices = self.field(place, sparse, "indices", self.obj, required=True)
            self.field(f"{place}.indices", indices, "bufferView", self.index, "bufferViews", required=True)
            self.field(f"{place}.indices", indices, "byteOffset", self.integer)
            self.field(f"{place}.indices", indices, "componentType", self.choice, _INDEX_COMPONENTS, required=True)
            values = self.field(place, sparse, "values", self.obj, required=True)
            self.field(f"{place}.values", values, "bufferView", self.index, "bufferViews", required=True)
            self.field(f"{place}.values", values, "byteOffset", self.integer)
        if accessor.get("bufferView") is None and count * width > MAX_IMPLICIT_VALUES:
            self.fail(f"{where}.count", count, f"an accessor without a bufferView is read as {count} x {width} zeros "
                                               f"(and its sparse values), more than the {MAX_IMPLICIT_VALUES} numbers "
                                               f"this reader allows for data the file does not hold")

    def primitive(self, where, primitive):
        attributes = self.field(where, primitive, "attributes", self.obj, required=True)
        if not attributes:
            self.fail(f"{where}.attributes", attributes, "a primitive's attributes name at least its POSITION accessor")
        for key, value in attributes.items():
            self.index(f"{where}.attributes.{key}", value, "accessors")
        self.field(where, primitive, "indices", self.index, "accessors")
        self.field(where, primitive, "mode", self.integer, 0, 6, "a mode must be an integer from 0 to 6")
        targets = self.field(where, primitive, "targets", self.obj_list)
        for k, target in enumerate(targets or []):
            for key, value in target.items():
                self.index(f"{where}.targets[{k}].{key}", value, "accessors")


_UNSUPPORTED_EXTENSIONS = {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression"}


def _reads_version(text: str) -> bool:
    major, _, minor = text.partition(".")
    return major == "2" and minor.isdigit()


def _finite(number) -> bool:
    try:
        return math.isfinite(number)
    except OverflowError:  # an integer too large for a float
        return False


def check_document(data: dict, path) -> None:
    """Raise :class:`GltfError` at the first property of the raw JSON ``data`` that breaks the
    glTF 2.0 schema (see :class:`_Document`)."""
    _Document(data, path).check()
