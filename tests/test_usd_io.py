"""USD: meshes written by the rig writer read back through usd-core, and a UsdSkel character
built here from a glTF model skins through usd_mesh/usd_animation like the glTF path."""
from pathlib import Path

import numpy as np
import pytest

from rigraph.formats import write_outputs
from rigraph.values import Mesh
from nodes.algo.transforms import euler_to_quat, trs_to_matrix
from nodes.io.gltf import load_gltf
from nodes.kinematics import GltfAnimation, GltfMesh, MeshFile, Skin, UsdAnimation, UsdMesh
from tests.helpers import MODELS, needs_models, run_node

RNG = np.random.default_rng(11)


def frames_of_meshes(count, vertices=30):
    faces = RNG.integers(0, vertices, size=(20, 3))
    base = RNG.normal(size=(vertices, 3))
    return [Mesh(base + 0.1 * k, faces, {"weight": np.linspace(0, 1, vertices) * k,
                                         "colour": np.tile([k, 0.5, 1.0], (vertices, 1))}, "body")
            for k in range(count)]


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_written_meshes_read_back_at_every_frame(tmp_path, suffix):
    from pxr import Usd, UsdGeom

    frames = [1.0, 2.0, 3.0, 4.0, 5.0]
    body = frames_of_meshes(len(frames))
    other = [m.with_points(m.points * 2.0) for m in body]
    path = tmp_path / f"out{suffix}"
    write_outputs(path, frames, 30.0, {"body": body, "other shape": other, "count": [1.0] * 5})
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 30.0 and stage.GetFramesPerSecond() == 30.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 5.0)
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert [m.GetPrim().GetName() for m in meshes] == ["body", "other_shape"]
    for usd_mesh, values in zip(meshes, (body, other)):
        indices = np.asarray(usd_mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
        assert np.array_equal(indices, values[0].faces)
        primvars = UsdGeom.PrimvarsAPI(usd_mesh)
        for frame, mesh in zip(frames, values):
            points = np.asarray(usd_mesh.GetPointsAttr().Get(frame))
            assert np.allclose(points, mesh.points, atol=1e-6)
            assert np.allclose(np.asarray(primvars.GetPrimvar("weight").Get(frame)), mesh.primvars["weight"], atol=1e-6)
            assert np.allclose(np.asarray(primvars.GetPrimvar("colour").Get(frame)), mesh.primvars["colour"], atol=1e-6)
        assert primvars.GetPrimvar("weight").GetInterpolation() == UsdGeom.Tokens.vertex
    static = run_node(MeshFile, path=str(path))["mesh"]             # the first frame, as a static mesh
    assert np.allclose(static.points, body[0].points, atol=1e-6) and np.array_equal(static.faces, body[0].faces)


def test_the_stage_takes_units_and_up_axis_from_the_source_and_writes_normals_and_extent(tmp_path):
    from pxr import Usd, UsdGeom

    from nodes.algo.normals import mesh_normals
    from nodes.values import Curve

    bodies = [m.with_metadata(up_axis="Z", meters_per_unit=0.01) for m in frames_of_meshes(2)]
    polyline = Curve([[0, 0, 0], [1, 0, 0], [1, 1, 0]], degree=1)
    path = tmp_path / "units.usda"
    write_outputs(path, [1.0, 2.0], 24.0, {"body": bodies, "wire": [polyline, polyline]})
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/rig/body"))
    for frame, body in zip((1.0, 2.0), bodies):
        assert np.allclose(mesh.GetNormalsAttr().Get(frame), mesh_normals(bodies[0])(body.points), atol=1e-6)
        assert np.allclose(mesh.GetExtentAttr().Get(frame), [body.points.min(0), body.points.max(0)], atol=1e-6)
    wire = UsdGeom.BasisCurves(stage.GetPrimAtPath("/rig/wire"))
    assert wire.GetTypeAttr().Get() == "linear" and np.allclose(wire.GetPointsAttr().Get(1.0), polyline.points)
    assert np.allclose(wire.GetWidthsAttr().Get(), [0.5])          # 5 mm in centimetres


def test_writer_leaves_nothing_behind_on_failure(tmp_path):
    path = tmp_path / "nothing.usda"
    with pytest.raises(ValueError, match="no mesh output"):
        write_outputs(path, [1.0], 24.0, {"count": [1.0]})
    assert list(tmp_path.iterdir()) == []


# -- a UsdSkel character made from a glTF one ---------------------------------------------------

def usdskel_from_gltf(gltf_path, usd_path, method, fps=24.0):
    """Author a UsdSkel stage equivalent to the glTF character's first skin and first clip.

    The Skeleton sits under a transformed Xform, the mesh has a non-identity geomBindTransform
    and its own joint order (a shuffle of the skin's), so every mapping of the reader is exercised.
    """
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    document = load_gltf(gltf_path)
    index = document.find_mesh(None)
    mesh, binding = document.mesh(index), document.binding(index, 0)
    clip = document.clip(0)
    skel_nodes = np.sort(binding.joint_nodes)                 # file order is parents first
    in_skeleton = set(skel_nodes.tolist())
    parents = []
    for node in skel_nodes:
        parent = document.parents[node]
        while parent >= 0 and parent not in in_skeleton:
            parent = document.parents[parent]
        parents.append(parent)
    paths = {}
    for node, parent in zip(skel_nodes, parents):
        paths[node] = f"j{node}" if parent < 0 else f"{paths[parent]}/j{node}"
    skel_paths = [paths[n] for n in skel_nodes]
    position = {n: k for k, n in enumerate(skel_nodes)}
    parent_rows = np.array([position[p] if p >= 0 else -1 for p in parents])

    rows = lambda m: Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(m, -1, -2)))
    place = trs_to_matrix([0.5, -1.0, 2.0], euler_to_quat([10.0, 40.0, -20.0]), [1.0, 1.0, 1.0])
    geom_bind = trs_to_matrix([0.1, 0.2, -0.3], euler_to_quat([0.0, -30.0, 15.0]), [1.0, 1.0, 1.0])
    to_skel = np.linalg.inv(place)

    def local_of(world):                                      # world: #J by 4 by 4, skeleton order
        skel_space = to_skel @ world
        local = skel_space.copy()
        has_parent = parent_rows >= 0
        local[has_parent] = np.linalg.inv(skel_space[parent_rows[has_parent]]) @ skel_space[has_parent]
        return local

    stage = Usd.Stage.CreateNew(str(usd_path))
    stage.SetTimeCodesPerSecond(fps)
    keys = np.unique(np.concatenate([g.times.ravel() for g in clip.groups]))
    frames = np.arange(int(np.floor(keys[0] * fps)), int(np.ceil(keys[-1] * fps)) + 1)
    stage.SetStartTimeCode(float(frames[0]))
    stage.SetEndTimeCode(float(frames[-1]))
    UsdSkel.Root.Define(stage, "/Character")
    xform = UsdGeom.Xform.Define(stage, "/Character/Place")
    xform.AddTransformOp().Set(Gf.Matrix4d(place.T.tolist()))
    skeleton = UsdSkel.Skeleton.Define(stage, "/Character/Place/Skel")
    skeleton.CreateJointsAttr(skel_paths)
    bind_world = np.linalg.inv(binding.inverse_bind)
    order = np.argsort(binding.joint_nodes)                  # binding row of each skeleton joint
    skeleton.CreateBindTransformsAttr(rows(to_skel @ bind_world[order]))
    skeleton.CreateRestTransformsAttr(rows(local_of(bind_world[order])))
    animation = UsdSkel.Animation.Define(stage, "/Character/Place/Skel/Anim")
    animation.CreateJointsAttr(skel_paths)
    translations, rotations, scales = (animation.CreateTranslationsAttr(), animation.CreateRotationsAttr(),
                                       animation.CreateScalesAttr())
    for frame in frames:
        world = document.pose(0, frame / fps).matrices[skel_nodes]
        t, r, s = UsdSkel.DecomposeTransforms(rows(local_of(world)))
        translations.Set(t, float(frame))
        rotations.Set(r, float(frame))
        scales.Set(s, float(frame))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])

    usd_mesh = UsdGeom.Mesh.Define(stage, "/Character/Body")
    # mesh points in world = place @ geom_bind @ stored, so store geom_bind^-1 @ place^-1 @ POSITION
    skel_points = mesh.points @ to_skel[:3, :3].T + to_skel[:3, 3]
    stored = (skel_points - geom_bind[:3, 3]) @ geom_bind[:3, :3]          # geom_bind is rigid
    usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(stored.astype(np.float32)))
    usd_mesh.CreateFaceVertexCountsAttr([3] * len(mesh.faces))
    usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.faces.astype(np.int32).ravel()))
    api = UsdSkel.BindingAPI.Apply(usd_mesh.GetPrim())
    api.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    shuffle = np.random.default_rng(5).permutation(len(binding.joint_nodes))  # the mesh's own joint order
    api.CreateJointsAttr([paths[n] for n in binding.joint_nodes[shuffle]])
    indices = np.argsort(shuffle)[binding.indices]
    width = binding.indices.shape[1]
    api.CreateJointIndicesPrimvar(False, width).Set(Vt.IntArray.FromNumpy(indices.astype(np.int32).ravel()))
    api.CreateJointWeightsPrimvar(False, width).Set(Vt.FloatArray.FromNumpy(binding.weights.astype(np.float32).ravel()))
    api.CreateGeomBindTransformAttr(Gf.Matrix4d(geom_bind.T.tolist()))
    api.CreateSkinningMethodAttr("dualQuaternion" if method == "dual_quaternion" else "classicLinear")
    stage.Save()
    return frames


@needs_models()
@pytest.mark.parametrize("model", ["CesiumMan/glTF-Binary/CesiumMan.glb", "RiggedFigure/glTF-Binary/RiggedFigure.glb",
                                   "SimpleSkin/glTF-Embedded/SimpleSkin.gltf"])
@pytest.mark.parametrize("method", ["linear", "dual_quaternion"])
def test_usdskel_character_skins_like_the_gltf_one(tmp_path, model, method):
    gltf_path = str(MODELS / model)
    usd_path = tmp_path / "character.usda"
    frames = usdskel_from_gltf(gltf_path, usd_path, method)
    from_gltf = run_node(GltfMesh, path=gltf_path)
    from_usd = run_node(UsdMesh, path=str(usd_path))
    assert from_usd["method"] == method
    diagonal = from_gltf["mesh"].bounding_box_diagonal()
    assert np.abs(from_usd["mesh"].points - from_gltf["mesh"].points).max() <= 1e-6 * diagonal
    for frame in frames:
        gltf_pose = run_node(GltfAnimation, frame=frame, path=gltf_path)["pose"]
        usd_pose = run_node(UsdAnimation, frame=frame, path=str(usd_path))["pose"]
        a = run_node(Skin, mesh=from_gltf["mesh"], binding=from_gltf["binding"], pose=gltf_pose, method=method)["out"]
        b = run_node(Skin, mesh=from_usd["mesh"], binding=from_usd["binding"], pose=usd_pose,
                     method=from_usd["method"])["out"]
        assert np.abs(a.points - b.points).max() <= 1e-5 * diagonal, frame


def test_bad_usd_files_name_the_file(tmp_path):
    broken = tmp_path / "broken.usda"
    broken.write_text("#usda 1.0\ndef Mesh \"m\" {\n  point3f[] points = [(0, 0\n")
    for node in (UsdMesh, UsdAnimation):
        with pytest.raises(ValueError, match="broken.usda"):
            run_node(node, path=str(broken))
    with pytest.raises(ValueError, match="missing.usdc"):
        run_node(UsdMesh, path=str(tmp_path / "missing.usdc"))
    empty = tmp_path / "empty.usda"
    write_outputs(empty, [1.0], 24.0, {"m": frames_of_meshes(1)})
    with pytest.raises(ValueError, match="no skinned mesh"):
        run_node(UsdMesh, path=str(empty))


def two_usdskel_files(folder):
    """a.usda and b.usda: one UsdSkel character whose animation differs at frame 12; and the
    pose each gives there."""
    from rigraph.graph import Graph
    from tests.test_hostile_files import small_gltf, write_glb

    document, binary = small_gltf()
    write_glb(folder / "a.glb", document, binary)
    turned = np.array([[0, 0, 0, 1], [0.7071068, 0, 0, 0.7071068], [0, 0, 0, 1]], np.float32).tobytes()
    rotations = document["bufferViews"][document["accessors"][7]["bufferView"]]["byteOffset"]
    write_glb(folder / "b.glb", document, binary[:rotations] + turned + binary[rotations + len(turned):])
    poses = {}
    for name in "ab":
        usdskel_from_gltf(folder / f"{name}.glb", folder / f"{name}.usda", "linear")
        graph = Graph(persistent=False)
        graph.add_node("anim", "usd_animation", {"path": str(folder / f"{name}.usda")})
        poses[name] = graph.pull("anim.pose", 12.0).matrices
    assert not np.allclose(poses["a"], poses["b"])
    return poses


@pytest.mark.parametrize("edited", ["root", "sublayer"])
def test_a_usd_file_or_its_sublayer_edited_between_two_pulls_is_read_again(tmp_path, edited):
    """The engine keeps the parsed stage of the files' first bytes; Sdf's registry would hand
    that stage's layers back for their paths. An edited root file is opened afresh; an edited
    sublayer (one of the node's files too) is read again once the old stage has left."""
    import shutil

    from rigraph.graph import Graph

    poses = two_usdskel_files(tmp_path)
    (tmp_path / "layers").mkdir()
    if edited == "root":
        path, saved = tmp_path / "edited.usda", tmp_path / "edited.usda"
    else:
        path, saved = tmp_path / "root.usda", tmp_path / "layers" / "character.usda"
        path.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\n')
    shutil.copyfile(tmp_path / "a.usda", saved)
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(path)})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    shutil.copyfile(tmp_path / "b.usda", saved)  # saved over, while the first stage is cached
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["b"])


def test_a_layer_s_dependencies_are_its_bytes_now_while_something_holds_its_old_ones(tmp_path):
    """The files a layer names (part of its hash) are read from its bytes now, not from the
    layer of its old bytes that Sdf's registry hands back while anything holds it."""
    from pxr import Sdf

    from nodes.io.dependencies import usd_dependencies

    layer = tmp_path / "layer.usda"
    layer.write_text('#usda 1.0\n(\n    subLayers = [@./one.usda@]\n)\n')
    held = Sdf.Layer.FindOrOpen(str(layer))  # a stage of these bytes, say, kept by another graph
    assert usd_dependencies(layer) == [str(tmp_path / "one.usda")]
    layer.write_text('#usda 1.0\n(\n    subLayers = [@./two.usda@, @./layers/../one.usda@]\n)\n'
                     'def "A" (\n    prepend references = @/elsewhere/three.usda@\n)\n{\n}\n')
    assert sorted(usd_dependencies(layer)) == ["/elsewhere/three.usda", str(tmp_path / "one.usda"),
                                               str(tmp_path / "two.usda")]
    assert held.subLayerPaths == ["./one.usda"]  # the held layer is left as it was


@pytest.mark.parametrize("composition", ["sublayer", "nested sublayer", "reference"])
def test_a_layer_another_graph_holds_from_before_its_edit_is_refused_not_cached(tmp_path, composition):
    """A second graph in the process (a viewer beside a script) keeps a stage of a layer's
    first bytes, and Sdf's registry hands that layer to any stage opened meanwhile: composed,
    the old bytes would be cached under the new bytes' hash (and kept on disk). The reader
    refuses, saying which graph to pull first; once that one has read the new bytes, so does
    the other. Editing back works the same way round."""
    import shutil

    from rigraph.errors import ComputeError
    from rigraph.graph import Graph

    poses = two_usdskel_files(tmp_path)
    (tmp_path / "layers").mkdir()
    character = tmp_path / "layers" / "character.usda"
    shutil.copyfile(tmp_path / "a.usda", character)
    root = tmp_path / "root.usda"
    if composition == "sublayer":
        root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\n')
    elif composition == "nested sublayer":
        (tmp_path / "layers" / "middle.usda").write_text('#usda 1.0\n(\n    subLayers = [@character.usda@]\n)\n')
        root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/middle.usda@]\n)\n')
    else:
        root.write_text('#usda 1.0\ndef "Character" (\n    prepend references = @./layers/character.usda@</Character>\n)\n'
                        '{\n}\n')
    graphs = [Graph(persistent=False) for _ in range(2)]
    for graph in graphs:
        graph.add_node("anim", "usd_animation", {"path": str(root)})
        assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    for saved, first, second, frame in (("b", 0, 1, 5.0), ("a", 1, 0, 6.0)):
        shutil.copyfile(tmp_path / f"{saved}.usda", character)  # while both graphs hold a stage of the other bytes
        with pytest.raises(ComputeError, match="character.usda is held in this process with other content.*another graph"):
            graphs[first].pull("anim.pose", frame)  # (a frame not cached from these bytes' first reading)
        assert np.allclose(graphs[second].pull("anim.pose", 12.0).matrices, poses[saved])
        assert np.allclose(graphs[first].pull("anim.pose", 12.0).matrices, poses[saved])


def test_a_layer_held_elsewhere_is_composed_when_it_holds_what_its_file_holds(tmp_path):
    """The refusal compares content, not dates: a layer your code opened after the edit, one
    it edited and saved, and a file touched without a change all compose; one your code holds
    from before the edit, or edited without saving, is refused whoever holds it."""
    import os
    import shutil

    from pxr import Sdf

    from nodes.io.usd import UsdError, load_usd_skel

    poses = two_usdskel_files(tmp_path)
    character = tmp_path / "character.usda"
    shutil.copyfile(tmp_path / "a.usda", character)
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./character.usda@]\n)\n')

    def pose():
        document = load_usd_skel(root)
        return document.pose(document.meshes[0].skel_path, 12 / document.fps).matrices

    assert np.allclose(pose(), poses["a"])
    held = Sdf.Layer.FindOrOpen(str(character))  # your code's layer of a
    shutil.copyfile(tmp_path / "b.usda", character)
    with pytest.raises(UsdError, match="character.usda is held in this process with other content"):
        pose()
    held.Reload()
    assert np.allclose(pose(), poses["b"])
    os.utime(character)  # touched, same bytes
    assert np.allclose(pose(), poses["b"])
    held.GetPrimAtPath("/Character").SetInfo("documentation", "edited, not saved")
    with pytest.raises(UsdError, match="held in this process with other content"):
        pose()
    held.Save()
    pose()
    del held
    shutil.copyfile(tmp_path / "a.usda", character)
    opened_after = Sdf.Layer.FindOrOpen(str(character))  # your code's layer of the new bytes
    assert np.allclose(pose(), poses["a"]) and opened_after.realPath == str(character)


def test_the_dependency_finder_and_the_held_layer_check_never_map_the_user_s_files(tmp_path, monkeypatch):
    """Sdf maps the files it reads into memory, and a file an editor saves in place (truncated,
    then written) while mapped kills the process with SIGBUS: two threads pulling while a
    sublayer was saved so crashed in the finder's read. The finder and the check of a held
    layer parse a text layer from bytes read plainly (Sdf opens none of the user's files);
    binary layers are read with pread (USDC_USE_PREAD). What they find is unchanged."""
    import os
    import shutil

    from pxr import Sdf

    from nodes.io.dependencies import usd_dependencies
    from nodes.io.usd import _as_on_disk

    two_usdskel_files(tmp_path)
    (tmp_path / "layers").mkdir()
    character = tmp_path / "layers" / "character.usda"
    shutil.copyfile(tmp_path / "a.usda", character)
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\ndef "A" (\n clips = {\n'
                    '  dictionary d = {\n   asset[] assetPaths = [@./clips/c.1.usda@]\n   string primPath = "/A"\n'
                    '  }\n }\n)\n{\n}\n')
    held = Sdf.Layer.FindOrOpen(str(character))
    opened, real = [], Sdf.Layer.OpenAsAnonymous
    monkeypatch.setattr(Sdf.Layer, "OpenAsAnonymous", staticmethod(lambda path, *rest: opened.append(path) or
                                                                   real(path, *rest)))
    assert usd_dependencies(root) == [str(character), str(tmp_path / "clips" / "c.1.usda")]
    assert _as_on_disk(held)
    character.write_text(character.read_text().replace("Character", "Renamed"))
    assert not _as_on_disk(held)
    assert opened == [] and os.environ.get("USDC_USE_PREAD") == "1"


def test_a_layer_saved_while_a_stage_reads_it_is_compared_at_the_next_open(tmp_path, monkeypatch):
    """A sublayer saved between its read and the reader's look at its file (a save racing a
    parse): the layer holds the old bytes, the file the new ones. Its signature is not
    recorded then, so the next open that finds the layer still held compares it with its file
    and refuses, instead of composing the old bytes under the new bytes' hash."""
    import shutil

    from pxr import Usd

    from nodes.io.usd import UsdError, load_usd_skel

    poses = two_usdskel_files(tmp_path)
    character = tmp_path / "character.usda"
    shutil.copyfile(tmp_path / "a.usda", character)
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./character.usda@]\n)\n')
    real = Usd.Stage.Open

    def open_then_saved(*args, **kwargs):
        stage = real(*args, **kwargs)
        shutil.copyfile(tmp_path / "b.usda", character)
        return stage

    monkeypatch.setattr(Usd.Stage, "Open", staticmethod(open_then_saved))
    first = load_usd_skel(root)  # (its stage holds the layer of a)
    monkeypatch.setattr(Usd.Stage, "Open", real)
    with pytest.raises(UsdError, match="character.usda is held in this process with other content"):
        load_usd_skel(root)
    del first
    document = load_usd_skel(root)
    assert np.allclose(document.pose(document.meshes[0].skel_path, 12 / document.fps).matrices, poses["b"])


@pytest.mark.parametrize("composition", ["sublayer", "reference"])
def test_a_usd_file_s_relative_layers_resolve_beside_it_from_any_working_folder(tmp_path, monkeypatch, composition):
    from nodes.io.usd import read_usd_mesh

    (tmp_path / "layers").mkdir()
    (tmp_path / "layers" / "content.usda").write_text(
        '#usda 1.0\ndef Xform "Character"\n{\n    def Mesh "Body"\n    {\n'
        '        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n'
        '        int[] faceVertexCounts = [3]\n        int[] faceVertexIndices = [0, 1, 2]\n    }\n}\n')
    (tmp_path / "layers" / "nested.usda").write_text('#usda 1.0\n(\n    subLayers = [@./content.usda@]\n)\n')
    if composition == "sublayer":
        (tmp_path / "root.usda").write_text('#usda 1.0\n(\n    subLayers = [@./layers/nested.usda@]\n)\n')
    else:
        (tmp_path / "root.usda").write_text(
            '#usda 1.0\ndef "Character" (\n    prepend references = @./layers/content.usda@</Character>\n)\n{\n}\n')
    monkeypatch.chdir("/")  # not the file's folder
    mesh = read_usd_mesh(tmp_path / "root.usda")
    assert mesh.vertex_count == 3 and mesh.faces.tolist() == [[0, 1, 2]]


_MESH = ('def Mesh "Body" {{\n    point3f[] points.timeSamples = {{ 0: [({x}, 0, 0), (1, 0, 0), (0, 1, 0)], '
         '10: [({x}, 5, 0), (1, 0, 0), (0, 1, 0)] }}\n    int[] faceVertexCounts = [3]\n'
         '    int[] faceVertexIndices = [0, 1, 2]\n}}\n')


def _composition_cases(folder):
    """Root files that exercise what composing a stage involves, by name: time offsets of
    sublayers, payloads, variants, references (internal, with prim paths), nested relative,
    ``../`` and absolute paths, bare names found beside the root, asset attributes, a binary
    layer, a symlinked root whose folder holds other files than its target's."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    def write(relative, text):
        path = folder / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("#usda 1.0\n" + text)
        return path

    write("offsets/sub.usda", _MESH.format(x=1))
    write("offsets/root.usda", '(\n subLayers = [@./sub.usda@ (offset = 10; scale = 2)]\n timeCodesPerSecond = 30\n'
                               ' upAxis = "Z"\n metersPerUnit = 0.01\n)\n')
    write("payload/geo/p.usda", '(defaultPrim = "Body")\n' + _MESH.format(x=2))
    write("payload/root.usda", 'def "A" (\n prepend payload = @./geo/p.usda@\n) {}\n'
                               'def "B" (\n prepend payload = @./geo/p.usda@</Body> (offset = 5)\n) {}\n')
    write("variants/a.usda", '(defaultPrim = "Body")\n' + _MESH.format(x=3))
    write("variants/b/b.usda", '(defaultPrim = "Body")\n' + _MESH.format(x=4))
    write("variants/root.usda", 'def "C" (\n variants = { string look = "b" }\n prepend variantSets = "look"\n) {\n'
                                ' variantSet "look" = {\n  "a" ( prepend references = @./a.usda@ ) {}\n'
                                '  "b" ( prepend references = @./b/b.usda@ ) {}\n }\n}\n')
    write("references/lib.usda", 'def "Lib" {\n' + _MESH.format(x=5) + '}\n')
    write("references/root.usda", 'def "Src" {\n int x = 3\n}\ndef "Inst" ( prepend references = </Src> ) {}\n'
                                  'def "Ext" ( prepend references = @./lib.usda@</Lib/Body> (offset = -2) ) {}\n')
    write("nested/c/y.usda", 'def "Y" {\n int y = 1\n}\n')
    write("nested/a/b/z.usda", 'def "Z" {\n int z = 1\n}\n')
    write("nested/a/b/x.usda", '(\n subLayers = [@../../c/y.usda@, @./z.usda@]\n)\n')
    write("nested/abs.usda", 'def "Abs" {\n int a = 1\n}\n')
    write("nested/root.usda", f'(\n subLayers = [@./a/b/x.usda@, @{folder}/nested/abs.usda@]\n)\n')
    write("bare/shared.usda", '(defaultPrim = "Shared")\ndef "Shared" {\n int s = 1\n}\n')
    write("bare/sub/mid.usda", 'def "M" ( prepend references = @shared.usda@ ) {}\n')
    write("bare/root.usda", '(\n subLayers = [@sub/mid.usda@]\n)\n')
    (folder / "assets/sub/tex").mkdir(parents=True)
    (folder / "assets/sub/tex/a.png").write_bytes(b"png")
    (folder / "assets/tex").mkdir()
    (folder / "assets/tex/r.png").write_bytes(b"png")
    write("assets/sub/look.usda", 'def Shader "Tex" {\n asset inputs:file = @./tex/a.png@\n'
                                  ' asset[] inputs:files = [@./tex/a.png@, @./missing.png@]\n}\n')
    write("assets/root.usda", '(\n subLayers = [@./sub/look.usda@]\n)\ndef Shader "Root" {\n'
                              ' asset inputs:file = @./tex/r.png@\n}\n')
    (folder / "binary").mkdir()
    layer = Sdf.Layer.CreateNew(str(folder / "binary/geo.usdc"))
    stage = Usd.Stage.Open(layer)
    points = UsdGeom.Mesh.Define(stage, "/Body").GetPointsAttr()
    points.Set(Vt.Vec3fArray([(7, 0, 0), (1, 0, 0), (0, 1, 0)]), 0.0)
    points.Set(Vt.Vec3fArray([(7, 3, 0), (1, 0, 0), (0, 1, 0)]), 4.0)
    layer.Save()
    write("binary/root.usda", '(\n subLayers = [@./geo.usdc@ (offset = 2)]\n)\n')
    write("linked/real/root.usda", '(\n subLayers = [@./sub.usda@]\n)\n')
    write("linked/real/sub.usda", 'def "BesideTheTarget" {}\n')
    write("linked/here/sub.usda", 'def "BesideTheLink" {}\n')
    (folder / "linked/here/root.usda").symlink_to(folder / "linked/real/root.usda")
    return {name: folder / name / ("here/root.usda" if name == "linked" else "root.usda")
            for name in ("offsets", "payload", "variants", "references", "nested", "bare", "assets", "binary", "linked")}


def _composed(stage):
    """Everything a reader could read of ``stage``: each prim's type and attributes (values,
    time samples, assets' resolved paths) and the stage's metadata."""
    from pxr import Sdf

    found = {}
    for prim in stage.TraverseAll():
        values = {"type": str(prim.GetTypeName())}
        for attribute in prim.GetAttributes():
            times = attribute.GetTimeSamples()
            value = attribute.Get()
            if isinstance(value, Sdf.AssetPath):
                value = (value.path, value.resolvedPath)
            elif value is not None and not isinstance(value, (int, float, str)):
                value = str(value)
            values[attribute.GetName()] = (value, tuple(times), tuple(str(attribute.Get(t)) for t in times))
        found[str(prim.GetPath())] = values
    for key in ("upAxis", "metersPerUnit", "timeCodesPerSecond", "startTimeCode", "endTimeCode"):
        found[key] = str(stage.GetMetadata(key))
    return found


def test_a_usd_file_is_composed_as_usd_composes_it_from_any_working_folder(tmp_path, monkeypatch):
    """The reader opens the root layer afresh (an edited file is never read as it was) but
    must compose exactly what Usd.Stage.Open does, from the folders the file's hash covers:
    from a working folder without the files' names, and from one that holds each of them
    (another version of the character, say), where only bare names may be taken from it."""
    from pxr import Usd

    from nodes.io.dependencies import usd_dependencies
    from nodes.io.usd import _open_stage
    from rigraph.hashing import file_and_companions

    cases = _composition_cases(tmp_path / "cases")
    decoys = tmp_path / "elsewhere"
    for name in ("sub.usda", "geo/p.usda", "a.usda", "b/b.usda", "lib.usda", "a/b/x.usda", "sub/mid.usda",
                 "shared.usda", "sub/look.usda", "geo.usdc", "tex/r.png"):
        (decoys / name).parent.mkdir(parents=True, exist_ok=True)
        (decoys / name).write_text('#usda 1.0\n(defaultPrim = "Decoy")\ndef "Decoy" {\n int decoy = 1\n}\n')
    for folder in ("/", decoys):
        monkeypatch.chdir(folder)
        for name, path in cases.items():
            expected = _composed(Usd.Stage.Open(str(path)))
            assert _composed(_open_stage(path)) == expected, (folder, name)
        assert _composed(_open_stage(cases["linked"]))["/BesideTheLink"]
        assert usd_dependencies(cases["linked"]) == [str(tmp_path / "cases/linked/here/sub.usda")]  # as composed
    # a bare name not beside the layer naming it: the working folder's file where there is one
    # (USD's first choice), else the one beside the root; hashed where it was found, and before
    assert _composed(_open_stage(cases["bare"]))["/M"]["decoy"][0] == 1
    beside_its_layer = str(tmp_path / "cases/bare/sub/shared.usda")  # Ar's first place: hashed, missing
    assert file_and_companions(str(cases["bare"]))[2:] == [beside_its_layer, "shared.usda"]
    monkeypatch.chdir("/")
    assert _composed(_open_stage(cases["bare"]))["/M"]["s"][0] == 1
    assert file_and_companions(str(cases["bare"]))[2:] == [beside_its_layer, "shared.usda",
                                                           str(tmp_path / "cases/bare/shared.usda")]
    offsets = _composed(_open_stage(cases["offsets"]))["/Body"]["points"][1]
    # the sublayer's samples at 0 and 10: offset by 10, scaled by 2 and by 30 / 24 time codes a second
    assert offsets == (10.0, 35.0)


def test_the_value_clips_a_layer_names_are_part_of_its_hash(tmp_path):
    """Value clips are read through a layer's prims, not its composition arcs: editing one,
    even one named inside a variant, changes the hash of what reads the layer."""
    import shutil

    from rigraph.graph import Graph

    two_usdskel_files(tmp_path)
    clip = ('#usda 1.0\ndef "Clipped" {\n double x.timeSamples = {0: %d, 24: 2}\n}\n')
    (tmp_path / "clips").mkdir()
    for name in ("clip", "manifest", "in_variant"):
        (tmp_path / "clips" / f"{name}.usda").write_text(clip % 1)
    shutil.copyfile(tmp_path / "a.usda", tmp_path / "character.usda")
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./character.usda@]\n)\ndef "Clipped" (\n    clips = {\n'
                    '        dictionary default = {\n            asset[] assetPaths = [@./clips/clip.usda@]\n'
                    '            asset manifestAssetPath = @./clips/manifest.usda@\n            string primPath = "/Clipped"\n'
                    '            double2[] active = [(0, 0)]\n        }\n    }\n    variants = { string v = "x" }\n'
                    '    prepend variantSets = "v"\n) {\n    variantSet "v" = {\n        "x" (\n            clips = {\n'
                    '                dictionary other = { asset[] assetPaths = [@clips/in_variant.usda@] }\n'
                    '            }\n        ) {}\n    }\n}\n')
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    seen = {graph.output_hash("anim.pose")}
    for name in ("clip", "manifest", "in_variant"):
        (tmp_path / "clips" / f"{name}.usda").write_text(clip % 3)
        seen.add(graph.output_hash("anim.pose"))
    assert len(seen) == 4


@pytest.mark.parametrize("template, start, end, stride", [
    ("./clips/c.#.usda", 1, 3, 1), ("./clips/d.###.usda", 1, 2, 1), ("./clips/e.#.##.usda", 1, 2, 0.25),
    ("clips/f.##.usda", 0, 10, 5), ("./clips/g.###.usda", -2, 0, 1), ("./clips/h.##.#.usda", 1.9, 2.5, 0.33)])
def test_template_value_clips_are_hashed_as_usd_expands_them(tmp_path, template, start, end, stride):
    """A template clip set (per-frame caches: ``cache.###.usd``) names its files by pattern:
    the files USD composes (Usd.ClipsAPI) are hashed, whatever their number's formatting, and
    editing, adding or removing one misses; other files in the folder change nothing (a farm's
    staging folder beside the rig, say)."""
    import os
    import re

    from pxr import Usd

    from rigraph.hashing import file_and_companions, file_digest

    (tmp_path / "clips").mkdir()
    names = ["c.1", "c.2", "c.3", "d.001", "d.002", "e.1.00", "e.1.25", "e.1.50", "e.1.75", "e.2.00", "f.00", "f.05",
             "f.10", "g.-02", "g.-01", "g.000", "h.01.9", "h.02.2", "h.02.5"]
    for name in names:
        (tmp_path / "clips" / f"{name}.usda").write_text('#usda 1.0\ndef "A" {\n double x = 1\n}\n')
    root = tmp_path / "root.usda"
    root.write_text(f'#usda 1.0\ndef "A" (\n clips = {{\n  dictionary default = {{\n   string templateAssetPath = "{template}"\n'
                    f'   double templateStartTime = {start}\n   double templateEndTime = {end}\n'
                    f'   double templateStride = {stride}\n   string primPath = "/A"\n  }}\n }}\n)\n{{\n double x\n}}\n')
    stage = Usd.Stage.Open(str(root))
    composed = [p.resolvedPath for p in Usd.ClipsAPI(stage.GetPrimAtPath("/A")).ComputeClipAssetPaths()]
    companions = file_and_companions(str(root))
    assert len(composed) >= 2 and set(composed) <= set(companions)

    def hashed():
        return [file_digest(path) for path in file_and_companions(str(root))]

    before = hashed()
    far = re.sub(r"#+(?:\.#+)?", "999", os.path.basename(template))  # the pattern, far out of the range
    for unrelated in ("x.usda", far + ".bak"):
        (tmp_path / "clips" / unrelated).write_text("#usda 1.0\n")
    (tmp_path / "clips" / "staging").mkdir()
    assert hashed() == before
    (tmp_path / "clips" / far).write_text("#usda 1.0\n")  # (a stronger layer may set the range: hashed)
    assert hashed() != before
    before = hashed()
    with open(composed[-1], "a") as clip:
        clip.write('def "B" {\n}\n')
    edited = hashed()
    assert edited != before
    os.remove(composed[0])
    assert hashed() != edited


def test_clip_templates_sharing_a_folder_or_split_over_folders_are_all_hashed(tmp_path, monkeypatch):
    """Two templates in one folder are two listings; a bare-name template's clips are found
    one by one, so each place's are hashed (a clips folder beside the layer holding none)."""
    from rigraph.hashing import file_and_companions, file_digest

    (tmp_path / "rig" / "clips").mkdir(parents=True)
    (tmp_path / "rig" / "clips" / "README").write_text("not a clip")
    (tmp_path / "shot" / "clips").mkdir(parents=True)
    for name in ("body.1", "body.2", "face.1", "face.2"):
        (tmp_path / "shot" / "clips" / f"{name}.usda").write_text('#usda 1.0\ndef "A" {\n double x = 1\n}\n')
    sets = "".join(f'  dictionary {part} = {{\n   string templateAssetPath = "clips/{part}.#.usda"\n'
                   f'   double templateStartTime = 1\n   double templateEndTime = 2\n   double templateStride = 1\n'
                   f'   string primPath = "/A"\n  }}\n' for part in ("body", "face"))
    root = tmp_path / "rig" / "root.usda"
    root.write_text('#usda 1.0\ndef "A" (\n clips = {\n' + sets + ' }\n)\n{\n double x\n}\n')
    monkeypatch.chdir(tmp_path / "shot")
    hashed = [path for path in file_and_companions(str(root)) if path.endswith(".usda")]
    assert sorted(hashed)[1:] == [f"clips/{name}.usda" for name in ("body.1", "body.2", "face.1", "face.2")]
    before = [file_digest(path) for path in file_and_companions(str(root))]
    with open(tmp_path / "shot" / "clips" / "face.2.usda", "a") as clip:
        clip.write('def "B" {\n}\n')
    assert [file_digest(path) for path in file_and_companions(str(root))] != before


def test_a_file_written_beside_a_template_s_clips_keeps_the_hash_and_a_clip_added_misses(tmp_path):
    """The folder's listing is looked at again and its hash is the same (a farm writing its
    staging folder beside the rig); a clip added is noticed by the live graph."""
    from rigraph.graph import Graph

    poses = two_usdskel_files(tmp_path)
    (tmp_path / "clips").mkdir()
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./a.usda@]\n)\ndef "A" (\n clips = {\n  dictionary d = {\n'
                    '   string templateAssetPath = "./clips/c.#.usda"\n   string primPath = "/A"\n  }\n }\n)\n{\n}\n')
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    first = graph.output_hash("anim.pose")
    (tmp_path / "clips" / "notes.txt").write_text("staging")
    assert np.allclose(graph.pull("anim.pose", 13.0).matrices, graph.pull("anim.pose", 13.0).matrices)
    assert graph.output_hash("anim.pose") == first
    (tmp_path / "clips" / "c.1.usda").write_text("#usda 1.0\n")
    assert graph.output_hash("anim.pose") != first


def _character_in_a_sublayer(folder):
    """root.usda with layers/character.usda (a.usda's character) as its sublayer; the poses of
    a and b (two_usdskel_files)."""
    import shutil

    poses = two_usdskel_files(folder)
    (folder / "layers").mkdir()
    shutil.copyfile(folder / "a.usda", folder / "layers" / "character.usda")
    root = folder / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\n')
    return root, poses


def _character_with_clips(folder):
    """root.usda: layers/character.usda (a.usda's character) as a sublayer and a clip template
    with no clips yet (./clips/c.#.usda); the poses of a and b."""
    import shutil

    poses = two_usdskel_files(folder)
    (folder / "layers").mkdir()
    (folder / "clips").mkdir()
    shutil.copyfile(folder / "a.usda", folder / "layers" / "character.usda")
    root = folder / "root.usda"
    root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\ndef "A" (\n clips = {\n'
                    '  dictionary d = {\n   string templateAssetPath = "./clips/c.#.usda"\n   string primPath = "/A"\n'
                    '  }\n }\n)\n{\n}\n')
    return root, poses


def _counting_usd_parses(monkeypatch, during=None) -> list:
    import nodes.kinematics

    parses, real = [], nodes.kinematics.load_usd_skel

    def load(path):
        parses.append(path)
        if during is not None:
            during(len(parses))
        return real(path)

    monkeypatch.setattr(nodes.kinematics, "load_usd_skel", load)
    return parses


@pytest.mark.parametrize("between", ["touched", "written beside the clips", "another node added", "node replaced",
                                     "node replaced under another name"])
def test_a_kept_stage_leaves_when_its_layers_change_whatever_came_between(tmp_path, monkeypatch, between):
    """The stage a node parsed stays while its files hash alike (a touch, a farm's staging file
    beside the clips, a rehash of the graph: no parse again) and leaves once a layer changes,
    also when the node's frame comes from the cache in between, or the node is replaced. A
    stage left behind would hold the layer's old bytes, and every later read would be refused
    ("held in this process with other content")."""
    import os
    import shutil

    from rigraph.graph import Graph

    root, poses = _character_with_clips(tmp_path)
    parses = _counting_usd_parses(monkeypatch)
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    name = "anim"
    if between == "touched":
        os.utime(tmp_path / "layers" / "character.usda", ns=(2_000_000_000, 2_000_000_000))
    elif between == "written beside the clips":
        (tmp_path / "clips" / "notes.txt").write_text("staging")
    graph.pull("anim.pose", 12.0)  # (cached: the node asks for no stage)
    graph.pull("anim.pose", 13.0)
    assert len(parses) == 1
    if between == "another node added":
        graph.add_node("other", "usd_animation", {"path": str(tmp_path / "a.usda")})
        graph.output_hash("anim.pose")  # (every node rehashed, none pulled)
    shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")  # the artist saves the sublayer
    if between.startswith("node replaced"):
        graph.remove_node("anim")
        name = "anim" if between == "node replaced" else "anim2"
        graph.add_node(name, "usd_animation", {"path": str(root)})
    assert np.allclose(graph.pull(f"{name}.pose", 12.0).matrices, poses["b"])
    assert len(parses) == 2


def test_a_file_written_beside_the_clips_while_a_stage_is_parsed_keeps_the_stage(tmp_path, monkeypatch):
    """A farm writing its staging files into the template's folder while the node parses: the
    listing's names are what the hash covers, so the parse is not taken for one of changed
    files, and the stage is kept for the next frames."""
    from rigraph.graph import Graph

    root, poses = _character_with_clips(tmp_path)
    parses = _counting_usd_parses(monkeypatch, lambda count: (tmp_path / "clips" / f"swap{count}.tmp").write_text("x"))
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    first = graph.output_hash("anim.pose")
    frames = (12.0, 13.0, 14.0)
    computed = [graph.pull("anim.pose", frame) for frame in frames]
    assert all(graph.pull("anim.pose", frame) is pose for frame, pose in zip(frames, computed))  # (kept)
    assert len(parses) == 1 and graph.output_hash("anim.pose") == first
    assert np.allclose(computed[0].matrices, poses["a"])


def test_a_relative_path_is_hashed_again_in_another_working_folder(tmp_path, monkeypatch):
    """A relative path plug (a script's graph) and a move to another copy of the rig whose root
    file has the same bytes but whose sublayer differs: the graph reads what a fresh one reads
    there, and back in the first folder, the first folder's layers."""
    import shutil

    from rigraph.graph import Graph

    poses = two_usdskel_files(tmp_path)
    for version, pose in (("v1", "a"), ("v2", "b")):
        (tmp_path / version / "layers").mkdir(parents=True)
        shutil.copyfile(tmp_path / f"{pose}.usda", tmp_path / version / "layers" / "character.usda")
        (tmp_path / version / "root.usda").write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\n')
    monkeypatch.chdir(tmp_path / "v1")
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": "root.usda"})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    first = graph.output_hash("anim.pose")
    monkeypatch.chdir(tmp_path / "v2")
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["b"]) and graph.output_hash("anim.pose") != first
    monkeypatch.chdir(tmp_path / "v1")
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"]) and graph.output_hash("anim.pose") == first


@pytest.mark.parametrize("left", ["mesh set to another file", "mesh removed", "path set away and back",
                                  "path set over four files and back"])
def test_a_stage_a_node_leaves_stays_for_its_other_readers_and_for_the_way_back(tmp_path, monkeypatch, left):
    """A parsed stage is shared by the readers of one file and outlives a node that stops
    reading it (set to another file, removed) while the files hold: the other reader, or the
    node set back (two versions compared), parses nothing again."""
    import shutil

    from rigraph.graph import Graph

    two_usdskel_files(tmp_path)
    a, b = str(tmp_path / "a.usda"), str(tmp_path / "b.usda")
    parses = _counting_usd_parses(monkeypatch)
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": a})
    if left == "path set away and back":
        for frame, path in enumerate((a, b, a, b, a), 1):
            graph.set("anim.path", path)
            graph.pull("anim.pose", float(frame))  # (a new frame each: the node asks for its stage)
        assert parses == [a, b]
        return
    if left == "path set over four files and back":  # (the last two left are kept, no more)
        others = [str(tmp_path / f"{name}.usda") for name in "cd"]
        for other in others:
            shutil.copyfile(tmp_path / "a.usda", other)
        for frame, path in enumerate((a, b, *others, others[0], a), 1):
            graph.set("anim.path", path)
            graph.pull("anim.pose", float(frame))
        assert parses == [a, b, *others, a]
        return
    graph.add_node("mesh", "usd_mesh", {"path": a})
    graph.pull("mesh.mesh")
    graph.pull("anim.pose", 1.0)
    if left == "mesh removed":
        graph.remove_node("mesh")
    else:
        graph.set("mesh.path", b)
        graph.pull("mesh.mesh")
    graph.pull("anim.pose", 2.0)
    assert parses.count(a) == 1


def test_a_stage_of_a_file_no_node_reads_leaves_when_its_layers_change(tmp_path):
    """A stage kept for a path set away leaves when its sublayer is edited meanwhile: set back,
    the node reads the edit (a stage left behind would hold the old layer, refused)."""
    import shutil

    from rigraph.graph import Graph

    root, poses = _character_in_a_sublayer(tmp_path)
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"])
    graph.set("anim.path", str(tmp_path / "b.usda"))
    graph.pull("anim.pose", 12.0)
    shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")
    graph.pull("anim.pose", 13.0)
    graph.set("anim.path", str(root))
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["b"])


@pytest.mark.parametrize("saved", ["while its layers are listed", "while its bytes are hashed"])
def test_a_file_saved_while_its_layers_are_listed_is_listed_again(tmp_path, monkeypatch, saved):
    """The root saved after the finder's read of it, before or while its bytes are hashed: the
    companions listed are the old bytes', so the next pull lists them again, and a sublayer
    only the new bytes name is watched."""
    import os
    import shutil

    import rigraph.graph
    import rigraph.hashing
    from rigraph.graph import Graph

    poses = two_usdskel_files(tmp_path)
    (tmp_path / "layers").mkdir()
    shutil.copyfile(tmp_path / "a.usda", tmp_path / "layers" / "character.usda")
    root = tmp_path / "root.usda"
    shutil.copyfile(tmp_path / "a.usda", root)  # self-contained at first
    done = []

    def save_once(path):
        if not done and os.path.basename(str(path)) == "root.usda":  # the artist's save lands now
            done.append(path)
            root.write_text('#usda 1.0\n(\n    subLayers = [@./layers/character.usda@]\n)\n')

    if saved == "while its layers are listed":
        real = rigraph.hashing._companions[".usda"]
        monkeypatch.setitem(rigraph.hashing._companions, ".usda", lambda path: (real(path), save_once(path))[0])
    else:
        real = rigraph.graph.file_digest
        monkeypatch.setattr(rigraph.graph, "file_digest", lambda path: (save_once(path), real(path))[1])
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["a"]) and done
    shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")
    assert np.allclose(graph.pull("anim.pose", 12.0).matrices, poses["b"])


def test_a_clip_written_while_its_folder_is_listed_is_watched(tmp_path, monkeypatch):
    """A farm writes the first clip of a template while the engine lists the folder: the next
    pull lists it again, so the clip is watched and its edit misses, as in a fresh graph."""
    import rigraph.hashing
    from rigraph.graph import Graph

    root, _ = _character_with_clips(tmp_path)
    clip = tmp_path / "clips" / "c.1.usda"
    real = rigraph.hashing.FolderListing.names

    def names(listing):
        found = real(listing)
        if not clip.exists() and str(listing).endswith("clips"):
            clip.write_text('#usda 1.0\ndef "A" {\n}\n')
        return found

    monkeypatch.setattr(rigraph.hashing.FolderListing, "names", names)
    graph = Graph(persistent=False)
    graph.add_node("anim", "usd_animation", {"path": str(root)})
    graph.pull("anim.pose", 12.0)
    monkeypatch.setattr(rigraph.hashing.FolderListing, "names", real)
    graph.pull("anim.pose", 13.0)

    def fresh_hash():
        fresh = Graph(persistent=False)
        fresh.add_node("anim", "usd_animation", {"path": str(root)})
        return fresh.output_hash("anim.pose")

    assert graph.output_hash("anim.pose") == fresh_hash()
    clip.write_text('#usda 1.0\ndef "A" {\n    def "B" {\n    }\n}\n')
    graph.pull("anim.pose", 14.0)
    assert graph.output_hash("anim.pose") == fresh_hash()


@pytest.mark.parametrize("left", ["node removed", "path set away, then this graph pulled",
                                  "path set away, then the node removed"])
def test_another_graph_reads_an_edit_once_this_one_let_go_of_the_file(tmp_path, left):
    """A stage this graph no longer reads leaves when the node is removed, or, kept for the path
    set back, at this graph's next pull after an edit of its layers: another graph in the
    process then reads the edit instead of being refused."""
    import shutil

    from rigraph.graph import Graph

    root, poses = _character_in_a_sublayer(tmp_path)
    first = Graph(persistent=False)
    first.add_node("anim", "usd_animation", {"path": str(root)})
    first.pull("anim.pose", 12.0)
    if left == "node removed":
        first.remove_node("anim")
        shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")
    elif left == "path set away, then the node removed":
        first.set("anim.path", str(tmp_path / "b.usda"))
        first.pull("anim.pose", 12.0)
        first.remove_node("anim")
        shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")
    else:
        first.set("anim.path", str(tmp_path / "b.usda"))
        first.pull("anim.pose", 12.0)
        shutil.copyfile(tmp_path / "b.usda", tmp_path / "layers" / "character.usda")
        first.pull("anim.pose", 13.0)
    second = Graph(persistent=False)
    second.add_node("anim", "usd_animation", {"path": str(root)})
    assert np.allclose(second.pull("anim.pose", 12.0).matrices, poses["b"])


def test_a_file_that_reads_too_many_files_says_which_it_stops_watching(tmp_path, monkeypatch):
    import rigraph.hashing

    monkeypatch.setattr(rigraph.hashing, "MAX_COMPANIONS", 3)
    layer = tmp_path / "root.usda"
    layer.write_text('#usda 1.0\n(\n    subLayers = [@./a.usda@, @./b.usda@, @./c.usda@]\n)\n')
    with pytest.warns(UserWarning, match="root.usda: it reads more than 3 files; edits to the others are not noticed"):
        assert len(rigraph.hashing.file_and_companions(str(layer))) == 3


def test_a_clip_template_s_bare_folder_is_hashed_where_usd_finds_it(tmp_path, monkeypatch):
    """A template whose folder is a bare name (``clips/c.#.usda``) is looked for as a bare
    asset is: here in the working folder, where USD finds the clips."""
    import os

    from pxr import Usd

    from rigraph.hashing import file_and_companions

    (tmp_path / "rig").mkdir()
    (tmp_path / "shot" / "clips").mkdir(parents=True)
    for frame in (1, 2):
        (tmp_path / "shot" / "clips" / f"c.{frame}.usda").write_text('#usda 1.0\ndef "A" {\n double x = 1\n}\n')
    root = tmp_path / "rig" / "root.usda"
    root.write_text('#usda 1.0\ndef "A" (\n clips = {\n  dictionary default = {\n   string templateAssetPath = "clips/c.#.usda"\n'
                    '   double templateStartTime = 1\n   double templateEndTime = 2\n   double templateStride = 1\n'
                    '   string primPath = "/A"\n  }\n }\n)\n{\n double x\n}\n')
    monkeypatch.chdir(tmp_path / "shot")
    stage = Usd.Stage.Open(str(root))
    composed = [p.resolvedPath for p in Usd.ClipsAPI(stage.GetPrimAtPath("/A")).ComputeClipAssetPaths()]
    assert len(composed) == 2
    assert {os.path.abspath(path) for path in file_and_companions(str(root))} >= set(composed)
    monkeypatch.chdir(tmp_path / "rig")  # the working folder is the layer's: each clip once
    (tmp_path / "rig" / "clips").mkdir()
    for frame in (1, 2):
        (tmp_path / "rig" / "clips" / f"c.{frame}.usda").write_text('#usda 1.0\n')
    clips = [path for path in file_and_companions(str(root)) if path.endswith(".usda") and "/c." in path]
    assert sorted(os.path.abspath(path) for path in clips) == [str(tmp_path / "rig" / "clips" / f"c.{frame}.usda")
                                                              for frame in (1, 2)]


def test_a_usd_syntax_error_says_where_on_one_line(tmp_path):
    from nodes.io.usd import UsdError, read_usd_mesh

    path = tmp_path / "syntax.usda"
    path.write_text('#usda 1.0\ndef Xform "A"\n{\n    double3 x = (1, 2\n}\n')
    with pytest.raises(UsdError) as caught:
        read_usd_mesh(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: not a readable USD file: {path}:5:") and "parse error" in message
    assert "\n" not in message and "pxrInternal" not in message
