"""Value types of the node library: skin bindings, skeletons and poses (curves and meshes are
the core's: :class:`rigraph.values.Curve`, re-exported here).

All are frozen, with read-only arrays; build new ones with ``with_points(...)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigraph.values import Curve, readonly  # noqa: F401  (Curve lives in the core; re-exported)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in its rest pose.

    - ``names``: #J joint names; ``parents``: #J parent indices (-1 for a root), parents first.
    - ``rest_local``: #J by 4 by 4 rest transforms relative to the parent (column vectors:
      ``p_world = M @ p``).
    """

    names: tuple
    parents: np.ndarray
    rest_local: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", readonly(self.parents, np.int64))
        object.__setattr__(self, "rest_local", readonly(self.rest_local, np.float64))


@dataclass(frozen=True, eq=False)
class Pose:
    """World transforms of every node of a skeleton or scene at one time.

    - ``names``: #N node names; ``matrices``: #N by 4 by 4 world matrices (column vectors).
    """

    names: tuple
    matrices: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "matrices", readonly(self.matrices, np.float64))


@dataclass(frozen=True, eq=False)
class Binding:
    """How a mesh is bound to joints (a skin).

    - ``joint_names``: #J names; ``joint_nodes``: #J indices into ``Pose.matrices``.
    - ``inverse_bind``: #J by 4 by 4 inverse bind matrices (world to joint space at bind time).
    - ``indices``: #V by N joint indices (into the #J joints); ``weights``: #V by N weights
      summing to 1 per vertex.
    - ``mesh_name``: the bound mesh, for messages.
    """

    joint_names: tuple
    joint_nodes: np.ndarray
    inverse_bind: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    mesh_name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "joint_nodes", readonly(self.joint_nodes, np.int64))
        object.__setattr__(self, "inverse_bind", readonly(self.inverse_bind, np.float64))
        object.__setattr__(self, "indices", readonly(self.indices, np.int64))
        object.__setattr__(self, "weights", readonly(self.weights, np.float64))
