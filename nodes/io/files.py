"""Reading the files a rig names without trusting them: only regular files are opened (a folder,
a device such as ``/dev/zero``, a FIFO or a socket is refused before anything is read, and
opening never blocks), and a caller that knows how many bytes it needs reads no more.

Every problem raises the caller's error type (a ``ValueError`` subclass) with a message that
starts with the file's name.
"""
from __future__ import annotations

import os
import stat


def _kind_of(mode) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_regular(name: str, mode, error, kind: str) -> None:
    """Raise ``error`` unless ``mode`` (an ``st_mode``) is a regular file's."""
    if not stat.S_ISREG(mode):
        raise error(f"{name}: is {_kind_of(mode)}, not a {kind} file; give the path of a regular file")


def read_regular_file(path, error, kind: str, size: int | None = None) -> bytes:
    """The bytes of the regular file at ``path`` (a ``kind`` file, for messages).

    With ``size``, exactly the first ``size`` bytes: a file shorter than that is refused as
    truncated, and nothing beyond ``size`` is read."""
    name = os.fspath(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; it is refused just below.
        descriptor = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as problem:
        raise error(f"{name}: cannot open {kind} file: {problem.strerror or problem}") from None
    try:
        status = os.fstat(descriptor)
        check_regular(name, status.st_mode, error, kind)
    except BaseException:
        os.close(descriptor)
        raise
    with os.fdopen(descriptor, "rb", buffering=0) as handle:
        if size is not None and status.st_size < size:
            raise error(f"{name}: the {kind} file has {status.st_size} bytes but {size} are needed (truncated?)")
        wanted = status.st_size if size is None else size
        chunks, remaining = [], wanted
        try:
            while remaining > 0:
                chunk = handle.read(min(remaining, 1 << 24))
                if not chunk:
                    break
                chunks.append(chunk)
                remaining -= len(chunk)
        except OSError as problem:
            raise error(f"{name}: cannot read {kind} file: {problem.strerror or problem}") from None
    data = b"".join(chunks)
    if size is not None and len(data) < size:
        raise error(f"{name}: the {kind} file ended after {len(data)} bytes but {size} are needed (truncated?)")
    return data


def decode_text(data: bytes, name: str, error, kind: str, hint: str = "", errors: str = "strict") -> str:
    """``data`` as UTF-8 text (a leading byte-order mark dropped). A file holding a zero byte is
    refused as binary; with ``errors="strict"`` so is one that is not UTF-8, naming the first
    byte that is not text (``"replace"`` keeps going, for formats whose comments may be in
    another encoding)."""
    if b"\0" in data:
        offset = data.index(b"\0")
        raise error(f"{name}: not a text {kind} file (a zero byte at offset {offset}: binary data?){hint}")
    try:
        return data.decode("utf-8-sig", errors=errors)
    except UnicodeDecodeError as problem:
        byte = data[problem.start]
        raise error(f"{name}: not a text {kind} file (byte 0x{byte:02x} at offset {problem.start} is not "
                    f"UTF-8 text){hint}") from None
