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
points time-sampled at every frame (time code = frame), per-vertex primvars as vertex
primvars, and the stage's time codes per second, frames per second and start/end set.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rigraph.formats import OutputWriter, atomic_path, register_writer, remove_stale_temporaries, write_outputs
from rigraph.values import Mesh

from ..values import Binding, Curve, Pose, Skeleton, joint_parents
from .gltf import file_key, normalize_weights


class UsdError(ValueError):
    """A USD file that cannot be read as asked; the message names the file and the problem."""


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    return Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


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
            self.stage = Usd.Stage.Open(str(path))
        except Exception as error:
            raise UsdError(f"{path}: not a readable USD file: {str(error).strip().splitlines()[-1]}") from None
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
        return self.cache.GetSkelQuery(skeleton)

    def _skel_world(self, skel_path, time_code) -> np.ndarray:
        _, _, _, UsdGeom, _, _ = _pxr()
        prim = self.stage.GetPrimAtPath(skel_path)
        return _columns(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time_code))

    def joint_names(self, skel_path) -> tuple:
        return tuple(str(j) for j in self._skeleton_query(skel_path).GetJointOrder())

    def skeleton(self, skel_path) -> Skeleton:
        """The skeleton's joints (joint paths as names) at their rest transforms."""
        _, _, Usd, _, _, _ = _pxr()
        query = self._skeleton_query(skel_path)
        parents = np.asarray(query.GetTopology().GetParentIndices(), dtype=np.int64)
        local = _columns(query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), atRest=True))
        return Skeleton(self.joint_names(skel_path), parents, local)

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
        points = np.asarray(usd_mesh.GetPointsAttr().Get(default), dtype=np.float64)
        if points.ndim != 2 or not np.all(np.isfinite(points)):
            raise UsdError(f"{self.path}: mesh {entry.prim_path} has no points, or non-finite ones")
        faces = _triangulate(np.asarray(usd_mesh.GetFaceVertexCountsAttr().Get(default), dtype=np.int64),
                             np.asarray(usd_mesh.GetFaceVertexIndicesAttr().Get(default), dtype=np.int64),
                             len(points), f"{self.path}: mesh {entry.prim_path}")
        geom_bind = _columns(query.GetGeomBindTransform(default))
        world = self._skel_world(entry.skel_path, default)
        to_world = world @ geom_bind
        points = points @ to_world[:3, :3].T + to_world[:3, 3]

        influences = query.ComputeJointInfluences(default)
        if not influences:
            raise UsdError(f"{self.path}: mesh {entry.prim_path} has no valid skel:jointIndices/jointWeights primvars")
        indices = np.asarray(influences[0], dtype=np.int64)
        weights = np.asarray(influences[1], dtype=np.float64)
        count = query.GetNumInfluencesPerComponent()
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
        weights = normalize_weights(weights, f"{self.path}: mesh {entry.prim_path}")

        bind = _columns(self._skeleton_query(entry.skel_path).GetJointWorldBindTransforms())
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
        return Pose(self.joint_names(skel_path), self._skel_world(skel_path, time) @ skel)


_cache: dict = {}


def load_usd_skel(path) -> UsdSkelFile:
    """The opened stage at ``path``, cached by path and modification time."""
    key, resolved = file_key(path, UsdError, "USD")
    if key not in _cache:
        for stale in [k for k in _cache if k[0] == key[0]]:
            del _cache[stale]
        _cache[key] = UsdSkelFile(resolved)
    return _cache[key]


def _triangulate(counts, corners, point_count, where) -> np.ndarray:
    """Fan-triangulate polygons given by face vertex counts and indices."""
    if counts.size == 0:
        return np.zeros((0, 3), np.int64)
    if counts.min() < 3 or counts.sum() != len(corners):
        raise UsdError(f"{where}: faceVertexCounts do not match faceVertexIndices")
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
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as error:
        raise UsdError(f"{path}: not a readable USD file: {str(error).strip().splitlines()[-1]}") from None
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            default = Usd.TimeCode.EarliestTime()
            points = np.asarray(mesh.GetPointsAttr().Get(default), dtype=np.float64)
            where = f"{path}: mesh {prim.GetPath()}"
            if points.ndim != 2 or not np.all(np.isfinite(points)):
                raise UsdError(f"{where}: no points, or non-finite ones")
            faces = _triangulate(np.asarray(mesh.GetFaceVertexCountsAttr().Get(default), dtype=np.int64),
                                 np.asarray(mesh.GetFaceVertexIndicesAttr().Get(default), dtype=np.int64),
                                 len(points), where)
            world = _columns(mesh.ComputeLocalToWorldTransform(default))
            return Mesh(points @ world[:3, :3].T + world[:3, 3], faces, name=prim.GetName())
    raise UsdError(f"{path}: no Mesh prim")


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

def _prim_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_]", "_", name) or "mesh"
    return cleaned if not cleaned[0].isdigit() else f"_{cleaned}"


#: Samples per exported curve: curves are written as dense linear BasisCurves, since USD's
#: cubic B-splines have no clamped knots.
CURVE_SAMPLES = 64


class UsdWriter(OutputWriter):
    """The Mesh-valued outputs as time-sampled UsdGeomMeshes ``/rig/<name>``, and Curve-valued
    ones as time-sampled linear BasisCurves (sampled densely), in one file whose format follows
    the suffix (.usda text, .usdc/.usd binary). Samples are added to an in-memory stage as frames
    come; ``commit`` exports it to a temporary and renames it into place. Per-vertex primvars
    that keep the same array on every frame (bind-time weights) are written once, as default
    values."""

    def __init__(self, path, frames, fps, rig=None):
        self.path = Path(path)
        self.frames = [float(f) for f in frames]
        self.fps = float(fps)
        self.stage = None
        self.written: list[float] = []
        remove_stale_temporaries(self.path.parent)

    def _open(self, outputs):
        Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        meshes = [name for name, value in outputs.items() if isinstance(value, Mesh)]
        curves = [name for name, value in outputs.items() if isinstance(value, Curve)]
        if not meshes:
            raise ValueError("the rig has no mesh output to write as USD")
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetTimeCodesPerSecond(self.fps)
        stage.SetFramesPerSecond(self.fps)
        stage.SetStartTimeCode(self.frames[0])
        stage.SetEndTimeCode(self.frames[-1])
        root = UsdGeom.Xform.Define(stage, "/rig")
        stage.SetDefaultPrim(root.GetPrim())
        used = set()

        def prim_name(name):
            cleaned = _prim_name(name)
            while cleaned in used:
                cleaned += "_"
            used.add(cleaned)
            return cleaned

        self.meshes = {}
        for name in meshes:
            first = outputs[name]
            mesh = UsdGeom.Mesh.Define(stage, f"/rig/{prim_name(name)}")
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(first.faces), 3, dtype=np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(first.faces.astype(np.int32).ravel()))
            api = UsdGeom.PrimvarsAPI(mesh)
            primvars = {key: _create_primvar(api, key, np.asarray(array), Sdf)
                        for key, array in first.primvars.items() if len(np.asarray(array)) == len(first.points)}
            # key -> the array seen on every frame so far (None once it changed: time samples)
            self.meshes[name] = (mesh.CreatePointsAttr(), mesh.CreateExtentAttr(), primvars,
                                 {key: first.primvars[key] for key in primvars})
        self.curves = {}
        for name in curves:
            basis = UsdGeom.BasisCurves.Define(stage, f"/rig/{prim_name(name)}")
            basis.CreateTypeAttr(UsdGeom.Tokens.linear)
            basis.CreateCurveVertexCountsAttr(Vt.IntArray([CURVE_SAMPLES]))
            basis.CreateWidthsAttr(Vt.FloatArray([0.005]))
            self.curves[name] = basis.CreatePointsAttr()
        self.stage = stage

    def write(self, frame, outputs):
        from pxr import Usd, Vt

        if self.stage is None:
            self._open(outputs)
        code = Usd.TimeCode(float(frame))
        for name, (points_attr, extent_attr, primvars, constant) in self.meshes.items():
            value = outputs[name]
            points = np.asarray(value.points, dtype=np.float32)
            points_attr.Set(Vt.Vec3fArray.FromNumpy(points), code)
            if len(points):
                extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)])), code)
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
        for name, points_attr in self.curves.items():
            points_attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(outputs[name].sample(CURVE_SAMPLES), dtype=np.float32)),
                            code)
        self.written.append(float(frame))

    def commit(self):
        if self.stage is None:
            raise ValueError("no frame was evaluated: nothing to write")
        for points_attr, extent_attr, primvars, constant in self.meshes.values():
            for key, kept in constant.items():
                if kept is not None:
                    primvar, convert = primvars[key]
                    primvar.Set(convert(np.asarray(kept)))
        with atomic_path(self.path) as temporary:
            if not self.stage.GetRootLayer().Export(str(temporary)):
                raise ValueError(f"cannot write USD file {str(self.path)!r}")
        self.stage = None

    def abort(self):
        self.stage = None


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


register_writer((".usd", ".usda", ".usdc"), UsdWriter)
