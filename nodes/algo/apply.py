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
wrapped and resculpted). Every frame their span polynomials are computed once (a few dozen
numbers), and the kernel evaluates ``Rk(u_i)``, ``Rr(u_i')`` and ``Rr'(u_i')`` from them by
Horner's rule, the same arithmetic as :func:`nodes.algo.curve.evaluate`. Per active vertex it
reads only what the math needs: the bind parameter, the two weights and ``|R0'(u_i)|`` (and
``s_i`` in arclength mode). The binding lists the active vertices span by span
(``ResculptorBinding.tasks``), so within a task the kinematic curve's polynomial (and, in
parametric mode, the resculpted one's) is a constant and the loop over the task's vertices
vectorizes. In arclength mode ``Rr`` gets a new arclength table every frame and each vertex
reads the span of its own ``u_i'``.

:func:`apply_resculptor` runs the compiled kernel over the active vertices only (their tasks
on numba's threads when asked); :func:`apply_resculptor_reference` is the plain numpy version
the tests compare it with.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from nodes.algo import curve as curves
from nodes.algo.bind import TASK, ResculptorBinding
from nodes.algo.compiled import (copy_points, gather_rows, horner_cubic, horner_quadratic,
                                 scatter_rows, serial_and_threaded, task_block, use_threads)
from nodes.values import Curve

PARAMETERIZATIONS = ("parametric", "arclength")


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


def _curve_polynomials(kinematic_curve, resculpted_curve, where):
    """The span polynomials the kernels evaluate, ``(Rk, Rr, Rr')`` (#spans by 4 by 3 twice, then
    #spans by 3 by 3: :func:`~nodes.algo.compiled.cubic_coefficients` and the first
    derivative), and whether the two curves' points are the same; or a ``ValueError`` naming
    the curve with NaN or infinite control points. One compiled call a frame."""
    matrices = curves._span_matrices(len(kinematic_curve.points), kinematic_curve.degree)
    kinematic, resculpted, slopes, finite, same = _polynomials(matrices, kinematic_curve.points,
                                                               resculpted_curve.points)
    if not finite:
        _check_finite(kinematic_curve, resculpted_curve, where)
    return kinematic, resculpted, slopes, same


def _check_finite(kinematic_curve, resculpted_curve, where) -> None:
    for name, curve in (("kinematic_curve", kinematic_curve), ("resculpted_curve", resculpted_curve)):
        if not np.isfinite(curve.points).all():
            raise ValueError(f"{where}: {name} has NaN or infinite control points")


@numba.njit(error_model="numpy", cache=True)
def _polynomials(matrices, kinematic_points, resculpted_points):
    """:func:`_curve_polynomials`' arrays, as :func:`~nodes.algo.curve.span_coefficients` (padded
    to four terms) and :func:`~nodes.algo.curve._derivative_coefficients` make them, and whether
    every control point is finite and whether the two curves have the same points."""
    finite, same = True, True
    for p in range(kinematic_points.shape[0]):
        for d in range(3):
            a, b = kinematic_points[p, d], resculpted_points[p, d]
            finite = finite and math.isfinite(a) and math.isfinite(b)
            same = same and a == b
    resculpted = curves._cubic_products(matrices, resculpted_points)
    return (curves._cubic_products(matrices, kinematic_points), resculpted, curves._differentiated(resculpted, 1),
            finite, same)


def _unchanged(binding, same, parameterization, envelope, volume_envelope) -> bool:
    """True where the result is the input exactly: nothing active, zero envelope, or an
    unchanged curve (``same``: the two curves' points are equal) in parametric mode with no
    volume term."""
    if binding.active_count == 0 or envelope == 0.0:
        return True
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
                     where: str = "resculptor apply", threaded: bool | None = None,
                     working=None) -> np.ndarray:
    """Deformed #V by 3 points (compiled; touches the active vertices only).

    - ``input_points``: #V by 3 points of ``Min`` (any space the curves share).
    - ``kinematic_curve``: ``Rk``; ``resculpted_curve``: ``Rr`` (``R0``'s count and degree).
    - ``parameterization``: ``'parametric'`` or ``'arclength'``; ``sliding`` in [0, 1] (arclength
      mode only).
    - ``envelope`` scales the whole effect, ``volume_envelope`` the secondary one.
    - ``threaded``: run the tasks on numba's threads (see :func:`nodes.algo.compiled.use_threads`).
    - ``working``: called (once, and only when the points move) for the writeable #V by 3
      float64 array to write the result into, holding ``input_points`` already (it may be
      ``input_points`` itself: the active vertices are moved in place, each read before it is
      written, the others left as they are; :func:`rigraph.graph.working_points`). Default: a
      copy of ``input_points``. The result is the same bit for bit either way.

    Returns ``input_points`` itself (the same object) when the result would equal it: zero
    envelope, no active vertex, or an unchanged curve in parametric mode with
    ``volume_envelope`` 0. Otherwise the working array, made read-only.
    """
    input_points = np.asarray(input_points)
    _check(binding, input_points, kinematic_curve, resculpted_curve, parameterization, where)
    kinematic, resculpted, slopes, same = _curve_polynomials(kinematic_curve, resculpted_curve, where)
    if _unchanged(binding, same, parameterization, envelope, volume_envelope):
        return input_points
    arclength = parameterization == "arclength"
    if arclength:
        u_prime, length = _sliding_parameters(binding, resculpted_curve, sliding)
        u_prime = np.clip(u_prime, 0.0, 1.0)
        length_ratio = length / binding.length if binding.length > 0 else 1.0
        # 1 / sqrt(lambda) - 1 with lambda = L_Rr / L_R0 for every vertex; no volume term at lambda 0
        volume_factor = 1.0 / math.sqrt(length_ratio) - 1.0 if length_ratio > 0.0 else 0.0
    else:
        u_prime = binding.active_u
        volume_factor = 0.0
    vin = np.ascontiguousarray(input_points, dtype=np.float64)
    out = copy_points(vin, use_threads(len(vin), threaded)) if working is None else working()
    if out.shape != vin.shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"{where}: the working array must be a writeable contiguous #V by 3 float64 array like the "
                         f"input points {vin.shape}, got {out.dtype} {out.shape}")
    threads = use_threads(binding.active_count, threaded)
    _apply_kernels[threads](
        vin, out, binding.active, binding.tasks, binding.task_span, binding.active_u, binding.active_weights,
        binding.active_volume_weights, binding.bind_speed, np.ascontiguousarray(u_prime, dtype=np.float64),
        kinematic, resculpted, slopes, arclength, float(volume_factor), float(envelope),
        float(envelope * volume_envelope), TASK, task_block(len(binding.task_span), threads))
    out.flags.writeable = False
    return out


def apply_resculptor_reference(binding: ResculptorBinding, input_points, kinematic_curve: Curve,
                               resculpted_curve: Curve, parameterization: str = "parametric",
                               sliding: float = 1.0, envelope: float = 1.0,
                               volume_envelope: float = 1.0) -> np.ndarray:
    """Plain numpy version of :func:`apply_resculptor` (curves evaluated by the curve module),
    for tests and benchmarks. Always returns a new array."""
    vin = np.asarray(input_points, dtype=np.float64)
    _check(binding, vin, kinematic_curve, resculpted_curve, parameterization, "resculptor apply (reference)")
    _check_finite(kinematic_curve, resculpted_curve, "resculptor apply (reference)")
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


@numba.njit(error_model="numpy", inline="always", cache=True)
def _moved(x, y, z, kx, ky, kz, qx, qy, qz, dx, dy, dz, g, h, factor, turns, volume_gain):
    """One vertex: the primary offset ``g (Rr - Rk)`` and, where it has a volume weight ``h``
    and ``Rr`` a tangent ``d`` (``turns``), the secondary one: ``r = p - Rr`` off the tangent,
    scaled by ``volume_gain h factor`` (``factor = 1 / sqrt(lambda) - 1``). Branch-free (each
    term computed, then kept or not), so loops calling it vectorize."""
    x1 = x + g * (qx - kx)
    y1 = y + g * (qy - ky)
    z1 = z + g * (qz - kz)
    rx, ry, rz = x1 - qx, y1 - qy, z1 - qz
    along = (rx * dx + ry * dy + rz * dz) / (dx * dx + dy * dy + dz * dz)
    f = volume_gain * h * factor
    keep = turns & (h != 0.0) & (volume_gain != 0.0)
    return (x1 + f * (rx - along * dx) if keep else x1, y1 + f * (ry - along * dy) if keep else y1,
            z1 + f * (rz - along * dz) if keep else z1)


@numba.njit(error_model="numpy", cache=True)
def _parametric_task(buffer, count, span, spans, u, weights, volume_weights, bind_speed, kinematic, resculpted,
                     slopes, envelope, volume_gain):
    """Parametric mode for one task (its points in rows 0 to 2 of ``buffer``, moved in place):
    every vertex on span ``span``, so the three polynomials are constants of the loop;
    ``lambda = |Rr'(u)| / |R0'(u)|``, so ``1 / sqrt(lambda) = sqrt(|R0'| / |Rr'|)``."""
    k0, k1, k2, k3 = kinematic[span, 0], kinematic[span, 1], kinematic[span, 2], kinematic[span, 3]
    q0, q1, q2, q3 = resculpted[span, 0], resculpted[span, 1], resculpted[span, 2], resculpted[span, 3]
    s0, s1, s2 = slopes[span, 0], slopes[span, 1], slopes[span, 2]
    a0x, a0y, a0z, a1x, a1y, a1z, a2x, a2y, a2z, a3x, a3y, a3z = (k0[0], k0[1], k0[2], k1[0], k1[1], k1[2], k2[0],
                                                                k2[1], k2[2], k3[0], k3[1], k3[2])
    b0x, b0y, b0z, b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z = (q0[0], q0[1], q0[2], q1[0], q1[1], q1[2], q2[0],
                                                                q2[1], q2[2], q3[0], q3[1], q3[2])
    c0x, c0y, c0z, c1x, c1y, c1z, c2x, c2y, c2z = s0[0], s0[1], s0[2], s1[0], s1[1], s1[2], s2[0], s2[1], s2[2]
    px, py, pz = buffer[0], buffer[1], buffer[2]
    for i in range(count):
        t = u[i] * spans - span
        kx = ((a3x * t + a2x) * t + a1x) * t + a0x
        ky = ((a3y * t + a2y) * t + a1y) * t + a0y
        kz = ((a3z * t + a2z) * t + a1z) * t + a0z
        qx = ((b3x * t + b2x) * t + b1x) * t + b0x
        qy = ((b3y * t + b2y) * t + b1y) * t + b0y
        qz = ((b3z * t + b2z) * t + b1z) * t + b0z
        dx = (c2x * t + c1x) * t + c0x
        dy = (c2y * t + c1y) * t + c0y
        dz = (c2z * t + c1z) * t + c0z
        speed = math.sqrt(dx * dx + dy * dy + dz * dz)
        factor = math.sqrt(bind_speed[i] / speed) - 1.0
        turns = (speed > 0.0) & (bind_speed[i] > 0.0)
        px[i], py[i], pz[i] = _moved(px[i], py[i], pz[i], kx, ky, kz, qx, qy, qz, dx, dy, dz, envelope * weights[i],
                                     volume_weights[i], factor, turns, volume_gain)


@numba.njit(error_model="numpy", cache=True)
def _arclength_task(buffer, count, span, spans, u, u_prime, weights, volume_weights, kinematic, resculpted, slopes,
                    volume_factor, envelope, volume_gain):
    """Arclength mode for one task: ``Rk`` on the task's span, ``Rr`` and its slope on the span
    of each vertex's own ``u'``; ``lambda = L_Rr / L_R0`` for all (``volume_factor``)."""
    px, py, pz = buffer[0], buffer[1], buffer[2]
    for i in range(count):
        t = u[i] * spans - span
        x = u_prime[i] * spans
        own = min(int(math.floor(x)), spans - 1)
        s = x - own
        dx, dy, dz = (horner_quadratic(slopes, own, s, 0), horner_quadratic(slopes, own, s, 1),
                      horner_quadratic(slopes, own, s, 2))
        px[i], py[i], pz[i] = _moved(
            px[i], py[i], pz[i], horner_cubic(kinematic, span, t, 0), horner_cubic(kinematic, span, t, 1),
            horner_cubic(kinematic, span, t, 2), horner_cubic(resculpted, own, s, 0),
            horner_cubic(resculpted, own, s, 1), horner_cubic(resculpted, own, s, 2), dx, dy, dz,
            envelope * weights[i], volume_weights[i], volume_factor, dx * dx + dy * dy + dz * dz > 0.0, volume_gain)


def _apply_body(vin, out, active, tasks, task_span, u, weights, volume_weights, bind_speed, u_prime, kinematic,
                resculpted, slopes, arclength, volume_factor, envelope, volume_gain, width, per_block):
    spans = kinematic.shape[0]
    count_of_tasks = task_span.shape[0]
    for block in numba.prange((count_of_tasks + per_block - 1) // per_block):
        # once a block of tasks (nodes.algo.compiled.task_block); ``width``: the bind's task size,
        # an argument, as numba's cache would keep a constant of another file
        buffer = np.empty((3, width))
        for task in range(block * per_block, min(count_of_tasks, (block + 1) * per_block)):
            start = tasks[task]
            stop = tasks[task + 1]
            count = stop - start
            gather_rows(vin, active, start, count, buffer)
            if arclength:
                _arclength_task(buffer, count, task_span[task], spans, u[start:stop], u_prime[start:stop],
                                weights[start:stop], volume_weights[start:stop], kinematic, resculpted, slopes,
                                volume_factor, envelope, volume_gain)
            else:
                _parametric_task(buffer, count, task_span[task], spans, u[start:stop], weights[start:stop],
                                 volume_weights[start:stop], bind_speed[start:stop], kinematic, resculpted, slopes,
                                 envelope, volume_gain)
            scatter_rows(buffer, active, start, count, out)


_apply_kernels = serial_and_threaded(_apply_body, "_apply")
