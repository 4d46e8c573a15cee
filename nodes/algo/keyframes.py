"""Keyframe sampling and transform hierarchies.

A clip (a glTF animation) is parsed once into :class:`Clip`: its channels grouped by target
property and interpolation, each group padded into dense arrays, so sampling a clip at one
time is a few vectorized numpy operations per group (no Python loop over channels or nodes).
Local transforms become world matrices down the hierarchy in parents-first order (a compiled
loop, with a numpy reference that does one batched product per depth level).

Times are in seconds for clips, clamped to the first and last key. Rig-file keys (keyframed
params, the ``pose`` node's keys) use rigraph's one interpolation,
:func:`rigraph.animation.interpolate`; a clip's STEP and LINEAR samplers agree with its ``step``
and ``linear`` on translations and scales (rotations slerp), and CUBICSPLINE is glTF's own
Hermite spline with the file's tangents.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .transforms import quat_normalize, quat_slerp, trs_to_matrix

PATHS = ("translation", "rotation", "scale")
INTERPOLATIONS = ("STEP", "LINEAR", "CUBICSPLINE")


@dataclass(frozen=True, eq=False)
class ChannelGroup:
    """Channels of one clip animating one property with one interpolation.

    - ``path``: "translation", "rotation" or "scale"; ``interpolation``: STEP, LINEAR or
      CUBICSPLINE.
    - ``targets``: #C node indices; ``counts``: #C key counts.
    - ``times``: #C by K key times (seconds), each row padded after its last key with that key.
    - ``values``: #C by K by D key values (D = 4 for rotations, 3 otherwise); for CUBICSPLINE,
      #C by K by 3 by D holding (in-tangent, value, out-tangent) per key.
    """

    path: str
    interpolation: str
    targets: np.ndarray
    counts: np.ndarray
    times: np.ndarray
    values: np.ndarray


@dataclass(frozen=True, eq=False)
class Clip:
    """An animation clip: channel groups and its time range (seconds)."""

    name: str
    groups: tuple
    start: float
    end: float


def make_channel_group(path, interpolation, targets, times_list, values_list) -> ChannelGroup:
    """Pad per-channel key arrays into a :class:`ChannelGroup`.

    ``times_list``: #C arrays of K_c increasing times; ``values_list``: #C arrays of K_c by D
    values (K_c by 3 by D for CUBICSPLINE).
    """
    counts = np.array([len(t) for t in times_list], dtype=np.int64)
    width = int(counts.max())
    times = np.empty((len(times_list), width))
    first = np.asarray(values_list[0])
    values = np.empty((len(values_list), width) + first.shape[1:])
    for c, (t, v) in enumerate(zip(times_list, values_list)):
        times[c, : len(t)] = t
        times[c, len(t):] = t[-1]
        values[c, : len(t)] = v
        values[c, len(t):] = v[-1]
    return ChannelGroup(path, interpolation, np.asarray(targets, np.int64), counts, times, values)


def make_clip(name, groups) -> Clip:
    """A :class:`Clip` whose range spans the keys of all its groups."""
    groups = tuple(groups)
    if groups:
        start = float(min(g.times[:, 0].min() for g in groups))
        end = float(max(g.times.max() for g in groups))
    else:
        start = end = 0.0
    return Clip(name, groups, start, end)


def sample_group(group: ChannelGroup, time: float) -> np.ndarray:
    """#C by D values of a channel group at ``time`` (seconds), clamped to each channel's keys.

    LINEAR rotations use the shortest-path slerp; CUBICSPLINE uses glTF's Hermite spline with
    tangents scaled by the key interval; rotations are normalized.
    """
    times, counts = group.times, group.counts
    rows = np.arange(len(counts))
    last = counts - 1
    k = np.clip(np.sum(times <= time, axis=1) - 1, 0, np.maximum(last - 1, 0))
    k1 = np.minimum(k + 1, last)
    t0, t1 = times[rows, k], times[rows, k1]
    span = t1 - t0
    s = np.where(span > 0.0, (time - t0) / np.where(span > 0.0, span, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    rotation = group.path == "rotation"
    if group.interpolation == "STEP":
        result = np.where((s >= 1.0)[:, None], group.values[rows, k1], group.values[rows, k])
    elif group.interpolation == "LINEAR":
        a, b = group.values[rows, k], group.values[rows, k1]
        result = quat_slerp(a, b, s) if rotation else a + s[:, None] * (b - a)
    else:
        v0, out0 = group.values[rows, k, 1], group.values[rows, k, 2]
        v1, in1 = group.values[rows, k1, 1], group.values[rows, k1, 0]
        s2, s3 = s * s, s * s * s
        h00 = (2 * s3 - 3 * s2 + 1)[:, None]
        h10 = ((s3 - 2 * s2 + s) * span)[:, None]
        h01 = (-2 * s3 + 3 * s2)[:, None]
        h11 = ((s3 - s2) * span)[:, None]
        result = h00 * v0 + h10 * out0 + h01 * v1 + h11 * in1
        if rotation:
            result = quat_normalize(result)
    return result


def sample_clip(clip: Clip, time: float, translation, rotation, scale):
    """Local TRS of every node at ``time`` (seconds, clamped to the clip's range).

    ``translation`` (#N by 3), ``rotation`` (#N by 4) and ``scale`` (#N by 3) are the rest
    values; returns new arrays with the animated entries replaced, and the sorted indices of the
    animated nodes.
    """
    time = min(max(float(time), clip.start), clip.end)
    trs = {"translation": np.array(translation, dtype=np.float64),
           "rotation": np.array(rotation, dtype=np.float64),
           "scale": np.array(scale, dtype=np.float64)}
    animated = []
    for group in clip.groups:
        trs[group.path][group.targets] = sample_group(group, time)
        animated.append(group.targets)
    animated = np.unique(np.concatenate(animated)) if animated else np.zeros(0, np.int64)
    return trs["translation"], trs["rotation"], trs["scale"], animated


def hierarchy_levels(parents) -> list[np.ndarray]:
    """Node indices grouped by depth (roots first) for #N ``parents`` (-1 for a root).

    Raises ``ValueError`` on a cycle.
    """
    parents = np.asarray(parents, dtype=np.int64)
    depth = np.full(len(parents), -1, dtype=np.int64)
    depth[parents < 0] = 0
    for level in range(len(parents)):
        pending = depth < 0
        if not pending.any():
            break
        ready = pending & (depth[np.maximum(parents, 0)] == level)
        if not ready.any():
            raise ValueError(f"the node hierarchy has a cycle through nodes {np.flatnonzero(pending)[:5].tolist()}")
        depth[ready] = level + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)] if len(depth) else []


def world_matrices(local, parents, levels=None) -> np.ndarray:
    """#N by 4 by 4 world matrices ``world[n] = world[parent[n]] @ local[n]``.

    ``levels`` from :func:`hierarchy_levels` (computed if omitted) give a parents-first order;
    the products run in a compiled loop over that order (a few microseconds for hundreds of
    nodes). :func:`world_matrices_reference` is the numpy version, one batched product per level.
    """
    local = np.ascontiguousarray(local, dtype=np.float64)
    parents = np.asarray(parents, dtype=np.int64)
    if levels is None:
        levels = hierarchy_levels(parents)
    order = np.concatenate(levels) if levels else np.zeros(0, np.int64)
    world = local.copy()
    _compose_in_order(local, parents, order, world)
    return world


@numba.njit(cache=True)
def _compose_in_order(local, parents, order, world):
    for n in order:
        p = parents[n]
        if p < 0:
            continue
        for r in range(4):
            for c in range(4):
                world[n, r, c] = (world[p, r, 0] * local[n, 0, c] + world[p, r, 1] * local[n, 1, c]
                                  + world[p, r, 2] * local[n, 2, c] + world[p, r, 3] * local[n, 3, c])


def world_matrices_reference(local, parents, levels=None) -> np.ndarray:
    """Plain numpy :func:`world_matrices`: one batched matrix product per depth level."""
    local = np.asarray(local, dtype=np.float64)
    parents = np.asarray(parents, dtype=np.int64)
    if levels is None:
        levels = hierarchy_levels(parents)
    world = local.copy()
    for nodes in levels[1:]:
        world[nodes] = world[parents[nodes]] @ local[nodes]
    return world


def local_matrices(rest_local, translation, rotation, scale, animated) -> np.ndarray:
    """#N by 4 by 4 local matrices: the rest matrices, with the ``animated`` nodes rebuilt from
    their TRS (glTF nodes given by a matrix are never animated)."""
    local = np.array(rest_local, dtype=np.float64)
    if len(animated):
        local[animated] = trs_to_matrix(translation[animated], rotation[animated], scale[animated])
    return local
