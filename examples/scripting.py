"""Scripting a rig from Python: load, edit, evaluate, measure, save.

Run from the repository root: ``.venv/bin/python examples/scripting.py [OUT_FOLDER]``. It loads
the arm rig, turns the bicep up, compares the skinned and resculpted elbow over the clip, and
writes the edited rig and the full-bend mesh (OBJ) to OUT_FOLDER (default: out/).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import rigraph
from rigraph.formats import write_obj

ROOT = Path(__file__).resolve().parent.parent


def main(out: Path) -> None:
    threadpool_limits(1, user_api="blas")  # the kernels use numba's threads (see README)
    rig = rigraph.load(ROOT / "rigs" / "arm.yaml")
    rig.set("bicep.volume_envelope", 1.5)  # an entry param reaches the resculptor's apply node
    rig.set("bicep/flex.amount", {"keys": [[1, 0.0], [12, 1.0]], "interpolation": "smooth"})

    largest = 0.0
    for frame, outputs in rig.frames():
        resculpted = outputs["mesh"].points
        skinned = rig.pull("skin.out", frame).points
        largest = max(largest, float(np.linalg.norm(resculpted - skinned, axis=1).max()))
    counts, reads = rig.compute_counts(), rig.read_counts()
    print(f"{rig.name}: {rig.frame_range[1] - rig.frame_range[0] + 1} frames; the resculptors moved the skin "
          f"by up to {largest:.4f} units")
    print(f"  binds computed or read from the persistent cache {counts['bicep/bind'] + reads['bicep/bind']} time(s), "
          f"applies computed {counts['bicep/apply']}: bind-time work is not redone")

    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "arm_full_bend.obj", rig.evaluate(18)["mesh"])
    rig.save(out / "arm_edited.yaml")
    print(f"  wrote {out / 'arm_full_bend.obj'} and {out / 'arm_edited.yaml'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "out")
