"""Measures of a deformed closed mesh against its rest shape, for comparing deformers.

What the comparison of the resculptor's peers reports (``rigs/compare.yaml``, the README), each
on a closed, consistently wound triangle mesh (#V by 3 ``points``, #F by 3 ``faces``):

- :func:`mesh_volume`, :func:`slab_volume`: signed enclosed volume, and the volume of the part of
  a closed mesh between two planes (exact: the clipped surface, divergence theorem). Where a
  mesh passes through itself the signed volume counts the overlap twice.
- :func:`solid_volume`: the volume of the solid a mesh encloses, overlaps counted once (rays on a
  grid, each measuring where the winding number is positive).
- :func:`crease_depth`: how far the inside of a bend sinks toward its joint.
- :func:`penetration_depth`: how deep the mesh passes into itself.

These are measurement code for tests, benchmarks and pictures, not per-frame code.
"""
from __future__ import annotations

import numba
import numpy as np

from .closest import closest_points_on_triangles


def mesh_volume(points, faces) -> float:
    """Signed volume enclosed by a closed mesh (positive when wound counter-clockwise seen from
    outside)."""
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return float(np.einsum("ij,ij->i", p[f[:, 0]], np.cross(p[f[:, 1]], p[f[:, 2]])).sum() / 6.0)


def _volume_below(points, faces, axis, level) -> float:
    """Volume of the part of the closed mesh where ``points @ axis <= level``.

    By the divergence theorem with the field ``(x . axis - level) axis``, which vanishes on the
    cutting plane: the integral of ``(x . axis - level) (n . axis)`` over the surface below the
    plane. The integrand is linear, so each clipped triangle contributes its projected area times
    the value at its centroid.
    """
    p = np.asarray(points, dtype=np.float64)
    height = p @ axis - level
    tri = p[faces]                                  # #F by 3 by 3
    h = height[faces]                               # #F by 3
    pieces = []
    inside = h <= 0.0
    count = inside.sum(axis=1)
    pieces.append(tri[count == 3])
    for k in (1, 2):                                # triangles the plane cuts
        rows = np.flatnonzero(count == k)
        if not len(rows):
            continue
        # rotate each triangle's corners so that the lone corner (inside for k = 1, outside for
        # k = 2) comes first, keeping the winding
        lone = np.argmax(inside[rows] if k == 1 else ~inside[rows], axis=1)
        order = (lone[:, None] + np.arange(3)) % 3
        t = np.take_along_axis(tri[rows], order[..., None], axis=1)
        s = np.take_along_axis(h[rows], order, axis=1)
        cut1 = t[:, 0] + (s[:, 0] / (s[:, 0] - s[:, 1]))[:, None] * (t[:, 1] - t[:, 0])
        cut2 = t[:, 0] + (s[:, 0] / (s[:, 0] - s[:, 2]))[:, None] * (t[:, 2] - t[:, 0])
        if k == 1:
            pieces.append(np.stack([t[:, 0], cut1, cut2], axis=1))
        else:
            pieces.append(np.stack([cut1, t[:, 1], t[:, 2]], axis=1))
            pieces.append(np.stack([cut1, t[:, 2], cut2], axis=1))
    tri = np.concatenate(pieces) if pieces else np.zeros((0, 3, 3))
    area_normal = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroid_height = tri.mean(axis=1) @ axis - level
    return float(np.sum(centroid_height * (area_normal @ axis)))


def slab_volume(points, faces, axis, low: float, high: float) -> float:
    """Volume of the part of a closed mesh with ``low <= points @ axis <= high`` (``axis`` a
    3-vector, normalized here)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    faces = np.asarray(faces, dtype=np.int64)
    return _volume_below(points, faces, axis, high) - _volume_below(points, faces, axis, low)


def crease_depth(points, rest_points, joint, rest_joint, inner, near: float) -> float:
    """How far the inside of a bend sinks toward its joint, as a fraction of its rest distance.

    The inner vertices are those within ``near`` of the joint at rest on the side of the unit
    ``inner`` direction (``(p0 - joint0) . inner > 0``). Returns ``1 - d / d0``: ``d`` the smallest
    distance from the posed ``joint`` (3) to a posed inner vertex, ``d0`` the same at rest. 0 at
    rest, 1 when the surface reaches the joint.
    """
    rest_points = np.asarray(rest_points, dtype=np.float64)
    offset = rest_points - np.asarray(rest_joint, dtype=np.float64)
    chosen = (np.linalg.norm(offset, axis=1) <= near) & (offset @ np.asarray(inner, dtype=np.float64) > 0.0)
    if not chosen.any():
        raise ValueError("crease_depth: no vertex within `near` of the joint on the inner side")
    rest = np.linalg.norm(offset[chosen], axis=1).min()
    posed = np.linalg.norm(np.asarray(points, dtype=np.float64)[chosen] - joint, axis=1).min()
    return float(1.0 - posed / rest)


@numba.njit(cache=True)
def _winding_kernel(points, faces, queries, out):
    for q in range(queries.shape[0]):
        total = 0.0
        for f in range(faces.shape[0]):
            ax = points[faces[f, 0], 0] - queries[q, 0]
            ay = points[faces[f, 0], 1] - queries[q, 1]
            az = points[faces[f, 0], 2] - queries[q, 2]
            bx = points[faces[f, 1], 0] - queries[q, 0]
            by = points[faces[f, 1], 1] - queries[q, 1]
            bz = points[faces[f, 1], 2] - queries[q, 2]
            cx = points[faces[f, 2], 0] - queries[q, 0]
            cy = points[faces[f, 2], 1] - queries[q, 1]
            cz = points[faces[f, 2], 2] - queries[q, 2]
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
            denominator = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la
                           + (cx * ax + cy * ay + cz * az) * lb)
            total += 2.0 * np.arctan2(det, denominator)
        out[q] = total / (4.0 * np.pi)


def winding_numbers(points, faces, queries) -> np.ndarray:
    """Generalized winding numbers of a closed mesh at #Q ``queries`` (Van Oosterom and Strackee's
    solid angles): about 1 inside, 0 outside. Compiled; :func:`winding_numbers_reference` is its
    plain version."""
    queries = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(queries))
    _winding_kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64),
                    queries, out)
    return out


def winding_numbers_reference(points, faces, queries, chunk: int = 128) -> np.ndarray:
    """Plain numpy version of :func:`winding_numbers`."""
    p = np.asarray(points, dtype=np.float64)
    tri = p[np.asarray(faces, dtype=np.int64)]
    queries = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
    result = np.zeros(len(queries))
    for first in range(0, len(queries), chunk):
        q = queries[first:first + chunk]
        a, b, c = (tri[None, :, k] - q[:, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        det = np.einsum("qfd,qfd->qf", a, np.cross(b, c))
        denominator = (la * lb * lc + np.einsum("qfd,qfd->qf", a, b) * lc + np.einsum("qfd,qfd->qf", b, c) * la
                       + np.einsum("qfd,qfd->qf", c, a) * lb)
        result[first:first + chunk] = 2.0 * np.arctan2(det, denominator).sum(axis=1) / (4.0 * np.pi)
    return result


def penetration_depth(points, faces, rest_points, exclusion: float, step: float | None = None) -> tuple[float, int]:
    """The largest depth at which a vertex lies inside the mesh's own solid, and how many do.

    A vertex is inside when the winding number just off the surface (``step`` along its normal;
    default 1e-4 of the bounding-box diagonal) is above 1/2. Its depth is its distance to the
    nearest face whose corners were all farther than ``exclusion`` from it at rest (the surface it
    passed through, not its own neighbourhood). Returns ``(depth, count)``; ``(0, 0)`` for a mesh
    that does not pass through itself.
    """
    p = np.asarray(points, dtype=np.float64)
    rest = np.asarray(rest_points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    diagonal = float(np.linalg.norm(np.ptp(p, axis=0)))
    step = 1e-4 * diagonal if step is None else step
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    normals = np.zeros_like(p)
    cross = np.cross(b - a, c - a)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], cross)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(length > 0, length, 1.0)
    inside = np.flatnonzero(winding_numbers(p, faces, p + step * normals) > 0.5)
    deepest = 0.0
    for v in inside:  # a few hundred vertices at most, each against the whole mesh
        far = np.all(np.linalg.norm(rest[faces] - rest[v], axis=2) > exclusion, axis=1)
        if not far.any():
            continue
        closest, _ = closest_points_on_triangles(np.repeat(p[v][None], int(far.sum()), axis=0), a[far], b[far], c[far])
        deepest = max(deepest, float(np.linalg.norm(closest - p[v], axis=1).min()))
    return deepest, len(inside)


def _grid(points, cell):
    """Ray positions (cell centres over the xy bounds, nudged by an irrational fraction of a cell
    so that no ray runs through a vertex or along an edge) and their counts in x and y."""
    low = points[:, :2].min(axis=0)
    high = points[:, :2].max(axis=0)
    counts = np.maximum(np.ceil((high - low) / cell).astype(np.int64), 1)
    return low + (0.5 + 1e-7 * np.sqrt(2.0)) * cell, counts


def _ray_hit(x, y, ax, ay, bx, by, cx, cy, area):
    """Barycentric weights of (x, y) in the triangle's xy projection (``area`` its doubled signed
    area), or None outside."""
    wa = ((bx - x) * (cy - y) - (by - y) * (cx - x)) / area
    wb = ((cx - x) * (ay - y) - (cy - y) * (ax - x)) / area
    return wa, wb, 1.0 - wa - wb


_ray_hit_compiled = numba.njit(cache=True)(_ray_hit)


@numba.njit(cache=True)
def _crossings_kernel(points, faces, start, cell, nx, ny, count_only, indptr, cursor, heights, signs):
    """Each ray ``start + (i, j) cell`` runs along +z; with ``count_only`` count its triangle
    crossings into ``indptr[ray + 1]``, else write their heights and signs (+1 entering the solid,
    -1 leaving it) at ``cursor[ray]``."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = points[a, 0], points[a, 1], points[a, 2]
        bx, by, bz = points[b, 0], points[b, 1], points[b, 2]
        cx, cy, cz = points[c, 0], points[c, 1], points[c, 2]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)  # the normal's z, doubled area
        if area == 0.0:
            continue
        i0 = max(int(np.ceil((min(ax, bx, cx) - start[0]) / cell)), 0)
        i1 = min(int(np.floor((max(ax, bx, cx) - start[0]) / cell)), nx - 1)
        j0 = max(int(np.ceil((min(ay, by, cy) - start[1]) / cell)), 0)
        j1 = min(int(np.floor((max(ay, by, cy) - start[1]) / cell)), ny - 1)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                wa, wb, wc = _ray_hit_compiled(start[0] + i * cell, start[1] + j * cell, ax, ay, bx, by, cx, cy, area)
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                ray = i * ny + j
                if count_only:
                    indptr[ray + 1] += 1
                else:
                    slot = cursor[ray]
                    cursor[ray] += 1
                    heights[slot] = wa * az + wb * bz + wc * cz
                    signs[slot] = 1 if area < 0.0 else -1  # facing -z: the ray enters


@numba.njit(cache=True)
def _inside_lengths_kernel(indptr, heights, signs, out):
    """Per ray, the length along it where the winding number is positive."""
    for ray in range(indptr.shape[0] - 1):
        first, last = indptr[ray], indptr[ray + 1]
        order = np.argsort(heights[first:last])
        winding, total, entered = 0, 0.0, 0.0
        for k in order:
            before = winding
            winding += signs[first + k]
            if before <= 0 < winding:
                entered = heights[first + k]
            elif winding <= 0 < before:
                total += heights[first + k] - entered
        out[ray] = total


def _sweep(heights, signs) -> float:
    order = np.argsort(heights, kind="stable")
    winding = np.cumsum(signs[order])
    before = np.concatenate([[0], winding[:-1]])
    enter = heights[order][(before <= 0) & (winding > 0)]
    leave = heights[order][(winding <= 0) & (before > 0)]
    return float(np.sum(leave - enter))


def solid_volume(points, faces, cell: float) -> float:
    """The volume of the solid a closed mesh encloses, each overlap counted once: rays along z on
    a grid of ``cell`` spacing over the mesh's xy bounds, each measuring the length where the
    winding number is positive. Its error shrinks with ``cell`` (the grid's resolution of the
    outline); a compiled kernel, :func:`solid_volume_reference` its plain version."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    start, (nx, ny) = _grid(points, cell)
    indptr = np.zeros(nx * ny + 1, dtype=np.int64)
    empty_f, empty_i = np.zeros(0), np.zeros(0, dtype=np.int64)
    _crossings_kernel(points, faces, start, float(cell), nx, ny, True, indptr, empty_i, empty_f, empty_i)
    indptr = np.cumsum(indptr)
    heights, signs = np.empty(indptr[-1]), np.empty(indptr[-1], dtype=np.int64)
    cursor = indptr[:-1].copy()
    _crossings_kernel(points, faces, start, float(cell), nx, ny, False, indptr, cursor, heights, signs)
    lengths = np.empty(nx * ny)
    _inside_lengths_kernel(indptr, heights, signs, lengths)
    return float(lengths.sum() * cell * cell)


def solid_volume_reference(points, faces, cell: float) -> float:
    """Plain numpy version of :func:`solid_volume` (one ray at a time: for tests on small meshes)."""
    points = np.asarray(points, dtype=np.float64)
    tri = points[np.asarray(faces, dtype=np.int64)]
    start, (nx, ny) = _grid(points, cell)
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (tri[:, k].T for k in range(3))
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    keep = area != 0.0
    total = 0.0
    for i in range(nx):
        for j in range(ny):
            with np.errstate(divide="ignore", invalid="ignore"):  # faces seen edge-on: not kept
                wa, wb, wc = _ray_hit(start[0] + i * cell, start[1] + j * cell, ax, ay, bx, by, cx, cy, area)
                hit = keep & (wa >= 0) & (wb >= 0) & (wc >= 0)
                heights = (wa * az + wb * bz + wc * cz)[hit]
            if hit.any():
                total += _sweep(heights, np.where(area[hit] < 0, 1, -1))
    return total * cell * cell


def bend_figures(points, faces, rest_points, joint, rest_joint, inner, axis, reach: float, cell: float,
                 exclusion: float) -> dict:
    """The comparison's figures for a mesh bent at one joint (everything else moving rigidly):

    - ``volume``: the change of the solid's volume against rest (:func:`solid_volume`, overlaps
      once) as a fraction of the rest volume of the bent region, the slab of the rest mesh within
      ``reach`` of ``rest_joint`` along the unit ``axis`` of the limb;
    - ``crease``: :func:`crease_depth` on the ``inner`` side, within ``reach`` of the joint;
    - ``penetration`` and ``inside``: :func:`penetration_depth` with ``exclusion``.
    """
    rest_joint = np.asarray(rest_joint, dtype=np.float64)
    along = float(rest_joint @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)))
    region = slab_volume(rest_points, faces, axis, along - reach, along + reach)
    change = solid_volume(points, faces, cell) - solid_volume(rest_points, faces, cell)
    depth, inside = penetration_depth(points, faces, rest_points, exclusion)
    return {"volume": change / region,
            "crease": crease_depth(points, rest_points, joint, rest_joint, inner, reach),
            "penetration": depth, "inside": inside}
