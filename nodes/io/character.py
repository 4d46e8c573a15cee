"""A rig's mesh outputs as skinned characters with baked morph targets, for exporters that
write skins (glTF, UsdSkel).

An exporter opens a :class:`BakeRecorder` with the rig, feeds it each frame's outputs as the run
computes them, and calls :meth:`BakeRecorder.finish` at the end, which fits the morph targets
(:mod:`nodes.algo.bake`) and returns one :class:`BakedMesh` per Mesh-valued output.

How an output is read from the rig: its plug is traced upstream through the ``mesh`` inputs of
the deformers that made it (every entry of its stack, composites included) to the mesh they all
started from (the stack's source: the bind mesh), noting the last ``skin`` node on the way. That
skin's ``binding`` (pulled once, at the first frame) and ``pose`` (pulled every frame: the rig
has just computed it, so this is a cache hit) give the engine's skinning; its joint hierarchy
is the ``skeleton`` output of the node that gave the binding (``gltf_mesh``, ``usd_mesh``, the
procedural characters), or the ``skeleton`` input of the node that gave the pose, whichever
names the pose's nodes; without one the joints are written as roots in world space. Everything
else the stack does (resculptors, other deformers, DQS minus LBS) is the bake's correction.
An output without a skin upstream (or a run without a rig) is baked as morph targets on its
bind mesh alone (its first frame's mesh when it has no upstream source).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigraph.graph import split_plug
from rigraph.values import Mesh

from ..algo.bake import (MorphFit, bind_space_corrections, blend_skinning_matrices, fit_deltas,
                         fit_morph_targets, morphed_points)
from ..algo.normals import normal_groups, vertex_normals
from ..algo.skinning import skinning_matrices
from ..values import Binding, Skeleton

#: Morph targets baked when none are asked for (``--bake-targets``).
DEFAULT_TARGETS = 8


@dataclass(frozen=True, eq=False)
class Joints:
    """The joint hierarchy a skinned output is exported with (#H nodes, parents first).

    - ``names``: #H node names; ``parents``: #H parent rows (-1 for a root).
    - ``pose_rows``: #H rows of each node in the rig's Pose matrices.
    - ``skin_rows``: #J row (into the #H) of each joint of the binding, in the binding's order.
    """

    names: tuple
    parents: np.ndarray
    pose_rows: np.ndarray
    skin_rows: np.ndarray

    def local_matrices(self, pose_matrices) -> np.ndarray:
        """#H by 4 by 4 local transforms (relative to the parent; world for a root) from the
        #N by 4 by 4 world matrices of a Pose."""
        world = np.asarray(pose_matrices, dtype=np.float64)[self.pose_rows]
        local = world.copy()
        child = self.parents >= 0
        local[child] = np.linalg.inv(world[self.parents[child]]) @ world[child]
        return local


@dataclass(frozen=True, eq=False)
class BakedMesh:
    """One Mesh output baked for an engine.

    - ``name``: the rig output's name; ``mesh``: the bind mesh (its primvars ``st`` and
      ``normals`` and metadata are the source's).
    - ``binding``, ``joints``: the skin (None for a morph-only output); ``local``: #F by #H by 4
      by 4 local joint transforms per frame.
    - ``frames``: #F frames; ``fit``: the morph targets and per-frame weights.
    - ``normals``: #V by 3 base normals (the source's, else computed on the bind mesh);
      ``normal_deltas``: #K by #V by 3 (how each target turns the normals).
    """

    name: str
    mesh: Mesh
    binding: Binding | None
    joints: Joints | None
    local: np.ndarray | None
    frames: np.ndarray
    fit: MorphFit
    normals: np.ndarray
    normal_deltas: np.ndarray


def trace_mesh_output(graph, plug: str) -> tuple[str, str | None]:
    """(the plug of the mesh the deformers of ``plug`` started from, the last skin node on the
    way or None), walking ``mesh`` inputs upstream."""
    node, _ = split_plug(plug)
    source, skin = plug, None
    seen = set()
    while node not in seen:
        seen.add(node)
        instance = graph.node(node)
        if skin is None and instance.type_name == "skin":
            skin = node
        upstream = graph.source(f"{node}.mesh") if "mesh" in type(instance).inputs else None
        if upstream is None:
            break
        source = upstream
        node = split_plug(upstream)[0]
    return source, skin


def bind_mesh(rig, output: str, value: Mesh, frame: float) -> Mesh:
    """The mesh rig output ``output`` was deformed from (traced as above, pulled at ``frame``:
    its bind mesh), or ``value`` itself without a rig or when the two differ in vertex count."""
    if rig is None or output not in rig.outputs:
        return value
    source, _ = trace_mesh_output(rig.graph, rig.outputs[output])
    bind = rig.graph.pull(source, float(frame))
    return bind if isinstance(bind, Mesh) and bind.vertex_count == value.vertex_count else value


def _skeleton_for(graph, skin: str, pose_names, frame) -> Skeleton | None:
    candidates = []
    binding_node = split_plug(graph.source(f"{skin}.binding"))[0]
    if "skeleton" in type(graph.node(binding_node)).outputs:
        candidates.append(f"{binding_node}.skeleton")
    pose_node = split_plug(graph.source(f"{skin}.pose"))[0]
    if "skeleton" in type(graph.node(pose_node)).inputs and graph.source(f"{pose_node}.skeleton"):
        candidates.append(graph.source(f"{pose_node}.skeleton"))
    for plug in candidates:
        skeleton = graph.pull(plug, frame)
        if isinstance(skeleton, Skeleton) and tuple(skeleton.names) == tuple(pose_names):
            return skeleton
    return None


def joint_hierarchy(binding: Binding, pose_names, skeleton: Skeleton | None) -> Joints:
    """The binding's joints and their ancestors in ``skeleton`` (parents first); without a
    skeleton, the binding's joints alone, as roots."""
    joint_nodes = np.asarray(binding.joint_nodes, dtype=np.int64)
    if skeleton is None:
        rows = np.unique(joint_nodes)
        parents = np.full(len(rows), -1, dtype=np.int64)
    else:
        keep = np.zeros(len(skeleton.names), bool)
        for node in joint_nodes:
            while node >= 0 and not keep[node]:
                keep[node] = True
                node = skeleton.parents[node]
        rows = np.flatnonzero(keep)                    # the skeleton is parents first
        position = np.full(len(skeleton.names), -1, dtype=np.int64)
        position[rows] = np.arange(len(rows))
        parents = np.where(skeleton.parents[rows] >= 0, position[np.maximum(skeleton.parents[rows], 0)], -1)
    position = {int(node): k for k, node in enumerate(rows)}
    return Joints(tuple(str(pose_names[r]) for r in rows), parents, rows,
                  np.array([position[int(n)] for n in joint_nodes], dtype=np.int64))


class _Output:
    """What the recorder keeps for one Mesh output."""

    def __init__(self, name, bind: Mesh, pose_plug, binding, joints):
        self.name, self.bind, self.binding, self.joints = name, bind, binding, joints
        self.pose_plug = pose_plug
        self.corrections: list[np.ndarray] = []        # float32 #V by 3 per frame
        self.local: list[np.ndarray] = []


class BakeRecorder:
    """Collects the per-frame data of every Mesh output of a run, then fits the bake.

    ``rig``: the :class:`~rigraph.rig.Rig` (or None: every output is morph-only on its first
    frame); ``frames``: the frames the run will write; ``targets``: #K, between 1 and #frames
    (None: ``DEFAULT_TARGETS``, or one per frame for a shorter run).
    """

    def __init__(self, rig, frames, targets: int | None = None):
        self.rig = rig
        self.frames = [float(f) for f in frames]
        self.targets = min(DEFAULT_TARGETS, len(self.frames)) if targets is None else int(targets)
        if not 1 <= self.targets <= len(self.frames):
            raise ValueError(f"cannot bake {self.targets} morph targets from {len(self.frames)} frames: give between "
                             f"1 and {len(self.frames)} (more targets than frames fit nothing more)")
        self.outputs: dict[str, _Output] | None = None
        self.recorded: list[float] = []

    def _open(self, outputs):
        self.outputs = {}
        for name, value in outputs.items():
            if not isinstance(value, Mesh):
                continue
            bind, pose_plug, binding, joints = value, None, None, None
            if self.rig is not None and name in self.rig.outputs:
                graph, first = self.rig.graph, self.frames[0]
                source, skin = trace_mesh_output(graph, self.rig.outputs[name])
                bind = graph.pull(source, first)
                if skin is not None:
                    pose_plug = graph.source(f"{skin}.pose")
                    binding = graph.pull(graph.source(f"{skin}.binding"), first)
                    pose = graph.pull(pose_plug, first)
                    joints = joint_hierarchy(binding, pose.names, _skeleton_for(graph, skin, pose.names, first))
            if bind.vertex_count != value.vertex_count:
                raise ValueError(f"output {name!r} has {value.vertex_count} vertices but the mesh it was deformed "
                                 f"from has {bind.vertex_count}: cannot bake it onto that mesh")
            self.outputs[name] = _Output(name, bind, pose_plug, binding, joints)

    def record(self, frame, outputs) -> None:
        """Keep what the fit needs of one frame's ``outputs``: each Mesh output's bind-space
        correction (float32) and its joints' local transforms."""
        if self.outputs is None:
            self._open(outputs)
        for name, kept in self.outputs.items():
            points = outputs[name].points
            if kept.binding is None:
                kept.corrections.append((points - kept.bind.points).astype(np.float32))
                continue
            pose = self.rig.graph.pull(kept.pose_plug, float(frame))
            matrices = skinning_matrices(pose.matrices, kept.binding.joint_nodes, kept.binding.inverse_bind)
            blended = blend_skinning_matrices(matrices, kept.binding.indices, kept.binding.weights)
            kept.corrections.append(bind_space_corrections(points, kept.bind.points, blended).astype(np.float32))
            kept.local.append(kept.joints.local_matrices(pose.matrices))
        self.recorded.append(float(frame))

    def finish(self) -> list[BakedMesh]:
        """Fit every output's morph targets and normals; one :class:`BakedMesh` per Mesh output."""
        if self.outputs is None:
            raise ValueError("no frame was evaluated: nothing to write")
        if not self.outputs:
            raise ValueError("the rig has no mesh output to bake")
        if len(self.recorded) < self.targets:
            raise ValueError(f"{self.targets} morph targets need at least as many frames; {len(self.recorded)} were "
                             f"evaluated")
        baked = []
        for kept in self.outputs.values():
            fit = fit_morph_targets(np.stack(kept.corrections), self.targets)
            kept.corrections = []
            bind = kept.bind
            groups = normal_groups(bind.points, bind.faces, bind.primvars.get("normals"))
            computed = vertex_normals(bind.points, bind.faces, groups)
            base = np.asarray(bind.primvars["normals"], dtype=np.float64) if "normals" in bind.primvars else computed
            deltas = fit_deltas((vertex_normals(morphed_points(bind.points, fit.targets, fit.weights[f]), bind.faces,
                                                groups) - computed for f in range(len(self.recorded))), fit.weights)
            local = np.stack(kept.local) if kept.local else None
            baked.append(BakedMesh(kept.name, bind, kept.binding, kept.joints, local, np.array(self.recorded), fit,
                                   base, deltas))
        return baked
