"""Wavefront OBJ reading (writing is :func:`rigraph.formats.write_obj`; the node library
registers the core's OBJ sequence writer with per-frame normals, :func:`obj_sequence_writer`).

Positions (``v``) and faces (``f``) only: polygons are fan-triangulated; corners may be written
``i``, ``i/t``, ``i//n`` or ``i/t/n`` and indices may be negative (relative to the last vertex
read). Texture coordinates, normals, groups and materials are ignored.
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from rigraph.formats import ObjSequenceWriter
from rigraph.values import Mesh

from ..algo.normals import mesh_normals
from .character import bind_mesh
from .files import decode_text, read_regular_file


class ObjError(ValueError):
    """An OBJ file that cannot be read; the message names the file and line."""


def read_obj(path) -> Mesh:
    """The triangle mesh in the OBJ file at ``path`` (named after the file)."""
    path = Path(path)
    # Comments and group names may be in another encoding than UTF-8: decoded leniently, but a
    # file with zero bytes (binary) is refused.
    text = decode_text(read_regular_file(path, ObjError, "OBJ"), str(path), ObjError, "OBJ", errors="replace")
    points: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        where = f"{path}:{number}"
        if fields[0] == "v":
            try:
                point = [float(x) for x in fields[1:4]]
            except ValueError:
                bad = next(x for x in fields[1:4] if not _is_number(x))
                raise ObjError(f"{where}: bad vertex {_quote(line)}: {bad!r} is not a number") from None
            if len(point) != 3:
                raise ObjError(f"{where}: a vertex needs 3 coordinates: {_quote(line)}")
            if not all(np.isfinite(point)):
                raise ObjError(f"{where}: non-finite vertex {_quote(line)}; coordinates must be finite numbers")
            points.append(point)
        elif fields[0] == "f":
            corners = []
            for corner in fields[1:]:
                try:
                    index = int(corner.split("/", 1)[0])
                except ValueError:
                    raise ObjError(f"{where}: bad face corner {_quote(corner)}: a corner is a vertex number, "
                                   f"written i, i/t, i//n or i/t/n") from None
                resolved = index - 1 if index > 0 else len(points) + index
                if index == 0 or not 0 <= resolved < len(points):
                    raise ObjError(f"{where}: face index {index} out of range ({len(points)} vertices so far)")
                corners.append(resolved)
            if len(corners) < 3:
                raise ObjError(f"{where}: a face needs at least 3 corners, got {len(corners)}: {_quote(line)}")
            faces.extend((corners[0], corners[k], corners[k + 1]) for k in range(1, len(corners) - 1))
    if not points:
        raise ObjError(f"{path}: no vertices")
    return Mesh(np.array(points, dtype=np.float64), np.array(faces, dtype=np.int64).reshape(-1, 3), name=path.stem)


def _obj_normals(rig, name, frame, mesh):
    return mesh_normals(bind_mesh(rig, name, mesh, frame))


#: The core's OBJ sequence writer with per-frame normals (``vn``) as :mod:`nodes.algo.normals`
#: computes them, welded on each output's bind mesh.
obj_sequence_writer = partial(ObjSequenceWriter, normals=_obj_normals)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _quote(text: str, limit: int = 80) -> str:
    """``text`` stripped and quoted for a message, cut to ``limit`` characters."""
    text = text.strip()
    return repr(text if len(text) <= limit else text[:limit] + "...")
