"""One keyframe interpolation with one meaning of smooth (issue 9): keyframed params, the pose
node's keys and glTF's STEP/LINEAR samplers agree; smooth is monotone and never overshoots."""
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from nodes.algo.keyframes import make_channel_group, sample_group
from nodes.kinematics import PoseNode
from nodes.values import Skeleton
from rigraph import Animated
from rigraph.animation import interpolate, smooth_slopes
from tests.helpers import run_node

FLAT_STEP = [[0, 0.0], [10, 0.0], [20, 10.0], [30, 10.0]]


def random_keys(seed, count=7, width=3):
    rng = np.random.default_rng(seed)
    frames = np.cumsum(rng.uniform(0.5, 6.0, count))
    return frames, rng.normal(0.0, 5.0, (count, width))


def test_keys_0_0_10_10_never_leave_their_range_where_catmull_rom_dipped_below():
    frames = np.linspace(-5, 35, 801)
    values = np.array([Animated(FLAT_STEP, "smooth")(f) for f in frames])
    assert values.min() >= 0.0 and values.max() <= 10.0
    assert np.all(np.diff(values) >= -1e-12)  # monotone keys, monotone curve
    # the Catmull-Rom tangents the pose node used went to -0.625 between the two 0 keys
    assert np.all(values[(frames > 0) & (frames < 10)] == 0.0)


def test_the_pose_node_and_keyframed_params_give_the_same_smooth_values():
    skeleton = Skeleton(("root",), [-1], np.eye(4)[None])
    keys = {"root": {"translate": [[f, [v, 0.0, 0.0]] for f, v in FLAT_STEP + [[40, -3.0], [41, 6.0]]]}}
    param = Animated(FLAT_STEP + [[40, -3.0], [41, 6.0]], "smooth")
    for frame in np.linspace(-2, 45, 95):
        pose = run_node(PoseNode, frame=frame, skeleton=skeleton, keyframes=keys, interpolation="smooth")["pose"]
        assert pose.matrices[0, 0, 3] == pytest.approx(param(frame), abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_smooth_inside_slopes_are_pchips_and_the_ends_are_flat(seed):
    frames, values = random_keys(seed)
    slopes = smooth_slopes(frames, values)
    reference = PchipInterpolator(frames, values, axis=0).derivative()(frames)
    assert np.allclose(slopes[1:-1], reference[1:-1], rtol=1e-12, atol=1e-12)
    assert np.all(slopes[[0, -1]] == 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_smooth_is_c1_passes_its_keys_and_stays_between_neighbouring_keys(seed):
    frames, values = random_keys(seed)
    for k, frame in enumerate(frames):
        assert np.allclose(interpolate(frames, values, frame, "smooth"), values[k], atol=1e-12)
    h = 1e-6
    for frame in frames[1:-1]:  # left and right slopes agree at every key
        left = (interpolate(frames, values, frame, "smooth") - interpolate(frames, values, frame - h, "smooth")) / h
        right = (interpolate(frames, values, frame + h, "smooth") - interpolate(frames, values, frame, "smooth")) / h
        assert np.allclose(left, right, atol=1e-4 * (1 + np.abs(values).max()))
    for k in range(len(frames) - 1):
        inside = np.array([interpolate(frames, values, f, "smooth")
                           for f in np.linspace(frames[k], frames[k + 1], 41)])
        low, high = np.minimum(values[k], values[k + 1]), np.maximum(values[k], values[k + 1])
        assert np.all(inside >= low - 1e-12) and np.all(inside <= high + 1e-12)


@pytest.mark.parametrize("interpolation", ["linear", "step"])
def test_gltf_step_and_linear_samplers_agree_with_the_one_interpolation(interpolation):
    channels = [random_keys(seed, count=3 + seed) for seed in range(4)]
    group = make_channel_group("translation", interpolation.upper(), range(4),
                               [frames / 24.0 for frames, _ in channels], [values for _, values in channels])
    for time in np.r_[np.linspace(-0.1, 1.8, 157), [frames[k] / 24.0 for frames, _ in channels for k in range(3)]]:
        sampled = sample_group(group, time)
        for c, (frames, values) in enumerate(channels):
            assert np.allclose(sampled[c], interpolate(frames / 24.0, values, time, interpolation), atol=1e-12), time


def test_values_hold_outside_the_keys_and_unknown_modes_are_refused():
    frames, values = random_keys(0)
    for mode in ("linear", "smooth", "step"):
        assert np.array_equal(interpolate(frames, values, frames[0] - 5, mode), values[0])
        assert np.array_equal(interpolate(frames, values, frames[-1] + 5, mode), values[-1])
    with pytest.raises(ValueError, match="linear, smooth or step"):
        interpolate(frames, values, 1.0, "cubic")


def _pose_reference(skeleton, frame, rotations, translations, keyframes, order="xyz", mode="smooth"):
    """The pose node's matrices, the plain way: every joint turned by its Euler angles."""
    from nodes.algo.keyframes import world_matrices_reference
    from nodes.algo.transforms import euler_to_quat, quat_to_matrix

    index = {name: k for k, name in enumerate(skeleton.names)}
    euler, offset = np.zeros((len(index), 3)), np.zeros((len(index), 3))
    for source, target in ((rotations, euler), (translations, offset)):
        for joint, vector in source.items():
            target[index[joint]] += vector
    for joint, channels in keyframes.items():
        for channel, entries in channels.items():
            value = interpolate([e[0] for e in entries], [e[1] for e in entries], frame, mode)
            (euler if channel == "rotate" else offset)[index[joint]] += value
    rotate = np.tile(np.eye(4), (len(index), 1, 1))
    rotate[:, :3, :3] = quat_to_matrix(euler_to_quat(euler, order))
    local = skeleton.rest_local @ rotate
    local[:, :3, 3] += offset
    return world_matrices_reference(local, skeleton.parents)


@pytest.mark.parametrize("mode, order", [("smooth", "xyz"), ("linear", "zxy"), ("step", "yzx")])
def test_the_pose_node_turns_each_joint_by_its_static_and_keyed_values_and_follows_every_edit(mode, order):
    import rigraph
    from tests.helpers import ROOT

    rig = rigraph.load(ROOT / "rigs" / "neck.yaml", persistent=False)
    skeleton = rig.pull("bust.skeleton")
    keys = {"neck_1": {"rotate": [[1, [0, 0, 0]], [20, [30, -10, 5]]], "translate": [[1, [0, 0, 0]], [9, [0.1, 0, 0]]]},
            "head": {"rotate": [[1, [5, 0, 0]], [4, [5, 0, 0]], [30, [0, 40, 0]]]}}
    rotations, translations = {"neck_0": [0, 0, 12]}, {"head": [0.0, 0.02, 0.0]}
    rig.set("anim.keyframes", keys)
    rig.set("anim.rotations", rotations)
    rig.set("anim.translations", translations)
    rig.set("anim.interpolation", mode)
    rig.set("anim.rotate_order", order)

    def check(frame):
        expected = _pose_reference(skeleton, frame, rotations, translations, keys, order, mode)
        assert np.allclose(rig.pull("anim.pose", frame).matrices, expected, rtol=0, atol=1e-12)

    for frame in (1.0, 6.5, 14.0, 33.0):
        check(frame)
    keys["head"]["rotate"][2] = [30, [0, -40, 0]]  # each edit after a pull reaches the parsed values
    rig.set("anim.keyframes", keys)
    check(33.0)
    rotations = {"neck_0": [7, 0, 12], "head": [0, 0, -9]}
    rig.set("anim.rotations", rotations)
    check(33.0)
    translations = {"neck_1": [0.01, 0.0, 0.0]}
    rig.set("anim.translations", translations)
    check(6.5)
