"""Shared by the export tests: the Khronos glTF-Validator, usd-core's compliance checks, and
playing exported files back with our own glTF reader and with usd-core's UsdSkel."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import ROOT

#: Where `make` installs the validator (npm install --prefix .venv/node gltf-validator).
VALIDATOR = ROOT / ".venv" / "node" / "node_modules" / "gltf-validator"

_SCRIPT = """
const fs = require('fs');
const validator = require(process.argv[1]);
const data = fs.readFileSync(process.argv[2]);
validator.validateBytes(new Uint8Array(data), {maxIssues: 0, writeTimestamp: false})
  .then((report) => console.log(JSON.stringify(report.issues)),
        (error) => { console.error(String(error)); process.exit(3); });
"""


def needs_gltf_validator():
    """Skip marker for tests that run the Khronos glTF-Validator (installed by `make`)."""
    node = shutil.which("node")
    reason = ("node is not installed" if node is None else
              f"the Khronos glTF-Validator is not installed at {VALIDATOR} (`make` installs it with npm)")
    return pytest.mark.skipif(node is None or not VALIDATOR.is_dir(), reason=reason)


def gltf_issues(path) -> dict:
    """The validator's ``issues`` (numErrors, numWarnings, messages...) for a .glb/.gltf."""
    done = subprocess.run(["node", "-e", _SCRIPT, str(VALIDATOR), str(path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def gltf_errors(path) -> list[str]:
    issues = gltf_issues(path)
    return [f"{m['code']} at {m.get('pointer', '?')}: {m['message']}" for m in issues["messages"] if m["severity"] == 0]


def usd_compliance_problems(path) -> list[str]:
    """Errors and failed checks of usd-core's ``UsdUtils.ComplianceChecker``; usd-core 26.8
    removed it for the UsdValidation framework, whose registered validators then run instead
    (their errors)."""
    from pxr import Usd, UsdUtils

    checker = getattr(UsdUtils, "ComplianceChecker", None)
    if checker is not None:
        instance = checker()
        instance.CheckCompliance(str(path))
        return list(instance.GetErrors()) + list(instance.GetFailedChecks())
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors if e.GetType() == UsdValidation.ValidationErrorType.Error]


class GltfPlayback:
    """The first mesh of an exported glTF as glTF plays it, read once with our reader:
    ``playback(frame, fps)`` is #V by 3, LBS (when skinned) of the bind points plus the weighted
    morph targets."""

    def __init__(self, path):
        from nodes.io.gltf import load_gltf, morph_targets

        self.document = load_gltf(path)
        self.index = self.document.find_mesh(None)
        self.clip = 0 if self.document.clip_names() else None
        self.bind = self.document.mesh(self.index).points
        self.targets = morph_targets(self.document, self.index)
        skinned = bool(self.document.instances_of(self.index))
        self.binding = self.document.binding(self.index, 0) if skinned else None

    def __call__(self, frame: float, fps: float) -> np.ndarray:
        from nodes.algo.skinning import skin_points_lbs_reference, skinning_matrices
        from nodes.io.gltf import morph_weights

        time = frame / fps
        points = self.bind + np.tensordot(morph_weights(self.document, self.clip, self.index, time), self.targets,
                                          axes=1)
        if self.binding is None:
            return points
        pose = self.document.pose(self.clip, time)
        matrices = skinning_matrices(pose.matrices, self.binding.joint_nodes, self.binding.inverse_bind)
        return skin_points_lbs_reference(points, matrices, self.binding.indices, self.binding.weights)


def usdskel_playback(path, frames) -> dict:
    """frame -> #V by 3 points of the first skinned mesh of a UsdSkel stage, blend shapes and
    skinning computed by usd-core (UsdSkel.Cache, BlendShapeQuery, SkinningQuery)."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root)))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    binding = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)[0]
    skeleton = cache.GetSkelQuery(binding.GetSkeleton())
    target = binding.GetSkinningTargets()[0]
    prim = target.GetPrim()
    rest = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    shapes = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
    point_indices, offsets = shapes.ComputeBlendShapePointIndices(), shapes.ComputeSubShapePointOffsets()
    result = {}
    for frame in frames:
        time = Usd.TimeCode(float(frame))
        weights = skeleton.GetAnimQuery().ComputeBlendShapeWeights(time)
        mapper = target.GetBlendShapeMapper()
        if mapper is not None and not mapper.IsNull():
            weights = mapper.Remap(weights)
        sub_weights, shape_indices, sub_indices = shapes.ComputeSubShapeWeights(weights)
        points = Vt.Vec3fArray(rest)
        assert shapes.ComputeDeformedPoints(sub_weights, shape_indices, sub_indices, point_indices, offsets, points)
        assert target.ComputeSkinnedPoints(skeleton.ComputeSkinningTransforms(time), points, time)
        result[frame] = np.asarray(points, dtype=np.float64)
    return result


def run_cli(*arguments) -> int:
    from rigraph.cli import main

    return main([str(a) for a in arguments])


def exported(cache: dict, tmp_path_factory, rig: Path, suffix: str, *flags, frames: str | None = None) -> Path:
    """``rigraph run rig --out <tmp>/<rig><suffix> flags...`` once per session and arguments."""
    key = (str(rig), suffix, flags, frames)
    if key not in cache:
        out = tmp_path_factory.mktemp("export") / f"{Path(rig).stem}{suffix}"
        arguments = ["run", rig, "--out", out, *flags] + (["--frames", frames] if frames else [])
        assert run_cli(*arguments) == 0
        cache[key] = out
    return cache[key]


def rig_lbs(rig, output: str, frame: float) -> np.ndarray:
    """#V by 3: what glTF's LBS alone makes of the rig's output at ``frame`` (the bind mesh
    skinned linearly by the output's skin and pose): the rig's output minus this is what the
    bake has to carry."""
    from nodes.algo.skinning import skin_points_lbs_reference, skinning_matrices
    from nodes.io.character import trace_mesh_output

    graph = rig.graph
    source, skin = trace_mesh_output(graph, rig.outputs[output])
    bind = graph.pull(source, float(frame)).points
    if skin is None:
        return bind
    binding = graph.pull(graph.source(f"{skin}.binding"), float(frame))
    pose = graph.pull(graph.source(f"{skin}.pose"), float(frame))
    matrices = skinning_matrices(pose.matrices, binding.joint_nodes, binding.inverse_bind)
    return skin_points_lbs_reference(bind, matrices, binding.indices, binding.weights)
