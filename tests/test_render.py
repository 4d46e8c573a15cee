"""Pictures: shaded panels with a shared camera, as PNG and GIF, written atomically."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread
from PIL import Image

from nodes.algo import procedural
from rigraph.render import Camera, Panel, displacement, render_animation, render_panels, shade_mesh, vertex_normals
from rigraph.values import Mesh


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
