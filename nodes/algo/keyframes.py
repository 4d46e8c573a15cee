"""Keyframe sampling and transform hierarchies.

A clip (a glTF animation) is parsed once into :class:`Clip`: its channels grouped by target
property and interpolation, each group padded into dense arrays, so sampling a clip at one
time is one compiled loop per group (no Python loop over channels or nodes); the numpy
versions (:func:`sample_group`, :func:`sample_clip_reference`) are what the tests compare with.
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
    """An animation clip: channel groups, its time range (seconds) and ``animated``, the sorted
    indices of the nodes its groups target (found once, when the clip is made)."""

    name: str
    groups: tuple
    start: float
    end: float
    animated: np.ndarray | None = None

    def __post_init__(self):
        if self.animated is None:
            targets = [g.targets for g in self.groups]
            animated = np.unique(np.concatenate(targets)) if targets else np.zeros(0, np.int64)
            animated.flags.writeable = False
            object.__setattr__(self, "animated", animated)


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


def sample_clip_reference(clip: Clip, time: float, translation, rotation, scale):
    """Plain numpy :func:`sample_clip` (one :func:`sample_group` per group), for the tests."""
    time = min(max(float(time), clip.start), clip.end)
    trs = {"translation": np.array(translation, dtype=np.float64),
           "rotation": np.array(rotation, dtype=np.float64),
           "scale": np.array(scale, dtype=np.float64)}
    for group in clip.groups:
        trs[group.path][group.targets] = sample_group(group, time)
    return trs["translation"], trs["rotation"], trs["scale"], clip.animated


def sample_clip(clip: Clip, time: float, translation, rotation, scale):
    """Local TRS of every node at ``time`` (seconds, clamped to the clip's range).

    ``translation`` (#N by 3), ``rotation`` (#N by 4) and ``scale`` (#N by 3) are the rest
    values; returns new arrays with the animated entries replaced, and the sorted indices of the
    animated nodes. Each group is sampled by a compiled loop over its channels (the same
    arithmetic as :func:`sample_group`; :func:`sample_clip_reference` is the numpy version).
    """
    time = min(max(float(time), clip.start), clip.end)
    trs = {"translation": np.array(translation, dtype=np.float64),
           "rotation": np.array(rotation, dtype=np.float64),
           "scale": np.array(scale, dtype=np.float64)}
    for group in clip.groups:
        kernel = _sample_cubic if group.interpolation == "CUBICSPLINE" else _sample_keys
        kernel(group.times, group.counts, group.values, group.targets, group.interpolation == "STEP",
               group.path == "rotation", time, trs[group.path])
    return trs["translation"], trs["rotation"], trs["scale"], clip.animated


@numba.njit(error_model="numpy", inline="always", cache=True)
def _span(times, counts, c, time):
    """Key ``k`` of channel ``c`` starting the span that holds ``time``, the next key and the
    fraction ``s`` of the span (as :func:`sample_group`: clamped to the channel's keys)."""
    last = counts[c] - 1
    low, high = 0, counts[c]  # the number of keys at or before time, by bisection
    while low < high:
        middle = (low + high) // 2
        if times[c, middle] <= time:
            low = middle + 1
        else:
            high = middle
    k = min(max(low - 1, 0), max(last - 1, 0))
    k1 = min(k + 1, last)
    t0, t1 = times[c, k], times[c, k1]
    span = t1 - t0
    s = (time - t0) / span if span > 0.0 else 0.0
    return k, k1, min(max(s, 0.0), 1.0), span


@numba.njit(error_model="numpy", inline="always", cache=True)
def _normalized(q, out, row):
    """``out[row]`` <- unit quaternion ``q`` (the identity for a zero one), as quat_normalize."""
    length = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if length > 0.0:
        for d in range(4):
            out[row, d] = q[d] / length
    else:
        out[row, 0], out[row, 1], out[row, 2], out[row, 3] = 0.0, 0.0, 0.0, 1.0


@numba.njit(error_model="numpy", cache=True)
def _sample_keys(times, counts, values, targets, step, rotation, time, out):
    """STEP and LINEAR channels of a group at ``time`` into ``out[targets]`` (LINEAR rotations
    slerp as quat_slerp: the shorter arc, a normalized lerp when nearly parallel)."""
    width = values.shape[2]
    q = np.empty(4)
    for c in range(targets.shape[0]):
        k, k1, s, _ = _span(times, counts, c, time)
        row = targets[c]
        if step:
            key = k1 if s >= 1.0 else k
            for d in range(width):
                out[row, d] = values[c, key, d]
        elif not rotation:
            for d in range(width):
                a = values[c, k, d]
                out[row, d] = a + s * (values[c, k1, d] - a)
        else:
            dot = 0.0
            for d in range(4):
                dot += values[c, k, d] * values[c, k1, d]
            flip = -1.0 if dot < 0.0 else 1.0
            dot = abs(dot)
            if dot > 0.9995:
                wa, wb = 1.0 - s, s
            else:
                theta = np.arccos(min(max(dot, -1.0), 1.0))
                sin_theta = np.sin(theta)
                wa, wb = np.sin((1.0 - s) * theta) / sin_theta, np.sin(s * theta) / sin_theta
            for d in range(4):
                q[d] = wa * values[c, k, d] + wb * (flip * values[c, k1, d])
            _normalized(q, out, row)


@numba.njit(error_model="numpy", cache=True)
def _sample_cubic(times, counts, values, targets, step, rotation, time, out):
    """CUBICSPLINE channels of a group (glTF's Hermite spline, tangents scaled by the span)."""
    width = values.shape[3]
    q = np.empty(4)
    for c in range(targets.shape[0]):
        k, k1, s, span = _span(times, counts, c, time)
        s2 = s * s
        s3 = s2 * s
        h00 = 2 * s3 - 3 * s2 + 1
        h10 = (s3 - 2 * s2 + s) * span
        h01 = -2 * s3 + 3 * s2
        h11 = (s3 - s2) * span
        row = targets[c]
        for d in range(width):
            value = (h00 * values[c, k, 1, d] + h10 * values[c, k, 2, d] + h01 * values[c, k1, 1, d]
                     + h11 * values[c, k1, 0, d])
            if rotation:
                q[d] = value
            else:
                out[row, d] = value
        if rotation:
            _normalized(q, out, row)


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


def world_matrices(local, parents, levels=None, order=None) -> np.ndarray:
    """#N by 4 by 4 world matrices ``world[n] = world[parent[n]] @ local[n]``.

    ``levels`` from :func:`hierarchy_levels` (computed if omitted) give a parents-first order,
    or ``order`` gives one directly (``arange(#N)`` for nodes numbered parents first, as a glTF
    file's are once read); the products run in a compiled loop over that order (a few
    microseconds for hundreds of nodes). :func:`world_matrices_reference` is the numpy version,
    one batched product per level.
    """
    local = np.ascontiguousarray(local, dtype=np.float64)
    parents = np.asarray(parents, dtype=np.int64)
    if order is None:
        if levels is None:
            levels = hierarchy_levels(parents)
        order = np.concatenate(levels) if levels else np.zeros(0, np.int64)
    world = local.copy()
    _compose_in_place(parents, np.asarray(order, dtype=np.int64), world)
    return world


def posed_world_matrices(rest_local, translation, rotation, scale, animated, parents, order) -> np.ndarray:
    """#N by 4 by 4 world matrices of a pose: ``world_matrices(local_matrices(rest_local,
    translation, rotation, scale, animated), parents, order=order)`` in one compiled call (a
    frame of an animation reader), the same arithmetic bit for bit.

    ``rest_local``: #N by 4 by 4 local rest matrices; ``translation``, ``rotation``, ``scale``:
    #N by 3, 4, 3 local TRS of which the ``animated`` nodes' are used; ``parents``: #N (-1 for a
    root); ``order``: a parents-first order of every node (``arange(#N)`` for a glTF file's).
    """
    world = np.array(rest_local, dtype=np.float64)
    if world.ndim != 3 or world.shape[1:] != (4, 4) or len(parents) != len(world) or len(order) != len(world):
        raise ValueError(f"posed_world_matrices needs #N by 4 by 4 rest matrices, #N parents and an order of all "
                         f"#N nodes, got {world.shape}, {len(parents)} parents and {len(order)} in the order: give "
                         f"every node once, parents first (np.concatenate(hierarchy_levels(parents)))")
    _trs_into(np.ascontiguousarray(translation, dtype=np.float64), np.ascontiguousarray(rotation, dtype=np.float64),
              np.ascontiguousarray(scale, dtype=np.float64), np.asarray(animated, dtype=np.int64), world)
    _compose_in_place(np.asarray(parents, dtype=np.int64), np.asarray(order, dtype=np.int64), world)
    return world


@numba.njit(cache=True)
def _compose_in_place(parents, order, world):
    """``world[n] <- world[parents[n]] @ world[n]`` over ``order``, each node's local matrix read
    whole before it is overwritten (each entry summed over k in order)."""
    local = np.empty((4, 4))
    for n in order:
        p = parents[n]
        if p < 0:
            continue
        for r in range(4):
            for c in range(4):
                local[r, c] = world[n, r, c]
        for r in range(4):
            for c in range(4):
                world[n, r, c] = (world[p, r, 0] * local[0, c] + world[p, r, 1] * local[1, c]
                                  + world[p, r, 2] * local[2, c] + world[p, r, 3] * local[3, c])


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


def local_matrices_reference(rest_local, translation, rotation, scale, animated) -> np.ndarray:
    """Plain numpy :func:`local_matrices`."""
    local = np.array(rest_local, dtype=np.float64)
    if len(animated):
        local[animated] = trs_to_matrix(translation[animated], rotation[animated], scale[animated])
    return local


def local_matrices(rest_local, translation, rotation, scale, animated) -> np.ndarray:
    """#N by 4 by 4 local matrices: the rest matrices, with the ``animated`` nodes rebuilt from
    their TRS (glTF nodes given by a matrix are never animated); compiled, the same arithmetic
    as :func:`~nodes.algo.transforms.trs_to_matrix`."""
    local = np.array(rest_local, dtype=np.float64)
    _trs_into(np.ascontiguousarray(translation, dtype=np.float64), np.ascontiguousarray(rotation, dtype=np.float64),
              np.ascontiguousarray(scale, dtype=np.float64), np.asarray(animated, dtype=np.int64), local)
    return local


@numba.njit(error_model="numpy", cache=True)
def _trs_into(translation, rotation, scale, animated, local):
    for n in animated:
        x, y, z, w = rotation[n, 0], rotation[n, 1], rotation[n, 2], rotation[n, 3]
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz = x * y, x * z, y * z
        wx, wy, wz = w * x, w * y, w * z
        sx, sy, sz = scale[n, 0], scale[n, 1], scale[n, 2]
        local[n, 0, 0] = (1.0 - 2.0 * (yy + zz)) * sx
        local[n, 0, 1] = 2.0 * (xy - wz) * sy
        local[n, 0, 2] = 2.0 * (xz + wy) * sz
        local[n, 1, 0] = 2.0 * (xy + wz) * sx
        local[n, 1, 1] = (1.0 - 2.0 * (xx + zz)) * sy
        local[n, 1, 2] = 2.0 * (yz - wx) * sz
        local[n, 2, 0] = 2.0 * (xz - wy) * sx
        local[n, 2, 1] = 2.0 * (yz + wx) * sy
        local[n, 2, 2] = (1.0 - 2.0 * (xx + yy)) * sz
        for r in range(3):
            local[n, r, 3] = translation[n, r]
            local[n, 3, r] = 0.0
        local[n, 3, 3] = 1.0
