"""Value types of the node library: skin bindings, skeletons and poses (curves and meshes are
the core's: :class:`rigraph.values.Curve`, re-exported here).

All are frozen, with read-only arrays; build new ones with ``with_points(...)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigraph.values import Curve, is_frozen, readonly  # noqa: F401  (Curve lives in the core; re-exported)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in its rest pose, and the pose its mesh was bound in.

    - ``names``: #J joint names; ``parents``: #J parent indices (-1 for a root), parents first.
    - ``rest_local``: #J by 4 by 4 rest transforms relative to the parent (column vectors:
      ``p_world = M @ p``).
    - ``bind_matrices``: #J by 4 by 4 world matrices of the joints at the bind pose (for a file's
      character, the inverses of the skin's inverse bind matrices), or None when the rest pose
      is the bind pose (see :meth:`bind_pose`). The two differ for many glTF characters.
    """

    names: tuple
    parents: np.ndarray
    rest_local: np.ndarray
    bind_matrices: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", readonly(self.parents, np.int64))
        object.__setattr__(self, "rest_local", readonly(self.rest_local, np.float64))
        _check_bind(self, "skeleton", self.rest_local.shape)

    def bind_pose(self) -> np.ndarray:
        """#J by 4 by 4 world matrices at the bind pose: ``bind_matrices``, or the rest pose's
        world matrices when the skeleton has none."""
        if self.bind_matrices is not None:
            return self.bind_matrices
        from .algo.keyframes import world_matrices

        return readonly(world_matrices(self.rest_local, self.parents), np.float64)


@dataclass(frozen=True, eq=False)
class Pose:
    """World transforms of every node of a skeleton or scene at one time.

    - ``names``: #N node names; ``matrices``: #N by 4 by 4 world matrices (column vectors).
    - ``bind_matrices``: #N by 4 by 4 world matrices of the same nodes at the bind pose (constant
      over time), or None when the source of the pose does not know it. Pose-space drivers
      measure from it when no rest pose is given.
    """

    names: tuple
    matrices: np.ndarray
    bind_matrices: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "matrices", readonly(self.matrices, np.float64))
        _check_bind(self, "pose", self.matrices.shape)

    @classmethod
    def made(cls, names: tuple, matrices: np.ndarray, bind_matrices: np.ndarray | None = None) -> "Pose":
        """``Pose(names, matrices, bind_matrices)`` for an animation reader's frame: where the
        names are a tuple and the arrays float64 and read-only all the way down (as the
        constructor would make them), with bind matrices of the matrices' shape, the pose holds
        them as they are without the constructor's conversions; anything else goes through it."""
        if (type(names) is tuple and type(matrices) is np.ndarray and matrices.dtype == np.float64
                and is_frozen(matrices)
                and (bind_matrices is None or (type(bind_matrices) is np.ndarray and bind_matrices.dtype == np.float64
                                               and bind_matrices.shape == matrices.shape
                                               and is_frozen(bind_matrices)))):
            pose = object.__new__(cls)
            pose.__dict__.update(names=names, matrices=matrices, bind_matrices=bind_matrices)
            return pose
        return cls(names, matrices, bind_matrices)

    def _estimated_nbytes(self, value_nbytes) -> int:
        """The cache's estimate of this pose's memory, made without walking its names (a pose
        is put every frame): 80 bytes a name, the arrays' bytes."""
        bind = self.bind_matrices
        return 192 + 80 * len(self.names) + self.matrices.nbytes + (0 if bind is None else bind.nbytes + 112)


def _check_bind(value, what: str, shape) -> None:
    if value.bind_matrices is None:
        return
    bind = readonly(value.bind_matrices, np.float64)
    if bind.shape != shape:
        raise ValueError(f"the {what}'s bind_matrices have shape {bind.shape}, its matrices {shape}: give one "
                         f"4 by 4 bind matrix per node")
    object.__setattr__(value, "bind_matrices", bind)


@dataclass(frozen=True, eq=False)
class Binding:
    """How a mesh is bound to joints (a skin).

    - ``joint_names``: #J names; ``joint_nodes``: #J indices into ``Pose.matrices``.
    - ``inverse_bind``: #J by 4 by 4 inverse bind matrices (world to joint space at bind time).
    - ``indices``: #V by N joint indices (into the #J joints); ``weights``: #V by N weights
      summing to 1 per vertex.
    - ``mesh_name``: the bound mesh, for messages.
    - ``parents``: #J index of each joint's parent among these joints (its nearest ancestor that
      is one of them; -1 for none), or None where the reader does not give them (offset curve
      skinning needs them).
    """

    joint_names: tuple
    joint_nodes: np.ndarray
    inverse_bind: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    mesh_name: str = ""
    parents: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "joint_nodes", readonly(self.joint_nodes, np.int64))
        object.__setattr__(self, "inverse_bind", readonly(self.inverse_bind, np.float64))
        object.__setattr__(self, "indices", readonly(self.indices, np.int64))
        object.__setattr__(self, "weights", readonly(self.weights, np.float64))
        if self.parents is not None:
            parents = readonly(self.parents, np.int64)
            if parents.shape != (len(self.joint_names),) or np.any(parents >= len(parents)) or np.any(parents < -1):
                raise ValueError(f"binding of {self.mesh_name!r}: parents must be #J = {len(self.joint_names)} "
                                 f"joint indices or -1, got {parents.tolist()[:8]}")
            object.__setattr__(self, "parents", parents)


def joint_parents(joint_nodes, node_parents) -> np.ndarray:
    """#J parent of each joint among a skin's joints: the nearest ancestor (through ``node_parents``,
    #N parent node indices, -1 for roots) that is itself one of the #J ``joint_nodes``; -1 for none."""
    joint_nodes = np.asarray(joint_nodes, dtype=np.int64)
    node_parents = np.asarray(node_parents, dtype=np.int64)
    joint_of = np.full(len(node_parents), -1, dtype=np.int64)
    joint_of[joint_nodes[::-1]] = np.arange(len(joint_nodes))[::-1]  # a node listed twice: its first joint
    parents = np.full(len(joint_nodes), -1, dtype=np.int64)
    ancestor = node_parents[joint_nodes]
    pending = ancestor >= 0
    while pending.any():  # one step up the hierarchy for every joint still looking
        found = pending & (joint_of[np.maximum(ancestor, 0)] >= 0)
        parents[found] = joint_of[ancestor[found]]
        pending &= ~found
        ancestor = np.where(pending, node_parents[np.maximum(ancestor, 0)], -1)
        pending &= ancestor >= 0
    return parents
