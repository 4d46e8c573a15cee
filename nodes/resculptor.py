"""The ``resculptor`` stack entry: a curve-based deformer layered over a kinematic deformation.

In a rig file::

    - bulge:
        type: resculptor
        inputs: {curve: front.out}            # R0, in the bind (reference) space
        methods:                              # resculpt methods, chained in order
          - {type: curve_relax, params: {iterations: 8}}
        params: {falloff_distance: 0.2, volume_envelope: 0.8}

It expands into plain nodes that ``rigraph graph`` shows and that could be wired by hand:

- ``bulge/wrap_bind`` (``curve_wrap_bind``): R0's control points bound to the reference mesh, once;
- ``bulge/wrap`` (``curve_wrap``): the curve rebuilt on the kinematic mesh (or the entry's input
  mesh with ``wrap_to: input``) every frame: the kinematic curve Rk;
- ``bulge/<method>`` for each method: Rk -> ... -> the resculpted curve Rr, each method made
  rest-relative by three more nodes (below);
- ``bulge/bind`` (``resculptor_bind``): per-vertex parameters and weights, computed once from the
  reference mesh, R0 and the bind params;
- ``bulge/apply`` (``resculptor_apply``): the entry's input mesh moved by the difference of Rr
  and Rk, with volume compensation.

The reference mesh is the stack's source mesh unless ``inputs: {reference: ...}`` names one.

Rest-relative methods
---------------------
Every method's effect is measured against its own result on the bind curve, so that at the bind
pose (Rk = R0) the resculpted curve is R0 and the mesh does not move, whatever the methods: a relax
that would smooth the artist's curve, a simplification that cannot represent it exactly, a
linearization of a curve that is not straight all leave it as it is, and act only on what the
pose does to it. For method ``m`` with live input ``C`` (Rk, or the method above) and rest input
``R`` (below)::

    out = m(C) - transport(m(R) - R)

``transport`` carries the rest difference in R's rotation-minimizing frames at the control
parameters and rebuilds it in C's (:func:`nodes.algo.curve_offsets.carry_rest_offset`), so it
follows the curve: the frames start from R's start normal turned by the rotation that best maps
R's control points onto C's (Horn's least-squares rotation), then by the smallest rotation between
the start tangents, and are propagated along C by double reflection. A rigid motion of the curve,
a turn about its own axis included, moves the difference rigidly (tested: a relative relax,
simplify or linearize then does nothing to a character moved as a whole); the RMF alone would
lose the turn about the start tangent, and the curve's bend direction alone flips on nearly
straight curves.

*The rest chain.* ``R`` must equal ``C`` at the bind pose for the two terms to cancel, so the rest
inputs run through the methods as the live inputs do: the first method's rest input is R0, and
each method's rest output is its rest input when it is relative (its rest effect is removed), its
rest result ``m(R)`` when ``relative: false`` (its absolute effect stays, and the methods after it
measure from it), and its rest input again for a method without a rest copy. By induction every
method's live input is its rest input at the bind pose. (Feeding the live chain's relative
results to absolute rest copies, ``R_k = m_k(R_{k-1})``, would not cancel beyond the first method.)

*Nodes.* For each method ``bulge/<m>`` with a rest copy the expansion adds, all visible in
``rigraph graph``:

- ``bulge/<m>/rest``: the same node type with the same params and inputs, its curve the rest
  input. Its inputs are constant where the method's params are not keyframed, so the engine
  computes it once: bind-time work. With a keyframed param it follows the key (and the bind pose
  still moves nothing at any frame). A time-dependent method (a noise) has a varying rest copy:
  relative to its own result at the same frame it cancels at the bind pose; such methods want
  ``relative: false`` or ``rest_copy = False``.
- ``bulge/<m>/rest_offset`` (``curve_rest_offset``, bind-time): ``m(R) - R`` in R's frames (a
  :class:`~nodes.algo.curve_offsets.RestOffset`, or None when there is nothing to subtract), the
  ``relative`` param, and the rest output for the next method.
- ``bulge/<m>/relative`` (``curve_rest_relative``, per frame): ``m(C)`` minus the carried offset;
  the next method's input. With no offset it passes ``m(C)`` through, the same object.

*Params.* Every item of ``methods:`` takes ``relative`` (default true; false: the absolute
behaviour of before). Method params are set on both copies: ``Rig.set("bulge/curve_relax.
iterations", 4)`` reaches ``bulge/curve_relax`` and ``bulge/curve_relax/rest`` (aliases of the
expansion), ``Rig.set("bulge/curve_relax.relative", False)`` reaches the rest offset node, and
``Rig.save`` writes one value into the method's ``params``, where the file has it.

*Methods without a rest copy.* A method node type whose effect at the bind state is zero by
construction, or is the sculpted intent itself, sets the class attribute ``rest_copy = False``;
the expansion then inserts nothing for it and the rest chain passes it by. The built-in ones:
``curve_sculpt`` (its offsets are the intent; the showcase rigs key them), ``pose_space_offset``
(zero at the rest pose, which the drivers measure from) and ``curve_dynamics`` (at its start frame
it rests on its goal). ``relative`` changes nothing for them. Plugin methods get all of this
without code of their own (``rest_copy`` defaults to true).

*Cost.* Per frame, one ``curve_rest_relative`` compute per relative method (one compiled pass
over the control points: the curve's samples and tangents, the best rotation, the frames and the
offsets) and the engine's visit of the cached rest nodes; ``benchmarks/bench_methods.py`` measures
both (README, Measured).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from rigraph.composite import Composite, Expansion, InnerNode, Links
from rigraph.node import Node
from rigraph.plugs import In, Out
from rigraph.registry import get_node_type, register_composite, register_node
from rigraph.values import Mesh, frozen

from .algo.curve_offsets import RestOffset, carry_rest_offset, rest_offset
from .values import Curve

BIND, APPLY, WRAP_BIND, WRAP = "resculptor_bind", "resculptor_apply", "curve_wrap_bind", "curve_wrap"
REST_OFFSET, REST_RELATIVE = "curve_rest_offset", "curve_rest_relative"

#: Params of the wrap, bind and apply nodes that the entry exposes, by inner node.
_EXPOSED = {
    "wrap_bind": (WRAP_BIND, ("blend_radius",)),
    "bind": (BIND, ("falloff_distance", "falloff_curvature", "distance_metric", "volume_distance", "volume_width")),
    "apply": (APPLY, ("parameterization", "sliding", "envelope", "volume_envelope", "enabled")),
}


class Resculptor(Composite):
    type_name = "resculptor"
    doc = """A curve-based deformer (Hutchinson, Zimmermann and Helms 2014): the curve is wrapped
    onto the kinematically deformed mesh, resculpted by its methods, and the mesh follows the
    difference with geodesic, curvature-aware falloff, optional skin sliding (arclength mode) and
    volume compensation. Each method is measured against its own result on the bind curve
    (param relative, default true), so at the bind pose the mesh does not move. Expands into
    wrap, method (with their rest copies), bind and apply nodes."""
    extra_keys = ("methods",)

    @property
    def inputs(self):
        return {
            "curve": In(Curve, doc="The resculptor curve R0, in the reference (bind) space."),
            "reference": In(Mesh, default=None, doc="The reference (bind) mesh M0; default: the stack's source mesh."),
        }

    @property
    def params(self):
        params = {}
        for _, (type_name, names) in _EXPOSED.items():
            cls = get_node_type(type_name)
            for name in names:
                if name in cls.inputs:
                    params[name] = cls.inputs[name]
        params["wrap_to"] = _WRAP_TO
        return params

    def expand(self, name: str, entry: dict, path: tuple, links: Links) -> Expansion:
        inputs = entry.get("inputs") or {}
        params = entry.get("params") or {}
        if "curve" not in inputs:
            raise ValueError("a resculptor needs its curve: add `inputs: {curve: node.out}`")
        wrap_to = params.get("wrap_to", "kinematic")
        if wrap_to not in ("kinematic", "input"):
            raise ValueError(f"params.wrap_to must be 'kinematic' or 'input', not {wrap_to!r}")
        reference = inputs.get("reference", links.source)
        at = lambda *keys: path + keys  # noqa: E731  (a path into the rig file, for messages)

        def exposed(part):
            type_name, names = _EXPOSED[part]
            cls = get_node_type(type_name)
            return {k: (params[k], at("params", k)) for k in names if k in params and k in cls.inputs}

        reference_path = at("inputs", "reference") if "reference" in inputs else at()
        wrap_bind = InnerNode(f"{name}/wrap_bind", WRAP_BIND, exposed("wrap_bind"), {
            "curve": (inputs["curve"], at("inputs", "curve")),
            "reference": (reference, reference_path),
        }, at())
        wrap = InnerNode(f"{name}/wrap", WRAP, {}, {
            "binding": (f"{wrap_bind.name}.binding", at()),
            "mesh": (links.kinematic if wrap_to == "kinematic" else links.mesh, at("params", "wrap_to")),
        }, at())
        nodes = [wrap_bind, wrap]
        curve = f"{wrap.name}.out"
        rest = (inputs["curve"], at("inputs", "curve"))  # the rest chain starts at R0
        aliases = {}
        used = set()
        for index, method in enumerate(entry.get("methods") or []):
            method_name = method.get("name") or method["type"]
            if method_name in used or method_name in ("wrap_bind", "wrap", "bind", "apply"):
                method_name = f"{method_name}{index}"
            used.add(method_name)
            method_path = at("methods", index)
            method_inputs = {k: (v, method_path + ("inputs", k)) for k, v in (method.get("inputs") or {}).items()}
            if "curve" in method_inputs:
                raise ValueError(f"methods[{index}] ({method['type']}): its curve is the method above it "
                                 f"(or the wrapped curve); remove inputs.curve")
            method_params = {k: (v, method_path + ("params", k)) for k, v in (method.get("params") or {}).items()}
            relative = method_params.pop("relative", None)
            live = InnerNode(f"{name}/{method_name}", method["type"], method_params,
                             {**method_inputs, "curve": (curve, method_path)}, method_path)
            nodes.append(live)
            method_type = _method_type(method["type"])
            if method_type is None or not getattr(method_type, "rest_copy", True):
                if relative is not None and not isinstance(relative[0], bool):
                    raise ValueError(f"methods[{index}] ({method['type']}).params.relative must be true or false, "
                                     f"got {relative[0]!r}")
                curve = f"{live.name}.out"  # no rest copy: the rest chain passes this method by
                continue
            inserted, curve, rest = _rest_relative(live, method_type, curve, rest, relative, aliases)
            nodes += inserted
        bind = InnerNode(f"{name}/bind", BIND, exposed("bind"), {
            "reference": (reference, reference_path),
            "curve": (inputs["curve"], at("inputs", "curve")),
        }, at())
        apply = InnerNode(f"{name}/apply", APPLY, exposed("apply"), {
            "mesh": (links.mesh, at()),
            "binding": (f"{bind.name}.binding", at()),
            "kinematic_curve": (f"{wrap.name}.out", at()),
            "resculpted_curve": (curve, at("methods")),
        }, at())
        nodes += [bind, apply]
        owners = {}
        for part, node in (("wrap_bind", wrap_bind), ("bind", bind), ("apply", apply)):
            for param in _EXPOSED[part][1]:
                if param in get_node_type(_EXPOSED[part][0]).inputs:
                    owners[param] = [(node.name, param)]
        return Expansion(
            nodes=nodes,
            out=f"{apply.name}.out",
            params=owners,
            aliases=aliases,
            views={
                "reference_curve": inputs["curve"],
                "kinematic_curve": f"{wrap.name}.out",
                "resculpted_curve": curve,
                "weights": f"{bind.name}.weights",
                "volume_weights": f"{bind.name}.volume_weights",
                "reference": reference,
            },
        )


@register_node(REST_OFFSET, version=1)
class CurveRestOffset(Node):
    """What a resculpt method does to its rest input, in that curve's rotation-minimizing frames:
    the bind-time half of a rest-relative method (inserted by the resculptor; module doc)."""

    rest_curve = In(Curve, doc="The method's rest input: R0, or the rest output of the method before it.")
    rest_result = In(Curve, doc="The method's result on rest_curve (its rest copy's output).")
    relative = In(bool, default=True,
                  doc="Measure the method's effect against its own result on the bind curve, so that at the bind "
                      "pose it moves nothing (true), or keep its absolute effect (false).")
    offset = Out(RestOffset | None, doc="The rest effect in the rest input's frames; None when there is nothing to "
                                        "subtract (relative is false, or the method leaves its rest input as it is).")
    rest_out = Out(Curve, doc="The rest input of the next method: rest_curve when relative (this method's rest effect "
                              "is removed), rest_result when not.")

    def compute(self, i):
        if not i.relative:
            return {"offset": None, "rest_out": i.rest_result}
        if i.rest_result is i.rest_curve or np.array_equal(i.rest_result.points, i.rest_curve.points):
            return {"offset": None, "rest_out": i.rest_curve}
        return {"offset": rest_offset(i.rest_curve, i.rest_result), "rest_out": i.rest_curve}


@register_node(REST_RELATIVE, version=1)
class CurveRestRelative(Node):
    """A resculpt method's result relative to its result at the bind state: the method's live
    result minus its rest effect carried into the frames of its live input, ``Rr = method(C) -
    transport(method(R) - R)`` (the per-frame half of a rest-relative method; module doc)."""

    curve = In(Curve, doc="The method's live input (the wrapped curve, or the method before it).")
    result = In(Curve, doc="The method's live result on curve.")
    rest_offset = In(RestOffset | None, default=None, doc="The method's rest effect (curve_rest_offset.offset).")
    out = Out(Curve, doc="The rest-relative result (same degree and control point count); result itself when there "
                         "is no rest offset.")

    def compute(self, i):
        offset, result, curve = i.rest_offset, i.result, i.curve
        if offset is None:
            return {"out": result}
        if result.points.shape != curve.points.shape or result.degree != curve.degree:
            raise ValueError(f"the method's result has {len(result.points)} degree-{result.degree} "
                             f"control points, its input {len(curve.points)} of degree {curve.degree}; a resculpt "
                             f"method must keep its input's count and degree")
        return {"out": Curve(frozen(carry_rest_offset(offset, curve, subtract_from=result.points)), result.degree)}


def _method_type(type_name: str):
    """The node class of a method type, or None for an unknown type (reported where it is built)."""
    try:
        return get_node_type(type_name)
    except KeyError:
        return None


def _rest_relative(live: InnerNode, method_type, curve: str, rest: tuple, relative, aliases: dict):
    """The nodes that make method ``live`` rest-relative (module doc): its rest copy, fed by the
    rest chain ``rest`` (``(plug, spec path)``), the bind-time ``curve_rest_offset`` (``relative``:
    ``(value, spec path)`` or None) and the per-frame ``curve_rest_relative`` applied to its result
    on ``curve``. Adds the aliases that make each param of the method set both copies. Returns the
    nodes, the next method's curve and the rest chain's next link."""
    path = live.path
    copy = InnerNode(f"{live.name}/rest", live.type, dict(live.params), {**live.inputs, "curve": rest}, path)
    offset = InnerNode(f"{live.name}/rest_offset", REST_OFFSET, {"relative": relative} if relative else {}, {
        "rest_curve": rest,
        "rest_result": (f"{copy.name}.out", path),
    }, path)
    relative_node = InnerNode(f"{live.name}/relative", REST_RELATIVE, {}, {
        "curve": (curve, path),
        "result": (f"{live.name}.out", path),
        "rest_offset": (f"{offset.name}.offset", path),
    }, path)
    for plug, declaration in method_type.inputs.items():
        if declaration.settable and plug != "curve":
            aliases[f"{live.name}.{plug}"] = [f"{live.name}.{plug}", f"{copy.name}.{plug}"]
    aliases[f"{live.name}.relative"] = [f"{offset.name}.relative"]
    return [copy, offset, relative_node], f"{relative_node.name}.out", (f"{offset.name}.rest_out", path)


_WRAP_TO = In(Literal["kinematic", "input"], default="kinematic",
              doc="The mesh the curve is wrapped onto: the kinematic mesh (the last deformer below that is "
                  "not a resculptor) or this entry's own input mesh (to follow lower resculptors).")
_WRAP_TO.name = "wrap_to"

_RELATIVE = In(bool, default=True,
               doc="Every method's param: measure the method against its own result on the bind curve, so "
                   "that at the bind pose it moves nothing (true), or keep its absolute effect (false). "
                   "Methods that declare rest_copy = False (curve_sculpt, pose_space_offset, curve_dynamics) "
                   "are the same either way.")
_RELATIVE.name = "relative"
Resculptor.method_params = {"relative": _RELATIVE}

register_composite("resculptor", Resculptor())
