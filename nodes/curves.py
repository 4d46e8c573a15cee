"""Curve nodes: a curve from points or a file, a curve through picked mesh vertices, and the wrap
that carries a curve bound to a reference mesh onto the deformed mesh every frame.

Curve files (``curve.path``), chosen by suffix:

- ``.json``, ``.yaml``, ``.yml``: a mapping ``{degree: 3, points: [[x, y, z], ...]}`` (``degree``
  optional: the node's ``degree`` is used when the file gives none) or a bare list of points;
- anything else (``.txt``, ``.xyz``...): plain text, one ``x y z`` control point per line, blank
  lines and ``#`` comments ignored.

The wrap's bind (closest faces, barycentrics, offsets) depends only on the reference mesh and
curve. ``curve_wrap_bind`` computes it as a value the engine caches once (it is not
time-dependent), and ``curve_wrap`` with its ``binding`` connected only rebuilds per frame. When
``curve_wrap`` is given ``curve`` and ``reference`` instead, it binds them itself and keeps the
binding in the engine's cache (``i.memo``, keyed by the hashes of those inputs), so it too binds
once.
"""
from __future__ import annotations

import json
import math
import reprlib
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from rigraph.node import Node
from rigraph.plugs import FilePath, In, Out
from rigraph.registry import register_node
from rigraph.values import Mesh, frozen

from .io.files import decode_text, read_regular_file
from .algo import curve as curves
from .algo.surface_path import surface_path
from .algo.wrap import WrapBinding, apply_wrap, bind_wrap
from .values import Curve


# ----------------------------------------------------------------------------------------------
# Validation shared by the nodes


def point_list_problem(points) -> str | None:
    """A message when ``points`` is not a list of finite ``[x, y, z]`` (naming the bad value)."""
    for index, point in enumerate(points):
        if not isinstance(point, (list, tuple, np.ndarray)) or len(point) != 3:
            return f"points[{index}] is {point!r}: every control point is [x, y, z]"
        for axis, value in zip("xyz", point):
            if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
                return f"points[{index}] is {list(point)!r}: its {axis} ({value!r}) must be a finite number"
    return None


def curve_problem(points, degree: int) -> str | None:
    """A message when #P by 3 ``points`` cannot make a curve of ``degree``, else None."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
    if len(bad):
        return f"points[{bad[0]}] is {points[bad[0]].tolist()}: control points must be finite numbers"
    needed = degree + 1
    if len(points) < needed:
        kind = "cubic curve" if degree == 3 else "polyline"
        hint = " (use degree: 1 for a polyline through fewer points)" if degree == 3 and len(points) >= 2 else ""
        return f"a {kind} needs at least {needed} control points, got {len(points)}{hint}"
    distinct = len(np.unique(points, axis=0))
    if distinct < needed:
        kind = "cubic curve" if degree == 3 else "curve"
        return (f"a {kind} needs at least {needed} distinct points, got {distinct} distinct among "
                f"{len(points)}" + (" (use degree: 1 for fewer)" if degree == 3 and distinct >= 2 else ""))
    return None


class CurveFileError(ValueError):
    """A curve file that cannot be read; the message names the file (and line) and the problem."""


def read_curve_file(path, degree: int = 3) -> Curve:
    """Read a curve file (see the module's docstring); ``degree`` applies when the file has none.

    Raises :class:`CurveFileError` (a ``ValueError``) naming the file and what is wrong."""
    path = Path(path)
    name = repr(str(path))
    suffix = path.suffix.lower()
    text = decode_text(read_regular_file(path, CurveFileError, "curve"), f"curve file {name}", CurveFileError,
                       "curve", hint="; a curve file is .json, .yaml or text with 'x y z' per line")
    if suffix in (".json", ".yaml", ".yml"):
        try:
            data = json.loads(text) if suffix == ".json" else yaml.safe_load(text)
        except (ValueError, yaml.YAMLError) as error:
            mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
            reason = getattr(error, "problem", None) or " ".join(str(error).split())
            raise CurveFileError(f"curve file {name} is not valid {suffix[1:].upper()}{where}: {reason}") from None
        except RecursionError:
            raise CurveFileError(f"curve file {name} nests its values too deeply to be a curve: it holds "
                                 f"{{degree, points: [[x, y, z], ...]}} or a list of points") from None
        if isinstance(data, dict):
            unknown = set(data) - {"degree", "points"}
            if unknown:
                shown = ", ".join(sorted(_SHORT.repr(key) for key in unknown))
                raise CurveFileError(f"curve file {name}: unknown keys {shown} (expected degree, points)")
            degree = data.get("degree", degree)
            data = data.get("points")
        if type(degree) is not int or degree not in (1, 3):
            raise CurveFileError(f"curve file {name}: degree must be 1 or 3, got {_SHORT.repr(degree)}")
        if not isinstance(data, list):
            raise CurveFileError(f"curve file {name}: expected a list of [x, y, z] points, got {_SHORT.repr(data)}")
        for index, point in enumerate(data):  # before point_list_problem, which shows whole values
            if not isinstance(point, list) or len(point) != 3 or any(isinstance(v, (list, dict)) for v in point):
                raise CurveFileError(f"curve file {name}: points[{index}] is {_SHORT.repr(point)}: every control "
                                     f"point is [x, y, z]")
        try:
            problem = point_list_problem(data)
        except OverflowError:  # an integer too large for a float
            problem = "a coordinate is too large to be a number (it must be a finite number)"
        if problem:
            raise CurveFileError(f"curve file {name}: {_shorten(problem)}")
        points = data
    else:
        points = []
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.replace(",", " ").split()
            try:
                point = [float(f) for f in fields]
            except ValueError:
                raise CurveFileError(f"{path}:{number}: expected three numbers 'x y z', got {_SHORT.repr(line)}") from None
            if len(point) != 3 or not all(math.isfinite(v) for v in point):
                raise CurveFileError(f"{path}:{number}: expected three finite numbers 'x y z', got {_SHORT.repr(line)}")
            points.append(point)
    problem = curve_problem(points, degree) if len(points) else "no control points"
    if problem:
        raise CurveFileError(f"curve file {name}: {problem}")
    return Curve(np.asarray(points, dtype=np.float64).reshape(-1, 3), degree)


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxdict, _SHORT.maxstring = 2, 4, 4, 40


def _shorten(message: str, limit: int = 300) -> str:
    return message if len(message) <= limit else message[:limit] + "..."


# ----------------------------------------------------------------------------------------------
# curve


@register_node("curve", version=1)
class CurveNode(Node):
    """A curve given by control points, or read from a file: a cubic B-spline with clamped
    uniform knots (through its first and last points) or a polyline."""

    points = In(list[list[float]], default=[], animatable=False, check=point_list_problem,
                doc="Control points, a list of [x, y, z] (world space); leave empty when `path` is given.")
    degree = In(Literal[1, 3], default=3,
                doc="3 for a cubic B-spline (at least 4 points), 1 for a polyline (at least 2).")
    path = In(FilePath, default="",
              doc="A curve file instead of `points`: .json/.yaml {degree, points} or text with 'x y z' per line.")
    out = Out(Curve, doc="The curve.")

    @classmethod
    def check(cls, values):
        points, path = values.get("points") or [], values.get("path") or ""
        degree = values.get("degree", 3)
        if points and path:
            return [("path", "give either points or a path, not both")]
        if path:
            if not Path(path).exists():
                return []  # the rig file reports missing files itself
            try:
                read_curve_file(path, degree)
            except ValueError as error:
                return [("path", str(error))]
            return []
        if not points:
            return [("points", "give the curve's control points (points: [[x, y, z], ...]) or a path to a curve file")]
        if point_list_problem(points):
            return [("points", point_list_problem(points))]
        problem = curve_problem(points, degree)
        return [("points", problem)] if problem else []

    def compute(self, i):
        if i.path:
            return {"out": read_curve_file(i.path, i.degree)}
        problems = self.check({"points": i.points, "path": i.path, "degree": i.degree})
        if problems:
            raise ValueError(f"{problems[0][0]}: {problems[0][1]}")
        return {"out": Curve(np.asarray(i.points, dtype=np.float64).reshape(-1, 3), i.degree)}


# ----------------------------------------------------------------------------------------------
# curve_on_mesh


def _auto_control_points(degree: int, picked: int, path: int) -> int:
    if degree == 1:
        return path
    return max(4, min(path, 3 * (picked - 1) + 1))


def curve_through_vertices(mesh: Mesh, vertices, degree: int = 3, along_surface: bool = False,
                           control_points: int = 0) -> Curve:
    """The curve of :class:`CurveOnMesh` (see its plugs); raises ``ValueError`` on bad indices."""
    vertices = [int(v) for v in vertices]
    count = mesh.vertex_count
    bad = [v for v in vertices if not 0 <= v < count]
    if bad:
        raise ValueError(f"vertices: index {bad[0]} is out of range for mesh {mesh.name!r} ({count} vertices, 0..{count - 1})")
    chain = surface_path(mesh.points, mesh.faces, vertices) if along_surface else np.array(vertices)
    if len(chain) > 1:
        chain = chain[np.concatenate([[True], chain[1:] != chain[:-1]])]
    positions = mesh.points[chain]
    distinct = len(np.unique(positions, axis=0))
    if distinct < 2:
        raise ValueError(f"vertices: the picked vertices of mesh {mesh.name!r} give fewer than 2 distinct points")
    wanted = control_points or _auto_control_points(degree, len(vertices), len(positions))
    if degree == 1:
        polyline = Curve(positions, 1)
        if wanted == len(positions):
            return polyline
        return Curve(curves.resample(polyline, max(wanted, 2)), 1)
    return curves.fit_cubic_through(positions, count=max(wanted, 4))


@register_node("curve_on_mesh", version=2)
class CurveOnMesh(Node):
    """A curve through picked vertices of a mesh, optionally along the shortest surface path
    between them: pick a few vertices on a character to place a resculptor curve. Surface paths
    cross the seams where glTF splits vertices (vertices at one position are one point)."""

    mesh = In(Mesh, doc="The mesh to pick vertices on: wire the reference (bind) mesh, not a deforming one.")
    vertices = In(list[int], default=[], animatable=False,
                  doc="Vertex indices the curve runs through, in order (at least 2).")
    degree = In(Literal[1, 3], default=3,
                doc="3: a cubic B-spline through the points (least squares along a surface path); 1: a polyline.")
    surface_path = In(bool, default=False,
                      doc="Follow the shortest path over the mesh's edges between consecutive vertices.")
    control_points = In(int, default=0, ge=0, animatable=False,
                        doc="Control points of the result; 0 for automatic: as many as points to pass through "
                            "(at least 4 for a cubic), or 3 per picked leg when following a surface path.")
    out = Out(Curve, doc="The curve, in the mesh's space.")

    @classmethod
    def check(cls, values):
        vertices = values.get("vertices") or []
        problems = []
        if len(set(vertices)) < 2:
            problems.append(("vertices", f"pick at least 2 different vertices, got {vertices!r}"))
        negative = [v for v in vertices if v < 0]
        if negative:
            problems.append(("vertices", f"vertex indices are >= 0, got {negative[0]}"))
        wanted, degree = values.get("control_points", 0), values.get("degree", 3)
        if wanted and wanted < degree + 1:
            problems.append(("control_points", f"a degree-{degree} curve needs at least {degree + 1} control points, got {wanted}"))
        return problems

    def compute(self, i):
        problems = self.check({"vertices": i.vertices, "control_points": i.control_points, "degree": i.degree})
        if problems:
            raise ValueError(f"{problems[0][0]}: {problems[0][1]}")
        curve = curve_through_vertices(i.mesh, i.vertices, i.degree, i.surface_path, i.control_points)
        return {"out": curve}


# ----------------------------------------------------------------------------------------------
# Wrap


def _check_wrap_inputs(curve: Curve, reference: Mesh):
    if len(reference.faces) == 0:
        raise ValueError(f"reference: mesh {reference.name!r} has no faces to wrap the curve onto")


_BLEND_RADIUS = ("0 binds each control point to its closest face; above 0, blends every face within this "
                 "distance of the closest surface point with Gaussian weights (smoother).")


@register_node("curve_wrap_bind", version=1)
class CurveWrapBind(Node):
    """Binds a curve's control points to a reference mesh (closest face, barycentric coordinates
    and an offset in the face's frame, optionally blended over nearby faces), once."""

    curve = In(Curve, doc="The curve to bind, in the reference mesh's space (the bind pose).")
    reference = In(Mesh, doc="The reference (bind) mesh.")
    blend_radius = In(float, default=0.0, ge=0.0, doc=_BLEND_RADIUS)
    binding = Out(WrapBinding, doc="The wrap binding, for curve_wrap.")

    def compute(self, i):
        _check_wrap_inputs(i.curve, i.reference)
        return {"binding": bind_wrap(i.reference.points, i.reference.faces, i.curve.points,
                                     i.blend_radius, i.curve.degree)}


@register_node("curve_wrap", version=1)
class CurveWrap(Node):
    """A curve bound to a reference mesh, rebuilt on the deformed mesh every frame (for curves on,
    above or inside the surface). Connect `binding` from curve_wrap_bind, or give `curve` and
    `reference` and it binds them once itself."""

    curve = In(Curve, default=None, doc="The reference curve R0 (bind pose); not needed when `binding` is connected.")
    reference = In(Mesh, default=None, doc="The reference (bind) mesh; not needed when `binding` is connected.")
    binding = In(WrapBinding, default=None, doc="A binding from curve_wrap_bind; overrides curve, reference and blend_radius.")
    mesh = In(Mesh, doc="The deformed mesh this frame (same topology as the reference).")
    blend_radius = In(float, default=0.0, ge=0.0, doc=_BLEND_RADIUS)
    out = Out(Curve, doc="The wrapped curve: the same control-point count and degree, moved with the mesh.")

    def compute(self, i):
        binding = i.binding
        if binding is None:
            if i.curve is None or i.reference is None:
                raise ValueError("connect `binding` (from curve_wrap_bind), or both `curve` and `reference`")
            _check_wrap_inputs(i.curve, i.reference)
            binding = i.memo("wrap_binding", lambda: bind_wrap(i.reference.points, i.reference.faces, i.curve.points,
                                                               i.blend_radius, i.curve.degree),
                             "curve", "reference", "blend_radius")
        if i.mesh.vertex_count != binding.vertex_count:
            raise ValueError(
                f"mesh: {i.mesh.name!r} has {i.mesh.vertex_count} vertices but the curve was bound to a mesh of "
                f"{binding.vertex_count}; wire a deformed copy of the reference mesh")
        return {"out": Curve(frozen(apply_wrap(binding, i.mesh.points)), binding.degree)}
