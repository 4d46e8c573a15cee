"""Every rig in rigs/ loads, evaluates, and shows the property it exists to show."""
from pathlib import Path

import numpy as np

from rigraph.values import sample_curve
import pytest
import yaml

import rigraph
from nodes.algo.curve import closest_parameters, derivative
from tests.helpers import MODELS

RIGS = Path(__file__).resolve().parent.parent / "rigs"
REAL = {"cesium_man", "fox"}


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


def test_run_writes_usd_with_curves_and_each_resculptors_weights(tmp_path):
    from pxr import Usd, UsdGeom

    from nodes.algo.uniform_bspline import evaluate_uniform_bspline
    from rigraph.cli import main

    out = tmp_path / "neck.usda"
    assert main(["run", str(RIGS / "neck.yaml"), "--frames", "1-6", "--out", str(out)]) == 0
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/rig/mesh"))
    names = {primvar.GetPrimvarName() for primvar in UsdGeom.PrimvarsAPI(mesh).GetPrimvars()}
    assert {"bulge_weight", "bulge_volume_weight"} <= names
    rig = rigraph.load(RIGS / "neck.yaml")
    for frame in (1, 4, 6):
        expected = rig.evaluate(frame)
        written = np.asarray(mesh.GetPointsAttr().Get(frame))
        assert np.allclose(written, expected["mesh"].points, atol=1e-6)
        curve = np.asarray(UsdGeom.BasisCurves(stage.GetPrimAtPath("/rig/bulge_curve")).GetPointsAttr().Get(frame))
        drawn = evaluate_uniform_bspline(curve, np.linspace(0.0, len(curve) - 3, 64))  # USD's B-spline basis
        assert np.allclose(drawn, sample_curve(expected["bulge_curve"], 64), atol=1e-6)


@pytest.mark.skipif(not MODELS.is_dir(), reason=f"needs the real characters at {MODELS}")
def test_run_writes_cesium_mans_walk_as_usd_and_an_obj_sequence(tmp_path):
    from pxr import Usd, UsdGeom

    from rigraph.cli import main

    assert main(["run", str(RIGS / "cesium_man.yaml"), "--frames", "1-47", "--out", str(tmp_path / "walk.usdc")]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "walk.usdc"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (1, 47, 24)
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/rig/mesh")).GetPointsAttr()
    assert len(points.GetTimeSamples()) == 47
    assert main(["run", str(RIGS / "cesium_man.yaml"), "--frames", "1-5", "--out", str(tmp_path / "walk.####.obj")]) == 0
    assert sorted(p.name for p in tmp_path.glob("walk.*.obj")) == [f"walk.{k:04d}.obj" for k in range(1, 6)]


def test_render_writes_a_picture_and_an_animation(tmp_path, capsys):
    from PIL import Image

    from rigraph.cli import main

    picture, animation = tmp_path / "arm.png", tmp_path / "arm.gif"
    assert main(["render", str(RIGS / "arm.yaml"), "--frame", "18", "--out", str(picture), "--weights"]) == 0
    assert main(["render", str(RIGS / "arm.yaml"), "--frames", "1-3", "--out", str(animation)]) == 0
    with Image.open(picture) as image:
        assert image.size[0] > 2 * image.size[1]  # three panels side by side
    with Image.open(animation) as image:
        assert image.n_frames == 3
    assert main(["render", str(RIGS / "arm.yaml"), "--frames", "1-3", "--out", str(tmp_path / "x.png")]) == 2
    assert "written as .gif" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.skipif(not MODELS.is_dir(), reason=f"needs the real characters at {MODELS}")
def test_cesium_man_resculptor_moves_only_the_thigh_it_reaches():
    rig = rigraph.load(RIGS / "cesium_man.yaml")
    reach = (rig.pull("knee/bind.weights") > 0) | (rig.pull("knee/bind.volume_weights") > 0)
    assert 0 < reach.sum() < 0.1 * len(reach)
    for frame in (5, 9, 30):
        skinned = rig.pull("skin.out", frame).points
        result = rig.evaluate(frame)["mesh"].points
        assert np.array_equal(result[~reach], skinned[~reach])  # untouched beyond the falloff
    moved = np.linalg.norm(rig.evaluate(11)["mesh"].points - rig.pull("skin.out", 11).points, axis=1)
    assert moved.max() > 0.02  # the bent knee bulges the thigh by more than 2 cm (the demo's frame)
    assert_seams_closed(rig, (5, 11, 30))


def assert_seams_closed(rig, frames):
    """Copies of one bind point (glTF splits vertices at seams) end at one point, every frame."""
    from nodes.algo.topology import weld_surface

    reference = rig.evaluate(rig.frame_range[0])["mesh"]
    weld = weld_surface(reference.points, reference.faces).weld
    order = np.argsort(weld, kind="stable")
    first = np.searchsorted(weld[order], weld)  # each vertex's first copy, in sorted order
    for frame in frames:
        points = rig.evaluate(frame)["mesh"].points
        gap = np.linalg.norm(points - points[order[first]], axis=1).max()
        assert gap <= 1e-9 * reference.bounding_box_diagonal(), (frame, gap)


@pytest.mark.skipif(not MODELS.is_dir(), reason=f"needs the real characters at {MODELS}")
def test_the_fox_tail_lags_with_dynamics_and_no_seam_opens():
    rig = rigraph.load(RIGS / "fox.yaml")
    length = rig.pull("body.mesh").bounding_box_diagonal()
    start, end = rig.frame_range
    assert np.array_equal(rig.pull("tail/apply.out", start).points, rig.pull("skin.out", start).points)  # at rest
    lag = max(np.linalg.norm(rig.pull("tail/apply.out", frame).points - rig.pull("skin.out", frame).points,
                             axis=1).max() for frame in (9, 18, 24))
    assert lag > 0.05 * length  # the tail visibly trails the run
    reach = rig.pull("tail.weights") > 0
    assert 0.05 * len(reach) < reach.sum() < 0.3 * len(reach)  # the tail, welded across its split faces
    assert_seams_closed(rig, (start, 9, 24, end))
