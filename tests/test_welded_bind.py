"""The resculptor on meshes whose seams split vertices (as glTF exporters write them): the copies
of one point get identical bind data and move identically; geodesic falloff crosses seams; the
footprint is the truly nearest surface."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from nodes.algo.apply import apply_resculptor
from nodes.algo.bind import bind_resculptor
from nodes.algo.geodesic import GeodesicSolver
from nodes.algo.topology import weld_surface
from nodes.curves import curve_through_vertices
from nodes.values import Curve
from rigraph.values import Mesh, sample_curve
from tests.helpers import MODELS, needs_models
from tests.test_bind import line_curve
from tests.test_geodesic import grid, sphere


def split_seams(points, faces, seed=0):
    """The mesh with its vertices split as an exporter splits them along UV and normal seams:
    every face of a random third of the faces gets its own copies of its corners, and the
    vertices on a seam line (x near 0) get one copy per face around them."""
    rng = np.random.default_rng(seed)
    points, faces = np.asarray(points, float), np.asarray(faces, np.int64)
    own = rng.random(len(faces)) < 1 / 3
    seam = np.abs(points[:, 0]) < 0.08
    new_points, new_faces = list(points), faces.copy()
    for f in range(len(faces)):
        for k in range(3):
            v = faces[f, k]
            if own[f] or seam[v]:
                new_faces[f, k] = len(new_points)
                new_points.append(points[v])
    keep = np.unique(new_faces)  # drop vertices no face uses any more
    remap = np.full(len(new_points), -1)
    remap[keep] = np.arange(len(keep))
    order = rng.permutation(len(keep))  # copies scattered through the vertex list
    inverse = np.empty_like(order)
    inverse[order] = np.arange(len(order))
    return np.asarray(new_points)[keep][order], inverse[remap[new_faces]]


def load(model):
    from nodes.io.gltf import load_gltf

    document = load_gltf(MODELS / model)
    return document.mesh(document.find_mesh(""))


def largest_copy_gap(topology, moved):
    """The largest distance between two copies of one welded point, over the whole mesh."""
    spread = moved[topology.representatives][topology.weld]
    return float(np.linalg.norm(moved - spread, axis=1).max())


def sculpt(curve, offset):
    """The curve with its inner control points moved by ``offset``."""
    inner = np.r_[0.0, np.ones(len(curve.points) - 2), 0.0][:, None]
    return curve.with_points(curve.points + inner * np.asarray(offset, float))


def bind_data(binding):
    return {name: getattr(binding, name) for name in ("u", "s", "distance", "curvature", "weights", "volume_weights")}


def check_copies_move_together(points, faces, curve, offset, **params):
    topology = weld_surface(points, faces)
    assert topology.has_copies
    for metric in ("geodesic", "euclidean"):
        binding = bind_resculptor(points, faces, curve, distance_metric=metric, **params)
        assert binding.active_count > 20
        for name, values in bind_data(binding).items():
            copies = np.asarray(values)[topology.representatives][topology.weld]
            assert np.array_equal(np.asarray(values), copies, equal_nan=True), f"{metric}: {name} differs"
        for mode in ("parametric", "arclength"):
            moved = apply_resculptor(binding, points, curve, sculpt(curve, offset), mode, 1.0, 1.0, 1.0)
            shift = np.linalg.norm(moved - points, axis=1).max()
            assert shift > 0.5 * np.linalg.norm(offset)  # a visible offset
            assert largest_copy_gap(topology, moved) <= 1e-9 * np.linalg.norm(offset)


def test_copies_move_identically_on_a_generated_mesh_with_split_seams():
    points, faces = split_seams(*sphere(3000))
    curve = Curve([[0.3, 0.95, 0.0], [0.0, 0.9, 0.4], [-0.3, 0.8, 0.5], [-0.6, 0.6, 0.5]], 3)
    check_copies_move_together(points, faces, curve, [0.0, 0.1, 0.0], falloff_distance=0.6, falloff_curvature=1.5,
                               volume_distance=0.4)


def test_seams_do_not_change_the_bind():
    """Splitting the seams of a mesh leaves every vertex's bind data as it was on the whole mesh."""
    points, faces = sphere(3000)
    split, split_faces = split_seams(points, faces)
    curve = Curve([[0.3, 0.95, 0.0], [0.0, 0.9, 0.4], [-0.3, 0.8, 0.5], [-0.6, 0.6, 0.5]], 3)
    whole = bind_resculptor(points, faces, curve, 0.6, 1.5, volume_distance=0.4)
    pieces = bind_resculptor(split, split_faces, curve, 0.6, 1.5, volume_distance=0.4)
    # the vertex of the whole mesh at each split vertex's position
    _, index = cKDTree(points).query(split)
    reached = np.isfinite(whole.distance[index])
    assert np.allclose(pieces.distance[reached], whole.distance[index][reached], rtol=1e-6, atol=1e-9)
    assert np.allclose(pieces.weights, whole.weights[index], atol=1e-6)


@needs_models()
def test_fox_copies_move_identically_and_geodesic_reaches_over_its_seams():
    """Every Fox triangle is its own piece: unwelded, a geodesic falloff could not leave the
    triangles under the curve."""
    mesh = load("Fox/glTF-Binary/Fox.glb")
    curve = curve_through_vertices(mesh, [470, 468, 390, 464, 409], along_surface=True)  # along the back
    check_copies_move_together(mesh.points, mesh.faces, curve, [0.0, 8.0, 0.0], falloff_distance=25.0,
                               falloff_curvature=1.5, volume_distance=15.0)
    reached = {metric: int(np.count_nonzero(bind_resculptor(mesh.points, mesh.faces, curve, 25.0, 1.5, metric,
                                                            volume_distance=15.0).weights))
               for metric in ("geodesic", "euclidean")}
    assert reached["geodesic"] >= 0.5 * reached["euclidean"], reached


@needs_models()
def test_cesium_man_thigh_copies_move_identically():
    mesh = load("CesiumMan/glTF-Binary/CesiumMan.glb")
    curve = curve_through_vertices(mesh, [250, 2335, 201, 426], along_surface=True)  # the cesium_man rig's thigh
    check_copies_move_together(mesh.points, mesh.faces, curve, [0.0, 0.03, 0.0], falloff_distance=0.12,
                               falloff_curvature=3.0, volume_distance=0.06)


def test_the_footprint_is_the_curves_own_sheet_under_a_finer_one():
    """A curve lying on a coarse sheet, with a finer sheet 0.25 above it: the nearest vertices
    of the curve samples are all on the fine sheet, the nearest surface is the coarse one."""
    coarse, coarse_faces = grid(11, 11, 1.0)
    fine, fine_faces = grid(101, 101, 0.1)
    fine = fine + [0.0, 0.0, 0.25]
    points = np.r_[coarse, fine]
    faces = np.r_[coarse_faces, fine_faces + len(coarse)]
    curve = line_curve([2.0, 5.0, 0.0], [8.0, 5.0, 0.0])
    binding = bind_resculptor(points, faces, curve, falloff_distance=1.5, falloff_curvature=1.5, volume_distance=1.0)
    under = np.flatnonzero((np.abs(coarse[:, 1] - 5.0) < 1e-9) & (coarse[:, 0] >= 2.0) & (coarse[:, 0] <= 8.0))
    assert len(under) == 7 and np.all(binding.weights[under] > 0.999)  # w = 1 under the curve (to sampling)
    assert np.all(binding.weights[len(coarse):] == 0.0) and np.all(binding.volume_weights[len(coarse):] == 0.0)
    foot = GeodesicSolver(points, faces).footprint(sample_curve(curve, 200))
    assert np.all(foot.faces < len(coarse_faces)) and np.abs(foot.distance).max() < 1e-12


def test_welded_surface_path_crosses_seams():
    from nodes.algo.surface_path import surface_path

    points, faces = split_seams(*sphere(800))
    topology = weld_surface(points, faces)
    start = int(np.argmax(points[:, 0]))
    end = int(np.argmin(points[:, 0]))  # the other side, beyond the seam at x = 0
    path = surface_path(points, faces, [start, end])
    assert path[0] == start and path[-1] == end
    # consecutive path points share a face of the welded surface
    welded = {tuple(sorted(e)) for f in topology.faces.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[0], f[2]))}
    steps = topology.weld[path]
    assert all(tuple(sorted(pair)) in welded for pair in zip(steps[:-1], steps[1:]))
    curve = curve_through_vertices(Mesh(points, faces, name="seams"), [start, end], degree=1, along_surface=True)
    assert np.linalg.norm(curve.points, axis=1).min() > 0.9  # over the surface, not through the ball
