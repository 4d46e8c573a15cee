"""`rigraph view`: the controls generated from the plug declarations, the page driven over its
websocket as a browser drives it, bad input, and a headless Chromium screenshot.

``python -m tests.test_view docs/viewer.png`` makes the README's screenshot the same way.
"""
from __future__ import annotations

import base64
import json
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zstandard

import rigraph
from rigraph.animation import Animated
from rigraph.cli import main
from rigraph.plugs import is_file_path
from rigraph.view import _same, editable_params, from_widget, number_range, serve, to_widget, widget_kind
from tests.helpers import ROOT

RIGS = ROOT / "rigs"
SHOWCASE = [RIGS / "neck.yaml", RIGS / "arm.yaml", RIGS / "layered.yaml"]


# ---------------------------------------------------------------- a client of the page

class PageClient:
    """Speaks viser's websocket protocol as its browser client does: it announces a camera (the
    server counts a client from then on), reads the zstd-compressed msgpack windows with their
    trailing binary buffers, keeps the latest GUI and scene state, and sends GUI updates."""

    def __init__(self, url: str):
        import viser
        from websockets.sync.client import connect

        self.socket = connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                              max_size=None, open_timeout=30)
        self.gui: dict[str, dict] = {}  # uuid -> the creation message, its props updated
        self.vertices: dict[str, np.ndarray] = {}  # scene node -> its latest vertices
        self.updates: list[dict] = []
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 3.0],
                   "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800,
                   "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 1.0, 0.0]})

    def send(self, message: dict) -> None:
        self.socket.send(msgspec.msgpack.encode(message))

    def set(self, uuid: str, value) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def receive(self, until, timeout: float = 60.0, what: str = "") -> None:
        """Read messages until ``until()`` holds (checked after each window)."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"the page never sent {what or 'what was waited for'}")
            try:
                raw = self.socket.recv(timeout=left)
            except TimeoutError:
                continue
            self._read(raw)

    def _read(self, raw: bytes) -> None:
        size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        window = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(raw[16:16 + packed],
                                                                                max_output_size=size))
        buffers, offset = [], 16 + packed
        for length in window["binaryBufferLengths"]:
            offset += (8 - offset % 8) % 8
            buffers.append(raw[offset:offset + length])
            offset += length

        def unpack(value):
            if isinstance(value, dict) and "__binary_index" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=np.dtype(value["dtype"]))
            if isinstance(value, dict):
                return {k: unpack(v) for k, v in value.items()}
            if isinstance(value, list):
                return [unpack(v) for v in value]
            return value

        for message in (unpack(m) for m in window["messages"]):
            kind = message["type"]
            if kind == "MeshMessage":
                self.vertices[message["name"]] = message["props"]["vertices"].reshape(-1, 3)
            elif kind == "SceneNodeUpdateMessage" and "vertices" in message["updates"]:
                self.vertices[message["name"]] = message["updates"]["vertices"].reshape(-1, 3)
            elif "uuid" in message and "props" in message:
                self.gui[message["uuid"]] = message
            elif kind == "GuiUpdateMessage":
                self.updates.append(message)
                known = self.gui.get(message["uuid"])
                if known is not None:
                    for key, value in message["updates"].items():
                        (known if key == "value" else known["props"])[key] = value

    def control(self, hint_start: str) -> str:
        """The uuid of the control whose hint starts with ``hint_start`` (a param's target)."""
        self.receive(lambda: any(str(m["props"].get("hint") or "").startswith(hint_start) for m in self.gui.values()),
                     what=f"a control for {hint_start}")
        return next(u for u, m in self.gui.items() if str(m["props"].get("hint") or "").startswith(hint_start))

    def text(self) -> str:
        """Every markdown of the page, joined."""
        return "\n".join(str(m["props"].get("_markdown", "")) for m in self.gui.values())

    def close(self):
        self.socket.close()


def start_view(rig, *arguments, timeout: float = 90.0):
    """``rigraph view RIG ARGS`` in a subprocess; returns it and the URL it printed."""
    process = subprocess.Popen([sys.executable, "-m", "rigraph", "view", str(rig), *arguments], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            break
        lines.append(line)
        found = re.search(r"at (http://127\.0\.0\.1:\d+/)", line)
        if found:
            return process, found.group(1), lines
    process.kill()
    raise AssertionError(f"rigraph view printed no URL: {lines} {process.stderr.read()}")


def stop(process):
    process.terminate()
    try:
        process.wait(10)
    except subprocess.TimeoutExpired:
        process.kill()


@pytest.fixture(scope="module")
def arm_page():
    process, url, _ = start_view(RIGS / "arm.yaml", "--port", "0")
    yield url
    stop(process)


def expected(rig_path, frame, **params):
    rig = rigraph.load(rig_path)
    for target, value in params.items():
        rig.set(target.replace("__", "."), value)
    return rig.evaluate(frame)["mesh"].points


def mesh_equals(client, points):
    got = client.vertices.get("/rig/body/mesh")
    return got is not None and got.shape == points.shape and np.allclose(got, points, atol=1e-6)


# ---------------------------------------------------------------- the page over its websocket

def test_a_param_and_a_frame_from_the_page_give_the_rigs_mesh(arm_page):
    client = PageClient(arm_page)
    try:
        client.receive(lambda: "/rig/body/mesh" in client.vertices, what="the mesh")
        first = client.vertices["/rig/body/mesh"].copy()
        assert np.allclose(first, expected(RIGS / "arm.yaml", 1), atol=1e-6)
        frame, falloff = client.control("frames 1 to 36"), client.control("bicep.falloff_distance:")
        client.set(frame, 18)
        client.set(falloff, 0.2)
        want = expected(RIGS / "arm.yaml", 18, bicep__falloff_distance=0.2)
        client.receive(lambda: mesh_equals(client, want), what="the mesh of frame 18 with falloff 0.2")
        assert not np.allclose(want, first, atol=1e-3)
        assert not np.allclose(want, expected(RIGS / "arm.yaml", 18), atol=1e-4)  # the falloff counts
        client.receive(lambda: "bicep/bind" in client.text(), what="the recomputed nodes")
        assert re.search(r"frame 18 · [\d.]+ ms · recomputed \d+ nodes: .*bicep/bind", client.text())
    finally:
        client.close()


def test_a_value_out_of_bounds_is_refused_and_the_rig_unchanged(arm_page):
    client = PageClient(arm_page)
    try:
        frame, falloff = client.control("frames 1 to 36"), client.control("bicep.falloff_distance:")
        client.set(falloff, 0.3)
        client.set(frame, 20)
        client.receive(lambda: mesh_equals(client, expected(RIGS / "arm.yaml", 20, bicep__falloff_distance=0.3)),
                       what="the mesh with falloff 0.3")
        client.set(falloff, -1.0)
        client.receive(lambda: "refused" in client.text(), what="the refusal")
        assert re.search(r"refused.*bicep.*falloff.*must be > 0", client.text())
        client.receive(lambda: client.gui[falloff]["value"] == pytest.approx(0.3), what="the control put back")
        client.set(frame, 21)
        client.receive(lambda: mesh_equals(client, expected(RIGS / "arm.yaml", 21, bicep__falloff_distance=0.3)),
                       what="frame 21 with the falloff still 0.3")
    finally:
        client.close()


def test_a_taken_port_gives_the_next_free_one_and_says_so(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process, url, lines = start_view(RIGS / "arm.yaml", "--port", str(port))
        try:
            assert any(f"port {port} is in use" in line for line in lines), lines
            assert not url.endswith(f":{port}/")
        finally:
            stop(process)


def test_a_rig_that_fails_to_load_gives_validates_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text((RIGS / "arm.yaml").read_text().replace("falloff_distance", "falof_distance", 1))
    assert main(["validate", str(bad)]) == 2
    located = capsys.readouterr().err
    assert "falof_distance" in located and re.search(r"bad\.yaml:\d+: ", located)
    assert main(["view", str(bad), "--port", "0"]) == 2
    assert capsys.readouterr().err == located
    assert main(["view", str(RIGS / "arm.yaml"), "--port", "70000"]) == 2
    assert "--port 70000" in capsys.readouterr().err


# ---------------------------------------------------------------- the controls

@pytest.mark.parametrize("path", SHOWCASE, ids=lambda p: p.stem)
def test_every_settable_plug_has_a_control_that_round_trips(path):
    rig = rigraph.load(path)
    groups = editable_params(rig)
    params = [p for g in groups for p in g.params + [q for inner in g.inner for q in inner.params]]
    targets = {p.target for p in params}
    assert len(targets) == len(params)
    graph = rig.graph
    inside = {m for members in rig.composites.values() for m in members}
    for name in graph.node_names:
        if name in inside:
            continue
        for plug, declaration in type(graph.node(name)).inputs.items():
            free = declaration.settable and graph.source(f"{name}.{plug}") is None
            assert (f"{name}.{plug}" in targets) == free, f"{name}.{plug}"
    for entry in rig.composites:
        assert f"{entry}.falloff_distance" in targets and f"{entry}.wrap_to" not in targets
    before = rig.evaluate(rig.frame_range[1])["mesh"].points
    for param in params:
        value = rig.get(param.target)
        if isinstance(value, Animated):
            continue
        kind = widget_kind(param.declaration)
        back = from_widget(to_widget(value, kind), kind, param.declaration)
        assert _same(back, value), param.target  # an untouched control is no edit
        if not is_file_path(param.declaration.tp):  # (Rig.set resolves a path against the rig file)
            rig.set(param.target, back)
        if kind == "slider":
            low, high, step = number_range(param.declaration, value)
            for bound, key in ((low, "ge"), (low, "gt"), (high, "le"), (high, "lt")):
                if key in param.declaration.bounds:
                    param.declaration.validate(bound)  # a slider's ends are values Rig.set takes
    assert np.array_equal(rig.evaluate(rig.frame_range[1])["mesh"].points, before)


def test_widgets_follow_the_declarations():
    from rigraph import In

    assert widget_kind(In(float, 0.5, ge=0.0, le=1.0, doc="d")) == "slider"
    assert widget_kind(In(float, 0.5, gt=0.0, doc="d")) == "number"
    assert widget_kind(In(int, 3, ge=1, le=64, doc="d")) == "slider"
    assert widget_kind(In(bool, True, doc="d")) == "checkbox"
    from typing import Literal

    assert widget_kind(In(Literal["a", "b"], "a", doc="d")) == "dropdown"
    assert widget_kind(In(list, [], doc="d")) == "yaml"
    assert number_range(In(float, 0.5, gt=0.0, le=1.0, doc="d"), 0.5) == (0.01, 1.0, 0.01)
    assert number_range(In(int, 3, ge=1, le=64, doc="d"), 3) == (1, 64, 1)
    assert from_widget("[[0, 1], [2, 3.5]]", "yaml", In(list, [], doc="d")) == [[0, 1], [2, 3.5]]
    with pytest.raises(ValueError, match="not YAML"):
        from_widget("[1, 2", "yaml", In(list, [], doc="d"))


# ---------------------------------------------------------------- the viewer in this process

@pytest.fixture
def viewer_of():
    started = []

    def start(path):
        started.append(serve(rigraph.load(path), port=0, announce=lambda text: None))
        return started[-1]

    yield start
    for viewer in started:
        viewer.stop()
        viewer.server.stop()


def settle(viewer, timeout=60.0):
    """Wait until the worker has applied every request queued so far."""
    done = threading.Event()
    viewer.requests.put(("call", done.set))
    assert done.wait(timeout), "the viewer's worker did not get through its requests"


def test_keyframed_params_show_their_value_and_can_be_overridden_and_restored(viewer_of):
    viewer = viewer_of(RIGS / "layered.yaml")
    target = "ridge/curve_sculpt.offsets"
    control = viewer.controls[target]
    assert control.keyed and control.handle.label.endswith("(keyed)")
    keys = viewer.rig.get(target)
    for frame in (1, 12, 24):
        viewer.requests.put(("frame", float(frame)))
        settle(viewer)
        shown = from_widget(control.handle.value, "yaml", control.param.declaration)
        assert np.allclose(shown, keys(frame)) and (frame != 24 or np.abs(shown).max() > 0.04)
    viewer.requests.put(("set", control, "[[0, 0, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0, 0]]"))
    settle(viewer)
    assert viewer.rig.get(target) == [[0, 0, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0.05, 0], [0, 0, 0]]
    assert viewer.restore.visible and control.handle.label.endswith("(override)")
    viewer.requests.put(("restore",))
    settle(viewer)
    assert isinstance(viewer.rig.get(target), Animated) and not viewer.restore.visible


def test_save_writes_the_edited_rig(viewer_of, tmp_path):
    viewer = viewer_of(RIGS / "arm.yaml")
    control = viewer.controls["bicep.volume_envelope"]
    viewer.requests.put(("set", control, 0.25))
    viewer.requests.put(("save", str(tmp_path / "edited.yaml")))
    settle(viewer)
    assert "saved" in viewer.message.content
    assert rigraph.load(tmp_path / "edited.yaml").get("bicep.volume_envelope") == 0.25


def test_a_compute_error_is_shown_and_the_server_keeps_running(viewer_of, tmp_path):
    broken = tmp_path / "broken.glb"
    broken.write_bytes(b"glTF not really")
    rig_file = tmp_path / "broken.yaml"
    rig_file.write_text(f"""
rigraph: 1
name: broken
nodes:
  body: {{type: mesh_file, params: {{path: {broken}}}}}
  tube: {{type: capsule_character}}
stacks:
  s: {{mesh: tube.mesh, deformers: []}}
  b: {{mesh: body.mesh, deformers: []}}
""")
    viewer = viewer_of(rig_file)
    settle(viewer)
    assert "compute failed" in viewer.message.content and "body" in viewer.message.content
    viewer.requests.put(("set", viewer.controls["tube.radius"], 0.2))
    settle(viewer)
    assert viewer.rig.get("tube.radius") == 0.2 and viewer.worker.is_alive()


# ---------------------------------------------------------------- headless Chromium

def chromium() -> str | None:
    """Debian's chromium, installed by `make` where apt can (see the Makefile)."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
#: Closes the client's notice that WebGL runs in software (as it does headless).
DISMISS = "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"


def warm_fraction(png: bytes, panel_left: float = 0.68) -> float:
    """The fraction of the 3D view (left of the control panel) in the clay's warm colours."""
    from io import BytesIO

    from PIL import Image

    image = np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=float)
    view = image[:, : int(panel_left * image.shape[1])]
    return float(np.mean((view[..., 0] - view[..., 2] > 12) & (view.sum(axis=-1) < 720)))


def screenshot(url: str, size=(1280, 800), timeout: float = 90.0, settled: float = 0.01, script: str = "") -> bytes:
    """A PNG of ``url`` in headless Chromium (driven over its DevTools protocol), taken once the
    3D view shows the mesh (a ``settled`` fraction of it in clay colours) and ``script`` ran."""
    from websockets.sync.client import connect

    profile = tempfile.mkdtemp(prefix="rigraph-chromium-")
    process = subprocess.Popen([chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                                f"--window-size={size[0]},{size[1]}", "--remote-debugging-port=0", "about:blank"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        endpoint = None
        for line in process.stderr:
            found = re.search(r"DevTools listening on (ws://\S+)", line)
            if found:
                endpoint = found.group(1)
                break
        assert endpoint, "chromium did not open its DevTools endpoint"
        browser = connect(endpoint, max_size=None, open_timeout=30)
        calls = iter(range(1, 1 << 30))

        def call(method, session=None, **params):
            number = next(calls)
            browser.send(json.dumps({"id": number, "method": method, "params": params,
                                     **({"sessionId": session} if session else {})}))
            while True:
                reply = json.loads(browser.recv(timeout=60))
                if reply.get("id") == number:
                    if "error" in reply:
                        raise AssertionError(f"chromium: {method}: {reply['error']}")
                    return reply["result"]

        target = call("Target.createTarget", url=url)["targetId"]
        session = call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        call("Emulation.setDeviceMetricsOverride", session, width=size[0], height=size[1], deviceScaleFactor=1,
             mobile=False)
        deadline = time.monotonic() + timeout
        png = b""
        while time.monotonic() < deadline:
            time.sleep(1.0)
            call("Runtime.evaluate", session, expression=DISMISS)
            png = base64.b64decode(call("Page.captureScreenshot", session, format="png")["data"])
            if warm_fraction(png) >= settled:
                break
        if script:
            call("Runtime.evaluate", session, expression=script)
            time.sleep(2.0)
            call("Runtime.evaluate", session, expression=DISMISS)
            png = base64.b64decode(call("Page.captureScreenshot", session, format="png")["data"])
        browser.close()
        return png
    finally:
        process.kill()
        process.wait()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.mark.skipif(chromium() is None, reason="chromium is not installed and `make` could not install it "
                                                 "(apt-get unavailable here): `apt-get install chromium`")
def test_chromium_shows_the_page_with_the_mesh(arm_page):
    png = screenshot(arm_page, size=(1000, 700))
    assert png.startswith(b"\x89PNG")
    assert warm_fraction(png) >= 0.01  # the clay mesh is drawn in the 3D view, not a blank page


def make_readme_screenshot(path: Path) -> None:
    """The README's docs/viewer.png: the arm at its full bend with its resculpted curves,
    coloured by how far the resculptors moved it, after a falloff edit, the bicep's controls open."""
    process, url, _ = start_view("rigs/arm.yaml", "--port", "0")
    client = PageClient(url)
    try:
        client.receive(lambda: "/rig/body/mesh" in client.vertices, what="the mesh")
        client.set(client.control("frames 1 to 36"), 18)
        for label in ("bicep: resculpted curve", "slide: resculpted curve"):
            uuid = next(u for u, m in client.gui.items() if m["props"].get("label") == label)
            client.set(uuid, True)
        colour = next(u for u, m in client.gui.items() if m["props"].get("label") == "colour")
        client.set(colour, "moved by the resculptors")
        client.set(client.control("bicep.falloff_distance:"), 0.16)
        time.sleep(2.0)
        # fold "show" and unfold the bicep's controls: sliders within its plugs' bounds
        unfold = ("for (const e of document.querySelectorAll('*')) { const t = e.childNodes[0]; "
                  "if (t && t.nodeType === 3 && ['show', 'bicep (resculptor)'].includes(t.textContent.trim())) "
                  "e.click(); }")
        path.write_bytes(screenshot(url, size=(1280, 860), script=unfold))
    finally:
        client.close()
        stop(process)


if __name__ == "__main__":
    make_readme_screenshot(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/viewer.png"))
    print(f"wrote {sys.argv[1] if len(sys.argv) > 1 else 'docs/viewer.png'}")


def test_the_pages_reference_stands_beside_the_result():
    from rigraph.view import Session, Shown, camera_of
    from tests.test_render import Z_UP_RIG

    rig = rigraph.loads(Z_UP_RIG)
    session = Session(rig)
    shown = session.evaluate(2, Shown(reference=True)).stacks["body"]
    reference, result = shown["reference"], shown["out"].points
    assert np.argmax(np.ptp(reference, axis=0)) == 1  # the Z-up bind tube stands along Y
    assert reference[:, 1].min() == pytest.approx(result[:, 1].min())  # on the same floor
    right = camera_of(rig).basis()[0]
    assert (reference @ right).max() < (result @ right).min()  # to the left, as the camera sees them


def test_play_runs_the_frames_at_the_rigs_fps_and_pause_holds(viewer_of):
    viewer = viewer_of(RIGS / "arm.yaml")
    settle(viewer)
    viewer._toggle_play()
    assert viewer.play.label == "pause"
    time.sleep(0.5)  # 12 frames at 24 fps, fewer on a busy machine
    viewer._toggle_play()
    settle(viewer)
    held = viewer.session.frame
    assert viewer.play.label == "play" and 1 < held <= 14
    time.sleep(0.3)
    settle(viewer)
    assert viewer.session.frame == held and viewer.frame.value == held
    assert viewer.status.content.startswith(f"frame {held:g} ")
