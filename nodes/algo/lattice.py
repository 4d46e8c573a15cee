"""Free-form deformation by a lattice (Sederberg and Parry, SIGGRAPH 1986), as
``../shared/design/PEERS.md`` pins it.

The lattice is a parallelepiped ``origin + s S + t T + u U`` (``s, t, u`` in [0, 1]; ``S, T, U``
its three edge vectors) holding ``(l + 1)(m + 1)(n + 1)`` control points
``P_ijk = origin + i/l S + j/m T + k/n U + offset_ijk``, index ``i`` over ``S`` fastest, then
``j``, then ``k``. Spaces: the lattice, the reference mesh and the deformed mesh share one space
(world space for the nodes).

- Bind (once, on the reference mesh): the local coordinates ``(s, t, u)`` of every vertex ``p0``
  (solving ``p0 = origin + s S + t T + u U``) and, for those inside ``[0, 1]^3``, their
  Bernstein basis values ``B_i^l(s)``, ``B_j^m(t)``, ``B_k^n(u)``. Outside points are never
  touched.
- Deform: ``p' = p + sum_ijk B_i^l(s) B_j^m(t) B_k^n(u) offset_ijk`` (the Bezier volume of the
  control points applied as a difference), blended ``p + envelope (p' - p)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numba
import numpy as np

from rigraph.values import readonly

from .compiled import bound_points, serial_and_threaded, use_threads

#: A lattice whose edge vectors span less than this fraction of the volume of the box with the
#: same edge lengths is flat: its local coordinates are not defined.
FLAT_LATTICE = 1e-9

#: The default lattice is the reference's bounding box grown on every side by this fraction of
#: its diagonal.
DEFAULT_MARGIN = 0.01


def default_frame(points) -> tuple[np.ndarray, np.ndarray]:
    """``origin`` (3) and ``axes`` (3 by 3, rows ``S, T, U``) of the axis-aligned bounding box of
    #V by 3 ``points`` grown on every side by :data:`DEFAULT_MARGIN` of its diagonal."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise ValueError("the reference mesh has no points to fit a lattice around: give origin and axes")
    low, high = points.min(axis=0), points.max(axis=0)
    margin = DEFAULT_MARGIN * float(np.linalg.norm(high - low))
    return low - margin, np.diag(high - low + 2.0 * margin)


def flatness_problem(axes) -> str | None:
    """Why 3 by 3 ``axes`` (rows ``S, T, U``) span no volume, or None when they do."""
    axes = np.asarray(axes, dtype=np.float64)
    if axes.shape != (3, 3):
        return f"axes must be 3 edge vectors [[Sx, Sy, Sz], [Tx, Ty, Tz], [Ux, Uy, Uz]], got shape {list(axes.shape)}"
    lengths = np.linalg.norm(axes, axis=1)
    volume = abs(float(np.linalg.det(axes)))
    if not volume > FLAT_LATTICE * float(np.prod(lengths)) or not np.all(lengths > 0):
        return (f"the axes {axes.tolist()} span no volume (|det| = {volume:.3g}): the three edge vectors must be "
                f"non-zero and not in one plane")
    return None


def control_point_count(divisions) -> int:
    l, m, n = (int(d) for d in divisions)
    return (l + 1) * (m + 1) * (n + 1)


def rest_control_points(divisions, origin, axes) -> np.ndarray:
    """The lattice's (l+1)(m+1)(n+1) by 3 control points without offsets, ``i`` fastest."""
    l, m, n = (int(d) for d in divisions)
    k, j, i = np.meshgrid(np.arange(n + 1) / n, np.arange(m + 1) / m, np.arange(l + 1) / l, indexing="ij")
    local = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
    return np.asarray(origin, dtype=np.float64) + local @ np.asarray(axes, dtype=np.float64)


def bernstein(degree: int, x) -> np.ndarray:
    """#X by (degree + 1) Bernstein polynomials ``C(d, i) x^i (1 - x)^(d - i)`` at ``x`` (#X)."""
    x = np.asarray(x, dtype=np.float64)[:, None]
    i = np.arange(degree + 1)[None, :]
    binomial = np.array([comb(degree, k) for k in range(degree + 1)], dtype=np.float64)[None, :]
    return binomial * x ** i * (1.0 - x) ** (degree - i)


@dataclass(frozen=True, eq=False)
class LatticeBinding:
    """A lattice's bind data on its reference mesh.

    - ``vertex_count``: #V of the reference; ``divisions``: ``(l, m, n)``; ``origin`` (3) and
      ``axes`` (3 by 3, rows ``S, T, U``).
    - ``indices``: #A vertices inside the lattice, ascending; ``local``: #A by 3 their ``(s, t, u)``.
    - ``basis``: (l + m + n + 3) by #A: ``B_i^l(s)`` for each ``i``, then ``B_j^m(t)``, then
      ``B_k^n(u)`` (one row per basis function).
    """

    vertex_count: int
    divisions: tuple
    origin: np.ndarray
    axes: np.ndarray
    indices: np.ndarray
    local: np.ndarray
    basis: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "divisions", tuple(int(d) for d in self.divisions))
        for name in ("origin", "axes", "indices", "local", "basis"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    @property
    def control_point_count(self) -> int:
        return control_point_count(self.divisions)

    def __repr__(self):
        return f"LatticeBinding({list(self.divisions)}, {len(self.indices)} of {self.vertex_count} vertices inside)"


def bind_lattice(points, divisions, origin=None, axes=None) -> LatticeBinding:
    """Local coordinates and basis values of the #V by 3 reference ``points`` in the lattice.

    ``origin`` and ``axes`` default to :func:`default_frame` of the points (each on its own).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    divisions = tuple(int(d) for d in divisions)
    if len(divisions) != 3 or min(divisions) < 1:
        raise ValueError(f"divisions must be three whole numbers >= 1 (control points per axis minus one), got {list(divisions)}")
    if origin is None or axes is None:
        fitted_origin, fitted_axes = default_frame(points)
        origin = fitted_origin if origin is None else origin
        axes = fitted_axes if axes is None else axes
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    axes = np.asarray(axes, dtype=np.float64)
    problem = flatness_problem(axes)
    if problem:
        raise ValueError(problem)
    local = np.linalg.solve(axes.T, (points - origin).T).T  # p0 = origin + [s t u] @ axes
    inside = np.flatnonzero(np.all((local >= 0.0) & (local <= 1.0), axis=1))
    local = local[inside]
    basis = np.concatenate([bernstein(d, local[:, axis]) for axis, d in enumerate(divisions)], axis=1)
    return LatticeBinding(len(points), divisions, origin, axes, inside, local, np.ascontiguousarray(basis.T))


def check_offsets(binding: LatticeBinding, offsets) -> np.ndarray:
    """``offsets`` as a contiguous (l+1)(m+1)(n+1) by 3 array; an empty value means all zero."""
    offsets = np.asarray(offsets, dtype=np.float64)
    count = binding.control_point_count
    if offsets.size == 0:
        return np.zeros((count, 3))
    if offsets.shape != (count, 3):
        raise ValueError(offsets_count_message(binding.divisions, offsets.shape))
    return np.ascontiguousarray(offsets)


def offsets_count_message(divisions, shape) -> str:
    l, m, n = divisions
    return (f"offsets has shape {list(shape)} but divisions {list(divisions)} make "
            f"({l}+1)({m}+1)({n}+1) = {control_point_count(divisions)} control points: give one [x, y, z] per "
            f"control point (i over S fastest, then j, then k), or none")


#: Vertices per block of the lattice kernel: each block's sums stay in the L1 cache while the
#: control points are run through, and its loop over vertices vectorizes.
BLOCK = 256


def _lattice_body(points, indices, basis, moving, offsets, l, m, envelope, out):
    """``basis`` is (l + m + n + 3) by #A (one row per basis function, vertices contiguous);
    ``moving`` the control points with a non-zero offset, as (i, j, k) rows."""
    count = indices.shape[0]
    for block in numba.prange((count + BLOCK - 1) // BLOCK):
        first = block * BLOCK
        size = min(BLOCK, count - first)
        sums = np.zeros((3, size))
        for c in range(0, moving.shape[0] - 1, 2):  # two control points per pass over the sums
            bs, bt, bu = basis[moving[c, 0]], basis[l + 1 + moving[c, 1]], basis[l + m + 2 + moving[c, 2]]
            cs, ct, cu = (basis[moving[c + 1, 0]], basis[l + 1 + moving[c + 1, 1]],
                          basis[l + m + 2 + moving[c + 1, 2]])
            ox, oy, oz = offsets[c, 0], offsets[c, 1], offsets[c, 2]
            px, py, pz = offsets[c + 1, 0], offsets[c + 1, 1], offsets[c + 1, 2]
            for a in range(size):
                w = bs[first + a] * bt[first + a] * bu[first + a]
                q = cs[first + a] * ct[first + a] * cu[first + a]
                sums[0, a] += w * ox + q * px
                sums[1, a] += w * oy + q * py
                sums[2, a] += w * oz + q * pz
        if moving.shape[0] % 2 == 1:
            c = moving.shape[0] - 1
            bs, bt, bu = basis[moving[c, 0]], basis[l + 1 + moving[c, 1]], basis[l + m + 2 + moving[c, 2]]
            ox, oy, oz = offsets[c, 0], offsets[c, 1], offsets[c, 2]
            for a in range(size):
                w = bs[first + a] * bt[first + a] * bu[first + a]
                sums[0, a] += w * ox
                sums[1, a] += w * oy
                sums[2, a] += w * oz
        for a in range(size):
            v = indices[first + a]
            out[v, 0] = points[v, 0] + envelope * sums[0, a]
            out[v, 1] = points[v, 1] + envelope * sums[1, a]
            out[v, 2] = points[v, 2] + envelope * sums[2, a]


_lattice_kernels = serial_and_threaded(_lattice_body, "_lattice", fastmath=True)


def deform_lattice(binding: LatticeBinding, points, offsets, envelope: float = 1.0,
                   threaded: bool | None = None) -> np.ndarray:
    """The lattice's per-frame deformation of #V by 3 ``points`` (in the lattice's space) by the
    control-point ``offsets`` ((l+1)(m+1)(n+1) by 3): #V by 3 new points. Outside points, and
    every point when all offsets are zero, are copied bit for bit."""
    points = bound_points(points, binding.vertex_count, "the lattice")
    offsets = check_offsets(binding, offsets)
    out = points.copy()
    if len(binding.indices) == 0 or not np.any(offsets):
        return out
    l, m, n = binding.divisions
    moving = np.flatnonzero(np.any(offsets != 0.0, axis=1))  # only the control points that move
    rows = np.stack([moving % (l + 1), moving // (l + 1) % (m + 1), moving // ((l + 1) * (m + 1))], axis=1)
    kernel = _lattice_kernels[use_threads(len(binding.indices), threaded)]
    kernel(points, binding.indices, binding.basis, rows, np.ascontiguousarray(offsets[moving]), l, m,
           float(envelope), out)
    return out


def deform_lattice_reference(binding: LatticeBinding, points, offsets, envelope: float = 1.0) -> np.ndarray:
    """Plain numpy version of :func:`deform_lattice` (same contract), for the tests."""
    points = bound_points(points, binding.vertex_count, "the lattice")
    offsets = check_offsets(binding, offsets)
    out = points.copy()
    l, m, n = binding.divisions
    bs = binding.basis[:l + 1].T
    bt = binding.basis[l + 1:l + m + 2].T
    bu = binding.basis[l + m + 2:].T
    grid = offsets.reshape(n + 1, m + 1, l + 1, 3)  # [k, j, i]
    moved = np.einsum("ai,aj,ak,kjid->ad", bs, bt, bu, grid)
    out[binding.indices] = points[binding.indices] + envelope * moved
    return out
