"""Control-point offsets in a curve's own frames (for the sculpt and pose-space methods).

Local offsets ``[x, y, z]`` are components along the rotation-minimizing frame of the curve at
each control point's parameter (its Greville abscissa, :func:`control_parameters`):
``world = x * tangent + y * normal + z * binormal``. The frame starts, at ``u = 0``, from
``initial_normal`` when given; otherwise from :func:`bend_normal`, the direction in which the
curve bends away from its starting tangent, which turns with the curve: rotating the whole
curve rotates its frames and so its offsets. A straight curve (no bend) has no such direction
and falls back to the curve module's default normal (the world axis least aligned with the
start tangent); give ``initial_normal`` (say, from a joint) where that matters.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from rigraph.values import frozen, readonly

from .curve import default_normal, rotation_minimizing_frames, unit_tangents
from .sampling import control_basis, control_parameters

def _control_samples(curve):
    """#P by 3 positions and unit tangents of the curve at its control parameters."""
    points = np.asarray(curve.points)
    positions, derivatives = control_basis(len(points), curve.degree)
    positions, derivatives = positions @ points, derivatives @ points
    norms = np.sqrt(np.einsum("pd,pd->p", derivatives, derivatives))
    if curve.degree == 3 and norms.min() > 1e-9 * max(float(norms.max()), 1e-300):
        return positions, derivatives / norms[:, None]
    # a polyline's tangent jumps at its vertices, which are its control parameters: take the
    # curve module's choice of side there, as for vanishing derivatives
    return positions, unit_tangents(curve, control_parameters(len(points), curve.degree))


@numba.njit(cache=True)
def _double_reflection(positions, tangents, first_normal):
    """#P by 3 normals of the rotation-minimizing frames through the samples (Wang et al. 2008)."""
    count = positions.shape[0]
    normals = np.empty((count, 3))
    r = np.empty(3)
    t = np.empty(3)
    v = np.empty(3)
    for d in range(3):
        normals[0, d] = first_normal[d]
    for i in range(count - 1):
        c1 = 0.0
        for d in range(3):
            v[d] = positions[i + 1, d] - positions[i, d]
            c1 += v[d] * v[d]
            r[d] = normals[i, d]
            t[d] = tangents[i, d]
        if c1 > 1e-300:
            vr = v[0] * r[0] + v[1] * r[1] + v[2] * r[2]
            vt = v[0] * t[0] + v[1] * t[1] + v[2] * t[2]
            for d in range(3):
                r[d] -= 2.0 / c1 * vr * v[d]
                t[d] -= 2.0 / c1 * vt * v[d]
        c2 = 0.0
        for d in range(3):
            v[d] = tangents[i + 1, d] - t[d]
            c2 += v[d] * v[d]
        if c2 > 1e-300:
            vr = v[0] * r[0] + v[1] * r[1] + v[2] * r[2]
            for d in range(3):
                r[d] -= 2.0 / c2 * vr * v[d]
        for d in range(3):
            normals[i + 1, d] = r[d]
    for i in range(count):
        dot = normals[i, 0] * tangents[i, 0] + normals[i, 1] * tangents[i, 1] + normals[i, 2] * tangents[i, 2]
        norm = 0.0
        for d in range(3):
            normals[i, d] -= dot * tangents[i, d]
            norm += normals[i, d] * normals[i, d]
        norm = np.sqrt(norm)
        for d in range(3):
            normals[i, d] /= norm
    return normals


@numba.njit(cache=True)
def _mean_bend(positions, tangent):
    bend = np.zeros(3)
    size = 0.0
    for p in range(positions.shape[0]):
        r0, r1, r2 = positions[p, 0] - positions[0, 0], positions[p, 1] - positions[0, 1], positions[p, 2] - positions[0, 2]
        along = r0 * tangent[0] + r1 * tangent[1] + r2 * tangent[2]
        bend[0] += r0 - along * tangent[0]
        bend[1] += r1 - along * tangent[1]
        bend[2] += r2 - along * tangent[2]
        if p > 0:
            size += np.sqrt((positions[p, 0] - positions[p - 1, 0]) ** 2 + (positions[p, 1] - positions[p - 1, 1]) ** 2
                            + (positions[p, 2] - positions[p - 1, 2]) ** 2)
    return bend / positions.shape[0], size


@numba.njit(cache=True)
def _combine(tangents, normals, offsets):
    """#P by 3: ``x * tangent + y * normal + z * (tangent x normal)`` per point."""
    out = np.empty_like(offsets)
    for p in range(offsets.shape[0]):
        t0, t1, t2 = tangents[p, 0], tangents[p, 1], tangents[p, 2]
        n0, n1, n2 = normals[p, 0], normals[p, 1], normals[p, 2]
        b0, b1, b2 = t1 * n2 - t2 * n1, t2 * n0 - t0 * n2, t0 * n1 - t1 * n0
        x, y, z = offsets[p, 0], offsets[p, 1], offsets[p, 2]
        out[p, 0] = x * t0 + y * n0 + z * b0
        out[p, 1] = x * t1 + y * n1 + z * b1
        out[p, 2] = x * t2 + y * n2 + z * b2
    return out


def bend_normal(curve, positions=None, tangent=None) -> np.ndarray:
    """Unit 3-vector: the mean of the curve's points at its control parameters relative to its
    start, perpendicular to the start tangent (it rotates with the curve); the default normal
    when the curve is straight (the mean is below 1e-9 of the length)."""
    if positions is None or tangent is None:
        positions, tangents = _control_samples(curve)
        tangent = tangents[0]
    bend, size = _mean_bend(positions, np.ascontiguousarray(tangent))
    norm = float(np.sqrt(bend @ bend))
    if not norm > 1e-9 * size:
        return default_normal(tangent)
    return bend / norm


def _frames(curve, initial_normal=None):
    positions, tangents = _control_samples(curve)
    if initial_normal is None:
        first = bend_normal(curve, positions, tangents[0])
    else:
        first = np.asarray(initial_normal, dtype=np.float64).reshape(3)
        first = first - (first @ tangents[0]) * tangents[0]
        if not np.linalg.norm(first) > 1e-12:
            raise ValueError("the frames' initial normal must not be parallel to the curve's start tangent")
        first = first / np.linalg.norm(first)
    return tangents, _double_reflection(positions, tangents, first)


def control_frames(curve, initial_normal=None):
    """``(tangent, normal, binormal)``, each #P by 3: the rotation-minimizing frames at the
    control parameters (the same as the curve module's ``rotation_minimizing_frames`` at those
    parameters, through cached bases and a compiled propagation: a few microseconds)."""
    tangents, normals = _frames(curve, initial_normal)
    return tangents, normals, np.cross(tangents, normals)


def control_frames_reference(curve, initial_normal=None):
    """:func:`control_frames` through the curve module's ``rotation_minimizing_frames`` (tests)."""
    if initial_normal is None:
        initial_normal = bend_normal(curve)
    u = control_parameters(len(curve.points), curve.degree)
    return rotation_minimizing_frames(curve, u, initial_normal)


def offsets_to_world(curve, offsets, space: str = "local", initial_normal=None) -> np.ndarray:
    """#P by 3 world-space offsets from #P by 3 ``offsets`` given in ``space``.

    ``space`` is ``world`` (returned as they are) or ``local`` (module doc).
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    if space == "world":
        return offsets
    if space != "local":
        raise ValueError(f"offset space must be 'world' or 'local', got {space!r}")
    tangents, normals = _frames(curve, initial_normal)
    return _combine(tangents, normals, np.ascontiguousarray(offsets))


def offsets_to_world_reference(curve, offsets, space: str = "local", initial_normal=None) -> np.ndarray:
    """Explicit per-point reference of :func:`offsets_to_world` (for tests)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    if space == "world":
        return offsets.copy()
    frames = np.stack(control_frames_reference(curve, initial_normal), axis=2)  # #P by 3 by 3, columns t n b
    return np.array([frames[k] @ offsets[k] for k in range(len(offsets))])


# ----------------------------------------------------------------------------------------------
# A method's effect at the bind state, carried along the curve (rest-relative methods)


@dataclass(frozen=True, eq=False)
class RestOffset:
    """What a resculpt method does to its rest input, kept in that curve's own frames (bind-time).

    - ``offsets``: #P by 3 ``[tangent, normal, binormal]`` components, in the rest input's
      rotation-minimizing frames at the control parameters, of ``rest_result - rest_curve``.
    - ``centered``: #P by 3 control points of the rest input minus their mean; ``tangent`` and
      ``normal``: its frame at ``u = 0`` (unit 3-vectors). These place the frames on a posed
      curve (:func:`carry_rest_offset`).
    - ``degree``: the curves' degree.
    - ``packed``: (2 #P + 2) by 3, the four above stacked for the compiled kernel, and ``bases``:
      2 by #P by #P, the position and derivative bases at the control parameters.
    """

    offsets: np.ndarray
    centered: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    degree: int
    packed: np.ndarray = field(init=False, default=None)
    bases: np.ndarray = field(init=False, default=None)

    def __post_init__(self):
        for name in ("offsets", "centered", "tangent", "normal"):
            object.__setattr__(self, name, readonly(getattr(self, name), np.float64))
        packed = np.vstack([self.offsets, self.centered, self.tangent[None], self.normal[None]])
        object.__setattr__(self, "packed", frozen(packed))
        bases = np.stack(control_basis(len(self.offsets), self.degree))
        object.__setattr__(self, "bases", frozen(bases))


def rest_offset(rest_curve, rest_result) -> RestOffset:
    """The :class:`RestOffset` of a method that turned ``rest_curve`` into ``rest_result`` (same
    degree and count). The frames start from :func:`bend_normal` of ``rest_curve``."""
    if rest_result.points.shape != rest_curve.points.shape or rest_result.degree != rest_curve.degree:
        raise ValueError(f"the method's rest result has {len(rest_result.points)} degree-{rest_result.degree} "
                         f"control points, its rest input {len(rest_curve.points)} of degree {rest_curve.degree}; "
                         f"a resculpt method must keep the count and degree")
    tangents, normals = _frames(rest_curve)
    binormals = np.cross(tangents, normals)
    difference = rest_result.points - rest_curve.points
    offsets = np.stack([np.einsum("pd,pd->p", difference, axis) for axis in (tangents, normals, binormals)], axis=1)
    points = rest_curve.points
    return RestOffset(offsets, points - points.mean(axis=0), tangents[0], normals[0], rest_curve.degree)


def carry_rest_offset(offset: RestOffset, curve, subtract_from=None) -> np.ndarray:
    """#P by 3 world-space offsets: ``offset`` rebuilt in the frames of ``curve`` (the posed rest
    input); with ``subtract_from`` (#P by 3 points), those points minus the offsets.

    The frames are rotation-minimizing along ``curve`` from a starting normal that follows the
    curve as a whole: the rest normal turned by the rotation that best maps the rest control points
    onto ``curve``'s (least squares, both centred; Horn's quaternion solution), then by the
    smallest rotation that takes the turned rest start tangent onto ``curve``'s. A rigid motion of
    the curve moves the offsets rigidly (that rotation is then the motion's); the rest curve itself
    gets the rest offsets back. One compiled pass (a few microseconds);
    :func:`carry_rest_offset_reference` is the plain version. Returns a new writable array.
    """
    points = curve.points
    if points.shape != offset.offsets.shape or curve.degree != offset.degree:
        raise ValueError(f"the curve has {len(points)} degree-{curve.degree} control points, the rest offsets are "
                         f"for {len(offset.offsets)} of degree {offset.degree}")
    base, scale = (np.zeros(points.shape), 1.0) if subtract_from is None else (subtract_from, -1.0)
    out = np.empty(points.shape)
    if _carry_compiled(points, offset.bases, offset.packed, base, scale, out):
        return out
    positions, tangents = _control_samples(curve)  # a derivative vanishes: the curve module's tangents
    normal = _carried_normal(offset.centered, np.ascontiguousarray(points), offset.tangent, offset.normal,
                             np.ascontiguousarray(tangents[0]))
    normals = _double_reflection(positions, np.ascontiguousarray(tangents), normal)
    return base + scale * _combine(np.ascontiguousarray(tangents), normals, offset.offsets)


@numba.njit(cache=True)
def _carry_compiled(points, bases, packed, base, scale, out):
    """:func:`carry_rest_offset` into ``out`` (``base + scale * offsets``) from the bases at the
    control parameters; False (``out`` unusable) where a derivative there vanishes (the caller
    then takes the general path)."""
    count = points.shape[0]
    positions = np.zeros((count, 3))
    tangents = np.zeros((count, 3))
    for p in range(count):
        for k in range(count):
            c, e = bases[0, p, k], bases[1, p, k]
            if c != 0.0 or e != 0.0:
                for d in range(3):
                    positions[p, d] += c * points[k, d]
                    tangents[p, d] += e * points[k, d]
    largest = 0.0
    norms = np.empty(count)
    for p in range(count):
        norms[p] = np.sqrt(tangents[p, 0] ** 2 + tangents[p, 1] ** 2 + tangents[p, 2] ** 2)
        largest = max(largest, norms[p])
    for p in range(count):
        if not norms[p] > 1e-9 * max(largest, 1e-300):
            return False
        for d in range(3):
            tangents[p, d] /= norms[p]
    offsets = packed[:count]
    normal = _carried_normal(packed[count:2 * count], points, packed[2 * count], packed[2 * count + 1], tangents[0])
    normals = _double_reflection(positions, tangents, normal)
    for p in range(count):
        t0, t1, t2 = tangents[p, 0], tangents[p, 1], tangents[p, 2]
        n0, n1, n2 = normals[p, 0], normals[p, 1], normals[p, 2]
        x, y, z = offsets[p, 0], offsets[p, 1], offsets[p, 2]
        out[p, 0] = base[p, 0] + scale * (x * t0 + y * n0 + z * (t1 * n2 - t2 * n1))
        out[p, 1] = base[p, 1] + scale * (x * t1 + y * n1 + z * (t2 * n0 - t0 * n2))
        out[p, 2] = base[p, 2] + scale * (x * t2 + y * n2 + z * (t0 * n1 - t1 * n0))
    return True


@numba.njit(cache=True)
def _best_rotation(centered, points):
    """Unit quaternion ``[w, x, y, z]`` of the rotation R minimizing
    ``sum_p |R centered_p - (points_p - mean)|^2`` (Horn 1987: the eigenvector of the largest
    eigenvalue of a symmetric 4 by 4 matrix, found by cyclic Jacobi rotations)."""
    count = points.shape[0]
    mean = np.zeros(3)
    for p in range(count):
        for d in range(3):
            mean[d] += points[p, d]
    for d in range(3):
        mean[d] /= count
    s = np.zeros((3, 3))
    for p in range(count):
        for r in range(3):
            for c in range(3):
                s[r, c] += centered[p, r] * (points[p, c] - mean[c])
    a = np.empty((4, 4))
    a[0, 0] = s[0, 0] + s[1, 1] + s[2, 2]
    a[1, 1] = s[0, 0] - s[1, 1] - s[2, 2]
    a[2, 2] = -s[0, 0] + s[1, 1] - s[2, 2]
    a[3, 3] = -s[0, 0] - s[1, 1] + s[2, 2]
    a[0, 1] = a[1, 0] = s[1, 2] - s[2, 1]
    a[0, 2] = a[2, 0] = s[2, 0] - s[0, 2]
    a[0, 3] = a[3, 0] = s[0, 1] - s[1, 0]
    a[1, 2] = a[2, 1] = s[0, 1] + s[1, 0]
    a[1, 3] = a[3, 1] = s[2, 0] + s[0, 2]
    a[2, 3] = a[3, 2] = s[1, 2] + s[2, 1]
    v = np.eye(4)
    scale = 0.0
    for r in range(4):
        for c in range(4):
            scale += a[r, c] * a[r, c]
    for _ in range(30):
        off = 0.0
        for r in range(4):
            for c in range(r + 1, 4):
                off += a[r, c] * a[r, c]
        if not off > 1e-30 * scale:
            break
        for r in range(3):
            for c in range(r + 1, 4):
                if a[r, c] == 0.0:
                    continue
                theta = (a[c, c] - a[r, r]) / (2.0 * a[r, c])
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                cosine = 1.0 / np.sqrt(t * t + 1.0)
                sine = t * cosine
                for k in range(4):  # a <- J^T a J, v <- v J
                    ar, ac = a[k, r], a[k, c]
                    a[k, r] = cosine * ar - sine * ac
                    a[k, c] = sine * ar + cosine * ac
                for k in range(4):
                    ar, ac = a[r, k], a[c, k]
                    a[r, k] = cosine * ar - sine * ac
                    a[c, k] = sine * ar + cosine * ac
                for k in range(4):
                    vr, vc = v[k, r], v[k, c]
                    v[k, r] = cosine * vr - sine * vc
                    v[k, c] = sine * vr + cosine * vc
    best = 0
    for k in range(1, 4):
        if a[k, k] > a[best, best]:
            best = k
    return v[:, best].copy()


@numba.njit(cache=True)
def _rotate(q, x):
    """``x`` (a 3-vector) turned by the unit quaternion ``q = [w, x, y, z]``."""
    w, qx, qy, qz = q[0], q[1], q[2], q[3]
    tx = 2.0 * (qy * x[2] - qz * x[1])
    ty = 2.0 * (qz * x[0] - qx * x[2])
    tz = 2.0 * (qx * x[1] - qy * x[0])
    out = np.empty(3)
    out[0] = x[0] + w * tx + (qy * tz - qz * ty)
    out[1] = x[1] + w * ty + (qz * tx - qx * tz)
    out[2] = x[2] + w * tz + (qx * ty - qy * tx)
    return out


@numba.njit(cache=True)
def _carried_normal(centered, points, rest_tangent, rest_normal, tangent):
    """The starting normal of :func:`carry_rest_offset` (unit, perpendicular to ``tangent``)."""
    q = _best_rotation(centered, points)
    t = _rotate(q, rest_tangent)
    n = _rotate(q, rest_normal)
    # The smallest rotation taking t onto tangent, applied to n (perpendicular to t): the two
    # reflections across the planes normal to t + tangent and to tangent, which for such an n is
    # n - (n . tangent) / (1 + t . tangent) (t + tangent). Opposite tangents (no smallest one):
    # the half turn about n, which keeps n.
    c = t[0] * tangent[0] + t[1] * tangent[1] + t[2] * tangent[2]
    if 1.0 + c > 1e-12:
        k = (n[0] * tangent[0] + n[1] * tangent[1] + n[2] * tangent[2]) / (1.0 + c)
        for d in range(3):
            n[d] -= k * (t[d] + tangent[d])
    dot = n[0] * tangent[0] + n[1] * tangent[1] + n[2] * tangent[2]  # rounding only
    norm = 0.0
    for d in range(3):
        n[d] -= dot * tangent[d]
        norm += n[d] * n[d]
    norm = np.sqrt(norm)
    for d in range(3):
        n[d] /= norm
    return n


def carry_rest_offset_reference(offset: RestOffset, curve) -> np.ndarray:
    """Plain numpy :func:`carry_rest_offset`: numpy's SVD, Rodrigues' rotation and the curve
    module's ``rotation_minimizing_frames`` (for tests)."""
    points = np.asarray(curve.points, dtype=np.float64)
    h = offset.centered.T @ (points - points.mean(axis=0))
    u, _, vt = np.linalg.svd(h)
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rotation = vt.T @ flip @ u.T
    t, n = rotation @ offset.tangent, rotation @ offset.normal
    tangent = unit_tangents(curve, np.zeros(1))[0]
    axis = np.cross(t, tangent)
    sine, cosine = np.linalg.norm(axis), float(t @ tangent)
    if sine > 1e-15:
        axis /= sine
        n = n * cosine + np.cross(axis, n) * sine + axis * (axis @ n) * (1.0 - cosine)
    frames = rotation_minimizing_frames(curve, control_parameters(len(points), curve.degree), n)
    return np.einsum("pdk,pk->pd", np.stack(frames, axis=2), offset.offsets)
