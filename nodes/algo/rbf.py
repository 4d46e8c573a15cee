"""Radial basis function interpolation over driver vectors (pose-space deformation).

Bind once with :func:`rbf_bind` (a dense solve over the examples), then evaluate every frame with
:func:`rbf_evaluate` (a distance to each example and one small matrix product).

Kernels, with ``r`` the Euclidean distance between driver vectors and ``e = r / radius``:

- ``gaussian`` (default): ``exp(-e^2)``. Positive definite, so no polynomial term: far from
  every example the interpolated value falls back to 0 (the rest value).
- ``thin_plate``: ``e^2 log(e)``, with a linear polynomial term (needed for a unique solution).
- ``linear``: ``e``, with a constant polynomial term.

The polynomial term of ``thin_plate`` spans only the affine hull of the examples (a linear
function of the directions the examples do not vary in is constant on them), so the system is
nonsingular for any set of distinct examples, however few.

Zero at rest: the rest pose (the zero driver vector unless given) is added as an example with
value 0 unless one of the examples already sits there, in which case that example's value must
be zero. Every example (the rest included) is reproduced exactly, up to round-off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigraph.values import readonly

KERNELS = ("gaussian", "thin_plate", "linear")


class RBFError(ValueError):
    """A set of examples the interpolation cannot use (duplicates, bad shapes)."""


@dataclass(frozen=True, eq=False)
class RBFWeights:
    """Precomputed interpolation: the result of :func:`rbf_bind`.

    - ``centers``: #E by D driver vectors of the examples (the rest pose included).
    - ``weights``: #E by K kernel weights; ``poly``: #Q by K polynomial coefficients over the
      basis ``[1, (x - origin) @ axes]`` (#Q = 0 for the Gaussian, 1 + #axes otherwise).
    - ``origin``: D vector, ``axes``: D by #A orthonormal directions of the examples' span.
    - ``kernel``, ``radius``: as bound.
    """

    centers: np.ndarray
    weights: np.ndarray
    poly: np.ndarray
    origin: np.ndarray
    axes: np.ndarray
    kernel: str
    radius: float


def kernel_values(r: np.ndarray, kernel: str, radius: float) -> np.ndarray:
    """The kernel ``phi(r)`` for an array of distances ``r`` (any shape)."""
    e = np.asarray(r, dtype=np.float64) / radius
    if kernel == "gaussian":
        return np.exp(-(e * e))
    if kernel == "thin_plate":
        with np.errstate(divide="ignore", invalid="ignore"):
            value = e * e * np.log(e)
        return np.where(e > 0.0, value, 0.0)
    if kernel == "linear":
        return e
    raise RBFError(f"unknown RBF kernel {kernel!r}; expected one of {', '.join(KERNELS)}")


def automatic_radius(centers: np.ndarray) -> float:
    """The mean distance from each example to its nearest other example (1 when undefined)."""
    if len(centers) < 2:
        return 1.0
    distances = np.linalg.norm(centers[:, None, :] - centers[None, :, :], axis=-1)
    np.fill_diagonal(distances, np.inf)
    nearest = distances.min(axis=1)
    value = float(np.mean(nearest[np.isfinite(nearest)]))
    return value if value > 0.0 else 1.0


def _duplicates(centers: np.ndarray, names: list[str], tolerance: float) -> list[tuple[str, str]]:
    distances = np.linalg.norm(centers[:, None, :] - centers[None, :, :], axis=-1)
    first, second = np.nonzero(np.triu(distances <= tolerance, k=1))
    return [(names[a], names[b]) for a, b in zip(first, second)]


def rbf_bind(drivers, values, kernel: str = "gaussian", radius: float | None = None,
             rest=None, names: list[str] | None = None) -> RBFWeights:
    """Solve for the weights that interpolate ``values`` at ``drivers``, zero at ``rest``.

    - ``drivers``: #E by D driver vectors of the examples.
    - ``values``: #E by K values at the examples (flatten offsets to K = #P * 3).
    - ``kernel``: one of ``gaussian``, ``thin_plate``, ``linear``.
    - ``radius``: the kernel's scale in driver units; None or 0 picks :func:`automatic_radius`
      over the examples and the rest pose.
    - ``rest``: D driver vector of the rest pose (zeros by default), where the result is 0.
    - ``names``: how to call the examples in errors (``examples[0]``... by default).

    Raises :class:`RBFError` naming the duplicates when two examples share a driver vector (or
    one sits at the rest pose with a non-zero value), and when the shapes disagree.
    """
    drivers = np.asarray(drivers, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if drivers.ndim == 1:
        drivers = drivers[:, None]
    if drivers.ndim != 2 or values.ndim != 2 or len(drivers) != len(values):
        raise RBFError(f"examples need #E by D drivers and #E by K values, got drivers {drivers.shape} "
                       f"and values {values.shape}")
    if kernel not in KERNELS:
        raise RBFError(f"unknown RBF kernel {kernel!r}; expected one of {', '.join(KERNELS)}")
    if not (np.all(np.isfinite(drivers)) and np.all(np.isfinite(values))):
        raise RBFError("example drivers and values must be finite numbers")
    dimension = drivers.shape[1]
    names = list(names) if names is not None else [f"examples[{k}]" for k in range(len(drivers))]
    rest = np.zeros(dimension) if rest is None else np.asarray(rest, dtype=np.float64).reshape(dimension)

    scale = max(float(np.abs(np.vstack([drivers, rest[None]])).max(initial=0.0)), 1.0)
    tolerance = 1e-9 * scale
    duplicates = _duplicates(drivers, names, tolerance)
    if duplicates:
        pairs = "; ".join(f"{a} and {b}" for a, b in duplicates)
        raise RBFError(f"duplicate example poses ({pairs}) have the same driver values, which makes the "
                       f"interpolation singular: remove or move one of each pair")
    at_rest = np.nonzero(np.linalg.norm(drivers - rest, axis=1) <= tolerance)[0]
    if len(at_rest):
        k = int(at_rest[0])
        if np.any(values[k] != 0.0):
            raise RBFError(f"{names[k]} is at the rest pose (drivers {rest.tolist()}), where the offsets are "
                           f"always zero, but its offsets are not zero: move its pose or zero its offsets "
                           f"(use curve_sculpt for a constant offset)")
        centers, targets = drivers, values
    else:
        centers = np.vstack([rest[None], drivers])
        targets = np.vstack([np.zeros((1, values.shape[1])), values])

    radius = float(radius) if radius else automatic_radius(centers)
    if not (np.isfinite(radius) and radius > 0.0):
        raise RBFError(f"RBF radius must be a positive number, got {radius}")

    origin = centers.mean(axis=0)
    if kernel == "gaussian":
        axes = np.zeros((dimension, 0))
        basis = np.zeros((len(centers), 0))
    else:
        axes = np.zeros((dimension, 0))
        if kernel == "thin_plate":
            _, singular, vt = np.linalg.svd(centers - origin, full_matrices=False)
            keep = singular > 1e-9 * max(singular.max(initial=0.0), 1e-300) if singular.size else singular > 0
            axes = vt[keep].T
        basis = np.hstack([np.ones((len(centers), 1)), (centers - origin) @ axes])

    count, terms = len(centers), basis.shape[1]
    phi = kernel_values(np.linalg.norm(centers[:, None, :] - centers[None, :, :], axis=-1), kernel, radius)
    system = np.zeros((count + terms, count + terms))
    system[:count, :count] = phi
    system[:count, count:] = basis
    system[count:, :count] = basis.T
    rhs = np.vstack([targets, np.zeros((terms, targets.shape[1]))])
    try:
        solution = np.linalg.solve(system, rhs)
    except np.linalg.LinAlgError:
        solution = None
    if solution is None or not np.all(np.isfinite(solution)) or \
            np.abs(system @ solution - rhs).max(initial=0.0) > 1e-6 * max(np.abs(targets).max(initial=0.0), 1.0):
        raise RBFError(f"the {kernel} RBF system of {len(drivers)} examples is numerically singular with radius "
                       f"{radius:g}: examples are nearly duplicates or the radius is far larger than their "
                       f"spacing; move the examples apart or use a smaller radius")
    return RBFWeights(
        centers=readonly(centers), weights=readonly(solution[:count]), poly=readonly(solution[count:]),
        origin=readonly(origin), axes=readonly(axes), kernel=kernel, radius=radius,
    )


def rbf_evaluate(rbf: RBFWeights, x) -> np.ndarray:
    """The interpolated values at driver vector(s) ``x``.

    - ``x``: a D vector (returns a K vector) or #N by D vectors (returns #N by K).
    """
    x = np.asarray(x, dtype=np.float64)
    single = x.ndim == 1
    x = np.atleast_2d(x)
    if x.shape[1] != rbf.centers.shape[1]:
        raise RBFError(f"driver vector has {x.shape[1]} values, the examples have {rbf.centers.shape[1]}")
    distances = np.sqrt(((x[:, None, :] - rbf.centers[None, :, :]) ** 2).sum(axis=-1))
    result = kernel_values(distances, rbf.kernel, rbf.radius) @ rbf.weights
    if len(rbf.poly):
        basis = np.hstack([np.ones((len(x), 1)), (x - rbf.origin) @ rbf.axes])
        result = result + basis @ rbf.poly
    return result[0] if single else result


def rbf_evaluate_reference(rbf: RBFWeights, x) -> np.ndarray:
    """Slow, explicit reference of :func:`rbf_evaluate` for one D vector ``x`` (for tests)."""
    x = np.asarray(x, dtype=np.float64)
    total = np.zeros(rbf.weights.shape[1])
    for center, weight in zip(rbf.centers, rbf.weights):
        total += float(kernel_values(np.array(np.linalg.norm(x - center)), rbf.kernel, rbf.radius)) * weight
    if len(rbf.poly):
        total += rbf.poly[0]
        for a in range(rbf.axes.shape[1]):
            total += float((x - rbf.origin) @ rbf.axes[:, a]) * rbf.poly[1 + a]
    return total
