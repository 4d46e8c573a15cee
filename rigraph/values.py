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
    """A read-only view of ``array`` (copied only when the dtype must change).

    A non-writeable array passed in is returned as it is, so values can share memory safely.
    """
    result = np.asarray(array, dtype=dtype)
    if result.flags.writeable:
        if result is array:  # leave the caller's array as it was
            result = result.view()
        result.flags.writeable = False
    return result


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
        return Mesh(points, self.faces, self.primvars, self.name, self.metadata)

    def with_primvars(self, **primvars) -> "Mesh":
        """The same mesh with ``primvars`` added (or replaced)."""
        merged = dict(self.primvars)
        merged.update(primvars)
        return Mesh(self.points, self.faces, merged, self.name, self.metadata)

    def with_metadata(self, **metadata) -> "Mesh":
        """The same mesh with ``metadata`` entries added (or replaced)."""
        return Mesh(self.points, self.faces, self.primvars, self.name, {**self.metadata, **metadata})

    def bounding_box_diagonal(self) -> float:
        if len(self.points) == 0:
            return 0.0
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def __repr__(self):
        return f"Mesh({self.name!r}, {len(self.points)} points, {len(self.faces)} faces)"
