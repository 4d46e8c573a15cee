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
from .sampling import control_basis, control_parameters, curve_samples_matrix

BEND_SAMPLES = 64


def _control_samples(curve):
    """#P by 3 positions and unit tangents of the curve at its control parameters."""
    points = np.asarray(curve.points)
    positions, derivatives = control_basis(len(points), curve.degree)
    positions, derivatives = positions @ points, derivatives @ points
    norms = np.sqrt(np.einsum("pd,pd->p", derivatives, derivatives))
    scale = max(float(np.ptp(points, axis=0).max()), 1e-300)
    if curve.degree == 3 and np.all(norms > 1e-9 * scale):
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


def bend_normal(curve, tangent=None) -> np.ndarray:
    """Unit 3-vector: the mean of the curve's points relative to its start, perpendicular to the
    start tangent (rotates with the curve); the default normal when the curve is straight."""
    points = np.asarray(curve.points)
    samples = curve_samples_matrix(len(points), curve.degree, BEND_SAMPLES) @ points
    if tangent is None:
        tangent = unit_tangents(curve, 0.0)
    relative = samples - samples[0]
    bend = (relative - np.outer(relative @ tangent, tangent)).mean(axis=0)
    size = float(np.linalg.norm(np.diff(samples, axis=0), axis=1).sum())
    norm = float(np.linalg.norm(bend))
    if not norm > 1e-9 * size:
        return default_normal(tangent)
    return bend / norm


def control_frames(curve, initial_normal=None):
    """``(tangent, normal, binormal)``, each #P by 3: the rotation-minimizing frames at the
    control parameters (the same as the curve module's ``rotation_minimizing_frames`` at those
    parameters, through cached bases and a compiled propagation: a few microseconds)."""
    positions, tangents = _control_samples(curve)
    if initial_normal is None:
        first = bend_normal(curve, tangents[0])
    else:
        first = np.asarray(initial_normal, dtype=np.float64).reshape(3)
        first = first - (first @ tangents[0]) * tangents[0]
        if not np.linalg.norm(first) > 1e-12:
            raise ValueError("the frames' initial normal must not be parallel to the curve's start tangent")
        first = first / np.linalg.norm(first)
    normals = _double_reflection(positions, tangents, first)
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
    tangent, normal, binormal = control_frames(curve, initial_normal)
    return offsets[:, :1] * tangent + offsets[:, 1:2] * normal + offsets[:, 2:3] * binormal


def offsets_to_world_reference(curve, offsets, space: str = "local", initial_normal=None) -> np.ndarray:
    """Explicit per-point reference of :func:`offsets_to_world` (for tests)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    if space == "world":
        return offsets.copy()
    frames = np.stack(control_frames_reference(curve, initial_normal), axis=2)  # #P by 3 by 3, columns t n b
    return np.array([frames[k] @ offsets[k] for k in range(len(offsets))])
