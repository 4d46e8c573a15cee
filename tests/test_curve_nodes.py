"""Curve nodes: curve (points or file), curve_on_mesh, curve_wrap_bind and curve_wrap."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nodes import curves as curve_nodes
from nodes.algo import curve as cv
from nodes.algo.surface_path import surface_path
from nodes.curves import CurveNode, CurveOnMesh, CurveWrap, CurveWrapBind
from nodes.values import Curve
from rigraph.values import Mesh, sample_curve
import tests.engine_nodes  # noqa: F401  (test_lift)
from tests.helpers import run_node
from tests.test_wrap import sheet, tube

POINTS = [[0, 0, 0], [1, 1, 0], [2, 0, 1], [3, 1, 1]]


def test_curve_from_points():
    out = run_node(CurveNode, points=POINTS)["out"]
    assert out.degree == 3 and np.array_equal(out.points, POINTS)
    line = run_node(CurveNode, points=POINTS[:2], degree=1)["out"]
    assert line.degree == 1 and len(line.points) == 2


@pytest.mark.parametrize("points, degree, message", [
    (POINTS[:3], 3, "at least 4 control points, got 3"),
    ([[1, 2, 3]] * 5, 3, "4 distinct points, got 1"),
    ([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0]], 3, "4 distinct points, got 2"),
    ([[1, 2, 3]], 1, "at least 2 control points"),
    ([], 3, "give the curve's control points"),
])
def test_bad_curves_are_refused_by_check(points, degree, message):
    problems = CurveNode.check({"points": points, "degree": degree, "path": ""})
    assert problems and problems[0][0] == "points" and message in problems[0][1]
    with pytest.raises(ValueError, match=message):
        run_node(CurveNode, points=points, degree=degree)


@pytest.mark.parametrize("bad, shown", [(float("nan"), "nan"), (float("inf"), "inf")])
def test_non_finite_points_are_refused_naming_the_value(bad, shown):
    points = [list(p) for p in POINTS]
    points[2][1] = bad
    with pytest.raises(ValueError, match=rf"\[2\]\[1\]: must be a finite number, not {shown}"):
        CurveNode.input("points").validate(points)
    assert CurveNode.check({"points": points, "degree": 3, "path": ""})[0][0] == "points"
    with pytest.raises(ValueError, match="points"):
        CurveNode.input("points").validate([[0, 0], [1, 1]])


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".txt"])
def test_curve_files(tmp_path, suffix):
    path = tmp_path / f"front{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps({"degree": 1, "points": POINTS}))
    elif suffix == ".yaml":
        path.write_text("degree: 1\npoints:\n" + "".join(f"  - {p}\n" for p in POINTS))
    else:
        path.write_text("# front curve\n" + "\n".join(" ".join(map(str, p)) for p in POINTS) + "\n\n")
    out = run_node(CurveNode, path=str(path))["out"]
    assert np.array_equal(out.points, POINTS)
    assert out.degree == (3 if suffix == ".txt" else 1)
    assert CurveNode.check({"points": [], "degree": 3, "path": str(path)}) == []
    assert CurveNode.check({"points": POINTS, "degree": 3, "path": str(path)})[0][0] == "path"


def test_bad_curve_files_name_the_file_and_line(tmp_path):
    text = tmp_path / "bad.txt"
    text.write_text("0 0 0\n1 1 1\n2 nan 2\n3 3 3\n")
    problems = CurveNode.check({"points": [], "degree": 3, "path": str(text)})
    assert problems[0][0] == "path" and "bad.txt:3" in problems[0][1]
    short = tmp_path / "short.json"
    short.write_text(json.dumps({"points": POINTS[:2]}))
    with pytest.raises(ValueError, match="short.json.*at least 4"):
        run_node(CurveNode, path=str(short))


def _mesh(kind="sheet"):
    points, faces = sheet(15) if kind == "sheet" else tube()
    return Mesh(points, faces, name=kind)


def test_curve_on_mesh_through_vertices():
    mesh = _mesh()
    picks = [0, 112, 224]
    out = run_node(CurveOnMesh, mesh=mesh, vertices=picks)["out"]
    assert out.degree == 3 and len(out.points) == 4
    # It passes through the picked vertices (interpolating cubic).
    u, distance = cv.closest_parameters(out, mesh.points[picks])
    assert distance.max() < 1e-8
    polyline = run_node(CurveOnMesh, mesh=mesh, vertices=picks, degree=1)["out"]
    assert np.array_equal(polyline.points, mesh.points[picks])


def test_curve_on_mesh_along_the_surface():
    mesh = _mesh("tube")
    picks = [0, 5 * 24 + 12, 19 * 24 + 3]
    path = surface_path(mesh.points, mesh.faces, picks)
    polyline = run_node(CurveOnMesh, mesh=mesh, vertices=picks, degree=1, surface_path=True)["out"]
    assert np.array_equal(polyline.points, mesh.points[path])
    cubic = run_node(CurveOnMesh, mesh=mesh, vertices=picks, surface_path=True)["out"]
    assert len(cubic.points) == 7
    # The fitted cubic stays near the tube's wall (radius 0.5) and near the path.
    samples = sample_curve(cubic, 200)
    assert np.abs(np.linalg.norm(samples[:, :2], axis=1) - 0.5).max() < 0.08
    _, distance = cv.closest_parameters(Curve(mesh.points[path], 1), samples)
    assert distance.max() < 0.1
    assert np.allclose(samples[[0, -1]], mesh.points[[picks[0], picks[-1]]])


def test_curve_on_mesh_bad_vertices():
    mesh = _mesh()
    assert CurveOnMesh.check({"vertices": [3, 3], "control_points": 0, "degree": 3})[0][0] == "vertices"
    with pytest.raises(ValueError, match="out of range for mesh 'sheet' \\(225 vertices"):
        run_node(CurveOnMesh, mesh=mesh, vertices=[0, 225])
    assert CurveOnMesh.check({"vertices": [0, 4], "control_points": 2, "degree": 3})[0][0] == "control_points"


def _wrap_setup():
    mesh = _mesh("tube")
    curve = Curve(np.stack([0.7 * np.cos(np.linspace(0, 3, 8)), 0.7 * np.sin(np.linspace(0, 3, 8)),
                            np.linspace(0.3, 2.7, 8)], axis=1), 3)
    rotation = Rotation.from_euler("zyx", [0.3, 0.9, -0.4]).as_matrix()
    moved = mesh.with_points(mesh.points @ rotation.T + [1, 2, 3])
    return mesh, curve, moved, rotation


@pytest.mark.parametrize("blend_radius", [0.0, 0.2])
def test_curve_wrap_split_and_convenience_agree(blend_radius):
    mesh, curve, moved, rotation = _wrap_setup()
    binding = run_node(CurveWrapBind, curve=curve, reference=mesh, blend_radius=blend_radius)["binding"]
    split = run_node(CurveWrap, binding=binding, mesh=moved)["out"]
    direct = run_node(CurveWrap, curve=curve, reference=mesh, mesh=moved, blend_radius=blend_radius)["out"]
    assert split.degree == 3 and np.array_equal(split.points, direct.points)
    assert np.allclose(split.points, curve.points @ rotation.T + [1, 2, 3], atol=1e-12)
    at_rest = run_node(CurveWrap, binding=binding, mesh=mesh)["out"]
    assert np.abs(at_rest.points - curve.points).max() < 1e-12


def test_curve_wrap_binds_once_per_reference(monkeypatch):
    from rigraph import Animated, Graph

    mesh, curve, moved, _ = _wrap_setup()
    calls = []
    original = curve_nodes.bind_wrap
    monkeypatch.setattr(curve_nodes, "bind_wrap", lambda *a, **k: calls.append(1) or original(*a, **k))
    graph = Graph()
    graph.add_node("lift", "test_lift", {"amount": Animated([[0, 0.0], [10, 1.0]])})  # a moving mesh
    graph.set("lift.mesh", moved)
    graph.add_node("wrap", "curve_wrap")
    graph.set("wrap.curve", curve)
    graph.set("wrap.reference", mesh)
    graph.connect("lift.out", "wrap.mesh")
    for frame in range(3):
        graph.pull("wrap.out", frame)
    assert graph.compute_counts()["wrap"] == 3 and len(calls) == 1
    # A different reference curve (another content) binds again.
    graph.set("wrap.curve", curve.with_points(curve.points + 0.01))
    graph.pull("wrap.out")
    assert len(calls) == 2


def test_curve_wrap_errors():
    mesh, curve, _, _ = _wrap_setup()
    with pytest.raises(ValueError, match="connect `binding`"):
        run_node(CurveWrap, mesh=mesh)
    other = _mesh("sheet")
    with pytest.raises(ValueError, match="vertices but the curve was bound"):
        run_node(CurveWrap, curve=curve, reference=mesh, mesh=other)
