"""Content hashes: what the engine's cache keys are made of.

A value's digest depends on its content only, never on object identity: two equal meshes hash
alike, and writing to an array after hashing cannot make a stale key valid again (values handed
to the engine are immutable, see :mod:`rigraph.values`). Digests are 16-byte BLAKE2b, stable
across processes and machines, so they also key the persistent cache.

- :func:`value_digest`: numbers, strings, lists, dicts, numpy arrays, frozen dataclasses (the
  node library's values: meshes, curves, bindings...) and :class:`~rigraph.animation.Animated`.
- :func:`file_digest`: a file's bytes (re-read only when its size, modification time or inode
  change).
- :func:`code_digest`: the source of the package that defines a node type, so that a developer
  who edits a node's math without bumping its ``version`` never reads a stale cached result.
"""
from __future__ import annotations

import collections
import dataclasses
import hashlib
import os
import pickle
import re
import struct
import sys
import threading
import warnings
from pathlib import Path

import numpy as np

from .animation import Animated

DIGEST_SIZE = 16


def digest(*parts: bytes) -> bytes:
    """The digest of byte strings (their lengths are hashed too, so parts cannot run together)."""
    hasher = hashlib.blake2b(digest_size=DIGEST_SIZE)
    for part in parts:
        hasher.update(struct.pack("<Q", len(part)))
        hasher.update(part)
    return hasher.digest()


def value_digest(value) -> bytes:
    """The digest of a value by content; ``TypeError`` naming the type when it cannot be hashed."""
    hasher = hashlib.blake2b(digest_size=DIGEST_SIZE)
    _feed(hasher, value, 0)
    return hasher.digest()


def _feed(hasher, value, depth):
    if depth > 64:
        raise TypeError("a value nested more than 64 levels deep cannot be hashed")
    update = hasher.update
    if value is None:
        update(b"N")
    elif value is True or value is False:
        update(b"T" if value else b"F")
    elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        text = str(int(value)).encode()
        update(b"i%d:" % len(text) + text)
    elif isinstance(value, (float, np.floating)):
        update(b"f" + struct.pack("<d", float(value)))
    elif isinstance(value, str):
        data = value.encode("utf-8", "surrogatepass")
        update(b"s%d:" % len(data) + data)
    elif isinstance(value, bytes):
        update(b"b%d:" % len(value) + value)
    elif isinstance(value, np.ndarray):
        if value.dtype == object:
            update(b"O%d:" % value.size)
            for item in value.ravel():
                _feed(hasher, item, depth + 1)
            return
        array = np.ascontiguousarray(value)
        kind = array.dtype.descr if array.dtype.fields else array.dtype.str  # field names of a record array
        header = f"{kind}{array.shape}".encode()
        update(b"a%d:" % len(header) + header)
        update(array.view(np.uint8).data if array.size else b"")
    elif isinstance(value, (list, tuple)):
        update(b"l" if isinstance(value, list) else b"t")
        update(b"%d:" % len(value))
        for item in value:
            _feed(hasher, item, depth + 1)
    elif isinstance(value, (dict,)) or _is_mapping(value):
        items = list(value.items())
        update(b"d%d:" % len(items))
        for key, item in sorted(items, key=lambda pair: repr(pair[0])):
            _feed(hasher, key, depth + 1)
            _feed(hasher, item, depth + 1)
    elif isinstance(value, Animated):
        update(b"Ai" if value.integer else b"Af")
        _feed(hasher, value.interpolation, depth + 1)
        _feed(hasher, value.frames, depth + 1)
        _feed(hasher, value.values, depth + 1)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        _feed(hasher, f"{cls.__module__}.{cls.__qualname__}", depth + 1)
        for field in dataclasses.fields(value):
            _feed(hasher, field.name, depth + 1)
            _feed(hasher, getattr(value, field.name), depth + 1)
    elif isinstance(value, (set, frozenset)):
        update(b"S%d:" % len(value))
        for item in sorted(value, key=repr):
            _feed(hasher, item, depth + 1)
    else:
        cls = type(value)
        try:
            data = pickle.dumps(value, protocol=5)
        except Exception:
            raise TypeError(f"a {cls.__module__}.{cls.__qualname__} value cannot be hashed by content "
                            f"(make it a frozen dataclass of arrays and plain values)") from None
        update(b"p%d:" % len(data) + data)


def _is_mapping(value) -> bool:
    from collections.abc import Mapping

    return isinstance(value, Mapping)


_file_digests: dict[str, tuple[tuple, bytes]] = {}
_file_lock = threading.Lock()

#: Bytes read at a time while hashing a file.
_CHUNK = 1 << 20


def file_signature(path: str) -> tuple | None:
    """(size, modification time, inode) of ``path``, or None when it cannot be stat-ed."""
    try:
        stat = os.stat(path)
    except OSError:
        return None
    return (stat.st_size, stat.st_mtime_ns, stat.st_ino, stat.st_dev)


def file_digest(path: str) -> bytes:
    """The digest of ``path``'s bytes (a missing or unreadable file has its own digest, so the
    reading node is computed and reports the problem). A :class:`FolderListing`'s digest is
    that of the names it lists."""
    if isinstance(path, FolderListing):
        return digest(b"listing", path.encode("utf-8", "surrogatepass"), path.pattern.encode(),
                      *(name.encode("utf-8", "surrogatepass") for name in path.names()))
    path = os.fspath(path)
    signature = file_signature(path)
    if signature is None:
        return digest(b"missing-file", path.encode("utf-8", "surrogatepass"))
    with _file_lock:
        known = _file_digests.get(path)
        if known is not None and known[0] == signature:
            return known[1]
    hasher = hashlib.blake2b(digest_size=DIGEST_SIZE)
    try:
        if not os.path.isfile(path):
            return digest(b"not-a-file", path.encode("utf-8", "surrogatepass"), repr(signature).encode())
        with open(path, "rb") as stream:
            while True:
                chunk = stream.read(_CHUNK)
                if not chunk:
                    break
                hasher.update(chunk)
    except OSError:
        return digest(b"unreadable-file", path.encode("utf-8", "surrogatepass"), repr(signature).encode())
    result = hasher.digest()
    with _file_lock:
        _file_digests[path] = (signature, result)
    return result


#: suffix -> function(path) -> the other files a file of that kind reads (a .gltf's buffers, a
#: USD layer's sublayers and references), registered by the node library.
_companions: dict = {}


def register_file_dependencies(suffixes, find) -> None:
    """Make the hash of a file plug naming a ``suffixes`` file cover the files ``find(path)``
    lists too (paths, relative ones to the working folder; missing ones are hashed as missing),
    so editing one of them misses. A :class:`SearchedName` in the list is a file its reader
    looks for in several folders."""
    for suffix in ([suffixes] if isinstance(suffixes, str) else suffixes):
        _companions[suffix.lower()] = find


class SearchedName(str):
    """A relative file name that a reader looks for in the folders ``before``, the working
    folder, beside the file the plug names, then the folders ``after``, taking the first where
    it exists (a USD search-path asset, which Ar's default resolver looks up so). Its hash
    covers each place up to and including that one, so that creating the file in an earlier
    place misses too."""

    before: tuple = ()
    after: tuple = ()

    def __new__(cls, name, before=(), after=()):
        searched = super().__new__(cls, name)
        searched.before, searched.after = tuple(before), tuple(after)
        return searched

    def __reduce__(self):
        return (SearchedName, (str(self), self.before, self.after))


class FolderListing(str):
    """A folder of which a reader reads the files whose whole names match ``pattern`` (a
    regular expression): a USD clip template's frames. Its hash is those names (other files in
    the folder change nothing); the folder's signature tells the engine when to look again. A
    relative one is looked for in every place :class:`SearchedName` names (each clip is found
    on its own, in the first of them that holds it), and each name listed is a companion file
    too."""

    pattern: str = ""
    before: tuple = ()
    after: tuple = ()

    def __new__(cls, folder, pattern, before=(), after=()):
        listing = super().__new__(cls, folder)
        listing.pattern = pattern
        listing.before, listing.after = tuple(before), tuple(after)
        return listing

    def __reduce__(self):
        return (FolderListing, (str(self), self.pattern, self.before, self.after))

    def _identity(self):
        return (str(self), self.pattern, self.before, self.after)

    def __eq__(self, other):  # (two templates in one folder are two listings)
        return isinstance(other, FolderListing) and self._identity() == other._identity()

    def __ne__(self, other):
        return not self == other

    def __hash__(self):
        return hash(("listing",) + self._identity())

    def at(self, folder: str) -> "FolderListing":
        return FolderListing(folder, self.pattern)

    def names(self) -> list[str]:
        """The matching names in the folder now, sorted (none where it is not a folder)."""
        matcher = re.compile(self.pattern)
        try:
            return sorted(entry for entry in os.listdir(self) if matcher.fullmatch(entry))
        except OSError:
            return []


#: Most files one file plug's hash covers (a clip template's folder can hold a cache of
#: thousands); past it the rest are not watched, and a warning says so.
MAX_COMPANIONS = 100_000


def _places(name, beside: str) -> list[str]:
    """Where a :class:`SearchedName` or :class:`FolderListing` ``name`` is looked for, in order:
    its ``before`` folders, the working folder, ``beside`` (the folder of the file the plug
    names), its ``after`` folders; only itself when it is absolute."""
    if os.path.isabs(name):
        return [str(name)]
    return [os.path.join(folder, name) if folder else str(name) for folder in (*name.before, "", beside, *name.after)]


def file_and_companions(path: str, read_at: dict | None = None) -> list[str]:
    """``path`` and, recursively, the files it reads (see :func:`register_file_dependencies`).
    ``read_at``, when given, receives each file's signature taken just before its finder read it,
    and each folder listing's names as listed (a file saved since, or a clip written, lists
    other companions than the files hold now)."""
    path = os.fspath(path)
    beside = os.path.dirname(os.path.abspath(path))
    found: dict[str, None] = {}
    queue = collections.deque([path])
    while queue:
        current = queue.popleft()
        if current in found:
            continue
        if len(found) == MAX_COMPANIONS:
            warnings.warn(f"{path}: it reads more than {MAX_COMPANIONS} files; edits to the others are not noticed",
                          stacklevel=2)
            break
        found[current] = None
        find = _companions.get(os.path.splitext(current)[1].lower())
        if find is not None and os.path.isfile(current):
            if read_at is not None:
                read_at[current] = file_signature(current)
            try:
                for companion in find(current):
                    if isinstance(companion, FolderListing):
                        taken, looked = set(), set()
                        for place in _places(companion, beside):  # (each clip is looked for on its own)
                            if os.path.abspath(place) in looked:
                                continue  # (the working folder is the layer's, say)
                            looked.add(os.path.abspath(place))
                            listing = companion.at(place)
                            queue.append(listing)
                            names = listing.names()
                            if read_at is not None:  # (a clip written since: listed again)
                                read_at[listing] = names
                            for name in names:
                                if name not in taken:  # (found in an earlier place: read from there)
                                    taken.add(name)
                                    queue.append(os.path.join(place, name))
                    elif isinstance(companion, SearchedName):
                        for place in _places(companion, beside):
                            queue.append(place)
                            if os.path.isfile(place):
                                break
                    else:
                        queue.append(os.fspath(companion))
            except Exception:  # an unreadable file: its reader reports it; its bytes are hashed
                pass
    return list(found)


_code_digests: dict[str, bytes] = {}


def code_digest(cls) -> bytes:
    """The digest of the source files of the top-level package that defines ``cls``, and of
    rigraph's own (computed once per process). A class defined outside a file (a notebook,
    ``python -c``) gets a digest of this process alone, so its results are never read back by
    another process."""
    return digest(_package_digest(cls.__module__.split(".", 1)[0]), _package_digest("rigraph"))


_PROCESS = os.urandom(16)


def _package_digest(package: str) -> bytes:
    known = _code_digests.get(package)
    if known is not None:
        return known
    module = sys.modules.get(package)
    location = getattr(module, "__file__", None)
    if not location:
        result = _code_digests[package] = digest(b"no-source", package.encode(), _PROCESS)
        return result
    location = Path(location)
    root = location.parent
    files = sorted(root.rglob("*.py")) if location.name == "__init__.py" else [location]
    hasher = hashlib.blake2b(digest_size=DIGEST_SIZE)
    hasher.update(package.encode())
    for path in files:
        try:
            data = path.read_bytes()
        except OSError:
            continue
        hasher.update(str(path.relative_to(root)).encode())
        hasher.update(struct.pack("<Q", len(data)))
        hasher.update(data)
    result = _code_digests[package] = hasher.digest()
    return result
