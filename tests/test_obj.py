"""OBJ reading: round trip through rigraph's writer, polygon and index forms, and errors."""
import numpy as np
import pytest

from rigraph.formats import write_obj
from rigraph.values import Mesh
from nodes.io.obj import ObjError, read_obj
from nodes.kinematics import MeshFile
from tests.helpers import run_node


def test_round_trip_through_the_writer(tmp_path):
    rng = np.random.default_rng(2)
    mesh = Mesh(rng.normal(size=(50, 3)), rng.integers(0, 50, size=(80, 3)), name="blob")
    write_obj(tmp_path / "blob.obj", mesh)
    back = run_node(MeshFile, path=str(tmp_path / "blob.obj"))["mesh"]
    assert np.allclose(back.points, mesh.points, rtol=1e-8, atol=1e-12)
    assert np.array_equal(back.faces, mesh.faces)


def test_polygons_corner_forms_and_negative_indices(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text(
        "# a quad and a pentagon\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvn 0 0 1\n"
        "f 1/1/1 2/1/1 3//1 4\n"          # quad, mixed corner forms
        "v 2 0 0\nv 3 0 0\nv 3 1 0\nv 2.5 2 0\nv 2 1 0\n"
        "f -5 -4 -3 -2 -1\n"               # pentagon with relative indices
    )
    mesh = read_obj(path)
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]]
    # fan triangulation keeps the area of convex polygons
    a, b, c = (mesh.points[mesh.faces[:, k]] for k in range(3))
    assert np.isclose(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum(), 1.0 + 1.5)


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", r"bad\.obj:4: face index 4 out of range"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", r"bad\.obj:4: face index -4 out of range"),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", r"bad\.obj:2: non-finite vertex"),
    ("v 0 0 0\nv 1 0 inf\n", r"bad\.obj:2: non-finite vertex"),
    ("v 0 0\n", r"bad\.obj:1: a vertex needs 3"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", r"bad\.obj:3: a face needs at least 3"),
    ("v 0 0 0\nf a b c\n", r"bad\.obj:2: bad face corner"),
])
def test_bad_files_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(ObjError, match=message):
        run_node(MeshFile, path=str(path))


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="nowhere.obj"):
        read_obj(tmp_path / "nowhere.obj")
