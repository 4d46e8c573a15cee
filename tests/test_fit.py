"""Fitting a resculptor to a sculpt (rigraph fit): the apply's Jacobian against finite
differences, the choice of drivers, recovery of known offsets, unrelated sculpts, smoothness,
saving with comments, building up examples, and bad input."""
import copy
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

import rigraph
from rigraph.cli import main
from rigraph.fit import FitError, read_target
from rigraph.formats import write_obj
from rigraph.yamledit import edit_text
from rigraph.yamlio import load_yaml

from nodes.algo import curve as curves
from nodes.algo.apply import apply_resculptor
from nodes.algo.apply_jacobian import LengthGradient, apply_jacobian, apply_normal_equations
from nodes.algo.bind import bind_resculptor
from nodes.algo.driver_choice import choose_drivers
from nodes.algo.procedural import arm, capsule
from nodes.values import Binding, Curve, Pose

from .helpers import MODELS, ROOT, needs_models

TUBE = textwrap.dedent("""\
    # A bending tube with a resculptor down its side.
    rigraph: 1
    name: tube
    frames: [1, 24]
    nodes:
      tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2, rings: 48, segments: 24}}
      anim:
        type: pose
        inputs: {skeleton: tube.skeleton}
        params: {keyframes: {joint_1: {rotate: [[1, [0, 0, 0]], [24, [0, 0, 60]]]}}}
      side:   # eight control points along +X
        type: curve
        params: {points: [[0.1, 0.2, 0], [0.1, 0.29, 0], [0.1, 0.37, 0], [0.1, 0.45, 0], [0.1, 0.53, 0],
                          [0.1, 0.61, 0], [0.1, 0.7, 0], [0.1, 0.8, 0]]}
    stacks:
      body:
        mesh: tube.mesh
        deformers:
          - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}}
          - bulge:     # the entry fit works on
              type: resculptor
              inputs: {curve: side.out}
              methods:
                - type: pose_space_offset
                  name: flex
                  inputs: {pose: anim.pose}
                  params:
                    drivers: [{joint: joint_1, parent: joint_0, mode: angle, axis: [0, 0, 1]}]
              params: {falloff_distance: 0.3, volume_distance: 0.2}
    outputs: {mesh: body.out}
    """)
PLAIN = TUBE.replace("""          methods:
            - type: pose_space_offset
              name: flex
              inputs: {pose: anim.pose}
              params:
                drivers: [{joint: joint_1, parent: joint_0, mode: angle, axis: [0, 0, 1]}]
""", "")
RELAXED = TUBE.replace("""                drivers: [{joint: joint_1, parent: joint_0, mode: angle, axis: [0, 0, 1]}]
""", """                drivers: [{joint: joint_1, parent: joint_0, mode: angle, axis: [0, 0, 1]}]
            - {type: curve_relax, params: {iterations: 3, strength: 0.3}}
""")
FRAME = 18


def tube(text=TUBE, **params):
    rig = rigraph.loads(text, persistent=False)
    for name, value in params.items():
        rig.set(f"bulge.{name}", value)
    return rig


def diagonal(points) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def known_offsets(count: int, size: float, seed: int = 0) -> np.ndarray:
    """#P by 3 offsets in the curve's frames, zero at the ends, a few percent of ``size``."""
    rng = np.random.default_rng(seed)
    offsets = rng.normal(0.0, 0.02 * size, (count, 3))
    offsets[[0, -1]] = 0.0
    return offsets


def target_with(rig, method, frame, offsets) -> np.ndarray:
    """The rig's output at ``frame`` with an example of ``offsets`` at that frame's pose; the rig
    is left as it was."""
    before = rig.get(f"{method}.examples")
    pose = rig.pull(f"{method}.driver_vector", frame)
    rig.set(f"{method}.examples", list(before) + [{"name": "known", "pose": pose, "offsets": offsets.tolist()}])
    target = np.array(rig.evaluate(frame)[next(iter(rig.outputs))].points)
    rig.set(f"{method}.examples", before)
    return target


def reached_of(rig, entry, frame) -> np.ndarray:
    """The vertices the entry reaches: primary or volume weight above 0."""
    return np.flatnonzero((rig.pull(f"{entry}.weights", frame) > 0) | (rig.pull(f"{entry}.volume_weights", frame) > 0))


def case_id(value):
    return value if isinstance(value, str) else ""


def vertex_normals(points, faces) -> np.ndarray:
    normals = np.zeros_like(points)
    face_normals = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def bump_target(rig, entry, frame, height, width):
    """The output at ``frame`` with a Gaussian bump along the surface normal at the centre of the
    entry's region (the reached vertex nearest the weighted mean of the reached ones)."""
    mesh = rig.evaluate(frame)[next(iter(rig.outputs))]
    weights = rig.pull(f"{entry}.weights", frame)
    centre_of = (weights[:, None] * mesh.points).sum(axis=0) / weights.sum()
    centre = int(np.argmin(np.where(weights > 0, np.linalg.norm(mesh.points - centre_of, axis=1), np.inf)))
    normal = vertex_normals(mesh.points, mesh.faces)[centre]
    distance = np.linalg.norm(mesh.points - mesh.points[centre], axis=1)
    bump = height * np.exp(-0.5 * (distance / width) ** 2)[:, None] * normal
    return mesh.points + bump, bump


# ---------------------------------------------------------------------------------------------- the Jacobian


def _bound(part, curve_points, **params):
    curve = Curve(np.asarray(curve_points, float), 3)
    binding = bind_resculptor(part.points, part.faces, curve, params.get("falloff", 0.3), 1.5, "geodesic",
                              params.get("volume", 0.2), 0.5)
    rng = np.random.default_rng(3)
    size = diagonal(part.points)
    vin = part.points + rng.normal(0.0, 0.005 * size, part.points.shape)
    kinematic = Curve(curve.points + rng.normal(0.0, 0.01 * size, curve.points.shape), 3)
    resculpted = Curve(kinematic.points + rng.normal(0.0, 0.03 * size, curve.points.shape), 3)
    return binding, vin, kinematic, resculpted


MESHES = {
    "capsule": lambda: (capsule(radius=0.1, length=1.0, rings=40, segments=16),
                        [[0.1, 0.2 + 0.1 * k, 0.0] for k in range(7)]),
    "arm": lambda: (arm(rings=36, segments=16), None),
}


def _mesh(name):
    part, points = MESHES[name]()
    if points is None:
        points = part.curves["bicep"]
    return part, points


@pytest.mark.parametrize("mesh", list(MESHES))
@pytest.mark.parametrize("mode, volume_envelope, sliding", [
    ("parametric", 0.0, 1.0), ("parametric", 1.3, 1.0),
    ("arclength", 0.0, 1.0), ("arclength", 1.3, 1.0), ("arclength", 0.8, 0.6)])
def test_apply_jacobian_matches_central_differences_of_the_apply(mesh, mode, volume_envelope, sliding):
    part, points = _mesh(mesh)
    binding, vin, kinematic, resculpted = _bound(part, points)
    assert binding.active_count > 50
    jacobian = apply_jacobian(binding, vin, kinematic, resculpted, mode, sliding, 0.8, volume_envelope)
    step = 1e-6
    numeric = np.empty_like(jacobian)
    for column in range(resculpted.points.size):
        moved = np.zeros(resculpted.points.size)
        moved[column] = step
        ahead = apply_resculptor(binding, vin, kinematic, Curve(resculpted.points + moved.reshape(-1, 3), 3),
                                 mode, sliding, 0.8, volume_envelope)
        behind = apply_resculptor(binding, vin, kinematic, Curve(resculpted.points - moved.reshape(-1, 3), 3),
                                  mode, sliding, 0.8, volume_envelope)
        numeric[:, column] = ((ahead - behind)[binding.active] / (2 * step)).ravel()
    assert np.abs(jacobian - numeric).max() <= 1e-6 * np.abs(numeric).max()


@pytest.mark.parametrize("mode", ["parametric", "arclength"])
def test_normal_equations_are_those_of_the_dense_jacobian(mode):
    part, points = _mesh("capsule")
    # volume_distance below the falloff: some active vertices have a volume term, some not
    binding, vin, kinematic, resculpted = _bound(part, points, falloff=0.3, volume=0.12)
    h = binding.active_volume_weights
    assert np.any(h > 0) and np.any(h == 0)
    residual = np.random.default_rng(5).normal(size=vin.shape)
    jacobian = apply_jacobian(binding, vin, kinematic, resculpted, mode, 1.0, 0.9, 1.2)
    normal, gradient = apply_normal_equations(binding, vin, kinematic, resculpted, residual, mode, 1.0, 0.9, 1.2,
                                              chunk=37)
    np.testing.assert_allclose(normal, jacobian.T @ jacobian, rtol=1e-10, atol=1e-10 * np.abs(normal).max())
    np.testing.assert_allclose(gradient, jacobian.T @ residual[binding.active].ravel(), rtol=1e-10,
                               atol=1e-10 * np.abs(gradient).max())


@pytest.mark.parametrize("degree", [1, 3])
def test_length_gradient_is_the_gradient_of_the_arclength(degree):
    rng = np.random.default_rng(2)
    curve = Curve(np.cumsum(rng.normal(0.0, 0.1, (9, 3)) + [0.2, 0, 0], axis=0), degree)
    length_gradient = LengthGradient(curve)
    x = np.array([0.0, 0.13, 0.5, 0.77, 1.0])
    gradient = length_gradient(x)

    def lengths(points):
        moved = Curve(points, degree)
        return curves.arclength_table(moved).s_of_u(x) * curves.curve_length(moved)

    step = 1e-6
    numeric = np.empty_like(gradient)
    for k in range(len(curve.points)):
        for d in range(3):
            moved = curve.points.copy()
            moved[k, d] += step
            ahead = lengths(moved)
            moved[k, d] -= 2 * step
            numeric[:, k, d] = (ahead - lengths(moved)) / (2 * step)
    np.testing.assert_allclose(gradient, numeric, atol=1e-7)
    np.testing.assert_allclose(length_gradient.total, gradient[-1], atol=1e-12)


# ---------------------------------------------------------------------------------------------- drivers


def _bent_capsule(angles):
    """A 3-joint capsule's binding and a pose with joint k turned by angles[k] degrees about Z
    (each relative to its parent)."""
    part = capsule(radius=0.1, length=1.0, joints=3, rings=30, segments=12)
    binding = Binding(part.names, np.arange(3), np.linalg.inv(part.rest_world), part.indices, part.weights,
                      parents=part.parents)
    world, matrices = np.eye(4), []
    for joint, angle in enumerate(angles):
        turn = np.eye(4)
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        turn[:2, :2] = [[c, -s], [s, c]]
        world = world @ part.rest_local[joint] @ turn
        matrices.append(world)
    return part, binding, Pose(part.names, np.array(matrices), part.rest_world)


def test_the_drivers_are_the_joints_turned_most_near_the_curve():
    part, binding, pose = _bent_capsule([0.0, 50.0, 5.0])
    near = np.where(np.abs(part.points[:, 1] - 1 / 3) < 0.15, 1.0, 0.0)  # around joint_1
    (spec, description), = choose_drivers(pose, binding, near)
    assert spec == {"joint": "joint_1", "parent": "joint_0", "mode": "quaternion"}
    assert "50.0 degrees" in description and "relative to joint_0" in description
    # the same turn far from the weighted vertices counts for nothing there
    far = np.where(part.points[:, 1] < 0.05, 1.0, 0.0)
    with pytest.raises(ValueError, match="no joint that moves the vertices"):
        choose_drivers(pose, binding, far)
    # two joints turned about as much near the curve: both drive, the larger first
    part, binding, pose = _bent_capsule([0.0, 30.0, 28.0])
    everywhere = np.ones(len(part.points))
    specs = [spec["joint"] for spec, _ in choose_drivers(pose, binding, everywhere)]
    assert specs[:2] == ["joint_1", "joint_2"] or specs[:2] == ["joint_2", "joint_1"]
    assert "joint_0" not in specs


def test_named_drivers_are_checked_against_the_pose():
    part, binding, pose = _bent_capsule([0.0, 50.0, 0.0])
    (spec, _), = choose_drivers(pose, binding, np.ones(len(part.points)), joints=["joint_2"])
    assert spec == {"joint": "joint_2", "parent": "joint_1", "mode": "quaternion"}
    with pytest.raises(ValueError, match="the pose has no joint 'elbow'"):
        choose_drivers(pose, binding, np.ones(len(part.points)), joints=["elbow"])
    with pytest.raises(ValueError, match="no joint that moves"):
        choose_drivers(Pose(pose.names, pose.bind_matrices, pose.bind_matrices), binding, np.ones(len(part.points)))


# ---------------------------------------------------------------------------------------------- recovery


def _recovery_cases():
    cases = [
        ("tube, parametric with volume", lambda: tube(), "bulge", "bulge/flex", FRAME),
        ("tube, parametric without volume", lambda: tube(volume_envelope=0.0), "bulge", "bulge/flex", FRAME),
        ("tube, arclength with volume", lambda: tube(parameterization="arclength"), "bulge", "bulge/flex", FRAME),
        ("tube, a relax after the offsets", lambda: tube(RELAXED), "bulge", "bulge/flex", FRAME),
        ("arm", lambda: rigraph.load(ROOT / "rigs/arm.yaml", persistent=False), "bicep", "bicep/flex", 12),
        ("neck", lambda: rigraph.load(ROOT / "rigs/neck.yaml", persistent=False), "bulge", "bulge/nod", 9),
    ]
    cases.append(pytest.param("cesium_man", lambda: rigraph.load(ROOT / "rigs/cesium_man.yaml", persistent=False),
                              "knee", "knee/bend", 20, marks=needs_models()))
    return cases


@pytest.mark.parametrize("name, make, entry, method, frame", _recovery_cases(), ids=case_id)
def test_a_target_the_rig_made_with_known_offsets_is_recovered(name, make, entry, method, frame):
    rig = make()
    incoming = rig.pull(rig.graph.source(f"{method}.curve"), frame)
    offsets = known_offsets(len(incoming.points), diagonal(incoming.points))
    target = target_with(rig, method, frame, offsets)
    report = rigraph.fit(rig, entry, target, frame, "sculpt", smoothness=0.0)
    fitted = rig.evaluate(frame)[next(iter(rig.outputs))].points
    size = diagonal(target)
    assert np.abs(fitted - target).max() <= 1e-5 * size, name
    assert report.after.max <= 1e-5 * size < report.before.max
    assert report.reached == len(reached_of(rig, entry, frame))
    assert [e["name"] for e in rig.get(f"{method}.examples")][-1] == "sculpt"


def test_the_linear_case_is_solved_in_one_step():
    rig = tube(volume_envelope=0.0)
    offsets = known_offsets(8, 0.6)
    report = rigraph.fit(rig, "bulge", target_with(rig, "bulge/flex", FRAME, offsets), FRAME, "sculpt", 0.0)
    assert report.linearizations == 1
    np.testing.assert_allclose(report.offsets, offsets, atol=1e-8)  # parametric: every component is seen


def _bump_cases():
    return [
        ("tube, parametric", lambda: tube(volume_envelope=0.0), "bulge", FRAME),
        ("tube, arclength with volume", lambda: tube(parameterization="arclength"), "bulge", FRAME),
        ("arm", lambda: rigraph.load(ROOT / "rigs/arm.yaml", persistent=False), "bicep", 12),
        ("neck", lambda: rigraph.load(ROOT / "rigs/neck.yaml", persistent=False), "bulge", 9),
        pytest.param("cesium_man", lambda: rigraph.load(ROOT / "rigs/cesium_man.yaml", persistent=False), "knee", 20,
                     marks=needs_models()),
    ]


@pytest.mark.parametrize("name, make, entry, frame", _bump_cases(), ids=case_id)
def test_an_unrelated_bump_is_fitted_to_half_its_rms_or_better(name, make, entry, frame):
    rig = make()
    reach = rig.get(f"{entry}.falloff_distance")  # a bump of the entry's size: sigma a quarter of its falloff
    target, bump = bump_target(rig, entry, frame, height=reach / 10, width=reach / 4)
    report = rigraph.fit(rig, entry, target, frame, "bump")
    reached = reached_of(rig, entry, frame)
    bump_rms = float(np.sqrt(np.mean(np.sum(bump[reached] ** 2, axis=1))))
    assert report.before.rms == pytest.approx(bump_rms, rel=1e-6)
    assert report.after.rms <= 0.5 * bump_rms, name
    fitted = rig.evaluate(frame)[next(iter(rig.outputs))].points
    assert report.after.rms == pytest.approx(
        float(np.sqrt(np.mean(np.sum((fitted - target)[reached] ** 2, axis=1)))), rel=1e-9)


def test_more_smoothness_gives_smoother_offsets_and_a_larger_residual():
    rig = tube(volume_envelope=0.0)
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.05)
    roughness, residuals = [], []
    for smoothness in (0.0, 1e-3, 1e-1, 10.0):
        report = rigraph.fit(rig, "bulge", target, FRAME, "bump", smoothness)
        roughness.append(float(np.linalg.norm(np.diff(report.offsets, n=2, axis=0))))
        residuals.append(report.after.rms)
    assert all(a > b for a, b in zip(roughness, roughness[1:])), roughness
    assert all(a < b for a, b in zip(residuals, residuals[1:])), residuals


# ---------------------------------------------------------------------------------------------- the rig file


def test_save_reload_evaluate_gives_the_fitted_output(tmp_path):
    rig = tube()
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.08)
    rigraph.fit(rig, "bulge", target, FRAME, "bump")
    rig.save(tmp_path / "fitted.yaml")
    again = rigraph.load(tmp_path / "fitted.yaml", persistent=False)
    for frame in (FRAME, 9, 24):  # the example and what it does between the poses
        np.testing.assert_array_equal(again.evaluate(frame)["mesh"].points, rig.evaluate(frame)["mesh"].points)


def test_fits_at_several_frames_build_up_the_example_set(tmp_path):
    rig = tube()
    first, _ = bump_target(rig, "bulge", 12, height=0.01, width=0.08)
    rigraph.fit(rig, "bulge", first, 12, "half")
    at_twelve = rig.evaluate(12)["mesh"].points
    second, _ = bump_target(rig, "bulge", 24, height=0.03, width=0.08)
    report = rigraph.fit(rig, "bulge", second, 24, "full")
    assert [e["name"] for e in rig.get("bulge/flex.examples")] == ["half", "full"]
    # the pose-space offset is exact at its examples: the second fit leaves the first frame alone
    np.testing.assert_allclose(rig.evaluate(12)["mesh"].points, at_twelve, atol=1e-9)
    again = rigraph.fit(rig, "bulge", second, 24, "full")  # fitting it again replaces it
    assert again.replaced and not report.replaced
    assert [e["name"] for e in rig.get("bulge/flex.examples")] == ["half", "full"]


def test_an_entry_without_pose_space_offset_gets_one_driven_by_the_bent_joint(tmp_path):
    path = tmp_path / "tube.yaml"
    path.write_text(PLAIN)
    rig = rigraph.load(path, persistent=False)
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.08)
    report = rigraph.fit(rig, "bulge", target, FRAME, "bump")
    assert report.method == "bulge/pose_space_offset" and "joint_1" in report.added[0]
    assert rig.get("bulge/pose_space_offset.drivers") == [{"joint": "joint_1", "parent": "joint_0",
                                                          "mode": "quaternion"}]
    assert report.after.rms < report.before.rms
    fitted = rig.evaluate(FRAME)["mesh"].points
    rig.save(path)
    text = path.read_text()
    assert "# A bending tube with a resculptor down its side." in text and "# the entry fit works on" in text
    assert text.splitlines()[:12] == PLAIN.splitlines()[:12]  # untouched lines stay as written
    again = rigraph.load(path, persistent=False)
    np.testing.assert_array_equal(again.evaluate(FRAME)["mesh"].points, fitted)
    # at the rest pose the added method does nothing
    np.testing.assert_allclose(again.evaluate(1)["mesh"].points, tube(PLAIN).evaluate(1)["mesh"].points, atol=1e-12)


def test_named_drivers_and_an_ambiguous_method():
    rig = tube(PLAIN)
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.08)
    report = rigraph.fit(rig, "bulge", target, FRAME, "bump", drivers=["joint_1"])
    assert report.method == "bulge/pose_space_offset"
    with pytest.raises(FitError, match="--drivers chooses the drivers of a pose_space_offset that fit adds"):
        rigraph.fit(rig, "bulge", target, FRAME, "bump", drivers=["joint_0"])
    doubled = TUBE.replace("""          params: {falloff_distance: 0.3, volume_distance: 0.2}""",
                           """            - {type: pose_space_offset, name: other, inputs: {pose: anim.pose},
               params: {drivers: [{joint: joint_1}]}}
          params: {falloff_distance: 0.3, volume_distance: 0.2}""")
    rig = tube(doubled)
    with pytest.raises(FitError, match="has 2 pose_space_offset methods"):
        rigraph.fit(rig, "bulge", target, FRAME, "bump")
    report = rigraph.fit(rig, "bulge", target, FRAME, "bump", method="other")
    assert report.method == "bulge/other" and rig.get("bulge/flex.examples") == []


def test_comments_order_and_styles_survive_save(tmp_path):
    for path in sorted((ROOT / "rigs").glob("*.yaml")):
        text = path.read_text()
        data, _ = load_yaml(text)
        assert edit_text(text, data, data) == text, path.name  # an unedited rig saves as it was
    rig = tube()
    rig.set("bulge.falloff_distance", 0.25)
    rig.set("tube.rings", 40)
    rig.save(tmp_path / "edited.yaml")
    saved = (tmp_path / "edited.yaml").read_text()
    changed = [(a, b) for a, b in zip(TUBE.splitlines(), saved.splitlines()) if a != b]
    assert len(saved.splitlines()) == len(TUBE.splitlines())
    assert [b for _, b in changed] == [
        "  tube: {type: capsule_character, params: {radius: 0.1, length: 1.0, joints: 2, rings: 40, segments: 24}}",
        "          params: {falloff_distance: 0.25, volume_distance: 0.2}"]


def test_new_values_are_written_so_the_reader_reads_them_back():
    text = "rigraph: 1\nname: x   # a name\nnodes: {}\n"
    old, _ = load_yaml(text)
    new = copy.deepcopy(old)
    new["nodes"] = {"a": {"type": "curve", "params": {"words": ["yes", "on", "1.5", "~", "plain"], "small": 1e-05,
                                                       "big": 1e16, "flag": True}}}
    edited = edit_text(text, old, new)
    assert "# a name" in edited
    assert load_yaml(edited)[0] == new and yaml.safe_load(edited) == new
    # a file ruamel reads otherwise than the rig-file reader (YAML 1.1's yes) is not edited
    assert edit_text("rigraph: 1\nname: x\nflag: yes\n", {"rigraph": 1, "name": "x", "flag": True},
                     {"rigraph": 1, "name": "y", "flag": True}) is None


# ---------------------------------------------------------------------------------------------- command line


@pytest.fixture
def files(tmp_path):
    rig_path = tmp_path / "tube.yaml"
    rig_path.write_text(TUBE)
    rig = rigraph.load(rig_path, persistent=False)
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.08)
    mesh = rig.evaluate(FRAME)["mesh"]
    write_obj(tmp_path / "sculpt.obj", mesh.with_points(target))
    write_obj(tmp_path / "same.obj", mesh)
    return rig_path, tmp_path


def test_the_command_fits_prints_the_residuals_and_writes_the_rig(files, capsys):
    rig_path, folder = files
    out = folder / "fitted.yaml"
    code = main(["fit", str(rig_path), "--entry", "bulge", "--target", str(folder / "sculpt.obj"), "--frame",
                 str(FRAME), "--example", "bump", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert rig_path.read_text() == TUBE  # --out: the rig itself is not touched
    reached = len(reached_of(rigraph.load(rig_path, persistent=False), "bulge", FRAME))
    assert f"the entry reaches {reached} of 1154 vertices" in printed
    assert "before: RMS" in printed and "(100%)" in printed and "after:  RMS" in printed
    fitted = rigraph.load(out, persistent=False)
    target = read_target(folder / "sculpt.obj")
    report_rms = float(printed.split("after:  RMS ")[1].split()[0])
    difference = (fitted.evaluate(FRAME)["mesh"].points - target)
    inside = reached_of(fitted, "bulge", FRAME)
    assert report_rms == pytest.approx(float(np.sqrt(np.mean(np.sum(difference[inside] ** 2, axis=1)))), rel=1e-5)
    # without --out the rig file itself is edited, keeping its comments
    assert main(["fit", str(rig_path), "--entry", "bulge", "--target", str(folder / "sculpt.obj"), "--frame", "12",
                 "--example", "early"]) == 0
    text = rig_path.read_text()
    assert "# the entry fit works on" in text and "name: early" in text


@pytest.mark.parametrize("arguments, message", [
    (["--entry", "skin"], "skin is a skin entry, not a resculptor: fit works on resculptor entries (this rig's: "
                          "bulge)"),
    (["--entry", "bulgy"], "did you mean 'bulge'"),
    (["--frame", "30"], "frame 30 is outside the rig's frames 1-24"),
    (["--frame", "1"], "read the rest pose"),
    (["--target", "same.obj"], "nothing to fit; nothing was written"),
    (["--target", "small.obj"], "the target has 3 vertices but body.out has 1154"),
    (["--target", "missing.obj"], "target file not found"),
    (["--smoothness", "-1"], "smoothness must be a finite number >= 0"),
])
def test_bad_input_is_one_line_with_exit_2_and_writes_nothing(files, capsys, arguments, message):
    rig_path, folder = files
    write_obj(folder / "small.obj", rigraph.Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]])))
    given = {"--entry": "bulge", "--target": "sculpt.obj", "--frame": str(FRAME), "--example": "bump"}
    given.update(dict(zip(arguments[::2], arguments[1::2])))
    given["--target"] = str(folder / given["--target"])
    argv = ["fit", str(rig_path)] + [item for pair in given.items() for item in pair]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rigraph fit: ") and message in err and len(err.splitlines()) == 1
    assert rig_path.read_text() == TUBE


def test_a_failed_fit_leaves_the_rig_as_it_was():
    rig = tube(PLAIN)
    before = rig.composites["bulge"]
    target = rig.evaluate(1)["mesh"].points + 0.001
    with pytest.raises(FitError, match="no joint that moves the vertices"):
        rigraph.fit(rig, "bulge", target, 1, "rest")  # nothing is turned at frame 1: no driver to add
    assert rig.composites["bulge"] == before
    rig = tube()
    rig.set("bulge.envelope", 0.0)
    with pytest.raises(FitError, match="disabled"):
        rigraph.fit(rig, "bulge", rig.evaluate(FRAME)["mesh"].points + 0.001, FRAME, "x")
    assert rig.get("bulge/flex.examples") == []
    # a failure after the method was added: the rig is rebuilt as it was
    rig = tube(PLAIN)
    rig.set("bulge.envelope", 0.0)
    graph = rig.graph
    with pytest.raises(FitError, match="disabled"):
        rigraph.fit(rig, "bulge", rig.evaluate(FRAME)["mesh"].points + 0.001, FRAME, "x")
    assert rig.graph is graph and rig.composites["bulge"] == before and rig.get("bulge.envelope") == 0.0


def test_the_readme_example_runs_as_written(tmp_path, monkeypatch, capsys):
    import re

    block = next(b for b in re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
                 if "rigraph.fit(" in b)
    rig = rigraph.load(ROOT / "rigs/arm.yaml", persistent=False)
    target, _ = bump_target(rig, "bicep", 12, height=0.014, width=0.035)
    write_obj(tmp_path / "bicep_sculpt.obj", rig.evaluate(12)["mesh"].with_points(target))
    monkeypatch.chdir(ROOT)
    block = block.replace('"bicep_sculpt.obj"', repr(str(tmp_path / "bicep_sculpt.obj")))
    block = block.replace('"arm_fitted.yaml"', repr(str(tmp_path / "arm_fitted.yaml")))
    exec(compile(block, "README.md", "exec"), {})
    assert "the entry reaches" in capsys.readouterr().out
    fitted = rigraph.load(tmp_path / "arm_fitted.yaml", persistent=False)
    assert [e["name"] for e in fitted.get("bicep/flex.examples")] == ["full bend", "half bend"]
    assert (tmp_path / "arm_fitted.yaml").read_text().startswith((ROOT / "rigs/arm.yaml").read_text().splitlines()[0])


def test_a_fit_binds_nothing_again():
    rig = tube()
    rig.evaluate(FRAME)
    target, _ = bump_target(rig, "bulge", FRAME, height=0.02, width=0.08)
    rigraph.fit(rig, "bulge", target, FRAME, "bump")
    counts = rig.compute_counts()
    # (the skin twice: the first evaluation's output became the stack's working buffer, and the fit
    # asks for the apply's input mesh at its frame)
    assert counts["bulge/bind"] == 1 and counts["bulge/wrap_bind"] == 1 and counts["skin"] == 2
    # adding a method rebuilds the graph; it shares the rig's cache, so the binds are not redone
    rig = tube(PLAIN)
    rig.evaluate(FRAME)
    rigraph.fit(rig, "bulge", target, FRAME, "bump")
    counts = rig.compute_counts()
    assert counts["bulge/bind"] == 0 and counts["bulge/wrap_bind"] == 0 and counts["tube"] == 0
    assert counts["bulge/pose_space_offset"] > 0
