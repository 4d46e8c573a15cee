"""Drawing speed: three panels of the procedural bust (about 9k triangles each).

Compares ``render_panels`` (numpy projection, shading and depth sort, one 2D PolyCollection per
panel) with matplotlib's own 3D route (``Axes3D.plot_trisurf`` with its shading) on the same
meshes, and times a 24-frame GIF through ``render_animation``. Goal: a 24-frame, 3-panel GIF
of ~10k faces in a few seconds.
"""
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from nodes.algo import procedural  # noqa: E402
from rigraph.render import Panel, render_animation, render_panels  # noqa: E402
from rigraph.values import Mesh  # noqa: E402


def mplot3d_panels(meshes, path):
    figure = Figure(figsize=(12.6, 5.2), dpi=100)
    FigureCanvasAgg(figure)
    for index, mesh in enumerate(meshes):
        ax = figure.add_subplot(1, len(meshes), index + 1, projection="3d")
        p = mesh.points
        ax.plot_trisurf(p[:, 0], p[:, 2], p[:, 1], triangles=mesh.faces, color=(0.8, 0.75, 0.68),
                        linewidth=0, shade=True)
        ax.view_init(10, 25)
        ax.set_axis_off()
    figure.savefig(path)


def best(function, repeats=3):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main():
    part = procedural.head_on_neck()
    rest = Mesh(part.points, part.faces, name="bust")
    meshes = [rest, rest.with_points(part.points * [1.0, 0.98, 1.0]), rest.with_points(part.points * [1.02, 1.0, 1.0])]
    panels = [Panel(f"panel {k}", m) for k, m in enumerate(meshes)]
    print(f"bust: {len(part.points)} vertices, {len(part.faces)} triangles per panel, 3 panels")
    with tempfile.TemporaryDirectory() as folder:
        ours = best(lambda: render_panels(panels, Path(folder) / "ours.png"))
        theirs = best(lambda: mplot3d_panels(meshes, Path(folder) / "mplot3d.png"))
        print(f"render_panels PNG       {ours * 1000:8.1f} ms")
        print(f"mplot3d plot_trisurf    {theirs * 1000:8.1f} ms   ({theirs / ours:.1f}x render_panels)")
        frames = []
        for k in range(24):
            angle = np.radians(20 * np.sin(2 * np.pi * k / 24))
            c, s = np.cos(angle), np.sin(angle)
            turned = part.points @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]).T
            frames.append([panels[0], Panel("turned", rest.with_points(turned)), Panel("coloured", rest.with_points(turned),
                           colors=turned[:, 1])])
        gif = best(lambda: render_animation(frames, Path(folder) / "a.gif", fps=12), repeats=1)
        print(f"render_animation GIF    {gif:8.2f} s for 24 frames ({gif / 24 * 1000:.0f} ms a frame, "
              f"{gif / 24 / ours:.2f}x one PNG)")


if __name__ == "__main__":
    main()
