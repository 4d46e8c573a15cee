"""Resculptor bind and apply nodes (the math is in ``nodes/algo/bind.py`` and ``apply.py``).

``resculptor_bind`` is not time dependent: the engine caches its outputs and recomputes them only
when the reference mesh, the curve or a bind param changes. What depends on the reference mesh
alone in geodesic mode (its welded topology, and the geodesic solver built on it: normals,
nearest-face search) are entries of the engine's cache keyed by the reference mesh's hash
(``i.memo``), and so is the curve's footprint on it (keyed by the mesh and the curve): changing
``falloff_distance`` re-binds without rebuilding them (the march runs again to the new reach,
and the curvature, summed in steps of ``falloff_distance / CURVATURE_STEPS``, with it), and
every bind of the same mesh content shares them.
"""
from __future__ import annotations

import warnings
from typing import Literal

from rigraph.graph import working_points
from rigraph.node import Deformer, Node
from rigraph.plugs import In, Out
from rigraph.registry import register_node
from rigraph.values import Mesh

from nodes.algo.apply import apply_resculptor
from nodes.algo.bind import ResculptorBinding, bind_resculptor, checked_curve, checked_reference, curve_footprint
from nodes.algo.compiled import cheap_threads, copy_points
from nodes.algo.geodesic import GeodesicSolver
from nodes.algo.topology import weld_surface
from nodes.values import Curve

import numpy as np

@register_node("resculptor_bind", version=4)
class ResculptorBind(Node):
    """Binds a resculptor curve to the reference mesh: per-vertex curve parameters, surface (or
    Euclidean) distance and accumulated curvature, the primary weights ``G(d/D) G(c/K)`` and the
    donut-shaped volume weights. Vertices at one position (the copies glTF writes along UV and
    normal seams) are one surface point and get identical bind data."""

    reference = In(Mesh, doc="The reference (bind) mesh M0, in bind space.")
    curve = In(Curve, doc="The resculptor curve R0, in the reference mesh's space.")
    falloff_distance = In(float, default=1.0, gt=0.0,
                          doc="D: the distance from the curve at which the primary weight reaches 0 (mesh units).")
    falloff_curvature = In(float, default=1.5, gt=0.0,
                           doc="K: the accumulated turning of the surface normal (radians) along the path from the "
                               "curve at which the primary weight reaches 0; stops influence wrapping round sharp "
                               "features. Geodesic mode only.")
    distance_metric = In(Literal["geodesic", "euclidean"], default="geodesic",
                         doc="How d is measured: over the surface from the curve's footprint (geodesic), or "
                             "straight to the curve (euclidean; no curvature falloff).")
    volume_distance = In(float, default=1.0, gt=0.0,
                         doc="Dv: the distance at which the volume (donut) weight reaches 0 (mesh units).")
    volume_width = In(float, default=0.5, gt=0.0, lt=1.0,
                      doc="Where the donut peaks, as a fraction of volume_distance (the volume weight is 1 "
                          "at distance volume_width * volume_distance from the curve).")
    binding = Out(ResculptorBinding, doc="The per-vertex bind data resculptor_apply uses.")
    weights = Out(np.ndarray, doc="#V primary weights w (read-only float array, for debugging).")
    volume_weights = Out(np.ndarray, doc="#V volume weights h (read-only float array, for debugging).")

    def compute(self, i):
        mesh = i.reference
        where = "resculptor bind"
        try:
            checked_reference(mesh.points, mesh.faces, where)  # before the rest data is built on it
            solver, topology = _rest_data(i, mesh, where)
            footprint = None
            if solver is not None and solver.locator.face_count:  # (else the bind says what is wrong)
                checked_curve(i.curve, where)  # before the footprint is found from it
                footprint = i.memo("curve_footprint", lambda: curve_footprint(solver, i.curve), "reference", "curve")
            binding = bind_resculptor(mesh.points, mesh.faces, i.curve, i.falloff_distance, i.falloff_curvature,
                                      i.distance_metric, i.volume_distance, i.volume_width,
                                      solver=solver, topology=topology, footprint=footprint, where=where)
        except ValueError as error:
            raise ValueError(f"{error} (reference mesh {mesh.name!r})") from None
        return {"binding": binding, "weights": binding.weights, "volume_weights": binding.volume_weights}


def _rest_data(i, mesh: Mesh, where: str):
    """(solver, topology) of the reference mesh from the engine's cache: in geodesic mode the
    solver on the welded topology; in Euclidean mode nothing (the bind welds the points alone, a
    few milliseconds without the adjacency); a ValueError naming the reference plug when the mesh
    cannot be welded."""
    if i.distance_metric != "geodesic":
        return None, None
    try:
        topology = i.memo("surface_topology", lambda: weld_surface(mesh.points, mesh.faces), "reference")
        return i.memo("geodesic_solver", lambda: GeodesicSolver(mesh.points, mesh.faces, topology), "reference"), None
    except ValueError as error:
        raise ValueError(f"{where}: reference: {error}") from None


#: From this many active vertices the apply runs on numba's threads (and copies its input on them,
#: where it does not work in place), when they are TBB's (nodes/algo/compiled.py). Measured on this
#: project's two-core machine: three applies of 46k active vertices each (the first copying its
#: input), 2.3 ms serial, 1.6 ms threaded; a TBB worker wakes in about 20 us, which an apply of 16k
#: vertices (0.1 ms) repays.
THREADED_ACTIVE = 16_384
#: The same on OpenMP's threads, whose workers wake in 80 to 150 us and which wait for a worker
#: the scheduler has not run: 456k active vertices 8.4 ms serial, 6.0 ms threaded; at 46k no gain.
THREADED_ACTIVE_OPENMP = 200_000


def threaded_apply(active_count: int) -> bool:
    """Whether an apply of ``active_count`` active vertices runs on numba's threads."""
    # the count first: a small apply never starts numba's threads (nor fails on a layer it lacks)
    return active_count >= THREADED_ACTIVE_OPENMP or (active_count >= THREADED_ACTIVE and cheap_threads())


def weight_primvar_stem(node_name: str) -> str:
    """``bulge/apply`` -> ``bulge``; a hand-wired node keeps its own name."""
    return node_name.rsplit("/", 1)[0] if "/" in node_name else node_name


@register_node("resculptor_apply", version=3)
class ResculptorApply(Deformer):
    """Moves the input mesh by the difference of the resculpted and the kinematic curve, weighted
    by the binding, with optional skin sliding (arclength mode) and volume compensation. Adds the
    weights as primvars ``<entry>_weight`` and ``<entry>_volume_weight`` (``bulge_weight`` for the
    apply node ``bulge/apply`` of a resculptor entry ``bulge``), so stacked resculptors keep theirs."""

    uses_name = True  # the weight primvars are named after the entry

    applies_envelope = True
    works_in_place = "mesh"  # writes into its input mesh's memory where the engine allows (working_points)

    binding = In(ResculptorBinding, doc="The bind data, from resculptor_bind.")
    kinematic_curve = In(Curve, doc="Rk: the bind curve wrapped onto the kinematic mesh this frame.")
    resculpted_curve = In(Curve, doc="Rr: the kinematic curve after the resculpt methods.")
    parameterization = In(Literal["parametric", "arclength"], default="parametric",
                          doc="Where a vertex reads the resculpted curve: at its bind parameter (parametric), or at "
                              "its bind-time arclength fraction (arclength: skin slides back toward its bind "
                              "spacing).")
    sliding = In(float, default=1.0, ge=0.0, le=1.0,
                 doc="Arclength mode: blend from the bind parameter (0) to the arclength one (1).")
    volume_envelope = In(float, default=1.0,
                         doc="Scales the volume-compensating deformation; 0 turns it off, above 1 or negative "
                             "for art direction.")

    def deform(self, i):
        binding = i.binding
        mesh = i.mesh
        if binding.active_count == 0:
            # Said here, where it takes effect every time, not where the bind is computed (a
            # bind read from the cache would say nothing); Python says one message once.
            warnings.warn(
                f"{weight_primvar_stem(self.name)}: no vertex of mesh {mesh.name!r} lies within the falloff "
                f"(falloff_distance {binding.falloff_distance:g}, volume_distance {binding.volume_distance:g}) of "
                f"the curve; the resculptor passes the mesh through. Move the curve onto the mesh or raise the "
                f"falloff.", stacklevel=2)
            return {"out": mesh}
        threaded = threaded_apply(binding.active_count)
        points = apply_resculptor(binding, mesh.points, i.kinematic_curve, i.resculpted_curve,
                                  i.parameterization, i.sliding, i.envelope, i.volume_envelope,
                                  where=f"resculptor apply (mesh {mesh.name!r})", threaded=threaded,
                                  working=lambda: working_points(i, copy=lambda p: copy_points(p, threaded)))
        stem = weight_primvar_stem(self.name)
        moved = mesh.with_points(points)
        # (a bind that does not vary keeps these very arrays: counted with it, not every frame)
        attach = moved.with_primvars if i.varies("binding") else moved.with_bind_primvars
        return {"out": attach(**{f"{stem}_weight": binding.weights, f"{stem}_volume_weight": binding.volume_weights})}
