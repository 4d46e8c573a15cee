"""Vertex normals for writers: the vectorized sums against a loop, seams that do not show, hard
edges that stay, and the real characters' own normals at their bind pose."""
import numpy as np
import pytest

from nodes.algo.normals import normal_groups, normals_function, vertex_normals, vertex_normals_reference
from nodes.algo.procedural import capsule, head_on_neck
from nodes.io.gltf import load_gltf, surface_mesh
from tests.helpers import MODELS, needs_models

RNG = np.random.default_rng(8)


def tube():
    part = capsule(0.1, 1.0, 2, 12, 10, 0.5, "y")
    return part.points, part.faces


def bust():
    part = head_on_neck(rings=24, segments=16)
    return part.points, part.faces


def test_vectorized_normals_equal_the_loop():
    points, faces = tube()
    points = points + 0.01 * RNG.normal(size=points.shape)
    groups = RNG.integers(0, len(points) // 2, size=len(points))        # any grouping
    assert np.abs(vertex_normals(points, faces, groups) - vertex_normals_reference(points, faces, groups)).max() < 1e-12


@pytest.mark.parametrize("make", [tube, bust])
def test_closed_procedural_meshes_get_unit_outward_normals(make):
    points, faces = make()
    normals = vertex_normals(points, faces, normal_groups(points, faces))
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    # outward: a step along the normal leaves the solid (its volume grows)
    def volume(p):
        a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
        return np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0
    assert volume(points + 1e-3 * normals) > volume(points)


def split_along_a_seam(points, faces, normals=None):
    """The mesh with the vertices of one ring of faces duplicated, as an exporter splits a UV
    seam: those faces use the copies."""
    seam_faces = np.flatnonzero(points[faces[:, 0], 0] > 0.05)[:40]
    used = np.unique(faces[seam_faces])
    copies = len(points) + np.arange(len(used))
    remap = np.arange(len(points))
    remap[used] = copies
    split_faces = faces.copy()
    split_faces[seam_faces] = remap[faces[seam_faces]]
    split_points = np.concatenate([points, points[used]])
    split_normals = None if normals is None else np.concatenate([normals, normals[used]])
    return split_points, split_faces, split_normals, used, copies


def test_a_seam_whose_copies_share_a_source_normal_does_not_show():
    points, faces = tube()
    smooth = vertex_normals(points, faces, normal_groups(points, faces))
    split_points, split_faces, split_normals, used, copies = split_along_a_seam(points, faces, smooth)
    normals = vertex_normals(split_points, split_faces, normal_groups(split_points, split_faces, split_normals))
    assert np.abs(normals[:len(points)] - smooth).max() < 1e-12
    assert np.abs(normals[copies] - smooth[used]).max() < 1e-12
    # without the source's word the split is a hard edge (glTF without normals reads as faceted)
    faceted = vertex_normals(split_points, split_faces, normal_groups(split_points, split_faces))
    assert np.abs(faceted[copies] - smooth[used]).max() > 0.05


def test_a_hard_edge_keeps_one_normal_per_side():
    # a cube as exporters write one: four vertices per face, each with its face's normal
    corners = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    points, faces, source = [], [], []
    for quad in quads:
        base = len(points)
        points.extend(corners[quad])
        a, b, c = corners[quad[0]], corners[quad[1]], corners[quad[2]]
        normal = np.cross(b - a, c - a)
        source.extend([normal / np.linalg.norm(normal)] * 4)
        faces.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]])
    points, faces, source = np.array(points), np.array(faces), np.array(source)
    normals = normals_function(points, faces, source)(points * 2.0 + 1.0)    # any frame: scaled, moved
    assert np.abs(normals - source).max() < 1e-12


def test_a_vertex_on_no_face_still_gets_a_unit_normal():
    normals = vertex_normals(np.eye(3).tolist() + [[5.0, 5.0, 5.0]], [[0, 1, 2]], np.arange(4))
    assert np.allclose(normals[3], [0.0, 1.0, 0.0]) and np.allclose(np.linalg.norm(normals, axis=1), 1.0)


@needs_models()
@pytest.mark.parametrize("model", ["CesiumMan/glTF-Binary/CesiumMan.glb", "RiggedFigure/glTF-Binary/RiggedFigure.glb"])
def test_at_the_bind_pose_the_computed_normals_are_close_to_the_sources(model):
    document = load_gltf(MODELS / model)
    mesh = surface_mesh(document, document.find_mesh(None))
    groups = normal_groups(mesh.points, mesh.faces, mesh.primvars["normals"])
    normals = vertex_normals(mesh.points, mesh.faces, groups)
    angle = np.degrees(np.arccos(np.clip(np.sum(normals * mesh.primvars["normals"], axis=1), -1.0, 1.0)))
    assert np.median(angle) < 1.0 and np.quantile(angle, 0.9) < 10.0   # measured: 0.2 and 4.9 on CesiumMan
    # the seams really were welded, and every group of copies has one normal
    assert len(np.unique(groups)) < mesh.vertex_count
    assert all(np.ptp(normals[groups == g], axis=0).max() == 0.0 for g in np.unique(groups)[:200])
