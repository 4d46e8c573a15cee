"""USD that DCCs read right: units and up axis from the source, st from TEXCOORD_0, normals and
extent per frame, curves as B-splines with widths, usd-core's compliance checks, and the
UsdSkel bake skinned by usd-core against the glTF one."""
import numpy as np
import pytest

import rigraph
from nodes.algo.normals import normals_function
from nodes.io.gltf import load_gltf, surface_mesh
from tests.helpers import MODELS, ROOT, needs_models
from tests.interchange import GltfPlayback, exported, usd_compliance_problems, usdskel_playback

RIGS = ROOT / "rigs"
CESIUM = MODELS / "CesiumMan" / "glTF-Binary" / "CesiumMan.glb"
_exports: dict = {}


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    def make(rig, suffix, *flags, frames=None):
        return exported(_exports, tmp_path_factory, RIGS / f"{rig}.yaml", suffix, *flags, frames=frames)
    return make


def written_mesh(path, prim="/rig/mesh"):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    return stage, UsdGeom.Mesh(stage.GetPrimAtPath(prim))


@needs_models()
def test_cesium_man_comes_in_metres_y_up_with_its_uvs_normals_and_extent(export):
    from pxr import UsdGeom

    path = export("cesium_man", ".usda", frames="1-6")
    stage, mesh = written_mesh(path)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    source = surface_mesh(load_gltf(CESIUM), 0)
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetTypeName() == "texCoord2f[]" and st.GetInterpolation() == UsdGeom.Tokens.vertex
    uv = load_gltf(CESIUM).accessor(load_gltf(CESIUM).document.meshes[0].primitives[0].attributes.TEXCOORD_0, "uv")
    assert np.abs(np.asarray(st.Get()) - np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])).max() < 1e-6
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    assert not UsdGeom.PrimvarsAPI(mesh).HasPrimvar("normals")     # it would shadow the per-frame normals
    normals_of = normals_function(source.points, source.faces, source.primvars["normals"])
    rig = rigraph.load(RIGS / "cesium_man.yaml")
    assert len(mesh.GetNormalsAttr().GetTimeSamples()) == 6 and len(mesh.GetExtentAttr().GetTimeSamples()) == 6
    for frame in (1, 4, 6):
        points = rig.evaluate(frame)["mesh"].points
        normals = np.asarray(mesh.GetNormalsAttr().Get(frame))
        assert np.abs(normals - normals_of(points)).max() < 1e-6
        extent = np.asarray(mesh.GetExtentAttr().Get(frame))
        assert np.abs(extent - [points.min(axis=0), points.max(axis=0)]).max() < 1e-6


def test_procedural_characters_are_written_in_metres_y_up_with_normals(export):
    from pxr import UsdGeom

    stage, mesh = written_mesh(export("arm", ".usda", frames="1-3"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    normals = np.asarray(mesh.GetNormalsAttr().Get(2))
    assert normals.shape == (len(mesh.GetPointsAttr().Get(2)), 3)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert not UsdGeom.PrimvarsAPI(mesh).HasPrimvar("st")             # the source has no UVs


def test_curves_are_cubic_bsplines_with_widths_and_extent(export):
    from pxr import Usd, UsdGeom

    from nodes.algo.uniform_bspline import uniform_bspline_points

    path = export("neck", ".usda", frames="1-4")
    stage = Usd.Stage.Open(str(path))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/rig/bulge_curve"))
    assert (curves.GetTypeAttr().Get(), curves.GetBasisAttr().Get(), curves.GetWrapAttr().Get()) == (
        "cubic", "bspline", "nonperiodic")
    rig = rigraph.load(RIGS / "neck.yaml")
    curve = rig.evaluate(3)["bulge_curve"]
    assert list(curves.GetCurveVertexCountsAttr().Get()) == [len(curve.points)]
    assert np.abs(np.asarray(curves.GetPointsAttr().Get(3)) - uniform_bspline_points(curve)).max() < 1e-6
    assert np.allclose(curves.GetWidthsAttr().Get(), [0.005]) and curves.GetWidthsInterpolation() == "constant"
    assert len(curves.GetExtentAttr().GetTimeSamples()) == 4


SHOWCASE = [("neck", None), ("arm", "1-8"), ("layered", "1-8"), pytest.param("cesium_man", "1-8", marks=needs_models())]


@pytest.mark.parametrize("rig, frames", SHOWCASE)
@pytest.mark.parametrize("flags", [(), ("--bake", "skel")])
def test_every_showcase_export_passes_the_compliance_checks(export, rig, frames, flags):
    assert usd_compliance_problems(export(rig, ".usda", *flags, frames=frames)) == []


@pytest.mark.parametrize("rig, frames, targets", [("neck", "1-12", "8"), ("layered", "1-8", "4"),
                                                  pytest.param("cesium_man", "1-16", "16", marks=needs_models())])
def test_a_skel_bake_skinned_by_usd_core_equals_the_gltf_playback(export, rig, frames, targets):
    usd = export(rig, ".usdc", "--bake", "skel", "--bake-targets", targets, frames=frames)
    glb = export(rig, ".glb", "--bake-targets", targets, frames=frames)
    start, end = (int(f) for f in frames.split("-"))
    played = usdskel_playback(usd, range(start, end + 1))
    diagonal = load_gltf(glb).mesh(0).bounding_box_diagonal()
    playback = GltfPlayback(glb)
    moved = 0.0
    for frame, points in played.items():
        expected = playback(frame, 24.0)
        assert np.abs(points - expected).max() <= 1e-5 * diagonal, frame
        moved = max(moved, np.abs(expected - played[start]).max())
    assert moved > 0.01 * diagonal                                  # the character does move


def test_the_skel_bake_is_a_skeleton_an_animation_and_blend_shapes(export):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(export("neck", ".usdc", "--bake", "skel", "--bake-targets", "8", frames="1-12")))
    root = stage.GetPrimAtPath("/rig/mesh")
    assert root.IsA(UsdSkel.Root)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/rig/mesh/Skeleton"))
    animation = UsdSkel.Animation(stage.GetPrimAtPath("/rig/mesh/Animation"))
    joints = skeleton.GetJointsAttr().Get()
    assert len(joints) == len(animation.GetJointsAttr().Get()) and "neck_0" in joints[1]
    assert len(animation.GetBlendShapesAttr().Get()) == 8
    assert len(animation.GetBlendShapeWeightsAttr().GetTimeSamples()) == 12
    meshes = [p for p in root.GetChildren() if p.GetTypeName() == "Mesh"]
    shapes = [p for p in meshes[0].GetChildren() if p.IsA(UsdSkel.BlendShape)]
    assert len(shapes) == 8 and UsdSkel.BindingAPI(meshes[0]).GetSkinningMethodAttr().Get() == "classicLinear"
