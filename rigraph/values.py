"""Immutable values passed between nodes.

Every array a value holds is read-only: a node never edits its inputs, it builds a new value
with ``with_points(...)`` and friends. The core defines the two values that its deformers,
writers and viewers handle, :class:`Mesh` and :class:`Curve`; the node library defines its own
value types (bindings, skeletons...) the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np


def readonly(array, dtype=None) -> np.ndarray:
    """``array`` as a read-only array that nobody can write to afterwards.

    An array that is already read-only all the way down (it and every array it views) is
    returned as it is, so values share memory safely. Anything else, including a read-only view
    of an array someone could still write to, is copied first: a caller that keeps writing its
    own array never changes a value behind the cache's back. Code that builds a fresh array and
    hands it over can avoid the copy with :func:`frozen`.
    """
    result = np.asarray(array, dtype=dtype)
    if result is array and not _frozen_all_the_way(result):
        result = result.copy()
    elif result is not array and not _frozen_all_the_way(result):
        # A conversion made a new array, unless it only wrapped a writable one.
        if result.base is not None or not result.flags.owndata:
            result = result.copy()
    result.flags.writeable = False
    return result


def frozen(array) -> np.ndarray:
    """Make a freshly built array read-only in place and return it (no copy). Only for arrays
    the caller just made and holds no other reference to."""
    array.flags.writeable = False
    return array


def is_frozen(array) -> bool:
    """Whether ``array`` is a numpy array that nobody can write to: neither it nor any array it
    is a view of (what :func:`readonly` returns as it is)."""
    return isinstance(array, np.ndarray) and _frozen_all_the_way(array)


def _frozen_all_the_way(array) -> bool:
    """Whether neither ``array`` nor any array it is a view of can be written."""
    while isinstance(array, np.ndarray):
        if array.flags.writeable:
            return False
        array = array.base
    return True  # a base that is not an array: bytes, a memory map opened read-only...


_EMPTY = MappingProxyType({})


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    - ``points``: #V by 3 float64 positions (the space is the producer's: bind or world).
    - ``faces``: #F by 3 int64 vertex indices, counter-clockwise seen from outside.
    - ``primvars``: per-vertex values (#V or #V by k arrays) carried along for debugging and
      export, such as a resculptor's weights.
    - ``name``: where the mesh came from, for messages.
    - ``metadata``: facts about the source that writers pass on (plain values, read-only):
      ``up_axis`` ("Y" or "Z"), ``meters_per_unit`` (float), ``source`` (the file read) and
      ``source_mesh`` (the mesh's index in it). Readers fill what their format states; writers
      assume Y up and metres where a key is absent.

    Per-vertex primvars with a meaning to writers: ``st`` (#V by 2 texture coordinates, origin
    at the bottom left as in USD and OBJ) and ``normals`` (#V by 3 unit normals of the source at
    its bind pose; writers compute each frame's normals themselves, see
    :mod:`nodes.algo.normals`).
    """

    points: np.ndarray
    faces: np.ndarray
    primvars: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = ""
    metadata: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        points = readonly(self.points, np.float64)
        faces = readonly(self.faces, np.int64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"mesh {self.name!r}: points must be #V by 3, got shape {points.shape}")
        if faces.size == 0:
            faces = readonly(np.zeros((0, 3), np.int64))
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"mesh {self.name!r}: faces must be #F by 3, got shape {faces.shape}")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(
            self, "primvars", MappingProxyType({k: readonly(v) for k, v in dict(self.primvars).items()})
        )
        if not isinstance(self.metadata, MappingProxyType):
            object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    def __reduce__(self):  # picklable (the persistent cache and farm workers receive meshes)
        return (_rebuild_mesh, (self.points, self.faces, dict(self.primvars), self.name, dict(self.metadata)))

    @property
    def vertex_count(self) -> int:
        return len(self.points)

    def with_points(self, points) -> "Mesh":
        """The same mesh (faces, primvars, name) with new #V by 3 ``points``."""
        points = readonly(points, np.float64)
        if points.shape != self.points.shape:
            raise ValueError(
                f"mesh {self.name!r}: new points have shape {points.shape}, expected {self.points.shape}"
            )
        # Every deformer makes one a frame: the other fields were checked and frozen when this
        # mesh was made, so they are shared as they are (with their size, once estimated).
        mesh = object.__new__(Mesh)
        state, mine = mesh.__dict__, self.__dict__
        state.update(points=points, faces=self.faces, primvars=self.primvars, name=self.name, metadata=self.metadata)
        if "_nbytes_but_points" in mine:
            state["_nbytes_but_points"] = mine["_nbytes_but_points"]
            shared = self._nbytes_kept_elsewhere()
            if shared is not None:
                state["_nbytes_shared"] = shared
        return mesh

    def _nbytes_kept_elsewhere(self) -> int | None:
        """What of this mesh's estimate (but its points) a mesh made from it shares with a
        bind-time value the cache counts: all of it for such a value itself, what it shares for
        a mesh made from one; None for anything else (a mesh made every frame, whose faces leave
        the cache with it). A kept mesh that was itself made from one (a deformer of bind-time
        inputs adding a primvar) leaves all of it too: what it does not share with its source,
        it holds itself."""
        state = self.__dict__
        if state.get("_kept_bind_time"):
            return state.get("_nbytes_but_points")
        return state.get("_nbytes_shared")

    def _kept_bind_time(self) -> None:
        """Called by the cache when it keeps this mesh as a bind-time value (see
        :meth:`_estimated_nbytes`)."""
        self.__dict__["_kept_bind_time"] = True

    def _estimated_nbytes(self, value_nbytes) -> int:
        """The cache's estimate of the memory this mesh adds: its points' bytes plus the rest's.

        Meshes made by :meth:`with_points` and :meth:`with_primvars` from a mesh the cache
        keeps as a bind-time value (a reader's bind mesh, marked by :meth:`_kept_bind_time`
        when it was put), or from one made so, share its faces and primvars: what they hold of
        it (``_nbytes_shared``) is counted with that mesh, not again in each frame. (Counted
        again, the faces of a 100k-vertex limb took twice its points' bytes in each frame's
        estimate, and a third as many frames fitted the per-frame budget.) Should that mesh
        leave the cache while they stay, what they share goes uncounted: one bind mesh's faces
        and primvars, however many frames hold them. Meshes made from a mesh made every frame
        count everything, as that mesh leaves the cache before the frames kept."""
        state = self.__dict__
        rest = state.get("_nbytes_but_points")
        if rest is None:
            rest = 64 + sum(value_nbytes(getattr(self, name), 1) for name in self.__dataclass_fields__
                            if name != "points")
            state["_nbytes_but_points"] = rest
        return rest - state.get("_nbytes_shared", 0) + self.points.nbytes + 112

    def with_primvars(self, **primvars) -> "Mesh":
        """The same mesh with ``primvars`` added (or replaced)."""
        added = {name: readonly(value) for name, value in primvars.items()}
        # as with_points (each resculptor apply adds its weights a frame): the rest is shared
        mesh = object.__new__(Mesh)
        mesh.__dict__.update(points=self.points, faces=self.faces, primvars=MappingProxyType({**self.primvars, **added}),
                             name=self.name, metadata=self.metadata)
        rest = self.__dict__.get("_nbytes_but_points")
        if rest is not None:  # the estimate of the primvars changes by what was added and replaced
            from .cache import value_nbytes

            replaced = sum(value_nbytes(self.primvars[name], 2) for name in added if name in self.primvars)
            mesh.__dict__["_nbytes_but_points"] = rest + sum(value_nbytes(value, 2) for value in added.values()) - replaced
            # (a replaced primvar may have been this mesh's own rather than shared: counting it
            # out of the shared part too errs towards the larger estimate)
            shared = self._nbytes_kept_elsewhere()
            if shared is not None:
                mesh.__dict__["_nbytes_shared"] = max(0, shared - replaced)
        return mesh

    def with_bind_primvars(self, **primvars) -> "Mesh":
        """:meth:`with_primvars` of arrays that a bind-time value holds and that every frame's
        mesh gets again (a resculptor's weights, from its bind): the cache counts them with that
        value, not in each frame's mesh (see :meth:`_estimated_nbytes`)."""
        mesh = self.with_primvars(**primvars)
        state = mesh.__dict__
        if "_nbytes_but_points" in state:
            from .cache import value_nbytes

            # (an array someone could still write was copied: that copy is this mesh's own)
            added = sum(value_nbytes(mesh.primvars[name], 2) for name in primvars
                        if mesh.primvars[name] is primvars[name])
            state["_nbytes_shared"] = state.get("_nbytes_shared", 0) + added
        return mesh

    def with_metadata(self, **metadata) -> "Mesh":
        """The same mesh with ``metadata`` entries added (or replaced)."""
        return Mesh(self.points, self.faces, self.primvars, self.name, {**self.metadata, **metadata})

    def bounding_box_diagonal(self) -> float:
        if len(self.points) == 0:
            return 0.0
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def __repr__(self):
        return f"Mesh({self.name!r}, {len(self.points)} points, {len(self.faces)} faces)"


def _rebuild_mesh(points, faces, primvars, name, metadata) -> Mesh:
    """A mesh from unpickled arrays, which nobody else holds: frozen in place, not copied."""
    return Mesh(frozen(points), frozen(faces), {key: frozen(value) for key, value in primvars.items()}, name, metadata)


@dataclass(frozen=True, eq=False)
class Curve:
    """A curve given by control points.

    - ``points``: #P by 3 control points (world space unless a node says otherwise).
    - ``degree``: 1 (a polyline through the points) or 3 (a cubic B-spline with clamped,
      uniform knots: it starts at the first point and ends at the last). Parameter ``u`` in [0, 1].

    Evaluate it with :func:`sample_curve` here, or with the node library's curve algorithms
    (``nodes.algo.curve``: derivatives, arclength, closest points, frames).
    """

    points: np.ndarray
    degree: int = 3

    def __post_init__(self):
        points = readonly(self.points, np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"curve points must be #P by 3, got shape {points.shape}")
        if self.degree not in (1, 3):
            raise ValueError(f"curve degree must be 1 or 3, got {self.degree}")
        if len(points) < self.degree + 1:
            raise ValueError(f"a degree-{self.degree} curve needs at least {self.degree + 1} points, got {len(points)}")
        object.__setattr__(self, "points", points)

    def with_points(self, points) -> "Curve":
        """The same kind of curve with new #P by 3 control ``points``."""
        points = readonly(points, np.float64)
        if points.shape != self.points.shape:
            raise ValueError(f"new curve points have shape {points.shape}, expected {self.points.shape}")
        curve = object.__new__(Curve)  # the degree and count were checked when this curve was made
        curve.__dict__.update(points=points, degree=self.degree)
        return curve

    def _estimated_nbytes(self, value_nbytes) -> int:
        """The cache's estimate of this curve's memory (its points, its degree)."""
        return 64 + self.points.nbytes + 112 + 64

    def __repr__(self):
        return f"Curve(degree {self.degree}, {len(self.points)} points)"


def sample_curve(curve: Curve, count: int = 64) -> np.ndarray:
    """#count by 3 points of ``curve`` at evenly spaced parameters in [0, 1] (for drawing and
    export), by de Boor's algorithm on the clamped uniform knots."""
    points = curve.points
    degree = curve.degree
    u = np.linspace(0.0, 1.0, int(count))
    spans = len(points) - degree
    knots = np.concatenate([np.zeros(degree), np.linspace(0.0, 1.0, spans + 1), np.ones(degree)])
    span = np.clip(np.floor(u * spans).astype(np.int64), 0, spans - 1) + degree  # knots[span] <= u < knots[span+1]
    d = np.stack([points[span - degree + j] for j in range(degree + 1)], axis=1)  # #count by degree+1 by 3
    for r in range(1, degree + 1):
        for j in range(degree, r - 1, -1):
            left = knots[span + j - degree]
            right = knots[span + 1 + j - r]
            alpha = np.where(right > left, (u - left) / np.where(right > left, right - left, 1.0), 0.0)
            d[:, j] = (1.0 - alpha)[:, None] * d[:, j - 1] + alpha[:, None] * d[:, j]
    return d[:, degree]
