"""Transforms: quaternions against scipy's Rotation, polar decomposition and dual quaternions
against their defining properties."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nodes.algo.transforms import (dual_quat_from_rt, dual_quat_transform, euler_to_quat, matrix_to_quat,
                                   matrix_to_trs, polar_decompose, quat_multiply, quat_normalize, quat_rotate,
                                   quat_slerp, quat_to_matrix, trs_to_matrix)

RNG = np.random.default_rng(7)
Q = quat_normalize(RNG.normal(size=(200, 4)))


def test_quat_to_matrix_matches_scipy_and_round_trips():
    expected = Rotation.from_quat(Q).as_matrix()        # scipy is (x, y, z, w) too
    assert np.allclose(quat_to_matrix(Q), expected, atol=1e-12)
    back = matrix_to_quat(expected)
    assert np.allclose(np.abs(np.sum(back * Q, axis=1)), 1.0, atol=1e-12)   # same rotation up to sign
    assert np.all(back[:, 3] >= 0.0)


def test_multiply_composes_rotations():
    a, b = Q[:100], Q[100:]
    v = RNG.normal(size=(100, 3))
    assert np.allclose(quat_rotate(quat_multiply(a, b), v), quat_rotate(a, quat_rotate(b, v)), atol=1e-12)
    assert np.allclose(quat_rotate(a, v), np.einsum("nij,nj->ni", quat_to_matrix(a), v), atol=1e-12)


def test_slerp_takes_the_short_way_at_constant_speed():
    a, b = Q[:100], Q[100:]
    assert np.allclose(quat_slerp(a, b, 0.0), a, atol=1e-12)
    ends = quat_slerp(a, b, 1.0)
    assert np.allclose(np.abs(np.sum(ends * b, axis=1)), 1.0, atol=1e-12)
    angle = lambda p, q: 2 * np.arccos(np.clip(np.abs(np.sum(p * q, axis=1)), 0, 1))
    for t in (0.25, 0.5, 0.8):
        middle = quat_slerp(a, b, t)
        assert np.allclose(angle(a, middle), t * angle(a, b), atol=1e-9)
        assert np.all(angle(a, middle) <= np.pi * t + 1e-9)   # short arc: the whole way is at most pi
    # b and -b are the same rotation: slerp must give the same result for both
    assert np.allclose(quat_slerp(a, -b, 0.3), quat_slerp(a, b, 0.3), atol=1e-12)


def test_euler_matches_scipy_extrinsic_order():
    angles = RNG.uniform(-180, 180, size=(50, 3))
    for order in ("xyz", "zyx", "yzx"):
        expected = Rotation.from_euler(order, angles[:, ["xyz".index(c) for c in order]], degrees=True).as_matrix()
        assert np.allclose(quat_to_matrix(euler_to_quat(angles, order)), expected, atol=1e-12)


@pytest.mark.parametrize("flip", [False, True])
def test_polar_decomposition(flip):
    a = RNG.normal(size=(100, 3, 3))
    wrong = np.linalg.det(a) > 0 if flip else np.linalg.det(a) < 0
    a[:, 0] *= np.where(wrong, -1.0, 1.0)[:, None]                      # every det < 0 when flip
    r, s = polar_decompose(a)
    assert np.allclose(r @ s, a, atol=1e-12)
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(s, np.swapaxes(s, 1, 2), atol=1e-12)
    eigen = np.linalg.eigvalsh(s)
    assert np.all(eigen < 0) if flip else np.all(eigen > 0)


@pytest.mark.parametrize("zero_axes", [1, 2, 3])
def test_polar_decomposition_of_joints_scaled_to_zero(zero_axes):
    """A joint scaled to 0 on some axes (to hide it): R stays a rotation and R S is still A."""
    scale = np.ones((200, 3))
    scale[:, :zero_axes] = 0.0
    a = trs_to_matrix(np.zeros((200, 3)), Q[:200], scale)[:, :3, :3]
    r, s = polar_decompose(a)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(r @ s, a, atol=1e-12)
    assert np.allclose(s, np.swapaxes(s, 1, 2), atol=1e-12)


def test_trs_round_trip_and_dual_quaternions():
    t = RNG.normal(size=(100, 3))
    s = RNG.uniform(0.2, 3.0, size=(100, 3))
    m = trs_to_matrix(t, Q[:100], s)
    t2, q2, s2 = matrix_to_trs(m)
    assert np.allclose(trs_to_matrix(t2, q2, s2), m, atol=1e-10)
    rigid = trs_to_matrix(t, Q[:100], np.ones((100, 3)))
    real, dual = dual_quat_from_rt(Q[:100], t)
    p = RNG.normal(size=(100, 3))
    expected = np.einsum("nij,nj->ni", rigid[:, :3, :3], p) + t
    assert np.allclose(dual_quat_transform(real, dual, p), expected, atol=1e-12)
    assert np.allclose(dual_quat_transform(3.0 * real, 3.0 * dual, p), expected, atol=1e-12)  # normalizes


def test_world_matrices_match_the_level_by_level_reference():
    from nodes.algo.keyframes import hierarchy_levels, world_matrices, world_matrices_reference

    count = 300
    parents = np.array([-1] + [int(RNG.integers(0, k)) for k in range(1, count)])
    shuffle = RNG.permutation(count)                       # children before parents in storage
    inverse = np.argsort(shuffle)
    parents = np.where(parents[shuffle] >= 0, inverse[np.maximum(parents[shuffle], 0)], -1)
    local = trs_to_matrix(RNG.normal(size=(count, 3)), quat_normalize(RNG.normal(size=(count, 4))),
                          RNG.uniform(0.9, 1.1, size=(count, 3)))
    world = world_matrices(local, parents)
    assert np.allclose(world, world_matrices_reference(local, parents), atol=1e-9)
    child = int(np.flatnonzero(parents >= 0)[0])
    assert np.allclose(world[child], world[parents[child]] @ local[child])
    with pytest.raises(ValueError, match="cycle"):
        hierarchy_levels(np.array([1, 0, -1]))


def test_posed_world_matrices_are_local_then_world_matrices_bit_for_bit():
    """An animation reader's frame in one compiled call: the TRS of the animated nodes, then the
    products in a parents-first order, over a hierarchy stored children first."""
    from nodes.algo.keyframes import (hierarchy_levels, local_matrices, posed_world_matrices, world_matrices,
                                      world_matrices_reference)

    count = 120
    parents = np.array([-1] + [int(RNG.integers(0, k)) for k in range(1, count)])
    shuffle = RNG.permutation(count)
    inverse = np.argsort(shuffle)
    parents = np.where(parents[shuffle] >= 0, inverse[np.maximum(parents[shuffle], 0)], -1)
    order = np.concatenate(hierarchy_levels(parents))
    rest_local = trs_to_matrix(RNG.normal(size=(count, 3)), quat_normalize(RNG.normal(size=(count, 4))),
                               RNG.uniform(0.5, 2.0, size=(count, 3)))
    translation, scale = RNG.normal(size=(count, 3)), RNG.uniform(0.5, 2.0, size=(count, 3))
    rotation = quat_normalize(RNG.normal(size=(count, 4)))
    animated = np.sort(RNG.choice(count, 70, replace=False))
    local = local_matrices(rest_local, translation, rotation, scale, animated)
    expected = world_matrices(local, parents, order=order)
    given = rest_local.copy()
    posed = posed_world_matrices(rest_local, translation, rotation, scale, animated, parents, order)
    assert np.array_equal(posed.view(np.int64), expected.view(np.int64))
    assert np.array_equal(rest_local, given) and not np.shares_memory(posed, rest_local)  # a new array
    assert np.allclose(posed, world_matrices_reference(local, parents), atol=1e-9)
    still = np.setdiff1d(np.arange(count), animated)
    root_still = still[parents[still] < 0]
    assert np.array_equal(posed[root_still], rest_local[root_still])  # neither animated nor parented
    with pytest.raises(ValueError, match="order of all"):
        posed_world_matrices(rest_local, translation, rotation, scale, animated, parents, order[:-1])


def test_a_pose_made_by_a_reader_holds_its_frozen_arrays_and_anything_else_is_converted():
    from nodes.values import Pose
    from rigraph.values import readonly

    matrices = readonly(np.tile(np.eye(4), (3, 1, 1)))
    bind = readonly(np.tile(np.eye(4), (3, 1, 1)) * 2.0)
    names = ("a", "b", "c")
    made = Pose.made(names, matrices, bind)
    assert made.matrices is matrices and made.bind_matrices is bind and made.names is names
    assert (made.names, made.matrices.tolist(), made.bind_matrices.tolist()) == (
        Pose(names, matrices, bind).names, matrices.tolist(), bind.tolist())
    writable = np.tile(np.eye(4), (3, 1, 1))
    converted = Pose.made(["a", "b", "c"], writable.tolist(), None)  # lists: the constructor converts them
    assert converted.names == names and np.array_equal(converted.matrices, writable) and not converted.matrices.flags.writeable
    assert not Pose.made(names, writable).matrices.flags.writeable  # a writable array: copied
    listed = Pose.made(list(names), matrices, bind)  # names in a list: the constructor's tuple
    assert type(listed.names) is tuple and listed.names == names
    with pytest.raises(ValueError, match="bind_matrices have shape"):
        Pose.made(names, matrices, readonly(np.tile(np.eye(4), (2, 1, 1))))
