"""Writing evaluated outputs to files, by file suffix, frame by frame.

The core writes OBJ itself; the node library (or a plugin) adds formats with
:func:`register_writer`. A writer is opened once for a run, receives each frame's outputs as
they are computed (:meth:`OutputWriter.write`), so a run never holds more than one frame, and
finishes with :meth:`OutputWriter.commit`, which puts every file in place by renaming
temporaries, or :meth:`OutputWriter.abort`, which removes what the run wrote and leaves files
of earlier runs as they were. Temporaries are hidden files beside their targets named
``.<name>.rigraph-<pid>-<random><suffix>``; :func:`remove_stale_temporaries` removes those of
processes that are gone (a run that was killed), and every writer calls it when it opens.
"""
from __future__ import annotations

import contextlib
import os
import re
import secrets
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .values import Mesh


class OutputWriter:
    """Base of writers: ``write(frame, outputs)`` per frame, then ``commit()`` or ``abort()``.

    ``outputs`` maps each rig output name to its value at ``frame``. Subclasses write to
    temporaries (:func:`temporary_beside`) and rename them in ``commit``; ``abort`` removes
    them. A writer is also a context manager: leaving the block by an exception aborts it.
    """

    def write(self, frame: float, outputs: Mapping[str, object]) -> None:
        raise NotImplementedError

    def commit(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        if kind is None:
            self.commit()
        else:
            self.abort()
        return False


#: ``factory(path, frames=..., fps=..., rig=...)`` returning an :class:`OutputWriter`; ``frames``
#: are the frames the run will write, in order, and ``rig`` the :class:`~rigraph.rig.Rig` (or
#: None), for exporters that read more than the outputs.
WriterFactory = Callable[..., OutputWriter]

_writers: dict[str, WriterFactory] = {}


def register_writer(suffixes, factory: WriterFactory) -> None:
    """Make ``rigraph run --out file.SUFFIX`` use ``factory`` for each of ``suffixes`` ('.usda'...)."""
    for suffix in ([suffixes] if isinstance(suffixes, str) else suffixes):
        _writers[suffix.lower()] = factory


def writer_for(path) -> WriterFactory:
    """The writer factory for ``path``'s suffix; ``ValueError`` naming the known ones otherwise."""
    suffix = Path(path).suffix.lower()
    try:
        return _writers[suffix]
    except KeyError:
        known = ", ".join(sorted(_writers)) or "none"
        raise ValueError(f"cannot write {str(path)!r}: unknown format {suffix!r} (known: {known})") from None


def writer_options(path) -> tuple[str, ...]:
    """The keyword options the writer of ``path``'s suffix takes (its factory's ``options``)."""
    return tuple(getattr(writer_for(path), "options", ()))


def open_writer(path, frames: Sequence[float], fps: float, rig=None, **options) -> OutputWriter:
    """An :class:`OutputWriter` for ``path`` (chosen by suffix). ``options`` are passed on to
    writers that declare them (``GltfWriter`` takes ``bake_targets``...); an option the writer
    does not take is a ``ValueError``."""
    factory = writer_for(path)
    unknown = sorted(set(options) - set(writer_options(path)))
    if unknown:
        raise ValueError(f"cannot write {str(path)!r} with {', '.join(unknown)}: the {Path(path).suffix} writer takes "
                         f"{', '.join(writer_options(path)) or 'no options'}")
    return factory(Path(path), frames=[float(f) for f in frames], fps=float(fps), rig=rig, **options)


def write_outputs(path, frames: Sequence[float], fps: float, outputs: Mapping[str, Sequence[object]],
                  rig=None) -> None:
    """Write already-evaluated outputs (name -> one value per frame) in one go."""
    frames = [float(f) for f in frames]
    with open_writer(path, frames, fps, rig) as writer:
        for index, frame in enumerate(frames):
            writer.write(frame, {name: values[index] for name, values in outputs.items()})


def check_output_path(path) -> None:
    """``ValueError`` saying why ``path`` cannot be written (its folder is a file, or cannot be
    made or written), before anything is computed."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"--out {str(path)!r} is a folder: give a file name")
    folder = path.parent
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"cannot write {str(path)!r}: {str(existing)!r} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        where = "its folder" if existing == folder else f"{str(existing)!r}, where its folder would be made,"
        raise ValueError(f"cannot write {str(path)!r}: {where} is not writable")


def writable_suffixes() -> list[str]:
    return sorted(_writers)


_TEMPORARY = re.compile(r"^\..*\.rigraph-(\d+)-[0-9a-f]{8}")


def temporary_beside(path) -> Path:
    """A new temporary path beside ``path`` (its folder is created), named so that
    :func:`remove_stale_temporaries` recognises it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.stem}.rigraph-{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove temporaries left in ``folder`` by rigraph processes that no longer run (a killed
    run), including what libraries wrote beside them; returns what was removed."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _TEMPORARY.match(name)
        if match is None or _process_alive(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(folder, name))
            removed.append(Path(folder) / name)
    return removed


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def publish(temporary, path) -> None:
    """Give ``temporary`` a normal file's mode and rename it to ``path`` (atomic on one file system)."""
    os.chmod(temporary, 0o666 & ~_umask())
    os.replace(temporary, path)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on error it is removed."""
    path = Path(path)
    temporary = temporary_beside(path)
    remove_stale_temporaries(path.parent)
    try:
        yield temporary
        publish(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_obj(path, mesh: Mesh, normals=None) -> None:
    """Write one mesh as a Wavefront OBJ, atomically: positions, texture coordinates (``vt``,
    from the ``st`` primvar, when the mesh has it), ``normals`` (#V by 3, ``vn``, when given)
    and triangles."""
    with atomic_path(path) as temporary:
        _write_obj_file(temporary, mesh, normals)


def _write_obj_file(path, mesh: Mesh, normals=None) -> None:
    st = mesh.primvars.get("st")
    st = None if st is None or np.shape(st) != (mesh.vertex_count, 2) else st
    corner = {(False, False): "%d", (True, False): "%d/%d", (False, True): "%d//%d",
              (True, True): "%d/%d/%d"}[st is not None, normals is not None]
    repeat = corner.count("%d")
    with open(path, "w", encoding="utf-8") as stream:
        stream.write(f"# rigraph {mesh.name}\n" if mesh.name else "# rigraph\n")
        np.savetxt(stream, mesh.points, fmt="v %.9g %.9g %.9g")
        if st is not None:
            np.savetxt(stream, st, fmt="vt %.9g %.9g")
        if normals is not None:
            np.savetxt(stream, normals, fmt="vn %.7g %.7g %.7g")
        np.savetxt(stream, np.repeat(mesh.faces + 1, repeat, axis=1), fmt=f"f {corner} {corner} {corner}")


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


class ObjSequenceWriter(OutputWriter):
    """One OBJ per frame and mesh output: ``body.####.obj`` (``body.0012.obj`` at frame 12);
    with several mesh outputs each gets its name inserted (``body.mesh.0012.obj``). Each frame
    is written to a temporary as it comes; ``commit`` renames them all into place.

    ``vt`` lines come from the ``st`` primvar. ``normals``, when given, makes ``vn`` lines:
    ``normals(rig, output name, frame, mesh)``, called once per mesh output with its first
    frame, returns a function of each frame's #V by 3 points giving its #V by 3 normals (the
    node library registers the writer with one, computed as :mod:`nodes.algo.normals` says)."""

    def __init__(self, path, frames, fps, rig=None, normals=None):
        self.rig = rig
        self.normals = normals
        self.frame_normals = {}
        self.pattern = str(path)
        if "#" not in Path(self.pattern).name and len(frames) > 1:
            raise ValueError(f"{self.pattern!r} names one file for {len(frames)} frames: put #### in it for the "
                             f"frame number")
        self.pending: list[tuple[Path, Path]] = []
        self.names = None
        remove_stale_temporaries(Path(self.pattern).parent)

    def write(self, frame, outputs):
        if self.names is None:
            self.names = [name for name, value in outputs.items() if isinstance(value, Mesh)]
            if not self.names:
                raise ValueError("the rig has no mesh output to write as OBJ")
        for name in self.names:
            target = frame_path(self.pattern if len(self.names) == 1 else _with_output_name(self.pattern, name), frame)
            temporary = temporary_beside(target)
            self.pending.append((temporary, target))
            mesh = outputs[name]
            if self.normals is not None and name not in self.frame_normals:
                self.frame_normals[name] = self.normals(self.rig, name, frame, mesh)
            normals = self.frame_normals[name](mesh.points) if self.normals is not None else None
            _write_obj_file(temporary, mesh, normals)

    def commit(self):
        for _, target in self.pending:
            if target.is_dir():
                self.abort()
                raise ValueError(f"cannot write {str(target)!r}: a folder of that name is in the way")
        try:
            while self.pending:
                temporary, target = self.pending[0]
                publish(temporary, target)
                self.pending.pop(0)
        finally:
            self.abort()

    def abort(self):
        for temporary, _ in self.pending:
            with contextlib.suppress(OSError):
                os.unlink(temporary)
        self.pending = []


def _with_output_name(pattern: str, name: str) -> str:
    path = Path(pattern)
    return str(path.with_name(f"{path.stem}.{name}{path.suffix}"))


register_writer(".obj", ObjSequenceWriter)
