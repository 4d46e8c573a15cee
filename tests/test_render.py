"""Pictures: shaded panels with a shared camera, as PNG and GIF, written atomically."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread
from PIL import Image

import rigraph
from nodes.algo import procedural
from rigraph.render import (Camera, Panel, displacement, render_animation, render_panels, shade_mesh, silhouette,
                            vertex_normals)
from rigraph.values import Mesh
from rigraph.viewer import _quarter_turns, describe_turn, upright_turn
from tests.helpers import ROOT, needs_models


@pytest.fixture(scope="module")
def capsule():
    part = procedural.capsule(radius=0.15, length=0.8, rings=24, segments=16)
    return Mesh(part.points, part.faces, name="capsule")


def moved_top(mesh, amount=0.3):
    """The capsule with its top half pushed sideways (+X): the bottom half stays."""
    points = mesh.points.copy()
    top = points[:, 1] > 0.5
    points[top, 0] += amount
    return mesh.with_points(points)


def panel_pixels(image, count):
    width = image.shape[1] // count
    return [image[:, k * width:(k + 1) * width] for k in range(count)]


def test_png_has_the_requested_size_and_shows_the_mesh(tmp_path, capsule):
    path = tmp_path / "one.png"
    render_panels([Panel("a", capsule)], path, size=(240, 300))
    image = imread(path)
    assert image.shape[:2] == (300, 240)
    rgb = image[..., :3]
    background = np.all(rgb > 0.99, axis=-1)
    assert 0.05 < 1 - background.mean() < 0.8  # something is drawn, not everything
    assert np.ptp(rgb[~background].mean(axis=-1)) > 0.3  # it is shaded, not flat


def test_panels_share_one_camera_and_differ_only_where_the_meshes_do(tmp_path, capsule):
    same, moved = tmp_path / "same.png", tmp_path / "moved.png"
    render_panels([Panel("mesh", capsule), Panel("mesh", capsule)], same, size=(400, 300))
    left, right = panel_pixels(imread(same), 2)
    assert np.array_equal(left, right)  # same mesh, same title: the same picture
    render_panels([Panel("mesh", capsule), Panel("mesh", moved_top(capsule))], moved, size=(400, 300))
    left, right = panel_pixels(imread(moved), 2)
    rows = np.flatnonzero(np.any(np.abs(left - right) > 0.05, axis=(1, 2)))
    assert len(rows) > 10
    # the picture's y grows downward: only the top of the capsule moved, so only the upper rows
    # differ (the lowest differing row lies above the bottom of the tube)
    drawn = np.flatnonzero(np.any(left[..., :3] < 0.99, axis=(1, 2)))
    assert rows.max() < drawn.max() - 0.25 * (drawn.max() - drawn.min())


def test_colours_and_curves_change_the_picture(tmp_path, capsule):
    path = tmp_path / "c.png"
    values = capsule.points[:, 1] / capsule.points[:, 1].max()
    curve = np.stack([np.full(20, 0.2), np.linspace(0, 0.8, 20), np.full(20, 0.2)], -1)
    render_panels([Panel("m", capsule), Panel("m", capsule, colors=values), Panel("m", capsule, curves=[curve])],
                  path, size=(600, 300))
    plain, coloured, curved = panel_pixels(imread(path), 3)
    assert np.abs(plain - coloured).max() > 0.2
    assert np.abs(plain - curved).max() > 0.2
    # the weights' colormap is warm: red rises over blue where the values are high
    red_minus_blue = (coloured[..., 0] - coloured[..., 2]) - (plain[..., 0] - plain[..., 2])
    assert red_minus_blue.max() > 0.2


def test_gif_has_one_frame_per_frame_and_the_requested_size(tmp_path, capsule):
    frames = [[Panel("rest", capsule), Panel(f"moved {k}", moved_top(capsule, 0.05 * k))] for k in range(5)]
    path = tmp_path / "a.gif"
    render_animation(frames, path, fps=10, size=(320, 200), captions=[f"frame {k}" for k in range(5)], title="t")
    with Image.open(path) as image:
        assert image.n_frames == 5
        assert image.size == (320, 200)
        first = np.asarray(image.convert("RGB"), dtype=float)
        image.seek(4)
        last = np.asarray(image.convert("RGB"), dtype=float)
    left_first, right_first = first[:, :160], first[:, 160:]
    left_last, right_last = last[:, :160], last[:, 160:]
    assert np.abs(right_first - right_last).max() > 50  # the moving panel moves
    still = np.abs(left_first - left_last)[30:-30]  # the resting panel (away from the caption) holds still
    assert still.max() < 50


def test_errors_leave_nothing_behind(tmp_path, capsule):
    target = tmp_path / "keep.png"
    target.write_bytes(b"old")
    with pytest.raises(ValueError, match="one per vertex"):
        render_panels([Panel("bad", capsule, colors=np.zeros(3))], target)
    assert target.read_bytes() == b"old"
    with pytest.raises(ValueError, match="panels"):
        render_animation([[Panel("a", capsule)], [Panel("a", capsule), Panel("b", capsule)]], tmp_path / "x.gif")
    with pytest.raises(ValueError, match="nothing to draw"):
        render_panels([], tmp_path / "y.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]


def test_camera_basis_is_right_handed_and_azimuth_zero_looks_from_the_front():
    for elevation, azimuth in [(0, 0), (10, 25), (-30, 200), (90, 10)]:
        basis = Camera(elevation, azimuth).basis()
        assert np.allclose(basis @ basis.T, np.eye(3))
        assert np.linalg.det(basis) == pytest.approx(1.0)
    assert np.allclose(Camera(0, 0).basis(), np.eye(3))
    assert np.allclose(Camera(0, 90).basis()[2], [1, 0, 0])


def test_shading_culls_back_faces_and_sorts_back_to_front(capsule):
    verts, rgba = shade_mesh(capsule, Camera(0, 0))
    assert 0.4 * len(capsule.faces) < len(verts) < 0.6 * len(capsule.faces)
    assert np.all(rgba[:, 3] == 1) and rgba[:, :3].min() >= 0 and rgba[:, :3].max() <= 1
    normals = vertex_normals(capsule.points, capsule.faces)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)
    side = np.abs(capsule.points[:, 1] - 0.4) < 0.3
    radial = capsule.points[side] * [1, 0, 1]
    assert np.all(np.einsum("ij,ij->i", normals[side], radial) > 0)  # outward


def test_displacement_measures_moved_points(capsule):
    moved = moved_top(capsule, 0.3)
    distance = displacement(moved, capsule)
    assert np.allclose(distance[capsule.points[:, 1] > 0.5], 0.3)
    assert np.all(distance[capsule.points[:, 1] <= 0.5] == 0)
    with pytest.raises(ValueError, match="differ in shape"):
        displacement(Mesh(capsule.points[:3], capsule.faces[:1]), capsule)


# ---------------------------------------------------------------- framing, ghosts, rig pictures

def drawn_box(pixels):
    """(first row, last row, first column, last column) of the non-white pixels."""
    ink = np.any(pixels[..., :3] < 0.97, axis=-1)
    rows, columns = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    return rows[0], rows[-1], columns[0], columns[-1]


def scaled(mesh, factor):
    return mesh.with_points(mesh.points * factor)


def test_each_framing_group_is_framed_to_its_own_mesh(tmp_path, capsule):
    shared, apart = tmp_path / "shared.png", tmp_path / "apart.png"
    small, big = Panel("", scaled(capsule, 0.3)), Panel("", capsule)
    render_panels([small, big], shared, size=(400, 300))
    render_panels([Panel("", small.mesh, framing="small"), Panel("", capsule, framing="big")], apart, size=(400, 300))
    heights = {}
    for name, path in (("shared", shared), ("apart", apart)):
        for k, pixels in enumerate(panel_pixels(imread(path), 2)):
            top, bottom, left, right = drawn_box(pixels)
            assert top > 2 and left > 2 and bottom < pixels.shape[0] - 3 and right < pixels.shape[1] - 3  # inside
            heights[name, k] = bottom - top
    assert heights["shared", 0] == pytest.approx(0.3 * heights["shared", 1], rel=0.1)  # one scale
    assert heights["apart", 0] == pytest.approx(heights["apart", 1], rel=0.03)  # each fills its panel
    assert heights["apart", 1] > 0.8 * 300 * 0.88 * (1 - 2 * 0.06) - 3  # the tall capsule fills the height


def test_silhouette_covers_the_projected_area():
    sphere = procedural.capsule(radius=0.5, length=1e-3, rings=64, segments=64)
    mesh = Mesh(sphere.points, sphere.faces)
    limits = ((-1.0, 1.0), (-1.0, 1.0))
    coverage = silhouette(mesh, Camera(0, 0), limits, (200, 200))
    pixel_area = (2.0 / 200) ** 2
    assert coverage.sum() * pixel_area == pytest.approx(np.pi * 0.5 ** 2, rel=0.01)
    assert coverage.min() >= 0 and coverage.max() <= 1
    assert coverage[0, 0] == 0 and coverage[100, 100] > 0.95


def test_a_ghost_shows_where_the_kinematic_mesh_was(tmp_path, capsule):
    moved = moved_top(capsule, 0.3)
    plain, ghosted = tmp_path / "plain.png", tmp_path / "ghost.png"
    render_panels([Panel("", moved, framing="a")], plain, size=(300, 300))
    render_panels([Panel("", moved, ghost=capsule, framing="a")], ghosted, size=(300, 300))
    before, after = imread(plain)[..., :3], imread(ghosted)[..., :3]
    changed = np.any(np.abs(before - after) > 0.05, axis=-1)
    blue = (after[..., 2] - after[..., 0]) > 0.1
    # the ghost's top half sticks out where the moved mesh no longer is: a bluish silhouette there
    white_before = np.all(before > 0.97, axis=-1)
    assert np.count_nonzero(blue & white_before) > 500
    # and nothing changes far from both meshes (the framing holds both: the limits include the ghost)
    assert not changed[:, :3].any() and not changed[:3].any()


def test_rig_pictures_flags(tmp_path):
    from rigraph.cli import main

    rig = str(ROOT / "rigs" / "arm.yaml")
    paths = {name: tmp_path / f"{name}.png" for name in ("default", "bare", "ghost")}
    assert main(["render", rig, "--frame", "18", "--size", "600x300", "--out", str(paths["default"])]) == 0
    assert main(["render", rig, "--frame", "18", "--size", "600x300", "--no-curves", "--out", str(paths["bare"])]) == 0
    assert main(["render", rig, "--frame", "18", "--size", "600x300", "--ghost", "--out", str(paths["ghost"])]) == 0
    images = {name: imread(path)[..., :3] for name, path in paths.items()}
    assert all(image.shape == (300, 600, 3) for image in images.values())
    curve_blue = np.array([0x15, 0x65, 0xC0]) / 255.0
    near_blue = {name: np.count_nonzero(np.all(np.abs(image - curve_blue) < 0.08, axis=-1))
                 for name, image in images.items()}
    assert near_blue["default"] > 50 and near_blue["bare"] == 0
    default, ghost = panel_pixels(images["default"], 3), panel_pixels(images["ghost"], 3)
    body = slice(40, 300)  # below the titles ("resculpted" gains "over the kinematic ghost")
    assert np.array_equal(default[0], ghost[0]) and np.array_equal(default[1], ghost[1])
    assert np.abs(default[2][body] - ghost[2][body]).max() > 0.2


@pytest.mark.parametrize("size", ["10x10", "abc", "300"])
def test_bad_sizes_are_refused(tmp_path, capsys, size):
    from rigraph.cli import main

    out = tmp_path / "x.png"
    assert main(["render", str(ROOT / "rigs" / "arm.yaml"), "--size", size, "--out", str(out)]) == 2
    assert "--size" in capsys.readouterr().err and not out.exists()


def turn_about_x(degrees):
    angle = np.radians(degrees)
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_upright_turn_undoes_an_authoring_turn_but_never_a_pose(capsule):
    points = capsule.points
    bent = points.copy()
    top = points[:, 1] > 0.4
    bend = turn_about_x(40)  # a pose: the top half bends by 40 degrees
    bent[top] = (points[top] - [0, 0.4, 0]) @ bend.T + [0, 0.4, 0]
    assert np.array_equal(upright_turn(points, bent), np.eye(3))
    z_up = points @ turn_about_x(90).T  # the same tube authored Z-up, posed into the Y-up world
    turn = upright_turn(z_up, bent)
    assert np.allclose(turn, turn_about_x(-90)) and describe_turn(turn) == "+Z"
    for k, rotation in enumerate(_quarter_turns()):
        assert np.allclose(upright_turn(points @ rotation.T, points), rotation.T), k
    assert np.array_equal(upright_turn(points[:10], points[:12]), np.eye(3))


Z_UP_RIG = """
rigraph: 1
name: z_up
frames: [1, 2]
nodes:
  tube: {type: capsule_character, params: {axis: z, radius: 0.1, length: 1.0, joints: 2, rings: 16, segments: 12}}
  anim:
    type: pose
    inputs: {skeleton: tube.skeleton}
    params: {rotations: {joint_0: [-90, 0, 0]}, keyframes: {joint_1: {rotate: [[1, [0, 0, 0]], [2, [30, 0, 0]]]}}}
stacks:
  body:
    mesh: tube.mesh
    deformers:
      - skin: {type: skin, inputs: {binding: tube.binding, pose: anim.pose}}
"""


def assert_reference_stands(rig, path, frame):
    """The reference panel of ``rig`` stands (taller than wide, its top where the posed mesh's
    top is) and lies within its panel, framed to it."""
    from rigraph.viewer import panels_at

    panels = panels_at(rig, frame, curves=False)
    info = next(iter(rig.stacks.values()))
    posed = rig.pull(info["kinematic"], rig.frame_range[0]).points
    turned = panels[0].mesh.points
    highest = posed[:, 1] >= np.quantile(posed[:, 1], 0.97)
    assert np.all(turned[highest, 1] >= np.quantile(turned[:, 1], 0.75))  # head up, not upside down
    for panel in panels:
        panel.title = ""
    render_panels(panels, path, size=(300 * len(panels), 400), **{k: float(v) for k, v in (rig.view or {}).items()})
    reference = panel_pixels(imread(path), len(panels))[0]
    top, bottom, left, right = drawn_box(reference)
    height, width = reference.shape[:2]
    assert top > 2 and left > 2 and bottom < height - 3 and right < width - 3  # within its panel
    assert bottom - top > 1.5 * (right - left)  # standing: taller than wide
    assert bottom - top > 0.6 * height  # framed to its own mesh


def test_the_reference_of_a_z_up_bind_stands(tmp_path):
    rig = rigraph.loads(Z_UP_RIG)
    source = rig.pull("tube.mesh").points
    assert np.ptp(source[:, 2]) > 5 * np.ptp(source[:, 1])  # the bind mesh lies along Z
    assert_reference_stands(rig, tmp_path / "z_up.png", 2)


@needs_models()
@pytest.mark.models
def test_the_reference_of_a_z_up_bind_gltf_stands(tmp_path):
    rig = rigraph.load(ROOT / "rigs" / "cesium_man.yaml")
    source = rig.pull("body.mesh").points
    assert np.argmax(np.ptp(source, axis=0)) == 2  # CesiumMan's bind mesh is Z-up in its file (tallest along Z)
    assert_reference_stands(rig, tmp_path / "cesium_man.png", 20)
