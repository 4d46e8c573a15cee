"""Pictures of a rig: its reference, kinematic and resculpted meshes side by side.

For one stack of a rig (the first, or the one named), each frame gives three panels:

- **reference**: the stack's source mesh (the bind state) with the composite entries' reference
  curves, optionally coloured by their weights;
- **kinematic**: the output of the last plain deformer (the skinning), with the wrapped curves;
- **resculpted**: the stack's result with the resculpted curves, coloured by how far each vertex
  moved away from the kinematic mesh.

Curve values are drawn through their ``sample(count)`` method when they have one (the node
library's curves do), else through their control points.
"""
from __future__ import annotations

import numpy as np

CURVE_SAMPLES = 96


def _curve_points(value):
    sample = getattr(value, "sample", None)
    if callable(sample):
        return np.asarray(sample(CURVE_SAMPLES))
    return np.asarray(value.points)


def panels_at(rig, frame: float, stack: str | None = None, weights: bool = False):
    """The three :class:`~rigraph.render.Panel` of ``stack`` at ``frame``."""
    from .render import Panel

    stacks = rig.stacks
    if not stacks:
        raise ValueError(f"rig {rig.name!r} has no stack to draw")
    name = stack or next(iter(stacks))
    if name not in stacks:
        raise ValueError(f"rig {rig.name!r} has no stack {name!r} (stacks: {', '.join(stacks)})")
    info = stacks[name]
    composites = [entry for entry in info["entries"] if entry in rig.composites]
    graph = rig.graph
    plugs = [info["source"], info["kinematic"], info["out"]]
    views = [rig.views(entry) for entry in composites]  # an entry shows only the views it has
    curve_plugs = {kind: [view[kind] for view in views if kind in view]
                   for kind in ("reference_curve", "kinematic_curve", "resculpted_curve")}
    weight_plugs = [view["weights"] for view in views if "weights" in view] if weights else []
    everything = plugs + [p for kind in curve_plugs.values() for p in kind] + weight_plugs
    values = dict(zip(everything, graph.pull_many(everything, float(frame))))
    reference, kinematic, result = (values[p] for p in plugs)
    reference_colors = None
    if weight_plugs:
        reference_colors = np.max([np.asarray(values[p], dtype=float) for p in weight_plugs], axis=0)
    moved = np.linalg.norm(result.points - kinematic.points, axis=1)
    curves = {kind: [_curve_points(values[p]) for p in kind_plugs] for kind, kind_plugs in curve_plugs.items()}
    return [
        Panel("reference" + (" (weights)" if weights else ""), reference, curves["reference_curve"],
              reference_colors, color_range=(0.0, 1.0) if weights else None, color_label="weight"),
        Panel("kinematic", kinematic, curves["kinematic_curve"], None),
        Panel("resculpted", result, curves["resculpted_curve"], moved if composites else None,
              color_label="moved by the resculptors"),
    ]


def render_rig(rig, out, frames, stack: str | None = None, weights: bool = False) -> None:
    """Write ``out``: a .png of the first of ``frames``, or a .gif of them all.

    The camera comes from the rig file's optional ``view: {azimuth: deg, elevation: deg}``.
    """
    from .render import render_animation, render_panels

    frames = list(frames)
    camera = {key: float(value) for key, value in (rig.view or {}).items() if key in ("azimuth", "elevation")}
    if str(out).lower().endswith(".gif"):
        clip = [panels_at(rig, f, stack, weights) for f in frames]
        _share_color_range(clip)
        render_animation(clip, out, fps=rig.fps, title=rig.name, captions=[f"frame {f}" for f in frames], **camera)
    else:
        render_panels(panels_at(rig, frames[0], stack, weights), out, title=f"{rig.name}, frame {frames[0]}",
                      **camera)


def _share_color_range(clip) -> None:
    """One colour scale for a panel across every frame, so an animation's colours do not flicker."""
    for column in range(len(clip[0])):
        highest = 0.0
        for panels in clip:
            colors = panels[column].colors
            if colors is not None and panels[column].color_range is None and len(colors):
                highest = max(highest, float(np.nanmax(colors)))
        for panels in clip:
            if panels[column].colors is not None and panels[column].color_range is None:
                panels[column].color_range = (0.0, highest if highest > 0 else 1.0)
