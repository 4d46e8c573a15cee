"""Node types: declared plugs, a ``compute`` that maps inputs to outputs.

A node type is a class with :class:`~rigraph.plugs.In` and :class:`~rigraph.plugs.Out`
attributes and a ``compute(self, i)`` method: ``i`` holds one attribute per input plug (the
connected or set value at the frame being evaluated) and ``i.context`` (frame, time, fps);
``compute`` returns a dict with one entry per output plug. Nodes hold no per-frame state: the
engine owns caching, and state across frames goes through ``previous`` (see ``stateful``).
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field

import numpy as np

from .plugs import In, Out
from .values import Mesh, frozen


@dataclass(frozen=True)
class Context:
    """Where in time an evaluation happens: ``time = frame / fps`` (seconds)."""

    frame: float
    fps: float = 24.0

    @property
    def time(self) -> float:
        return self.frame / self.fps

    def at(self, frame: float) -> "Context":
        return Context(frame, self.fps)


class Inputs(dict):
    """The input values of one compute, readable as attributes (``i.iterations``)."""

    # set by the engine: (graph, entry, context); and the memos a compute of a node that reads
    # files built, to drop should a file change while it was read (Graph._compute)
    __slots__ = ("_engine", "_built")

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no input plug {name!r}") from None

    def memo(self, name: str, build, *plugs: str, persist: bool = True, shared: bool = False):
        """Bind-time data derived from some inputs, computed once and kept in the engine's cache.

        ``build()`` makes the value; ``plugs`` name the inputs it depends on (default: all), and
        their hashes key it, so it is rebuilt exactly when their content changes (never by
        identity). Use it for what several computes of a node share and that is not an output
        of its own: a solver's mesh data, a file's parsed document. ``persist`` lets the
        persistent cache keep it between processes (needs a picklable value). ``shared`` lets
        every node type of the same package share the entry (a file parsed once for the mesh
        node and the animation node); ``name`` must then say what it is across the package
        (``"gltf_document"``). Outside an engine (a node called directly) it just builds.
        """
        engine = getattr(self, "_engine", None)
        if engine is None:
            return build()
        graph, entry, context = engine
        return graph._memo(entry, context, name, build, plugs, persist, shared, self)

    def varies(self, plug: str) -> bool:
        """Whether input ``plug`` may change from frame to frame (it is connected to an output
        that does, or keyframed), so bind-time data derived from it would be rebuilt every
        frame. True outside an engine (a node called directly), where nothing says otherwise."""
        engine = getattr(self, "_engine", None)
        if engine is None:
            return True
        varies = engine[1].input_varies
        if plug not in varies:
            raise AttributeError(f"{engine[1].node.name} has no input plug {plug!r}")
        return varies[plug]


@dataclass
class Inspection:
    """What :meth:`Node.inspect` found: ``facts`` per output, and ``problems`` and ``warnings``
    as ``(plug, message)`` (the plug the message is about, or "" for the node as a whole)."""

    facts: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


class Node:
    """Base of every node type.

    Class attributes a node type may set:

    - ``time_dependent``: its outputs change with the frame even when its inputs do not (an
      animation reader). Nodes downstream of it, or with keyframed params, follow automatically.
    - ``stateful``: its output at frame ``f`` depends on its own state at ``f - 1`` (dynamics).
      Such a node defines ``compute(self, i, previous)`` returning ``(outputs, state)``;
      ``previous`` is None at or before its start frame: the ``start_frame`` input when the
      node declares one, else ``simulation_start(i)`` (frame 1 by default). The engine keeps
      checkpoints of the state and re-simulates from the nearest one when a state is missing, so
      results never depend on evaluation order.
    - ``uses_name``: its results depend on the node's name (a mesh named after its node, primvars
      named after it). Results are cached by content, and the name is not content unless this
      says so.
    - ``version``: part of every cache key of the type; bump it when results change.
    """

    type_name: str = ""
    version: int = 1
    time_dependent: bool = False
    stateful: bool = False
    uses_name: bool = False
    inputs: dict[str, In] = {}
    outputs: dict[str, Out] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        inputs, outputs = {}, {}
        for base in reversed(cls.__mro__[1:]):
            inputs.update(getattr(base, "inputs", {}))
            outputs.update(getattr(base, "outputs", {}))
        for name, value in list(vars(cls).items()):
            if isinstance(value, In):
                inputs[name] = value
            elif isinstance(value, Out):
                outputs[name] = value
        clash = set(inputs) & set(outputs)
        if clash:
            raise TypeError(f"{cls.__name__}: plugs {sorted(clash)} are both inputs and outputs")
        if "context" in inputs:
            raise TypeError(f"{cls.__name__}: 'context' is reserved for the evaluation context")
        for output in outputs.values():
            unknown = [p for p in output.depends_on or () if p not in inputs]
            if unknown:
                raise TypeError(f"{cls.__name__}.{output.name}: depends_on names {unknown}, which are not "
                                f"input plugs of {cls.__name__}")
        cls.inputs, cls.outputs = inputs, outputs

    def __init__(self, name: str):
        self.name = name

    def compute(self, i: Inputs) -> dict:
        raise NotImplementedError(f"{type(self).__name__} does not define compute")

    def simulation_start(self, i: Inputs) -> float:
        """For stateful nodes without a ``start_frame`` input: the frame where the state starts."""
        return 1.0

    @classmethod
    def check(cls, values: dict) -> list[tuple[str, str]]:
        """Cross-plug validation of set values: ``[(plug, message), ...]``; empty when valid.

        Called by ``validate`` and at load with the params a rig file gives (defaults filled in
        for the plugs it leaves out, connected plugs absent).
        """
        return []

    @classmethod
    def inspect(cls, i: Inputs, upstream: dict, rig: dict) -> "Inspection | None":
        """What can be known of this node's outputs without computing, and what is wrong.

        Called by ``validate`` and at load, in graph order, after every node is built. ``i``
        holds the node's unconnected inputs (keyframed ones at the rig's first frame) and
        ``i.memo`` shares bind-time entries with the computes (a parsed file is parsed once);
        ``upstream`` maps each connected input to the facts its source reported (absent when
        the source reports none); ``rig`` has ``fps`` and ``frames`` (or None). May open the
        files the node names; must not do the node's work. Facts are plain data by convention:
        a Mesh output ``{"vertex_count": n}``, a Pose or Skeleton ``{"names": (...)}`` (a Pose
        from an animation also ``"seconds": (first, last)``).
        """
        return None

    @classmethod
    def input(cls, name: str) -> In:
        try:
            return cls.inputs[name]
        except KeyError:
            raise KeyError(unknown_name_message(f"{cls.type_name} has no input plug", name, cls.inputs)) from None

    @classmethod
    def output(cls, name: str) -> Out:
        try:
            return cls.outputs[name]
        except KeyError:
            raise KeyError(unknown_name_message(f"{cls.type_name} has no output plug", name, cls.outputs)) from None

    def __repr__(self):
        return f"<{self.type_name} {self.name!r}>"


class Deformer(Node):
    """A mesh deformer: ``mesh`` in, ``out`` out, with ``enabled`` and ``envelope``.

    Subclasses define ``deform(self, i) -> dict`` returning at least ``out``. When disabled or at
    envelope 0 the input mesh object itself is passed through (bit for bit, sharing memory).
    Otherwise, unless the subclass sets ``applies_envelope = True`` and handles it, the result is
    blended ``in + envelope * (deformed - in)``.
    """

    applies_envelope = False

    mesh = In(Mesh, doc="The mesh to deform.")
    enabled = In(bool, default=True, doc="When off, the input mesh passes through unchanged.")
    envelope = In(float, default=1.0, ge=0.0, le=1.0,
                  doc="How much of the deformation to apply; 0 passes the input mesh through exactly.")
    out = Out(Mesh, doc="The deformed mesh.")

    def compute(self, i):
        if not i.enabled or i.envelope == 0.0:
            return self.passthrough(i)
        result = self.deform(i)
        if not self.applies_envelope and i.envelope != 1.0:
            base = i.mesh.points
            blended = base + i.envelope * (result["out"].points - base)
            result = dict(result, out=result["out"].with_points(frozen(blended)))
        return result

    @classmethod
    def inspect(cls, i, upstream, rig):
        """A deformer keeps its input's vertex count."""
        facts = upstream.get("mesh")
        return Inspection(facts={"out": facts}) if facts else None

    def passthrough(self, i) -> dict:
        """Outputs when the deformer does nothing: ``out`` is the input mesh; other outputs a
        subclass declares must be given by overriding this."""
        return {"out": i.mesh}

    def deform(self, i) -> dict:
        raise NotImplementedError(f"{type(self).__name__} does not define deform")


def unknown_name_message(prefix: str, name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    if not close and known and len(known) <= 12:
        hint = f"; known: {', '.join(sorted(known))}"
    return f"{prefix} {name!r}{hint}"


def as_float_array(value, shape_tail=None) -> np.ndarray:
    """``value`` as a float64 array, checking its trailing shape (for nodes parsing params)."""
    array = np.asarray(value, dtype=np.float64)
    if shape_tail is not None and array.shape[-len(shape_tail):] != tuple(shape_tail):
        raise ValueError(f"expected shape (..., {', '.join(map(str, shape_tail))}), got {array.shape}")
    return array
