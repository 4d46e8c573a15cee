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


def read_lines(path, key):
    return [line.split()[1:] for line in path.read_text().splitlines() if line.split()[:1] == [key]]


def test_the_sequence_writer_adds_texture_coordinates_and_per_frame_normals(tmp_path):
    import nodes.kinematics  # noqa: F401  (registers the writer with normals)
    from nodes.algo.normals import mesh_normals
    from rigraph.formats import write_outputs
    from nodes.algo.procedural import capsule

    part = capsule(0.1, 1.0, 2, 8, 8, 0.5, "y")
    st = np.column_stack([np.linspace(0, 1, len(part.points)), np.linspace(1, 0, len(part.points))])
    bind = Mesh(part.points, part.faces, {"st": st}, "tube")
    bent = bind.with_points(part.points + 0.3 * part.points[:, 1:2] ** 2 * [1.0, 0.0, 0.0])
    write_outputs(tmp_path / "tube.####.obj", [1.0, 2.0], 24.0, {"mesh": [bind, bent]})
    second = tmp_path / "tube.0002.obj"
    assert np.allclose(np.array(read_lines(second, "vt"), float), st, atol=1e-8)
    normals = np.array(read_lines(second, "vn"), float)
    assert np.allclose(normals, mesh_normals(bind)(bent.points), atol=1e-6)
    corners = np.array([[c.split("/") for c in face] for face in read_lines(second, "f")], int)
    assert np.array_equal(corners[..., 0], corners[..., 1]) and np.array_equal(corners[..., 0], corners[..., 2])
    back = read_obj(second)
    assert np.allclose(back.points, bent.points, atol=1e-8) and np.array_equal(back.faces, bind.faces)


def test_write_obj_without_normals_or_uvs_writes_plain_faces(tmp_path):
    mesh = Mesh(np.eye(3), [[0, 1, 2]], name="tri")
    write_obj(tmp_path / "tri.obj", mesh)
    text = (tmp_path / "tri.obj").read_text()
    assert "vt" not in text and "vn" not in text and "f 1 2 3" in text
    write_obj(tmp_path / "uv.obj", mesh.with_primvars(st=np.zeros((3, 2))))
    assert "f 1/1 2/2 3/3" in (tmp_path / "uv.obj").read_text()
