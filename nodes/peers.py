"""The resculptor's peers as deformers: wires, lattice FFD and delta mush (``../shared/design/PEERS.md``).

Each one binds on a reference mesh once and deforms every frame, so each is a pair of plain nodes,
``<peer>_bind`` (not time dependent: the engine computes it once and again only when the
reference or a bind param changes) and ``<peer>_apply`` (a deformer), and a stack entry type of the
peer's own name that expands into ``<entry>/bind`` and ``<entry>/apply``, as the resculptor's entry
does. In a rig file::

    - crease:
        type: wire                                  # or lattice, delta_mush
        inputs: {curve: push.out, base: limb.elbow_curve}
        params: {dropoff_distance: 0.1, rotation: 0}

The entry's ``reference`` input defaults to the stack's source mesh (the bind state); its params
reach the inner node that owns them (``Rig.set("crease.dropoff_distance", 0.2)`` re-binds).
Offset curve skinning is a method of the ``skin`` node; its bind is ``offset_curve_bind`` (here).
The math is in ``nodes/algo/{wire,lattice,delta_mush,offset_curve}.py``.
"""
from __future__ import annotations

import numpy as np

from rigraph.composite import Composite, Expansion, InnerNode, Links
from rigraph.node import Deformer, Node
from rigraph.plugs import In, Out
from rigraph.registry import get_node_type, register_composite, register_node
from rigraph.values import Mesh, frozen, readonly

from .algo.delta_mush import DeltaMushBinding, bind_delta_mush, deform_delta_mush
from .algo.lattice import (LatticeBinding, bind_lattice, check_offsets, control_point_count, deform_lattice,
                           flatness_problem, offsets_count_message)
from .algo.offset_curve import OffsetCurveBinding, bind_offset_curve
from .algo.wire import WireBinding, bind_wire, check_wire, deform_wire
from .values import Binding, Curve

_REFERENCE = "The reference (bind) mesh the deformer binds on, in its bind space."


def _where(node) -> str:
    entry = node.name.rsplit("/", 1)[0]
    return f"{node.type_name.rsplit('_', 1)[0]} {entry!r}"


def _same_vertices(node, binding_count: int, mesh: Mesh) -> None:
    if mesh.vertex_count != binding_count:
        raise ValueError(f"{_where(node)}: mesh {mesh.name!r} has {mesh.vertex_count} vertices but the reference "
                         f"it was bound on has {binding_count}: deform the mesh the reference is the bind state of")


# ----------------------------------------------------------------------------------------------
# Wire


@register_node("wire_bind", version=2)
class WireBind(Node):
    """Binds a wire on the reference mesh once: every vertex's exact closest point ``u_p`` on the
    base curve R and its density ``F = f(|p0 - R(u_p)| / dropoff_distance)``,
    ``f(x) = (1 - x^2)^2`` below 1 and exactly 0 beyond."""

    reference = In(Mesh, doc=_REFERENCE)
    base = In(Curve, doc="R: the base curve (the wire's bind state), in the reference's space.")
    dropoff_distance = In(float, default=1.0, gt=0.0,
                          doc="r: the distance from the base curve at which the wire's influence reaches 0 "
                              "(mesh units).")
    binding = Out(WireBinding, doc="The bind data wire_apply uses.")
    weights = Out(np.ndarray, doc="#V densities F (read-only; 0 beyond the dropoff distance), for colouring.")

    def compute(self, i):
        binding = bind_wire(i.reference.points, i.base, i.dropoff_distance)
        weights = np.zeros(binding.vertex_count)
        weights[binding.indices] = binding.falloff
        return {"binding": binding, "weights": readonly(weights)}


@register_node("wire_apply", version=2)
class WireApply(Deformer):
    """Deforms the input mesh by a wire curve W against its base R (Singh and Fiume 1998, as
    Maya's wire): each bound vertex is scaled about ``c = R(u_p)``, rotated about it by the turn
    from ``R'(u_p)`` to ``W'(u_p)`` and translated by ``W(u_p) - R(u_p)``, all weighted by F.
    W equal to R with scale 1 leaves the mesh bit for bit; vertices beyond the dropoff distance
    are never touched."""

    applies_envelope = True

    binding = In(WireBinding, doc="The bind data, from wire_bind.")
    curve = In(Curve, doc="W: the wire curve this frame, with the base curve's degree and control point count.")
    scale = In(float, default=1.0, ge=0.0,
               doc="s: scaling of the bound region about the curve, weighted by F (1: none; 2 doubles "
                   "distances from the curve where F is 1).")
    rotation = In(float, default=1.0, ge=0.0, le=1.0,
                  doc="How much of the wire's turn (from R' to W') the bound region follows; 0 translates only.")

    def deform(self, i):
        binding = i.binding
        _same_vertices(self, binding.vertex_count, i.mesh)
        try:
            check_wire(binding, i.curve)
        except ValueError as error:
            raise ValueError(f"{_where(self)}: {error}") from None
        if binding.affected_count == 0:
            return {"out": i.mesh}
        points = deform_wire(binding, i.mesh.points, i.curve, i.scale, i.rotation, i.envelope)
        return {"out": i.mesh.with_points(points)}


# ----------------------------------------------------------------------------------------------
# Lattice


def _check_divisions(value) -> str | None:
    if len(value) != 3 or any(d < 1 for d in value):
        return f"divisions must be three whole numbers >= 1 (control points per axis minus one), got {list(value)}"
    if control_point_count(value) > 100_000:
        return f"divisions {list(value)} make {control_point_count(value)} control points; at most 100000"
    return None


def _check_vector(value) -> str | None:
    return None if value is None or len(value) == 3 else f"origin must be [x, y, z], got {list(value)}"


def _check_axes(value) -> str | None:
    if value is None:
        return None
    if len(value) != 3 or any(len(row) != 3 for row in value):
        return f"axes must be three edge vectors [[Sx, Sy, Sz], [Tx, Ty, Tz], [Ux, Uy, Uz]], got {value}"
    return flatness_problem(value)


def _check_rows(value) -> str | None:
    for k, row in enumerate(value):
        if len(row) != 3:
            return f"offsets[{k}] has {len(row)} values; each must be [x, y, z]"
    return None


@register_node("lattice_bind", version=1)
class LatticeBind(Node):
    """Binds a lattice on the reference mesh once: every vertex's local coordinates ``(s, t, u)``
    in the parallelepiped ``origin + s S + t T + u U`` and, inside it, its Bernstein basis values
    (vertices outside are left as they are)."""

    reference = In(Mesh, doc=_REFERENCE)
    divisions = In(list[int], default=[2, 2, 2], animatable=False, check=_check_divisions,
                   doc="[l, m, n]: control points per axis minus one (each >= 1); (l+1)(m+1)(n+1) points.")
    origin = In(list[float] | None, default=None, check=_check_vector,
                doc="The lattice's corner [x, y, z]; default: the reference's bounding box grown on every side "
                    "by 1% of its diagonal.")
    axes = In(list[list[float]] | None, default=None, check=_check_axes,
              doc="The three edge vectors [S, T, U] from origin; default: the grown bounding box's edges.")
    binding = Out(LatticeBinding, doc="The bind data lattice_apply uses.")
    weights = Out(np.ndarray, doc="#V: 1 for the vertices inside the lattice, 0 outside (read-only, for colouring).")

    def compute(self, i):
        try:
            binding = bind_lattice(i.reference.points, i.divisions, i.origin, i.axes)
        except ValueError as error:
            raise ValueError(f"{_where(self)}: {error} (reference mesh {i.reference.name!r})") from None
        weights = np.zeros(binding.vertex_count)
        weights[binding.indices] = 1.0
        return {"binding": binding, "weights": readonly(weights)}


@register_node("lattice_apply", version=1)
class LatticeApply(Deformer):
    """Deforms the input mesh by a lattice (Sederberg and Parry 1986): each inside vertex moves by
    the trivariate Bernstein blend of the control points' offsets at its bind-time local
    coordinates. Zero offsets leave the mesh bit for bit; equal offsets translate the inside."""

    applies_envelope = True

    binding = In(LatticeBinding, doc="The bind data, from lattice_bind.")
    offsets = In(list[list[float]], default=[], animatable=True, check=_check_rows,
                 doc="(l+1)(m+1)(n+1) [x, y, z] offsets of the control points (i over S fastest, then j, then "
                     "k), keyframable; empty: all zero.")

    def deform(self, i):
        binding = i.binding
        _same_vertices(self, binding.vertex_count, i.mesh)
        try:
            offsets = check_offsets(binding, i.offsets)
        except ValueError as error:
            raise ValueError(f"{_where(self)}: {error}") from None
        points = deform_lattice(binding, i.mesh.points, offsets, i.envelope)
        return {"out": i.mesh.with_points(frozen(points))}  # a new array: handed over, not copied


# ----------------------------------------------------------------------------------------------
# Delta mush


@register_node("delta_mush_bind", version=2)
class DeltaMushBind(Node):
    """Binds delta mush on the reference mesh once: its welded surface (seam copies are one point),
    the smoothing neighbours, and each point's offset from the smoothed reference in the smoothed
    surface's local frame."""

    reference = In(Mesh, doc=_REFERENCE)
    iterations = In(int, default=10, ge=0, le=10_000, animatable=False,
                    doc="Smoothing steps (each moves every point toward the mean of its one-ring).")
    step = In(float, default=0.5, gt=0.0, le=1.0, animatable=False,
              doc="lambda: how far each step moves a point toward its neighbours' mean.")
    binding = Out(DeltaMushBinding, doc="The bind data delta_mush_apply uses.")

    def compute(self, i):
        mesh = i.reference
        return {"binding": bind_delta_mush(mesh.points, mesh.faces, i.iterations, i.step)}


@register_node("delta_mush_apply", version=2)
class DeltaMushApply(Deformer):
    """Delta mush (DreamWorks, SIGGRAPH 2014): smooths the input mesh as the binding smoothed the
    reference, then adds back the rest offsets in the smoothed surface's frames, so folds and
    creases of the layer below soften while the surface keeps its detail. Seams stay closed:
    the copies of one point move together."""

    binding = In(DeltaMushBinding, doc="The bind data, from delta_mush_bind.")

    def deform(self, i):
        _same_vertices(self, i.binding.vertex_count, i.mesh)
        return {"out": i.mesh.with_points(deform_delta_mush(i.binding, i.mesh.points))}


# ----------------------------------------------------------------------------------------------
# Offset curve skinning's bind


@register_node("offset_curve_bind", version=1)
class OffsetCurveBind(Node):
    """Binds offset curve skinning once: each vertex's joint chain (bending joint, its parent and
    child), the influence curve through them, the vertex's closest parameter on it and its offset.
    Connect its binding to a skin with method offset_curve (LBS and DQS can use it too)."""

    binding = In(Binding, doc="The skin binding, with joint parents (gltf_mesh, usd_mesh, the procedural characters).")
    reference = In(Mesh, doc="The mesh the binding binds, at its bind pose (gltf_mesh.mesh...), in bind space.")
    out = Out(OffsetCurveBinding, doc="The binding with its offset curve bind data, for skin.binding.")

    def compute(self, i):
        return {"out": bind_offset_curve(i.binding, i.reference.points, where="")}


# ----------------------------------------------------------------------------------------------
# Stack entries


class BoundDeformer(Composite):
    """A stack entry expanding into ``<entry>/bind`` (bind-time work on the reference mesh, computed
    once) and ``<entry>/apply`` (the deformer). Params go to the inner node that declares them.

    - ``wiring``: entry input -> (inner node ``"bind"`` or ``"apply"``, its plug, the entry input
      it falls back to when not given, or None when required). ``reference`` falls back to the
      stack's source mesh.
    - ``shown``: viewer name -> the entry input or ``bind.<output>`` it shows.
    """

    def __init__(self, type_name: str, bind_type: str, apply_type: str, doc: str, inputs: dict, wiring: dict,
                 shown: dict, check=None):
        self.type_name = type_name
        self.bind_type, self.apply_type = bind_type, apply_type
        self.doc = doc
        self._inputs = inputs
        self.wiring = wiring
        self.shown = shown
        self.check = check

    @property
    def inputs(self):
        return dict(self._inputs)

    def _parts(self):
        return {"bind": get_node_type(self.bind_type), "apply": get_node_type(self.apply_type)}

    def _owned(self):
        """Entry param -> the inner node part that declares it."""
        owned = {}
        for part, cls in self._parts().items():
            for name, plug in cls.inputs.items():
                if plug.settable and name not in ("mesh", "reference") and name not in self.wiring:
                    owned[name] = part
        return owned

    @property
    def params(self):
        parts = self._parts()
        return {name: parts[part].inputs[name] for name, part in self._owned().items()}

    def expand(self, name: str, entry: dict, path: tuple, links: Links) -> Expansion:
        inputs = entry.get("inputs") or {}
        params = entry.get("params") or {}
        at = lambda *keys: path + keys  # noqa: E731
        if self.check is not None:
            problem = self.check(params)
            if problem:
                raise ValueError(problem)
        connections = {"bind": {}, "apply": {"mesh": (links.mesh, at()), "binding": (f"{name}/bind.binding", at())}}
        sources = {"reference": (links.source, at())}
        for plug, (part, inner, fallback) in self.wiring.items():
            if plug in inputs:
                sources[plug] = (inputs[plug], at("inputs", plug))
            elif fallback in sources or fallback in inputs:
                sources[plug] = sources.get(fallback) or (inputs[fallback], at("inputs", fallback))
            elif plug != "reference":
                raise ValueError(f"a {self.type_name} needs its {plug}: add `inputs: {{{plug}: node.plug}}`")
            connections[part][inner] = sources[plug]
        owned = self._owned()
        values = {"bind": {}, "apply": {}}
        for param, value in params.items():
            if param in owned:
                values[owned[param]][param] = (value, at("params", param))
        nodes = [InnerNode(f"{name}/{part}", type_name, values[part], connections[part], at())
                 for part, type_name in (("bind", self.bind_type), ("apply", self.apply_type))]
        views = {"reference": sources["reference"][0]}
        for view, source in self.shown.items():
            if source.startswith("bind."):
                views[view] = f"{name}/{source}"
            elif source in sources:
                views[view] = sources[source][0]
        return Expansion(nodes=nodes, out=f"{name}/apply.out",
                         params={param: [(f"{name}/{part}", param)] for param, part in owned.items()}, views=views)


def _lattice_entry_check(params) -> str | None:
    """Offsets of the wrong count for the entry's divisions, found from the values alone (each
    key of keyframed offsets is checked)."""
    divisions = params.get("divisions", get_node_type("lattice_bind").inputs["divisions"].default)
    offsets = params.get("offsets")
    try:
        if offsets is None or _check_divisions(divisions):
            return None  # no offsets, or divisions the plug's own check reports
        expected = control_point_count(divisions)
    except (TypeError, ValueError):
        return None
    keyed = isinstance(offsets, dict)
    values = [key[1] for key in offsets.get("keys") or [] if isinstance(key, list) and len(key) == 2] if keyed else [offsets]
    for value in values:
        if isinstance(value, list) and value and len(value) != expected:
            return f"params.offsets: {offsets_count_message(tuple(divisions), (len(value), 3))}"
    return None


_ENTRY_REFERENCE = In(Mesh, default=None, doc="The reference (bind) mesh; default: the stack's source mesh.")

register_composite("wire", BoundDeformer(
    "wire", "wire_bind", "wire_apply",
    doc="""A wire deformer (Singh and Fiume 1998, as Maya's wire): the wire curve W moves the mesh
    near its base curve R, with a density that falls to 0 at dropoff_distance; scale, rotation and
    translation of the curve carry the bound region. Expands into wire_bind and wire_apply.""",
    inputs={"curve": In(Curve, doc="W: the wire curve, animated, with the base's degree and control points."),
            "base": In(Curve, default=None,
                       doc="R: the wire's bind state; default: the curve itself (then give the curve's rest "
                           "state when the curve is animated, or the wire re-binds on it every frame)."),
            "reference": _ENTRY_REFERENCE},
    wiring={"curve": ("apply", "curve", None), "base": ("bind", "base", "curve"),
            "reference": ("bind", "reference", None)},
    shown={"reference_curve": "base", "resculpted_curve": "curve", "weights": "bind.weights"}))

register_composite("lattice", BoundDeformer(
    "lattice", "lattice_bind", "lattice_apply",
    doc="""A lattice free-form deformation (Sederberg and Parry 1986): a box of (l+1)(m+1)(n+1)
    control points around the reference, whose keyframable offsets move the inside of it as a
    trivariate Bezier volume. Expands into lattice_bind and lattice_apply.""",
    inputs={"reference": _ENTRY_REFERENCE},
    wiring={"reference": ("bind", "reference", None)},
    shown={"weights": "bind.weights"}, check=_lattice_entry_check))

register_composite("delta_mush", BoundDeformer(
    "delta_mush", "delta_mush_bind", "delta_mush_apply",
    doc="""Delta mush (Mancewicz et al., DreamWorks, SIGGRAPH 2014): the input mesh is smoothed on
    its welded surface and the reference's detail is added back in the smoothed frames, softening
    the folds of the layer below. Expands into delta_mush_bind and delta_mush_apply.""",
    inputs={"reference": _ENTRY_REFERENCE},
    wiring={"reference": ("bind", "reference", None)},
    shown={}))

__all__ = ["BoundDeformer", "WireBind", "WireApply", "LatticeBind", "LatticeApply", "DeltaMushBind",
           "DeltaMushApply", "OffsetCurveBind"]
