"""Offset curve skinning's bind: each vertex's joint chain, influence curve and bind offset, as
``../shared/design/PEERS.md`` pins it (after Sony Pictures Imageworks' "efficient offset curve
deformation from skeletal animation", 2008, US 8,400,455). The per-frame skinning is
:func:`nodes.algo.skinning.skin_points_offset_curve`.

Spaces: the reference points and the joints' bind positions are in the bind space of the skin's
inverse bind matrices (as for :mod:`nodes.algo.skinning`); posed results come out in world space.

- Chain of vertex ``i``: its two largest-weight joints among those with weight > 0 (ties: the
  lower joint index first). When one is the other's parent the *bending joint* ``b`` is the
  child; otherwise (or with one weighted joint) ``b`` is the largest-weight joint. ``a`` is
  ``b``'s parent and ``c`` the child of ``b`` weighted most on the vertex (or, when none is
  weighted, ``b``'s first child in the skin); without a child the chain is ``a, b``. A vertex
  whose ``b`` has no parent is skinned by DQS.
- Influence curve: the quadratic through ``a, b, c`` at parameters ``0, t, 1``,
  ``t = |b - a| / (|b - a| + |c - b|)`` at the bind pose: as a Bezier its middle control point is
  ``(b - (1 - t)^2 a - t^2 c) / (2 t (1 - t))``; a segment for ``a, b``.
- Bind: ``u_i`` the parameter of the point of the bind curve ``C0`` closest to ``p0_i`` and
  ``C0(u_i)``; the offset is ``v_i = p_i - C0(u_i)``, with ``p`` the skin's input (``p0`` at the
  reference), so corrections made below the skin are carried like LBS carries them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rigraph.values import readonly
from nodes.values import Binding, Curve

from .curve import closest_parameters, evaluate
from .skinning import compact_influences
from .wire import closest_on_curve

#: A bone shorter than this fraction of the reference's bounding-box diagonal has no direction.
ZERO_BONE = 1e-9


@dataclass(frozen=True, eq=False)
class OffsetCurveBinding(Binding):
    """A skin binding with the bind data of offset curve skinning (any skin method can use it).

    Besides :class:`~nodes.values.Binding`'s fields (``parents`` required):

    - ``chains``: #V by 3 joint indices ``a, b, c`` of each vertex's chain (``c = -1`` for a
      segment ``a, b``; ``a = -1`` for a vertex skinned by DQS).
    - ``split``: #V chord parameter ``t`` of the bending joint (0 for segments and DQS vertices).
    - ``parameters``: #V ``u_i``; ``curve_points``: #V by 3 ``C0(u_i)`` (bind space; zeros for
      DQS vertices).
    - ``chained``: #C vertices with a chain; ``unchained``: #D vertices skinned by DQS (ascending),
      and ``unchained_influences`` their joint indices and weights in compact types.
    - ``bind_positions``: #J by 3 joint positions at the bind pose (bind space).
    """

    chains: np.ndarray | None = None
    split: np.ndarray | None = None
    parameters: np.ndarray | None = None
    curve_points: np.ndarray | None = None
    chained: np.ndarray | None = None
    unchained: np.ndarray | None = None
    unchained_influences: tuple | None = None
    bind_positions: np.ndarray | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.unchained_influences is None:
            raise ValueError("OffsetCurveBinding needs unchained_influences: build it with bind_offset_curve")
        for name in ("chains", "split", "parameters", "curve_points", "chained", "unchained", "bind_positions"):
            if getattr(self, name) is None:
                raise ValueError(f"OffsetCurveBinding needs {name}: build it with bind_offset_curve")
            object.__setattr__(self, name, readonly(getattr(self, name)))

    def __repr__(self):
        return (f"OffsetCurveBinding({self.mesh_name!r}: {len(self.chained)} vertices on joint chains, "
                f"{len(self.unchained)} by DQS)")


def joint_bind_positions(inverse_bind) -> np.ndarray:
    """#J by 3 positions of the joints at the bind pose (bind space): the translations of the
    inverses of the #J by 4 by 4 inverse bind matrices."""
    return np.linalg.inv(np.asarray(inverse_bind, dtype=np.float64))[:, :3, 3]


def bezier_middle(a, b, c, t) -> np.ndarray:
    """The middle control point of the quadratic Bezier through ``a`` (u = 0), ``b`` (u = t) and
    ``c`` (u = 1): ``(b - (1 - t)^2 a - t^2 c) / (2 t (1 - t))`` (``...`` by 3; ``t`` in (0, 1))."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    return (b - (1.0 - t) ** 2 * a - t ** 2 * c) / (2.0 * t * (1.0 - t))


def _ranked_influences(indices, weights, joint_count):
    """The weighted influences of every vertex (duplicates summed), sorted by vertex, then by
    weight (largest first), then by joint (lowest first): rows, joints, weights, each #E."""
    indices = np.asarray(indices, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    rows = np.repeat(np.arange(len(indices)), indices.shape[1])
    keep = weights.ravel() > 0.0
    keys, inverse = np.unique(rows[keep] * joint_count + indices.ravel()[keep], return_inverse=True)
    sums = np.bincount(inverse.ravel(), weights.ravel()[keep])
    rows, joints = keys // joint_count, keys % joint_count
    order = np.lexsort((joints, -sums, rows))
    return rows[order], joints[order], sums[order]


def influence_chains(binding: Binding) -> np.ndarray:
    """#V by 3 chains ``a, b, c`` of the binding's vertices (see the module docstring; ``c = -1``
    for a segment, ``a = -1`` for DQS). Needs ``binding.parents``."""
    if binding.parents is None:
        raise ValueError(f"the binding of {binding.mesh_name!r} has no joint parents, which offset curve skinning "
                         f"needs: use a reader that gives them (gltf_mesh, usd_mesh, the procedural characters)")
    parents = np.asarray(binding.parents)
    joint_count = len(parents)
    vertex_count = len(binding.indices)
    rows, joints, _ = _ranked_influences(binding.indices, binding.weights, joint_count)
    if len(joints) == 0:
        return np.full((vertex_count, 3), -1, dtype=np.int64)
    starts = np.searchsorted(rows, np.arange(vertex_count))
    ends = np.searchsorted(rows, np.arange(vertex_count), side="right")
    last = len(joints) - 1
    top = np.where(ends > starts, joints[np.minimum(starts, last)], -1)
    has_two = ends > starts + 1
    second = np.where(has_two, joints[np.minimum(starts + 1, last)], -1)
    parent_of = lambda j: np.where(j >= 0, parents[np.maximum(j, 0)], -1)  # noqa: E731
    bending = np.where(has_two & (parent_of(second) == top), second, top)
    a = parent_of(bending)
    # c: the child of b weighted most on the vertex, else b's first (lowest) child in the skin.
    children = np.flatnonzero(parents >= 0)
    lowest = np.full(joint_count, joint_count)
    np.minimum.at(lowest, parents[children], children)
    first_child = np.where(lowest < joint_count, lowest, -1)
    weighted_child = np.full(vertex_count, -1)
    is_child = (parents[joints] >= 0) & (parents[joints] == bending[rows])
    if is_child.any():
        child_rows = rows[is_child]
        first = np.unique(child_rows, return_index=True)[1]  # rows are sorted by weight
        weighted_child[child_rows[first]] = joints[is_child][first]
    c = np.where(weighted_child >= 0, weighted_child, np.where(bending >= 0, first_child[np.maximum(bending, 0)], -1))
    chained = a >= 0
    return np.stack([np.where(chained, a, -1), np.where(chained, bending, -1), np.where(chained, c, -1)], axis=1)


def bind_offset_curve(binding: Binding, points, where: str = "") -> OffsetCurveBinding:
    """Bind offset curve skinning: ``binding`` (with parents) and the #V by 3 reference ``points``
    (bind space). Raises ``ValueError`` naming the joints of a zero-length bone in a chain."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) != len(binding.indices):
        raise ValueError(f"the reference mesh has {len(points)} points but the binding of {binding.mesh_name!r} has "
                         f"influences for {len(binding.indices)}: connect the mesh the binding was made for")
    chains = influence_chains(binding)
    bind_positions = joint_bind_positions(binding.inverse_bind)
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0))) if len(points) else 1.0
    chained = np.flatnonzero(chains[:, 0] >= 0)
    split = np.zeros(len(points))
    parameters = np.zeros(len(points))
    curve_points = np.zeros((len(points), 3))
    groups, members = np.unique(chains[chained], axis=0, return_inverse=True)
    members = members.ravel()
    for g, (a, b, c) in enumerate(groups):  # one curve per distinct chain (a handful per skin)
        bones = [(a, b)] + ([(b, c)] if c >= 0 else [])
        for first, second in bones:
            if np.linalg.norm(bind_positions[second] - bind_positions[first]) <= ZERO_BONE * max(diagonal, 1e-300):
                raise ValueError(f"{where}the bone from joint {binding.joint_names[first]!r} to "
                                 f"{binding.joint_names[second]!r} has zero length at the bind pose, so the "
                                 f"offset curve through them has no direction: move one of the joints, or use "
                                 f"method linear or dual_quaternion")
        vertices = chained[members == g]
        pa, pb = bind_positions[a], bind_positions[b]
        if c < 0:
            curve = Curve(np.stack([pa, pb]), degree=1)
            u, _ = closest_on_curve(curve, points[vertices])
        else:
            pc = bind_positions[c]
            t = np.linalg.norm(pb - pa) / (np.linalg.norm(pb - pa) + np.linalg.norm(pc - pb))
            split[vertices] = t
            curve = Curve(quadratic_as_cubic(pa, bezier_middle(pa, pb, pc, t), pc), degree=3)
            u, _ = closest_parameters(curve, points[vertices])
        parameters[vertices] = u
        curve_points[vertices] = evaluate(curve, u).reshape(-1, 3)
    fields = {f.name: getattr(binding, f.name) for f in dataclasses.fields(Binding)}
    unchained = np.flatnonzero(chains[:, 0] < 0)
    influences = compact_influences(binding.indices[unchained], binding.weights[unchained])
    return OffsetCurveBinding(**fields, chains=chains, split=split, parameters=parameters,
                              curve_points=curve_points, chained=chained, unchained=unchained,
                              unchained_influences=influences, bind_positions=bind_positions)


def quadratic_as_cubic(p0, p1, p2) -> np.ndarray:
    """4 by 3 control points of the cubic Bezier equal to the quadratic one ``p0, p1, p2`` (same
    curve, same parameter): a one-span cubic :class:`~nodes.values.Curve`."""
    return np.stack([p0, p0 + 2.0 / 3.0 * (p1 - p0), p2 + 2.0 / 3.0 * (p1 - p2), p2])
