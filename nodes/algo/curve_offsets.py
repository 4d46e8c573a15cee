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

import numba
import numpy as np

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
