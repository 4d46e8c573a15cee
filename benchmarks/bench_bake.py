"""The glTF/UsdSkel bake: playback error against the number of morph targets K.

For each showcase rig (``neck``: LBS and a resculptor; ``layered``: DQS, dynamics and a ridge;
``cesium_man``: DQS and a resculptor, when ../shared/models is there) every frame's
correction is taken in bind space through the inverse of that frame's LBS (as
:mod:`nodes.io.character` does), then fitted with K targets two ways, in the same run:

- ``svd``: the truncated SVD the exporter uses (the least-squares optimum, weights free);
- ``pca``: a centred PCA, one target spent on the mean (weight 1 at every frame) and K - 1
  principal components.

Each prints, per K, the largest world-space playback error (the bind-space error carried by each
frame's LBS) as a percentage of the largest correction, the RMS error in the same unit, and the
fit's time. A last line per rig exports the default bake (K = 8) with ``rigraph run --out x.glb``
and plays the file back with our glTF reader (float32 storage included).

Run: ``python benchmarks/bench_bake.py``.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import rigraph  # noqa: E402
from nodes.algo.bake import bind_space_corrections, blend_skinning_matrices, fit_morph_targets  # noqa: E402
from nodes.algo.skinning import skinning_matrices  # noqa: E402
from nodes.io.character import trace_mesh_output  # noqa: E402
from rigraph.cli import main  # noqa: E402
from tests.interchange import GltfPlayback  # noqa: E402

MODELS = ROOT.parent / "shared" / "models"
COUNTS = (1, 2, 4, 8, 12, 16, 24, 32)


def collect(rig):
    """Per frame: the rig's output, the blended LBS matrices and the bind-space correction."""
    graph = rig.graph
    source, skin = trace_mesh_output(graph, rig.outputs["mesh"])
    start, end = rig.frame_range
    bind = graph.pull(source, start).points
    binding = graph.pull(graph.source(f"{skin}.binding"), start)
    outputs, blends, corrections = [], [], []
    for frame in range(start, end + 1):
        out = rig.evaluate(frame)["mesh"].points
        pose = graph.pull(graph.source(f"{skin}.pose"), frame)
        blended = blend_skinning_matrices(skinning_matrices(pose.matrices, binding.joint_nodes, binding.inverse_bind),
                                          binding.indices, binding.weights)
        outputs.append(out)
        blends.append(blended)
        corrections.append(bind_space_corrections(out, bind, blended).astype(np.float32))
    return np.stack(outputs), np.stack(blends), np.stack(corrections), bind


def world_errors(blends, residuals):
    """#F by #V world-space lengths of bind-space residuals carried by each frame's LBS."""
    return np.linalg.norm(np.einsum("fvij,fvj->fvi", blends[..., :3], residuals), axis=-1)


def fit_pca(corrections, count):
    mean = corrections.mean(axis=0)
    reconstruction = np.broadcast_to(mean, corrections.shape).astype(np.float64)
    if count > 1:
        fit = fit_morph_targets(corrections - mean, count - 1)
        reconstruction = reconstruction + np.einsum("fk,kvi->fvi", fit.weights, fit.targets)
    return reconstruction


def bench(name, path):
    rig = rigraph.load(path)
    outputs, blends, corrections, bind = collect(rig)
    lbs = np.einsum("fvij,vj->fvi", blends[..., :3], bind) + blends[..., 3]
    largest = float(np.linalg.norm(outputs - lbs, axis=-1).max())
    frames = len(corrections)
    print(f"\n{name}: {frames} frames, {corrections.shape[1]} vertices, largest correction {1000 * largest:.2f} mm "
          f"(corrections kept: {corrections.nbytes / 1e6:.2f} MB float32)")
    print(f"{'K':>3}  {'svd max %':>9}  {'svd rms %':>9}  {'fit ms':>7}  {'pca max %':>9}  {'pca rms %':>9}")
    for count in [k for k in COUNTS if k <= frames]:
        started = time.perf_counter()
        fit = fit_morph_targets(corrections, count)
        seconds = time.perf_counter() - started
        svd = world_errors(blends, np.einsum("fk,kvi->fvi", fit.weights, fit.targets) - corrections)
        pca = world_errors(blends, fit_pca(corrections, count) - corrections)
        print(f"{count:>3}  {100 * svd.max() / largest:>9.3f}  {100 * np.sqrt(np.mean(svd ** 2)) / largest:>9.4f}  "
              f"{1000 * seconds:>7.2f}  {100 * pca.max() / largest:>9.3f}  "
              f"{100 * np.sqrt(np.mean(pca ** 2)) / largest:>9.4f}")
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / f"{name}.glb"
        started = time.perf_counter()
        assert main(["run", str(path), "--out", str(out)]) == 0
        seconds = time.perf_counter() - started
        start, _ = rig.frame_range
        playback = GltfPlayback(out)
        error = max(np.linalg.norm(playback(start + f, rig.fps) - outputs[f], axis=1).max() for f in range(frames))
        print(f"exported with K = 8 ({out.stat().st_size / 1e6:.2f} MB, run and write {seconds:.2f} s): playback "
              f"error {100 * error / largest:.3f}% of the largest correction")


if __name__ == "__main__":
    from rigraph.cli import quiet_blas_threads

    quiet_blas_threads()
    for rig in ("neck", "layered"):
        bench(rig, ROOT / "rigs" / f"{rig}.yaml")
    if MODELS.is_dir():
        bench("cesium_man", ROOT / "rigs" / "cesium_man.yaml")
    else:
        print(f"\ncesium_man skipped: no models at {MODELS}")
