"""The dependency graph: nodes, connections, dirty propagation, lazy pull and the cache.

How evaluation works:

- Every node keeps its computed outputs in a cache. A node whose outputs cannot change with the
  frame (it is not ``time_dependent``, has no keyframed value, and nothing upstream of it
  varies) caches them once; a *varying* node caches them per frame (a bounded number of frames).
  A frame change therefore recomputes only varying nodes, and bind-time work is never redone.
- An edit (a value set, a connection made or removed) clears the cache of the edited node and of
  everything downstream of it, nothing else. ``with graph.batch():`` collects many edits and
  propagates once.
- Pulling a plug computes, in topological order, only the upstream nodes whose cache misses.
- A ``stateful`` node receives its own state at the previous frame. States are cached per frame;
  a missing one is re-simulated from the node's start frame, so a result never depends on the
  order frames were evaluated in. Edits upstream clear the states as they clear the cache.
"""
from __future__ import annotations

import contextlib
import time
from typing import Any, Iterable

import networkx as nx
import numpy as np

from .animation import Animated
from .errors import ComputeError, GraphError
from .node import Context, Inputs, Node, unknown_name_message
from .plugs import REQUIRED, type_name, types_compatible
from .registry import get_node_type

_CONSTANT, _ANIMATED, _CONNECTED = 0, 1, 2


class _Entry:
    """The engine's bookkeeping for one node (kept apart from the node object itself)."""

    __slots__ = ("node", "values", "sources", "cache", "states", "count", "seconds", "varying", "recipe",
                 "first_output", "output_names")

    def __init__(self, node: Node):
        self.node = node
        self.values: dict[str, Any] = {}
        self.sources: dict[str, tuple[str, str]] = {}
        self.cache: dict = {}
        self.states: dict = {}
        self.count = 0
        self.seconds = 0.0
        self.varying = False
        self.recipe = None
        self.output_names = tuple(type(node).outputs)
        self.first_output = self.output_names[0] if self.output_names else "compute"


def split_plug(path: str) -> tuple[str, str]:
    """``"node.plug"`` -> ``("node", "plug")``."""
    node, dot, plug = str(path).rpartition(".")
    if not dot or not node or not plug:
        raise GraphError(f"{path!r} is not a plug path: write node.plug")
    return node, plug


class Graph:
    """A directed acyclic graph of nodes.

    - ``fps``: frames per second of the evaluation context (``time = frame / fps``).
    - ``cache_frames``: how many frames of a varying node's outputs stay cached.
    """

    def __init__(self, fps: float = 24.0, cache_frames: int = 24):
        self.fps = float(fps)
        self.cache_frames = int(cache_frames)
        self._entries: dict[str, _Entry] = {}
        self._dag = nx.DiGraph()
        self._plans: dict[str, list[_Entry]] = {}
        self._structure_dirty = True
        self._batch_depth = 0
        self._pending: set[str] = set()

    # ------------------------------------------------------------------ structure

    def add_node(self, name: str, node_type, params: dict | None = None) -> Node:
        """Add a node named ``name`` of ``node_type`` (a registered type name or a Node class)."""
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
        self._entry(name)
        downstream = list(self._dag.successors(name))
        for target in downstream:
            target_entry = self._entries[target]
            for plug, (source, _) in list(target_entry.sources.items()):
                if source == name:
                    del target_entry.sources[plug]
        self._invalidate(downstream)
        self._dag.remove_node(name)
        del self._entries[name]
        self._structure_changed()

    def connect(self, source: str, target: str) -> None:
        """Connect output plug ``source`` ("node.plug") to input plug ``target``; the connection
        replaces a value set on ``target`` (and any earlier connection into it)."""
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
        target_entry.sources[target_plug] = (source_name, source_plug)
        if self._dag.has_edge(source_name, target_name):
            self._dag.edges[source_name, target_name]["plugs"].add((source_plug, target_plug))
        else:
            self._dag.add_edge(source_name, target_name, plugs={(source_plug, target_plug)})
        self._structure_changed()
        self._invalidate([target_name])

    def disconnect(self, target: str) -> None:
        """Remove the connection into input plug ``target``; it falls back to its default."""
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
        self._invalidate([target_name])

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
        was_animated = isinstance(entry.values.get(plug), Animated)
        entry.values[plug] = value
        if was_animated or isinstance(value, Animated):
            self._structure_changed()
        else:
            entry.recipe = None
        self._invalidate([name])

    def unset(self, target: str) -> None:
        """Return input plug ``target`` to its default."""
        name, plug = split_plug(target)
        entry = self._entry(name)
        self._input(entry, plug)
        if entry.values.pop(plug, None) is not None:
            self._structure_changed()
            self._invalidate([name])

    @contextlib.contextmanager
    def batch(self):
        """Collect the edits made inside the block and propagate dirtiness once at its end."""
        self._batch_depth += 1
        try:
            yield self
        finally:
            self._batch_depth -= 1
            if self._batch_depth == 0:
                self._flush()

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
        return entry.values.get(plug, inp.default)

    def set_values(self, name: str) -> dict:
        """The values explicitly set on node ``name`` (not defaults, not connections)."""
        return dict(self._entry(name).values)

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
        return list(nx.topological_sort(self._dag))

    def is_varying(self, name: str) -> bool:
        self._refresh()
        return self._entries[name].varying

    def compute_counts(self) -> dict[str, int]:
        return {name: entry.count for name, entry in self._entries.items()}

    def compute_seconds(self) -> dict[str, float]:
        return {name: entry.seconds for name, entry in self._entries.items()}

    def is_dirty(self, name: str, frame: float | None = None) -> bool:
        """Whether pulling node ``name`` at ``frame`` would recompute it."""
        self._flush()
        self._refresh()
        entry = self._entry(name)
        return (frame if entry.varying else None) not in entry.cache

    # ------------------------------------------------------------------ evaluation

    def pull(self, plug: str, frame: float = 1.0):
        """The value of output plug ``plug`` ("node.plug") at ``frame``."""
        return self.pull_many([plug], frame)[0]

    def pull_many(self, plugs: Iterable[str], frame: float = 1.0) -> list:
        """The values of several output plugs at one frame (each node computed at most once)."""
        self._flush()
        self._refresh()
        context = Context(float(frame), self.fps)
        targets = []
        for plug in plugs:
            name, output = split_plug(plug)
            entry = self._entry(name)
            self._output(entry, output)
            targets.append((entry, output))
        for entry, _ in targets:
            self._run(self._plan(entry.node.name), context)
        return [entry.cache[context.frame if entry.varying else None][output] for entry, output in targets]

    def _run(self, plan: list[_Entry], context: Context) -> None:
        frame = context.frame
        for entry in plan:
            if (frame if entry.varying else None) not in entry.cache:
                self._compute(entry, context)

    def _compute(self, entry: _Entry, context: Context) -> dict:
        frame = context.frame
        key = frame if entry.varying else None
        inputs = Inputs()
        for plug, kind, payload in entry.recipe:
            if kind == _CONNECTED:
                source, output = payload
                cached = source.cache.get(frame if source.varying else None)
                if cached is None:  # evicted meanwhile (a stateful node re-simulated many frames)
                    cached = self._compute(source, context)
                inputs[plug] = cached[output]
            elif kind == _CONSTANT:
                inputs[plug] = payload
            else:
                inputs[plug] = payload(frame)
        inputs["context"] = context
        node = entry.node
        started = time.perf_counter()
        try:
            if node.stateful:
                previous = self._previous_state(entry, inputs, context)
                outputs, state = node.compute(inputs, previous)
            else:
                outputs = node.compute(inputs)
        except ComputeError:
            raise
        except Exception as error:
            raise ComputeError(f"{node.name}.{entry.first_output}: {type(error).__name__}: {error}") from error
        entry.seconds += time.perf_counter() - started
        entry.count += 1
        if type(outputs) is not dict or len(outputs) != len(entry.output_names):
            self._check_outputs(entry, outputs)
        for value in outputs.values():
            if type(value) is np.ndarray and value.flags.writeable:
                value.flags.writeable = False
        if node.stateful:
            entry.states[frame] = state
        cache = entry.cache
        if key is not None and len(cache) >= self.cache_frames:
            del cache[next(iter(cache))]
        cache[key] = outputs
        return outputs

    def _check_outputs(self, entry: _Entry, outputs) -> None:
        where = f"{entry.node.name}.{entry.first_output}"
        if not isinstance(outputs, dict):
            raise ComputeError(f"{where}: compute returned {type(outputs).__name__}, expected a dict of outputs")
        missing = [name for name in entry.output_names if name not in outputs]
        if missing:
            raise ComputeError(f"{entry.node.name}.{missing[0]}: compute did not return output {missing[0]!r}")
        extra = [name for name in outputs if name not in entry.output_names]
        if extra:
            raise ComputeError(f"{where}: compute returned undeclared outputs {extra}")

    def _previous_state(self, entry: _Entry, inputs: Inputs, context: Context):
        """The node's state at ``frame - 1``, re-simulating forward from the last known state (or
        the start frame) when it is missing. None at or before the start frame."""
        start = float(inputs["start_frame"] if "start_frame" in inputs else entry.node.simulation_start(inputs))
        previous = context.frame - 1.0
        if previous < start:
            return None
        if previous in entry.states:
            return entry.states[previous]
        missing = []
        frame = previous
        while frame >= start and frame not in entry.states:
            missing.append(frame)
            frame -= 1.0
        plan = self._plan(entry.node.name)
        for frame in reversed(missing):
            at = context.at(frame)
            self._run(plan, at)
            if frame not in entry.states:  # cached outputs survived but the state did not
                entry.cache.pop(frame, None)
                self._compute(entry, at)
        return entry.states[previous]

    # ------------------------------------------------------------------ bookkeeping

    def _entry(self, name: str) -> _Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise GraphError(unknown_name_message("no node named", name, self._entries)) from None

    @staticmethod
    def _input(entry: _Entry, plug: str):
        try:
            return type(entry.node).input(plug)
        except KeyError as error:
            raise GraphError(f"{entry.node.name}: {error.args[0]}") from None

    @staticmethod
    def _output(entry: _Entry, plug: str):
        try:
            return type(entry.node).output(plug)
        except KeyError as error:
            raise GraphError(f"{entry.node.name}: {error.args[0]}") from None

    def _structure_changed(self) -> None:
        self._structure_dirty = True

    def _invalidate(self, names: Iterable[str]) -> None:
        self._pending.update(names)
        if self._batch_depth == 0:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        roots = [name for name in self._pending if name in self._entries]
        self._pending = set()
        dirty = set(roots)
        for name in roots:
            dirty |= nx.descendants(self._dag, name)
        for name in dirty:
            entry = self._entries[name]
            entry.cache.clear()
            entry.states.clear()

    def _refresh(self) -> None:
        """Recompute what derives from the structure: varying flags, input recipes, plans."""
        if not self._structure_dirty:
            for entry in self._entries.values():
                if entry.recipe is None:
                    entry.recipe = self._recipe(entry)
            return
        order = list(nx.topological_sort(self._dag))
        for name in order:
            entry = self._entries[name]
            node_type = type(entry.node)
            entry.varying = bool(
                node_type.time_dependent
                or node_type.stateful
                or any(isinstance(v, Animated) for v in entry.values.values())
                or any(self._entries[s].varying for s, _ in entry.sources.values())
            )
        for entry in self._entries.values():
            entry.recipe = self._recipe(entry)
        self._plans = {}
        self._structure_dirty = False

    def _recipe(self, entry: _Entry) -> list:
        recipe = []
        for plug, declaration in type(entry.node).inputs.items():
            if plug in entry.sources:
                source, output = entry.sources[plug]
                recipe.append((plug, _CONNECTED, (self._entries[source], output)))
            elif plug in entry.values:
                value = entry.values[plug]
                recipe.append((plug, _ANIMATED, value) if isinstance(value, Animated) else (plug, _CONSTANT, value))
            elif declaration.default is not REQUIRED:
                recipe.append((plug, _CONSTANT, declaration.default))
            else:  # read as a callable, like a keyframed value, so the compute raises
                recipe.append((plug, _ANIMATED, _Missing(f"{entry.node.name}.{plug}")))
        return recipe

    def _plan(self, name: str) -> list[_Entry]:
        plan = self._plans.get(name)
        if plan is None:
            members = nx.ancestors(self._dag, name) | {name}
            plan = [self._entries[n] for n in nx.topological_sort(self._dag.subgraph(members))]
            self._plans[name] = plan
        return plan


class _Missing:
    """Stands for a required input that is neither connected nor set; raises when read."""

    __slots__ = ("where",)

    def __init__(self, where: str):
        self.where = where

    def __call__(self, frame):
        raise ComputeError(f"{self.where}: required input is neither connected nor set")

    def __repr__(self):
        return f"<missing {self.where}>"
