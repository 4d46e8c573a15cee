"""Pictures of meshes: shaded panels side by side, as a PNG or an animated GIF.

Drawing uses matplotlib only (the Agg backend, no screen): each mesh is projected
orthographically with one camera shared by all panels (+Y up on the picture: rigraph's world is
Y-up, as glTF is), shaded per vertex (two Lambert lights and an ambient term, averaged over each
triangle), and drawn as a 2D ``PolyCollection`` with its triangles sorted back to front (the
painter's algorithm; back faces are culled). Curves are drawn as lines over the mesh.

Each panel is framed to its own mesh: panels with the same ``framing`` key share their limits
(so a difference between two such panels is a difference between the meshes), and each group of
panels gets the limits that hold its meshes and curves, with a margin.

Per-vertex values (a resculptor's weights, or :func:`displacement` from another mesh) can colour
a panel through a colormap, with a small colour bar under it. A panel's ``ghost`` (the kinematic
mesh behind a resculpted one) is drawn as a flat translucent silhouette behind the mesh, and its
outline as a dashed line over it, so both a bulge and a loss of volume show.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

import matplotlib

matplotlib.use("Agg", force=False)  # no screen needed; a caller's own backend choice is kept
from matplotlib import colormaps, patheffects  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.ticker import FormatStrFormatter, MaxNLocator  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, Normalize, to_rgb  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .formats import atomic_path  # noqa: E402
from .values import Mesh  # noqa: E402

#: Colour of a mesh without per-vertex colours (a neutral clay).
CLAY = (0.80, 0.75, 0.68)
#: Colours of the curves of a panel, in turn.
CURVE_COLORS = ("#1565c0", "#2e7d32", "#6a1b9a", "#00838f")
#: Colour of a ghost: its silhouette behind the mesh, and its outline over it.
GHOST_COLOR = "#3f6fb5"
#: Opacity of a ghost's silhouette behind the mesh.
GHOST_ALPHA = 0.35
#: Room around the meshes of a panel, as a fraction of their extent on each side.
MARGIN = 0.06
#: Default colormap for per-vertex values: clay at 0, through orange, to a strong red at 1, so
#: uncoloured parts of a mesh look like the other panels.
WEIGHTS_COLORMAP = LinearSegmentedColormap.from_list("rigraph_weights", [CLAY, "#f0a030", "#c62828"])


@dataclass
class Panel:
    """One picture in a row: a mesh, optional curves over it, optional per-vertex colours.

    - ``title``: written above the panel.
    - ``mesh``: the mesh to draw (world space).
    - ``curves``: #S by 3 polylines (curves sampled densely by the caller) drawn over the mesh.
    - ``colors``: #V per-vertex values shown through ``colormap`` (None: plain clay).
    - ``color_range``: (low, high) of the values mapped to the colormap's ends; None uses 0 and
      the largest value.
    - ``colormap``: a matplotlib colormap name, or None for :data:`WEIGHTS_COLORMAP`.
    - ``color_label``: what the colours show, written by the colour bar ("weight", "moved by").
    - ``color_floor``: the least upper end of a default colour range, so that values below it
      (numerical noise, such as 1e-17 of a resculptor that moves nothing) stay uncoloured.
    - ``ghost``: a mesh drawn as a translucent silhouette behind ``mesh`` and as a dashed
      outline over it (the kinematic mesh behind the resculpted one), or None.
    - ``framing``: panels with the same key share their limits; each group is framed to its own
      meshes (default: every panel in one group).
    """

    title: str
    mesh: Mesh
    curves: Sequence[np.ndarray] = ()
    colors: np.ndarray | None = None
    color_range: tuple[float, float] | None = None
    colormap: str | None = None
    color_label: str = ""
    color_floor: float = 0.0
    ghost: Mesh | None = None
    framing: str = ""


def displacement(mesh: Mesh, reference: Mesh) -> np.ndarray:
    """#V distances between the points of ``mesh`` and of ``reference`` (same topology), to colour
    a resculpted panel by how far it moved from the kinematic one."""
    if mesh.points.shape != reference.points.shape:
        raise ValueError(f"displacement: meshes {mesh.name!r} and {reference.name!r} differ in shape: "
                         f"{mesh.points.shape} and {reference.points.shape}")
    return np.linalg.norm(mesh.points - reference.points, axis=1)


@dataclass(frozen=True)
class Camera:
    """An orthographic camera looking at the scene from ``elevation`` degrees above the XZ plane
    and ``azimuth`` degrees around +Y from the front (+Z); +Y is up on the picture."""

    elevation: float = 10.0
    azimuth: float = 25.0

    def basis(self) -> np.ndarray:
        """3 by 3 rows: the picture's right, its up, and the direction toward the viewer."""
        el, az = np.radians(self.elevation), np.radians(self.azimuth)
        toward = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        right = np.cross(-toward, [0.0, 1.0, 0.0])
        if np.linalg.norm(right) < 1e-9:  # looking straight down or up
            right = np.array([np.cos(az), 0.0, -np.sin(az)])
        right /= np.linalg.norm(right)
        up = np.cross(right, -toward)
        return np.stack([right, up, toward])


# Light directions in camera space (x right, y up, z toward the viewer): a key light from the
# upper left, a weaker fill from the right.
_KEY = np.array([-0.45, 0.55, 0.7]) / np.linalg.norm([-0.45, 0.55, 0.7])
_FILL = np.array([0.7, -0.1, 0.7]) / np.linalg.norm([0.7, -0.1, 0.7])


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """#V by 3 unit normals: the area-weighted sum of the adjacent faces' normals."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    face_normals = np.cross(b - a, c - a)
    normals = np.zeros_like(points)
    for corner in range(3):
        for k in range(3):
            normals[:, k] += np.bincount(faces[:, corner], face_normals[:, k], minlength=len(points))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def shade_mesh(mesh: Mesh, camera: Camera, values=None, value_range=None, colormap=None,
               cull_backfaces: bool = True):
    """The projected, shaded triangles of ``mesh``, back to front.

    Returns #T by 3 by 2 picture coordinates and #T by 4 RGBA colours (the #T visible faces).
    """
    basis = camera.basis()
    view = mesh.points @ basis.T  # x right, y up, z toward the viewer
    faces = mesh.faces
    if len(faces) == 0:
        return np.zeros((0, 3, 2)), np.zeros((0, 4))
    normals = vertex_normals(view, faces)
    light = 0.18 + 0.72 * np.clip(normals @ _KEY, 0.0, None) + 0.22 * np.clip(normals @ _FILL, 0.0, None)
    tri = view[faces]
    if cull_backfaces:
        ab, ac = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
        facing = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0] > 0  # counter-clockwise on the picture
        faces, tri = faces[facing], tri[facing]
    order = np.argsort(tri[:, :, 2].mean(axis=1), kind="stable")
    faces, tri = faces[order], tri[order]
    shade = light[faces].mean(axis=1)
    if values is None:
        base = np.broadcast_to(np.asarray(CLAY), (len(faces), 3))
    else:
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(mesh.points),):
            raise ValueError(f"panel colours for mesh {mesh.name!r}: expected {len(mesh.points)} values "
                             f"(one per vertex), got shape {values.shape}")
        low, high = value_range if value_range is not None else _default_range(values)
        base = _colormap(colormap)(Normalize(low, high, clip=True)(values[faces].mean(axis=1)))[:, :3]
    rgba = np.ones((len(faces), 4))
    rgba[:, :3] = np.clip(base * shade[:, None], 0.0, 1.0)
    return tri[:, :, :2], rgba


def _default_range(values, floor: float = 0.0) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    high = max(float(finite.max()) if finite.size else 0.0, float(floor))
    return 0.0, high if high > 0 else 1.0


def _colormap(name):
    return colormaps[name] if isinstance(name, str) else (name or WEIGHTS_COLORMAP)


def silhouette(mesh: Mesh, camera: Camera, limits, shape) -> np.ndarray:
    """How much of each pixel the projected ``mesh`` covers: an #H by #W array in [0, 1], row 0
    at the top, for a picture of ``shape`` (#H, #W) pixels showing ``limits`` ((x0, x1), (y0, y1))
    in picture coordinates. Drawn by Agg with antialiasing, so its 0.5 level follows the outline
    to a fraction of a pixel."""
    height, width = shape
    verts, _ = shade_mesh(mesh, camera)
    figure = Figure(figsize=(width / 100.0, height / 100.0), dpi=100.0, facecolor="white")
    canvas = FigureCanvasAgg(figure)
    ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_axis_off()
    ax.add_collection(PolyCollection(verts, closed=True, facecolors="black", edgecolors="black",
                                     linewidths=0.35, antialiaseds=True))
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return 1.0 - rgba[..., 0].astype(np.float64) / 255.0


class _Picture:
    """A figure with one axes per panel; drawing a list of panels updates its artists in place,
    so an animation reuses one figure."""

    def __init__(self, count: int, size, dpi: float, camera: Camera, limits, caption: bool,
                 colorbars: Sequence[bool], title: str = ""):
        width, height = size
        self.camera = camera
        self.figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        FigureCanvasAgg(self.figure)
        self.dpi = dpi
        bottom = (0.07 if caption else 0.02) + (0.07 if any(colorbars) else 0.0)
        title_size = float(np.clip(min(width / count, height) / 30.0, 7.0, 16.0))
        heading = 1.6 * title_size / 72.0 * dpi / height if title else 0.0  # figure fraction
        top = 0.9 - heading
        panel_title_y = 0.955 - heading
        if title:
            self.figure.text(0.5, 1.0 - 0.55 * heading, title, ha="center", va="center",
                             fontsize=1.1 * title_size, color="0.1", fontweight="bold")
        self.bar_bottom = bottom - 0.045
        self.axes, self.collections, self.lines, self.titles = [], [], [], []
        self.caption = None
        if caption:
            self.caption = self.figure.text(0.01, 0.015, "", fontsize=0.75 * title_size, color="0.3")
        self.panel_pixels = (max(int(round(height * (top - bottom))), 1), max(int(round(width / count)), 1))
        panel_aspect = (width / count) / (height * (top - bottom))
        for index in range(count):
            ax = self.figure.add_axes((index / count, bottom, 1.0 / count, top - bottom))
            (x0, x1), (y0, y1) = _fit(limits[index], panel_aspect)
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_axis_off()
            collection = PolyCollection([], closed=True, linewidths=0.35, antialiaseds=True, zorder=2)
            ax.add_collection(collection)
            self.axes.append(ax)
            self.collections.append(collection)
            self.lines.append([])
            self.titles.append(self.figure.text((index + 0.5) / count, panel_title_y, "", ha="center", va="center",
                                                fontsize=title_size, color="0.15"))
        self.colorbars = [None] * count
        self.ghosts = [()] * count  # each panel's ghost artists (silhouette image, outline)
        self.drawn = [None] * count  # what each collection shows, to skip panels that did not change
        self.colorbar_wanted = list(colorbars)
        self.line_width = max(1.2, min(width / count, height) / 190.0)

    def draw(self, panels: Sequence[Panel], caption: str = ""):
        if len(panels) != len(self.axes):
            raise ValueError(f"every frame needs {len(self.axes)} panels, got {len(panels)}")
        basis = self.camera.basis()
        for index, panel in enumerate(panels):
            # the caller keeps every frame's panels alive while drawing, so ids are not reused
            key = (id(panel.mesh), id(panel.colors), panel.color_range, panel.colormap, panel.color_floor,
                   id(panel.ghost))
            if key != self.drawn[index]:
                value_range = panel.color_range
                if panel.colors is not None and value_range is None:
                    value_range = _default_range(np.asarray(panel.colors, dtype=np.float64), panel.color_floor)
                verts, rgba = shade_mesh(panel.mesh, self.camera, panel.colors, value_range, panel.colormap)
                collection = self.collections[index]
                collection.set_verts(verts)
                collection.set_facecolor(rgba)
                collection.set_edgecolor(rgba)  # hides the hairline seams between antialiased triangles
                self._draw_ghost(index, panel.ghost)
                self.drawn[index] = key
            self.titles[index].set_text(panel.title)
            self._draw_curves(index, panel, basis)
            if panel.colors is not None and self.colorbar_wanted[index]:
                self._colorbar(index, panel)
        if self.caption is not None:
            self.caption.set_text(caption)

    def _draw_ghost(self, index, ghost):
        for artist in self.ghosts[index]:
            artist.remove()
        self.ghosts[index] = ()
        if ghost is None or len(ghost.faces) == 0:
            return
        ax = self.axes[index]
        limits = (ax.get_xlim(), ax.get_ylim())
        coverage = silhouette(ghost, self.camera, limits, self.panel_pixels)
        color = np.asarray(to_rgb(GHOST_COLOR))
        image = np.empty(coverage.shape + (4,))
        image[..., :3] = color
        image[..., 3] = GHOST_ALPHA * coverage
        extent = (*limits[0], *limits[1])
        behind = ax.imshow(image, extent=extent, origin="upper", interpolation="bilinear", zorder=1, aspect="auto")
        height, width = coverage.shape
        xs = np.linspace(limits[0][0], limits[0][1], width, endpoint=False) + 0.5 * (limits[0][1] - limits[0][0]) / width
        ys = np.linspace(limits[1][1], limits[1][0], height, endpoint=False) - 0.5 * (limits[1][1] - limits[1][0]) / height
        outline = ax.contour(xs, ys, coverage, levels=[0.5], colors=[GHOST_COLOR], linewidths=1.0,
                             linestyles="dashed", zorder=2.5)
        ax.set_xlim(*limits[0])  # imshow and contour must not move the framing
        ax.set_ylim(*limits[1])
        self.ghosts[index] = (behind, outline)

    def _draw_curves(self, index, panel, basis):
        ax, lines = self.axes[index], self.lines[index]
        curves = [np.asarray(c, dtype=np.float64) for c in panel.curves]
        while len(lines) < len(curves):
            color = CURVE_COLORS[len(lines) % len(CURVE_COLORS)]
            (line,) = ax.plot([], [], color=color, linewidth=self.line_width, solid_capstyle="round", zorder=3)
            line.set_path_effects([patheffects.Stroke(linewidth=self.line_width + 1.5, foreground="white"),
                                   patheffects.Normal()])
            lines.append(line)
        for k, line in enumerate(lines):
            if k < len(curves):
                if curves[k].ndim != 2 or curves[k].shape[1] != 3:
                    raise ValueError(f"panel {panel.title!r}: curve {k} must be #S by 3 points, "
                                     f"got shape {curves[k].shape}")
                projected = curves[k] @ basis[:2].T
                line.set_data(projected[:, 0], projected[:, 1])
            else:
                line.set_data([], [])

    def _colorbar(self, index, panel):
        values = np.asarray(panel.colors, dtype=np.float64)
        low, high = panel.color_range if panel.color_range is not None else _default_range(values, panel.color_floor)
        mappable = ScalarMappable(Normalize(low, high), _colormap(panel.colormap))
        if self.colorbars[index] is None:
            count = len(self.axes)
            inset = self.figure.add_axes(((index + 0.25) / count, self.bar_bottom, 0.5 / count, 0.02))
            bar = self.figure.colorbar(mappable, cax=inset, orientation="horizontal")
            bar.ax.tick_params(labelsize=7, length=2, pad=1)
            bar.outline.set_linewidth(0.5)
            self.colorbars[index] = bar
        else:
            self.colorbars[index].update_normal(mappable)
        bar = self.colorbars[index]
        bar.locator = MaxNLocator(nbins=4)  # a few readable ticks, whatever the range
        bar.formatter = FormatStrFormatter("%.3g")
        bar.update_ticks()
        bar.ax.set_title(panel.color_label, fontsize=8, pad=2, color="0.25")


def _fit(bounds, aspect: float):
    """Limits around ``bounds`` ((x0, x1), (y0, y1)) with :data:`MARGIN` on each side, widened
    along one axis to the panel's ``aspect`` (width / height) so the scale is the same on both."""
    (x0, x1), (y0, y1) = bounds
    span_x, span_y = (x1 - x0) * (1 + 2 * MARGIN), (y1 - y0) * (1 + 2 * MARGIN)
    if span_x / max(span_y, 1e-12) < aspect:
        span_x = span_y * aspect
    else:
        span_y = span_x / aspect
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return (cx - span_x / 2, cx + span_x / 2), (cy - span_y / 2, cy + span_y / 2)


def _bounds(frames: Sequence[Sequence[Panel]], camera: Camera):
    """Each panel's picture-space (x, y) limits: those covering every mesh, ghost and curve of
    every frame of the panels that share its ``framing`` key."""
    basis = camera.basis()[:2]
    low, high = {}, {}
    for panels in frames:
        for panel in panels:
            group = panel.framing
            low.setdefault(group, np.full(2, np.inf))
            high.setdefault(group, np.full(2, -np.inf))
            meshes = [panel.mesh] + ([panel.ghost] if panel.ghost is not None else [])
            for points in [m.points for m in meshes] + list(panel.curves):
                points = np.asarray(points, dtype=np.float64)
                if len(points):
                    projected = points @ basis.T
                    low[group] = np.minimum(low[group], projected.min(axis=0))
                    high[group] = np.maximum(high[group], projected.max(axis=0))
    limits = {}
    for group in low:
        lo, hi = low[group], high[group]
        if not np.all(np.isfinite(lo)):
            lo, hi = np.zeros(2), np.ones(2)
        hi = np.maximum(hi, lo + 1e-6)
        limits[group] = ((lo[0], hi[0]), (lo[1], hi[1]))
    return [limits[panel.framing] for panel in frames[0]]


def _check_panels(panels, where: str) -> list[Panel]:
    panels = list(panels)
    if not panels:
        raise ValueError(f"{where}: nothing to draw (no panels)")
    for panel in panels:
        if not isinstance(panel, Panel):
            raise TypeError(f"{where}: expected Panel values, got {type(panel).__name__}")
    return panels


def _size(size, count: int) -> tuple[int, int]:
    if size is None:
        return 420 * count, 520
    width, height = (int(round(v)) for v in size)
    if width < 16 or height < 16:
        raise ValueError(f"picture size must be at least 16 by 16 pixels, got {width} by {height}")
    return width, height


def render_panels(panels: Sequence[Panel], path, *, size=None, elevation: float = 10.0,
                  azimuth: float = 25.0, dpi: float = 100.0, title: str = "", caption: str = "") -> None:
    """Draw ``panels`` side by side into the PNG file ``path`` (written atomically).

    ``size`` is (width, height) in pixels (default 420 per panel by 520); ``elevation`` and
    ``azimuth`` (degrees) place the shared camera (see :class:`Camera`); ``title`` is written
    above the panels and ``caption`` under them.
    """
    panels = _check_panels(panels, f"render {os.fspath(path)!r}")
    width, height = _size(size, len(panels))
    camera = Camera(elevation, azimuth)
    picture = _Picture(len(panels), (width, height), dpi, camera, _bounds([panels], camera), bool(caption),
                       [p.colors is not None for p in panels], title)
    picture.draw(panels, caption)
    with atomic_path(path) as temporary:
        picture.figure.savefig(temporary, dpi=dpi, format="png", facecolor="white")


def render_animation(frames: Iterable[Sequence[Panel]], path, *, fps: float = 12.0, size=None,
                     elevation: float = 10.0, azimuth: float = 25.0, dpi: float = 100.0,
                     title: str = "", captions: Sequence[str] | None = None) -> None:
    """Draw each frame's panels side by side into the animated GIF ``path`` (written atomically).

    ``frames`` yields one list of panels per frame (all with the same number of panels); the
    limits cover every frame, so the camera holds still. ``title`` is written above the panels
    and ``captions`` gives one line of text per frame under them (such as "frame 12"). Other
    arguments as in :func:`render_panels` (``size`` defaults to 300 per panel by 380).
    """
    from matplotlib.animation import PillowWriter

    frames = [_check_panels(panels, f"render {os.fspath(path)!r}, frame {k}") for k, panels in enumerate(frames)]
    if not frames:
        raise ValueError(f"render {os.fspath(path)!r}: no frames to animate")
    if captions is not None and len(captions) != len(frames):
        raise ValueError(f"render {os.fspath(path)!r}: {len(captions)} captions for {len(frames)} frames")
    if fps <= 0:
        raise ValueError(f"render {os.fspath(path)!r}: fps must be > 0, got {fps}")
    count = len(frames[0])
    width, height = _size(size if size is not None else (300 * count, 380), count)
    camera = Camera(elevation, azimuth)
    wanted = [any(frame[k].colors is not None for frame in frames if len(frame) == count) for k in range(count)]
    picture = _Picture(count, (width, height), dpi, camera, _bounds(frames, camera), captions is not None, wanted,
                       title)
    with atomic_path(path) as temporary:
        writer = PillowWriter(fps=fps)
        with writer.saving(picture.figure, str(temporary), dpi):
            for k, panels in enumerate(frames):
                picture.draw(panels, captions[k] if captions is not None else "")
                writer.grab_frame(facecolor="white")
