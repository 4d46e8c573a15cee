"""Resculptor apply: the per-frame deformation (``shared/design/RESCULPTOR.md``, Deform 4 and 5).

For every active vertex ``i`` of a :class:`~nodes.algo.bind.ResculptorBinding`:

- primary: ``p_i = vin_i + envelope * w_i * (Rr(u_i') - Rk(u_i))``;
- secondary: ``r = p_i - Rr(u_i')`` projected onto the plane perpendicular to the tangent of
  ``Rr`` at ``u_i'``, added scaled by ``envelope * volume_envelope * h_i * (lambda_i ** -0.5 - 1)``.

``u_i' = u_i`` in parametric mode; in arclength mode ``u_i' = (1 - sliding) u_i + sliding
u_Rr(s_i)`` (*choice*: ``sliding`` blends the bind parameter and the arclength one; 1 is the
design's full sliding). ``lambda_i = |Rr'(u_i)| / |R0'(u_i)|`` in parametric mode and
``L_Rr / L_R0`` in arclength mode. Where ``Rr`` has no tangent (a zero derivative) or ``lambda``
is 0, the secondary term is left out for that vertex.

Curves ``Rk`` and ``Rr`` must have ``R0``'s control point count and degree (they are ``R0``
wrapped and resculpted), so ``Rk(u_i)`` (and ``Rr(u_i)`` in parametric mode) come from the
bind-time basis matrix: the per-frame curve work is a few multiply-adds per vertex. In arclength
mode ``Rr`` gets a new arclength table every frame and is evaluated at ``u_i'`` (with its
derivative) from its span polynomials inside the kernel, by the curve module's compiled Horner
evaluation (:func:`nodes.algo.curve.horner_kernel`).

:func:`apply_resculptor` runs a compiled kernel over the active vertices only (parallel);
:func:`apply_resculptor_reference` is the plain numpy version the tests compare it with.
"""
from __future__ import annotations

import numba
import numpy as np

from nodes.algo import curve as curves
from nodes.algo.bind import ResculptorBinding
from nodes.values import Curve

PARAMETERIZATIONS = ("parametric", "arclength")
_CHUNK = 512  # active vertices per parallel task: one Horner call each for their points and slopes


def _check(binding: ResculptorBinding, input_points, kinematic_curve, resculpted_curve,
           parameterization, where):
    if parameterization not in PARAMETERIZATIONS:
        raise ValueError(f"{where}: parameterization must be 'parametric' or 'arclength', "
                         f"got {parameterization!r}")
    if input_points.shape != (binding.vertex_count, 3):
        raise ValueError(f"{where}: the binding is for {binding.vertex_count} vertices, the mesh has "
                         f"points of shape {input_points.shape}; re-bind to this mesh")
    reference = binding.curve
    for name, curve in (("kinematic_curve", kinematic_curve), ("resculpted_curve", resculpted_curve)):
        if curve.points.shape != reference.points.shape or curve.degree != reference.degree:
            raise ValueError(
                f"{where}: {name} has {len(curve.points)} degree-{curve.degree} control points, the "
                f"bind curve {len(reference.points)} of degree {reference.degree}; they must be the "
                f"bind curve wrapped and resculpted (same count and degree)")
        if not np.all(np.isfinite(curve.points)):
            raise ValueError(f"{where}: {name} has NaN or infinite control points")


def _unchanged(binding, kinematic_curve, resculpted_curve, parameterization, envelope,
               volume_envelope) -> bool:
    """True where the result is the input exactly: nothing active, zero envelope, or an
    unchanged curve in parametric mode with no volume term."""
    if binding.active_count == 0 or envelope == 0.0:
        return True
    same = resculpted_curve is kinematic_curve or np.array_equal(resculpted_curve.points, kinematic_curve.points)
    return parameterization == "parametric" and same and volume_envelope == 0.0


def _sliding_parameters(binding, resculpted_curve, sliding):
    """#A parameters ``u_i'`` on ``Rr`` for arclength mode, and ``L_Rr``."""
    table = curves.arclength_table(resculpted_curve)
    u_slide = table.u_of_s(binding.active_s)
    if sliding == 1.0:
        return u_slide, table.length
    return (1.0 - sliding) * binding.active_u + sliding * u_slide, table.length


def apply_resculptor(binding: ResculptorBinding, input_points, kinematic_curve: Curve,
                     resculpted_curve: Curve, parameterization: str = "parametric",
                     sliding: float = 1.0, envelope: float = 1.0, volume_envelope: float = 1.0,
                     where: str = "resculptor apply") -> np.ndarray:
    """Deformed #V by 3 points (compiled; touches the active vertices only).

    - ``input_points``: #V by 3 points of ``Min`` (any space the curves share).
    - ``kinematic_curve``: ``Rk``; ``resculpted_curve``: ``Rr`` (``R0``'s count and degree).
    - ``parameterization``: ``'parametric'`` or ``'arclength'``; ``sliding`` in [0, 1] (arclength
      mode only).
    - ``envelope`` scales the whole effect, ``volume_envelope`` the secondary one.

    Returns ``input_points`` itself (the same object) when the result would equal it: zero
    envelope, no active vertex, or an unchanged curve in parametric mode with
    ``volume_envelope`` 0. Otherwise a new array.
    """
    input_points = np.asarray(input_points)
    _check(binding, input_points, kinematic_curve, resculpted_curve, parameterization, where)
    if _unchanged(binding, kinematic_curve, resculpted_curve, parameterization, envelope, volume_envelope):
        return input_points
    arclength = parameterization == "arclength"
    if arclength:
        u_prime, length = _sliding_parameters(binding, resculpted_curve, sliding)
        u_prime = np.clip(u_prime, 0.0, 1.0)
        coefficients = curves.span_coefficients(resculpted_curve)
        slope_coefficients = np.ascontiguousarray(curves._derivative_coefficients(coefficients, 1))
        coefficients = np.ascontiguousarray(coefficients)
        point, slope = np.empty((binding.active_count, 3)), np.empty((binding.active_count, 3))
        length_ratio = length / binding.length if binding.length > 0 else 1.0
    else:
        u_prime = binding.active_u
        coefficients = slope_coefficients = np.zeros((1, 1, 3))
        point = slope = np.zeros((0, 3))
        length_ratio = 1.0
    vin = np.ascontiguousarray(input_points, dtype=np.float64)
    out = vin.copy()
    _apply_kernel(vin, out, binding.active, binding.active_weights, binding.active_volume_weights,
                  binding.basis.indptr, binding.basis.indices, binding.basis.data,
                  binding.basis_derivative.indptr, binding.basis_derivative.indices,
                  binding.basis_derivative.data, binding.bind_speed,
                  np.ascontiguousarray(kinematic_curve.points), np.ascontiguousarray(resculpted_curve.points),
                  np.ascontiguousarray(u_prime, dtype=np.float64), coefficients, slope_coefficients, point, slope,
                  arclength, float(length_ratio), float(envelope), float(envelope * volume_envelope))
    return out


def apply_resculptor_reference(binding: ResculptorBinding, input_points, kinematic_curve: Curve,
                               resculpted_curve: Curve, parameterization: str = "parametric",
                               sliding: float = 1.0, envelope: float = 1.0,
                               volume_envelope: float = 1.0) -> np.ndarray:
    """Plain numpy version of :func:`apply_resculptor` (curves evaluated by the curve module),
    for tests and benchmarks. Always returns a new array."""
    vin = np.asarray(input_points, dtype=np.float64)
    _check(binding, vin, kinematic_curve, resculpted_curve, parameterization, "resculptor apply (reference)")
    out = vin.copy()
    if binding.active_count == 0:
        return out
    idx = binding.active
    rk = curves.evaluate(kinematic_curve, binding.active_u).reshape(-1, 3)
    if parameterization == "arclength":
        u_prime, length = _sliding_parameters(binding, resculpted_curve, sliding)
        lam = np.full(len(idx), length / binding.length)
    else:
        u_prime = binding.active_u
        r0_speed = np.linalg.norm(curves.derivative(binding.curve, binding.active_u).reshape(-1, 3), axis=1)
    q = curves.evaluate(resculpted_curve, u_prime).reshape(-1, 3)
    dq = curves.derivative(resculpted_curve, u_prime).reshape(-1, 3)
    speed = np.linalg.norm(dq, axis=1)
    if parameterization != "arclength":
        lam = np.divide(speed, r0_speed, out=np.zeros_like(speed), where=r0_speed > 0)
    p = vin[idx] + envelope * binding.active_weights[:, None] * (q - rk)
    ok = (speed > 0) & (lam > 0)
    tangent = np.divide(dq, speed[:, None], out=np.zeros_like(dq), where=ok[:, None])
    r = p - q
    r -= np.einsum("ij,ij->i", r, tangent)[:, None] * tangent
    with np.errstate(divide="ignore"):
        factor = np.where(ok, lam ** -0.5 - 1.0, 0.0)
    gain = envelope * volume_envelope * binding.active_volume_weights * factor
    out[idx] = p + gain[:, None] * r
    return out


@numba.njit(cache=True, parallel=True)
def _apply_kernel(vin, out, active, weights, volume_weights, b_indptr, b_indices, b_data,
                  d_indptr, d_indices, d_data, bind_speed, rk_points, rr_points, u_prime,
                  coefficients, slope_coefficients, point, slope, arclength, length_ratio, envelope,
                  volume_gain):
    count = active.shape[0]
    for chunk in numba.prange((count + _CHUNK - 1) // _CHUNK):
        start = chunk * _CHUNK
        stop = min(start + _CHUNK, count)
        if arclength:  # Rr(u_i') and Rr'(u_i') of the chunk, from its span polynomials
            curves.horner_kernel(coefficients, u_prime[start:stop], point[start:stop])
            curves.horner_kernel(slope_coefficients, u_prime[start:stop], slope[start:stop])
        for j in range(start, stop):
            i = active[j]
            # Rk(u_i) from the bind-time basis; in parametric mode Rr(u_i) and Rr'(u_i) too.
            kx = 0.0
            ky = 0.0
            kz = 0.0
            qx = 0.0
            qy = 0.0
            qz = 0.0
            for k in range(b_indptr[j], b_indptr[j + 1]):
                p = b_indices[k]
                c = b_data[k]
                kx += c * rk_points[p, 0]
                ky += c * rk_points[p, 1]
                kz += c * rk_points[p, 2]
                if not arclength:
                    qx += c * rr_points[p, 0]
                    qy += c * rr_points[p, 1]
                    qz += c * rr_points[p, 2]
            tx = 0.0
            ty = 0.0
            tz = 0.0
            if arclength:
                qx = point[j, 0]
                qy = point[j, 1]
                qz = point[j, 2]
                tx = slope[j, 0]
                ty = slope[j, 1]
                tz = slope[j, 2]
                lam = length_ratio
            else:
                for k in range(d_indptr[j], d_indptr[j + 1]):
                    p = d_indices[k]
                    c = d_data[k]
                    tx += c * rr_points[p, 0]
                    ty += c * rr_points[p, 1]
                    tz += c * rr_points[p, 2]
                lam = 0.0
                if bind_speed[j] > 0.0:
                    lam = np.sqrt(tx * tx + ty * ty + tz * tz) / bind_speed[j]  # |Rr'(u_i)| / |R0'(u_i)|
            g = envelope * weights[j]
            px = vin[i, 0] + g * (qx - kx)
            py = vin[i, 1] + g * (qy - ky)
            pz = vin[i, 2] + g * (qz - kz)
            h = volume_weights[j]
            if volume_gain != 0.0 and h != 0.0 and lam > 0.0:
                speed = np.sqrt(tx * tx + ty * ty + tz * tz)
                if speed > 0.0:
                    tx /= speed
                    ty /= speed
                    tz /= speed
                    rx = px - qx
                    ry = py - qy
                    rz = pz - qz
                    along = rx * tx + ry * ty + rz * tz
                    rx -= along * tx
                    ry -= along * ty
                    rz -= along * tz
                    f = volume_gain * h * (1.0 / np.sqrt(lam) - 1.0)
                    px += f * rx
                    py += f * ry
                    pz += f * rz
            out[i, 0] = px
            out[i, 1] = py
            out[i, 2] = pz
