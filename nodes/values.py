"""Value types of the node library: curves, skin bindings, skeletons and poses.

All are frozen, with read-only arrays; build new ones with ``with_points(...)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigraph.values import readonly


@dataclass(frozen=True, eq=False)
class Curve:
    """A curve given by control points.

    - ``points``: #P by 3 control points (world space unless a node says otherwise).
    - ``degree``: 1 (a polyline through the points) or 3 (a cubic B-spline with clamped,
      uniform knots: it starts at the first point and ends at the last). Parameter ``u`` in [0, 1].
    """

    points: np.ndarray
    degree: int = 3

    def __post_init__(self):
        points = readonly(self.points, np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"curve points must be #P by 3, got shape {points.shape}")
        if self.degree not in (1, 3):
            raise ValueError(f"curve degree must be 1 or 3, got {self.degree}")
        if len(points) < self.degree + 1:
            raise ValueError(f"a degree-{self.degree} curve needs at least {self.degree + 1} points, got {len(points)}")
        object.__setattr__(self, "points", points)

    def with_points(self, points) -> "Curve":
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise ValueError(f"new curve points have shape {points.shape}, expected {self.points.shape}")
        return Curve(points, self.degree)

    def sample(self, count: int = 64):
        """#count by 3 points of the curve at evenly spaced parameters (for drawing and export)."""
        from .algo.curve import evaluate

        return evaluate(self, np.linspace(0.0, 1.0, int(count)))

    def __repr__(self):
        return f"Curve(degree {self.degree}, {len(self.points)} points)"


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
