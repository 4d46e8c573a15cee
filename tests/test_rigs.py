"""Every rig in rigs/ loads, evaluates, and shows the property it exists to show."""
import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

import rigraph
from nodes.algo.curve import closest_parameters, derivative
from tests.helpers import MODELS

RIGS = Path(__file__).resolve().parent.parent / "rigs"
REAL = {"cesium_man"}


def mesh_volume(mesh):
    p, f = mesh.points, mesh.faces
    return float(np.einsum("ij,ij->i", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])).sum() / 6.0)


@pytest.mark.parametrize("path", sorted(RIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_rig_evaluates_its_first_and_last_frame(path):
    if path.stem in REAL and not MODELS.is_dir():
        pytest.skip(f"needs the real characters at {MODELS}")
    rig = rigraph.load(path)
    start, end = rig.frame_range
    for frame in (start, end):
        for name, value in rig.evaluate(frame).items():
            points = getattr(value, "points", None)
            if points is not None:
                assert np.all(np.isfinite(points)), (path.stem, name, frame)
                assert not points.flags.writeable


def test_neck_resculptor_changes_the_volume_less_than_the_skinning():
    rig = rigraph.load(RIGS / "neck.yaml")
    rest = mesh_volume(rig.pull("bust.mesh"))
    for frame in (8, 14, 38):  # nodding, fully nodded, turned and tilted
        kinematic = mesh_volume(rig.pull("skin.out", frame))
        resculpted = mesh_volume(rig.evaluate(frame)["mesh"])
        assert abs(resculpted - rest) < abs(kinematic - rest), frame
    assert abs(mesh_volume(rig.evaluate(1)["mesh"]) - rest) < 1e-9 * rest  # the rest pose is the rest shape


def test_arm_skin_slides_along_the_elbow_curve_in_arclength_mode_only():
    rig = rigraph.load(RIGS / "arm.yaml")
    frame = 18  # full bend
    below = rig.pull("bicep.out", frame)
    slid = rig.evaluate(frame)["mesh"].points
    curve = rig.pull("slide/wrap.out", frame)
    weights = rig.pull("slide/bind.weights")
    near = weights > 0.5
    assert near.sum() > 20
    motion = slid[near] - below.points[near]
    u, _ = closest_parameters(curve, below.points[near])
    tangent = derivative(curve, u)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    along = np.abs(np.einsum("ij,ij->i", motion, tangent))
    assert np.linalg.norm(motion, axis=1).max() > 1e-3  # it does slide
    assert along.sum() > 0.8 * np.linalg.norm(motion, axis=1).sum()  # and mostly along the curve
    rig.set("slide.parameterization", "parametric")
    assert np.array_equal(rig.evaluate(frame)["mesh"].points, below.points)  # an unchanged curve moves nothing


def swapped_document(path, stack, first, second):
    document = yaml.safe_load(path.read_text())
    entries = document["stacks"][stack]["deformers"]
    names = [next(iter(entry)) for entry in entries]
    i, j = names.index(first), names.index(second)
    entries[i], entries[j] = entries[j], entries[i]
    return document


def test_layered_swapping_two_resculptors_changes_the_result(tmp_path):
    path = RIGS / "layered.yaml"
    original = rigraph.load(path).evaluate(16)["mesh"].points
    swapped_path = tmp_path / "layered.yaml"
    swapped_path.write_text(yaml.safe_dump(swapped_document(path, "body", "jiggle", "ridge")))
    swapped = rigraph.load(swapped_path).evaluate(16)["mesh"].points
    assert np.abs(swapped - original).max() > 1e-3
