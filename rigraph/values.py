"""Immutable values passed between nodes.

Every array a value holds is read-only: a node never edits its inputs, it builds a new value
with ``with_points(...)`` and friends. The core only knows :class:`Mesh` (deformers are part of
the core); the node library defines its own value types the same way.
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
    """

    points: np.ndarray
    faces: np.ndarray
    primvars: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = ""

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

    @property
    def vertex_count(self) -> int:
        return len(self.points)

    def with_points(self, points) -> "Mesh":
        """The same mesh (faces, primvars, name) with new #V by 3 ``points``."""
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise ValueError(
                f"mesh {self.name!r}: new points have shape {points.shape}, expected {self.points.shape}"
            )
        return Mesh(points, self.faces, self.primvars, self.name)

    def with_primvars(self, **primvars) -> "Mesh":
        """The same mesh with ``primvars`` added (or replaced)."""
        merged = dict(self.primvars)
        merged.update(primvars)
        return Mesh(self.points, self.faces, merged, self.name)

    def bounding_box_diagonal(self) -> float:
        if len(self.points) == 0:
            return 0.0
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def __repr__(self):
        return f"Mesh({self.name!r}, {len(self.points)} points, {len(self.faces)} faces)"
