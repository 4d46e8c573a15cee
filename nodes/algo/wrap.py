"""Wrap: bind points (a curve's control points) to a reference mesh, rebuild them on a deformed
mesh of the same topology.

Bind (once): every point ``q`` is projected exactly onto its closest triangle of the reference
mesh (``nodes/algo/closest.py``: face, barycentric coordinates of the foot ``c``) and the offset
``q - c`` is stored in that face's orthonormal frame (first edge, in-plane perpendicular, face
normal), so points above or inside the surface follow it too. With ``blend_radius > 0`` every face of the reference mesh
within that distance of the foot also binds the point (its own foot, frame and offset), and the
rebuilt point is the average of what every face rebuilds, weighted by a shifted Gaussian of the
face's distance from the foot (1 at the foot, 0 at the radius), as cvWrap blends its samples.

Apply (per frame): rebuild every foot and frame on the deformed mesh and add the offsets.
Applying on the reference mesh returns the points to rounding (1e-12 of the mesh's size), and a
rigid motion of the mesh moves them by that same rigid motion, since every frame moves with it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from rigraph.values import readonly
from nodes.algo.closest import FaceLocator, closest_points_on_triangles, coordinate_problem
from nodes.algo.falloff import shifted_gaussian


@dataclass(frozen=True, eq=False)
class WrapBinding:
    """How #P points are bound to a mesh (#B = #P with no blending, more with blending).

    - ``face_vertices``: #B by 3 vertex indices of each binding face (reference mesh).
    - ``barycentric``: #B by 3 barycentric coordinates of the point's foot on that face.
    - ``offsets``: #B by 3, the point minus its foot, in the face's frame (edge, in-plane
      perpendicular, normal).
    - ``weights``: #B blend weights, summing to 1 over each point's faces.
    - ``owner``: #B index of the point each row binds (rows sorted by owner).
    - ``point_count`` (#P), ``vertex_count`` (#V of the reference mesh), ``degree`` (of the
      bound curve, so a wrap node can rebuild the same kind of curve), ``blend_radius``.
    - ``distance``: #P distances from each point to the reference surface at bind time.
    """

    face_vertices: np.ndarray
    barycentric: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray
    owner: np.ndarray
    point_count: int
    vertex_count: int
    distance: np.ndarray
    degree: int = 3
    blend_radius: float = 0.0

    def __post_init__(self):
        for name, dtype in (("face_vertices", np.int64), ("barycentric", np.float64), ("offsets", np.float64),
                            ("weights", np.float64), ("owner", np.int64), ("distance", np.float64)):
            object.__setattr__(self, name, readonly(getattr(self, name), dtype))

    def __repr__(self):
        return (f"WrapBinding({self.point_count} points on a {self.vertex_count}-vertex mesh, "
                f"{len(self.owner)} face bindings, blend radius {self.blend_radius:g})")


def face_frames(corners):
    """Orthonormal frames of triangles: #F by 3 by 3 with columns (unit first edge, in-plane
    perpendicular, unit normal). ``corners`` is #F by 3 by 3 (face, corner, xyz). Degenerate
    faces get zero columns where a direction is undefined."""
    return np.stack(_face_axes(corners[:, 0], corners[:, 1], corners[:, 2]), axis=2)


def _face_axes(a, b, c):
    e1 = b - a
    normal = np.cross(e1, c - a)
    e1 = _normalized(e1)
    normal = _normalized(normal)
    return e1, np.cross(normal, e1), normal


def _normalized(v):
    norm = np.sqrt(np.einsum("nd,nd->n", v, v))
    return v / np.where(norm > 0, norm, 1.0)[:, None]


def bind_wrap(mesh_points, faces, curve_points, blend_radius: float = 0.0, degree: int = 3) -> WrapBinding:
    """Bind #P ``curve_points`` to the reference mesh (``mesh_points`` #V by 3, ``faces`` #F by 3),
    all in the same space (the bind pose).

    - ``blend_radius``: 0 binds each point to its closest face only; above 0, to every face within
      that distance of the closest surface point, blended with a shifted Gaussian of that
      distance (distances are straight-line: faces across a gap narrower than the radius blend
      in too, so keep it below the mesh's thin features).
    - ``degree``: the curve's degree, carried along for the wrap node.

    The closest face is exact (:class:`nodes.algo.closest.FaceLocator`; ties to the lowest face
    index); flat faces have no frame and are never bound. Errors name the input at fault
    (``reference:`` or ``curve:``).
    """
    mesh_points = np.asarray(mesh_points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    queries = np.asarray(curve_points, dtype=np.float64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError("reference: the mesh has no faces to wrap the curve onto")
    for plug, what, values in (("reference", "vertex", mesh_points), ("curve", "control point", queries)):
        problem = coordinate_problem(values, what)
        if problem:
            raise ValueError(f"{plug}: {problem}")
    if not blend_radius >= 0:
        raise ValueError(f"blend_radius must be >= 0, got {blend_radius}")
    locator = FaceLocator(mesh_points, faces)
    if locator.face_count == 0:
        raise ValueError(f"reference: no face of the mesh has area (all {len(faces)} are flat or have their "
                         f"corners at one point), so there is no face to bind the curve to; fix the mesh")
    best = locator.closest(queries)
    owners = np.arange(len(queries))
    if blend_radius > 0:
        # Faces within blend_radius of each foot (rho), each binding the point by its own foot.
        o2, f2, _, _, rho = locator.within(best.points, float(blend_radius))
        weight = shifted_gaussian(rho / blend_radius)
        keep = (weight > 0) & (f2 != best.faces[o2])
        o2, f2, weight = o2[keep], f2[keep], weight[keep]
        corners = mesh_points[faces[f2]]
        foot2, bary2 = closest_points_on_triangles(queries[o2], corners[:, 0], corners[:, 1], corners[:, 2])
        rows_owner = np.concatenate([owners, o2])
        rows_face = np.concatenate([best.faces, f2])
        rows_bary = np.concatenate([best.barycentric, bary2])
        rows_foot = np.concatenate([best.points, foot2])
        rows_weight = np.concatenate([np.ones(len(owners)), weight])
    else:
        rows_owner, rows_face, rows_bary, rows_foot = owners, best.faces, best.barycentric, best.points
        rows_weight = np.ones(len(owners))
    order = np.argsort(rows_owner, kind="stable")
    rows_owner, rows_face, rows_bary, rows_foot, rows_weight = (
        x[order] for x in (rows_owner, rows_face, rows_bary, rows_foot, rows_weight))
    rows_weight = rows_weight / np.bincount(rows_owner, rows_weight, minlength=len(queries))[rows_owner]
    face_vertices = faces[rows_face]
    frames = face_frames(mesh_points[face_vertices])
    offsets = np.einsum("bji,bj->bi", frames, queries[rows_owner] - rows_foot)
    return WrapBinding(
        face_vertices=face_vertices,
        barycentric=rows_bary,
        offsets=offsets,
        weights=rows_weight,
        owner=rows_owner,
        point_count=len(queries),
        vertex_count=len(mesh_points),
        distance=np.asarray(best.distance),
        degree=int(degree),
        blend_radius=float(blend_radius),
    )


def apply_wrap(binding: WrapBinding, deformed_points) -> np.ndarray:
    """The bound points rebuilt on ``deformed_points`` (#V by 3, same topology as the reference
    mesh): #P by 3, in the deformed mesh's space (a compiled kernel; :func:`apply_wrap_reference`
    is the same in numpy)."""
    deformed_points = _checked_points(binding, deformed_points)
    out = np.zeros((binding.point_count, 3))
    _apply_kernel(np.ascontiguousarray(deformed_points), binding.face_vertices, binding.barycentric,
                  binding.offsets, binding.weights, binding.owner, out)
    return out


def _checked_points(binding, deformed_points):
    deformed_points = np.asarray(deformed_points, dtype=np.float64)
    if deformed_points.shape != (binding.vertex_count, 3):
        raise ValueError(
            f"the wrap was bound to a mesh of {binding.vertex_count} vertices; the deformed mesh has "
            f"shape {deformed_points.shape} (wire a mesh with the reference mesh's topology)")
    return deformed_points


def apply_wrap_reference(binding: WrapBinding, deformed_points) -> np.ndarray:
    """Plain numpy version of :func:`apply_wrap` (for tests and as the readable statement)."""
    deformed_points = _checked_points(binding, deformed_points)
    a, b, c = (deformed_points[binding.face_vertices[:, k]] for k in range(3))
    bary, offsets = binding.barycentric, binding.offsets
    e1, e2, normal = _face_axes(a, b, c)
    rebuilt = (bary[:, 0:1] * a + bary[:, 1:2] * b + bary[:, 2:3] * c
               + offsets[:, 0:1] * e1 + offsets[:, 1:2] * e2 + offsets[:, 2:3] * normal)
    if len(binding.owner) == binding.point_count:  # one face per point: no blending
        return rebuilt
    result = np.empty((binding.point_count, 3))
    for d in range(3):
        result[:, d] = np.bincount(binding.owner, binding.weights * rebuilt[:, d], minlength=binding.point_count)
    return result


@numba.njit(cache=True)
def _apply_kernel(points, face_vertices, bary, offsets, weights, owner, out):
    single = face_vertices.shape[0] == out.shape[0]
    for r in range(face_vertices.shape[0]):
        i0, i1, i2 = face_vertices[r, 0], face_vertices[r, 1], face_vertices[r, 2]
        ax, ay, az = points[i0, 0], points[i0, 1], points[i0, 2]
        bx, by, bz = points[i1, 0], points[i1, 1], points[i1, 2]
        cx, cy, cz = points[i2, 0], points[i2, 1], points[i2, 2]
        u0, u1, u2 = bx - ax, by - ay, bz - az
        v0, v1, v2 = cx - ax, cy - ay, cz - az
        n0 = u1 * v2 - u2 * v1
        n1 = u2 * v0 - u0 * v2
        n2 = u0 * v1 - u1 * v0
        ln = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        le = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if ln > 0:
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        if le > 0:
            u0, u1, u2 = u0 / le, u1 / le, u2 / le
        # In-plane perpendicular: normal x edge.
        p0 = n1 * u2 - n2 * u1
        p1 = n2 * u0 - n0 * u2
        p2 = n0 * u1 - n1 * u0
        b0, b1, b2 = bary[r, 0], bary[r, 1], bary[r, 2]
        o0, o1, o2 = offsets[r, 0], offsets[r, 1], offsets[r, 2]
        x = b0 * ax + b1 * bx + b2 * cx + o0 * u0 + o1 * p0 + o2 * n0
        y = b0 * ay + b1 * by + b2 * cy + o0 * u1 + o1 * p1 + o2 * n1
        z = b0 * az + b1 * bz + b2 * cz + o0 * u2 + o1 * p2 + o2 * n2
        k = owner[r]
        if single:
            out[k, 0], out[k, 1], out[k, 2] = x, y, z
        else:
            w = weights[r]
            out[k, 0] += w * x
            out[k, 1] += w * y
            out[k, 2] += w * z
