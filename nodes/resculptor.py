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
- ``bulge/<method>`` for each method: Rk -> ... -> the resculpted curve Rr;
- ``bulge/bind`` (``resculptor_bind``): per-vertex parameters and weights, computed once from the
  reference mesh, R0 and the bind params;
- ``bulge/apply`` (``resculptor_apply``): the entry's input mesh moved by the difference of Rr
  and Rk, with volume compensation.

The reference mesh is the stack's source mesh unless ``inputs: {reference: ...}`` names one.
"""
from __future__ import annotations

from typing import Literal

from rigraph.composite import Composite, Expansion, InnerNode, Links
from rigraph.plugs import In
from rigraph.registry import get_node_type, register_composite

from rigraph.values import Mesh

from .values import Curve

BIND, APPLY, WRAP_BIND, WRAP = "resculptor_bind", "resculptor_apply", "curve_wrap_bind", "curve_wrap"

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
    volume compensation. Expands into wrap, method, bind and apply nodes."""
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
            method_inputs["curve"] = (curve, method_path)
            method_params = {k: (v, method_path + ("params", k)) for k, v in (method.get("params") or {}).items()}
            node = InnerNode(f"{name}/{method_name}", method["type"], method_params, method_inputs, method_path)
            nodes.append(node)
            curve = f"{node.name}.out"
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
            views={
                "reference_curve": inputs["curve"],
                "kinematic_curve": f"{wrap.name}.out",
                "resculpted_curve": curve,
                "weights": f"{bind.name}.weights",
                "volume_weights": f"{bind.name}.volume_weights",
                "reference": reference,
            },
        )


_WRAP_TO = In(Literal["kinematic", "input"], default="kinematic",
              doc="The mesh the curve is wrapped onto: the kinematic mesh (the last deformer below that is "
                  "not a resculptor) or this entry's own input mesh (to follow lower resculptors).")
_WRAP_TO.name = "wrap_to"

register_composite("resculptor", Resculptor())
