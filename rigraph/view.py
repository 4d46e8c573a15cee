"""``rigraph view``: a rig in the browser, with a timeline and live params.

The page is viser's (a three.js client that viser ships and serves itself; no outside network).
It shows each stack's result, shaded, with toggles for the kinematic mesh as a ghost, the
reference (the bind mesh, turned upright as in the pictures and set beside the result), each
resculptor's kinematic and resculpted curves, and a colouring by a resculptor's weights or by
how far the resculptors moved the mesh. A timeline slider and play/pause run over the rig's
frame range at its fps.

The controls are generated from the plug declarations (:func:`editable_params`): every settable
input of every node and stack entry that is not connected, a composite entry's params, and its
inner method nodes' own plugs. Numbers bounded on both sides get sliders within the bounds,
other numbers a number field; ``Literal`` plugs a dropdown, booleans a checkbox, strings and
paths a text field, and anything else (lists, mappings) a text field holding the value in YAML
flow style. A keyframed param shows its value at the current frame; an edit overrides its keys
with that constant, and "restore keyframes" brings the keys back.

Everything goes through the public API: edits through ``Rig.set`` (which validates them: a value
out of bounds is refused, the page says why, and the rig is left as it was), frames through the
graph's ``pull_many``, the status line from differences of ``Rig.compute_counts()`` (the nodes an
edit or a frame change recomputed, and the time it took), "save" through ``Rig.save``. A compute
error is shown in the page and the server keeps running.

Edits and frames from the page are queued and applied by one worker thread in order; whatever
arrived while it was busy is applied together, with one evaluation (dragging a slider over a
resculptor's falloff re-binds once per pass, not once per pixel).
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import queue
import threading
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .animation import Animated
from .plugs import is_file_path
from .registry import composite_types

#: Colour of the result (a clay a little darker than the pictures': three.js lights it brighter),
#: its ghost and its reference, as RGB 0-255.
CLAY = (178, 162, 142)
GHOST = (63, 111, 181)
REFERENCE = (190, 190, 196)
#: Curve colours: kinematic, resculpted, reference.
CURVES = {"kinematic_curve": (21, 101, 192), "resculpted_curve": (198, 40, 40), "reference_curve": (46, 125, 50)}
#: Names of recomputed nodes listed in the status line (the count is always given).
LISTED = 8


# ---------------------------------------------------------------------------- what can be edited

@dataclass
class Param:
    """One editable param: ``target`` for ``Rig.set`` (``node.plug`` or ``entry.param``), its
    declaration (an :class:`~rigraph.plugs.In`), and the label shown."""

    target: str
    declaration: object
    label: str


@dataclass
class Group:
    """The params of one node or stack entry (``title``), and of its inner nodes (``inner``)."""

    title: str
    params: list = field(default_factory=list)
    inner: list = field(default_factory=list)


def editable_params(rig) -> list[Group]:
    """Every param of ``rig`` that a value can be given to, grouped by node and stack entry, in
    the rig file's order: settable plugs that are not connected, a composite entry's params, and
    its inner nodes' own plugs (those that are not already the entry's params)."""
    graph = rig.graph
    composites = rig.composites
    document = rig.document()
    entry_types = {}
    for stack in (document.get("stacks") or {}).values():
        for item in stack.get("deformers") or []:
            for entry, spec in item.items():
                entry_types[entry] = spec.get("type", "")

    def plain(name, skip=()):
        node = graph.node(name)
        params = []
        for plug, declaration in type(node).inputs.items():
            if plug in skip or not declaration.settable or graph.source(f"{name}.{plug}") is not None:
                continue
            params.append(Param(f"{name}.{plug}", declaration, plug))
        return params

    groups = []
    entry_of = {member: entry for entry, members in composites.items() for member in members}
    order = list(dict.fromkeys(entry_of.get(name, name) for name in graph.node_names))  # the graph's order
    for name in order:
        if name in composites:
            composite = composite_types().get(entry_types.get(name, ""))
            declared = composite.params if composite is not None else {}
            group = Group(f"{name} ({entry_types.get(name, 'composite')})",
                          [Param(f"{name}.{param}", declaration, param) for param, declaration in declared.items()
                           if param not in _structural(rig, name, param)])
            for member in composites[name]:
                params = plain(member, skip=declared)
                if params:
                    group.inner.append(Group(f"{member} ({graph.node(member).type_name})", params))
        else:
            group = Group(f"{name} ({graph.node(name).type_name})", plain(name))
        if group.params or group.inner:
            groups.append(group)
    return groups


def _structural(rig, entry, param) -> set:
    """{param} when ``entry.param`` decides the entry's wiring (``Rig.set`` refuses it), else {}."""
    try:
        rig.get(f"{entry}.{param}")
    except (ValueError, KeyError):
        return {param}
    return set()


def _plain_type(tp):
    while typing.get_origin(tp) is typing.Annotated and not is_file_path(tp):
        tp = typing.get_args(tp)[0]
    return tp


def widget_kind(declaration) -> str:
    """How a param is edited: slider, number, checkbox, dropdown, text or yaml."""
    tp = _plain_type(declaration.tp)
    if tp is bool:
        return "checkbox"
    if typing.get_origin(tp) is typing.Literal:
        return "dropdown"
    if tp in (int, float):
        bounds = declaration.bounds
        has_low, has_high = ("ge" in bounds or "gt" in bounds), ("le" in bounds or "lt" in bounds)
        return "slider" if has_low and has_high else "number"
    if tp is str or is_file_path(declaration.tp):
        return "text"
    return "yaml"


def number_range(declaration, value):
    """(low, high, step) of a number or slider widget: the plug's bounds (an open bound moved in
    by one step), None where unbounded; ints step by 1, floats by about a hundredth of the range
    (or of the value, when unbounded)."""
    tp = _plain_type(declaration.tp)
    bounds = declaration.bounds
    low = bounds.get("ge", bounds.get("gt"))
    high = bounds.get("le", bounds.get("lt"))
    if tp is int:
        step = 1
    else:
        span = (high - low) if low is not None and high is not None else abs(float(value or 0.0)) or 1.0
        step = 10.0 ** math.floor(math.log10(span / 100.0)) if span > 0 else 0.01
    if "gt" in bounds:
        low = low + step
    if "lt" in bounds:
        high = high - step
    if tp is int:
        low = None if low is None else int(math.ceil(low))
        high = None if high is None else int(math.floor(high))
    return low, high, step


def to_widget(value, kind: str):
    """A param's value as its widget holds it."""
    if kind == "checkbox":
        return bool(value)
    if kind == "dropdown":
        return str(value)
    if kind in ("slider", "number"):
        return value
    if kind == "text":
        return "" if value is None else str(value)
    return yaml.safe_dump(_plain(value), default_flow_style=True, width=1 << 20).strip()


def from_widget(text, kind: str, declaration):
    """A widget's value as ``Rig.set`` takes it (``Rig.set`` validates it)."""
    if kind == "dropdown":
        options = {str(option): option for option in typing.get_args(_plain_type(declaration.tp))}
        return options.get(text, text)
    if kind == "yaml":
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f"not YAML: {getattr(error, 'problem', None) or error}") from None
    if kind == "text" and text == "" and declaration.default is None:
        return None  # an empty field is the unset optional value (a path that is not given)
    return text


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


# ---------------------------------------------------------------------------- what is shown

@dataclass
class Shown:
    """What the page shows: ghost, reference, curves per (entry, kind), and the colouring
    ("none", "moved", or "<entry>.weights" / "<entry>.volume_weights")."""

    ghost: bool = False
    reference: bool = False
    curves: set = field(default_factory=set)
    colour: str = "none"


@dataclass
class Picture:
    """One evaluation: per stack, the meshes and curves to show, and the status."""

    frame: float
    stacks: dict
    recomputed: list
    milliseconds: float


class Session:
    """The rig behind the page, and the one place that edits and evaluates it.

    Methods are called from the worker thread only; ``lock`` guards the rig for readers.
    """

    def __init__(self, rig):
        from .viewer import reference_turn

        self.rig = rig
        self.lock = threading.RLock()
        self.frame = float(rig.frame_range[0])
        self.stacks = rig.stacks
        self.entries = {name: [e for e in info["entries"] if e in rig.composites] for name, info in self.stacks.items()}
        self.overridden: dict[str, Animated] = {}  # keyframed params given a constant from the page
        self.turns, self.offsets = {}, {}
        right = camera_of(rig).basis()[0]
        for name, info in self.stacks.items():
            try:
                self.turns[name] = reference_turn(rig, name)
                first = rig.graph.pull_many([info["source"], info["out"]], self.frame)
            except Exception:  # a rig that fails to compute still opens: the page shows the error
                self.turns[name], first = np.eye(3), None
            self.offsets[name] = _beside(*first, self.turns[name], right) if first else np.zeros(3)

    def value(self, target: str, frame: float | None = None):
        """The param's value at ``frame`` (a keyframed one's value there), and whether it is keyed."""
        with self.lock:
            value = self.rig.get(target)
        if isinstance(value, Animated):
            return value(self.frame if frame is None else frame), True
        return value, False

    def set(self, target: str, value) -> None:
        """``Rig.set``: raises ``ValueError`` (a GraphError) when the value is refused, and then
        the rig is as it was. A keyframed param given a constant is remembered for restoring."""
        with self.lock:
            current = self.rig.get(target)
            self.rig.set(target, value)
            if isinstance(current, Animated):
                self.overridden.setdefault(target, current)

    def restore_keyframes(self) -> list[str]:
        with self.lock, self.rig.batch():
            restored = list(self.overridden)
            for target, animated in self.overridden.items():
                self.rig.set(target, animated.to_spec())
            self.overridden.clear()
        return restored

    def save(self, path) -> str:
        with self.lock:
            self.rig.save(path)
        return str(path)

    def evaluate(self, frame: float, shown: Shown) -> Picture:
        """Pull what ``shown`` asks for at ``frame``: per stack ``out``, and as asked ``kinematic``,
        ``reference`` (turned and set beside), ``curves`` {(entry, kind): #S by 3} and ``colors``."""
        from .viewer import _curve_points

        self.frame = float(frame)
        wanted = {}
        for name, info in self.stacks.items():
            wanted[name, "out"] = info["out"]
            if shown.ghost or shown.colour == "moved":
                wanted[name, "kinematic"] = info["kinematic"]
            if shown.reference:
                wanted[name, "reference"] = info["source"]
            for entry in self.entries[name]:
                views = self.rig.views(entry)
                for kind in CURVES:
                    if kind not in views:  # a peer entry (wire, lattice...) shows only the views it has
                        continue
                    if (entry, kind) in shown.curves or (kind == "reference_curve" and shown.reference):
                        wanted[name, entry, kind] = views[kind]
                if shown.colour.startswith(entry + "."):
                    wanted[name, "colors"] = views[shown.colour.split(".", 1)[1]]
        with self.lock:
            before = self.rig.compute_counts()
            started = time.perf_counter()
            values = dict(zip(wanted, self.rig.graph.pull_many(list(wanted.values()), self.frame)))
            milliseconds = 1000.0 * (time.perf_counter() - started)
            after = self.rig.compute_counts()
        composites = self.rig.composites
        recomputed = [n for n, count in after.items() if count > before.get(n, 0) and n not in composites]
        stacks = {}
        for name in self.stacks:
            turn, offset = self.turns[name], self.offsets[name]
            shown_stack = {"out": values[name, "out"], "kinematic": values.get((name, "kinematic")), "curves": {}}
            reference = values.get((name, "reference"))
            if reference is not None:
                shown_stack["reference"] = reference.points @ turn.T + offset
            for key, value in values.items():
                if len(key) == 3 and key[0] == name:
                    points = _curve_points(value)
                    if key[2] == "reference_curve":
                        points = points @ turn.T + offset
                    shown_stack["curves"][key[1], key[2]] = points
            colors = values.get((name, "colors"))
            if shown.colour == "moved" and shown_stack["kinematic"] is not None:
                colors = np.linalg.norm(shown_stack["out"].points - shown_stack["kinematic"].points, axis=1)
            shown_stack["colors"] = None if colors is None else np.asarray(colors, dtype=np.float64)
            stacks[name] = shown_stack
        return Picture(self.frame, stacks, recomputed, milliseconds)


def _beside(reference, result, turn, right) -> np.ndarray:
    """Where to move the turned reference so that it stands to the left of the result as the
    camera sees it (``right``: the picture's right, a horizontal world direction), its bottom on
    the result's bottom (Y), centred with it in depth, a quarter of the result's bounding-box
    diagonal apart (room for the result to move over its clip)."""
    points, target = reference.points @ turn.T, result.points
    up = np.array([0.0, 1.0, 0.0])
    depth = np.cross(right, up)
    along = lambda p, axis: (float((p @ axis).min()), float((p @ axis).max()))  # noqa: E731
    ref_high, low = along(points, right)[1], along(target, right)[0]
    gap = 0.25 * float(np.linalg.norm(target.max(axis=0) - target.min(axis=0)))
    (ref_near, ref_far), (near, far) = along(points, depth), along(target, depth)
    return (right * (low - gap - ref_high) + up * (target[:, 1].min() - points[:, 1].min())
            + depth * 0.5 * (near + far - ref_near - ref_far))


def camera_of(rig):
    """The page's first camera: the rig file's ``view`` (as `rigraph render` uses it), raised to
    12 degrees above the floor at least so that the floor reads as one."""
    from .render import Camera

    view = rig.view or {}
    return Camera(max(float(view.get("elevation", 10.0)), 12.0), float(view.get("azimuth", 25.0)))


def colors_of(values: np.ndarray, floor: float) -> np.ndarray:
    """#V by 4 RGBA bytes of ``values`` through the pictures' weights colormap, from 0 to their
    largest value (at least ``floor``), in linear light as glTF's vertex colours are (the
    colormap's sRGB colours would show washed out)."""
    from .render import WEIGHTS_COLORMAP

    finite = values[np.isfinite(values)]
    high = max(float(finite.max()) if finite.size else 0.0, floor) or 1.0
    rgba = WEIGHTS_COLORMAP(np.clip(np.nan_to_num(values) / high, 0.0, 1.0))
    rgb = rgba[:, :3]
    rgba[:, :3] = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.round(rgba * 255).astype(np.uint8)


def status_line(picture: Picture) -> str:
    names = picture.recomputed
    listed = ", ".join(names[:LISTED]) + (f" and {len(names) - LISTED} more" if len(names) > LISTED else "")
    return (f"frame {picture.frame:g} · {picture.milliseconds:.1f} ms · recomputed {len(names)} "
            f"node{'s' if len(names) != 1 else ''}" + (f": {listed}" if names else ""))


# ---------------------------------------------------------------------------- the page

class _Control:
    def __init__(self, param: Param, kind: str, handle, keyed: bool):
        self.param, self.kind, self.handle, self.keyed = param, kind, handle, keyed


class Viewer:
    """The viser page of a :class:`Session`; see the module's doc."""

    def __init__(self, rig, server):
        self.rig = rig
        self.session = Session(rig)
        self.server = server
        self.shown = Shown()
        self.shown_lock = threading.Lock()  # the toggles change on viser's threads, the worker reads them
        self.requests: queue.Queue = queue.Queue()
        self.quiet = threading.local()  # set while the server itself assigns a widget's value
        self.controls: dict[str, _Control] = {}
        self.notice = ""  # the last refusal or save, until the next accepted edit
        self.playing = threading.Event()
        self.stopped = threading.Event()
        self.nodes = {}  # scene node name -> its handle
        self._build()
        self.worker = threading.Thread(target=self._work, name="rigraph-view", daemon=True)
        self.worker.start()
        threading.Thread(target=self._play, name="rigraph-view-play", daemon=True).start()
        self.requests.put(("frame", self.session.frame))

    # ---------------------------------------------------------------- building the page

    def _build(self):
        gui, rig = self.server.gui, self.rig
        self.server.scene.set_up_direction("+y")
        gui.configure_theme(control_width="large", show_share_button=False)
        first, last = rig.frame_range
        gui.add_markdown(f"**{rig.name or Path(rig.path).stem}** · `{rig.path}`")
        self.status = gui.add_markdown("evaluating...")
        self.message = gui.add_markdown("", visible=False)
        with gui.add_folder("timeline"):
            if last > first:
                self.frame = gui.add_slider("frame", min=int(first), max=int(last), step=1, initial_value=int(first),
                                            hint=f"frames {first} to {last} at {rig.fps:g} fps")
            else:
                self.frame = gui.add_number("frame", int(first), step=1, hint="the rig has one frame")
            self.play = gui.add_button("play", hint=f"play the frames at {rig.fps:g} fps, looping")
        self.frame.on_update(lambda event: self._request("frame", float(self.frame.value)))
        self.play.on_click(lambda event: self._toggle_play())
        with gui.add_folder("show"):
            toggle = gui.add_checkbox("kinematic ghost", False, hint="the mesh before the resculptors, translucent, behind the result")
            toggle.on_update(lambda event, t=toggle: self._show("ghost", t.value))
            toggle = gui.add_checkbox("reference", False, hint="the bind mesh, upright, beside the result")
            toggle.on_update(lambda event, t=toggle: self._show("reference", t.value))
            colourings = {"none": "none", "moved by the resculptors": "moved"}
            for entries in self.session.entries.values():
                for entry in entries:
                    views = self.session.rig.views(entry)
                    for kind in ("kinematic_curve", "resculpted_curve"):
                        if kind not in views:
                            continue
                        toggle = gui.add_checkbox(f"{entry}: {kind.replace('_', ' ')}", False)
                        toggle.on_update(lambda event, t=toggle, key=(entry, kind): self._show_curve(key, t.value))
                    for kind in ("weights", "volume_weights"):
                        if kind in views:
                            colourings[f"{entry}: {kind.replace('_', ' ')}"] = f"{entry}.{kind}"
            colour = gui.add_dropdown("colour", list(colourings), initial_value="none",
                                      hint="colour the result by a resculptor's weights, or by how far it moved")
            colour.on_update(lambda event: self._show("colour", colourings[colour.value]))
        with gui.add_folder("edit", expand_by_default=True):
            for group in editable_params(rig):
                self._add_group(group)
            self.restore = gui.add_button("restore keyframes", visible=False,
                                          hint="give the keyframed params edited here their keys back")
            self.restore.on_click(lambda event: self._request("restore"))
        with gui.add_folder("save"):
            self.save_path = gui.add_text("file", str(rig.path), hint="where 'save' writes the edited rig file")
            save = gui.add_button("save", hint="write the edited rig file (Rig.save)")
            save.on_click(lambda event: self._request("save", self.save_path.value))
        self._place_camera()

    def _add_group(self, group: Group):
        with self.server.gui.add_folder(group.title, expand_by_default=False):
            for param in group.params:
                self._add_control(param)
            for inner in group.inner:
                self._add_group(inner)

    def _add_control(self, param: Param):
        gui = self.server.gui
        value, keyed = self.session.value(param.target)
        declaration = param.declaration
        kind = widget_kind(declaration)
        label = param.label + (" (keyed)" if keyed else "")
        hint = f"{param.target}: {declaration.doc}" + (
            " Keyframed: shows the value at the current frame; an edit overrides the keys." if keyed else "")
        shown = to_widget(value, kind)
        if kind == "checkbox":
            handle = gui.add_checkbox(label, shown, hint=hint)
        elif kind == "dropdown":
            options = [str(option) for option in typing.get_args(_plain_type(declaration.tp))]
            handle = gui.add_dropdown(label, options, initial_value=shown, hint=hint)
        elif kind in ("slider", "number"):
            low, high, step = number_range(declaration, value)
            if _plain_type(declaration.tp) is float:
                shown = float(shown)
                low, high = (None if b is None else float(b) for b in (low, high))
            if kind == "slider" and low is not None and high is not None and low < high:
                handle = gui.add_slider(label, min=low, max=high, step=step, initial_value=min(max(shown, low), high),
                                        hint=hint)
            else:
                kind = "number"
                handle = gui.add_number(label, shown, min=low, max=high, step=step, hint=hint)
        else:
            handle = gui.add_text(label, shown, hint=hint)
        control = _Control(param, kind, handle, keyed)
        self.controls[param.target] = control
        handle.on_update(lambda event: self._edited(control))

    def _place_camera(self):
        try:
            with self.session.lock:
                meshes = self.rig.graph.pull_many([info["out"] for info in self.session.stacks.values()],
                                                  self.session.frame)
        except Exception:
            return
        points = np.concatenate([m.points for m in meshes]) if meshes else np.zeros((1, 3))
        low, high = points.min(axis=0), points.max(axis=0)
        centre, radius = 0.5 * (low + high), max(0.5 * float(np.linalg.norm(high - low)), 1e-6)
        toward = camera_of(self.rig).basis()[2]
        distance = 1.3 * radius / math.tan(0.5 * self.server.initial_camera.fov)
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + distance * toward)
        self.server.initial_camera.up = (0.0, 1.0, 0.0)
        self.server.scene.add_grid("/floor", width=6 * radius, height=6 * radius, plane="xz", cell_size=radius / 4,
                                   section_size=radius, position=(centre[0], low[1], centre[2]))

    # ---------------------------------------------------------------- events (viser's threads)

    def _request(self, *request):
        self.requests.put(request)

    def _edited(self, control: _Control):
        if getattr(self.quiet, "on", False):
            return  # the server put the value there itself
        self._request("set", control, control.handle.value)

    def _show(self, what, value):
        with self.shown_lock:
            setattr(self.shown, what, value)
        self._request("frame", None)

    def _show_curve(self, key, on):
        with self.shown_lock:
            (self.shown.curves.add if on else self.shown.curves.discard)(key)
        self._request("frame", None)

    def _toggle_play(self):
        if self.playing.is_set():
            self.playing.clear()
        else:
            self.playing.set()
        self.play.label = "pause" if self.playing.is_set() else "play"

    def _play(self):
        first, last = self.rig.frame_range
        while not self.stopped.is_set():
            if not self.playing.wait(0.2):
                continue
            started = time.perf_counter()
            frame = int(self.session.frame) + 1
            self._assign(self.frame, first if frame > last else frame)
            self._request("frame", float(self.frame.value))
            time.sleep(max(0.0, 1.0 / self.rig.fps - (time.perf_counter() - started)))

    def _assign(self, handle, value):
        self.quiet.on = True
        try:
            handle.value = value
        finally:
            self.quiet.on = False

    # ---------------------------------------------------------------- the worker

    def _work(self):
        while not self.stopped.is_set():
            requests = [self.requests.get()]
            while True:
                try:
                    requests.append(self.requests.get_nowait())
                except queue.Empty:
                    break
            try:
                self._apply(requests)
            except Exception as error:  # the server keeps running whatever one batch does
                self._say(f"**error**: {_escape(error)}")

    def _apply(self, requests):
        frame = None
        edited = False
        calls = []
        for request in requests:
            kind = request[0]
            if kind == "stop":
                self.stopped.set()
                return
            if kind == "call":  # a callable to run once what came before it is applied (tests)
                calls.append(request[1])
            elif kind == "frame":
                frame = request[1] if request[1] is not None else frame
            elif kind == "set":
                edited |= self._set(request[1], request[2])
            elif kind == "restore":
                restored = self.session.restore_keyframes()
                self.notice = f"restored the keyframes of {', '.join(restored)}" if restored else ""
                edited = True
            elif kind == "save":
                try:
                    self.notice = f"saved {self.session.save(request[1])}"
                except (OSError, ValueError) as error:
                    self.notice = f"**not saved**: {_escape(error)}"
        self.restore.visible = bool(self.session.overridden)
        frame = self.session.frame if frame is None else frame
        self._show_frame(frame, refresh_keyed=edited or frame != self.session.frame)
        for call in calls:
            call()

    def _set(self, control: _Control, shown) -> bool:
        target = control.param.target
        try:
            value = from_widget(shown, control.kind, control.param.declaration)
            current, _ = self.session.value(target)
            if not control.keyed and _same(value, current):
                return False
            self.session.set(target, value)
        except ValueError as error:  # GraphError included: refused, the rig is unchanged
            self.notice = f"**refused** `{target}` = `{_short(shown)}`: {_escape(error)}"
            current, _ = self.session.value(target)
            self._assign(control.handle, to_widget(current, control.kind))
            return False
        control.keyed = False
        control.handle.label = control.param.label + (" (override)" if target in self.session.overridden else "")
        self.notice = ""
        return True

    def _show_frame(self, frame, refresh_keyed: bool):
        with self.shown_lock:
            shown = dataclasses.replace(self.shown, curves=set(self.shown.curves))
        try:
            picture = self.session.evaluate(frame, shown)
        except Exception as error:  # a compute error: shown, the last good meshes stay
            self.status.content = f"frame {frame:g} · **compute failed**"
            self._say(f"**compute failed**: {_escape(error)}")
            return
        if refresh_keyed:
            for control in self.controls.values():
                if control.keyed:
                    value, _ = self.session.value(control.param.target, frame)
                    self._assign(control.handle, to_widget(value, control.kind))
        with self.server.atomic():
            for name, stack in picture.stacks.items():
                self._draw_stack(name, stack, shown)
        self.status.content = status_line(picture)
        self._say(self.notice)

    def _say(self, text: str):
        self.message.content = text
        self.message.visible = bool(text)

    def _draw_stack(self, name, shown, asked: Shown):
        """Update stack ``name``'s scene nodes: meshes are moved in place (only their vertices
        travel), the colouring, curves and nodes newly shown are added, the others removed."""
        scene = self.server.scene
        out, colors, kinematic, reference = shown["out"], shown["colors"], shown["kinematic"], shown.get("reference")
        path = f"/rig/{name}"
        meshes = {f"{path}/mesh": (out.points, dict(color=CLAY, visible=colors is None))}
        if asked.ghost and kinematic is not None:
            # its back faces only: behind the result, seen where the kinematic mesh sticks out of it
            # (its front faces would fight with the result's where the two coincide)
            meshes[f"{path}/ghost"] = (kinematic.points, dict(color=GHOST, opacity=0.4, side="back",
                                                               cast_shadow=False, receive_shadow=False))
        if reference is not None:
            meshes[f"{path}/reference"] = (reference, dict(color=REFERENCE))
        others = {}
        if colors is not None:
            floor = 1e-4 * out.bounding_box_diagonal() if asked.colour == "moved" else 1.0
            data = _glb(np.asarray(out.points, np.float32), out.faces, colors_of(colors, floor))
            others[f"{path}/coloured"] = lambda node: scene.add_glb(node, glb_data=data)
        for (entry, kind), curve in shown["curves"].items():
            segments = np.stack([curve[:-1], curve[1:]], axis=1).astype(np.float32)
            others[f"{path}/curves/{entry}/{kind}"] = lambda node, segments=segments, kind=kind: (
                scene.add_line_segments(node, segments, CURVES[kind], thickness=3.0, thickness_units="screen"))
        for node in [n for n in self.nodes if n.startswith(path + "/") and n not in meshes and n not in others]:
            self.nodes.pop(node).remove()
        for node, (points, options) in meshes.items():
            points = np.asarray(points, dtype=np.float32)
            handle = self.nodes.get(node)
            if handle is not None and len(handle.vertices) == len(points):
                handle.vertices = points
                handle.visible = options.get("visible", True)
            else:
                self.nodes[node] = scene.add_mesh_simple(node, points, out.faces, **options)
        for node, add in others.items():
            self.nodes[node] = add(node)

    def stop(self):
        self.playing.clear()
        self.stopped.set()
        self.requests.put(("stop",))


def _glb(points, faces, colors) -> bytes:
    """A binary glTF of a mesh with per-vertex colours and smooth normals (three.js shades it)."""
    import trimesh

    mesh = trimesh.Trimesh(points, faces, vertex_colors=colors, process=False)
    return mesh.export(file_type="glb", include_normals=True)


def _same(a, b) -> bool:
    try:
        return bool(np.array_equal(np.asarray(_plain(a), dtype=object), np.asarray(_plain(b), dtype=object)))
    except (TypeError, ValueError):
        return False


def _short(value, limit: int = 60) -> str:
    text = str(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _escape(error) -> str:
    """An error message as markdown text (its backticks and asterisks shown as they are)."""
    return str(error).replace("\\", "\\\\").replace("*", "\\*").replace("_", "\\_").replace("`", "\\`")


# ---------------------------------------------------------------------------- serving

def serve(rig, port: int = 8080, host: str = "127.0.0.1", announce=print) -> "Viewer":
    """Start the page of ``rig`` on ``host:port`` (the next free port when that one is in use,
    said through ``announce``) and return its :class:`Viewer`; ``viewer.server.get_port()`` is the
    port. The server runs on its own threads until ``viewer.stop()`` and ``server.stop()``."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):  # viser's own banner: we say the URL ourselves
        server = viser.ViserServer(host=host, port=port, verbose=False)
    bound = server.get_port()
    if port and bound != port:
        announce(f"rigraph view: port {port} is in use; serving on port {bound} instead")
    server.gui.set_panel_label(f"rigraph · {rig.name}")
    viewer = Viewer(rig, server)
    announce(f"rigraph view: {rig.name or rig.path} at http://{host}:{bound}/ (Ctrl-C to stop)")
    return viewer
