"""Geodesic distance over a triangle mesh from a curve's footprint (resculptor bind, step 2).

The method (see ``shared/design/RESCULPTOR.md``):

1. **Footprint.** Every dense sample of the curve is projected to its closest point on the
   surface (a point in a face). The footprint is that set of surface points (a sample farther
   from the surface than ``max_offset`` leaves none: a curve far off the mesh reaches nothing).
2. **Exact start.** Every vertex of a face that holds a footprint point gets its exact in-face
   distance to the nearest footprint point of that face (a straight line inside a planar face
   is a geodesic). These vertices are fixed.
3. **March.** A fast-marching method over the triangles (Kimmel & Sethian 1998; the triangle
   update unfolds the two known corners into the plane of the face and takes the distance to
   the virtual source they imply, as in Novotni & Klein 2002; an update whose ray does not
   cross the opposite edge falls back to the edge path) accepts vertices in increasing
   distance, from the fixed ones outwards. It stops at ``max_distance``, so the work is
   proportional to the region inside the falloff, not to the mesh (Euclidean distance is a
   lower bound, so nothing inside the falloff is missed).

Distance travels over faces only: a vertex close in space but far over the surface (the other
lip, the other side of a fold) gets its surface distance, and a shell with no footprint (a
separate connected component) gets infinity. Each accepted vertex remembers the edge its value
came through (``parent_a``, ``parent_b`` and the crossing ``parent_t``), which is the path the
accumulated curvature follows (``nodes/algo/curvature.py``).

The marcher needs no factorization: what depends on the mesh only (vertex-to-face adjacency,
vertex normals, a k-d tree of the vertices) is built once in :class:`GeodesicSolver` and reused
by every solve, whatever the curve or the falloff distance.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from rigraph.values import readonly

UNREACHED = -1


@dataclass(frozen=True, eq=False)
class Footprint:
    """Closest surface points of #S curve samples.

    - ``faces``: #S face indices; ``points``: #S by 3 closest points (mesh space);
    - ``normals``: #S by 3 unit normals there (vertex normals interpolated barycentrically);
    - ``distance``: #S distances from each sample to its closest point.
    """

    faces: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    distance: np.ndarray


@dataclass(frozen=True, eq=False)
class GeodesicField:
    """Result of a geodesic solve over a #V-vertex mesh.

    - ``distance``: #V surface distances from the footprint; ``inf`` beyond ``max_distance``
      and on shells the footprint does not touch.
    - ``order``: indices of the reached vertices in increasing distance (the order in which the
      marcher accepted them; a vertex's parents come before it).
    - ``parent_a``, ``parent_b``: #V vertex indices of the edge the distance came through
      (equal when it came along an edge from ``parent_a``; -1 for the fixed start vertices and
      for unreached ones); ``parent_t``: #V position of the crossing on that edge, 0 at
      ``parent_a`` and 1 at ``parent_b``.
    - ``seeds``: indices of the fixed start vertices; ``seed_normals``: their footprint
      point's normal (#seeds by 3), the start of their normal's turning.
    - ``footprint``: the :class:`Footprint` the solve started from.
    """

    distance: np.ndarray
    order: np.ndarray
    parent_a: np.ndarray
    parent_b: np.ndarray
    parent_t: np.ndarray
    seeds: np.ndarray
    seed_normals: np.ndarray
    footprint: Footprint


class GeodesicSolver:
    """What a geodesic solve on one mesh needs, computed once and reused.

    ``points``: #V by 3 vertex positions; ``faces``: #F by 3 vertex indices. Holds the
    vertex-to-face adjacency (CSR), angle-weighted vertex normals (#V by 3), the mean edge
    length and a k-d tree of the vertices. :meth:`solve` runs for any source and distance.
    """

    def __init__(self, points, faces):
        points = np.ascontiguousarray(points, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"geodesic solver: points must be #V by 3, got shape {points.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"geodesic solver: faces must be #F by 3 triangles, got shape {faces.shape}")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(points)):
            raise ValueError(f"geodesic solver: face indices must be in [0, {len(points)}), "
                             f"got [{faces.min()}, {faces.max()}]")
        if not np.all(np.isfinite(points)):
            raise ValueError("geodesic solver: points contain NaN or infinite values")
        self.points = readonly(points)
        self.faces = readonly(faces)
        count = len(points)
        order = np.argsort(faces.ravel(), kind="stable")
        self.vf_indices = readonly(order // 3)
        self.vf_indptr = readonly(np.concatenate([[0], np.cumsum(np.bincount(faces.ravel(), minlength=count))]))
        self.vertex_normals = readonly(vertex_normals(points, faces))
        if len(faces):
            edges = points[faces[:, [1, 2, 0]]] - points[faces]
            self.mean_edge = float(np.mean(np.linalg.norm(edges, axis=2)))
        else:
            self.mean_edge = 0.0
        self.tree = cKDTree(points)

    @property
    def vertex_count(self) -> int:
        return len(self.points)

    def footprint(self, samples, neighbours: int = 8) -> Footprint:
        """Closest surface points of #S by 3 ``samples`` (candidates: the faces around their
        ``neighbours`` nearest vertices)."""
        samples = np.ascontiguousarray(samples, dtype=np.float64).reshape(-1, 3)
        if len(self.faces) == 0:
            raise ValueError("geodesic solver: the mesh has no faces")
        k = int(min(neighbours, self.vertex_count))
        _, near = self.tree.query(samples, k=k)
        near = np.ascontiguousarray(np.asarray(near, dtype=np.int64).reshape(len(samples), k))
        face, closest, bary, dist = _closest_faces(samples, near, self.points, self.faces,
                                                   self.vf_indptr, self.vf_indices)
        normals = np.einsum("sk,skj->sj", bary, self.vertex_normals[self.faces[face]])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        return Footprint(readonly(face), readonly(closest), readonly(normals), readonly(dist))

    def solve(self, samples, max_distance: float = np.inf, max_offset: float = np.inf) -> GeodesicField:
        """Surface distance from the footprint of #S by 3 curve ``samples``, up to
        ``max_distance`` (vertices beyond get ``inf``). Samples farther than ``max_offset``
        from the surface leave no footprint (a curve far off the mesh reaches nothing)."""
        foot = self.footprint(samples)
        if np.isfinite(max_offset):
            near = foot.distance <= max_offset
            foot = Footprint(*(readonly(a[near]) for a in (foot.faces, foot.points, foot.normals, foot.distance)))
        if len(foot.points) > 1:  # merge coincident footprint points: one source, not several
            keep = _distinct_along(foot.points, 1e-3 * self.mean_edge)
            foot = Footprint(*(readonly(a[keep]) for a in (foot.faces, foot.points, foot.normals, foot.distance)))
        seeds, seed_values, seed_from = _seed_distances(foot.points, foot.faces, self.points, self.faces)
        dist, order, pa, pb, pt = _march(self.points, self.faces, self.vf_indptr, self.vf_indices,
                                         seeds, seed_values, seed_from, foot.points, float(max_distance))
        return GeodesicField(readonly(dist), readonly(order), readonly(pa), readonly(pb), readonly(pt),
                             readonly(seeds), readonly(foot.normals[seed_from]), foot)


def geodesic_distance(points, faces, samples, max_distance: float = np.inf) -> np.ndarray:
    """#V surface distances over the mesh (``points`` #V by 3, ``faces`` #F by 3) from the
    footprint of #S by 3 curve ``samples``; ``inf`` beyond ``max_distance`` and on shells the
    footprint does not reach. Builds a :class:`GeodesicSolver`; keep one to solve again."""
    return GeodesicSolver(points, faces).solve(samples, max_distance).distance


def vertex_normals(points, faces) -> np.ndarray:
    """#V by 3 unit vertex normals, face normals weighted by the corner angles (zero for a
    vertex in no face)."""
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    normals = np.zeros_like(points)
    if len(faces) == 0:
        return normals
    corners = points[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    face_normals /= np.maximum(np.linalg.norm(face_normals, axis=1, keepdims=True), 1e-300)
    for k in range(3):
        e1 = corners[:, (k + 1) % 3] - corners[:, k]
        e2 = corners[:, (k + 2) % 3] - corners[:, k]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))
        np.add.at(normals, faces[:, k], face_normals * angle[:, None])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def _seed_distances(foot_points, foot_faces, points, faces):
    """The fixed start: every corner of a footprint face gets its exact in-face distance to the
    nearest footprint point of the faces it belongs to. Returns (seed vertices, their
    distances, the footprint sample each came from)."""
    if len(foot_faces) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    corners = faces[foot_faces]                                   # S x 3
    d = np.linalg.norm(points[corners] - foot_points[:, None, :], axis=2)
    vertex = corners.ravel()
    value = d.ravel()
    sample = np.repeat(np.arange(len(foot_faces)), 3)
    order = np.lexsort((value, vertex))
    vertex, value, sample = vertex[order], value[order], sample[order]
    first = np.concatenate([[True], vertex[1:] != vertex[:-1]])
    return (np.ascontiguousarray(vertex[first]), np.ascontiguousarray(value[first]),
            np.ascontiguousarray(sample[first]))


@numba.njit(cache=True)
def _closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p (Ericson, Real-Time Collision Detection 5.1.5):
    returns barycentric weights (wa, wb, wc)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab @ ap
    d2 = ac @ ap
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bp = p - b
    d3 = ab @ bp
    d4 = ac @ bp
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    cp = p - c
    d5 = ab @ cp
    d6 = ac @ cp
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = va + vb + vc
    if denom == 0.0:  # degenerate face: fall back to its first corner
        return 1.0, 0.0, 0.0
    v = vb / denom
    w = vc / denom
    return 1.0 - v - w, v, w


@numba.njit(cache=True, parallel=True)
def _closest_faces(samples, near, points, faces, vf_indptr, vf_indices):
    count = samples.shape[0]
    best_face = np.zeros(count, np.int64)
    best_point = np.zeros((count, 3))
    best_bary = np.zeros((count, 3))
    best_dist = np.full(count, np.inf)
    for s in numba.prange(count):
        p = samples[s]
        for k in range(near.shape[1]):
            v = near[s, k]
            for j in range(vf_indptr[v], vf_indptr[v + 1]):
                f = vf_indices[j]
                a = points[faces[f, 0]]
                b = points[faces[f, 1]]
                c = points[faces[f, 2]]
                wa, wb, wc = _closest_on_triangle(p, a, b, c)
                q = wa * a + wb * b + wc * c
                d = np.sqrt(np.sum((q - p) ** 2))
                if d < best_dist[s]:
                    best_dist[s] = d
                    best_face[s] = f
                    best_point[s] = q
                    best_bary[s, 0] = wa
                    best_bary[s, 1] = wb
                    best_bary[s, 2] = wc
    return best_face, best_point, best_bary, best_dist


@numba.njit(cache=True)
def _edge_paths(pa, pb, pc, da, db):
    """The shorter of the paths to corner c along the edges from a and from b: (distance, where
    on ab it leaves: 0 at a or 1 at b, |ac|)."""
    ac = pc - pa
    bc = pc - pb
    lac = np.sqrt(ac @ ac)
    lbc = np.sqrt(bc @ bc)
    if db + lbc < da + lac:
        return db + lbc, 1.0, lac
    return da + lac, 0.0, lac


@numba.njit(cache=True)
def _triangle_update(pa, pb, pc, da, db):
    """Distance at corner c of a face whose corners a, b are known (da, db), and where on the
    edge ab (0 at a, 1 at b) its path crosses. Unfolds the virtual source of a and b into the
    face's plane; falls back to the cheaper edge path when the ray misses the edge."""
    best, t, lac = _edge_paths(pa, pb, pc, da, db)
    ac = pc - pa
    ab = pb - pa
    c = np.sqrt(ab @ ab)
    if c <= 0.0:
        return best, t
    cx = (ac @ ab) / c
    cy2 = lac * lac - cx * cx
    if cy2 <= 0.0:
        return best, t
    cy = np.sqrt(cy2)
    sx = (da * da - db * db + c * c) / (2.0 * c)
    sy2 = da * da - sx * sx
    if sy2 < 0.0:
        return best, t
    sy = -np.sqrt(sy2)
    x0 = sx + (cx - sx) * (-sy) / (cy - sy)
    if x0 < 0.0 or x0 > c:
        return best, t
    d = np.sqrt((cx - sx) ** 2 + (cy - sy) ** 2)
    if d < best:
        return d, x0 / c
    return best, t


@numba.njit(cache=True)
def _planar_update(pa, pb, pc, da, db):
    """Like :func:`_triangle_update` for a wavefront that is locally a plane (a line source):
    the linear function over the face with unit gradient through (a, da), (b, db) (Kimmel and
    Sethian 1998), used where a and b got their distance from different footprint points."""
    best, t, _ = _edge_paths(pa, pb, pc, da, db)
    u = pa - pc
    w = pb - pc
    g00 = u @ u
    g01 = u @ w
    g11 = w @ w
    det = g00 * g11 - g01 * g01
    if det <= 1e-300:
        return best, t
    q00 = g11 / det
    q01 = -g01 / det
    q11 = g00 / det
    qa = q00 + 2.0 * q01 + q11
    if qa <= 0.0:
        return best, t
    qb = (q00 + q01) * da + (q01 + q11) * db
    qc = q00 * da * da + 2.0 * q01 * da * db + q11 * db * db - 1.0
    disc = qb * qb - qa * qc
    if disc < 0.0:
        return best, t
    p = (qb + np.sqrt(disc)) / qa
    l1 = q00 * (da - p) + q01 * (db - p)
    l2 = q01 * (da - p) + q11 * (db - p)
    if l1 > 0.0 or l2 > 0.0 or l1 + l2 >= 0.0 or p < da or p < db:
        return best, t
    if p < best:
        return p, l2 / (l1 + l2)
    return best, t


@numba.njit(cache=True)
def _distinct_along(points, tolerance):
    """Mask of the points kept when each one closer than ``tolerance`` to the last kept one
    is dropped (in order)."""
    keep = np.zeros(points.shape[0], np.bool_)
    keep[0] = True
    last = 0
    for k in range(1, points.shape[0]):
        if np.sum((points[k] - points[last]) ** 2) > tolerance * tolerance:
            keep[k] = True
            last = k
    return keep


@numba.njit(cache=True)
def _nearest_along(p, foot_points, start):
    """The footprint sample nearest to p, searched from ``start`` along the samples' order
    (the curve's order), by steps to the nearer neighbour while the distance decreases."""
    s = start
    best = np.sum((foot_points[s] - p) ** 2)
    last = foot_points.shape[0] - 1
    while True:
        moved = False
        if s > 0:
            d = np.sum((foot_points[s - 1] - p) ** 2)
            if d < best:
                best = d
                s -= 1
                moved = True
        if not moved and s < last:
            d = np.sum((foot_points[s + 1] - p) ** 2)
            if d < best:
                best = d
                s += 1
                moved = True
        if not moved:
            return s


@numba.njit(cache=True)
def _march(points, faces, vf_indptr, vf_indices, seeds, seed_values, seed_source, foot_points, max_distance):
    count = points.shape[0]
    dist = np.full(count, np.inf)
    accepted = np.zeros(count, np.bool_)
    fixed = np.zeros(count, np.bool_)
    parent_a = np.full(count, -1, np.int64)
    parent_b = np.full(count, -1, np.int64)
    parent_t = np.zeros(count)
    source = np.full(count, -1, np.int64)
    order = np.empty(count, np.int64)
    accepted_count = 0
    heap = [(0.0, np.int64(0)) for _ in range(0)]
    for k in range(seeds.shape[0]):
        v = seeds[k]
        dist[v] = seed_values[k]
        fixed[v] = True
        source[v] = seed_source[k]
        heapq.heappush(heap, (seed_values[k], v))
    while len(heap) > 0:
        d, v = heapq.heappop(heap)
        if accepted[v] or d > dist[v]:
            continue
        if d > max_distance:
            break
        accepted[v] = True
        if not fixed[v]:
            source[v] = _nearest_along(points[v], foot_points, source[v])
        order[accepted_count] = v
        accepted_count += 1
        for j in range(vf_indptr[v], vf_indptr[v + 1]):
            f = vf_indices[j]
            for k in range(3):
                c = faces[f, k]
                if c == v or accepted[c] or fixed[c]:
                    continue
                b = faces[f, 0] + faces[f, 1] + faces[f, 2] - v - c
                if accepted[b] and b != v and b != c:
                    if source[v] == source[b]:
                        nd, t = _triangle_update(points[v], points[b], points[c], dist[v], dist[b])
                    else:
                        nd, t = _planar_update(points[v], points[b], points[c], dist[v], dist[b])
                    pb = b
                else:
                    e = points[c] - points[v]
                    nd = dist[v] + np.sqrt(e @ e)
                    t = 0.0
                    pb = v
                if nd < dist[c]:
                    dist[c] = nd
                    parent_a[c] = v
                    parent_b[c] = pb
                    parent_t[c] = t
                    source[c] = source[v] if t < 0.5 else source[pb]
                    heapq.heappush(heap, (nd, c))
    for v in range(count):
        if not accepted[v]:
            dist[v] = np.inf
            parent_a[v] = -1
            parent_b[v] = -1
            parent_t[v] = 0.0
    return dist, order[:accepted_count].copy(), parent_a, parent_b, parent_t
