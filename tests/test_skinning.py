"""Skinning kernels: numba against the numpy references and against UsdSkel.SkinPoints on random
data, plus analytic cases (rigid motion, bind pose, the candy-wrapper twist)."""
import numpy as np
import pytest

from nodes.algo import skinning
from nodes.algo.skinning import (CHUNK, SkinningError, compact_influences, dual_quaternion_joints,
                                 dual_quaternion_joints_reference, influence_layout, ordered_points, skin_points_dqs,
                                 skin_points_dqs_reference, skin_points_lbs, skin_points_lbs_reference, skinning_matrices)
from nodes.algo.transforms import quat_normalize, trs_to_matrix, euler_to_quat

RNG = np.random.default_rng(3)
METHODS = {"linear": (skin_points_lbs, skin_points_lbs_reference, "classicLinear"),
           "dual_quaternion": (skin_points_dqs, skin_points_dqs_reference, "dualQuaternion")}


def usd_skin(method, points, matrices, indices, weights):
    """UsdSkel.SkinPoints (C++) on the same data: column-vector matrices are transposed to Gf's rows."""
    from pxr import Gf, UsdSkel, Vt

    result = Vt.Vec3fArray.FromNumpy(np.asarray(points, dtype=np.float32))
    ok = UsdSkel.SkinPoints(METHODS[method][2], Gf.Matrix4d(1.0),
                            Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, 1, 2))),
                            Vt.IntArray.FromNumpy(np.asarray(indices, dtype=np.int32).ravel()),
                            Vt.FloatArray.FromNumpy(np.asarray(weights, dtype=np.float32).ravel()),
                            indices.shape[1], result)
    assert ok
    return np.asarray(result, dtype=np.float64)


def random_rig(vertices=2000, joints=12, influences=4, stretch=True):
    points = RNG.normal(size=(vertices, 3))
    scale = RNG.uniform(0.5, 1.5, size=(joints, 3)) if stretch else np.ones((joints, 3))
    matrices = trs_to_matrix(RNG.normal(size=(joints, 3)), quat_normalize(RNG.normal(size=(joints, 4))), scale)
    if stretch:  # a shear too, so S is not diagonal
        matrices[:, :3, :3] = matrices[:, :3, :3] @ (np.eye(3) + 0.2 * RNG.normal(size=(joints, 3, 3)))
    indices = RNG.integers(0, joints, size=(vertices, influences))
    weights = RNG.uniform(size=(vertices, influences))
    weights[RNG.uniform(size=weights.shape) < 0.2] = 0.0
    weights[:, 0] += 1e-3
    weights /= weights.sum(axis=1, keepdims=True)
    return points, matrices, indices, weights


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("stretch", [False, True])
def test_kernel_matches_reference_and_usdskel(method, stretch):
    fast, reference, _ = METHODS[method]
    points, matrices, indices, weights = random_rig(stretch=stretch)
    ours = fast(points, matrices, indices, weights, parallel=False)
    assert np.allclose(ours, reference(points, matrices, indices, weights), atol=1e-10)
    many = [np.tile(a, (3, 1)) for a in (points, indices, weights)]     # above the threaded minimum
    assert np.allclose(fast(many[0], matrices, many[1], many[2], parallel=True), np.tile(ours, (3, 1)), atol=1e-12)
    compact = compact_influences(indices, weights)                     # what the skin node runs on
    assert compact[0].dtype == np.uint8 and compact[1].dtype == np.float64
    assert np.allclose(fast(points, matrices, *compact), reference(points, matrices, *compact), atol=1e-10)
    diagonal = np.linalg.norm(np.ptp(ours, axis=0))
    # float32 weights on USD's side: compare with the weights as USD stores them
    usd = usd_skin(method, points, matrices, indices, weights)
    ours32 = fast(points.astype(np.float32), matrices, indices, weights.astype(np.float32))
    assert np.abs(ours32 - usd).max() <= 1e-5 * diagonal


@pytest.mark.parametrize("method", METHODS)
def test_one_rigid_joint_is_an_exact_rigid_motion(method):
    points = RNG.normal(size=(500, 3))
    motion = trs_to_matrix([0.3, -2.0, 5.0], euler_to_quat([30.0, 170.0, -60.0]), [1.0, 1.0, 1.0])
    matrices = np.stack([motion, np.eye(4)])
    indices = np.zeros((500, 4), dtype=np.int64)
    indices[:, 1:] = 1
    weights = np.zeros((500, 4))
    weights[:, 0] = 1.0                      # joint 1 is listed with zero weight: must not matter
    out = METHODS[method][0](points, matrices, indices, weights)
    assert np.allclose(out, points @ motion[:3, :3].T + motion[:3, 3], atol=1e-12)
    # distances are kept exactly
    assert np.allclose(np.linalg.norm(out[1:] - out[:-1], axis=1), np.linalg.norm(points[1:] - points[:-1], axis=1))


@pytest.mark.parametrize("method", METHODS)
def test_bind_pose_gives_the_bind_mesh(method):
    points, matrices, indices, weights = random_rig(stretch=True)
    inverse_bind = np.linalg.inv(matrices)
    world_bind = np.linalg.inv(inverse_bind)            # every joint at its bind pose
    identity = skinning_matrices(world_bind, np.arange(len(matrices)), inverse_bind)
    assert np.allclose(METHODS[method][0](points, identity, indices, weights), points, atol=1e-10)


def twisted_cylinder(method, twist_degrees):
    """A unit-radius cylinder along x from 0 to 2, bound to joints at x=0 and x=1 with weights
    blending linearly over the middle; the second joint twists about x."""
    rings, around = 41, 32
    x = np.repeat(np.linspace(0.0, 2.0, rings), around)
    angle = np.tile(np.linspace(0, 2 * np.pi, around, endpoint=False), rings)
    points = np.stack([x, np.cos(angle), np.sin(angle)], axis=1)
    w1 = np.clip(x - 0.5, 0.0, 1.0)
    weights = np.stack([1.0 - w1, w1], axis=1)
    indices = np.tile([0, 1], (len(points), 1))
    joint1 = trs_to_matrix([1.0, 0, 0], euler_to_quat([twist_degrees, 0, 0]), [1, 1, 1])
    inverse_bind = np.linalg.inv(np.stack([np.eye(4), trs_to_matrix([1.0, 0, 0], [0, 0, 0, 1], [1, 1, 1])]))
    matrices = skinning_matrices(np.stack([np.eye(4), joint1]), [0, 1], inverse_bind)
    out = METHODS[method][0](points, matrices, indices, weights).reshape(rings, around, 3)
    # area of each ring's polygon in its own plane (the rings stay planar under a twist about x)
    y, z = out[..., 1], out[..., 2]
    area = 0.5 * np.abs(np.sum(y * np.roll(z, -1, axis=1) - np.roll(y, -1, axis=1) * z, axis=1))
    return area


def test_dqs_keeps_cross_sections_where_lbs_collapses():
    rest = twisted_cylinder("linear", 0.0)
    lbs = twisted_cylinder("linear", 170.0)
    dqs = twisted_cylinder("dual_quaternion", 170.0)
    assert lbs.min() < 0.1 * rest.min()           # the candy wrapper
    assert np.allclose(dqs, rest, rtol=1e-9)       # DQS: every ring keeps its area


@pytest.mark.parametrize("method", METHODS)
def test_out_of_range_joint_index_is_reported(method):
    points, matrices, indices, weights = random_rig(vertices=50)
    indices = indices.copy()
    indices[17, 2] = len(matrices) + 3
    for function in METHODS[method][:2]:
        with pytest.raises(SkinningError, match=r"joint index 15 at vertex 17"):
            function(points, matrices, indices, weights)


# -- the hand-made pose node ------------------------------------------------------------------

def chain_skeleton():
    from nodes.values import Skeleton

    rest = np.tile(np.eye(4), (3, 1, 1))
    rest[1, :3, 3] = [1.0, 0.0, 0.0]
    rest[2, :3, 3] = [1.0, 0.0, 0.0]
    return Skeleton(("root", "elbow", "hand"), np.array([-1, 0, 1]), rest)


def test_pose_node_rest_static_and_keyframed_values():
    from nodes.kinematics import PoseNode
    from tests.helpers import run_node

    skeleton = chain_skeleton()
    rest = run_node(PoseNode, skeleton=skeleton)["pose"].matrices
    assert np.allclose(rest[:, :3, 3], [[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    bent = run_node(PoseNode, skeleton=skeleton, rotations={"elbow": [0, 0, 90]},
                    translations={"root": [0, 5, 0]})["pose"].matrices
    assert np.allclose(bent[2, :3, 3], [1, 6, 0])          # the hand turns about the elbow's pivot
    keys = {"elbow": {"rotate": [[1, [0, 0, 0]], [11, [0, 0, 90]]]}}
    hand = lambda frame, mode: run_node(PoseNode, frame=frame, skeleton=skeleton, keyframes=keys,
                                        interpolation=mode)["pose"].matrices[2, :3, 3]
    angle = lambda p: np.degrees(np.arctan2(p[1], p[0] - 1.0))
    assert np.isclose(angle(hand(6, "linear")), 45.0) and np.isclose(angle(hand(6, "smooth")), 45.0)
    assert np.isclose(angle(hand(2, "linear")), 9.0)
    assert 0.0 < angle(hand(2, "smooth")) < 9.0 * 0.5       # smooth eases out of the first key
    assert np.isclose(angle(hand(50, "smooth")), 90.0) and np.isclose(angle(hand(-3, "linear")), 0.0)


def test_pose_node_errors():
    from nodes.kinematics import PoseNode
    from tests.helpers import run_node

    with pytest.raises(ValueError, match="no joint 'elbo'; did you mean 'elbow'"):
        run_node(PoseNode, skeleton=chain_skeleton(), rotations={"elbo": [0, 0, 1]})
    assert PoseNode.check({"keyframes": {"elbow": {"rotate": [[2, [0, 0, 0]], [1, [0, 0, 1]]]}}})
    assert PoseNode.check({"keyframes": {"elbow": {"spin": [[1, [0, 0, 0]]]}}})
    assert PoseNode.check({"keyframes": {"elbow": {"rotate": [[1, [0, 0]]]}}})
    assert not PoseNode.check({"keyframes": {"elbow": {"rotate": [[1, [0, 0, 0]]]}}})


# -- the grouped influence layout and the compiled joint data -----------------------------------

@pytest.fixture
def threaded(monkeypatch):
    """The threaded kernels for any vertex count, whatever ``use_threads`` decides on this machine."""
    monkeypatch.setattr(skinning, "use_threads", lambda count, parallel=None: bool(parallel))


def check_layout(layout, indices, weights):
    """Every vertex is in exactly one task or single; each reads its own non-zero joints."""
    count = len(indices)
    assert sorted(layout.order.tolist()) == list(range(count))
    own = lambda v: sorted(indices[v][weights[v] != 0].tolist())  # noqa: E731
    for task, group in enumerate(layout.chunk_group):
        members = layout.order[layout.chunks[task]:layout.chunks[task + 1]]
        assert 0 < len(members) <= CHUNK
        for v in members:
            assert layout.joints[group, :layout.widths[group]].tolist() == own(v)
    first = layout.chunks[-1]
    assert len(layout.single_joints) == count - first
    for s, v in enumerate(layout.order[first:]):
        pairs = [(j, w) for j, w in zip(indices[v].tolist(), weights[v].tolist()) if w != 0]
        pairs.sort(key=lambda pair: pair[0])                                  # stable: by joint
        width = len(pairs)
        assert list(zip(layout.single_joints[s, :width].tolist(), layout.single_weights[s, :width].tolist())) == pairs
        assert np.all(layout.single_weights[s, width:] == 0) and np.all(layout.single_joints[s, width:] ==
                                                                          layout.single_pivots[s])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("influences", [1, 4, 8])
def test_grouped_kernels_match_the_reference_whatever_the_vertex_order(method, influences, threaded):
    fast, reference, _ = METHODS[method]
    points, matrices, indices, weights = random_rig(vertices=3000, joints=6, influences=influences)
    layout = influence_layout(indices, weights)
    check_layout(layout, indices, weights)
    expected = reference(points, matrices, indices, weights)
    ours = fast(points, matrices, indices, weights, layout=layout)
    assert np.abs(ours - expected).max() < 1e-12
    assert np.array_equal(ours, fast(points, matrices, indices, weights))  # the layout is made when not given
    shuffle = RNG.permutation(3000)
    again = fast(points[shuffle], matrices, indices[shuffle], weights[shuffle])
    assert np.abs(again - expected[shuffle]).max() < 1e-12
    # the threaded builds (forced by the fixture) give the serial bits
    assert np.array_equal(fast(points, matrices, indices, weights, parallel=True, layout=layout), ours)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("influences, stretch, grouped_min", [(4, False, 1), (4, True, 1), (8, True, 1),
                                                              (4, False, skinning.GROUPED_MIN), (3, True, 10 ** 9)])
def test_ordered_bind_points_give_the_gathered_results_bit_for_bit(method, influences, stretch, grouped_min, threaded):
    """The kernels' contiguous loads of :func:`ordered_points` against their gathers, on the
    one-pass path (4 slots), the per-slot path (3 or 8 slots, stretch) and with single vertices."""
    fast, reference, _ = METHODS[method]
    points, matrices, indices, weights = random_rig(vertices=2500, joints=7, influences=influences, stretch=stretch)
    layout = influence_layout(indices, weights, grouped_min=grouped_min)
    ordered = ordered_points(points, layout)
    assert ordered.shape == (3, layout.chunks[-1]) and not ordered.flags.writeable
    assert np.array_equal(ordered.T, points[layout.order[:layout.chunks[-1]]])
    gathered = fast(points, matrices, indices, weights, layout=layout)
    for parallel in (False, True):
        assert np.array_equal(fast(points, matrices, indices, weights, parallel=parallel, layout=layout,
                                   ordered=ordered), gathered)
    assert np.abs(gathered - reference(points, matrices, indices, weights)).max() < 1e-12


@pytest.mark.parametrize("method", METHODS)
def test_ordered_points_of_other_points_or_of_another_layout_are_refused(method):
    fast = METHODS[method][0]
    points, matrices, indices, weights = random_rig(vertices=600, joints=5, stretch=False)
    layout = influence_layout(indices, weights, grouped_min=1)
    ordered = ordered_points(points, layout)
    with pytest.raises(SkinningError, match="other points"):
        fast(points + 1e-9, matrices, indices, weights, layout=layout, ordered=ordered)
    with pytest.raises(SkinningError, match="3 by 600"):
        fast(points, matrices, indices, weights, layout=layout, ordered=ordered[:, :-1].copy())
    with pytest.raises(SkinningError, match="3 by 600"):
        fast(points, matrices, indices, weights, layout=layout, ordered=ordered.astype(np.float32))
    with pytest.raises(SkinningError, match="vertices"):
        ordered_points(points[:-1], layout)


def test_a_bad_joint_spoils_only_the_vertices_it_weighs(threaded):
    """Tasks of a block share their scratch (the joints' rows): a two-joint group after a
    four-joint group with a NaN joint must not read that joint's rows. (LBS only: DQS's polar
    decomposition refuses a NaN matrix before any kernel runs.)"""
    fast = skin_points_lbs
    count = 600
    points = RNG.normal(size=(count, 3))
    matrices = np.tile(np.eye(4), (6, 1, 1))
    matrices[:, :3, 3] = RNG.normal(size=(6, 3))
    matrices[5, 0, 0] = np.nan  # joint 5
    indices, weights = np.zeros((count, 4), np.int64), np.zeros((count, 4))
    indices[:300], weights[:300] = [0, 1, 2, 5], 0.25  # four joints, one of them the bad one
    indices[300:], weights[300:, :2] = [3, 4, 3, 4], 0.5  # two joints: slots 2 and 3 empty
    layout = influence_layout(indices, weights, grouped_min=1)
    assert len(layout.chunk_group) >= 2 and sorted(layout.widths.tolist()) == [2, 4]
    with np.errstate(invalid="ignore"):
        for parallel in (False, True):
            out = fast(points, matrices, indices, weights, layout=layout, parallel=parallel)
            assert np.isfinite(out[300:]).all() and np.isnan(out[:300]).any(axis=1).all()


def joint_sets(case, vertices, joints, influences):
    """#V by N joint indices drawn from few sets (large groups), from a set per vertex (tiny
    groups), or half and half."""
    few = np.stack([RNG.choice(joints, influences, replace=False) for _ in range(3)])[RNG.integers(0, 3, vertices)]
    own = np.argsort(RNG.uniform(size=(vertices, joints)), axis=1)[:, :influences]
    if case == "mixed":
        return np.where((np.arange(vertices) % 2 == 0)[:, None], few, own)
    return few if case == "few large groups" else own


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["few large groups", "many tiny groups", "mixed"])
@pytest.mark.parametrize("grouped_min", [1, skinning.GROUPED_MIN, 10 ** 9])
def test_kernels_match_the_reference_across_group_counts(method, case, grouped_min, threaded):
    fast, reference, _ = METHODS[method]
    points, matrices, _, _ = random_rig(vertices=5000, joints=20)
    indices = joint_sets(case, 5000, 20, 4)
    weights = RNG.uniform(0.1, 1.0, size=indices.shape)
    weights /= weights.sum(axis=1, keepdims=True)
    layout = influence_layout(indices, weights, grouped_min)
    check_layout(layout, indices, weights)
    singles = len(layout.single_joints)
    if grouped_min == 1:
        assert singles == 0
    elif grouped_min == 10 ** 9:
        assert singles == 5000
    elif case == "mixed":  # the default: big groups grouped, the per-vertex sets single
        assert 0 < singles < 5000
    else:
        assert singles == (0 if case == "few large groups" else 5000)
    expected = reference(points, matrices, indices, weights)
    serial = fast(points, matrices, indices, weights, layout=layout)
    assert np.abs(serial - expected).max() < 1e-12
    assert np.array_equal(fast(points, matrices, indices, weights, parallel=True, layout=layout), serial)
    # grouped or single, a vertex gets the same bits (so the skin node's results do not change)
    assert np.array_equal(fast(points, matrices, indices, weights, layout=influence_layout(indices, weights, 1)),
                          serial)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("shape", [(50, 2), (50, 4), (50,), (50, 3, 1)])
def test_points_of_another_shape_are_refused_with_or_without_a_layout(method, shape):
    fast = METHODS[method][0]
    points, matrices, indices, weights = random_rig(vertices=50)
    layout = influence_layout(indices, weights)
    bad = RNG.normal(size=shape)
    for given in (layout, None):
        with pytest.raises(SkinningError, match=r"#V by 3 float64 array, got float64 \(50,"):
            fast(bad, matrices, indices, weights, layout=given)
    with pytest.raises(SkinningError, match=r"contiguous #V by 3 float64 array, got float32"):
        skinning._checked_layout(points.astype(np.float32), matrices, indices, weights, layout)
    with pytest.raises(SkinningError, match="not contiguous"):
        skinning._checked_layout(np.asfortranarray(points), matrices, indices, weights, layout)
    # what the public functions are given is converted to what the kernels take
    expected = fast(points, matrices, indices, weights, layout=layout)
    wide = np.hstack([points, np.ones((50, 1))])
    assert np.array_equal(fast(wide[:, :3], matrices, indices, weights, layout=layout), expected)
    assert np.array_equal(fast(np.asfortranarray(points), matrices, indices, weights, layout=layout), expected)


@pytest.mark.parametrize("grouped_min", [1, 10 ** 9])
def test_dqs_pivot_decides_the_hemisphere_within_a_group(grouped_min):
    # joints turned +130 and -130 degrees about x: their quaternions (w >= 0) lie in opposite
    # hemispheres, so vertices with the same two joints blend differently by which one weighs more
    points = RNG.normal(size=(400, 3))
    matrices = trs_to_matrix(np.zeros((2, 3)), euler_to_quat([[130.0, 0, 0], [-130.0, 0, 0]]), np.ones((2, 3)))
    real = dual_quaternion_joints(matrices)[0]
    assert np.dot(real[0], real[1]) < 0.0
    indices = np.tile([0, 1], (400, 1))
    w0 = np.linspace(0.05, 0.95, 400)
    weights = np.stack([w0, 1 - w0], axis=1)
    layout = influence_layout(indices, weights, grouped_min)
    if grouped_min == 1:
        assert len(layout.joints) == 2 and sorted(layout.pivots.tolist()) == [0, 1]
    else:  # every vertex single, with its own pivot
        assert np.array_equal(np.sort(layout.single_pivots)[[0, -1]], [0, 1])
    ours = skin_points_dqs(points, matrices, indices, weights, layout=layout)
    assert np.abs(ours - skin_points_dqs_reference(points, matrices, indices, weights)).max() < 1e-12


def test_a_layout_for_other_vertices_is_refused():
    points, matrices, indices, weights = random_rig(vertices=50)
    layout = influence_layout(indices[:40], weights[:40])
    with pytest.raises(SkinningError, match="layout is for 40 vertices, the points are 50"):
        skin_points_lbs(points, matrices, indices, weights, layout=layout)


@pytest.mark.parametrize("case", ["rigid", "stretch", "reflection", "flat"])
def test_compiled_dual_quaternion_joints_match_the_svd_reference(case):
    joints = 40
    matrices = trs_to_matrix(RNG.normal(size=(joints, 3)), quat_normalize(RNG.normal(size=(joints, 4))),
                             np.ones((joints, 3)) if case == "rigid" else RNG.uniform(0.3, 2.0, size=(joints, 3)))
    if case != "rigid":
        matrices[:, :3, :3] = matrices[:, :3, :3] @ (np.eye(3) + 0.3 * RNG.normal(size=(joints, 3, 3)))
    if case == "reflection":
        matrices[::2, :3, 0] *= -1.0
    if case == "flat":  # scaled to nothing along one axis: the SVD fallback
        matrices[:, :3, :3] = matrices[:, :3, :3] @ np.diag([1.0, 1.0, 1e-12])
    fast, reference = dual_quaternion_joints(matrices), dual_quaternion_joints_reference(matrices)
    for ours, expected in zip(fast[:3], reference[:3]):
        assert np.abs(ours - expected).max() < 1e-9
    assert fast[3] == reference[3] == (case != "rigid")
    real = fast[0]
    assert np.allclose(np.linalg.norm(real, axis=1), 1.0, atol=1e-14) and np.all(real[:, 3] >= 0.0)


def test_a_skin_error_names_its_node_and_plug_once():
    """The engine's ComputeError says where (``skin.out``); the node's own message says only what
    went wrong and how to fix it, so the location is not given twice."""
    import rigraph
    from rigraph.errors import ComputeError

    rig = rigraph.loads("""
rigraph: 1
name: broken
nodes:
  arm: {type: arm_character, params: {rings: 10, segments: 8}}
  other: {type: arm_character, params: {rings: 12, segments: 8}}
  anim: {type: pose, inputs: {skeleton: arm.skeleton}}
stacks:
  body:
    mesh: arm.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: other.binding, pose: anim.pose}}
outputs: {mesh: body.out}
""", persistent=False)
    with pytest.raises(ComputeError) as caught:
        rig.evaluate(1)
    assert str(caught.value).startswith("skin.out: the binding of 'other' has weights for 98 vertices but mesh 'arm'")
    assert caught.value.message.count("skin") == 0


def test_the_skin_node_loads_a_bind_mesh_in_order_and_gathers_a_mesh_that_changes(monkeypatch):
    """Graph behaviour: the ordered bind points are bind-time data of a skin whose mesh does not
    vary (made once, for every frame); a skin below another deformer gathers its moving input."""
    import rigraph
    import nodes.kinematics as kinematics

    seen = []
    real = kinematics.skin_points_dqs

    vouched = []

    def recording(points, *args, ordered=None, ordered_from_these=False, **kwargs):
        seen.append(None if ordered is None else id(ordered))
        vouched.append(ordered_from_these)
        return real(points, *args, ordered=ordered, ordered_from_these=ordered_from_these, **kwargs)

    monkeypatch.setattr(kinematics, "skin_points_dqs", recording)
    rig = rigraph.loads("""
rigraph: 1
name: twice
nodes:
  arm: {type: arm_character, params: {rings: 10, segments: 8}}
  anim:
    type: pose
    inputs: {skeleton: arm.skeleton}
    params: {keyframes: {elbow: {rotate: [[1, [0, 0, 0]], [10, [0, 0, 60]]]}}}
stacks:
  body:
    mesh: arm.mesh
    deformers:
      - first: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: dual_quaternion}}
      - again: {type: skin, inputs: {binding: arm.binding, pose: anim.pose}, params: {method: dual_quaternion}}
outputs: {mesh: body.out}
""", persistent=False)
    for frame in (2, 3, 4):
        rig.evaluate(frame)
    assert rig.compute_counts()["first"] == rig.compute_counts()["again"] == 3
    firsts, agains = seen[0::2], seen[1::2]
    assert None not in firsts and len(set(firsts)) == 1  # one array, made once
    assert vouched[0::2] == [True] * 3 and vouched[1::2] == [False] * 3  # made from the bind mesh's own points
    assert agains == [None] * 3
    bind = rig.pull("arm.mesh")
    binding = rig.pull("arm.binding")
    pose = rig.pull("anim.pose", 4)
    matrices = skinning_matrices(pose.matrices, binding.joint_nodes, binding.inverse_bind)
    once = skin_points_dqs_reference(bind.points, matrices, binding.indices, binding.weights)
    assert np.allclose(rig.pull("first.out", 4).points, once, atol=1e-12)
    assert np.allclose(rig.pull("again.out", 4).points,
                       skin_points_dqs_reference(once, matrices, binding.indices, binding.weights), atol=1e-12)
    # the bind mesh read again (its cache entry gone, the ordered points' still there): same
    # content, another array, which gets ordered points of its own
    graph = rig.graph
    key = (graph._entries["arm"].digests["mesh"], None)
    graph.cache._pools[0].pop(key)
    seen.clear()
    again = rig.pull("first.out", 5)
    rig.pull("first.out", 6)
    assert None not in seen and len(set(seen)) == 1 and seen[0] != firsts[0]
    assert rig.pull("arm.mesh").points is not bind.points
    pose = rig.pull("anim.pose", 5)
    matrices = skinning_matrices(pose.matrices, binding.joint_nodes, binding.inverse_bind)
    assert np.allclose(again.points, skin_points_dqs_reference(bind.points, matrices, binding.indices,
                                                               binding.weights), atol=1e-12)


def test_inputs_say_which_plugs_vary():
    import tests.engine_nodes  # noqa: F401
    from rigraph import Animated, Graph, In, Mesh, Node, Out, register_node
    from rigraph.node import Inputs

    assert Inputs(mesh=None).varies("mesh")  # outside an engine nothing says otherwise
    seen = {}

    @register_node("test_says_what_varies")
    class SaysWhatVaries(Node):
        """Records ``i.varies`` of each of its plugs."""

        mesh = In(Mesh, doc="A mesh.")
        amount = In(float, default=0.0, doc="A number.")
        out = Out(float, doc="0.")

        def compute(self, i):
            seen.update({plug: i.varies(plug) for plug in ("mesh", "amount")})
            with pytest.raises(AttributeError, match="no input plug 'nothing'"):
                i.varies("nothing")
            return {"out": 0.0}

    graph = Graph()
    graph.add_node("grid", "test_grid")
    graph.add_node("clock", "test_clock")
    graph.add_node("says", "test_says_what_varies")
    graph.connect("grid.mesh", "says.mesh")
    graph.pull("says.out", 1.0)
    assert seen == {"mesh": False, "amount": False}
    graph.connect("clock.out", "says.amount")
    graph.pull("says.out", 2.0)
    assert seen == {"mesh": False, "amount": True}
    graph.disconnect("says.amount")
    graph.set("says.amount", Animated([[1, 0.0], [10, 1.0]]))
    graph.pull("says.out", 3.0)
    assert seen == {"mesh": False, "amount": True}


@pytest.mark.parametrize("method", METHODS)
def test_ordered_points_are_compared_at_every_call_unless_the_caller_made_them_from_these(method, monkeypatch):
    """The skin node holds a bind mesh's ordered points with the very points they were taken
    from, and says so (ordered_from_these): the 64-vertex comparison is skipped; any other call
    compares, and the shape is checked either way."""
    fast = METHODS[method][0]
    compared = []
    same_bits = skinning._same_bits
    monkeypatch.setattr(skinning, "_same_bits", lambda *args: (compared.append(1), same_bits(*args))[1])
    points, matrices, indices, weights = random_rig(vertices=600, joints=5, stretch=False)
    layout = influence_layout(indices, weights, grouped_min=1)
    ordered = ordered_points(points, layout)
    first = fast(points, matrices, indices, weights, layout=layout, ordered=ordered)
    assert np.array_equal(fast(points, matrices, indices, weights, layout=layout, ordered=ordered), first)
    assert len(compared) == 2
    vouched = fast(points, matrices, indices, weights, layout=layout, ordered=ordered, ordered_from_these=True)
    assert np.array_equal(vouched, first) and len(compared) == 2
    with pytest.raises(SkinningError, match="other points"):
        fast(points + 1e-9, matrices, indices, weights, layout=layout, ordered=ordered)
    with pytest.raises(SkinningError, match="3 by 600"):
        fast(points, matrices, indices, weights, layout=layout, ordered=ordered[:, :-1].copy(), ordered_from_these=True)


def test_ordered_points_differing_at_an_interior_vertex_are_refused():
    points, matrices, indices, weights = random_rig(vertices=5000, joints=5, stretch=False)
    layout = influence_layout(indices, weights, grouped_min=1)
    sampled = np.unique(np.linspace(0, len(points) - 1, skinning.ORDERED_CHECKS).astype(int))
    ordered = ordered_points(points, layout).copy()
    ordered[:, sampled[len(sampled) // 2]] += 1e-12  # neither the first nor the last grouped vertex
    with pytest.raises(SkinningError, match="other points"):
        skin_points_lbs(points, matrices, indices, weights, layout=layout, ordered=ordered)


@pytest.mark.parametrize("method", METHODS)
def test_one_pass_kernels_give_the_per_joint_passes_bit_for_bit(method, threaded):
    """Four influences a vertex (the common case) run in one pass holding the blend in registers;
    a vertex with fewer joints adds zeros. The result is the per-joint passes' (which vertices
    of eight influences still take), composed here task by task from the same compiled pieces."""
    from nodes.algo import skinning as S

    points, matrices, indices, weights = random_rig(vertices=3000, joints=9, influences=4, stretch=False)
    layout = influence_layout(indices, weights, grouped_min=1)  # every vertex on the grouped path
    assert layout.chunks[-1] == len(points)
    assert layout.weights.shape[0] == 4 and (layout.widths < 4).any()  # some groups have empty slots
    expected = np.empty_like(points)
    rows = np.ascontiguousarray(matrices[:, :3, :].reshape(-1, 12))
    real, dual, stretch, has_stretch = dual_quaternion_joints(matrices)
    assert not has_stretch
    dq = np.concatenate([real, dual], axis=1)
    for task, group in enumerate(layout.chunk_group):
        start, count = layout.chunks[task], layout.chunks[task + 1] - layout.chunks[task]
        buffer = np.empty((14, CHUNK))
        S._gather(points, S._NOT_ORDERED, layout.order, start, count, buffer, 3, 11)
        pivot = dq[layout.pivots[group]]
        for k in range(layout.widths[group]):
            joint = layout.joints[group, k]
            slot_weights = np.ascontiguousarray(layout.weights[k, start:start + count])
            if method == "linear":
                S._lbs_slot(buffer, slot_weights, count, rows[joint])
            else:
                sign = -1.0 if dq[joint, :4] @ pivot[:4] < 0.0 else 1.0
                S._dqs_slot(buffer, slot_weights, count, sign * dq[joint], stretch[joint], False)
        if method == "linear":
            S.scatter_rows(buffer, layout.order, start, count, expected, 3)
        else:
            S._dqs_finish(buffer, count, False, layout.order, start, expected)
    fast = METHODS[method][0]
    assert np.array_equal(fast(points, matrices, indices, weights, layout=layout), expected)
    assert np.array_equal(fast(points, matrices, indices, weights, parallel=True, layout=layout), expected)
    ordered = ordered_points(points, layout)
    assert np.array_equal(fast(points, matrices, indices, weights, parallel=True, layout=layout, ordered=ordered),
                          expected)


def test_skinning_matrices_are_the_products_of_the_joints_world_and_inverse_bind_matrices():
    from nodes.algo.skinning import skinning_matrices_reference

    rng = np.random.default_rng(4)
    world = rng.normal(size=(9, 4, 4))
    joint_nodes = np.array([3, 0, 8, 3, 5], np.int32)
    inverse_bind = rng.normal(size=(5, 4, 4))
    matrices = skinning_matrices(world, joint_nodes, inverse_bind)
    assert matrices.shape == (5, 4, 4)
    assert np.allclose(matrices, skinning_matrices_reference(world, joint_nodes, inverse_bind), rtol=1e-14, atol=1e-14)
    by_hand = sum(world[3][:, k:k + 1] * inverse_bind[0][k:k + 1, :] for k in range(4))  # summed over k in order
    assert np.array_equal(matrices[0], by_hand)
    assert skinning_matrices(world, [], np.zeros((0, 4, 4))).shape == (0, 4, 4)
    for bad in ([3, 0, 9, 3, 5], [3, -1, 8, 3, 5]):
        with pytest.raises(SkinningError, match="but the pose has 9 matrices"):
            skinning_matrices(world, np.array(bad), inverse_bind)
    with pytest.raises(SkinningError, match="inverse bind"):
        skinning_matrices(world, joint_nodes, inverse_bind[:4])


def test_ordered_points_are_compared_bit_for_bit_so_a_nan_point_is_its_own_and_one_coordinate_counts():
    points, matrices, indices, weights = random_rig(vertices=2000, joints=5, stretch=False)
    layout = influence_layout(indices, weights, grouped_min=1)
    position = int(np.linspace(0, len(points) - 1, skinning.ORDERED_CHECKS).astype(int)[5])
    points = points.copy()
    points[layout.order[position]] = np.nan  # a NaN bind point stays a NaN (skinned to NaN, not refused)
    ordered = ordered_points(points, layout)
    skinned = skin_points_lbs(points, matrices, indices, weights, layout=layout, ordered=ordered)
    assert np.isnan(skinned[layout.order[position]]).all()
    for row in range(3):
        other = ordered.copy()
        other[row, position] = 1.0
        with pytest.raises(SkinningError, match="other points"):
            skin_points_lbs(points, matrices, indices, weights, layout=layout, ordered=other)
    # the compiled comparison against the numpy one (bytes): equal, negated, one ulp off
    sample = skinning._ordered_sample(ordered.shape[1])
    nudged = ordered.copy()
    nudged[2, sample[3]] = np.nextafter(nudged[2, sample[3]], np.inf)
    for candidate, same in ((ordered, True), (-ordered, False), (nudged, False)):
        assert skinning._same_bits(points.view(np.int64), candidate.view(np.int64), layout.order, sample) is same
        assert skinning._same_bits_reference(points, candidate, layout.order, sample) is same
