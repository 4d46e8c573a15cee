"""The bind pose: carried by skeletons and poses, measured from by pose-space drivers (issue 9)."""
import numpy as np
import pytest

import rigraph
import tests.bind_pose_node  # noqa: F401  (registers test_bind_pose)
from nodes.algo.pose_drivers import pose_driver
from nodes.io.gltf import GltfError
from nodes.kinematics import GltfAnimation, GltfMesh, PoseNode, Skin, UsdMesh
from nodes.methods import PoseSpaceOffset
from nodes.values import Curve, Pose, Skeleton
from tests.helpers import MODELS, needs_models, run_node

SKINNED = ["CesiumMan/glTF-Binary/CesiumMan.glb", "RiggedFigure/glTF-Binary/RiggedFigure.glb",
           "RiggedSimple/glTF-Binary/RiggedSimple.glb", "Fox/glTF-Binary/Fox.glb",
           "SimpleSkin/glTF-Embedded/SimpleSkin.gltf", "RecursiveSkeletons/glTF-Binary/RecursiveSkeletons.glb"]
CESIUM = "CesiumMan/glTF-Binary/CesiumMan.glb"
KNEE = {"joint": "leg_joint_L_2", "parent": "leg_joint_L_1", "mode": "angle", "axis": [0, 1, 0]}


def skinned_at(character, matrices, method):
    pose = Pose(character["skeleton"].names, matrices)
    return run_node(Skin, mesh=character["mesh"], binding=character["binding"], pose=pose, method=method)["out"]


@needs_models()
@pytest.mark.parametrize("model", SKINNED)
@pytest.mark.parametrize("method", ["linear", "dual_quaternion"])
def test_skinning_at_the_skeletons_bind_pose_gives_the_bind_mesh(model, method):
    character = run_node(GltfMesh, path=str(MODELS / model))
    mesh, skeleton = character["mesh"], character["skeleton"]
    assert skeleton.bind_matrices is not None and skeleton.bind_matrices.shape == skeleton.rest_local.shape
    assert not skeleton.bind_matrices.flags.writeable
    skinned = skinned_at(character, skeleton.bind_pose(), method)
    assert np.abs(skinned.points - mesh.points).max() <= 1e-9 * mesh.bounding_box_diagonal()
    binding = character["binding"]  # a joint's bind matrix is the inverse of its inverse bind matrix
    assert np.allclose(skeleton.bind_matrices[binding.joint_nodes] @ binding.inverse_bind, np.eye(4), atol=1e-9)


@needs_models()
def test_cesium_mans_bind_pose_is_not_its_rest_pose():
    """What the identity (or the nodes' rest) got wrong: skinning at the rest transforms moves
    CesiumMan by most of its size, so drivers measured from them are far from zero at bind."""
    character = run_node(GltfMesh, path=str(MODELS / CESIUM))
    rest = skinned_at(character, _rest_world(character["skeleton"]), "dual_quaternion")
    moved = np.linalg.norm(rest.points - character["mesh"].points, axis=1).max()
    assert moved > 0.5 * character["mesh"].bounding_box_diagonal()


def _rest_world(skeleton):
    from nodes.algo.keyframes import world_matrices

    return world_matrices(skeleton.rest_local, skeleton.parents)


@needs_models()
@pytest.mark.parametrize("model", SKINNED[:5])
def test_the_animation_pose_and_the_pose_node_carry_the_meshs_bind_pose(model):
    path = str(MODELS / model)
    skeleton = run_node(GltfMesh, path=path)["skeleton"]
    for frame in (1, 7):
        pose = run_node(GltfAnimation, frame=frame, path=path)["pose"]
        assert pose.names == skeleton.names
        assert np.array_equal(pose.bind_matrices, skeleton.bind_matrices)
    posed = run_node(PoseNode, skeleton=skeleton, rotations={skeleton.names[-1]: [10, 0, 0]})["pose"]
    assert np.array_equal(posed.bind_matrices, skeleton.bind_matrices)


def test_a_procedural_skeletons_bind_pose_is_its_rest_pose():
    character = run_node(rigraph.get_node_type("arm_character"))
    skeleton = character["skeleton"]
    assert np.allclose(skeleton.bind_pose(), _rest_world(skeleton), atol=1e-15)
    assert np.allclose(skeleton.bind_pose() @ character["binding"].inverse_bind, np.eye(4), atol=1e-12)
    pose = run_node(PoseNode, skeleton=skeleton)["pose"]
    assert np.array_equal(pose.bind_matrices, pose.matrices)  # unposed: at its bind pose
    bare = Skeleton(skeleton.names, skeleton.parents, skeleton.rest_local)  # no bind pose given: the rest
    assert bare.bind_matrices is None and np.array_equal(bare.bind_pose(), pose.matrices)
    assert np.array_equal(run_node(PoseNode, skeleton=bare)["pose"].bind_matrices, pose.matrices)


def offset_at(pose, rest_pose=None):
    curve = Curve(np.c_[np.zeros(5), np.linspace(0, 1, 5), np.zeros(5)], 3)
    examples = [{"pose": [1.0], "offsets": [[0, 0, 0], [0.03, 0, 0], [0, 0.04, 0], [0, 0, 0.03], [0, 0, 0]]}]
    result = run_node(PoseSpaceOffset, curve=curve, pose=pose, rest_pose=rest_pose, drivers=[KNEE],
                      examples=examples)
    return float(np.abs(result["out"].points - curve.points).max()), result["driver_vector"]


@needs_models()
def test_a_pose_space_offset_on_a_gltf_joint_is_zero_at_the_bind_pose_with_no_rest_pose_wired():
    walk = run_node(GltfAnimation, frame=9, path=str(MODELS / CESIUM))["pose"]
    bind = walk.bind_matrices
    at_bind = Pose(walk.names, bind, bind)
    moved, drivers = offset_at(at_bind)
    assert moved == 0.0 and abs(drivers[0]) < 1e-12
    # while walking, the drivers measure from the bind pose: the same as wiring it as rest_pose
    assert np.allclose(offset_at(walk)[1], offset_at(Pose(walk.names, walk.matrices), Pose(walk.names, bind))[1],
                       atol=1e-12)
    # a pose that knows no bind pose measures from the identity, as before: far from zero here
    moved, drivers = offset_at(Pose(walk.names, bind))
    assert abs(drivers[0]) > 0.5 and moved > 0.01
    # a wired rest pose still wins over the carried bind pose
    assert abs(offset_at(walk, rest_pose=Pose(walk.names, walk.matrices))[1][0]) < 1e-12


@needs_models()
def test_in_a_rig_the_walk_drives_a_pose_space_offset_from_the_bind_pose():
    text = f"""
rigraph: 1
name: knee
nodes:
  body: {{type: gltf_mesh, params: {{path: {MODELS / CESIUM}}}}}
  walk: {{type: gltf_animation, params: {{path: {MODELS / CESIUM}}}}}
  still: {{type: test_bind_pose, inputs: {{skeleton: body.skeleton}}}}
  line: {{type: curve, params: {{points: [[0, 0, 0], [0, 0.1, 0], [0, 0.2, 0], [0, 0.3, 0]]}}}}
  bend:
    type: pose_space_offset
    inputs: {{curve: line.out, pose: walk.pose}}
    params:
      drivers: [{{joint: leg_joint_L_2, parent: leg_joint_L_1, mode: angle, axis: [0, 1, 0]}}]
      examples: [{{pose: [1.5], offsets: [[0, 0, 0], [0, 0.02, 0], [0, 0.02, 0], [0, 0, 0]]}}]
  still_bend:
    type: pose_space_offset
    inputs: {{curve: line.out, pose: still.pose}}
    params:
      drivers: [{{joint: leg_joint_L_2, parent: leg_joint_L_1, mode: angle, axis: [0, 1, 0]}}]
      examples: [{{pose: [1.5], offsets: [[0, 0, 0], [0, 0.02, 0], [0, 0.02, 0], [0, 0, 0]]}}]
outputs: {{walking: bend.out, still: still_bend.out, knee: bend.driver_vector}}
"""
    rig = rigraph.loads(text)
    line = rig.pull("line.out").points
    assert np.array_equal(rig.evaluate(9)["still"].points, line)
    knee = [rig.evaluate(frame)["knee"][0] for frame in range(1, 48, 2)]
    assert max(knee) > 1.2 and min(knee) < 0.0  # bent in the stride, straight (slightly past) at the passing pose


@needs_models()
def test_a_usd_characters_skeleton_carries_its_bind_pose(tmp_path):
    from tests.test_usd_io import usdskel_from_gltf
    from nodes.kinematics import UsdAnimation

    usd_path = tmp_path / "character.usda"
    usdskel_from_gltf(str(MODELS / CESIUM), usd_path, "linear")
    character = run_node(UsdMesh, path=str(usd_path))
    skeleton = character["skeleton"]
    skinned = skinned_at(character, skeleton.bind_pose(), "linear")
    assert np.abs(skinned.points - character["mesh"].points).max() <= 1e-9 * character["mesh"].bounding_box_diagonal()
    pose = run_node(UsdAnimation, frame=3, path=str(usd_path))["pose"]
    assert pose.names == skeleton.names and np.array_equal(pose.bind_matrices, skeleton.bind_matrices)


def test_bind_matrices_of_the_wrong_shape_are_refused():
    with pytest.raises(ValueError, match="bind_matrices have shape"):
        Pose(("a", "b"), np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(ValueError, match="one 4 by 4 bind matrix per node"):
        Skeleton(("a",), [-1], np.eye(4)[None], np.eye(4))


@needs_models()
def test_a_singular_inverse_bind_matrix_is_named(tmp_path):
    import json
    import shutil

    source = MODELS / "SimpleSkin" / "glTF"
    for item in source.iterdir():
        shutil.copy(item, tmp_path / item.name)
    data = json.loads((tmp_path / "SimpleSkin.gltf").read_text())
    inverse_bind = data["skins"][0]["inverseBindMatrices"]
    view = data["bufferViews"][data["accessors"][inverse_bind]["bufferView"]]
    buffer = tmp_path / data["buffers"][view["buffer"]]["uri"]
    raw = bytearray(buffer.read_bytes())
    start = view.get("byteOffset", 0) + data["accessors"][inverse_bind].get("byteOffset", 0)
    raw[start:start + 64] = bytes(64)  # the first joint's matrix: all zeros
    buffer.write_bytes(bytes(raw))
    with pytest.raises(GltfError, match="singular inverse bind matrix for joint"):
        run_node(GltfMesh, path=str(tmp_path / "SimpleSkin.gltf"))
