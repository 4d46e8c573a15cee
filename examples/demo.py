"""`make demo`: evaluate every showcase rig and write its pictures and USD file to out/.

For each rig in SHOWCASE: ``out/<rig>.png`` (reference, kinematic and resculpted side by side at
the rig's most telling frame), ``out/<rig>.gif`` (the whole clip) and ``out/<rig>.usda`` (the
animated result, readable by any USD application). A rig that needs the real characters in
../shared/models is skipped with a message when they are absent.

Then the resculptor's peers (``rigs/compare.yaml``): ``out/compare.png``, one panel per stack
(LBS, DQS, offset curve skinning, wire, lattice, delta mush, resculptor) at the bent elbow, each
titled with its measured figures and coloured by how far it moved from LBS, and
``out/compare.gif``, the whole clip.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

import rigraph
from rigraph.cli import quiet_blas_threads
from rigraph.formats import open_writer
from rigraph.render import Panel, render_animation, render_panels
from rigraph.viewer import render_rig

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"
MODELS = ROOT.parent / "shared" / "models"

#: rig file, frame for the still picture (None: the rig's last frame), needs ../shared/models
SHOWCASE = [
    ("neck", 14, False),
    ("arm", 18, False),
    ("layered", 14, False),
    ("cesium_man", 11, True),
    ("fox", 24, True),
]


def main() -> int:
    quiet_blas_threads()
    OUT.mkdir(exist_ok=True)
    written = []
    for name, still, needs_models in SHOWCASE:
        path = ROOT / "rigs" / f"{name}.yaml"
        if needs_models and not MODELS.is_dir():
            print(f"skipped {name}: the real characters are not at {MODELS}")
            continue
        started = time.perf_counter()
        rig = rigraph.load(path)
        start, end = rig.frame_range
        frames = list(range(start, end + 1))
        usd = OUT / f"{name}.usda"
        with open_writer(usd, frames, rig.fps, rig) as writer:
            for frame, values in rig.frames(start, end):
                writer.write(frame, values)
        picture = OUT / f"{name}.png"
        render_rig(rig, picture, [still if still is not None else end], weights=True)
        animation = OUT / f"{name}.gif"
        render_rig(rig, animation, frames)
        written += [picture, animation, usd]
        print(f"{name}: {len(frames)} frames in {time.perf_counter() - started:.1f}s -> "
              f"{picture.relative_to(ROOT)}, {animation.relative_to(ROOT)}, {usd.relative_to(ROOT)}")
    written += compare()
    print(f"\n{len(written)} files in {OUT}")
    return 0


#: The comparison's telling frame (the elbow at 100 degrees) and its measures: the bent region
#: is the arm within 0.1 of the elbow along the arm (+X); its inside is +Y.
COMPARE_FRAME = 18
BEND = dict(inner=[0.0, 1.0, 0.0], axis=[1.0, 0.0, 0.0], reach=0.1, cell=0.001, exclusion=0.04)
TITLES = {"linear": "LBS", "dual_quaternion": "DQS", "offset_curve": "offset curve", "wire": "wire",
          "lattice": "lattice", "delta_mush": "delta mush", "resculptor": "resculptor"}


def compare_figures(rig, frame=COMPARE_FRAME) -> dict:
    """Each stack's figures at ``frame`` (:func:`nodes.algo.measure.bend_figures`)."""
    from nodes.algo.measure import bend_figures

    rest = rig.pull("arm.mesh")
    rest_elbow = np.linalg.inv(rig.pull("arm.binding").inverse_bind[1])[:3, 3]  # joint 1 is the elbow
    elbow = rig.pull("anim.pose", frame).matrices[1, :3, 3]
    return {name: bend_figures(rig.pull(f"{name}.out", frame).points, rest.faces, rest.points, elbow, rest_elbow,
                               **BEND) for name in rig.stacks}


def compare_panels(rig, frame, figures=None) -> list:
    """One panel per stack, coloured by its distance from the LBS stack."""
    lbs = rig.pull("linear.out", frame)
    panels = []
    for name in rig.stacks:
        mesh = rig.pull(f"{name}.out", frame)
        title = TITLES.get(name, name)
        if figures:
            f = figures[name]
            title += f"\nvolume {100 * f['volume']:+.1f}%, crease {100 * f['crease']:.0f}%"
        panels.append(Panel(title, mesh, colors=np.linalg.norm(mesh.points - lbs.points, axis=1),
                            color_range=(0.0, 0.02), color_label="moved from LBS"))
    return panels


def compare():
    """``out/compare.png`` and ``out/compare.gif`` of ``rigs/compare.yaml``."""
    started = time.perf_counter()
    rig = rigraph.load(ROOT / "rigs" / "compare.yaml")
    camera = {key: float(value) for key, value in (rig.view or {}).items()}
    picture, animation = OUT / "compare.png", OUT / "compare.gif"
    panels = compare_panels(rig, COMPARE_FRAME, compare_figures(rig))
    render_panels(panels, picture, size=(330 * len(panels), 470), caption="colour: distance moved from LBS",
                  title=f"The resculptor's peers: an elbow bent to 100 degrees (frame {COMPARE_FRAME})", **camera)
    start, end = rig.frame_range
    frames = list(range(start, end + 1))
    render_animation([compare_panels(rig, f) for f in frames], animation, fps=rig.fps, title="compare",
                     captions=[f"frame {f}" for f in frames], size=(270 * len(panels), 340), **camera)
    print(f"compare: {len(rig.stacks)} stacks in {time.perf_counter() - started:.1f}s -> "
          f"{picture.relative_to(ROOT)}, {animation.relative_to(ROOT)}")
    return [picture, animation]


if __name__ == "__main__":
    sys.exit(main())
