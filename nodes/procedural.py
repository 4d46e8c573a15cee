"""Procedural character parts: a mesh bound to a joint chain, made from a few sizes.

The sizes are bind-time values, so they are not animatable: a part is built once per rig.

Each node outputs the bind ``mesh`` (world space, Y up, front +Z), its ``skeleton`` (joints with
identity rest orientations, so joint-local axes are the world axes at rest) and the ``binding``
of the mesh to it (``joint_nodes`` index the skeleton's joints in order, so a ``pose`` of that
skeleton drives a ``skin``), plus curves lying on the surface where a resculptor is useful. The
skin weights are the smooth, automatic kind that creases under linear blend skinning: what the
showcase rigs correct with resculptors. The geometry is in :mod:`nodes.algo.procedural`.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from rigraph.node import Node
from rigraph.plugs import In, Out
from rigraph.registry import register_node
from rigraph.values import Mesh

from .algo import procedural
from .values import Binding, Curve, Skeleton


def part_outputs(part: procedural.Part, name: str) -> dict:
    """The ``mesh``, ``skeleton`` and ``binding`` outputs of a procedural part, plus one
    ``<curve>_curve`` output per curve of the part (cubic curves through its control points)."""
    mesh = Mesh(part.points, part.faces, name=name)
    skeleton = Skeleton(part.names, part.parents, part.rest_local, part.rest_world)  # bound at rest
    binding = Binding(
        joint_names=part.names,
        joint_nodes=np.arange(len(part.names)),
        inverse_bind=np.linalg.inv(part.rest_world),
        indices=part.indices,
        weights=part.weights,
        mesh_name=name,
        parents=part.parents,
    )
    outputs = {"mesh": mesh, "skeleton": skeleton, "binding": binding}
    outputs.update({f"{curve}_curve": Curve(points, degree=3) for curve, points in part.curves.items()})
    return outputs


_MESH = "The part's closed triangle mesh in its bind pose, in world space (Y up, front +Z)."
_SKELETON = "The joint chain in its rest pose (identity orientations; the root first)."
_BINDING = ("The skin binding of the mesh to the skeleton's joints, in the skeleton's order, "
            "with smooth automatic weights (up to 4 per vertex).")
_RINGS = "Rings of vertices along the part (more: a smoother bend)."
_SEGMENTS = "Vertices around each ring."


@register_node("capsule_character", version=2)
class CapsuleCharacter(Node):
    """A capsule (a tube with round caps) on a chain of evenly spaced joints: the simplest part
    that shows linear blend skinning's creasing when a joint bends."""

    uses_name = True  # the mesh is named after the node

    radius = In(float, default=0.1, animatable=False, gt=0.0, doc="Radius of the tube and its caps.")
    length = In(float, default=1.0, animatable=False, gt=0.0, doc="Length of the tube between the caps' centres.")
    joints = In(int, default=2, animatable=False, ge=1, le=64,
                doc="Joints joint_0, joint_1, ... evenly spaced from the base, length / joints apart.")
    axis = In(Literal["x", "y", "z"], default="y", doc="The axis the tube runs along from the origin.")
    blend = In(float, default=0.5, animatable=False, gt=0.0, le=1.0,
               doc="Width of the weight blend across each joint, as a fraction of the spacing.")
    rings = In(int, default=48, animatable=False, ge=4, le=2000, doc=_RINGS)
    segments = In(int, default=32, animatable=False, ge=6, le=2000, doc=_SEGMENTS)
    mesh = Out(Mesh, doc=_MESH)
    skeleton = Out(Skeleton, doc=_SKELETON)
    binding = Out(Binding, doc=_BINDING)
    axis_curve = Out(Curve, doc="The tube's centre line, base to tip (for a Euclidean-distance resculptor).")

    def compute(self, i):
        part = procedural.capsule(i.radius, i.length, i.joints, i.rings, i.segments, i.blend, i.axis)
        return part_outputs(part, self.name)


@register_node("arm_character", version=2)
class ArmCharacter(Node):
    """A straight arm along +X (shoulder at the origin, then elbow and wrist) with a tapering
    upper arm and forearm and a rounded hand. Bending the elbow by +angle about Z raises the
    forearm, creasing the inside of the elbow and stretching its back under LBS."""

    uses_name = True  # the mesh is named after the node

    radius = In(float, default=0.08, animatable=False, gt=0.0,
                doc="Radius of the upper arm near the shoulder; the rest scales with it.")
    upper_length = In(float, default=0.3, animatable=False, gt=0.0, doc="Shoulder to elbow.")
    forearm_length = In(float, default=0.26, animatable=False, gt=0.0, doc="Elbow to wrist.")
    blend = In(float, default=0.6, animatable=False, gt=0.0, le=1.0,
               doc="Width of the weight blend across the elbow and the wrist, as a fraction of the shorter bone.")
    rings = In(int, default=72, animatable=False, ge=4, le=2000, doc=_RINGS)
    segments = In(int, default=32, animatable=False, ge=6, le=2000, doc=_SEGMENTS)
    mesh = Out(Mesh, doc=_MESH)
    skeleton = Out(Skeleton, doc="The joints shoulder, elbow, wrist in their rest pose (identity orientations).")
    binding = Out(Binding, doc=_BINDING)
    bicep_curve = Out(Curve, doc="A curve along the top (+Y) of the upper arm, on the surface: for a bicep bulge.")
    elbow_curve = Out(Curve, doc="A curve along the back (-Y) of the arm from mid upper arm to mid forearm, "
                                 "on the surface: for skin sliding over the elbow.")
    axis_curve = Out(Curve, doc="The arm's centre line, shoulder to wrist.")

    def compute(self, i):
        part = procedural.arm(i.radius, i.upper_length, i.forearm_length, i.rings, i.segments, i.blend)
        return part_outputs(part, self.name)


@register_node("head_character", version=2)
class HeadCharacter(Node):
    """A bust: shoulders, a neck rising from y = 0, and a head with a jaw and a nose (+Z) on the
    chain torso, neck_0 ... neck_{n-1}, head. Tilting the head by +angle about X nods it forward
    and compresses the front of the neck; turning it about Y twists the neck."""

    uses_name = True  # the mesh is named after the node

    neck_radius = In(float, default=0.09, animatable=False, gt=0.0, doc="Radius of the neck.")
    neck_length = In(float, default=0.3, animatable=False, gt=0.0,
                     doc="Height of the neck, from the shoulders' top to under the skull.")
    head_size = In(float, default=0.3, animatable=False, gt=0.0, doc="Height of the head, chin to crown.")
    neck_joints = In(int, default=2, animatable=False, ge=1, le=16,
                     doc="Joints along the neck, between the torso and the head.")
    shoulder_width = In(float, default=2.2, animatable=False, gt=0.0, doc="Width of the torso over its depth.")
    blend = In(float, default=0.9, animatable=False, gt=0.0, le=1.0,
               doc="Width of the weight blend across each neck joint and the head, as a fraction of the neck bones.")
    rings = In(int, default=96, animatable=False, ge=4, le=2000, doc=_RINGS)
    segments = In(int, default=48, animatable=False, ge=6, le=2000, doc=_SEGMENTS)
    mesh = Out(Mesh, doc=_MESH)
    skeleton = Out(Skeleton, doc="The joints torso, neck_0 ... neck_{n-1}, head in their rest pose "
                                 "(identity orientations).")
    binding = Out(Binding, doc=_BINDING)
    front_curve = Out(Curve, doc="A curve down the front of the neck, on the surface, base to chin: "
                                 "the resculptor of the talk's Figure 1.")
    back_curve = Out(Curve, doc="A curve down the back of the neck (the nape), on the surface.")
    axis_curve = Out(Curve, doc="The neck's centre line, base to skull.")

    @classmethod
    def check(cls, values):
        neck, head = values.get("neck_length"), values.get("head_size")
        if neck is not None and head is not None and neck < 0.5 * head:
            return [("neck_length", f"must be at least half of head_size ({values['head_size']}), "
                                    "or the jaw swallows the neck")]
        return []

    def compute(self, i):
        part = procedural.head_on_neck(i.neck_radius, i.neck_length, i.head_size, i.neck_joints, i.rings,
                                       i.segments, i.blend, i.shoulder_width)
        return part_outputs(part, self.name)
