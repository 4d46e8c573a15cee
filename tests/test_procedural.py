"""Procedural character parts: closed, consistently wound meshes with smooth skin weights that
give the mesh back at rest and crease under linear blend skinning."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from nodes.algo import procedural
from nodes.algo.skinning import skin_points_lbs_reference, skinning_matrices
from nodes.procedural import ArmCharacter, CapsuleCharacter, HeadCharacter
from nodes.values import Binding, Curve, Skeleton
from rigraph.values import Mesh
from tests.helpers import run_node

PARTS = {
    "capsule": lambda: procedural.capsule(),
    "capsule_x_3": lambda: procedural.capsule(radius=0.2, length=1.5, joints=3, axis="x", rings=30, segments=20),
    "capsule_z_1": lambda: procedural.capsule(joints=1, axis="z", rings=8, segments=8),
    "arm": lambda: procedural.arm(),
    "arm_coarse": lambda: procedural.arm(radius=0.1, upper_length=0.4, rings=20, segments=12, blend=1.0),
    "head": lambda: procedural.head_on_neck(),
    "head_3": lambda: procedural.head_on_neck(neck_joints=3, rings=40, segments=24, blend=0.5),
}


@pytest.fixture(scope="module", params=sorted(PARTS))
def part(request):
    return PARTS[request.param]()


def signed_volume(points, faces):
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def directed_edges(faces):
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def forward_kinematics(part, rotations):
    """#J world matrices: each joint's rest local matrix, then its local rotation (3 by 3)."""
    world = np.zeros((len(part.names), 4, 4))
    for j, name in enumerate(part.names):
        local = part.rest_local[j].copy()
        local[:3, :3] = local[:3, :3] @ rotations.get(name, np.eye(3))
        world[j] = local if part.parents[j] < 0 else world[part.parents[j]] @ local
    return world


def skin(part, rotations):
    matrices = skinning_matrices(forward_kinematics(part, rotations), np.arange(len(part.names)),
                                 np.linalg.inv(part.rest_world))
    return skin_points_lbs_reference(part.points, matrices, part.indices, part.weights)


def rotation(axes, degrees):
    return Rotation.from_euler(axes, degrees, degrees=True).as_matrix()


# --- the surface -------------------------------------------------------------------------------

def test_surface_is_closed_and_consistently_wound_outward(part):
    edges = directed_edges(part.faces)
    # each directed edge once, and its reverse present: every edge has exactly two faces, wound
    # in opposite directions (a consistently oriented closed two-manifold)
    assert len(np.unique(edges, axis=0)) == len(edges)
    forward = {tuple(e) for e in edges}
    assert all((b, a) in forward for a, b in forward)
    vertices, faces = len(part.points), len(part.faces)
    assert vertices - len(edges) // 2 + faces == 2  # a sphere's Euler characteristic
    assert np.array_equal(np.unique(part.faces), np.arange(vertices))  # no stray vertices
    assert signed_volume(part.points, part.faces) > 0  # counter-clockwise seen from outside
    a, b, c = (part.points[part.faces[:, k]] for k in range(3))
    assert np.linalg.norm(np.cross(b - a, c - a), axis=1).min() > 1e-10  # no degenerate triangles


@pytest.mark.parametrize("radius,length,joints", [(0.1, 1.0, 2), (0.3, 0.5, 4)])
def test_capsule_volume_and_extent_match_the_shape(radius, length, joints):
    part = procedural.capsule(radius, length, joints, rings=96, segments=64, axis="y")
    exact = np.pi * radius ** 2 * length + 4.0 / 3.0 * np.pi * radius ** 3
    assert signed_volume(part.points, part.faces) == pytest.approx(exact, rel=0.01)
    assert part.points[:, 1].min() == pytest.approx(-radius)
    assert part.points[:, 1].max() == pytest.approx(length + radius)
    tube = (part.points[:, 1] > 0) & (part.points[:, 1] < length)
    assert np.allclose(np.linalg.norm(part.points[tube][:, [0, 2]], axis=1), radius)


def test_axes_rotate_the_same_capsule():
    y = procedural.capsule(axis="y", rings=10, segments=8)
    for axis, direction in (("x", [1, 0, 0]), ("z", [0, 0, 1])):
        other = procedural.capsule(axis=axis, rings=10, segments=8)
        assert np.allclose(other.points @ direction, y.points[:, 1])
        assert np.allclose(other.rest_world[:, :3, 3] @ direction, y.rest_world[:, 1, 3])
        assert np.array_equal(other.faces, y.faces)


def test_head_is_deeper_than_wide_and_faces_forward():
    part = procedural.head_on_neck()
    head = part.points[part.points[:, 1] > 0.4]
    width = np.ptp(head[:, 0])
    depth = np.ptp(head[:, 2])
    assert depth > width
    assert head[:, 2].max() > -head[:, 2].min()  # the nose and face are at +Z
    torso = part.points[part.points[:, 1] < -0.1]
    assert np.ptp(torso[:, 0]) > 1.8 * np.ptp(torso[:, 2])  # shoulders


# --- the skeleton and the weights ------------------------------------------------------------

def test_skeleton_is_a_chain_whose_rest_pose_gives_the_bind_matrices(part):
    assert len(set(part.names)) == len(part.names)
    assert np.all(part.parents < np.arange(len(part.names)))
    assert np.allclose(forward_kinematics(part, {}), part.rest_world)
    assert np.allclose(part.rest_world[:, :3, :3], np.eye(3))


def test_weights_are_a_smooth_partition_of_unity(part):
    weights, indices = part.weights, part.indices
    assert weights.shape == indices.shape == (len(part.points), min(len(part.names), 4))
    assert np.allclose(weights.sum(axis=1), 1.0)
    assert weights.min() >= 0.0
    assert indices.min() >= 0 and indices.max() < len(part.names)
    dense = np.zeros((len(part.points), len(part.names)))
    np.add.at(dense, (np.arange(len(part.points))[:, None], indices), weights)
    edges = directed_edges(part.faces)
    jump = np.abs(dense[edges[:, 0]] - dense[edges[:, 1]]).max(axis=1)
    length = np.linalg.norm(part.points[edges[:, 0]] - part.points[edges[:, 1]], axis=1)
    # smooth: a weight changes by at most its steepest slope (1.875 / blend width) times the edge
    narrowest = part.blend_widths[1:].min() if len(part.names) > 1 else np.inf
    assert np.all(jump <= 1.875 * length / narrowest + 1e-9)
    if len(part.points) > 1500:  # at the default resolutions a blend spans several rings
        assert jump.max() < 0.35
    # every joint is the main influence somewhere
    assert np.array_equal(np.unique(dense.argmax(axis=1)), np.arange(len(part.names)))


def test_chain_weights_blend_halfway_at_each_joint_and_are_pure_between():
    joints = np.array([0.0, 1.0, 3.0])
    widths = procedural.fit_blend_widths(joints, 0.5)
    assert np.allclose(widths[1:], [0.5, 1.0])
    heights = np.array([-1.0, 0.5, 1.0, 2.0, 3.0, 5.0])
    indices, weights = procedural.chain_weights(heights, joints, widths)
    dense = np.zeros((len(heights), 3))
    np.add.at(dense, (np.arange(len(heights))[:, None], indices), weights)
    assert np.allclose(dense, [[1, 0, 0], [1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0.5, 0.5], [0, 0, 1]])
    with pytest.raises(ValueError, match="increase"):
        procedural.chain_weights(heights, [0.0, 2.0, 1.0], widths)


def test_curves_lie_on_the_surface_where_they_are_named(part):
    tree = cKDTree(part.points)
    edge = np.median(np.linalg.norm(np.diff(part.points[part.faces[:, :2]], axis=1)[:, 0], axis=1))
    for name, points in part.curves.items():
        Curve(points, degree=3)
        if name != "axis":
            assert tree.query(points)[0].max() < 2.0 * edge, name
    if "bicep" in part.curves:
        assert np.all(part.curves["bicep"][:, 1] > 0) and np.all(part.curves["elbow"][:, 1] < 0)
        elbow = part.rest_world[1, 0, 3]
        assert part.curves["elbow"][0, 0] < elbow < part.curves["elbow"][-1, 0]
    if "front" in part.curves:
        assert np.all(part.curves["front"][:, 2] > 0) and np.all(part.curves["back"][:, 2] < 0)
        neck = part.rest_world[1:-1, 1, 3]
        assert neck.min() <= part.curves["front"][0, 1] < part.curves["front"][-1, 1] <= part.rest_world[-1, 1, 3]


# --- skinning --------------------------------------------------------------------------------

def test_rest_pose_skinning_gives_the_mesh_back(part):
    assert np.allclose(skin(part, {}), part.points, atol=1e-12)


@pytest.mark.parametrize("make,joint", [
    (lambda: procedural.capsule(joints=2), "joint_1"),
    (lambda: procedural.capsule(joints=3, axis="x"), "joint_2"),
    (lambda: procedural.arm(), "elbow"),
])
def test_bending_90_degrees_with_lbs_loses_volume(make, joint):
    part = make()
    rest = signed_volume(part.points, part.faces)
    bent = skin(part, {joint: rotation("z", 90)})
    assert signed_volume(bent, part.faces) < 0.99 * rest
    # the crease: the inside of the bend collapses toward the joint
    pivot = part.rest_world[part.names.index(joint), :3, 3]
    near = np.linalg.norm(part.points - pivot, axis=1) < 2 * np.abs(part.points - pivot).max(axis=0).min() + 0.05
    assert near.any()


def test_nodding_and_turning_the_head_compress_the_neck():
    part = procedural.head_on_neck(rings=60, segments=32)
    rest = signed_volume(part.points, part.faces)
    nod = skin(part, {"neck_0": rotation("x", 12), "neck_1": rotation("x", 14), "head": rotation("x", 18)})
    turn = skin(part, {"neck_0": rotation("y", 25), "neck_1": rotation("y", 30), "head": rotation("y", 35)})
    assert signed_volume(nod, part.faces) < rest
    assert signed_volume(turn, part.faces) < rest
    # the front of the neck shortens when nodding, the back stretches
    front = cKDTree(part.points).query(part.curves["front"])[1]
    back = cKDTree(part.points).query(part.curves["back"])[1]
    length = lambda p, k: np.linalg.norm(np.diff(p[k], axis=0), axis=1).sum()  # noqa: E731
    assert length(nod, front) < 0.9 * length(part.points, front)
    assert length(nod, back) > length(part.points, back)


# --- the nodes -------------------------------------------------------------------------------

@pytest.mark.parametrize("node,params,curves", [
    (CapsuleCharacter, {"joints": 3, "rings": 12, "segments": 8}, ["axis_curve"]),
    (ArmCharacter, {"rings": 16, "segments": 8}, ["bicep_curve", "elbow_curve", "axis_curve"]),
    (HeadCharacter, {"rings": 24, "segments": 12, "neck_joints": 3}, ["front_curve", "back_curve", "axis_curve"]),
])
def test_nodes_output_a_mesh_bound_to_its_skeleton(node, params, curves):
    out = run_node(node, **params)
    assert set(out) == set(node.outputs) == {"mesh", "skeleton", "binding", *curves}
    mesh, skeleton, binding = out["mesh"], out["skeleton"], out["binding"]
    assert isinstance(mesh, Mesh) and isinstance(skeleton, Skeleton) and isinstance(binding, Binding)
    assert not mesh.points.flags.writeable and not binding.weights.flags.writeable
    assert binding.joint_names == skeleton.names
    assert np.array_equal(binding.joint_nodes, np.arange(len(skeleton.names)))
    assert binding.indices.shape[0] == mesh.vertex_count
    world = np.zeros_like(skeleton.rest_local)
    for j, parent in enumerate(skeleton.parents):
        world[j] = skeleton.rest_local[j] if parent < 0 else world[parent] @ skeleton.rest_local[j]
    matrices = skinning_matrices(world, binding.joint_nodes, binding.inverse_bind)
    assert np.allclose(matrices, np.eye(4))
    for name in curves:
        assert isinstance(out[name], Curve) and out[name].degree == 3
    for plug in node.inputs.values():
        assert plug.doc


def test_nodes_reject_bad_sizes_with_a_message():
    with pytest.raises(ValueError, match="must be > 0"):
        CapsuleCharacter.input("radius").validate(0.0)
    assert HeadCharacter.check({"neck_length": 0.1, "head_size": 0.3})[0][0] == "neck_length"
    assert HeadCharacter.check({"neck_length": 0.3, "head_size": 0.3}) == []
    with pytest.raises(ValueError, match="neck_length"):
        procedural.head_on_neck(neck_length=0.1, head_size=0.3)
    with pytest.raises(ValueError, match="axis"):
        procedural.capsule(axis="w")
