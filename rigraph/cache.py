"""The engine's caches: one bounded in-memory cache keyed by hash, and a persistent bind cache.

**Memory.** Every computed output (and every bind-time entry a node stores through
``i.memo``) lives in one :class:`MemoryCache` per graph, keyed by its hash, with a byte budget;
per-frame values leave before bind-time ones (which they may fill at most a quarter of), those
played once first (see :class:`MemoryCache`), then the least recently used. The budget defaults
to ``DEFAULT_MEMORY`` (1 GiB), is set per graph (``Graph(cache_bytes=...)``,
``rigraph.load(path, cache_bytes=...)``) or for every graph of a process by the environment
variable ``RIGRAPH_CACHE_MEMORY`` (bytes, or with a unit: ``512MB``, ``2GiB``). Sizes are estimated from the arrays a value holds.

**Disk.** Outputs whose hash does not depend on the frame (bind-time work) and that took at
least ``PERSIST_SECONDS`` to compute are also written to a :class:`DiskCache`, so a new process
evaluating an unchanged rig reads them instead of recomputing. Its folder is ``RIGRAPH_CACHE``,
by default the user's cache folder (``$XDG_CACHE_HOME/rigraph`` or ``~/.cache/rigraph``);
``RIGRAPH_CACHE=off`` (or ``--no-cache`` on the command line) turns it off. Entries are pickles
with a header and a checksum, written to a temporary and renamed into place, so concurrent
processes share the folder safely and a truncated or corrupt entry is ignored (and rewritten).
The folder is kept under ``RIGRAPH_CACHE_DISK`` bytes (default 4 GiB), oldest entries removed
first. Entries are pickles: point ``RIGRAPH_CACHE`` only at a folder you own.
"""
from __future__ import annotations

import os
import pickle
import re
import secrets
import struct
import sys
import threading
import time
import types
import warnings
import zlib
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path

import numpy as np

DEFAULT_MEMORY = 1 << 30
DEFAULT_DISK = 4 << 30
#: Bind-time outputs that took at least this long to compute are written to the disk cache.
PERSIST_SECONDS = 0.02

MISSING = object()

#: The recent pool's default budget: about what a core's own cache holds, so that the memory a
#: played frame gives back is still there when the next frame writes into it. Measured in
#: alternating blocks once meshes made by with_points were estimated without their shared
#: faces: the 100k-vertex LBS frame took 1.11 to 1.15 ms serial with 8 MiB against 0.90 to
#: 0.94 with 1 to 4 MiB (0.66 to 0.71 against 0.61 to 0.68 threaded), the limb 2.32 against
#: 2.09 ms in one run and no difference in two others.
RECENT_BYTES = 2 << 20

#: Bytes counted for each cache entry besides its value (the key, the bookkeeping).
ENTRY_OVERHEAD = 200

_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "kib": 1 << 10, "m": 1e6, "mb": 1e6, "mib": 1 << 20,
          "g": 1e9, "gb": 1e9, "gib": 1 << 30, "t": 1e12, "tb": 1e12, "tib": 1 << 40}


def parse_bytes(text: str, what: str) -> int:
    """``"512MB"`` -> 512000000; ``ValueError`` naming ``what`` (the variable) otherwise."""
    match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([a-zA-Z]*)\s*", str(text))
    if not match or match.group(2).lower() not in _UNITS:
        raise ValueError(f"{what}={text!r}: give a number of bytes, optionally with a unit (512MB, 2GiB)")
    return int(float(match.group(1)) * _UNITS[match.group(2).lower()])


def memory_budget(requested: int | None = None) -> int:
    """The in-memory budget: ``requested``, else ``RIGRAPH_CACHE_MEMORY``, else the default."""
    if requested is not None:
        return int(requested)
    text = os.environ.get("RIGRAPH_CACHE_MEMORY")
    return parse_bytes(text, "RIGRAPH_CACHE_MEMORY") if text else DEFAULT_MEMORY


_SCALAR_TYPES = frozenset((bool, int, float, type(None), np.float64, np.int64))


def value_nbytes(value, depth: int = 0) -> int:
    """An estimate of the memory a value holds (its arrays' bytes, plus a little per object)."""
    if type(value) in _SCALAR_TYPES:
        return 64
    if isinstance(value, np.ndarray):
        return value.nbytes + 112
    estimate = getattr(type(value), "_estimated_nbytes", None)  # the core's meshes and curves: fast
    if estimate is not None:
        return estimate(value, value_nbytes)
    if depth > 4 or value is None or isinstance(value, (bool, int, float, str, bytes)):
        return 64 if not isinstance(value, (str, bytes)) else 64 + len(value)
    if isinstance(value, (list, tuple)):
        if value and set(map(type, value)) == {str}:  # names (a pose's, a skeleton's): no recursion
            return 64 + 64 * len(value) + sum(map(len, value))
        if len(value) > 64:
            return 64 + sum(value_nbytes(v, depth + 1) for v in value[:64]) * len(value) // 64
        return 64 + sum(value_nbytes(v, depth + 1) for v in value)
    if isinstance(value, Mapping):  # dicts, and the read-only views of primvars
        return 64 + sum(value_nbytes(v, depth + 1) for v in value.values())
    fields = getattr(type(value), "__dataclass_fields__", None)
    if fields is not None:
        return 64 + sum(value_nbytes(getattr(value, name, None), depth + 1) for name in fields)
    state = getattr(value, "__dict__", None)
    if state is not None:
        return 64 + sum(value_nbytes(v, depth + 1) for v in state.values())
    nbytes = getattr(value, "nbytes", None)  # scipy sparse matrices and friends
    if isinstance(nbytes, int):
        return nbytes
    data = getattr(value, "data", None)
    if isinstance(data, np.ndarray):
        return data.nbytes + 112
    return sys.getsizeof(value)


class MemoryCache:
    """A thread-safe map of hash -> value within a byte budget (bind-time values least recently
    used out first; per-frame values as below).

    Per-frame values (keys ``(hash, frame)`` with a frame) and bind-time values (``(hash,
    None)``) are kept apart: per-frame values may take at most ``frame_budget`` bytes (default a
    quarter of the budget) and leave first when the budget is exceeded, so playing a long clip
    never pushes out what was bound once.

    Per-frame values are admitted in two steps (the 2Q policy of Johnson and Shasha, as the
    page caches of operating systems do it). Each new one enters the *recent* pool, of
    ``recent_budget`` bytes (default ``RECENT_BYTES``, at most an eighth of the frame budget):
    played once, frames pass through it, and the memory of the values that leave is reused by
    the next frames while it is still in the processor's cache. Writing each frame into memory
    last touched many frames ago costs a read of the memory before each write and a write-back:
    measured in alternating blocks, a 100k-vertex LBS ``Rig.evaluate`` took 0.97 ms a frame that
    way against 0.73 ms (1.68 against 1.32 on one thread), and the limb's frame
    (benchmarks/bench_frame.py) took 0.2 to 0.3 ms more.

    The keys of the last ``GHOSTS`` values that a pull asked for (not its intermediates, put
    ``transient``) and that left the recent pool are remembered: such a value asked for again
    after it left (scrubbing back, a second pass of a loop) is computed once more and then kept
    in the *frames* pool (least recently used out first), with the frames around it. The keys
    remembered stand for at most the frame budget's bytes, so a loop of more frames than that
    never promotes values it could not keep. A hit in the recent pool does not promote a value:
    the pulls of one frame read each other's values, which says nothing of later use.

    The recent budget counts the frames before the one put last (the frame of the pull under
    way, which a pull says with ``begin``; values of other frames it puts on the way count as
    older), whose values stay as long as the frame budget allows (so an edit of a 1M-vertex
    stack's last deformer at the frame just pulled finds its input). Under that budget's
    pressure the older recent values leave first; then that frame's intermediates, the oldest
    first, while it takes more than a quarter of the frame budget; then the kept frames; then
    the rest of that frame (see ``_evict``).
    """

    #: At most this many keys of values that left the recent pool are remembered (about 220
    #: bytes of memory each, up to about 7 MiB a graph outside the budget), standing for at most
    #: the frame budget's bytes.
    GHOSTS = 32768

    def __init__(self, budget: int | None = None, frame_budget: int | None = None,
                 recent_budget: int | None = None):
        self.budget = memory_budget(budget)
        self.frame_budget = self.budget // 4 if frame_budget is None else min(int(frame_budget), self.budget)
        self.recent_budget = (min(RECENT_BYTES, self.frame_budget // 8) if recent_budget is None
                              else min(int(recent_budget), self.frame_budget))
        self._pools = (OrderedDict(), OrderedDict(), OrderedDict())  # bind-time, frames, recent
        self._ghosts = OrderedDict()  # keys that left the recent pool -> their sizes, oldest first
        self._ghost_bytes = 0
        # The frame of the per-frame value put last, a number that changes with it (recent
        # entries are (value, size, asked, generation)), and the bytes of that frame's recent
        # entries, which the recent budget does not count.
        self._newest, self._generation, self._newest_bytes = None, 0, 0
        # Per thread: (the frame of the pull under way, which clear() it began after), once
        # pulls say it (begin); another thread's pulls say nothing of this thread's.
        self._pulls, self._clears = threading.local(), 0
        self._newest_intermediates = OrderedDict()  # that frame's recent transient keys, oldest first
        self._warned_too_big = False
        self._bytes = [0, 0, 0]
        self._lock = threading.Lock()

    @staticmethod
    def _pool_of(key) -> int:
        return 1 if type(key) is tuple and len(key) == 2 and key[1] is not None else 0

    def get(self, key):
        # Lock-free: each OrderedDict operation is atomic; a concurrent eviction between the two
        # only means the entry was not refreshed.
        which = self._pool_of(key)
        pool = self._pools[which]
        entry = pool.get(key)
        if entry is None and which:
            pool = self._pools[2]
            entry = pool.get(key)
        if entry is None:
            return MISSING
        try:
            pool.move_to_end(key)
        except KeyError:
            pass
        return entry[0]

    def put(self, key, value, nbytes: int | None = None, transient: bool = False) -> None:
        """Keep ``value`` under ``key``. ``transient``: a per-frame value computed on the way to
        what a pull was asked for (it is not remembered when it leaves the recent pool)."""
        size = (value_nbytes(value) if nbytes is None else nbytes) + ENTRY_OVERHEAD
        which = self._pool_of(key)
        # (a per-frame value bigger than the frame budget is not kept at all)
        if size > (self.budget, self.frame_budget)[which]:
            if not which and not self._warned_too_big:
                self._warned_too_big = True
                warnings.warn(f"a bind-time value of {size / 2**20:.0f} MiB does not fit the cache's "
                              f"{self.budget / 2**20:.0f} MiB: it is computed again each time it is needed; raise "
                              f"RIGRAPH_CACHE_MEMORY (or cache_bytes)", stacklevel=3)
            return
        with self._lock:
            pools, counts = self._pools, self._bytes
            generation = self._generation
            if which:
                if key[1] != self._newest:
                    pulled = getattr(self._pulls, "frame", None)
                    if pulled is not None and pulled[1] == self._clears and key[1] != pulled[0]:
                        # another frame's value, on the way to the pull's
                        generation -= 1
                    else:
                        self._start_frame(key[1])
                        generation = self._generation
                ghost = self._ghosts.pop(key, None)
                if ghost is not None:
                    self._ghost_bytes -= ghost
                elif key not in pools[1]:
                    which = 2
            for other in ((0,) if which == 0 else (1, 2)):  # one entry per key
                if key in pools[other]:
                    self._drop(other, key)
            self._insert(key, (value, size) if which != 2 else (value, size, not transient, generation))
            if not which:
                kept = getattr(type(value), "_kept_bind_time", None)  # (a mesh: see Mesh._estimated_nbytes)
                if kept is not None:
                    kept(value)
            if (counts[2] - self._newest_bytes > self.recent_budget or counts[1] + counts[2] > self.frame_budget
                    or counts[0] + counts[1] + counts[2] > self.budget):
                self._evict(key)

    def begin(self, frame: float) -> None:
        """A pull at ``frame`` starts. Its first per-frame value makes ``frame`` the frame put
        last; values of other frames it puts (a stateful node stepping from its checkpoint to
        the pull's frame) count as older, leaving the frame's own values the frame they belong
        to. A pull that puts nothing of its frame (a bind-time plug pulled, every value a hit)
        leaves the frame put last as it was. Without a ``begin`` (a cache used directly), the
        frame of each per-frame value put is the frame put last."""
        self._pulls.frame = (frame, self._clears)

    def _start_frame(self, frame) -> None:
        """``frame`` becomes the frame put last (under the lock): the values put before count
        as older."""
        self._newest, self._generation, self._newest_bytes = frame, self._generation + 1, 0
        self._newest_intermediates.clear()

    def keep(self, key) -> None:
        """Note that per-frame ``key`` was asked for: when it leaves the recent pool its key is
        remembered, and put again it is kept with the frames."""
        entry = self._pools[2].get(key)
        if entry is None or entry[2]:
            return
        with self._lock:
            entry = self._pools[2].get(key)
            if entry is not None:
                self._pools[2][key] = (entry[0], entry[1], True, entry[3])
                self._newest_intermediates.pop(key, None)

    def discard(self, key) -> None:
        """Forget ``key`` (bind-time or per-frame), if it is there."""
        with self._lock:
            for which in ((1, 2) if self._pool_of(key) else (0,)):
                self._drop(which, key)
            ghost = self._ghosts.pop(key, None)
            if ghost is not None:
                self._ghost_bytes -= ghost

    def take(self, key):
        """Remove per-frame ``key`` and return its entry as stored (value and size first), or
        None when it is not there (for :func:`rigraph.graph.working_points`: a value whose memory
        a deformer writes into must be in no pool, so no later ``get`` can hand it out). Give it
        back with :meth:`restore`."""
        with self._lock:
            for which in (1, 2):
                entry = self._drop(which, key)
                if entry is not None:
                    return entry
        return None

    def restore(self, key, entry) -> None:
        """Put back an entry :meth:`take` returned, into the pool it came from, as it was (a
        recent value of the frame put last counts with that frame, whatever was put since)."""
        with self._lock:
            for which in (1, 2):
                if key in self._pools[which]:
                    self._drop(which, key)
            ghost = self._ghosts.pop(key, None)  # (put again and left since)
            if ghost is not None:
                self._ghost_bytes -= ghost
            if len(entry) == 4:
                entry = entry[:3] + (self._generation if key[1] == self._newest else min(entry[3], self._generation - 1),)
            self._insert(key, entry)
            self._evict(key)

    def _insert(self, key, entry) -> None:
        which = self._pool_of(key) if len(entry) == 2 else 2
        self._pools[which][key] = entry
        self._bytes[which] += entry[1]
        if which == 2 and entry[3] == self._generation:
            self._newest_bytes += entry[1]
            if not entry[2]:
                self._newest_intermediates[key] = None

    def _drop(self, which: int, key):
        """Remove ``key`` from pool ``which`` (under the lock), keeping the counts; its entry or None."""
        entry = self._pools[which].pop(key, None)
        if entry is not None:
            self._bytes[which] -= entry[1]
            if which == 2 and entry[3] == self._generation:
                self._newest_bytes -= entry[1]
                self._newest_intermediates.pop(key, None)
        return entry

    def _remember(self, key, size: int) -> None:
        ghosts = self._ghosts
        ghosts[key] = size
        self._ghost_bytes += size
        while len(ghosts) > self.GHOSTS or self._ghost_bytes > self.frame_budget:
            self._ghost_bytes -= ghosts.popitem(last=False)[1]

    def _drop_first(self, which: int, wanted) -> bool:
        """Drop the first entry of pool ``which`` for which ``wanted(key, entry)`` holds (those
        met before it move last); a value a pull asked for that leaves the recent pool is
        remembered. False when there is none. (popitem and a store are atomic; get's
        move_to_end is not locked, so the pools are never iterated.)"""
        pool = self._pools[which]
        for _ in range(len(pool)):
            key, entry = pool.popitem(last=False)
            if not wanted(key, entry):
                pool[key] = entry
                continue
            self._bytes[which] -= entry[1]
            if which == 2:
                if entry[3] == self._generation:
                    self._newest_bytes -= entry[1]
                    self._newest_intermediates.pop(key, None)
                if entry[2]:
                    self._remember(key, entry[1])
            return True
        return False

    def _drop_newest_intermediate(self, spare: int = 0) -> bool:
        """Drop the oldest intermediate of the frame put last; False when it has none left, or
        when that frame's values take at most ``spare`` bytes."""
        if not self._newest_intermediates or self._newest_bytes <= spare:
            return False
        key, _ = self._newest_intermediates.popitem(last=False)
        entry = self._pools[2].pop(key)
        self._bytes[2] -= entry[1]
        self._newest_bytes -= entry[1]
        return True

    def _evict(self, kept) -> None:
        """Make room after ``kept`` was put or restored.

        The recent budget counts the frames before the one put last: that frame's values (a
        stack's intermediates with what was asked for: the pull held them anyway, and an edit at
        that frame finds them) stay as long as the frame budget allows. Under its pressure leave,
        in turn: the older recent values; that frame's intermediates, the oldest first, while the
        frame takes more than a quarter of the frame budget (in a stack the last ones put, the
        inputs of the last deformers, stay); the kept frames (least recently used first); the
        rest of that frame's intermediates; its other values asked for. An asked-for ``kept``
        stays (it fits the frame budget by itself), unless the total budget needs it."""
        counts, generation, recent = self._bytes, self._generation, self._pools[2]
        spared = 0
        while counts[2] - self._newest_bytes > self.recent_budget and spared < len(recent):
            # (_drop_first(2, older), inline: the common case, a put a frame once the pool is full)
            key, entry = recent.popitem(last=False)
            if entry[3] == generation:
                recent[key] = entry
                spared += 1
                continue
            counts[2] -= entry[1]
            if entry[2]:
                self._remember(key, entry[1])
        if counts[1] + counts[2] <= self.frame_budget and counts[0] + counts[1] + counts[2] <= self.budget:
            return
        older = lambda key, entry: entry[3] != generation  # noqa: E731
        others = lambda key, entry: key != kept  # noqa: E731
        while counts[1] + counts[2] > self.frame_budget and (
                (counts[2] > self._newest_bytes and self._drop_first(2, older))
                or self._drop_newest_intermediate(self.frame_budget // 4)
                or self._drop_first(1, others) or self._drop_newest_intermediate() or self._drop_first(2, others)):
            pass
        while sum(counts) > self.budget and any(self._drop_first(which, lambda key, entry: True) for which in (2, 1, 0)):
            pass

    def clear(self) -> None:
        with self._lock:
            for pool in self._pools:
                pool.clear()
            self._ghosts.clear()
            self._newest_intermediates.clear()
            self._ghost_bytes = 0
            self._bytes[:] = [0, 0, 0]
            self._newest, self._newest_bytes = None, 0
            self._clears += 1  # (the pulls begun before say nothing any more)

    @property
    def nbytes(self) -> int:
        return sum(self._bytes)

    def __len__(self):
        return sum(len(pool) for pool in self._pools)

    def __contains__(self, key):
        which = self._pool_of(key)
        return key in self._pools[which] or (which == 1 and key in self._pools[2])


# ----------------------------------------------------------------------------------------------
# Disk

_MAGIC = b"RIGRAPH-CACHE-2\n"
_ENTRY_NAME = re.compile(r"^[0-9a-f]{32}\.pkl$")
# payload length, CRC-32 of the payload: the check is against truncated or damaged files, not
# against tampering (a cache folder must be the user's own), and CRC-32 reads 2.4x faster than
# blake2b (98 MiB: 0.047 s against 0.114 s), which a new process pays on every entry it reads
_HEADER = struct.Struct("<QI")


def default_cache_folder() -> Path | None:
    """The folder of the persistent cache, or None when ``RIGRAPH_CACHE`` turns it off."""
    text = os.environ.get("RIGRAPH_CACHE")
    if text is not None:
        if text.strip().lower() in ("", "off", "0", "none", "false", "no"):
            return None
        return Path(text).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rigraph"


class DiskCache:
    """Pickled values in ``folder``, one file per hash (``ab/abcdef....pkl``).

    Safe to share between processes: a value is written to a temporary beside its entry and
    renamed into place, and readers check a header and checksum, so a partial or corrupt entry
    reads as a miss (and is replaced by the next write).
    """

    def __init__(self, folder, max_bytes: int | None = None):
        self.folder = Path(folder)
        if max_bytes is None:
            text = os.environ.get("RIGRAPH_CACHE_DISK")
            max_bytes = parse_bytes(text, "RIGRAPH_CACHE_DISK") if text else DEFAULT_DISK
        self.max_bytes = int(max_bytes)
        self.reads = 0
        self.writes = 0
        self.errors = 0
        self._written_since_prune = 0
        self._warned = False

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.pkl"

    def get(self, key: str):
        path = self.path(key)
        try:
            with open(path, "rb") as stream:
                data = stream.read()
        except OSError:
            return MISSING
        value = _decode(data)
        if value is MISSING:
            self.errors += 1
            return MISSING
        self.reads += 1
        try:
            os.utime(path)  # recently used: pruned last
        except OSError:
            pass
        return value

    def put(self, key: str, value) -> bool:
        """Write ``value`` under ``key``; False (and nothing written) when it cannot be pickled or
        the folder cannot be written: the cache is an optimisation, never a failure."""
        try:
            payload = pickle.dumps(value, protocol=5)
        except Exception:
            return False
        header = _MAGIC + _HEADER.pack(len(payload), zlib.crc32(payload))
        path = self.path(key)
        temporary = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(temporary, "wb") as stream:
                stream.write(header)
                stream.write(payload)
            os.replace(temporary, path)
        except OSError as error:
            try:
                os.unlink(temporary)
            except OSError:
                pass
            if not self._warned:
                self._warned = True
                warnings.warn(f"the persistent cache at {self.folder} cannot be written ({error.strerror or error}): "
                              f"running without it; set RIGRAPH_CACHE to a folder you can write, or off", stacklevel=2)
            return False
        self.writes += 1
        self._written_since_prune += len(header) + len(payload)
        if self._written_since_prune > self.max_bytes // 16:
            self._written_since_prune = 0
            self.prune()
        return True

    def entries(self) -> list[tuple[Path, int, float]]:
        """Every entry: (path, bytes, last use)."""
        found = []
        if not self.folder.is_dir():
            return found
        for path in self.folder.glob("*/*.pkl"):
            if not _ENTRY_NAME.match(path.name) or path.parent.name != path.name[:2]:
                continue  # not ours: never touched
            try:
                stat = path.stat()
            except OSError:
                continue
            found.append((path, stat.st_size, stat.st_mtime))
        return found

    def prune(self) -> int:
        """Remove the least recently used entries until the folder holds at most ``max_bytes``,
        and temporaries older than an hour (left by killed processes); returns bytes removed."""
        removed = 0
        now = time.time()
        for path in self.folder.glob("*/.*.tmp") if self.folder.is_dir() else []:
            if not _ENTRY_NAME.match(path.name[1:].split(".pkl.")[0] + ".pkl"):
                continue
            try:
                if now - path.stat().st_mtime > 3600:
                    removed += path.stat().st_size
                    path.unlink()
            except OSError:
                pass
        entries = sorted(self.entries(), key=lambda entry: entry[2])
        total = sum(size for _, size, _ in entries)
        for path, size, _ in entries:
            if total <= self.max_bytes:
                break
            try:
                path.unlink()
            except OSError:
                continue
            total -= size
            removed += size
        return removed

    def clear(self) -> tuple[int, int]:
        """Remove every entry; returns (entries, bytes) removed."""
        count = size = 0
        for path, nbytes, _ in self.entries():
            try:
                path.unlink()
            except OSError:
                continue
            count += 1
            size += nbytes
        for path in self.folder.glob("*/.*.tmp") if self.folder.is_dir() else []:
            if _ENTRY_NAME.match(path.name[1:].split(".pkl.")[0] + ".pkl"):
                try:
                    path.unlink()
                except OSError:
                    pass
        return count, size


def _decode(data: bytes):
    head = len(_MAGIC) + _HEADER.size
    if len(data) < head or not data.startswith(_MAGIC):
        return MISSING
    length, checksum = _HEADER.unpack_from(data, len(_MAGIC))
    payload = memoryview(data)[head:]  # (a slice of the bytes would copy them)
    if len(payload) != length or zlib.crc32(payload) != checksum:
        return MISSING
    try:
        value = pickle.loads(payload)
    except Exception:
        return MISSING
    _freeze_loaded(value)
    return value


def _freeze_loaded(value) -> None:
    """Make the arrays of a value just unpickled read-only, in place: nobody else holds them,
    and values are immutable. (Unpickling restores a dataclass's fields without its
    ``__post_init__``, so a binding came back with writable arrays, which ``readonly`` then
    copied in every frame that passed them on.) Walks containers and instances once each;
    classes, modules and functions a value refers to are left alone (they are the process's)."""
    seen, pending = set(), [value]
    while pending:
        item = pending.pop()
        if id(item) in seen or item is None or isinstance(item, (str, bytes, int, float, complex, bool)):
            continue
        seen.add(id(item))
        if isinstance(item, np.ndarray):
            array = item
            while isinstance(array, np.ndarray):  # (and the arrays it views: unpickled arrays view one)
                array.flags.writeable = False
                array = array.base
            if item.dtype == object:
                pending.extend(item.flat)
        elif isinstance(item, (list, tuple, set, frozenset)):
            pending.extend(item)
        elif isinstance(item, (dict, types.MappingProxyType)):
            pending.extend(item.values())
        elif not isinstance(item, (type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType,
                                   types.MethodType)):
            pending.extend(getattr(item, "__dict__", {}).values())
            for cls in type(item).__mro__:
                for name in getattr(cls, "__slots__", ()):
                    if isinstance(name, str) and hasattr(item, name):
                        pending.append(getattr(item, name))


def open_disk_cache(enabled: bool = True) -> DiskCache | None:
    """The process's persistent cache (per ``RIGRAPH_CACHE``), or None when it is off."""
    if not enabled:
        return None
    folder = default_cache_folder()
    return DiskCache(folder) if folder is not None else None
