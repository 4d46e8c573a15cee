"""A test node type that holds a character at its bind pose (registered on import)."""
from __future__ import annotations

from nodes.values import Pose, Skeleton
from rigraph import In, Node, Out, register_node


@register_node("test_bind_pose")
class TestBindPose(Node):
    """A skeleton's bind pose as a pose (which carries it as its bind pose too)."""

    skeleton = In(Skeleton, doc="The skeleton (gltf_mesh.skeleton, usd_mesh.skeleton...).")
    pose = Out(Pose, doc="World matrices of the skeleton's joints at its bind pose.")

    def compute(self, i):
        bind = i.skeleton.bind_pose()
        return {"pose": Pose(i.skeleton.names, bind, bind)}
