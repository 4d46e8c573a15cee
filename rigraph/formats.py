"""Writing evaluated meshes to files, by file suffix.

The core writes OBJ itself; the node library (or a plugin) adds formats with
:func:`register_writer`. A writer receives every frame at once, so formats that hold an
animation (USD) write one file, and a writer must leave nothing half-written on failure:
write to a temporary file beside the target and rename it into place (see :func:`atomic_path`).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .values import Mesh

#: ``writer(path, frames, fps, outputs)`` where ``outputs`` maps each rig output name to the list
#: of its values, one per frame in ``frames``.
Writer = Callable[[Path, Sequence[float], float, Mapping[str, Sequence[object]]], None]

_writers: dict[str, Writer] = {}


def register_writer(suffixes, writer: Writer) -> None:
    """Make ``rigraph run --out file.SUFFIX`` use ``writer`` for each of ``suffixes`` ('.usda'...)."""
    for suffix in ([suffixes] if isinstance(suffixes, str) else suffixes):
        _writers[suffix.lower()] = writer


def writer_for(path) -> Writer:
    suffix = Path(path).suffix.lower()
    try:
        return _writers[suffix]
    except KeyError:
        known = ", ".join(sorted(_writers)) or "none"
        raise ValueError(f"cannot write {str(path)!r}: unknown format {suffix!r} (known: {known})") from None


def writable_suffixes() -> list[str]:
    return sorted(_writers)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on error it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp makes it private; give it a normal file's mode
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_obj(path, mesh: Mesh) -> None:
    """Write one mesh as a Wavefront OBJ (positions and triangles), atomically."""
    with atomic_path(path) as temporary:
        with open(temporary, "w", encoding="utf-8") as stream:
            stream.write(f"# rigraph {mesh.name}\n" if mesh.name else "# rigraph\n")
            np.savetxt(stream, mesh.points, fmt="v %.9g %.9g %.9g")
            np.savetxt(stream, mesh.faces + 1, fmt="f %d %d %d")


def frame_path(pattern: str, frame: float) -> Path:
    """``out/body.####.obj`` at frame 12 gives ``out/body.0012.obj`` (as many digits as #)."""
    start = pattern.find("#")
    if start < 0:
        return Path(pattern)
    end = start
    while end < len(pattern) and pattern[end] == "#":
        end += 1
    width = end - start
    number = int(frame) if float(frame).is_integer() else frame
    text = f"{number:0{width}d}" if isinstance(number, int) else f"{frame:0{width}.3f}"
    return Path(pattern[:start] + text + pattern[end:])


def _write_obj_frames(path, frames, fps, outputs):
    meshes = {name: values for name, values in outputs.items() if values and isinstance(values[0], Mesh)}
    if not meshes:
        raise ValueError("the rig has no mesh output to write as OBJ")
    pattern = str(path)
    if "#" not in pattern and len(frames) > 1:
        raise ValueError(f"{pattern!r} names one file for {len(frames)} frames: put #### in it for the frame number")
    written = []
    try:
        for name, values in meshes.items():
            target = pattern if len(meshes) == 1 else _with_output_name(pattern, name)
            for frame, mesh in zip(frames, values):
                written.append(frame_path(target, frame))
                write_obj(written[-1], mesh)
    except BaseException:
        for done in written:  # a sequence is whole or absent
            with contextlib.suppress(FileNotFoundError):
                os.unlink(done)
        raise


def _with_output_name(pattern: str, name: str) -> str:
    path = Path(pattern)
    return str(path.with_name(f"{path.stem}.{name}{path.suffix}"))


register_writer(".obj", _write_obj_frames)
