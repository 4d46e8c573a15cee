"""Offset curve skinning (PEERS.md, "Offset curve skinning"): every "Must hold" line, against a
plain reference of the page's chains and formula written here; the joint parents the readers
give; the compiled kernel against its numpy reference."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nodes.algo import procedural
from nodes.algo.keyframes import world_matrices
from nodes.algo.offset_curve import bind_offset_curve, influence_chains
from nodes.algo.skinning import (skin_points_lbs, skin_points_offset_curve, skin_points_offset_curve_reference,
                                 skinning_matrices)
from nodes.algo.transforms import euler_to_quat, quat_to_matrix
from nodes.values import Binding, joint_parents
from tests.helpers import MODELS, needs_models

RNG = np.random.default_rng(8400455)


def arm_binding(part=None):
    part = part or procedural.arm()
    binding = Binding(part.names, np.arange(len(part.names)), np.linalg.inv(part.rest_world), part.indices,
                      part.weights, "arm", parents=part.parents)
    return part, binding


def posed(part, rotations):
    """Skinning matrices of a procedural part with joint ``name -> [x, y, z]`` Euler degrees."""
    local = part.rest_local.copy()
    for name, angles in rotations.items():
        turn = np.eye(4)
        turn[:3, :3] = quat_to_matrix(euler_to_quat(angles))
        local[part.names.index(name)] = local[part.names.index(name)] @ turn
    return skinning_matrices(world_matrices(local, part.parents), np.arange(len(part.names)),
                             np.linalg.inv(part.rest_world))


def page_chain(weights, indices, parents):
    """PEERS.md's chain of one vertex, written plainly: (a, b, c) with c = -1 for a segment, or None
    for DQS."""
    total = {}
    for joint, weight in zip(indices, weights):
        if weight > 0:
            total[int(joint)] = total.get(int(joint), 0.0) + float(weight)
    ranked = sorted(total, key=lambda j: (-total[j], j))
    if not ranked:
        return None
    bending = ranked[0]
    if len(ranked) > 1:
        first, second = ranked[0], ranked[1]
        if parents[second] == first:
            bending = second
        elif parents[first] == second:
            bending = first
    a = parents[bending]
    if a < 0:
        return None
    children = [j for j in range(len(parents)) if parents[j] == bending]
    weighted = [j for j in ranked if j in children]
    c = weighted[0] if weighted else (children[0] if children else -1)
    return a, bending, c


def closest_on_quadratic(p0, p1, p2, point):
    """The exact closest parameter of the quadratic Bezier p0, p1, p2 (a segment when p1 is the
    midpoint) to ``point``: the real roots in [0, 1] of the cubic d/du |B(u) - point|^2 = 0 and
    the ends, whichever is nearest."""
    a, b, c = p0 - 2 * p1 + p2, 2 * (p1 - p0), p0 - point
    coefficients = [2 * a @ a, 3 * a @ b, b @ b + 2 * a @ c, b @ c]
    while coefficients and abs(coefficients[0]) < 1e-14 * max(1e-300, max(abs(x) for x in coefficients)):
        coefficients = coefficients[1:]
    roots = np.roots(coefficients) if len(coefficients) > 1 else []
    candidates = [0.0, 1.0] + [r.real for r in roots if abs(r.imag) < 1e-12 and 0 <= r.real <= 1]
    distance = [np.linalg.norm(a * u * u + b * u + c) for u in candidates]
    return candidates[int(np.argmin(distance))]


def page_offset_curve(points, binding, matrices):
    """The page's deformation, vertex by vertex: quadratic (or segment) through the joints with
    t from the bind pose, u the exact closest parameter of the bind curve, Q from
    Bernstein-weighted quaternions in b's hemisphere, p' = C(u) + Q (p0 - C0(u)); DQS vertices
    are left out."""
    bind = np.linalg.inv(binding.inverse_bind)[:, :3, 3]
    posed_joints = np.einsum("jik,jk->ji", matrices[:, :3, :3], bind) + matrices[:, :3, 3]
    quats = Rotation.from_matrix(matrices[:, :3, :3]).as_quat()  # rigid joints: the rotation itself
    result = {}
    for v, p in enumerate(points):
        chain = page_chain(binding.weights[v], binding.indices[v], binding.parents)
        if chain is None:
            continue
        a, b, c = chain

        def controls(joints):
            if c < 0:
                return joints[a], 0.5 * (joints[a] + joints[b]), joints[b]  # a segment as a quadratic
            t = np.linalg.norm(bind[b] - bind[a]) / (np.linalg.norm(bind[b] - bind[a]) + np.linalg.norm(bind[c] - bind[b]))
            return joints[a], (joints[b] - (1 - t) ** 2 * joints[a] - t ** 2 * joints[c]) / (2 * t * (1 - t)), joints[c]

        def at(u, joints):
            q0, q1, q2 = controls(joints)
            return (1 - u) ** 2 * q0 + 2 * u * (1 - u) * q1 + u ** 2 * q2

        u = closest_on_quadratic(*controls(bind), p)
        basis = [(a, 1 - u), (b, u)] if c < 0 else [(a, (1 - u) ** 2), (b, 2 * u * (1 - u)), (c, u ** 2)]
        q = np.zeros(4)
        for joint, weight in basis:
            q += weight * (quats[joint] if np.dot(quats[joint], quats[b]) >= 0 else -quats[joint])
        result[v] = at(u, posed_joints) + Rotation.from_quat(q / np.linalg.norm(q)).apply(p - at(u, bind))
    return result


def test_chains_follow_the_page_on_the_arm_and_on_random_weights():
    part, binding = arm_binding()
    chains = influence_chains(binding)
    for v in range(len(part.points)):
        expected = page_chain(binding.weights[v], binding.indices[v], part.parents)
        assert tuple(chains[v]) == (expected if expected else (-1, -1, -1)), v
    # a branching skeleton, random weights with ties and repeated joints
    parents = np.array([-1, 0, 1, 1, 2, 0])
    indices = RNG.integers(0, 6, size=(400, 4))
    weights = RNG.choice([0.0, 0.25, 0.5], size=(400, 4))
    weights[weights.sum(axis=1) == 0, 0] = 1.0
    weights /= weights.sum(axis=1, keepdims=True)
    random = Binding(tuple("abcdef"), np.arange(6), np.tile(np.eye(4), (6, 1, 1)), indices, weights, "r",
                     parents=parents)
    chains = influence_chains(random)
    for v in range(400):
        expected = page_chain(weights[v], indices[v], parents)
        assert tuple(chains[v]) == (expected if expected else (-1, -1, -1)), v


def test_the_bind_pose_returns_the_mesh():
    part, binding = arm_binding()
    bound = bind_offset_curve(binding, part.points)
    matrices = posed(part, {})
    diagonal = np.linalg.norm(np.ptp(part.points, axis=0))
    assert np.abs(skin_points_offset_curve(part.points, matrices, bound) - part.points).max() <= 1e-9 * diagonal


def test_a_rigid_motion_of_the_whole_skeleton_is_reproduced():
    part, binding = arm_binding()
    bound = bind_offset_curve(binding, part.points)
    rigid = np.eye(4)
    rigid[:3, :3] = quat_to_matrix(euler_to_quat([30.0, -70.0, 120.0]))
    rigid[:3, 3] = [0.4, -1.0, 2.0]
    matrices = np.tile(rigid, (3, 1, 1))
    diagonal = np.linalg.norm(np.ptp(part.points, axis=0))
    expected = part.points @ rigid[:3, :3].T + rigid[:3, 3]
    assert np.abs(skin_points_offset_curve(part.points, matrices, bound) - expected).max() <= 1e-9 * diagonal


def forearm_ring_radii(part, points, matrices):
    """Per ring of the forearm (rest x between elbow and wrist), the mean distance of its posed
    vertices from the posed elbow-wrist line, over its rest radius."""
    elbow, wrist = part.rest_world[1, :3, 3], part.rest_world[2, :3, 3]
    posed_elbow = matrices[1, :3, :3] @ elbow + matrices[1, :3, 3]
    posed_wrist = matrices[2, :3, :3] @ wrist + matrices[2, :3, 3]
    axis = (posed_wrist - posed_elbow) / np.linalg.norm(posed_wrist - posed_elbow)
    rest = part.points
    ratios = []
    for x in np.unique(np.round(rest[:, 0], 9)):
        ring = np.flatnonzero((np.abs(rest[:, 0] - x) < 1e-9))
        if not (elbow[0] + 0.02 < x < wrist[0] - 0.005) or len(ring) < 8:
            continue
        rest_radius = np.linalg.norm(rest[ring, 1:], axis=1).mean()
        off = points[ring] - posed_elbow
        radial = off - np.outer(off @ axis, axis)
        ratios.append(np.linalg.norm(radial, axis=1).mean() / rest_radius)
    return np.array(ratios)


def test_a_half_turn_twist_keeps_the_forearm_round_where_lbs_collapses():
    part, binding = arm_binding()
    bound = bind_offset_curve(binding, part.points)
    matrices = posed(part, {"wrist": [180.0, 0.0, 0.0]})
    ocs = forearm_ring_radii(part, skin_points_offset_curve(part.points, matrices, bound), matrices)
    lbs = forearm_ring_radii(part, skin_points_lbs(part.points, matrices, part.indices, part.weights), matrices)
    assert len(ocs) > 10
    assert ocs.min() >= 0.9
    assert lbs.min() < 0.2  # the candy wrapper, nearest the wrist


@pytest.mark.parametrize("angle", [90.0, 135.0])
def test_a_bent_elbow_follows_the_page_at_every_vertex(angle):
    part, binding = arm_binding()
    bound = bind_offset_curve(binding, part.points)
    matrices = posed(part, {"elbow": [0.0, 0.0, angle], "shoulder": [0.0, 20.0, 0.0]})
    out = skin_points_offset_curve(part.points, matrices, bound)
    expected = page_offset_curve(part.points, binding, matrices)
    assert len(expected) > 1000
    chained = np.array(sorted(expected))
    assert np.array_equal(chained, bound.chained)
    diagonal = np.linalg.norm(np.ptp(part.points, axis=0))
    assert np.abs(out[chained] - np.array([expected[v] for v in chained])).max() <= 1e-9 * diagonal
    from nodes.algo.skinning import skin_points_dqs_reference

    dqs = skin_points_dqs_reference(part.points, matrices, part.indices, part.weights)
    assert np.abs(out[bound.unchained] - dqs[bound.unchained]).max() < 1e-12


@pytest.mark.parametrize("seed", range(3))
def test_compiled_kernel_matches_its_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    part, binding = arm_binding(procedural.arm(rings=200, segments=32))
    bound = bind_offset_curve(binding, part.points)
    matrices = posed(part, {name: rng.uniform(-120, 120, 3) for name in part.names})
    matrices[:, :3, :3] *= rng.uniform(0.8, 1.2, size=(3, 1, 1))  # scaled joints: the rotation part is taken
    points = part.points + rng.normal(scale=0.002, size=part.points.shape)  # an input below the skin
    reference = skin_points_offset_curve_reference(points, matrices, bound)
    for parallel in (False, True):
        assert np.abs(skin_points_offset_curve(points, matrices, bound, parallel=parallel) - reference).max() < 1e-12


def test_a_zero_length_bone_names_its_joints():
    part = procedural.arm()
    rest = part.rest_world.copy()
    rest[1, :3, 3] = rest[0, :3, 3]  # the elbow on the shoulder
    binding = Binding(part.names, np.arange(3), np.linalg.inv(rest), part.indices, part.weights, "arm",
                      parents=part.parents)
    with pytest.raises(ValueError, match="bone from joint 'shoulder' to 'elbow' has zero length"):
        bind_offset_curve(binding, part.points)
    _, without = arm_binding()
    without = Binding(without.joint_names, without.joint_nodes, without.inverse_bind, without.indices, without.weights,
                      "arm")
    with pytest.raises(ValueError, match="has no joint parents"):
        bind_offset_curve(without, part.points)


def test_joint_parents_skip_nodes_that_are_not_joints():
    # nodes: 0 root, 1 a group (not a joint), 2 child of 1, 3 child of 2, 4 child of 0
    node_parents = np.array([-1, 0, 1, 2, 0])
    assert joint_parents([3, 0, 2], node_parents).tolist() == [2, -1, 1]
    assert joint_parents([4, 3], node_parents).tolist() == [-1, -1]


@needs_models()
@pytest.mark.parametrize("model", ["CesiumMan", "Fox", "RiggedFigure"])
def test_real_characters_bind_and_return_at_their_bind_pose(model):
    from nodes.io.gltf import load_gltf

    document = load_gltf(MODELS / model / "glTF-Binary" / f"{model}.glb")
    index = document.find_mesh(None)
    mesh, binding = document.mesh(index), document.binding(index, 0)
    # the parents are the file's hierarchy, read from the document here
    for joint, node in enumerate(binding.joint_nodes):
        ancestor = document.parents[node]
        while ancestor >= 0 and ancestor not in set(binding.joint_nodes.tolist()):
            ancestor = document.parents[ancestor]
        expected = -1 if ancestor < 0 else binding.joint_nodes.tolist().index(ancestor)
        assert binding.parents[joint] == expected
    bound = bind_offset_curve(binding, mesh.points)
    assert len(bound.chained) > 0.5 * len(mesh.points)
    bind_world = np.linalg.inv(binding.inverse_bind)
    at_bind = skin_points_offset_curve(mesh.points, bind_world @ binding.inverse_bind, bound)
    assert np.abs(at_bind - mesh.points).max() <= 1e-9 * mesh.bounding_box_diagonal()


@needs_models()
def test_usd_bindings_give_the_parents_of_their_own_joint_order(tmp_path):
    from nodes.kinematics import UsdMesh
    from tests.helpers import run_node
    from tests.test_usd_io import usdskel_from_gltf

    path = tmp_path / "character.usda"
    usdskel_from_gltf(str(MODELS / "RiggedFigure" / "glTF-Binary" / "RiggedFigure.glb"), path, "linear")
    binding = run_node(UsdMesh, path=str(path))["binding"]
    for joint, name in enumerate(binding.joint_names):  # joint paths: a parent's path is the prefix
        parent = binding.parents[joint]
        assert (name.rpartition("/")[0] or None) == (binding.joint_names[parent] if parent >= 0 else None)
