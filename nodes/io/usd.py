"""USD in and out with usd-core: UsdSkel characters in, time-sampled UsdGeomMeshes out.

Reading (:func:`load_usd_skel`): every skinned mesh under a ``SkelRoot`` bound to a
``Skeleton`` (``skel:skeleton``, ``primvars:skel:jointIndices``/``jointWeights``, optional
``skel:joints``, ``skel:geomBindTransform``, ``skel:skinningMethod``). Spaces, chosen so that the
glTF path and this one hand the ``skin`` node the same kind of data:

- the bind mesh is ``W · geomBindTransform · points`` (world space), where ``W`` is the
  Skeleton prim's local-to-world transform at the default time;
- inverse bind matrices are ``inverse(bindTransform_j) · inverse(W)`` (``skel:bindTransforms``
  are in skeleton space);
- a pose holds ``W(t) · jointSkelTransform_j(t)`` for every joint of the skeleton, in the
  skeleton's joint order.

So skinning gives ``W(t) ·`` (UsdSkel's skeleton-space skinned points), i.e. world space.

Writing (:class:`UsdWriter`): one ``UsdGeomMesh`` per Mesh-valued rig output under ``/rig``,
points, extent and normals time-sampled at every frame (time code = frame), texture
coordinates and per-vertex primvars, curves as B-spline BasisCurves, the stage's units, up
axis and time range set; or, with ``bake="skel"``, UsdSkel characters with blend shapes.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigraph.formats import OutputWriter, atomic_path, remove_stale_temporaries, write_outputs
from rigraph.values import Mesh

from ..algo.normals import mesh_normals
from ..algo.uniform_bspline import uniform_bspline_points
from ..values import Binding, Curve, Pose, Skeleton, joint_parents
from .character import BakeRecorder, bind_mesh
from .gltf import file_key, normalize_weights


class UsdError(ValueError):
    """A USD file that cannot be read as asked; the message names the file and the problem."""


_diagnostics_lock = threading.Lock()


@contextlib.contextmanager
def usd_diagnostics(path):
    """usd-core prints its warnings straight to the process's stderr, several lines each with C++
    source locations; inside this block they are caught and given as one-line Python warnings
    naming the file (the reader's own checks then say what to fix)."""
    with _diagnostics_lock:
        try:
            stderr = sys.__stderr__.fileno()
        except (AttributeError, OSError, ValueError):
            yield
            return
        sys.__stderr__.flush()
        saved = os.dup(stderr)
        with tempfile.TemporaryFile() as caught:
            os.dup2(caught.fileno(), stderr)
            try:
                yield
            finally:
                os.dup2(saved, stderr)
                os.close(saved)
                caught.seek(0)
                text = caught.read().decode("utf-8", "replace")
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        reason = line.split(" -- ")[-1] if " -- " in line else line
        warnings.warn(f"{Path(path).name}: usd-core: {reason}", stacklevel=3)


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    return Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


#: identifier -> the file's signature when a stage of this module last found that layer (its
#: sublayers, references, payloads) loaded from, or checked against, its file: a held layer
#: whose file has another signature now is compared with the file.
_loaded_at: dict[str, tuple] = {}
_loaded_lock = threading.Lock()

#: A layer file modified this close to (or after) the start of the open that loaded it may
#: have been replaced between its read and its stat (file times lag the clock by up to a
#: scheduler tick): its signature is not recorded, so the next open that finds it held
#: compares. A whole-second time is taken for a file system of coarse times (ext3, HFS+,
#: FAT's two seconds). A file server whose clock runs behind this machine's by more defeats it.
_RECENT_NS = 50_000_000
_COARSE_NS = 2_000_000_000


def _open_stage(path):
    """A stage of the file at ``path`` as its bytes are now, composed as ``Usd.Stage.Open``
    composes it. ``Usd.Stage.Open(path)`` itself hands back the layer Sdf's registry still holds
    for the path (a stage of the file's earlier bytes that the engine's cache keeps alive holds
    it), so an edited file would be read as it was. The root layer is opened under a file
    format argument naming the file's signature (size, modification time, inode) instead: new
    bytes are a new layer, the same bytes share one, and it is anchored at the file, so its
    relative arcs and assets resolve beside it as USD resolves them (an anonymous copy has no
    anchor: its relative paths were looked up in the working folder first).

    Its sublayers, references and payloads are opened through the registry, which hands back
    the layer another holder in the process keeps (another graph's stage, the user's code).
    Where that layer was loaded at another signature of its file than today's (or by someone
    else) and holds other content than the file (compared as text), composing it would cache
    that content under the file's hash: a :class:`UsdError` says so instead. (Private
    anonymous copies of every layer were tried: they lose sublayer time offsets and the
    anchors of relative asset paths, and open files USD never composes.)"""
    from rigraph.hashing import file_signature

    _, Sdf, Usd, _, _, _ = _pxr()
    real = os.path.abspath(os.fspath(path))
    signature = file_signature(real)
    if signature is None:
        return None
    layer = Sdf.Layer.FindOrOpen(real, {"rigraph_read": "-".join(str(part) for part in signature)})
    if layer is None:
        return None
    with _loaded_lock:
        held = {loaded.identifier for loaded in Sdf.Layer.GetLoadedLayers()}
        for gone in [identifier for identifier in _loaded_at if identifier not in held]:
            del _loaded_at[gone]  # released since: loaded afresh next time
        started = time.time_ns()
        stage = Usd.Stage.Open(layer)
        seen, suspects = {}, []
        for used in stage.GetUsedLayers():
            if used.anonymous or not used.realPath or used.identifier == layer.identifier:
                continue
            now = seen[used.identifier] = file_signature(used.realPath)
            if used.identifier in held:
                if used.dirty or _loaded_at.get(used.identifier) != now:
                    suspects.append(used)  # (else recorded at this signature, and not read by this open)
            elif now is not None and now[1] < started - (_RECENT_NS if now[1] % 1_000_000_000 else _COARSE_NS):
                _loaded_at[used.identifier] = now
            else:  # (perhaps replaced while this open read it: unknown)
                _loaded_at.pop(used.identifier, None)
    # (outside the lock: the comparison parses the file again, seconds for a big binary layer)
    for used in suspects:
        if not _as_on_disk(used):
            raise UsdError(f"{real}: {used.realPath} is held in this process with other content than its file's "
                           f"(another graph's stage of its earlier bytes, or your own code's layer, edited or not "
                           f"reloaded), which USD would compose again: pull that graph first or release it, or "
                           f"reload or save the layer, then pull again")
    with _loaded_lock:
        for used in suspects:
            if not used.dirty:
                _loaded_at[used.identifier] = seen[used.identifier]
    return stage


def _as_on_disk(layer) -> bool:
    """Whether ``layer`` (held by another holder, loaded at an unknown signature of its file)
    holds what its file holds now: compared with a fresh read, both exported as text."""
    from .dependencies import layer_of_bytes_now

    with layer_of_bytes_now(layer.realPath) as (fresh, _):
        return fresh is not None and fresh.ExportToString() == layer.ExportToString()


def _columns(rows) -> np.ndarray:
    """Gf row-vector matrices (#N by 4 by 4 as numpy) to column-vector matrices."""
    return np.ascontiguousarray(np.swapaxes(np.asarray(rows, dtype=np.float64), -1, -2))


@dataclass
class _SkinnedMesh:
    prim_path: str
    name: str
    skel_path: str


class UsdSkelFile:
    """An opened UsdSkel stage (see the module docstring). Use :func:`load_usd_skel`."""

    def __init__(self, path: Path):
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        self.path = Path(path)
        try:
            self.stage = _open_stage(path)
        except UsdError:
            raise
        except Exception as error:
            raise UsdError(f"{path}: not a readable USD file: {_usd_reason(error)}") from None
        if self.stage is None:
            raise UsdError(f"{path}: not a readable USD file")
        self.cache = UsdSkel.Cache()
        self.meshes: list[_SkinnedMesh] = []
        self._bindings = {}
        for prim in self.stage.Traverse():
            if not prim.IsA(UsdSkel.Root):
                continue
            root = UsdSkel.Root(prim)
            self.cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in self.cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                skeleton = binding.GetSkeleton()
                for query in binding.GetSkinningTargets():
                    mesh_prim = query.GetPrim()
                    if not mesh_prim.IsA(UsdGeom.Mesh):
                        continue
                    self.meshes.append(_SkinnedMesh(str(mesh_prim.GetPath()), mesh_prim.GetName(),
                                                    str(skeleton.GetPrim().GetPath())))
        self.fps = self.stage.GetTimeCodesPerSecond() or 24.0

    def find(self, name) -> _SkinnedMesh:
        """A skinned mesh by prim name, prim path or index; "" is the first."""
        if not self.meshes:
            raise UsdError(f"{self.path}: no skinned mesh (a Mesh under a SkelRoot bound to a Skeleton)")
        if name is None or name == "":
            return self.meshes[0]
        for mesh in self.meshes:
            if name in (mesh.name, mesh.prim_path):
                return mesh
        if isinstance(name, int) or str(name).isdigit():
            index = int(name)
            if 0 <= index < len(self.meshes):
                return self.meshes[index]
        known = ", ".join(m.prim_path for m in self.meshes)
        raise UsdError(f"{self.path}: no skinned mesh {name!r}; the skinned meshes are: {known}")

    def _skeleton_query(self, skel_path):
        _, _, _, _, UsdSkel, _ = _pxr()
        skeleton = UsdSkel.Skeleton(self.stage.GetPrimAtPath(skel_path))
        with usd_diagnostics(self.path):
            return self.cache.GetSkelQuery(skeleton)

    def _skel_world(self, skel_path, time_code) -> np.ndarray:
        _, _, _, UsdGeom, _, _ = _pxr()
        prim = self.stage.GetPrimAtPath(skel_path)
        return _columns(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time_code))

    def joint_names(self, skel_path) -> tuple:
        return tuple(str(j) for j in self._skeleton_query(skel_path).GetJointOrder())

    def skeleton(self, skel_path) -> Skeleton:
        """The skeleton's joints (joint paths as names) at their rest transforms (the bind pose
        where ``skel:restTransforms`` is not authored)."""
        _, _, Usd, _, _, _ = _pxr()
        query = self._skeleton_query(skel_path)
        parents = np.asarray(query.GetTopology().GetParentIndices(), dtype=np.int64)
        local = _columns(query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), atRest=True))
        names = self.joint_names(skel_path)
        where = f"{self.path}: skeleton {skel_path}"
        if len(local) == 0 and len(names):  # no restTransforms (optional when animated): the bind pose
            bind = _columns(query.GetJointWorldBindTransforms())
            if len(bind) == len(names):
                _check_matrices(bind, where, "bindTransforms", names, invertible=True)
                local = bind.copy()
                child = parents >= 0
                local[child] = np.linalg.inv(bind[parents[child]]) @ bind[child]
        if local.shape != (len(names), 4, 4):
            raise UsdError(f"{where} has rest transforms for {len(local)} of its {len(names)} joints and no "
                           f"bindTransforms to stand in for them; give skel:restTransforms one matrix per joint")
        _check_matrices(local, where, "restTransforms", names)
        return Skeleton(names, parents, local)

    def bind_matrices(self, skel_path) -> np.ndarray:
        """#J by 4 by 4 world matrices of the skeleton's joints at the bind pose, in its joint order:
        ``W · bindTransform_j``, the inverses of the binding's inverse bind matrices."""
        _, _, Usd, _, _, _ = _pxr()
        bind = _columns(self._skeleton_query(skel_path).GetJointWorldBindTransforms())
        if len(bind) != len(self.joint_names(skel_path)):
            raise UsdError(f"{self.path}: skeleton {skel_path} has {len(bind)} bindTransforms for "
                           f"{len(self.joint_names(skel_path))} joints")
        return self._skel_world(skel_path, Usd.TimeCode.Default()) @ bind

    def mesh_and_binding(self, name):
        """(bind mesh in world space, Binding, skinning method token) of a skinned mesh."""
        entry = self.find(name)
        if entry.prim_path in self._bindings:
            return self._bindings[entry.prim_path]
        _, _, Usd, UsdGeom, UsdSkel, _ = _pxr()
        default = Usd.TimeCode.Default()
        prim = self.stage.GetPrimAtPath(entry.prim_path)
        query = self.cache.GetSkinningQuery(prim)
        usd_mesh = UsdGeom.Mesh(prim)
        points = _points(usd_mesh.GetPointsAttr().Get(default), f"{self.path}: mesh {entry.prim_path}")
        faces = _triangulate(np.asarray(usd_mesh.GetFaceVertexCountsAttr().Get(default), dtype=np.int64),
                             np.asarray(usd_mesh.GetFaceVertexIndicesAttr().Get(default), dtype=np.int64),
                             len(points), f"{self.path}: mesh {entry.prim_path}")
        geom_bind = _columns(query.GetGeomBindTransform(default))
        _check_matrices(geom_bind[None], f"{self.path}: mesh {entry.prim_path}", "skel:geomBindTransform")
        world = self._skel_world(entry.skel_path, default)
        _check_matrices(world[None], f"{self.path}: skeleton {entry.skel_path}", "local-to-world transform",
                        invertible=True)
        to_world = world @ geom_bind
        points = points @ to_world[:3, :3].T + to_world[:3, 3]

        influences = query.ComputeJointInfluences(default)
        if not influences:
            raise UsdError(f"{self.path}: mesh {entry.prim_path} has no valid skel:jointIndices/jointWeights primvars")
        indices = np.asarray(influences[0], dtype=np.int64)
        weights = np.asarray(influences[1], dtype=np.float64)
        count = query.GetNumInfluencesPerComponent()
        if count < 1 or len(indices) != len(weights) or len(indices) % count:
            raise UsdError(f"{self.path}: mesh {entry.prim_path} has {len(indices)} joint indices and {len(weights)} "
                           f"weights with elementSize {count}; both need elementSize values per point")
        indices = indices.reshape(-1, count)
        weights = weights.reshape(-1, count)
        if query.IsRigidlyDeformed():  # constant interpolation: one set for every point
            indices = np.repeat(indices[:1], len(points), axis=0)
            weights = np.repeat(weights[:1], len(points), axis=0)
        if len(indices) != len(points):
            raise UsdError(f"{self.path}: mesh {entry.prim_path} has influences for {len(indices)} points but {len(points)} points")

        skeleton_joints = self.joint_names(entry.skel_path)
        mesh_joints = query.GetJointOrder()
        mesh_joints = tuple(str(j) for j in mesh_joints) if mesh_joints else skeleton_joints
        missing = [j for j in mesh_joints if j not in skeleton_joints]
        if missing:
            raise UsdError(f"{self.path}: mesh {entry.prim_path} names joints {missing[:3]} that skeleton {entry.skel_path} lacks")
        position = {j: k for k, j in enumerate(skeleton_joints)}
        joint_nodes = np.array([position[j] for j in mesh_joints], dtype=np.int64)
        bad = (weights != 0.0) & ((indices < 0) | (indices >= len(mesh_joints)))
        if bad.any():
            vertex = int(np.flatnonzero(bad.any(axis=1))[0])
            raise UsdError(f"{self.path}: mesh {entry.prim_path} vertex {vertex} uses joint "
                           f"{int(indices[bad][0])} of {len(mesh_joints)} (joint index out of range)")
        indices = np.where(weights != 0.0, indices, 0)
        weights = normalize_weights(weights, f"{self.path}: mesh {entry.prim_path}", error=UsdError)

        bind = _columns(self._skeleton_query(entry.skel_path).GetJointWorldBindTransforms())
        where = f"{self.path}: skeleton {entry.skel_path}"
        if len(bind) != len(skeleton_joints):  # UsdSkel gives none then: count what the file holds
            authored = UsdSkel.Skeleton(self.stage.GetPrimAtPath(entry.skel_path)).GetBindTransformsAttr().Get()
            raise UsdError(f"{where} has {len(authored or [])} bindTransforms for {len(skeleton_joints)} joints; "
                           f"skel:bindTransforms needs one matrix per joint, in the order of skel:joints")
        _check_matrices(bind, where, "bindTransforms", skeleton_joints, invertible=True)
        inverse_bind = np.linalg.inv(bind[joint_nodes]) @ np.linalg.inv(world)
        skeleton_parents = self._skeleton_query(entry.skel_path).GetTopology().GetParentIndices()
        binding = Binding(mesh_joints, joint_nodes, inverse_bind, indices, weights, entry.name,
                          parents=joint_parents(joint_nodes, np.asarray(skeleton_parents, dtype=np.int64)))
        method = "dual_quaternion" if str(query.GetSkinningMethod()) == "dualQuaternion" else "linear"
        result = (Mesh(points, faces, name=entry.name), binding, method)
        self._bindings[entry.prim_path] = result
        return result

    def skeleton_path(self, name) -> str:
        return self.find(name).skel_path

    def time_range(self) -> tuple[float, float]:
        """Start and end time codes of the stage."""
        return self.stage.GetStartTimeCode(), self.stage.GetEndTimeCode()

    def pose(self, skel_path, seconds: float) -> Pose:
        """World matrices of the skeleton's joints at ``seconds`` (time code = seconds x the
        stage's time codes per second, clamped to the stage's start and end)."""
        _, _, Usd, _, _, _ = _pxr()
        start, end = self.time_range()
        code = seconds * self.fps
        if end > start:
            code = min(max(code, start), end)
        time = Usd.TimeCode(code)
        query = self._skeleton_query(skel_path)
        skel = _columns(query.ComputeJointSkelTransforms(time))
        names = self.joint_names(skel_path)
        where = f"{self.path}: skeleton {skel_path} at time code {code:g}"
        if skel.shape != (len(names), 4, 4):
            raise UsdError(f"{where}: its animation gives transforms for {len(skel)} of its {len(names)} joints; "
                           f"the animation's joints, translations, rotations and scales must agree in count")
        _check_matrices(skel, where, "joint transforms (animation samples)", names)
        world = self._skel_world(skel_path, time)
        _check_matrices(world[None], where, "local-to-world transform")
        return Pose(names, world @ skel)


def load_usd_skel(path) -> UsdSkelFile:
    """The opened stage at ``path`` (nodes keep it in the engine's cache, per file content)."""
    _, resolved = file_key(path, UsdError, "USD")
    with usd_diagnostics(resolved):
        return UsdSkelFile(resolved)


def _points(value, where: str) -> np.ndarray:
    """#V by 3 float64 points of a ``points`` attribute's value; refused when absent or not finite."""
    points = np.asarray(value if value is not None else [], dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not len(points):
        raise UsdError(f"{where} has no points (its points attribute is empty or unset)")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise UsdError(f"{where}: point {k} is {points[k].tolist()}; points must be finite numbers "
                       f"({int((~finite).sum())} such points)")
    return points


def _check_matrices(matrices, where: str, what: str, names=None, invertible: bool = False) -> None:
    """Raise :class:`UsdError` when one of the #N by 4 by 4 ``matrices`` (``what``, of the joints
    ``names`` when given) holds a non-finite number or, with ``invertible``, cannot be inverted."""
    matrices = np.asarray(matrices, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(matrices).all(axis=(1, 2)))
    problem = "holds non-finite numbers"
    if not bad.size and invertible and len(matrices):
        linear = matrices[:, :3, :3]
        scale = np.maximum(np.abs(linear).max(axis=(1, 2)), np.finfo(float).tiny)
        determinant = np.linalg.det(linear / scale[:, None, None])
        bad = np.flatnonzero(~(np.abs(determinant) > 1e-12))
        problem = f"is singular (determinant {determinant[bad[0]]:.3g} after scaling)" if bad.size else ""
    if bad.size:
        k = int(bad[0])
        whose = f" of joint {names[k]!r}" if names is not None and k < len(names) else ""
        raise UsdError(f"{where}: the {what}{whose} {problem}: {np.swapaxes(matrices[k], 0, 1).ravel().tolist()} "
                       f"(row-major, as USD writes it); it must be an invertible transform of finite numbers")


def _triangulate(counts, corners, point_count, where) -> np.ndarray:
    """Fan-triangulate polygons given by face vertex counts and indices."""
    if counts.size == 0:
        return np.zeros((0, 3), np.int64)
    if counts.min() < 3:
        face = int(np.flatnonzero(counts < 3)[0])
        raise UsdError(f"{where}: face {face} has {int(counts[face])} vertices in faceVertexCounts; a face needs at least 3")
    if counts.sum() != len(corners):
        raise UsdError(f"{where}: faceVertexCounts add up to {int(counts.sum())} corners but faceVertexIndices "
                       f"has {len(corners)}; they must agree")
    if corners.size and (corners.min() < 0 or corners.max() >= point_count):
        raise UsdError(f"{where}: face vertex index {int(corners.max())} but {point_count} points")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(len(counts)), counts - 2)
    k = np.arange(len(face)) - np.repeat(np.cumsum(counts - 2) - (counts - 2), counts - 2)
    base = starts[face]
    return np.stack([corners[base], corners[base + k + 1], corners[base + k + 2]], axis=1)


def read_usd_mesh(path) -> Mesh:
    """The first UsdGeomMesh of a USD file, triangulated, in world space at its earliest time
    (the default value if any, else the first time sample)."""
    _, _, Usd, UsdGeom, _, _ = _pxr()
    file_key(path, UsdError, "USD")
    try:
        stage = _open_stage(path)
    except UsdError:
        raise
    except Exception as error:
        raise UsdError(f"{path}: not a readable USD file: {_usd_reason(error)}") from None
    if stage is None:
        raise UsdError(f"{path}: not a readable USD file")
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            default = Usd.TimeCode.EarliestTime()
            where = f"{path}: mesh {prim.GetPath()}"
            points = _points(mesh.GetPointsAttr().Get(default), where)
            faces = _triangulate(np.asarray(mesh.GetFaceVertexCountsAttr().Get(default), dtype=np.int64),
                                 np.asarray(mesh.GetFaceVertexIndicesAttr().Get(default), dtype=np.int64),
                                 len(points), where)
            world = _columns(mesh.ComputeLocalToWorldTransform(default))
            _check_matrices(world[None], where, "local-to-world transform")
            return Mesh(points @ world[:3, :3].T + world[:3, 3], faces, name=prim.GetName())
    raise UsdError(f"{path}: no Mesh prim")


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

def _prim_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_]", "_", name) or "mesh"
    return cleaned if not cleaned[0].isdigit() else f"_{cleaned}"


class _Names:
    """Unique prim names among siblings, from any text."""

    def __init__(self):
        self.used = set()

    def __call__(self, name: str) -> str:
        cleaned = _prim_name(name)
        while cleaned in self.used:
            cleaned += "_"
        self.used.add(cleaned)
        return cleaned


#: Width of written curves, in metres (divided by the stage's metres per unit).
CURVE_WIDTH_METERS = 0.005

#: Primvars that writers turn into USD's own attributes rather than plain primvars.
_SURFACE_PRIMVARS = ("st", "normals")


def _rows(matrices):
    """Column-vector #N by 4 by 4 matrices as a Vt.Matrix4dArray (USD's row vectors)."""
    from pxr import Vt

    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(np.asarray(matrices, np.float64), -1, -2)))


def _extent(points) -> np.ndarray:
    return np.stack([points.min(0), points.max(0)]) if len(points) else np.zeros((2, 3), np.float32)


class UsdWriter(OutputWriter):
    """The run as one USD file whose format follows the suffix (.usda text, .usdc/.usd binary).

    - The stage: time codes (= frames) per second, start and end; ``upAxis`` and
      ``metersPerUnit`` from the first mesh output's source (its metadata; Y and 1.0 when the
      source says nothing, as for the procedural characters, which are in metres).
    - Each Mesh-valued output is a UsdGeomMesh ``/rig/<name>`` with points, extent and normals
      (vertex interpolation, :mod:`nodes.algo.normals`) time-sampled at every frame,
      ``primvars:st`` (texCoord2f, vertex) from the source's TEXCOORD_0, and its other per-vertex
      primvars as vertex primvars (written once, as default values, while they keep the same
      array on every frame, like bind-time weights).
    - Each Curve-valued output is a BasisCurves ``/rig/<name>``: a cubic curve with
      ``basis = bspline`` and the control points of the uniform B-spline that draws exactly the
      same curve (:mod:`nodes.algo.uniform_bspline`), a polyline as a linear curve through its
      points; constant widths of ``CURVE_WIDTH_METERS``; points and extent time-sampled.
    - With ``bake="skel"`` (``--bake skel``) every Mesh output becomes a UsdSkel character
      instead: ``/rig/<name>`` a SkelRoot holding the Skeleton (the skin's joints and their
      ancestors; bind transforms from the inverse bind matrices, rest transforms from the first
      frame), a SkelAnimation (joint transforms and blend shape weights at every frame) and the
      bind mesh, bound with classicLinear skinning and ``bake_targets`` BlendShapes (offsets and
      normal offsets): the bake :mod:`nodes.io.character` makes for glTF, so both files play
      back alike. An output without a skin is refused (write it as a point cache).

    Samples are added to an in-memory stage as frames come (a skel bake keeps what its fit
    needs, see :mod:`nodes.algo.bake`); ``commit`` exports to a temporary and renames it into
    place.
    """

    #: The keyword options this writer takes (the CLI's ``--bake`` and ``--bake-targets``).
    options = ("bake", "bake_targets")

    def __init__(self, path, frames, fps, rig=None, bake=None, bake_targets=None):
        if bake not in (None, "skel"):
            raise ValueError(f"unknown USD bake {bake!r}: the one bake is 'skel'")
        if bake_targets is not None and bake is None:
            raise ValueError("bake_targets (--bake-targets) shapes a UsdSkel bake: give bake='skel' (--bake skel) "
                             "too, or write .glb")
        self.path = Path(path)
        self.frames = [float(f) for f in frames]
        self.fps = float(fps)
        self.rig = rig
        self.recorder = BakeRecorder(rig, frames, bake_targets) if bake == "skel" else None
        self.stage = None
        self.written: list[float] = []
        remove_stale_temporaries(self.path.parent)

    def _open(self, frame, outputs):
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        meshes = [name for name, value in outputs.items() if isinstance(value, Mesh)]
        curves = [name for name, value in outputs.items() if isinstance(value, Curve)]
        if not meshes:
            raise ValueError("the rig has no mesh output to write as USD")
        metadata = outputs[meshes[0]].metadata
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if metadata.get("up_axis") == "Z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, float(metadata.get("meters_per_unit", 1.0)))
        stage.SetTimeCodesPerSecond(self.fps)
        stage.SetFramesPerSecond(self.fps)
        stage.SetStartTimeCode(self.frames[0])
        stage.SetEndTimeCode(self.frames[-1])
        root = UsdGeom.Xform.Define(stage, "/rig")
        stage.SetDefaultPrim(root.GetPrim())
        self.prim_names = _Names()
        self.stage = stage
        self.meshes = {} if self.recorder is not None else {name: self._define_mesh(name, outputs[name], frame)
                                                            for name in meshes}
        width = CURVE_WIDTH_METERS / UsdGeom.GetStageMetersPerUnit(stage)
        self.curves = {}
        for name in curves:
            curve = outputs[name]
            basis = UsdGeom.BasisCurves.Define(stage, f"/rig/{self.prim_names(name)}")
            basis.CreateTypeAttr(UsdGeom.Tokens.cubic if curve.degree == 3 else UsdGeom.Tokens.linear)
            basis.CreateBasisAttr(UsdGeom.Tokens.bspline)
            basis.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
            basis.CreateCurveVertexCountsAttr(Vt.IntArray([len(curve.points)]))
            widths = Vt.FloatArray([width])
            basis.CreateWidthsAttr(widths)
            basis.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            self.curves[name] = (basis.CreatePointsAttr(), basis.CreateExtentAttr(), widths)

    def _define_mesh(self, name, first, frame):
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        mesh = UsdGeom.Mesh.Define(self.stage, f"/rig/{self.prim_names(name)}")
        _define_surface(mesh, first)
        api = UsdGeom.PrimvarsAPI(mesh)
        primvars = {key: _create_primvar(api, key, np.asarray(array), Sdf) for key, array in first.primvars.items()
                    if len(np.asarray(array)) == len(first.points) and key not in _SURFACE_PRIMVARS}
        # key -> the array seen on every frame so far (None once it changed: time samples)
        return (mesh.GetPointsAttr(), mesh.GetExtentAttr(), mesh.GetNormalsAttr(), primvars,
                {key: first.primvars[key] for key in primvars},
                mesh_normals(bind_mesh(self.rig, name, first, frame)))

    def write(self, frame, outputs):
        from pxr import Usd, UsdGeom, Vt

        if self.stage is None:
            self._open(frame, outputs)
        code = Usd.TimeCode(float(frame))
        for name, (points_attr, extent_attr, normals_attr, primvars, constant, normals) in self.meshes.items():
            value = outputs[name]
            points = np.asarray(value.points, dtype=np.float32)
            points_attr.Set(Vt.Vec3fArray.FromNumpy(points), code)
            extent_attr.Set(Vt.Vec3fArray.FromNumpy(_extent(points)), code)
            normals_attr.Set(Vt.Vec3fArray.FromNumpy(normals(value.points).astype(np.float32)), code)
            for key, (primvar, convert) in primvars.items():
                if key not in value.primvars:
                    continue
                kept = constant.get(key)
                if kept is not None and value.primvars[key] is kept:
                    continue
                if kept is not None:  # it changed: the frames so far get the array they had
                    for earlier in self.written:
                        primvar.Set(convert(np.asarray(kept)), Usd.TimeCode(earlier))
                    constant[key] = None
                primvar.Set(convert(np.asarray(value.primvars[key])), code)
        for name, (points_attr, extent_attr, widths) in self.curves.items():
            curve = outputs[name]
            control = uniform_bspline_points(curve) if curve.degree == 3 else curve.points
            points = Vt.Vec3fArray.FromNumpy(np.asarray(control, dtype=np.float32))
            points_attr.Set(points, code)
            extent_attr.Set(UsdGeom.Curves.ComputeExtent(points, widths), code)
        if self.recorder is not None:
            self.recorder.record(frame, outputs)
            unskinned = [kept.name for kept in self.recorder.outputs.values() if kept.binding is None]
            if unskinned:
                raise ValueError(f"a UsdSkel bake (--bake skel) needs skinned meshes, but output {unskinned[0]!r} has no "
                                 f"skin node upstream: write it as a point cache (without --bake skel)")
        self.written.append(float(frame))

    def commit(self):
        if self.stage is None:
            raise ValueError("no frame was evaluated: nothing to write")
        for points_attr, extent_attr, normals_attr, primvars, constant, normals in self.meshes.values():
            for key, kept in constant.items():
                if kept is not None:
                    primvar, convert = primvars[key]
                    primvar.Set(convert(np.asarray(kept)))
        if self.recorder is not None:
            for baked in self.recorder.finish():
                _define_character(self.stage, f"/rig/{self.prim_names(baked.name)}", baked)
        with atomic_path(self.path) as temporary:
            try:
                exported = self.stage.GetRootLayer().Export(str(temporary))
            except Exception as error:  # pxr.Tf.ErrorException: many lines of C++ context
                raise OSError(None, f"USD could not write it: {_usd_reason(error)}", str(self.path)) from None
            if not exported:
                raise OSError(None, "USD could not write it", str(self.path))
        self.stage = None

    def abort(self):
        self.stage = None
        self.recorder = None


def _define_surface(mesh, first: Mesh) -> None:
    """Topology, vertex-interpolated normals and ``primvars:st`` of a UsdGeomMesh."""
    from pxr import Sdf, UsdGeom, Vt

    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(first.faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(first.faces.astype(np.int32).ravel()))
    mesh.CreatePointsAttr()
    mesh.CreateExtentAttr()
    mesh.CreateNormalsAttr()
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    st = first.primvars.get("st")
    if st is not None and np.shape(st) == (first.vertex_count, 2):
        primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                         UsdGeom.Tokens.vertex)
        primvar.Set(Vt.Vec2fArray.FromNumpy(np.asarray(st, dtype=np.float32)))


def _joint_paths(names, parents) -> list[str]:
    """UsdSkel joint paths (``root/child/...``) of #H joints, parents first."""
    paths, siblings = [], {}
    for name, parent in zip(names, parents):
        prefix = paths[parent] + "/" if parent >= 0 else ""
        unique = siblings.setdefault(prefix, _Names())
        paths.append(prefix + unique(name))
    return paths


def _define_character(stage, path: str, baked) -> None:
    """A SkelRoot at ``path`` with the Skeleton, SkelAnimation, bound mesh and blend shapes of
    one :class:`~nodes.io.character.BakedMesh`."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    from ..algo.keyframes import world_matrices

    joints, binding, fit = baked.joints, baked.binding, baked.fit
    UsdSkel.Root.Define(stage, path)
    paths = _joint_paths(joints.names, joints.parents)
    skeleton = UsdSkel.Skeleton.Define(stage, f"{path}/Skeleton")
    skeleton.CreateJointsAttr(paths)
    skeleton.CreateJointNamesAttr([p.rsplit("/", 1)[-1] for p in paths])
    bind = world_matrices(baked.local[0], joints.parents)
    bind[joints.skin_rows] = np.linalg.inv(binding.inverse_bind)
    skeleton.CreateBindTransformsAttr(_rows(bind))
    skeleton.CreateRestTransformsAttr(_rows(baked.local[0]))

    shapes = [f"bake_{k}" for k in range(len(fit.targets))]
    animation = UsdSkel.Animation.Define(stage, f"{path}/Animation")
    animation.CreateJointsAttr(paths)
    animation.CreateBlendShapesAttr(shapes)
    translations, rotations, scales = (animation.CreateTranslationsAttr(), animation.CreateRotationsAttr(),
                                       animation.CreateScalesAttr())
    weights = animation.CreateBlendShapeWeightsAttr()
    for index, frame in enumerate(baked.frames):
        code = Usd.TimeCode(float(frame))
        t, r, s = UsdSkel.DecomposeTransforms(_rows(baked.local[index]))
        translations.Set(t, code)
        rotations.Set(r, code)
        scales.Set(s, code)
        weights.Set(Vt.FloatArray.FromNumpy(fit.weights[index].astype(np.float32)), code)
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])

    source = baked.mesh
    children = _Names()
    children.used.update(("Skeleton", "Animation"))
    mesh = UsdGeom.Mesh.Define(stage, f"{path}/{children(source.name or 'mesh')}")
    _define_surface(mesh, source)
    points = np.asarray(source.points, dtype=np.float32)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points))
    mesh.GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(_extent(points)))
    mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(baked.normals.astype(np.float32)))
    api = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    api.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    api.CreateJointsAttr([paths[r] for r in joints.skin_rows])
    width = binding.indices.shape[1]
    api.CreateJointIndicesPrimvar(False, width).Set(Vt.IntArray.FromNumpy(binding.indices.astype(np.int32).ravel()))
    api.CreateJointWeightsPrimvar(False, width).Set(Vt.FloatArray.FromNumpy(binding.weights.astype(np.float32).ravel()))
    api.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    api.CreateSkinningMethodAttr(UsdSkel.Tokens.classicLinear)
    api.CreateBlendShapesAttr(shapes)
    targets = []
    for k, shape in enumerate(shapes):
        blend_shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(shape))
        blend_shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(fit.targets[k].astype(np.float32)))
        blend_shape.CreateNormalOffsetsAttr(Vt.Vec3fArray.FromNumpy(baked.normal_deltas[k].astype(np.float32)))
        targets.append(blend_shape.GetPath())
    api.CreateBlendShapeTargetsRel().SetTargets(targets)


def _usd_reason(error) -> str:
    """The human part of a usd-core error (its messages end "... : 'Unable to open ...'"), on
    one line (a parse error's spans several), without pxr's internal namespace, within 300
    characters."""
    text = str(error).strip()
    reason = text.rsplit(" : '", 1)[-1] if " : '" in text else (text.splitlines() or ["unknown error"])[-1]
    reason = re.sub(r"pxrInternal_v\d+_\d+_\d+__pxrReserved__::", "", " ".join(reason.split())).rstrip("'").strip()
    return (reason[:297] + "...") if len(reason) > 300 else (reason or "unknown error")


def write_usd(path, frames, fps, outputs) -> None:
    """Write already-evaluated ``outputs`` (name -> one value per frame) as one USD file."""
    write_outputs(path, frames, fps, outputs)


def _create_primvar(api, key, array, Sdf):
    from pxr import UsdGeom, Vt

    name = _prim_name(key)
    width = 1 if array.ndim == 1 else int(np.prod(array.shape[1:]))
    if np.issubdtype(array.dtype, np.integer) or array.dtype == bool:
        type_name, convert = Sdf.ValueTypeNames.IntArray, lambda a: Vt.IntArray.FromNumpy(a.astype(np.int32).ravel())
    elif width == 3 and array.ndim == 2:
        type_name, convert = Sdf.ValueTypeNames.Float3Array, lambda a: Vt.Vec3fArray.FromNumpy(a.astype(np.float32))
    else:
        type_name, convert = Sdf.ValueTypeNames.FloatArray, lambda a: Vt.FloatArray.FromNumpy(a.astype(np.float32).ravel())
    primvar = api.CreatePrimvar(name, type_name, UsdGeom.Tokens.vertex)
    if width != 1 and type_name != Sdf.ValueTypeNames.Float3Array:
        primvar.SetElementSize(width)
    return primvar, convert


