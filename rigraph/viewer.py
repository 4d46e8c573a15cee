"""Pictures of a rig: its reference, kinematic and resculpted meshes side by side.

For one stack of a rig (the first, or the one named), each frame gives up to three panels:

- **reference**: the stack's source mesh (the bind state) with the composite entries' reference
  curves, optionally coloured by their weights;
- **kinematic**: the output of the last plain deformer (the skinning), with the wrapped curves;
- **resculpted**: the stack's result with the resculpted curves, coloured by how far each vertex
  moved away from the kinematic mesh, optionally with the kinematic mesh as a ghost behind it
  (left out when the stack has no composite entry after its last plain deformer: it would be
  the kinematic panel again).

rigraph's world is Y-up (glTF's convention, and the one its USD files declare), and every panel
shows +Y up. A bind mesh is not always authored in that world: CesiumMan's and RiggedFigure's
glTF bind meshes are Z-up, and only the skinning (whose inverse bind matrices carry the turn)
stands them up. So the reference panel turns the bind mesh by :func:`upright_turn`, the quarter
turn that best carries it onto the kinematic mesh at the rig's first frame: a bind mesh that is
already Y-up is left as it is, and the pose itself never tilts the reference. The reference is
framed apart from the posed panels (it has its own extent), the kinematic and resculpted panels
share their framing so that they compare pixel for pixel.

Curves are drawn sampled densely (:func:`rigraph.values.sample_curve`); other values with
``points`` through those points.
"""
from __future__ import annotations

import itertools

import numpy as np

from .values import Curve, sample_curve

CURVE_SAMPLES = 96
#: Displacements below this fraction of the mesh's bounding-box diagonal are not coloured (they
#: are numerical noise, not a resculptor's work).
DISPLACEMENT_FLOOR = 1e-4

_AXES = "XYZ"


def _curve_points(value):
    if isinstance(value, Curve):
        return sample_curve(value, CURVE_SAMPLES)
    return np.asarray(value.points)


def _quarter_turns() -> np.ndarray:
    """The 24 rotations that map the coordinate axes onto the coordinate axes (24 by 3 by 3)."""
    turns = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            matrix[range(3), order] = signs
            if np.linalg.det(matrix) > 0:
                turns.append(matrix)
    return np.array(turns)


_TURNS = _quarter_turns()


def upright_turn(reference: np.ndarray, posed: np.ndarray) -> np.ndarray:
    """The 3 by 3 rotation among the 24 axis-to-axis quarter turns nearest to the rigid rotation
    that best carries ``reference`` onto ``posed`` (both #V by 3, the same vertices; the best
    rotation in the least-squares sense, Kabsch's, about the centroids).

    Applied to the bind mesh (``reference @ turn.T``), it shows the bind mesh in the posed mesh's
    up axis: a Z-up bind mesh skinned into a Y-up world turns by a quarter turn about X, while a
    bind mesh already in the posed mesh's orientation gets the identity (a pose bends a mesh by
    less than 45 degrees overall, so it never tilts the reference). Different vertex counts or
    fewer than 3 vertices give the identity.
    """
    reference = np.asarray(reference, dtype=np.float64)
    posed = np.asarray(posed, dtype=np.float64)
    if reference.shape != posed.shape or len(reference) < 3:
        return np.eye(3)
    a = reference - reference.mean(axis=0)
    b = posed - posed.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    best = vt.T @ np.diag([1.0, 1.0, d]) @ u.T  # posed ~ best @ reference
    return _TURNS[np.argmax(np.einsum("kij,ij->k", _TURNS, best))].copy()


def describe_turn(turn: np.ndarray) -> str:
    """Which axis of the bind mesh ``turn`` shows up, as "+Z" (empty for the identity)."""
    if np.allclose(turn, np.eye(3)):
        return ""
    row = turn[1]  # world +Y = turn @ e_k, so e_k is the row of turn that maps onto Y
    axis = int(np.argmax(np.abs(row)))
    return f"{'+' if row[axis] > 0 else '-'}{_AXES[axis]}"


def _stack(rig, stack: str | None):
    stacks = rig.stacks
    if not stacks:
        raise ValueError(f"rig {rig.name!r} has no stack to draw")
    name = stack or next(iter(stacks))
    if name not in stacks:
        raise ValueError(f"rig {rig.name!r} has no stack {name!r} (stacks: {', '.join(stacks)})")
    return stacks[name]


def reference_turn(rig, stack: str | None = None) -> np.ndarray:
    """:func:`upright_turn` of ``stack``'s source mesh onto its kinematic mesh at the rig's first
    frame: how the reference panel is turned to stand in the rig's up axis."""
    info = _stack(rig, stack)
    first = float(rig.frame_range[0])
    source, kinematic = rig.graph.pull_many([info["source"], info["kinematic"]], first)
    return upright_turn(source.points, kinematic.points)


def panels_at(rig, frame: float, stack: str | None = None, weights: bool = False, curves: bool = True,
              ghost: bool = False, turn: np.ndarray | None = None):
    """The :class:`~rigraph.render.Panel` list of ``stack`` at ``frame``.

    ``curves``: draw the resculptors' curves; ``ghost``: draw the kinematic mesh behind the
    resculpted one; ``turn``: the rotation of the reference panel (default
    :func:`reference_turn`; give it to keep it fixed over an animation).
    """
    from .render import Panel

    info = _stack(rig, stack)
    composites = [entry for entry in info["entries"] if entry in rig.composites]
    resculpted = info["out"] != info["kinematic"]
    turn = reference_turn(rig, stack) if turn is None else np.asarray(turn, dtype=np.float64)
    plugs = [info["source"], info["kinematic"], info["out"]]
    views = [rig.views(entry) for entry in composites]  # an entry shows only the views it has
    kinds = ("reference_curve", "kinematic_curve", "resculpted_curve") if curves else ()
    curve_plugs = {kind: [view[kind] for view in views if kind in view] for kind in kinds}
    weight_plugs = [view["weights"] for view in views if "weights" in view] if weights else []
    everything = plugs + [p for kind in curve_plugs.values() for p in kind] + weight_plugs
    values = dict(zip(everything, rig.graph.pull_many(everything, float(frame))))
    reference, kinematic, result = (values[p] for p in plugs)
    drawn = {kind: [_curve_points(values[p]) for p in kind_plugs] for kind, kind_plugs in curve_plugs.items()}
    reference_colors = None
    if weight_plugs:
        reference_colors = np.max([np.asarray(values[p], dtype=float) for p in weight_plugs], axis=0)
    up = describe_turn(turn)
    title = "reference" + (f" (bind {up} up)" if up else "") + (", weights" if weights else "")
    panels = [
        Panel(title, reference.with_points(reference.points @ turn.T),
              [points @ turn.T for points in drawn.get("reference_curve", [])],
              reference_colors, color_range=(0.0, 1.0) if weights else None, color_label="weight",
              framing="reference"),
        Panel("kinematic", kinematic, drawn.get("kinematic_curve", []), None, framing="posed"),
    ]
    if resculpted:
        moved = np.linalg.norm(result.points - kinematic.points, axis=1)
        panels.append(Panel("resculpted" + (" over the kinematic ghost" if ghost else ""), result,
                            drawn.get("resculpted_curve", []), moved if composites else None,
                            color_label="moved by the resculptors",
                            color_floor=DISPLACEMENT_FLOOR * kinematic.bounding_box_diagonal(),
                            ghost=kinematic if ghost else None, framing="posed"))
    return panels


def render_rig(rig, out, frames, stack: str | None = None, weights: bool = False, curves: bool = True,
               ghost: bool = False, size=None) -> None:
    """Write ``out``: a .png of the first of ``frames``, or a .gif of them all.

    ``curves`` and ``ghost`` as in :func:`panels_at`; ``size`` is (width, height) in pixels. The
    camera comes from the rig file's optional ``view: {azimuth: deg, elevation: deg}``.
    """
    from .render import render_animation, render_panels

    frames = list(frames)
    camera = {key: float(value) for key, value in (rig.view or {}).items() if key in ("azimuth", "elevation")}
    turn = reference_turn(rig, stack)
    options = dict(stack=stack, weights=weights, curves=curves, ghost=ghost, turn=turn)
    if str(out).lower().endswith(".gif"):
        clip = [panels_at(rig, f, **options) for f in frames]
        _share_color_range(clip)
        render_animation(clip, out, fps=rig.fps, title=rig.name, captions=[f"frame {f}" for f in frames],
                         size=size, **camera)
    else:
        render_panels(panels_at(rig, frames[0], **options), out, title=f"{rig.name}, frame {frames[0]}",
                      size=size, **camera)


def _share_color_range(clip) -> None:
    """One colour scale for a panel across every frame, so an animation's colours do not flicker."""
    for column in range(len(clip[0])):
        highest = 0.0
        for panels in clip:
            panel = panels[column]
            if panel.colors is not None and panel.color_range is None and len(panel.colors):
                highest = max(highest, float(np.nanmax(panel.colors)), panel.color_floor)
        for panels in clip:
            if panels[column].colors is not None and panels[column].color_range is None:
                panels[column].color_range = (0.0, highest if highest > 0 else 1.0)
