"""The dependency graph: nodes, connections, per-output hashes, demand-driven pulls, one cache.

How evaluation works (Gaffer's model):

- **Hashes.** Every output plug has a hash built from the node type, its ``version``, the
  source of the package that defines it, the output's name and the hashes of the inputs that
  affect it (``Out(..., depends_on=...)``; default: every input). An input's hash is its
  value's content hash when it is set (or defaulted; a file path plug hashes the file's bytes),
  or the hash of the upstream output it is connected from. An output *varies* when its node is
  ``time_dependent`` or ``stateful`` or one of the inputs that affect it is keyframed or comes
  from a varying output; its cache key is then ``(hash, frame)``, else ``(hash, None)``, so a
  frame change recomputes only what varies and bind-time work is never redone.
- **Edits** (a value set, a connection made or removed) only change hashes: of the edited node
  and of everything downstream of it. Nothing is cleared; entries whose hash nobody asks for
  any more simply age out of the cache. Setting a plug to the value it has changes no hash and
  recomputes nothing. ``with graph.batch():`` makes many edits and recomputes hashes once.
- **One cache.** Values live in one :class:`~rigraph.cache.MemoryCache` per graph, keyed by
  hash, within a byte budget (see the policy there). A pull is demand-driven: it asks
  the cache for the key of what it needs and computes what is missing, recursively, keeping the
  values of this pull in hand; nothing is read back from the cache after computing, so eviction
  can never fail a pull. A per-frame value enters a small pool of recent values, so that played
  frames reuse each other's memory while it is still in the processor's cache; a value that was
  asked for and is asked for again after it left is kept with the frames (see
  :class:`~rigraph.cache.MemoryCache`). Bind-time outputs that took a while are also kept in
  the persistent :class:`~rigraph.cache.DiskCache`, so a new process skips them.
- **Pass-through.** A :class:`~rigraph.node.Deformer` that is disabled or at envelope 0 shares
  its input mesh's hash and value: it is not computed at all.
- **Working buffers.** A node type that names a mesh input in ``works_in_place`` (the resculptor
  apply) may write its result into that mesh's memory (:func:`working_points`) when the mesh is
  an intermediate of the pull that no one else holds: a run of in-place deformers in a stack
  passes one buffer along, from the skin's output down, instead of copying the mesh at each
  step. The other readers of such a mesh that the pull needs (the wraps below, reading it at
  their curves) are computed before the deformer that writes into it. Such an intermediate then
  leaves the cache: pulled again, it is recomputed, and an edit inside the run recomputes the
  run from the skin. See ``_grant``.
- **Stateful nodes** receive their own state at the previous frame. States are kept every
  ``CHECKPOINT_EVERY`` frames from the start frame plus the most recent one, keyed by the node's
  hash (an edit upstream starts them afresh); a missing state is re-simulated from the nearest
  earlier checkpoint, so any frame costs at most ``CHECKPOINT_EVERY`` steps once a later one was
  evaluated, and a result never depends on the order frames were evaluated in. A node's
  checkpoints may hold at most a quarter of the cache's budget: beyond it every other one goes
  (the spacing doubles), so memory stays bounded and a jump costs at most the new spacing.
  ``export_states(frame)`` / ``import_states(...)`` hand them to another graph of the same
  definition (keyed by node name and hash), which then continues from ``frame`` (farm chunks).
- **Threads.** Several threads may pull at once; edits wait for running pulls and pulls wait
  for a running edit (or batch), so no pull ever sees half an edit.
"""
from __future__ import annotations

import contextlib
import copy
import os
import struct
import sys
import threading
import time
from typing import Any, Iterable

import networkx as nx
import numpy as np

from .animation import Animated
from .cache import MISSING, PERSIST_SECONDS, DiskCache, MemoryCache, open_disk_cache, value_nbytes
from .errors import ComputeError, GraphError
from .hashing import (FolderListing, code_digest, digest, file_and_companions, file_digest, file_signature,
                      value_digest)
from .node import Context, Deformer, Inputs, Node, unknown_name_message
from .plugs import REQUIRED, is_file_path, is_integer_type, type_name, types_compatible
from .registry import get_node_type

#: States of a stateful node are kept at every this many frames from its start frame.
CHECKPOINT_EVERY = 16
#: At most this many checkpoints per stateful node (65,536 frames at the default spacing);
#: beyond it the oldest go (frames before them are re-simulated from the start).
MAX_CHECKPOINTS = 4096

_CONSTANT, _ANIMATED, _CONNECTED = 0, 1, 2

#: The signature a file is recorded at when it changed while the engine listed what it reads:
#: no file has it, so the next pull hashes the file again.
_LISTED_AGAIN = ("listed again",)

#: At most this many memos of files no node reads now are kept (parked) for a file plug set
#: back (see Graph._discard_file_memos); each costs a stat of each of its files at every pull.
PARKED = 2
#: The key of a pull's memo under which it keeps the (entry, output) pairs it was asked for.
_TARGETS = object()
#: The key of a pull's memo under which it keeps the keys of the per-frame values it computed.
_FRESH = object()
#: The key of a pull's memo under which it keeps the names of the nodes it will resolve (made by
#: the first grant that asks, see ``Graph._resolved``).
_RESOLVED = object()
#: The key of a pull's memo under which it keeps the entries whose grant is computing other
#: readers of their mesh (a reader among them is never run ahead: it is already under way).
_GRANTING = object()


def _key_of(entry, output: str, frame: float) -> tuple:
    """The cache key of ``entry``'s ``output`` at ``frame``: its hash, and the frame where it varies."""
    return entry.digests[output], frame if entry.varies[output] else None


def _counts_a_local_once() -> bool:
    """Whether ``sys.getrefcount`` of an object held by one local reads 2 (the local and the
    call's argument), as :meth:`Graph._grant`'s counts assume: from CPython 3.14 a local may be
    passed borrowed, without a reference of its own, and the counts would mean something else."""
    probe = object()
    return sys.getrefcount(probe) == 2


#: Whether an object's reference count says who holds it (not on a free-threaded build, nor
#: where locals are passed borrowed): without it no deformer works in place, all copy.
_COUNTED = getattr(sys, "_is_gil_enabled", lambda: True)() and _counts_a_local_once()


class _States:
    """Checkpointed states of one stateful node for one hash of its inputs."""

    __slots__ = ("digest", "lock", "checkpoints", "latest_frame", "latest", "every", "nbytes")

    def __init__(self, node_digest: bytes):
        self.digest = node_digest
        self.lock = threading.RLock()
        self.checkpoints: dict[float, Any] = {}
        self.latest_frame: float | None = None
        self.latest = None
        self.every = CHECKPOINT_EVERY  # doubles when the checkpoints outgrow their bytes
        self.nbytes = 0


class _Entry:
    """The engine's bookkeeping for one node (kept apart from the node object itself)."""

    __slots__ = ("node", "cls", "values", "value_digests", "sources", "count", "seconds", "recipe", "output_names",
                 "digests", "varies", "input_digests", "input_varies", "node_digest", "type_digest",
                 "passthrough", "states", "files", "file_hashes", "file_state", "file_folder", "reads",
                 "memo_keys", "file_memos")

    def __init__(self, node: Node):
        self.node = node
        self.cls = type(node)
        self.values: dict[str, Any] = {}
        self.value_digests: dict[str, bytes] = {}
        self.sources: dict[str, tuple[str, str]] = {}
        self.count = 0
        self.reads = 0
        self.seconds = 0.0
        self.recipe: list = []
        self.output_names = tuple(self.cls.outputs)
        self.digests: dict[str, bytes] = {}
        self.varies: dict[str, bool] = {}
        self.input_digests: dict[str, bytes] = {}
        self.input_varies: dict[str, bool] = {}
        self.node_digest = b""
        self.type_digest = digest(b"type", self.cls.type_name.encode(), str(self.cls.version).encode(),
                                  code_digest(self.cls), node.name.encode() if self.cls.uses_name else b"")
        self.passthrough = None  # None, "always" (constant) or "check" (keyframed or connected switches)
        self.states: _States | None = None
        self.files: list[tuple[str, tuple | None]] = []
        self.file_hashes: dict = {}  # each of those files -> the digest its bytes (or names) had when hashed
        self.file_state = b""  # the digests of the file plugs' values and files, when last hashed
        self.file_folder = ""  # the working folder then (relative paths, and a searched name's place, are in it)
        self.memo_keys: dict = {}  # (memo name, plugs, shared) -> (its hash, whether it varies)
        # The bind-time memo keys built from the file plugs since their files' digests last
        # changed, across rehashes (memo_keys starts afresh at each): what leaves the cache
        # when they change, or when the node is removed.
        self.file_memos: dict = {}


def split_plug(path: str) -> tuple[str, str]:
    """``"node.plug"`` -> ``("node", "plug")``."""
    node, dot, plug = str(path).rpartition(".")
    if not dot or not node or not plug:
        raise GraphError(f"{path!r} is not a plug path: write node.plug")
    return node, plug


class _ReadWriteLock:
    """Many readers (pulls) or one writer (an edit or a batch); re-entrant for both, and a thread
    that writes may also read. Waiting writers go first, so edits are never starved."""

    def __init__(self):
        self._condition = threading.Condition(threading.Lock())
        self._readers = 0
        self._writer = None
        self._depth = 0
        self._waiting = 0
        self._local = threading.local()

    @contextlib.contextmanager
    def reading(self):
        token = self.acquire_read()
        try:
            yield
        finally:
            self.release_read(token)

    def acquire_read(self) -> int:
        """Take a read (:meth:`reading` without a generator: a pull takes one every frame); the
        token to give :meth:`release_read`: the depth of this thread's reads before, or -1 for
        a first read that counts among the readers."""
        local = self._local
        nested = getattr(local, "reads", 0)
        if nested or self._writer == threading.get_ident():
            local.reads = nested + 1
            return nested
        with self._condition:
            while self._writer is not None or self._waiting:
                self._condition.wait()
            self._readers += 1
        local.reads = 1
        return -1

    def release_read(self, token: int) -> None:
        if token >= 0:
            self._local.reads = token
            return
        self._local.reads = 0
        with self._condition:
            self._readers -= 1
            if self._readers == 0:
                self._condition.notify_all()

    @contextlib.contextmanager
    def writing(self):
        me = threading.get_ident()
        with self._condition:
            if self._writer == me:
                self._depth += 1
            else:
                if getattr(self._local, "reads", 0):
                    raise GraphError("a graph cannot be edited from inside one of its own computes")
                self._waiting += 1
                while self._writer is not None or self._readers:
                    self._condition.wait()
                self._waiting -= 1
                self._writer = me
                self._depth = 1
        try:
            yield
        finally:
            with self._condition:
                self._depth -= 1
                if self._depth == 0:
                    self._writer = None
                    self._condition.notify_all()


class Graph:
    """A directed acyclic graph of nodes.

    - ``fps``: frames per second of the evaluation context (``time = frame / fps``).
    - ``cache_bytes``: the in-memory cache's budget (default: ``RIGRAPH_CACHE_MEMORY`` or 1 GiB).
    - ``persistent``: a :class:`~rigraph.cache.DiskCache` for bind-time results, True for the
      process's default one (``RIGRAPH_CACHE``), or False/None for none.
    - ``frame_cache_bytes``: the most that per-frame values may hold (default a quarter of
      ``cache_bytes``); small for a run that visits each frame once.
    """

    def __init__(self, fps: float = 24.0, cache_bytes: int | None = None, persistent: DiskCache | bool | None = None,
                 frame_cache_bytes: int | None = None):
        self.fps = float(fps)
        self.cache = MemoryCache(cache_bytes, frame_cache_bytes)
        self.persistent = open_disk_cache() if persistent is True else (persistent or None)
        self._entries: dict[str, _Entry] = {}
        self._dag = nx.DiGraph()
        self._order: list[str] | None = None
        self._file_list: list[_Entry] = []
        self._stale: set[str] = set()
        self._structure_stale = True
        self._lock = _ReadWriteLock()
        self._consumers: dict[tuple[str, str], list[tuple[_Entry, str]]] = {}
        self._ancestors: dict[str, frozenset] = {}  # node -> the nodes upstream of it (per structure)
        self._grants: dict[int, np.ndarray] = {}  # id(inputs) -> the points its compute may write into
        # bind-time memo key -> (files, digests, working folder) it was built from and the node
        # that left them, for memos of files no node reads now (see _discard_file_memos)
        self._parked: dict[bytes, tuple] = {}
        self._readers: dict | None = None  # (see _memo_readers)
        self.refreshes = 0
        self.buffers_reused = 0  # statistics: computes that wrote into their input's memory

    # ------------------------------------------------------------------ structure

    def add_node(self, name: str, node_type, params: dict | None = None) -> Node:
        """Add a node named ``name`` of ``node_type`` (a registered type name or a Node class)."""
        with self._lock.writing():
            if name in self._entries:
                raise GraphError(f"a node named {name!r} already exists")
            if not name or "." in name or any(c.isspace() for c in name):
                raise GraphError(f"invalid node name {name!r}: use letters, digits, '_' and '/', no dots or spaces")
            cls = get_node_type(node_type) if isinstance(node_type, str) else node_type
            entry = _Entry(cls(name))
            self._entries[name] = entry
            self._dag.add_node(name)
            self._structure_changed()
            for plug, value in (params or {}).items():
                self.set(f"{name}.{plug}", value)
            return entry.node

    def remove_node(self, name: str) -> None:
        """Remove node ``name``; inputs it fed fall back to their defaults."""
        with self._lock.writing():
            self._entry(name)
            for target in list(self._dag.successors(name)):
                target_entry = self._entries[target]
                for plug, (source, _) in list(target_entry.sources.items()):
                    if source == name:
                        del target_entry.sources[plug]
                self._stale.add(target)
            self._dag.remove_node(name)
            self._readers = None
            entry = self._entries[name]
            self._discard_file_memos(entry)  # (not parked: nothing sets it back)
            for key in [key for key, record in self._parked.items() if record[3] == name]:
                if not self._listed_by_others(key, entry):  # (kept for this node's path set back)
                    self.cache.discard((key, None))
                del self._parked[key]
            del self._entries[name]
            self._readers = None
            self._structure_changed()

    def connect(self, source: str, target: str) -> None:
        """Connect output plug ``source`` ("node.plug") to input plug ``target``; the connection
        replaces a value set on ``target`` (and any earlier connection into it)."""
        with self._lock.writing():
            source_name, source_plug = split_plug(source)
            target_name, target_plug = split_plug(target)
            source_entry, target_entry = self._entry(source_name), self._entry(target_name)
            out = self._output(source_entry, source_plug)
            inp = self._input(target_entry, target_plug)
            if not types_compatible(out.tp, inp.tp):
                raise GraphError(
                    f"cannot connect {source} ({type_name(out.tp)}) to {target} ({type_name(inp.tp)}): "
                    f"the types differ"
                )
            if source_name == target_name or nx.has_path(self._dag, target_name, source_name):
                cycle = [source_name] if source_name == target_name else nx.shortest_path(self._dag, target_name, source_name)
                loop = " -> ".join(cycle + [cycle[0]])
                raise GraphError(f"connecting {source} to {target} would make a cycle: {loop}")
            if target_plug in target_entry.sources:
                self.disconnect(target)
            target_entry.values.pop(target_plug, None)
            target_entry.value_digests.pop(target_plug, None)
            target_entry.sources[target_plug] = (source_name, source_plug)
            if self._dag.has_edge(source_name, target_name):
                self._dag.edges[source_name, target_name]["plugs"].add((source_plug, target_plug))
            else:
                self._dag.add_edge(source_name, target_name, plugs={(source_plug, target_plug)})
            self._structure_changed()

    def disconnect(self, target: str) -> None:
        """Remove the connection into input plug ``target``; it falls back to its default."""
        with self._lock.writing():
            target_name, target_plug = split_plug(target)
            entry = self._entry(target_name)
            self._input(entry, target_plug)
            if target_plug not in entry.sources:
                raise GraphError(f"{target} is not connected")
            source_name, source_plug = entry.sources.pop(target_plug)
            plugs = self._dag.edges[source_name, target_name]["plugs"]
            plugs.discard((source_plug, target_plug))
            if not plugs:
                self._dag.remove_edge(source_name, target_name)
            self._structure_changed()

    def set(self, target: str, value) -> None:
        """Set input plug ``target`` to ``value`` (validated against the plug's declaration), or
        to an :class:`~rigraph.animation.Animated` value for keyframes."""
        name, plug = split_plug(target)
        entry = self._entry(name)
        inp = self._input(entry, plug)
        if plug in entry.sources:
            source = ".".join(entry.sources[plug])
            raise GraphError(f"{target} is connected from {source}: disconnect it before setting a value")
        if isinstance(value, Animated):
            if not inp.animatable:
                raise GraphError(f"{target} ({type_name(inp.tp)}) cannot be keyframed")
            value = value.typed(is_integer_type(inp.tp))
            for frame, keyed in zip(value.frames, value.values):
                try:
                    inp.validate(keyed.tolist())
                except ValueError as error:
                    raise GraphError(f"{target}: key at frame {frame:g}: {error}") from None
        else:
            try:
                value = inp.validate(value)
            except ValueError as error:
                raise GraphError(f"{target}: {error}") from None
        try:
            value_hash = value_digest(value)
        except TypeError as error:
            raise GraphError(f"{target}: {error}") from None
        with self._lock.writing():
            if plug in entry.sources:
                raise GraphError(f"{target} is connected: disconnect it before setting a value")
            if entry.value_digests.get(plug) == value_hash and plug in entry.values:
                return
            entry.values[plug] = value
            entry.value_digests[plug] = value_hash
            self._stale.add(name)

    def unset(self, target: str) -> None:
        """Return input plug ``target`` to its default."""
        name, plug = split_plug(target)
        entry = self._entry(name)
        self._input(entry, plug)
        with self._lock.writing():
            if plug in entry.values:
                del entry.values[plug]
                entry.value_digests.pop(plug, None)
                self._stale.add(name)

    @contextlib.contextmanager
    def batch(self):
        """Make many edits at once: pulls from other threads wait until the block ends, and
        hashes are recomputed once, at the next pull."""
        with self._lock.writing():
            yield self

    # ------------------------------------------------------------------ queries

    def __contains__(self, name):
        return name in self._entries

    def node(self, name: str) -> Node:
        return self._entry(name).node

    @property
    def node_names(self) -> list[str]:
        return list(self._entries)

    def value(self, target: str):
        """The value set on an input plug (an Animated for keyframes), or its default."""
        name, plug = split_plug(target)
        entry = self._entry(name)
        inp = self._input(entry, plug)
        return _handed_out(entry.values.get(plug, inp.default))

    def set_values(self, name: str) -> dict:
        """The values explicitly set on node ``name`` (not defaults, not connections)."""
        return {plug: _handed_out(value) for plug, value in self._entry(name).values.items()}

    def source(self, target: str) -> str | None:
        """The output plug connected into ``target``, or None."""
        name, plug = split_plug(target)
        found = self._entry(name).sources.get(plug)
        return ".".join(found) if found else None

    def connections(self) -> list[tuple[str, str]]:
        """Every connection as ``(source "node.plug", target "node.plug")``."""
        return [(f"{s}.{sp}", f"{t}.{tp}") for t, e in self._entries.items() for tp, (s, sp) in e.sources.items()]

    def upstream(self, name: str) -> set[str]:
        return nx.ancestors(self._dag, name)

    def downstream(self, name: str) -> set[str]:
        return nx.descendants(self._dag, name)

    def topological_order(self) -> list[str]:
        with self._fresh():
            return list(self._order)

    def is_varying(self, name: str) -> bool:
        """Whether any output of node ``name`` changes with the frame."""
        with self._fresh():
            return any(self._entry(name).varies.values())

    def output_hash(self, plug: str, frame: float | None = None) -> str:
        """The hash of output ``plug`` ("node.plug") as hex: at ``frame`` when it varies."""
        name, output = split_plug(plug)
        with self._fresh():
            entry = self._entry(name)
            self._output(entry, output)
            key = entry.digests[output]
            if entry.varies[output] and frame is not None:
                return key.hex() + f"@{float(frame):g}"
            return key.hex()

    def compute_counts(self) -> dict[str, int]:
        return {name: entry.count for name, entry in self._entries.items()}

    def read_counts(self) -> dict[str, int]:
        """Per node: outputs read from the persistent cache instead of computed."""
        return {name: entry.reads for name, entry in self._entries.items()}

    def compute_seconds(self) -> dict[str, float]:
        return {name: entry.seconds for name, entry in self._entries.items()}

    def is_dirty(self, name: str, frame: float | None = None) -> bool:
        """Whether pulling node ``name``'s outputs at ``frame`` would compute it."""
        with self._fresh():
            entry = self._entry(name)
            return any((entry.digests[o], float(frame) if entry.varies[o] and frame is not None else None)
                       not in self.cache for o in entry.output_names)

    # ------------------------------------------------------------------ evaluation

    def pull(self, plug: str, frame: float = 1.0):
        """The value of output plug ``plug`` ("node.plug") at ``frame``."""
        return self.pull_many([plug], frame)[0]

    def pull_many(self, plugs: Iterable[str], frame: float = 1.0) -> list:
        """The values of several output plugs at one frame (each node computed at most once)."""
        frame = float(frame)
        if frame != frame or frame in (float("inf"), float("-inf")):
            raise GraphError(f"frame must be a finite number, got {frame}")
        token = self._read_fresh()  # (self._fresh(), without its generators: a pull a frame)
        try:
            targets = []
            for plug in plugs:
                name, output = split_plug(plug)
                entry = self._entry(name)
                self._output(entry, output)
                targets.append((entry, output))
            context = Context(frame, self.fps)
            memo: dict = {_TARGETS: {(entry, output) for entry, output in targets}, _FRESH: set()}
            self.cache.begin(frame)
            values = [_handed_out(self._value(entry, output, context, memo)) for entry, output in targets]
            for entry, output in targets:  # what was asked for is remembered when it leaves
                key = self._held_key(entry, output, context, memo)
                if key is not None:
                    self.cache.keep(key)
            return values
        finally:
            self._lock.release_read(token)

    def _held_key(self, entry: _Entry, output: str, context: Context, memo: dict):
        """The per-frame cache key the value of ``entry.output`` is held under, or None: a
        deformer that passes through hands out its input's value, held under its input's key."""
        while entry.passthrough is not None and output == "out":
            if entry.passthrough != "always" and not self._passes_through(entry, context, memo):
                break
            upstream = next((payload for name, kind, payload in entry.recipe
                             if name == "mesh" and kind == _CONNECTED), None)
            if upstream is None:
                return None
            entry, output = upstream
        return (entry.digests[output], context.frame) if entry.varies[output] else None

    def _value(self, entry: _Entry, output: str, context: Context, memo: dict):
        passthrough = entry.passthrough
        if passthrough is not None and output == "out":
            if passthrough == "always" or self._passes_through(entry, context, memo):
                return self._input_value(entry, "mesh", context, memo)
        key = (entry.digests[output], context.frame if entry.varies[output] else None)  # _key_of, inline: hot
        value = memo.get(key, MISSING)
        if value is not MISSING:
            return value
        value = self.cache.get(key)
        if value is MISSING and key[1] is None and self.persistent is not None:
            value = self.persistent.get(key[0].hex())
            if value is not MISSING:
                entry.reads += 1
                self.cache.put(key, value)
        if value is not MISSING:
            memo[key] = value
            return value
        return self._compute(entry, output, context, memo)[output]

    def _input_value(self, entry: _Entry, plug: str, context: Context, memo: dict):
        for name, kind, payload in entry.recipe:
            if name == plug:
                return self._resolve(kind, payload, context, memo)
        raise GraphError(f"{entry.node.name} has no input {plug!r}")

    def _resolve(self, kind, payload, context: Context, memo: dict):
        if kind == _CONNECTED:
            return self._value(payload[0], payload[1], context, memo)
        if kind == _CONSTANT:
            return payload
        return payload(context.frame)

    def _passes_through(self, entry: _Entry, context: Context, memo: dict) -> bool:
        enabled = self._input_value(entry, "enabled", context, memo)
        envelope = self._input_value(entry, "envelope", context, memo)
        return not enabled or envelope == 0.0

    def _inputs(self, entry: _Entry, context: Context, memo: dict) -> Inputs:
        inputs = Inputs()
        value = self._value
        for plug, kind, payload in entry.recipe:
            if kind == _CONSTANT:
                inputs[plug] = payload
            elif kind == _CONNECTED:
                inputs[plug] = value(payload[0], payload[1], context, memo)
            else:
                inputs[plug] = payload(context.frame)
        inputs["context"] = context
        inputs._engine = (self, entry, context)
        return inputs

    def _compute(self, entry: _Entry, output: str, context: Context, memo: dict) -> dict:
        node = entry.node
        frame = context.frame
        inputs = self._inputs(entry, context, memo)
        in_place = getattr(entry.cls, "works_in_place", None)
        if in_place is not None:
            granted = self._grant(entry, in_place, inputs, context, memo)
            if granted is not None:
                self._grants[id(inputs)] = granted
        if entry.files:
            inputs._built = []  # (memos built from its files: checked after the compute)
        started = time.perf_counter()
        try:
            if entry.cls.stateful:
                outputs = self._compute_stateful(entry, inputs, context, memo)
            else:
                outputs = node.compute(inputs)
        except ComputeError:
            raise
        except Exception as error:
            raise ComputeError(node.name, output, frame, error) from error
        finally:
            if in_place is not None:
                self._grants.pop(id(inputs), None)
            intact = not entry.files or self._files_read_intact(entry, inputs)
        elapsed = time.perf_counter() - started
        entry.count += 1  # statistics: a lost increment between threads is harmless
        entry.seconds += elapsed
        if type(outputs) is not dict or len(outputs) != len(entry.output_names):
            self._check_outputs(entry, output, frame, outputs)
        persistent = self.persistent if elapsed >= PERSIST_SECONDS else None
        digests, varies, put = entry.digests, entry.varies, self.cache.put
        targets = memo.get(_TARGETS, ())
        fresh = memo.get(_FRESH)
        if not intact:
            put = persistent = None
        for name, value in outputs.items():
            if type(value) is np.ndarray and value.flags.writeable:
                value.flags.writeable = False
            key = (digests[name], frame if varies[name] else None)
            memo[key] = value
            if fresh is not None and key[1] is not None:
                fresh.add(key)
            if put is not None:
                put(key, value, transient=key[1] is not None and (entry, name) not in targets)
            if persistent is not None and key[1] is None:
                persistent.put(key[0].hex(), value)
        return outputs

    def _files_read_intact(self, entry: _Entry, inputs: Inputs) -> bool:
        """After a compute of a node that reads files: whether they are still as they were when
        its hashes were taken. When one changed (saved while the node read it), what the node
        read belongs to no hash we know: the node is marked for a rehash, and the memos the
        compute built (a parsed document) leave the cache, so that the file's old bytes, saved
        back, never find them; otherwise the memos worth keeping on disk go there now."""
        built = getattr(inputs, "_built", ())
        if self._files_changed(entry):
            self._stale.add(entry.node.name)
            for key, _ in built:
                self.cache.discard(key)
            if entry.states is not None:  # states stepped from those bytes: none is kept (see _rehash)
                entry.states.digest = b""
            return False
        if self.persistent is not None:
            for key, value in built:
                if value is not MISSING:
                    self.persistent.put(key[0].hex(), value)
        return True

    @staticmethod
    def _files_changed(entry: _Entry) -> bool:
        """Whether one of ``entry``'s files changed since it was hashed: a file's signature, or a
        folder listing's names (a file written beside a template's clips is not a change)."""
        for path, signature in entry.files:
            if file_signature(path) != signature and not (
                    type(path) is FolderListing and file_digest(path) == entry.file_hashes.get(path)):
                return True
        return False

    def _grant(self, entry: _Entry, plug: str, inputs: Inputs, context: Context, memo: dict):
        """The points of mesh input ``plug`` when the compute about to run may write into them
        (:func:`working_points`), else None. Only where no one else holds them or will read them:

        - the mesh is a per-frame output that this pull computed (not read from the cache) on
          the way to what it was asked for (not itself asked for), of a node that is neither
          stateful nor a pass-through deformer (a skin, or an in-place deformer above: a run of
          them passes one buffer along, from the skin's output down);
        - every other node reading that output has already been computed at this frame by this
          pull, or is computed now, before this compute, because the pull will compute it anyway
          (``_resolved``; not downstream of this node, not stateful, not itself granting: the
          wraps of a stack read the mesh at their curve before the applies move it), or is not
          computed by this pull at all; none passes meshes through;
        - the points own their memory (no view) and nothing holds them but the mesh, and the
          mesh nothing but this compute's inputs, this pull and the cache.

        The mesh then leaves the cache and the pull (a later pull recomputes it): a value handed
        out never changes afterwards, and an edit inside the run recomputes it from the skin.
        """
        source = entry.sources.get(plug)
        if source is None or not _COUNTED or (issubclass(entry.cls, Deformer) and not entry.cls.applies_envelope):
            return None  # Deformer.compute would blend the result with the input it overwrote
        producer = self._entries[source[0]]
        if producer.passthrough is not None or producer.cls.stateful or not producer.varies[source[1]]:
            return None
        key = (producer.digests[source[1]], context.frame)
        fresh, value = memo.get(_FRESH), inputs.get(plug)
        targets = memo.get(_TARGETS, ())
        if fresh is None or key not in fresh or memo.get(key) is not value or (producer, source[1]) in targets:
            return None
        early = []
        for consumer, consumer_plug in self._consumers.get(source, ()):
            if consumer is entry:
                if consumer_plug != plug:
                    return None
                continue
            if consumer.passthrough is not None:
                return None
            pending = [o for o in consumer.output_names
                       if consumer.varies[o] and (consumer.digests[o], context.frame) not in memo]
            if not pending:
                continue
            if consumer.node.name not in self._resolved(targets, context, memo):
                continue  # this pull never reads it; pulled later, it recomputes the mesh
            if (consumer.cls.stateful or consumer in memo.get(_GRANTING, ())
                    or entry.node.name in self._upstream(consumer.node.name)):
                return None
            early.append((consumer, pending))
        if early:
            granting = memo.setdefault(_GRANTING, set())
            granting.add(entry)
            try:
                for consumer, pending in early:
                    for output in pending:
                        self._value(consumer, output, context, memo)
            finally:
                granting.discard(entry)
            if memo.get(key) is not value:
                return None
        points = getattr(value, "points", None)
        if (type(points) is not np.ndarray or points.base is not None or not points.flags.owndata
                or points.flags.writeable or points.dtype != np.float64 or not points.flags.c_contiguous
                or sum(held is value for held in inputs.values()) != 1):
            return None
        stored = self.cache.take(key)  # from here on no get finds it
        del memo[key]
        fresh.discard(key)
        cached = stored is not None and stored[0] is value  # (another thread's value of the key if not)
        # Who holds them now: the points: the mesh, `points` and the call; the mesh: the inputs,
        # the cache's entry (itself held by `stored` and the call only), `value` and the call.
        if sys.getrefcount(points) != 3 or sys.getrefcount(value) != 3 + cached or (
                cached and sys.getrefcount(stored) != 2):
            memo[key] = value  # someone holds it: back where it was, for the pulls that follow
            fresh.add(key)
            if cached:
                self.cache.restore(key, stored)
            return None
        return points

    def _upstream(self, name: str) -> frozenset:
        """The names of the nodes ``name`` reads from, directly or not (kept per structure)."""
        found = self._ancestors.get(name)
        if found is None:
            found = self._ancestors[name] = frozenset(nx.ancestors(self._dag, name))
        return found

    def _resolved(self, targets, context: Context, memo: dict) -> frozenset:
        """The names of the nodes this pull of ``targets`` ((entry, output) pairs) will compute
        at ``context`` as things stand: from the targets up through their connected inputs,
        past values already in the pull or the cache, and only through the mesh of a deformer
        that passes through at this frame. Made once per pull (the first grant that asks)."""
        found = memo.get(_RESOLVED)
        if found is not None:
            return found
        names, todo = set(), [entry for entry, output in targets
                              if _key_of(entry, output, context.frame) not in memo]
        while todo:
            entry = todo.pop()
            if entry.node.name in names:
                continue
            names.add(entry.node.name)
            through = entry.passthrough is not None and (
                entry.passthrough == "always" or self._passes_through_known(entry, context, memo))
            # a switch not known yet (None) is computed when the pull gets there: follow the mesh
            # and the switches then, and compute nothing here
            follow = () if through is False else ("mesh",) if through is True else ("mesh", "enabled", "envelope")
            for plug, kind, payload in entry.recipe:
                if kind != _CONNECTED or (follow and plug not in follow):
                    continue
                upstream, output = payload
                key = _key_of(upstream, output, context.frame)
                if key not in memo and key not in self.cache:
                    todo.append(upstream)
        found = memo[_RESOLVED] = frozenset(names)
        return found

    def _passes_through_known(self, entry: _Entry, context: Context, memo: dict):
        """Whether a deformer passes through at ``context`` as far as can be told without
        computing anything (a walk that computed its switches could come back to the grant that
        asked: an envelope read from the deformed mesh): True or False from constants,
        keyframes and values the pull or the cache holds, None where a switch is not known."""
        values = {}
        for plug, kind, payload in entry.recipe:
            if plug not in ("enabled", "envelope"):
                continue
            if kind == _CONSTANT:
                values[plug] = payload
            elif kind == _CONNECTED:
                upstream, output = payload
                if upstream.passthrough is not None and output == "out":
                    return None  # held under its input's key
                key = _key_of(upstream, output, context.frame)
                value = memo.get(key, MISSING)
                if value is MISSING:
                    value = self.cache.get(key)
                if value is MISSING:
                    return None
                values[plug] = value
            else:
                values[plug] = payload(context.frame)
        return not values.get("enabled", True) or values.get("envelope", 1.0) == 0.0

    def _check_outputs(self, entry: _Entry, output: str, frame: float, outputs) -> None:
        name = entry.node.name
        if not isinstance(outputs, dict):
            raise ComputeError(name, output, frame, TypeError(
                f"compute returned {type(outputs).__name__}, expected a dict of outputs"))
        missing = [o for o in entry.output_names if o not in outputs]
        if missing:
            raise ComputeError(name, missing[0], frame, TypeError(f"compute did not return output {missing[0]!r}"))
        extra = [o for o in outputs if o not in entry.output_names]
        if extra:
            raise ComputeError(name, output, frame, TypeError(f"compute returned undeclared outputs {extra}"))

    def inspection_inputs(self, name: str, frame: float) -> Inputs:
        """The unconnected inputs of node ``name`` at ``frame`` (keyframed ones evaluated), with
        ``memo`` bound to the engine, for :meth:`~rigraph.node.Node.inspect`."""
        with self._fresh():
            entry = self._entry(name)
            context = Context(float(frame), self.fps)
            inputs = Inputs()
            for plug, kind, payload in entry.recipe:
                if kind == _CONSTANT:
                    inputs[plug] = payload
                elif kind == _ANIMATED and isinstance(payload, Animated):
                    inputs[plug] = payload(context.frame)
            inputs["context"] = context
            inputs._engine = (self, entry, context)
            if entry.files:
                inputs._built = []  # (memos built from its files: checked by inspection_done)
            return inputs

    def inspection_done(self, name: str, inputs: Inputs) -> None:
        """After an inspect of node ``name`` with ``inputs`` (from :meth:`inspection_inputs`):
        the memos it built from the node's files are kept, and written to disk, only if the
        files did not change meanwhile, as after a compute."""
        with self._lock.reading():
            entry = self._entry(name)
            if entry.files:
                self._files_read_intact(entry, inputs)

    # -- stateful nodes

    def _compute_stateful(self, entry: _Entry, inputs: Inputs, context: Context, memo: dict) -> dict:
        if entry.input_varies.get("start_frame"):
            raise ValueError("start_frame comes from a value that changes with the frame; a simulation needs one "
                             "start: connect a constant or set a number")
        states = entry.states
        with states.lock:
            previous = self._state_before(entry, states, inputs, context.frame)
            outputs, state = entry.node.compute(inputs, previous)
            self._keep_state(entry, states, inputs, context.frame, state)
        return outputs

    def _start_frame(self, entry: _Entry, inputs: Inputs) -> float:
        if "start_frame" in inputs:
            return float(inputs["start_frame"])
        return float(entry.node.simulation_start(inputs))

    def _keep_state(self, entry: _Entry, states: _States, inputs: Inputs, frame: float, state) -> None:
        start = self._start_frame(entry, inputs)
        offset = frame - start
        if offset >= 0 and offset.is_integer() and int(offset) % states.every == 0 and frame not in states.checkpoints:
            states.checkpoints[frame] = state
            states.nbytes += value_nbytes(state)
            budget = self.cache.budget // 4
            while (states.nbytes > budget or len(states.checkpoints) > MAX_CHECKPOINTS) and len(states.checkpoints) > 1:
                # Keep every other checkpoint: memory stays bounded, a jump costs twice the steps.
                states.every *= 2
                for kept in [k for k in states.checkpoints if int(k - start) % states.every]:
                    states.nbytes -= value_nbytes(states.checkpoints.pop(kept))
        states.latest_frame, states.latest = frame, state

    def _state_before(self, entry: _Entry, states: _States, inputs: Inputs, frame: float):
        """The node's state at ``frame - 1`` (None at or before its start frame), re-simulated
        from the nearest earlier checkpoint (or the start) when it is not kept."""
        start = self._start_frame(entry, inputs)
        wanted = frame - 1.0
        if wanted < start:
            return None
        if states.latest_frame == wanted:
            return states.latest
        # Frames of this chain are wanted - k for whole k; find the latest kept one.
        base_frame, base_state = None, None
        for kept, state in states.checkpoints.items():
            if kept <= wanted and float(wanted - kept).is_integer() and (base_frame is None or kept > base_frame):
                base_frame, base_state = kept, state
        latest = states.latest_frame
        if latest is not None and latest <= wanted and float(wanted - latest).is_integer() and (
                base_frame is None or latest > base_frame):
            base_frame, base_state = latest, states.latest
        if base_frame is None:
            steps = int(np.floor(wanted - start))
            current, state = wanted - steps, None
        else:
            current, state = base_frame + 1.0, base_state
        node = entry.node
        while current <= wanted:
            at = Context(current, self.fps)
            step_memo: dict = {}
            step_inputs = self._inputs(entry, at, step_memo)
            previous = state if current - 1.0 >= self._start_frame(entry, step_inputs) else None
            if entry.files:
                step_inputs._built = []  # (memos built from its files: checked after the step)
            started = time.perf_counter()
            try:
                outputs, state = node.compute(step_inputs, previous)
            except ComputeError:
                raise
            except Exception as error:
                raise ComputeError(node.name, entry.output_names[0], current, error) from error
            finally:
                intact = not entry.files or self._files_read_intact(entry, step_inputs)
            entry.count += 1
            entry.seconds += time.perf_counter() - started
            if type(outputs) is not dict or len(outputs) != len(entry.output_names):
                self._check_outputs(entry, entry.output_names[0], current, outputs)
            for name, value in outputs.items():  # frames nobody asked for
                if intact:
                    self.cache.put((entry.digests[name], current), value, transient=True)
            self._keep_state(entry, states, step_inputs, current, state)
            current += 1.0
        return state

    # -- handing states to another graph (a farm chunk starting mid-shot)

    def export_states(self, frame: float) -> dict[str, tuple[str, float, Any]]:
        """The state of every stateful node at ``frame``, for a graph of the same definition to
        continue from with :meth:`import_states`: ``{node name: (hash, frame, state)}``, where
        ``hash`` (hex) is the hash of the node's inputs, which covers everything upstream.

        A state that is not kept is simulated first (from the nearest kept state, or the start
        frame); that pulls only the stateful nodes and what is upstream of them. Before a node's
        start frame its state is None and nothing is computed. States are the nodes' own
        objects: never edit them.
        """
        frame = float(frame)
        with self._fresh():
            return {name: (entry.node_digest.hex(), frame, self._state_at(entry, frame))
                    for name in self._order if (entry := self._entries[name]).cls.stateful}

    def import_states(self, states: dict[str, tuple[str, float, Any]]) -> None:
        """Continue from states that :meth:`export_states` gave (possibly in another process):
        each becomes its node's latest state, so the next frame steps from it instead of
        re-simulating from the start. Results are the same either way (a state at frame f
        depends only on the frames from the start to f); only the work differs.

        Raises :class:`GraphError` for a node that is missing or not stateful, or whose hash
        differs (its definition or something upstream of it is not the same: the state belongs
        to another simulation); then no state is imported.
        """
        with self._lock.writing():
            self._refresh()
            checked = []
            for name, (node_hash, frame, state) in states.items():
                entry = self._entry(name)
                if not entry.cls.stateful:
                    raise GraphError(f"{name} is not a stateful node: it has no state to import")
                if entry.node_digest.hex() != node_hash:
                    raise GraphError(f"{name}: the state to import was simulated with other inputs (hash "
                                     f"{node_hash[:12]}, here {entry.node_digest.hex()[:12]}): the node or "
                                     f"something upstream of it differs; load the same rig in both graphs")
                checked.append((entry.states, float(frame), state))
            for kept, frame, state in checked:
                with kept.lock:
                    kept.latest_frame, kept.latest = frame, state

    def _state_at(self, entry: _Entry, frame: float):
        states = entry.states
        with states.lock:
            if states.latest_frame == frame:
                return states.latest
            if frame in states.checkpoints:
                return states.checkpoints[frame]
            memo: dict = {}
            after = Context(frame + 1.0, self.fps)
            if "start_frame" in entry.cls.inputs:  # without computing the node's other inputs
                start = float(self._input_value(entry, "start_frame", after, memo))
            else:
                start = self._start_frame(entry, self._inputs(entry, after, memo))
            if frame < start:
                return None  # before the start: nothing to hand on, nothing computed
            self._value(entry, entry.output_names[0], Context(frame, self.fps), memo)  # steps to frame
            if states.latest_frame == frame:
                return states.latest
            # The output was cached but its state is not kept: re-simulate it.
            return self._state_before(entry, states, self._inputs(entry, after, memo), frame + 1.0)

    # -- bind-time entries of nodes (Inputs.memo)

    def _memo(self, entry: _Entry, context: Context, name: str, build, plugs, persist: bool, shared: bool = False,
              inputs: Inputs | None = None):
        known = entry.memo_keys.get((name, plugs, shared))
        if known is None:  # the key's hash, once per rehash of the node (a memo is asked every frame)
            plugs = plugs or tuple(entry.cls.inputs)
            for plug in plugs:
                if plug not in entry.input_digests:
                    raise GraphError(f"{entry.node.name}: memo {name!r} names unknown input plug {plug!r}")
            scope = code_digest(entry.cls) if shared else entry.type_digest
            known = entry.memo_keys[(name, plugs, shared)] = (
                digest(b"memo", scope, name.encode(), *(entry.input_digests[p] for p in plugs)),
                any(entry.input_varies[p] for p in plugs))
            if entry.files and not known[1] and any(is_file_path(entry.cls.inputs[p].tp) for p in plugs):
                entry.file_memos[known[0]] = None
        varies = known[1]
        key = (known[0], context.frame if varies else None)
        value = self.cache.get(key)
        if value is MISSING and not varies and persist and self.persistent is not None:
            value = self.persistent.get(key[0].hex())
            if value is not MISSING:
                self.cache.put(key, value)
        if value is not MISSING:
            return value
        started = time.perf_counter()
        value = build()
        elapsed = time.perf_counter() - started
        self.cache.put(key, value)
        persisted = persist and not varies and self.persistent is not None and elapsed >= PERSIST_SECONDS
        built = getattr(inputs, "_built", None) if entry.files and inputs is not None else None
        if built is not None:
            # Built from the node's files, perhaps: kept only if none changed while the compute
            # ran, and written to disk after that (_compute, _state_before and inspection_done
            # check them).
            built.append((key, value if persisted else MISSING))
        elif persisted:
            self.persistent.put(key[0].hex(), value)
        return value

    # ------------------------------------------------------------------ bookkeeping

    def _entry(self, name: str) -> _Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise GraphError(unknown_name_message("no node named", name, self._entries)) from None

    @staticmethod
    def _input(entry: _Entry, plug: str):
        try:
            return entry.cls.input(plug)
        except KeyError as error:
            raise GraphError(f"{entry.node.name}: {error.args[0]}") from None

    @staticmethod
    def _output(entry: _Entry, plug: str):
        try:
            return entry.cls.output(plug)
        except KeyError as error:
            raise GraphError(f"{entry.node.name}: {error.args[0]}") from None

    def _structure_changed(self) -> None:
        self._structure_stale = True

    @contextlib.contextmanager
    def _fresh(self):
        """Hold the read lock with hashes up to date. Hashes are only ever recomputed under the
        write lock, so no pull sees them change under it (a file edited meanwhile is noticed at
        the next pull)."""
        token = self._read_fresh()
        try:
            yield
        finally:
            self._lock.release_read(token)

    def _read_fresh(self) -> int:
        """Take the read lock with hashes up to date (:meth:`_fresh` without a generator, for
        the pulls); its token for ``release_read``."""
        lock = self._lock
        while True:
            token = lock.acquire_read()
            try:
                stale = self._needs_refresh()
            except BaseException:
                lock.release_read(token)
                raise
            if not stale:
                return token
            lock.release_read(token)
            with lock.writing():
                self._refresh()

    def _changed_files(self, seen: dict | None = None) -> list[_Entry]:
        # each file stat-ed once a pull, however many nodes read it (a glTF's mesh and animation)
        seen = {} if seen is None else seen
        return [entry for entry in self._file_entries() if _moved(entry.files, seen)]

    def _needs_refresh(self) -> bool:
        if self._stale or self._structure_stale:
            return True
        seen: dict = {}
        return bool(self._changed_files(seen) or (self._parked and self._parked_changed(seen)))

    def _parked_changed(self, seen: dict) -> bool:
        """Whether a parked memo left the cache or one of its files' signatures changed (``seen``:
        the signatures this pull took already)."""
        cache = self.cache
        return any((key, None) not in cache or _moved(files, seen) for key, (files, _, _, _) in self._parked.items())

    def _refresh(self) -> None:
        """Bring hashes up to date with edits and with the files that file plugs name (under the
        write lock)."""
        for entry in self._changed_files():
            files = self._alike_now(entry.files, entry.file_hashes, entry.file_folder)
            if files is None:
                self._stale.add(entry.node.name)
            else:  # (touched, or saved unchanged: what the node parsed stays)
                entry.files = files
        self._readers = None
        if self._parked:
            readers = self._memo_readers()
            for key, (files, hashes, folder, owner) in list(self._parked.items()):
                if readers.get(key):  # (a node reads those files again: it watches them)
                    del self._parked[key]
                    continue
                now = self._alike_now(files, hashes, folder) if (key, None) in self.cache else None
                if now is None:
                    self.cache.discard((key, None))
                    del self._parked[key]
                else:
                    self._parked[key] = (now, hashes, folder, owner)
        if not self._stale and not self._structure_stale:
            return
        if self._structure_stale:
            self._order = list(nx.topological_sort(self._dag))
            affected = set(self._entries)
            self._consumers = {}
            self._ancestors = {}
            for consumer in self._entries.values():
                for plug, source in consumer.sources.items():
                    self._consumers.setdefault(source, []).append((consumer, plug))
        else:
            affected = set()
            for name in self._stale:
                if name in self._entries:
                    affected.add(name)
                    affected |= nx.descendants(self._dag, name)
        for name in self._order:
            if name in affected:
                self._rehash(self._entries[name])
        self._stale = set()
        self._structure_stale = False
        self._file_list = [e for e in self._entries.values() if e.files]
        self.refreshes += 1

    def _file_entries(self):
        return self._file_list

    @staticmethod
    def _alike_now(files, file_hashes, folder) -> list | None:
        """``files`` ((path, signature) as hashed) with their signatures now, when each file whose
        signature changed still has the digest it was hashed with (a file touched or saved
        unchanged; a file written beside a clip template's clips, which its listing leaves out)
        and the working folder is ``folder``; None otherwise. A rehash would then find the same
        files and digests: the finders read nothing but those files and the working folder
        (where relative names are looked for)."""
        if folder != os.getcwd():
            return None
        now_files = []
        for path, signature in files:
            now = file_signature(path)
            if now != signature:
                if file_digest(path) != file_hashes.get(path):
                    return None
                signature = now
            now_files.append((path, signature))
        return now_files

    def _memo_readers(self) -> dict:
        """file memo key -> the names of the nodes that list it, built once per refresh or
        removal (under the write lock) and kept up to date by :meth:`_set_file_memos` meanwhile
        (a scan per node would make a refresh of many readers of one file quadratic)."""
        if self._readers is None:
            readers: dict = {}
            for name, other in self._entries.items():
                for key in other.file_memos:
                    readers.setdefault(key, set()).add(name)
            self._readers = readers
        return self._readers

    def _set_file_memos(self, entry: _Entry, memos: dict) -> None:
        if self._readers is not None:
            name = entry.node.name
            for key in entry.file_memos:
                if key not in memos and key in self._readers:
                    self._readers[key].discard(name)
        entry.file_memos = memos

    def _listed_by_others(self, key, entry: _Entry) -> bool:
        names = self._memo_readers().get(key, ())
        return any(name != entry.node.name for name in names)

    def _discard_file_memos(self, entry: _Entry, files=None) -> None:
        """Drop the bind-time memos built from ``entry``'s files (under the write lock): what a
        node parsed of the files' old bytes leaves now rather than when it ages out, since a
        parsed USD stage holds its layers in Sdf's registry, where a new parse of the same paths
        would find them, old bytes and all (and another graph's read of the edited file would be
        refused while this one holds them). A memo another node lists stays: the glTF and USD
        mesh and animation readers of one file share its document, and that node drops it when
        the files change.

        ``files``: (files, their digests, working folder) the memos were built from, when the
        node's file plug was set to another file: if those still hash alike, the memos are
        parked instead (the last :data:`PARKED` of them), watched with those files at each pull
        until they change or the memos leave the cache, so that setting the path back (two
        versions compared) parses nothing again."""
        if entry.file_memos:
            now = self._alike_now(*files) if files is not None else None
            for memo_key in entry.file_memos:
                if self._listed_by_others(memo_key, entry):
                    continue
                self._parked.pop(memo_key, None)
                if now is not None and (memo_key, None) in self.cache:
                    self._parked[memo_key] = (now, files[1], files[2], entry.node.name)
                else:
                    self.cache.discard((memo_key, None))
            while len(self._parked) > PARKED:
                self.cache.discard((next(iter(self._parked)), None))
                del self._parked[next(iter(self._parked))]
        self._set_file_memos(entry, {})

    def _rehash(self, entry: _Entry) -> None:
        cls = entry.cls
        recipe, input_digests, input_varies, files, file_hashes, file_state = [], {}, {}, [], {}, []
        for plug, declaration in cls.inputs.items():
            if plug in entry.sources:
                source_name, output = entry.sources[plug]
                source = self._entries[source_name]
                recipe.append((plug, _CONNECTED, (source, output)))
                input_digests[plug] = source.digests[output]
                input_varies[plug] = source.varies[output]
                continue
            if plug in entry.values:
                value = entry.values[plug]
                value_hash = entry.value_digests[plug]
            elif declaration.default is not REQUIRED:
                value = declaration.default
                value_hash = _default_digest(cls, plug, value)
            else:
                missing = _Missing(entry.node.name, plug)
                recipe.append((plug, _ANIMATED, missing))
                input_digests[plug] = digest(b"missing")
                input_varies[plug] = False
                continue
            if isinstance(value, Animated):
                recipe.append((plug, _ANIMATED, value))
                input_varies[plug] = True
            else:
                recipe.append((plug, _CONSTANT, value))
                input_varies[plug] = False
            if is_file_path(declaration.tp):
                if isinstance(value, str) and value:
                    read_at: dict = {}
                    read = file_and_companions(value, read_at)  # the file and what it reads (a .gltf's buffers)
                    signatures = [file_signature(path) for path in read]
                    hashed = [file_digest(path) for path in read]
                    value_hash = digest(b"file", value_hash, *hashed)
                    for path, signature, hashed_as in zip(read, signatures, hashed):
                        if path in read_at and read_at[path] != (
                                path.names() if type(path) is FolderListing else file_signature(path)):
                            # saved (or a clip written) since its companions were listed: the next
                            # pull hashes it again
                            signature, hashed_as = _LISTED_AGAIN, None
                        files.append((path, signature))
                        file_hashes[path] = hashed_as
                file_state.append(value_hash)
            input_digests[plug] = value_hash
        hashed_before = (entry.files, entry.file_hashes, entry.file_folder)
        entry.recipe, entry.input_digests, entry.input_varies, entry.files = recipe, input_digests, input_varies, files
        entry.file_hashes, entry.file_folder = file_hashes, os.getcwd()
        entry.memo_keys = {}
        file_state = digest(b"files", *file_state)
        if file_state != entry.file_state:  # (a file changed, or a file plug was set: parked if the files hold)
            self._discard_file_memos(entry, hashed_before)
            entry.file_state = file_state
        else:  # (a key that left the cache holds nothing: forgotten, so the record stays small)
            self._set_file_memos(entry, {key: None for key in entry.file_memos if (key, None) in self.cache})
        node_varies = cls.time_dependent or cls.stateful
        fps = struct.pack("<d", self.fps)  # time = frame / fps: a frame means another time at another fps
        entry.node_digest = digest(b"node", entry.type_digest, fps,
                                   *(p.encode() + input_digests[p] for p in cls.inputs))
        for output, declaration in cls.outputs.items():
            depends = declaration.depends_on if declaration.depends_on is not None else tuple(cls.inputs)
            entry.digests[output] = digest(b"out", entry.type_digest, fps, output.encode(),
                                           *(p.encode() + input_digests[p] for p in depends))
            entry.varies[output] = bool(node_varies or any(input_varies[p] for p in depends))
        entry.passthrough = None
        if issubclass(cls, Deformer) and "out" in cls.outputs:
            switches = [(kind, payload) for plug, kind, payload in recipe if plug in ("enabled", "envelope")]
            if all(kind == _CONSTANT for kind, _ in switches):
                enabled = self._constant(recipe, "enabled")
                envelope = self._constant(recipe, "envelope")
                if not enabled or envelope == 0.0:
                    entry.passthrough = "always"
                    entry.digests["out"] = input_digests["mesh"]
                    entry.varies["out"] = input_varies["mesh"]
            else:
                entry.passthrough = "check"
        if cls.stateful and (entry.states is None or entry.states.digest != entry.node_digest):
            entry.states = _States(entry.node_digest)

    @staticmethod
    def _constant(recipe, plug):
        for name, kind, payload in recipe:
            if name == plug:
                return payload
        return None


def working_points(inputs: Inputs, plug: str = "mesh", copy=None) -> np.ndarray:
    """A writeable #V by 3 float64 array holding the points of mesh input ``plug``, for a
    deformer that moves some of them and leaves the rest (its result's points, handed over
    with :func:`~rigraph.values.frozen`).

    It is the input's own memory, with no copy, when the node type names the plug in its class
    attribute ``works_in_place`` and the engine found that nobody else holds or will read that
    mesh (an intermediate mesh of a stack that only this deformer reads; see
    ``Graph._grant``); otherwise a fresh copy, made by ``copy`` (called with the points; it
    must return a writeable C-ordered float64 array) or by numpy. Either way the input mesh
    must not be read after writing, and the node must not combine it with its result
    (``applies_envelope`` true). Call it once per compute.
    """
    mesh = inputs[plug]
    engine = getattr(inputs, "_engine", None)
    granted = engine[0]._grants.pop(id(inputs), None) if engine is not None else None
    if granted is not None and granted is mesh.points:
        granted.flags.writeable = True
        engine[0].buffers_reused += 1
        return granted
    if copy is not None:
        return copy(mesh.points)
    return np.array(mesh.points, dtype=np.float64, order="C")


def _moved(files, seen: dict) -> bool:
    """Whether one of ``files`` ((path, signature) as hashed) has another signature now; ``seen``
    keeps the signatures taken, so a pull stats each file once however many nodes read it."""
    for path, signature in files:
        now = seen.get(path, MISSING)
        if now is MISSING:
            now = seen[path] = file_signature(path)
        if now != signature:
            return True
    return False


def _handed_out(value):
    """A value as the engine hands it to callers: arrays and frozen values are read-only already;
    lists and dicts are copied, so editing one never changes what its hash stands for."""
    if isinstance(value, (list, dict)):
        return copy.deepcopy(value)
    return value


_default_digests: dict[tuple, bytes] = {}


def _default_digest(cls, plug, value) -> bytes:
    key = (cls, plug)
    known = _default_digests.get(key)
    if known is None:
        known = _default_digests[key] = value_digest(value)
    return known


class _Missing:
    """Stands for a required input that is neither connected nor set; raises when read."""

    __slots__ = ("node", "plug")

    def __init__(self, node: str, plug: str):
        self.node, self.plug = node, plug

    def __call__(self, frame):
        raise ComputeError(self.node, self.plug, frame,
                           ValueError("required input is neither connected nor set"))

    def __repr__(self):
        return f"<missing {self.node}.{self.plug}>"
