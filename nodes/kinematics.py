"""Kinematic nodes: characters from glTF, USD and OBJ files, poses, and skinning.

Loading is bind-time work: the mesh nodes are not time-dependent, and a file is parsed once per
content (an entry of the engine's cache keyed by the file's bytes, see :func:`_gltf` and
:func:`_usd`), so the animation nodes only sample their clip each frame.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from rigraph.animation import interpolate, smooth_slopes
from rigraph.node import Deformer, Inspection, Node, unknown_name_message
from rigraph.plugs import FilePath, In, Out
from rigraph.registry import register_node
from rigraph.values import Mesh, frozen, readonly

from .algo.keyframes import hierarchy_levels, world_matrices
from .algo.offset_curve import OffsetCurveBinding, bind_offset_curve
from .algo.skinning import (influence_layout, ordered_points, skin_points_dqs, skin_points_lbs,
                            skin_points_offset_curve, skinning_matrices)
from .algo.transforms import euler_to_quat, quat_to_matrix
from .io.gltf import load_gltf, morph_targets, morph_weights, surface_mesh
from .io.obj import read_obj
from .io.usd import load_usd_skel, read_usd_mesh
from .values import Binding, Pose, Skeleton

Method = Literal["linear", "dual_quaternion", "offset_curve"]


def _gltf(i):
    """The parsed glTF file of a node's ``path`` input, once per file content."""
    return i.memo("gltf_document", lambda: load_gltf(i.path), "path", persist=False, shared=True)


def _usd(i):
    """The opened UsdSkel stage of a node's ``path`` input, once per file content."""
    return i.memo("usd_document", lambda: load_usd_skel(i.path), "path", persist=False, shared=True)


def _looked_up(plug, found, lookup, *args):
    """``lookup(*args)``, or a problem about ``plug`` added to ``found`` (None returned)."""
    try:
        return lookup(*args)
    except ValueError as error:
        found.problems.append((plug, str(error)))
        return None


def _opened_and_found(i, opener, plug, find):
    """Where every inspect starts: ``(found, document, looked)`` with a new :class:`Inspection`
    ``found``, the file ``opener(i)`` reads and ``find(document, i.<plug>)``; where either
    fails, ``looked`` is None and ``found`` holds the problem (about ``path`` or ``plug``)."""
    found = Inspection()
    document = _looked_up("path", found, opener, i)
    looked = None if document is None else _looked_up(plug, found, find, document, getattr(i, plug))
    return found, document, looked


def _seconds_warning(found, rig, seconds, offset, what):
    """A warning when the rig's frames reach outside an animation's time range."""
    frames = rig.get("frames")
    if not frames or seconds is None or not seconds[1] > seconds[0]:
        return
    first, last = (frame / rig["fps"] + offset for frame in frames)
    tolerance = 0.5 / rig["fps"]
    if first < seconds[0] - tolerance or last > seconds[1] + tolerance:
        found.warnings.append(("", f"the rig's frames {frames[0]}-{frames[1]} are {first:.3f}-{last:.3f} s, but {what} "
                                   f"runs {seconds[0]:.3f}-{seconds[1]:.3f} s: it holds its first or last pose "
                                   f"outside (frames {int(np.ceil((seconds[0] - offset) * rig['fps']))}-"
                                   f"{int(np.floor((seconds[1] - offset) * rig['fps']))} cover it)"))


@register_node("gltf_mesh", version=3)
class GltfMesh(Node):
    """A skinned mesh of a glTF 2.0 file (.glb or .gltf) at its bind pose, with its binding,
    its texture coordinates and normals (primvars ``st`` and ``normals``) and morph targets."""

    path = In(FilePath, doc="The .glb or .gltf file (relative to the rig file).")
    name = In(str | int, default="", doc="The mesh's name or index in the file; empty for the first skinned mesh.")
    skin = In(int, default=0, ge=0, animatable=False, doc="Which skinned instance of the mesh (in node order) when several skins use it.")
    mesh = Out(Mesh, doc="The mesh at the skin's bind pose in world space (the POSITION values), with primvars st "
                         "(TEXCOORD_0) and normals (NORMAL) where the file has them, and its up axis and units.")
    binding = Out(Binding, doc="Joints, inverse bind matrices, joint indices and weights (up to 8 per vertex).")
    skeleton = Out(Skeleton, doc="Every node of the file (parents first) at its rest transform, for the pose node, "
                                 "with the bind pose (joints: the inverses of the skin's inverse bind matrices).")
    targets = Out(np.ndarray, doc="#K by #V by 3 morph target displacements (bind space; #K = 0 without targets), "
                                  "for morph_targets.")

    def compute(self, i):
        document = _gltf(i)
        index = document.find_mesh(i.name)
        mesh, binding, skeleton = surface_mesh(document, index), document.binding(index, i.skin), document.skeleton()
        bind = document.bind_matrices(document.instances_of(index)[i.skin].skin)
        return {"mesh": mesh, "binding": binding, "targets": morph_targets(document, index),
                "skeleton": Skeleton(skeleton.names, skeleton.parents, skeleton.rest_local, bind)}

    @classmethod
    def inspect(cls, i, upstream, rig):
        found, document, index = _opened_and_found(i, _gltf, "name", lambda document, name: document.find_mesh(name))
        if index is None:
            return found
        mesh = _looked_up("path", found, document.mesh, index)
        instances = document.instances_of(index)
        if instances and not i.skin < len(instances):
            allowed = "0" if len(instances) == 1 else f"0 to {len(instances) - 1}"
            found.problems.append(("skin", f"mesh {document.mesh_names()[index]!r} has {len(instances)} skinned "
                                           f"instance(s) in {document.path.name}: skin must be {allowed}, not {i.skin}"))
        elif instances and mesh is not None:  # read (and so check) the weights and bind matrices now
            _looked_up("path", found, document.binding, index, i.skin)
        if mesh is not None:
            found.facts["mesh"] = {"vertex_count": mesh.vertex_count}
            found.facts["binding"] = {"vertex_count": mesh.vertex_count}
        found.facts["skeleton"] = {"names": tuple(document.node_names)}
        return found


@register_node("gltf_animation", version=4)
class GltfAnimation(Node):
    """World matrices of all the nodes of a glTF file at the current time of one clip, and the
    morph target weights of one of its meshes."""

    time_dependent = True

    path = In(FilePath, doc="The .glb or .gltf file (relative to the rig file).")
    clip = In(str | int, default=0, doc="The animation's name or index.")
    offset = In(float, default=0.0, doc="Seconds added to the rig's time before sampling (the clip is clamped to its keys).")
    name = In(str | int, default="", doc="The mesh whose morph weights to sample (as gltf_mesh.name).")
    pose = Out(Pose, doc="World matrices of every node of the file, parents first (the binding says which are joints), "
                         "carrying the file's bind pose (a joint of several skins: the first skin's).")
    weights = Out(np.ndarray, doc="#K morph target weights of the mesh (animated, else its defaults), for morph_targets.")

    def compute(self, i):
        document = _gltf(i)
        clip = document.find_clip(i.clip)
        time = i.context.time + i.offset
        return {"pose": document.pose(clip, time, with_bind=True),
                "weights": morph_weights(document, clip, document.find_mesh(i.name), time)}

    @classmethod
    def inspect(cls, i, upstream, rig):
        found, document, index = _opened_and_found(i, _gltf, "clip", lambda document, clip: document.find_clip(clip))
        if index is None:
            return found
        clip = _looked_up("path", found, document.clip, index)
        seconds = (clip.start, clip.end) if clip is not None else None
        found.facts["pose"] = {"names": tuple(document.node_names), "seconds": seconds}
        _seconds_warning(found, rig, seconds, i.offset, f"clip {document.clip_names()[index]!r}")
        return found


@register_node("morph_targets", version=1)
class MorphTargets(Deformer):
    """Adds weighted morph targets (blend shapes) to the mesh: ``p + sum_k w_k d_k``, before
    skinning, as glTF and UsdSkel apply them."""

    targets = In(np.ndarray, doc="#K by #V by 3 displacements in the mesh's space (gltf_mesh.targets).")
    weights = In(np.ndarray, doc="#K weights this frame (gltf_animation.weights).")

    def deform(self, i):
        targets, weights = np.asarray(i.targets), np.asarray(i.weights, dtype=np.float64).ravel()
        if targets.ndim != 3 or targets.shape[1:] != (i.mesh.vertex_count, 3):
            raise ValueError(f"targets have shape {targets.shape} but mesh {i.mesh.name!r} has "
                             f"{i.mesh.vertex_count} vertices: connect the targets of the same mesh")
        if len(weights) != len(targets):
            raise ValueError(f"{len(weights)} weights for {len(targets)} targets: connect the weights "
                             f"of the same mesh")
        if not weights.any():
            return {"out": i.mesh}
        return {"out": i.mesh.with_points(frozen(i.mesh.points + np.tensordot(weights, targets, axes=1)))}


@register_node("usd_mesh", version=2)
class UsdMesh(Node):
    """A skinned mesh of a UsdSkel character at its bind pose, with its binding."""

    path = In(FilePath, doc="The .usd/.usda/.usdc file (relative to the rig file).")
    name = In(str | int, default="", doc="The mesh prim's name, path or index; empty for the first skinned mesh.")
    mesh = Out(Mesh, doc="The mesh at its bind pose in world space (geomBindTransform and the skeleton's transform applied).")
    binding = Out(Binding, doc="Joints, inverse bind matrices, joint indices and weights.")
    skeleton = Out(Skeleton, doc="The bound Skeleton's joints (joint paths as names) at rest, with their bind pose "
                                 "(skel:bindTransforms in world space).")
    method = Out(Method, doc="The mesh's skel:skinningMethod, connectable to skin.method.")

    def compute(self, i):
        document = _usd(i)
        mesh, binding, method = document.mesh_and_binding(i.name)
        skel_path = document.skeleton_path(i.name)
        skeleton = document.skeleton(skel_path)
        skeleton = Skeleton(skeleton.names, skeleton.parents, skeleton.rest_local, document.bind_matrices(skel_path))
        return {"mesh": mesh, "binding": binding, "method": method, "skeleton": skeleton}

    @classmethod
    def inspect(cls, i, upstream, rig):
        found, document, skinned = _opened_and_found(i, _usd, "name", lambda document, name: document.find(name))
        if skinned is None:
            return found
        read = _looked_up("path", found, document.mesh_and_binding, i.name)  # reads and checks the data
        if read is not None:
            found.facts["mesh"] = found.facts["binding"] = {"vertex_count": read[0].vertex_count}
            found.facts["skeleton"] = {"names": document.joint_names(skinned.skel_path)}
        return found


@register_node("usd_animation", version=2)
class UsdAnimation(Node):
    """World matrices of a UsdSkel skeleton's joints at the current time (its SkelAnimation)."""

    time_dependent = True

    path = In(FilePath, doc="The .usd/.usda/.usdc file (relative to the rig file).")
    name = In(str | int, default="", doc="The skinned mesh whose skeleton to pose (as usd_mesh.name).")
    offset = In(float, default=0.0, doc="Seconds added to the rig's time before sampling (clamped to the stage's range).")
    pose = Out(Pose, doc="World matrices of the skeleton's joints, in its joint order, carrying their bind pose.")

    def compute(self, i):
        document = _usd(i)
        skel_path = document.skeleton_path(i.name)
        pose = document.pose(skel_path, i.context.time + i.offset)
        return {"pose": Pose(pose.names, pose.matrices, document.bind_matrices(skel_path))}

    @classmethod
    def inspect(cls, i, upstream, rig):
        found, document, skinned = _opened_and_found(i, _usd, "name", lambda document, name: document.find(name))
        if skinned is None:
            return found
        start, end = document.time_range()
        seconds = (start / document.fps, end / document.fps)
        found.facts["pose"] = {"names": document.joint_names(skinned.skel_path), "seconds": seconds}
        _seconds_warning(found, rig, seconds, i.offset, f"the animation of {document.path.name}")
        return found


@register_node("mesh_file", version=1)
class MeshFile(Node):
    """A static mesh from a file: OBJ, glTF (its first mesh, placed by its node) or USD (its first Mesh)."""

    path = In(FilePath, doc="The .obj, .glb/.gltf or .usd/.usda/.usdc file (relative to the rig file).")
    mesh = Out(Mesh, doc="The mesh, in world space.")

    def compute(self, i):
        suffix = Path(i.path).suffix.lower()
        if suffix == ".obj":
            return {"mesh": read_obj(i.path)}
        if suffix in (".glb", ".gltf"):
            document = _gltf(i)
            index = document.find_mesh(None)
            mesh = document.mesh(index)
            nodes = [n for n, node in enumerate(document.document.nodes or []) if node.mesh == index]
            if nodes and not document.instances_of(index):
                world = document.rest_world[document.order_of[nodes[0]]]
                mesh = mesh.with_points(mesh.points @ world[:3, :3].T + world[:3, 3])
            return {"mesh": mesh}
        if suffix in (".usd", ".usda", ".usdc"):
            return {"mesh": read_usd_mesh(i.path)}
        raise ValueError(f"{i.path}: unknown mesh format {suffix!r} (known: .obj, .glb, .gltf, .usd, .usda, .usdc)")


def _check_keys(keys) -> str | None:
    for joint, channels in keys.items():
        if not isinstance(channels, dict):
            return f"{joint}: expected {{rotate: [[frame, [x, y, z]], ...], translate: [...]}}"
        for channel, entries in channels.items():
            if channel not in ("rotate", "translate"):
                return f"{joint}.{channel}: unknown channel (use rotate or translate)"
            if not entries:
                return f"{joint}.{channel}: needs at least one key"
            frames = []
            for entry in entries:
                if (not isinstance(entry, (list, tuple)) or len(entry) != 2
                        or not isinstance(entry[1], (list, tuple)) or len(entry[1]) != 3):
                    return f"{joint}.{channel}: each key is [frame, [x, y, z]], got {entry!r}"
                try:
                    frames.append(float(entry[0]))
                    values = [float(v) for v in entry[1]]
                except (TypeError, ValueError):
                    return f"{joint}.{channel}: key {entry!r} is not numbers"
                if not np.all(np.isfinite(values + frames[-1:])):
                    return f"{joint}.{channel}: key {entry!r} is not finite"
            if any(b <= a for a, b in zip(frames, frames[1:])):
                return f"{joint}.{channel}: key frames must increase, got {frames}"
    return None


def _check_vectors(values) -> str | None:
    for joint, vector in values.items():
        if len(vector) != 3:
            return f"{joint}: expected [x, y, z], got {vector!r}"
    return None


@register_node("pose", version=2)
class PoseNode(Node):
    """A hand-made pose of a skeleton: per-joint Euler rotations and translations, keyframed.

    A joint's local transform is ``Translate(t) @ rest_local @ Rotate(r)``: the rotation turns
    the joint about its own rest axes at its pivot, the translation moves it in its parent's
    space. ``t`` and ``r`` are the static ``translations``/``rotations`` plus the keyed values.
    """

    time_dependent = True

    skeleton = In(Skeleton, doc="The skeleton to pose (from gltf_mesh.skeleton, usd_mesh.skeleton or a procedural rig).")
    rotations = In(dict[str, list[float]], default={}, check=_check_vectors,
                   doc="Joint name -> [x, y, z] Euler degrees, held at every frame.")
    translations = In(dict[str, list[float]], default={}, check=_check_vectors,
                      doc="Joint name -> [x, y, z] offset in the parent's space, held at every frame.")
    keyframes = In(dict[str, dict[str, list]], default={}, check=_check_keys,
              doc="Joint name -> {rotate: [[frame, [x, y, z]], ...], translate: [[frame, [x, y, z]], ...]}, "
                  "added to the static values.")
    interpolation = In(Literal["linear", "smooth", "step"], default="smooth",
                       doc="Between keys: linear, smooth (monotone cubic, never overshooting the keys, easing in and "
                           "out at the first and last key; the same as keyframed params) or step.")
    rotate_order = In(Literal["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"], default="xyz",
                      doc="Order the Euler axes apply in (xyz: about X first).")
    pose = Out(Pose, doc="World matrices of every joint of the skeleton, carrying the skeleton's bind pose.")

    def compute(self, i):
        skeleton = i.skeleton
        count = len(skeleton.names)
        # bind-time: the joints' order and bind pose, the static values and the parsed keys
        levels, bind = i.memo("hierarchy", lambda: self._hierarchy(skeleton), "skeleton")
        static, keys = i.memo("keys", lambda: self._keys(skeleton, i), "skeleton", "rotations", "translations",
                              "keyframes")
        euler, offset = static[0].copy(), static[1].copy()
        for k, rotate, frames, values, slopes in keys:
            (euler if rotate else offset)[k] += interpolate(frames, values, i.context.frame, i.interpolation,
                                                            slopes if i.interpolation == "smooth" else None)
        rotate = np.tile(np.eye(4), (count, 1, 1))
        turned = np.flatnonzero(euler.any(axis=1))  # the others keep the identity, exactly as at zero angles
        if len(turned):
            rotate[turned, :3, :3] = quat_to_matrix(euler_to_quat(euler[turned], i.rotate_order))
        local = skeleton.rest_local @ rotate
        local[:, :3, 3] += offset
        return {"pose": Pose(skeleton.names, frozen(world_matrices(local, skeleton.parents, levels)), bind)}

    @staticmethod
    def _hierarchy(skeleton):
        """The skeleton's depth levels and its bind pose (the rest pose's world matrices when it
        has none)."""
        levels = hierarchy_levels(skeleton.parents)
        bind = skeleton.bind_matrices
        if bind is None:  # bound at rest
            bind = frozen(world_matrices(skeleton.rest_local, skeleton.parents, levels))
        return levels, bind

    def _keys(self, skeleton, i):
        """The static ``(euler, offset)`` (#J by 3 each) and, per keyed channel, ``(joint,
        rotate?, frames, values, smooth slopes)``."""
        lookup = {name: k for k, name in enumerate(skeleton.names)}
        euler = np.zeros((len(skeleton.names), 3))
        offset = np.zeros((len(skeleton.names), 3))
        for values, target in ((i.rotations, euler), (i.translations, offset)):
            for joint, vector in values.items():
                target[self._joint(lookup, joint)] += vector
        keys = []
        for joint, channels in i.keyframes.items():
            k = self._joint(lookup, joint)
            for channel, entries in channels.items():
                frames = readonly(np.array([float(e[0]) for e in entries]))
                values = readonly(np.array([[float(v) for v in e[1]] for e in entries]).reshape(len(entries), -1))
                keys.append((k, channel == "rotate", frames, values, readonly(smooth_slopes(frames, values))))
        return (readonly(euler), readonly(offset)), tuple(keys)

    @classmethod
    def inspect(cls, i, upstream, rig):
        names = (upstream.get("skeleton") or {}).get("names")
        if names is None:
            return None
        found = Inspection(facts={"pose": {"names": tuple(names), "seconds": None}})
        for plug in ("rotations", "translations", "keyframes"):
            for joint in i.get(plug) or {}:
                if joint not in names:
                    found.problems.append((plug, unknown_name_message("the skeleton has no joint", joint, names)))
        return found

    def _joint(self, lookup, joint):
        try:
            return lookup[joint]
        except KeyError:
            raise ValueError(unknown_name_message("the skeleton has no joint", joint, lookup)) from None

    @classmethod
    def check(cls, values):
        problems = []
        for plug in ("rotations", "translations"):
            message = _check_vectors(values.get(plug) or {})
            if message:
                problems.append((plug, message))
        message = _check_keys(values.get("keyframes") or {})
        if message:
            problems.append(("keyframes", message))
        return problems


#: From this many vertices the skin node uses numba's threads when ``parallel`` is on.
PARALLEL_VERTICES = 20_000


@register_node("skin", version=3)
class Skin(Deformer):
    """Skin a mesh by its binding to a pose: linear blend, dual quaternion or offset curve skinning.

    Dual quaternions follow UsdSkel: each joint's skinning matrix is split ``A = R S`` (right
    polar decomposition); the stretches ``S`` (scale, shear) blend linearly and apply first, the
    rigid parts blend as dual quaternions flipped to the hemisphere of the vertex's
    largest-weight joint. Offset curve skinning (``../shared/design/PEERS.md``) moves each vertex
    with a curve through its bending joint, its parent and its child, carrying its bind offset by
    the blended joint rotations; it binds on the skin's input mesh (once: the engine keeps it
    while the binding and the mesh are unchanged), or takes the bind of an ``offset_curve_bind``
    node connected as the binding (to bind on another reference).
    """

    binding = In(Binding, doc="How the mesh is bound (gltf_mesh.binding, usd_mesh.binding).")
    pose = In(Pose, doc="World matrices the binding's joint_nodes index (gltf_animation.pose, pose.pose).")
    method = In(Method, default="linear",
                doc="linear (LBS), dual_quaternion (DQS: no candy-wrapper collapse under twist) or offset_curve "
                    "(offsets carried along joint-chain curves; the binding needs its joints' parents).")
    parallel = In(bool, default=True,
                  doc="Skin big meshes (20,000 vertices and more) on every numba thread; smaller ones "
                      "always run on one, where threads cost more than they give.")

    @classmethod
    def inspect(cls, i, upstream, rig):
        mesh = (upstream.get("mesh") or {}).get("vertex_count")
        bound = (upstream.get("binding") or {}).get("vertex_count")
        found = Inspection(facts={"out": upstream["mesh"]} if "mesh" in upstream else {})
        if mesh is not None and bound is not None and mesh != bound:
            found.problems.append(("binding", f"the binding has weights for {bound} vertices but the mesh has {mesh}: "
                                              f"connect the binding of the same mesh"))
        return found

    def deform(self, i):
        mesh, binding = i.mesh, i.binding
        if len(binding.weights) != mesh.vertex_count:
            raise ValueError(
                f"the binding of {binding.mesh_name!r} has weights for {len(binding.weights)} "
                f"vertices but mesh {mesh.name!r} has {mesh.vertex_count}: connect the binding of the same mesh"
            )
        if i.method == "offset_curve" and not isinstance(binding, OffsetCurveBinding):
            # bound on this skin's input mesh, once per (binding, mesh) content: bind-time work
            binding = i.memo("offset_curve_binding",
                             lambda: bind_offset_curve(binding, mesh.points, where="binding: "),
                             "binding", "mesh")
        matrices = skinning_matrices(i.pose.matrices, binding.joint_nodes, binding.inverse_bind)
        parallel = i.parallel and mesh.vertex_count >= PARALLEL_VERTICES
        if i.method == "offset_curve":
            # the layout of the DQS-skinned vertices' influences: bind-time work
            # (a binding made here from the mesh changes with the mesh; a connected one does not)
            layout = i.memo("unchained_layout", lambda: influence_layout(*binding.unchained_influences),
                            *(("binding",) if isinstance(i.binding, OffsetCurveBinding) else ("binding", "mesh")))
            points = skin_points_offset_curve(mesh.points, matrices, binding, parallel=parallel,
                                              unchained_layout=layout)
        else:
            skin = skin_points_dqs if i.method == "dual_quaternion" else skin_points_lbs
            # The binding's influences grouped by joints for the kernels: bind-time work.
            layout = i.memo("influence_layout", lambda: influence_layout(binding.indices, binding.weights),
                            "binding")
            # and a bind mesh's points in the layout's order (cheap, so not kept on disk), used
            # with the very points they were taken from; a mesh that changes every frame is
            # gathered by the kernels instead
            ordered = None
            if not (i.varies("mesh") or i.varies("binding")):
                # named after the array too, so the same content read again gets its own entry
                # (an id can be reused once an array is gone: hence the identity check)
                source, ordered = i.memo(f"ordered_points {id(mesh.points)}",
                                         lambda: (mesh.points, ordered_points(mesh.points, layout)),
                                         "binding", "mesh", persist=False)
                if source is not mesh.points:
                    ordered = None
            # (taken from these very points, read-only: not compared with them again each frame)
            points = skin(mesh.points, matrices, binding.indices, binding.weights, parallel=parallel,
                          layout=layout, ordered=ordered, ordered_from_these=ordered is not None)
        return {"out": mesh.with_points(frozen(points))}
