"""Rig files: YAML documents that describe a graph, checked as a whole before anything runs.

The shape (validated by the pydantic models below)::

    rigraph: 1                      # format version
    name: neck
    fps: 24                         # optional, default 24
    frames: [1, 48]                 # optional default frame range for run/render
    nodes:                          # plain nodes: name -> {type, inputs, params}
      body: {type: mesh_file, params: {path: body.obj}}
    stacks:                         # ordered deformers applied to one mesh
      body_deform:
        mesh: body.mesh
        deformers:
          - skin: {type: skin, inputs: {binding: body.binding, pose: anim.pose}}
    outputs: {mesh: body_deform.out}

``inputs`` are connections (``node.plug``), ``params`` are values, keyframed as
``{keys: [[frame, value], ...], interpolation: linear | smooth | step}``. Every problem is
reported at once as ``file:line: dotted.path: message``.
"""
from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

from .animation import Animated, is_animation_spec
from .composite import Composite, InnerNode, Links
from .errors import GraphError, Problem, RigFileError
from .graph import Graph, split_plug
from .node import unknown_name_message
from .plugs import is_file_path, type_name
from .registry import composite_types, get_node_type, node_types
from .yamlio import dotted, line_of, load_yaml

FORMAT_VERSION = 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class NodeSpec(_Strict):
    """A plain node: its type, its connections and its values."""

    type: str = Field(description="A registered node type (see `rigraph nodes`).")
    inputs: dict[str, str] = Field(default_factory=dict, description="Input plug -> 'node.plug' it is connected from.")
    params: dict[str, Any] = Field(default_factory=dict, description="Input plug -> value, or {keys: [[frame, value], ...], interpolation}.")
    doc: str | None = Field(default=None, description="A note for readers of the rig file.")


class MethodSpec(NodeSpec):
    """A resculpt method in a composite's ``methods`` list (curve in, curve out)."""

    name: str | None = Field(default=None, description="Optional name (default: the type, numbered when repeated).")


class EntrySpec(NodeSpec):
    """A stack entry: a deformer, or a composite such as the resculptor."""

    methods: list[MethodSpec] | None = Field(default=None, description="Composite entries only: the resculpt methods, in order.")


class StackSpec(_Strict):
    """An ordered list of deformers applied to one mesh; moving an entry reorders the deformation."""

    mesh: str = Field(description="The source mesh, 'node.plug'.")
    deformers: list[dict[str, EntrySpec]] = Field(description="Entries evaluated top to bottom, each `- name: {type: ...}`.")


class View(_Strict):
    """The camera of `rigraph render`: degrees around +Y from the front (+Z), and above."""

    azimuth: float = Field(default=25.0, description="Degrees around the up axis, from the front.")
    elevation: float = Field(default=10.0, ge=-90, le=90, description="Degrees above the horizon.")


class RigSpec(_Strict):
    """A rig file."""

    rigraph: Literal[1] = Field(description="The rig-file format version.")
    name: str = Field(description="The rig's name.")
    fps: float = Field(default=24.0, gt=0, description="Frames per second; time = frame / fps.")
    frames: tuple[int, int] | None = Field(default=None, description="Default frame range [start, end] for run and render.")
    nodes: dict[str, NodeSpec] = Field(default_factory=dict)
    stacks: dict[str, StackSpec] = Field(default_factory=dict)
    outputs: dict[str, str] = Field(default_factory=dict, description="Output name -> 'node.plug' (default: every stack's result).")
    view: View | None = Field(default=None, description="How `rigraph render` looks at the rig.")


_KEYFRAMES = {
    "type": "object",
    "required": ["keys"],
    "additionalProperties": False,
    "properties": {
        "keys": {"type": "array", "items": {"type": "array", "minItems": 2, "maxItems": 2},
                 "description": "[[frame, value], ...] with increasing frames."},
        "interpolation": {"enum": ["linear", "smooth", "step"], "default": "linear"},
    },
}


def _params_schema(plugs: dict) -> dict:
    """The schema of a node type's (or composite's) ``params``: each settable plug's type,
    bounds, default and doc, or keyframes where the plug is animatable."""
    properties = {}
    for name, plug in plugs.items():
        if not plug.settable:
            continue
        value = dict(plug.adapter.json_schema(), description=plug.doc)
        if not plug.required:
            try:
                value["default"] = plug.default
            except TypeError:
                pass
        properties[name] = {"anyOf": [value, _KEYFRAMES], "description": plug.doc} if plug.animatable else value
    return {"type": "object", "additionalProperties": False, "properties": properties}


def json_schema() -> dict:
    """JSON Schema of rig files (for editors): the file's shape, the registered node types, and
    for each type the params it takes (types, bounds, defaults and docs)."""
    schema = RigSpec.model_json_schema()
    types = node_types()
    composites = composite_types()
    known = sorted(set(types) | set(composites))
    by_type = [{"if": {"properties": {"type": {"const": name}}, "required": ["type"]},
                "then": {"properties": {"params": _params_schema(cls.inputs)}}} for name, cls in types.items()]
    by_type += [{"if": {"properties": {"type": {"const": name}}, "required": ["type"]},
                 "then": {"properties": {"params": _params_schema(composite.params)}}}
                for name, composite in composites.items()]
    schema["$defs"]["ParamsByType"] = {"allOf": by_type}
    method_params = {k: v for composite in composites.values() for k, v in composite.method_params.items()}
    schema["$defs"]["MethodParamsByType"] = {"allOf": [
        {"if": {"properties": {"type": {"const": name}}, "required": ["type"]},
         "then": {"properties": {"params": _params_schema({**cls.inputs, **method_params})}}}
        for name, cls in types.items()]}
    for name in ("NodeSpec", "EntrySpec", "MethodSpec"):
        definition = schema["$defs"].get(name)
        if definition:
            definition["properties"]["type"]["enum"] = known
            by = "MethodParamsByType" if name == "MethodSpec" else "ParamsByType"
            definition["allOf"] = [{"$ref": f"#/$defs/{by}"}]
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "rigraph rig file"
    return schema


class Built:
    """The result of building a rig file: the graph and what maps the file onto it."""

    def __init__(self, graph: Graph, spec: dict, base: Path, filename: str):
        self.graph = graph
        self.spec = spec
        self.base = base
        self.filename = filename
        self.outputs: dict[str, str] = {}
        self.aliases: dict[str, list[str]] = {}  # "entry.param" or "stack.out" -> graph plugs
        self.homes: dict[str, tuple] = {}  # graph plug -> (spec path of the params dict, key)
        self.groups: dict[str, list[str]] = {}  # composite entry -> its inner nodes
        self.views: dict[str, dict] = {}  # composite entry -> viewer plugs
        self.node_paths: dict[str, tuple] = {}  # graph node -> its mapping in the document
        self.structural: dict[str, tuple] = {}  # composite entry -> params that decide its wiring
        self.stacks: dict[str, dict] = {}  # stack -> {source, kinematic, entries, out}
        self.frames: tuple[int, int] | None = None
        self.view: dict | None = None
        self.lines: dict = {}  # document path -> line
        self.spelled: dict[str, str] = {}  # graph input plug -> the source as the file wrote it
        self.wired: set = set()  # every connection the file made, (source, target) graph plugs
        self.warnings: list[Problem] = []  # what loading found worth saying that is not an error
        self.facts: dict = {}  # (node, output) -> what inspection says of it without computing
        self.inspection: dict = {"fps": 24.0, "frames": None}  # the rig's fps and frames, for inspect


def inspect_nodes(graph: Graph, built: Built, names, excluded=frozenset()):
    """Run the ``inspect`` hooks of ``names`` (in graph order) with the facts their sources
    reported (kept in ``built.facts``, which this updates); a node in ``excluded``, or
    downstream of one or of a node with problems, is not asked. Returns ``(problems,
    warnings)``, each a list of ``(node, plug, message)``."""
    rig = built.inspection
    first_frame = float(rig["frames"][0]) if rig.get("frames") else 1.0
    facts = built.facts
    skipped: set[str] = set(excluded)
    problems, warnings = [], []
    for name in names:
        sources = {plug: graph.source(f"{name}.{plug}") for plug in type(graph.node(name)).inputs}
        sources = {plug: source for plug, source in sources.items() if source}
        for key in [key for key in facts if key[0] == name]:
            del facts[key]
        if name in skipped or any(split_plug(source)[0] in skipped for source in sources.values()):
            skipped.add(name)
            continue
        cls = type(graph.node(name))
        upstream = {plug: facts[split_plug(source)] for plug, source in sources.items() if split_plug(source) in facts}
        inputs = graph.inspection_inputs(name, first_frame)
        try:
            found = cls.inspect(inputs, upstream, rig)
        except ValueError as error:
            problems.append((name, "", str(error)))
            skipped.add(name)
            continue
        finally:
            graph.inspection_done(name, inputs)
        if found is None:
            continue
        for output, output_facts in (found.facts or {}).items():
            if output_facts:
                facts[(name, output)] = output_facts
        problems += [(name, plug, message) for plug, message in found.problems]
        if found.problems:
            skipped.add(name)
        warnings += [(name, plug, message) for plug, message in found.warnings]
    return problems, warnings


class _Builder:
    def __init__(self, filename: str, base: Path, lines: dict, check_files: bool, graph_options: dict | None = None):
        self.graph_options = dict(graph_options or {})
        self.filename = filename
        self.base = base
        self.lines = lines
        self.check_files = check_files
        self.problems: list[Problem] = []
        self.skipped: set = set()  # stack entries whose name clashes
        self.failed: set = set()  # names whose problems are already reported

    def problem(self, path, message):
        problem = Problem(self.filename, line_of(self.lines, path), dotted(path), message)
        if problem not in self.problems:  # a composite's copies of one node repeat its problems
            self.problems.append(problem)

    # ------------------------------------------------------------------ whole file

    def build(self, data) -> Built:
        if not isinstance(data, dict):
            self.problem((), "a rig file is a mapping that starts with 'rigraph: 1'")
            raise RigFileError(self.problems)
        try:
            spec = RigSpec.model_validate(data)
        except pydantic.ValidationError as error:
            for item in error.errors():
                self.problem(tuple(item["loc"]), _shape_message(item))
            raise RigFileError(self.problems) from None
        graph = Graph(fps=spec.fps, **self.graph_options)
        built = Built(graph, data, self.base, self.filename)
        built.lines = self.lines
        built.frames = spec.frames
        built.view = spec.view.model_dump() if spec.view else None
        if spec.frames and spec.frames[0] > spec.frames[1]:
            self.problem(("frames",), f"the range {list(spec.frames)} is inverted: give [start, end] with start <= end")
        names: dict[str, tuple] = {}

        def claim(name, path):
            if name in names:
                self.problem(path, f"the name {name!r} is already used at line {line_of(self.lines, names[name])}: "
                                   f"nodes, stacks and stack entries share one namespace")
                return False
            if not _valid_name(name):
                self.problem(path, f"invalid name {name!r}: use letters, digits and '_'")
                return False
            names[name] = path
            return True

        inner: list[InnerNode] = []
        for name, node in spec.nodes.items():
            path = ("nodes", name)
            if claim(name, path):
                inner.append(self.plain(name, node, path))
        for stack_name, stack in spec.stacks.items():
            claim(stack_name, ("stacks", stack_name))
            for index, item in enumerate(stack.deformers):
                path = ("stacks", stack_name, "deformers", index)
                if len(item) != 1:
                    self.problem(path, "each deformer is a one-key mapping: `- name: {type: ...}`")
                    continue
                if not claim(next(iter(item)), path + (next(iter(item)),)):
                    self.skipped.add(path)

        # Plain nodes first (stacks refer to them), then stacks in file order, then the plain
        # nodes' connections (which may read a stack's result).
        added = self.create_nodes(graph, inner, built)
        for stack_name, stack in spec.stacks.items():
            self.stack(graph, built, stack_name, stack)
        self.connect_nodes(graph, [node for node in inner if node.name in added], built)
        outputs = spec.outputs or {name: f"{name}.out" for name in spec.stacks}
        if not outputs:
            self.problem(("outputs",), "the rig has no outputs: add `outputs: {name: node.plug}`")
        for name, target in outputs.items():
            resolved = self.resolve_source(graph, built, target, ("outputs", name))
            if resolved:
                built.outputs[name] = resolved
        self.inspect(graph, built, spec)
        if self.problems:
            raise RigFileError(sorted(self.problems, key=lambda p: p.line or 0))
        built.wired = set(graph.connections())
        return built

    def inspect(self, graph: Graph, built: Built, spec) -> None:
        """Ask every node what it can tell without computing (files it names, names it needs from
        upstream), in graph order; a node with problems already, or downstream of one, is not
        asked, so one mistake is reported once."""
        dotted_paths = {name: dotted(path) for name, path in built.node_paths.items()}
        reported = [problem.path for problem in self.problems]

        def has_problems(name):
            path = dotted_paths.get(name)
            return path is not None and any(p == path or p.startswith((path + ".", path + "[")) for p in reported)

        built.inspection = {"fps": spec.fps, "frames": tuple(spec.frames) if spec.frames else None}
        excluded = {name for name in graph.node_names if name in self.failed or has_problems(name)}
        problems, warnings = inspect_nodes(graph, built, graph.topological_order(), excluded)
        for name, plug, message in problems:
            self.problem(self.plug_path(built, name, plug), message)
        for name, plug, message in warnings:
            path = self.plug_path(built, name, plug)
            built.warnings.append(Problem(self.filename, line_of(self.lines, path), dotted(path), message))

    def plug_path(self, built: Built, name: str, plug: str) -> tuple:
        """Where in the file a node's plug is written (its param or input), or the node."""
        home = built.homes.get(f"{name}.{plug}")
        if home is not None:
            return tuple(home[0]) + (home[1],)
        path = tuple(built.node_paths.get(name, ()))
        for kind in ("params", "inputs"):
            if plug and path + (kind, plug) in self.lines:
                return path + (kind, plug)
        return path

    def plain(self, name, node: NodeSpec, path) -> InnerNode:
        params = {plug: (value, path + ("params", plug)) for plug, value in node.params.items()}
        inputs = {plug: (source, path + ("inputs", plug)) for plug, source in node.inputs.items()}
        return InnerNode(name, node.type, params, inputs, path)

    # ------------------------------------------------------------------ stacks

    def stack(self, graph: Graph, built: Built, stack_name: str, stack: StackSpec):
        path = ("stacks", stack_name)
        source = self.resolve_source(graph, built, stack.mesh, path + ("mesh",))
        previous = source
        kinematic = source
        entries = []
        for index, item in enumerate(stack.deformers):
            if len(item) != 1 or path + ("deformers", index) in self.skipped:
                continue
            entry_name, entry = next(iter(item.items()))
            entry_path = path + ("deformers", index, entry_name)
            composite = composite_types().get(entry.type)
            if composite is not None:
                result = self.composite(graph, built, entry_name, entry, entry_path, composite,
                                        Links(previous or "", source or "", kinematic or ""))
                if result is None:
                    self.failed.add(entry_name)  # reported where it broke: no follow-on errors
                    previous = None
                    continue
                previous = result
            else:
                if entry.methods is not None:
                    self.problem(entry_path + ("methods",), f"only composite entries (such as resculptor) take methods; "
                                                           f"{entry.type!r} is a plain deformer")
                node = self.plain(entry_name, entry, entry_path)
                if "mesh" in node.inputs or "mesh" in node.params:
                    self.problem(entry_path + ("inputs", "mesh"), "a stack entry's mesh is wired by the stack "
                                                                  "(the entry above, or the stack's mesh): remove it")
                    node.inputs.pop("mesh", None)
                    node.params.pop("mesh", None)
                try:
                    deformer = {"mesh", "out"} <= set(get_node_type(entry.type).inputs) | set(
                        get_node_type(entry.type).outputs)
                except KeyError:
                    deformer = True  # an unknown type: reported when the node is made
                if deformer:  # wiring a mesh into a non-deformer would only add a follow-on error
                    node.inputs["mesh"] = (previous or _FAILED, path + ("mesh",))
                added = self.add_nodes(graph, [node], built)
                if entry_name not in added:
                    previous = None
                    continue
                cls = type(graph.node(entry_name))
                if "out" not in cls.outputs or "mesh" not in cls.inputs:
                    self.problem(entry_path + ("type",), f"{entry.type!r} is not a deformer (it needs a mesh input and "
                                                         f"an out output) and cannot stand in a stack")
                    previous = None
                    continue
                previous = kinematic = f"{entry_name}.out"
            entries.append(entry_name)
        built.stacks[stack_name] = {"source": source, "entries": entries, "out": previous, "kinematic": kinematic}
        if previous:
            built.aliases[f"{stack_name}.out"] = [previous]

    def composite(self, graph, built, name, entry: EntrySpec, path, composite: Composite, links: Links):
        for plug in entry.params:
            if plug not in composite.params:
                hint = unknown_name_message(f"{entry.type} has no param", plug, composite.params)
                self.problem(path + ("params", plug), hint)
        for plug in entry.inputs:
            if plug not in composite.inputs:
                hint = unknown_name_message(f"{entry.type} has no input", plug, composite.inputs)
                self.problem(path + ("inputs", plug), hint)
        for plug in set(entry.params) & set(entry.inputs):
            self.problem(path + ("params", plug), f"{plug!r} is given both as a connection (inputs) and a value (params)")
        if not links.mesh:
            return None
        try:
            expansion = composite.expand(name, entry.model_dump(exclude_none=True), path, links)
        except ValueError as error:
            self.problem(path, str(error))
            return None
        added = self.add_nodes(graph, expansion.nodes, built)
        built.groups[name] = [node.name for node in expansion.nodes]
        built.views[name] = dict(expansion.views)
        built.aliases[f"{name}.out"] = [expansion.out]
        built.structural[name] = tuple(p for p in composite.params if p not in expansion.params)
        for param, owners in expansion.params.items():
            built.aliases[f"{name}.{param}"] = [f"{node}.{plug}" for node, plug in owners]
            for node, plug in owners:
                built.homes[f"{node}.{plug}"] = (path + ("params",), param)
        for alias, plugs in expansion.aliases.items():
            node, plug = split_plug(alias)
            if node not in built.node_paths:
                continue
            built.aliases[alias] = list(plugs)
            home = next((built.homes[p] for p in (alias, *plugs) if p in built.homes),
                        (built.node_paths[node] + ("params",), plug))
            for target in (alias, *plugs):
                built.homes.setdefault(target, home)
        if not all(node.name in added for node in expansion.nodes):
            return None
        return expansion.out

    # ------------------------------------------------------------------ nodes

    def add_nodes(self, graph: Graph, inner: list[InnerNode], built: Built) -> set:
        """Add nodes, set their params and connect them; return the names added."""
        added = self.create_nodes(graph, inner, built)
        self.connect_nodes(graph, [node for node in inner if node.name in added], built)
        return added

    def create_nodes(self, graph: Graph, inner: list[InnerNode], built: Built) -> set:
        """Add nodes and set their params (connections come after, so order in the file is free)."""
        added = set()
        for node in inner:
            try:
                cls = get_node_type(node.type)
            except KeyError as error:
                message = error.args[0]
                if node.type in composite_types():
                    message = f"{node.type!r} is a stack entry type: use it inside a stack's deformers"
                self.problem(node.path + ("type",), message)
                self.failed.add(node.name)
                continue
            graph.add_node(node.name, cls)
            added.add(node.name)
            built.node_paths[node.name] = tuple(node.path)
            for plug in set(node.params) & set(node.inputs):
                self.problem(node.params[plug][1], f"{plug!r} is given both as a connection (inputs) and a value (params)")
            values = {}
            failed = False
            for plug, (value, path) in node.params.items():
                if plug in node.inputs:
                    continue
                if plug not in cls.inputs:
                    self.problem(path, unknown_name_message(f"{node.type} has no input plug", plug, cls.inputs))
                    continue
                declaration = cls.inputs[plug]
                if not declaration.settable:
                    self.problem(path, f"{plug!r} takes a {type_name(declaration.tp)}: connect it under inputs")
                    continue
                value = self.param_value(declaration, value, path)
                if value is _INVALID:
                    failed = True
                    continue
                try:
                    graph.set(f"{node.name}.{plug}", value)
                except GraphError as error:
                    self.problem(path, error.args[0].split(": ", 1)[-1])
                    failed = True
                    continue
                values[plug] = value
                if f"{node.name}.{plug}" not in built.homes:
                    built.homes[f"{node.name}.{plug}"] = (path[:-1], plug)
            if failed:  # cross-plug checks would only repeat the problem with a default in its place
                continue
            checked = {p: d.default for p, d in cls.inputs.items() if d.settable and p not in node.inputs}
            checked.update({p: v for p, v in values.items() if not isinstance(v, Animated)})
            for plug, message in cls.check(checked):
                where = node.params[plug][1] if plug in node.params else node.path + ("params",)
                self.problem(where, message)
        return added

    def connect_nodes(self, graph: Graph, inner: list[InnerNode], built: Built) -> None:
        for node in inner:
            cls = type(graph.node(node.name))
            for plug, (source, path) in node.inputs.items():
                if plug not in cls.inputs:
                    self.problem(path, unknown_name_message(f"{node.type} has no input plug", plug, cls.inputs))
                    continue
                self.connect(graph, built, source, f"{node.name}.{plug}", path)
        for node in inner:
            cls = type(graph.node(node.name))
            for plug, declaration in cls.inputs.items():
                if declaration.required and plug not in node.inputs and plug not in node.params \
                        and node.name not in self.failed:
                    kind = "inputs" if not declaration.settable else "params"
                    self.problem(node.path, f"{node.type} needs {plug!r} ({type_name(declaration.tp)}): "
                                            f"give it under {kind}")

    def param_value(self, declaration, value, path):
        if is_animation_spec(value):
            if not declaration.animatable:
                self.problem(path, f"{declaration.name!r} ({type_name(declaration.tp)}) cannot be keyframed")
                return _INVALID
            try:
                return Animated(value["keys"], value.get("interpolation", "linear"))
            except ValueError as error:
                self.problem(path, str(error))
                return _INVALID
        if is_file_path(declaration.tp) and isinstance(value, str):
            resolved = (self.base / os.path.expanduser(value)).resolve()
            if self.check_files and not resolved.exists():
                self.problem(path, f"file not found: {value!r} (resolved to {resolved})")
                return _INVALID
            return str(resolved)
        try:
            return declaration.validate(value)
        except ValueError as error:
            self.problem(path, str(error))
            return _INVALID

    def connect(self, graph: Graph, built: Built, source: str, target: str, path) -> None:
        resolved = self.resolve_source(graph, built, source, path)
        if not resolved:
            return
        try:
            graph.connect(resolved, target)
        except GraphError as error:
            self.problem(path, error.args[0])
            return
        built.spelled[target] = source

    def resolve_source(self, graph: Graph, built: Built, source: str, path) -> str | None:
        """An output plug named in the file (``node.plug``, or ``stack.out``) as a graph plug."""
        if source is _FAILED or (isinstance(source, str) and source.partition(".")[0] in self.failed):
            return None  # already reported where it failed
        if not isinstance(source, str) or source.count(".") != 1:
            self.problem(path, f"{source!r} is not a connection: write node.plug")
            return None
        if source in built.aliases:
            return built.aliases[source][0]
        name, plug = split_plug(source)
        if name in built.stacks or name in (self.stack_names or ()):
            if plug != "out":
                self.problem(path, f"a stack has one output, 'out': write {name}.out")
                return None
            if name in built.stacks:
                self.failed.add(name)
                return None  # the stack has errors, reported where they are
            self.problem(path, f"{source} is used before the stack {name!r} is defined (or the stack has errors); "
                               f"stacks are built in file order")
            return None
        if name in built.groups:
            return self._composite_output(built, name, plug, path)
        if name not in graph:
            known = list(graph.node_names) + list(built.stacks)
            self.problem(path, unknown_name_message("no node named", name, [n for n in known if "/" not in n]))
            return None
        cls = type(graph.node(name))
        if plug not in cls.outputs:
            self.problem(path, unknown_name_message(f"{name} ({cls.type_name}) has no output plug", plug, cls.outputs))
            return None
        return source

    def _composite_output(self, built, name, plug, path):
        views = built.views.get(name, {})
        if plug == "out" and f"{name}.out" in built.aliases:
            return built.aliases[f"{name}.out"][0]
        if plug in views:
            return views[plug]
        self.problem(path, unknown_name_message(f"{name} has no output", plug, ["out", *views]))
        return None

    stack_names: tuple = ()


_INVALID = object()
_FAILED = "<failed>"


def _valid_name(name) -> bool:
    return isinstance(name, str) and name.replace("_", "a").isalnum() and not name[0].isdigit()


def _shape_message(item) -> str:
    kind = item.get("type", "")
    loc = item.get("loc", ())
    if kind == "extra_forbidden":
        field = loc[-1] if loc else "?"
        allowed = {
            1: ["rigraph", "name", "fps", "frames", "nodes", "stacks", "outputs", "view"],
        }.get(len(loc))
        if len(loc) >= 2 and loc[0] == "nodes":
            allowed = ["type", "inputs", "params", "doc"]
        elif len(loc) >= 2 and loc[0] == "stacks":
            allowed = ["mesh", "deformers"] if len(loc) == 3 else ["type", "inputs", "params", "methods", "doc", "name"]
        close = difflib.get_close_matches(str(field), allowed or [], n=1)
        hint = f"; did you mean {close[0]!r}?" if close else (f"; allowed: {', '.join(allowed)}" if allowed else "")
        return f"unknown key {field!r}{hint}"
    if kind == "missing":
        return f"{loc[-1]!r} is required" if loc else "a value is required"
    if kind == "literal_error" and loc == ("rigraph",):
        return (f"this reader knows rig-file format {FORMAT_VERSION}, the file says {item.get('input')!r}: "
                f"write `rigraph: {FORMAT_VERSION}` (a newer rigraph may read a newer format)")
    message = item.get("msg", "invalid")
    return message[0].lower() + message[1:]


def read_rig_file(path, check_files: bool = True, graph_options: dict | None = None) -> Built:
    """Read, check and build a rig file; raise :class:`RigFileError` listing every problem."""
    path = Path(path)
    filename = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RigFileError([Problem(filename, None, "", f"rig file not found (resolved to {path.resolve()})")]) from None
    except (OSError, UnicodeDecodeError) as error:
        raise RigFileError([Problem(filename, None, "", f"cannot read the rig file: {error}")]) from None
    return build_rig(text, filename, path.resolve().parent, check_files=check_files, graph_options=graph_options)


def build_rig(text: str, filename: str = "<string>", base: Path | None = None, check_files: bool = True,
              graph_options: dict | None = None) -> Built:
    """Build a rig from rig-file text; ``graph_options`` go to :class:`~rigraph.graph.Graph`
    (``cache_bytes``, ``persistent``)."""
    data, lines = load_yaml(text, filename)
    builder = _Builder(filename, Path(base or Path.cwd()), lines, check_files, graph_options)
    if isinstance(data, dict) and isinstance(data.get("stacks"), dict):
        builder.stack_names = tuple(data["stacks"])
    return builder.build(data)
