"""`make demo`: evaluate every showcase rig and write its pictures and USD file to out/.

For each rig in SHOWCASE: ``out/<rig>.png`` (reference, kinematic and resculpted side by side at
the rig's most telling frame), ``out/<rig>.gif`` (the whole clip) and ``out/<rig>.usda`` (the
animated result, readable by any USD application). A rig that needs the real characters in
../shared/models is skipped with a message when they are absent.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import rigraph
from rigraph.cli import quiet_blas_threads
from rigraph.formats import open_writer
from rigraph.viewer import render_rig

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out"
MODELS = ROOT.parent / "shared" / "models"

#: rig file, frame for the still picture (None: the rig's last frame), needs ../shared/models
SHOWCASE = [
    ("neck", 14, False),
    ("arm", 18, False),
    ("layered", 14, False),
    ("cesium_man", 20, True),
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
    print(f"\n{len(written)} files in {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
