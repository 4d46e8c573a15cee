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

from rigraph.formats import OutputWriter, atomic_path, remove_stale_temporaries, write_outputs
from rigraph.values import Mesh, sample_curve

from ..values import Binding, Curve, Pose, Skeleton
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
        binding = Binding(mesh_joints, joint_nodes, inverse_bind, indices, weights, entry.name)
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
        stage = Usd.Stage.Open(str(path))
    except Exception as error:
        raise UsdError(f"{path}: not a readable USD file: {str(error).strip().splitlines()[-1]}") from None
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
            points_attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(sample_curve(outputs[name], CURVE_SAMPLES), dtype=np.float32)),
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
            try:
                exported = self.stage.GetRootLayer().Export(str(temporary))
            except Exception as error:  # pxr.Tf.ErrorException: many lines of C++ context
                raise OSError(None, f"USD could not write it: {_usd_reason(error)}", str(self.path)) from None
            if not exported:
                raise OSError(None, "USD could not write it", str(self.path))
        self.stage = None

    def abort(self):
        self.stage = None


def _usd_reason(error) -> str:
    """The human part of a usd-core error (its messages end "... : 'Unable to open ...'")."""
    text = str(error).strip()
    reason = text.rsplit(" : '", 1)[-1] if " : '" in text else (text.splitlines() or ["unknown error"])[-1]
    return reason.rstrip("'").strip() or "unknown error"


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


