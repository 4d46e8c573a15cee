"""The public Python API: load a rig file, edit it, evaluate it, save it."""
from __future__ import annotations

import copy
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import yaml

from .animation import Animated, is_animation_spec
from .errors import GraphError, RigFileError
from .graph import Graph, split_plug
from .node import unknown_name_message
from .plugs import is_file_path
from .rigfile import Built, build_rig, read_rig_file


def load(path, check_files: bool = True, cache_bytes: int | None = None, persistent=True) -> "Rig":
    """Read, check and build the rig file at ``path``.

    - ``cache_bytes``: the in-memory cache's budget (default ``RIGRAPH_CACHE_MEMORY``, or 1 GiB).
    - ``persistent``: keep bind-time results on disk between processes (True: the folder that
      ``RIGRAPH_CACHE`` names, by default the user's cache folder; False: off; or a
      :class:`~rigraph.cache.DiskCache`).

    Raises :class:`~rigraph.errors.RigFileError` listing every problem of the file, each as
    ``file:line: dotted.path: message``.
    """
    options = {"cache_bytes": cache_bytes, "persistent": persistent}
    return Rig(read_rig_file(path, check_files=check_files, graph_options=options))


def loads(text: str, base=None, filename: str = "<string>", cache_bytes: int | None = None,
          persistent=True) -> "Rig":
    """Build a rig from rig-file text; relative paths resolve against ``base`` (default: cwd).
    ``cache_bytes`` and ``persistent`` as for :func:`load`."""
    options = {"cache_bytes": cache_bytes, "persistent": persistent}
    return Rig(build_rig(text, filename, Path(base) if base else None, graph_options=options))


class Rig:
    """A loaded rig: its graph, its outputs, and the rig-file document it came from.

    - ``graph``: the :class:`~rigraph.graph.Graph` (stacks and composite entries expanded into
      plain nodes, named ``entry/inner`` inside a composite).
    - ``outputs``: rig output name -> graph plug.
    """

    def __init__(self, built: Built):
        self._built = built
        self.graph: Graph = built.graph
        self.outputs: dict[str, str] = dict(built.outputs)
        self.name: str = built.spec.get("name", "")
        self.fps: float = self.graph.fps
        self.path = built.filename
        self.view: dict | None = built.view
        self._output_plugs = list(self.outputs.values())
        self._output_names = list(self.outputs)

    # ------------------------------------------------------------------ evaluation

    @property
    def frame_range(self) -> tuple[int, int]:
        """The rig file's ``frames`` (default 1 to 1)."""
        return tuple(self._built.frames) if self._built.frames else (1, 1)

    def evaluate(self, frame: float | None = None, time: float | None = None) -> dict:
        """Every rig output at ``frame`` (or at ``time`` seconds, ``frame = time * fps``).

        With neither, the first frame of the rig's range. Values are read-only.
        """
        if frame is not None and time is not None:
            raise ValueError("give frame or time, not both")
        if time is not None:
            frame = float(time) * self.fps
        elif frame is None:
            frame = self.frame_range[0]
        values = self.graph.pull_many(self._output_plugs, float(frame))
        return dict(zip(self._output_names, values))

    def frames(self, start: int | None = None, end: int | None = None, step: int = 1) -> Iterator[tuple[int, dict]]:
        """Yield ``(frame, outputs)`` for each frame from ``start`` to ``end`` inclusive."""
        first, last = self.frame_range
        start = first if start is None else start
        end = last if end is None else end
        if end < start:
            raise ValueError(f"the frame range {start}-{end} is inverted: give start <= end")
        for frame in range(int(start), int(end) + 1, int(step)):
            yield frame, self.evaluate(frame)

    def pull(self, plug: str, frame: float | None = None):
        """Any plug's value (``node.plug``, ``stack.out``, or a composite's ``entry.view``)."""
        frame = self.frame_range[0] if frame is None else frame
        return self.graph.pull(self.resolve(plug), float(frame))

    def compute_counts(self) -> dict[str, int]:
        """Computes since load per node; a composite entry also gets the sum of its inner nodes."""
        counts = self.graph.compute_counts()
        for entry, members in self._built.groups.items():
            counts[entry] = sum(counts.get(member, 0) for member in members)
        return counts

    def read_counts(self) -> dict[str, int]:
        """Outputs read from the persistent cache (not computed) since load, per node; a composite
        entry also gets the sum of its inner nodes."""
        counts = self.graph.read_counts()
        for entry, members in self._built.groups.items():
            counts[entry] = sum(counts.get(member, 0) for member in members)
        return counts

    def compute_seconds(self) -> dict[str, float]:
        seconds = self.graph.compute_seconds()
        for entry, members in self._built.groups.items():
            seconds[entry] = sum(seconds.get(member, 0.0) for member in members)
        return seconds

    # ------------------------------------------------------------------ edits

    def set(self, target: str, value) -> None:
        """Set a param: ``node.plug``, or ``entry.param`` of a composite entry (which reaches the
        inner nodes that own it). ``value`` may be keyframes ``{keys: [...], interpolation}``."""
        plugs, home = self._owners(target)
        with self.graph.batch():
            for plug in plugs:
                declaration = type(self.graph.node(split_plug(plug)[0])).input(split_plug(plug)[1])
                graph_value = value
                if is_animation_spec(value):
                    graph_value = Animated(value["keys"], value.get("interpolation", "linear"))
                elif is_file_path(declaration.tp) and isinstance(value, (str, os.PathLike)):
                    graph_value = str((Path(self._built.base) / value).resolve())
                self.graph.set(plug, graph_value)
        if home is not None:
            params = self._spec_at(home[0], create=True)
            params[home[1]] = _plain(value)

    def get(self, target: str):
        """The value set on a param (keyframes as an Animated), or its default."""
        plugs, _ = self._owners(target)
        return self.graph.value(plugs[0])

    @contextmanager
    def batch(self):
        """Make many edits and propagate dirtiness once."""
        with self.graph.batch():
            yield self

    def connect(self, source: str, target: str) -> None:
        """Connect ``source`` (``node.plug`` or ``stack.out``) to input ``target`` of a top-level
        node or plain stack entry; the rig-file document follows, so ``save`` keeps it."""
        target_plugs, home = self._owners(target)
        for plug in target_plugs:
            self.graph.connect(self.resolve(source), plug)
        if home is not None:
            entry = self._spec_at(home[0][:-1])
            entry.setdefault("inputs", {})[home[1]] = source
            entry.get("params", {}).pop(home[1], None)

    def disconnect(self, target: str) -> None:
        target_plugs, home = self._owners(target)
        for plug in target_plugs:
            self.graph.disconnect(plug)
        if home is not None:
            entry = self._spec_at(home[0][:-1])
            entry.get("inputs", {}).pop(home[1], None)

    def resolve(self, plug: str) -> str:
        """The graph plug a rig-level name stands for (``stack.out`` -> its last entry's out)."""
        if plug in self._built.aliases:
            return self._built.aliases[plug][0]
        name, output = split_plug(plug)
        views = self._built.views.get(name)
        if views is not None:
            if output in views:
                return views[output]
            raise GraphError(unknown_name_message(f"{name} has no output", output, ["out", *views]))
        return plug

    def where(self, node: str) -> str | None:
        """``file:line: dotted.path`` of the rig-file mapping that made graph node ``node``."""
        path = self._built.node_paths.get(node)
        if path is None:
            return None
        from .yamlio import dotted, line_of

        line = line_of(self._built.lines, path)
        return f"{self._built.filename}:{line}: {dotted(path)}" if line else f"{self._built.filename}: {dotted(path)}"

    def views(self, entry: str) -> dict[str, str]:
        """A composite entry's viewer plugs (reference curve, weights...)."""
        return dict(self._built.views.get(entry, {}))

    @property
    def stacks(self) -> dict[str, dict]:
        """Each stack: ``source`` (plug), ``entries`` (names), ``kinematic`` and ``out`` plugs."""
        return copy.deepcopy(self._built.stacks)

    @property
    def composites(self) -> dict[str, list[str]]:
        """Each composite entry and its inner nodes."""
        return copy.deepcopy(self._built.groups)

    def _owners(self, target: str):
        aliases = self._built.aliases
        if target in aliases:
            plugs = aliases[target]
            return plugs, self._built.homes.get(plugs[0])
        name, plug = split_plug(target)
        if name in self._built.groups:
            known = [alias.split(".", 1)[1] for alias in aliases if alias.startswith(name + ".")]
            if plug in self._built.structural.get(name, ()):
                raise GraphError(f"{target} changes how {name!r} is wired: edit it in the rig file and load "
                                 f"the file again")
            raise GraphError(unknown_name_message(f"{name} has no param", plug, known))
        home = self._built.homes.get(target)
        if home is not None:
            entry_param = self._alias_for_home(home)
            if entry_param is not None:
                return aliases[entry_param], home
        self.graph.value(target)  # raises a helpful error for unknown nodes and plugs
        if home is None:
            home = self._default_home(name, plug)
        return [target], home

    def _alias_for_home(self, home):
        for alias, plugs in self._built.aliases.items():
            if len(plugs) > 1 and self._built.homes.get(plugs[0]) == home:
                return alias
        return None

    def _default_home(self, name, plug):
        """Where in the rig-file document a node's params live, for a plug not set in the file."""
        path = self._built.node_paths.get(name)
        return (tuple(path) + ("params",), plug) if path is not None else None

    def _spec_at(self, path, create: bool = False):
        node = self._built.spec
        for part in path:
            if isinstance(node, dict) and part not in node and create:
                node[part] = {}
            node = node[part]
        return node

    # ------------------------------------------------------------------ files

    def document(self) -> dict:
        """The rig-file document as it stands after the edits made through this object."""
        return copy.deepcopy(self._built.spec)

    def save(self, path) -> None:
        """Write a rig file that loads back to the same graph (file paths re-relativized)."""
        from .formats import atomic_path

        path = Path(path)
        document = self._relocated(path.resolve().parent)
        text = yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=100)
        with atomic_path(path) as temporary:
            temporary.write_text(text, encoding="utf-8")

    def _relocated(self, folder: Path) -> dict:
        document = self.document()
        for plug, (params_path, key) in self._built.homes.items():
            name, plug_name = split_plug(plug)
            if name not in self.graph:
                continue
            declaration = type(self.graph.node(name)).inputs.get(plug_name)
            if declaration is None or not is_file_path(declaration.tp):
                continue
            try:
                params = _walk(document, params_path)
            except (KeyError, IndexError, TypeError):
                continue
            if isinstance(params, dict) and isinstance(params.get(key), str):
                absolute = (Path(self._built.base) / params[key]).resolve()
                params[key] = os.path.relpath(absolute, folder)
        return document

    def __repr__(self):
        return f"<Rig {self.name!r}: {len(self.graph.node_names)} nodes, outputs {list(self.outputs)}>"


def _walk(document, path):
    for part in path:
        document = document[part]
    return document


def _plain(value):
    """A value as plain YAML data."""
    if isinstance(value, Animated):
        return value.to_spec()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


__all__ = ["Rig", "load", "loads", "RigFileError"]
