"""Procedural character parts: closed meshes with a joint chain and smooth automatic skin weights.

Every part is a surface of revolution around its chain's axis (a profile of radius against height,
revolved), optionally shaped further (a head deeper than wide, shoulders wider than deep), so it
is closed, two-manifold and wound counter-clockwise seen from outside. Its joints sit on the
axis; their skin weights depend only on the height along the axis, blending smoothly (a C2
smootherstep) from one joint to the next over a window centred on each joint. That is the
classic rigger's first pass, and under linear blend skinning it creases and collapses where a
joint bends or twists: the artefacts a resculptor is meant to fix.

Conventions: world space, Y up, the front is +Z, units of about a metre (a neck is 0.3 tall).
Joints have identity rest orientations, so a joint's local axes are the world axes at rest:
bending an arm's elbow by +90 degrees about Z raises the forearm (it lies along +X); tilting the
head by +angle about X nods it forward and down, compressing the front of the neck.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Part:
    """A procedural character part, in its bind pose, in world space.

    - ``points``: #V by 3 positions; ``faces``: #F by 3 vertex indices (counter-clockwise seen
      from outside; the surface is closed).
    - ``names``: #J joint names; ``parents``: #J parent indices (-1 for the root, parents first);
      ``rest_local``: #J by 4 by 4 rest transforms relative to the parent (translations only).
    - ``rest_world``: #J by 4 by 4 bind world matrices of the joints.
    - ``indices``, ``weights``: #V by N joint indices and skin weights (each row sums to 1).
    - ``blend_widths``: #J widths, along the axis, of the weight blend centred on each joint
      (the root's is unused): a weight's slope is at most 1.875 over its width.
    - ``curves``: name -> #P by 3 control points of cubic curves lying on the surface, placed
      where a resculptor is useful (the front of the neck, the top of the upper arm...).
    """

    points: np.ndarray
    faces: np.ndarray
    names: tuple
    parents: np.ndarray
    rest_local: np.ndarray
    rest_world: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    blend_widths: np.ndarray
    curves: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Building blocks


def smootherstep(x):
    """Perlin's C2 step: 0 for x <= 0, 1 for x >= 1, ``6x^5 - 15x^4 + 10x^3`` between."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def smooth_polyline(control, iterations: int = 5) -> np.ndarray:
    """Chaikin corner cutting of an open #P by 2 polyline, keeping both end points.

    The limit is the quadratic B-spline of ``control``: smooth, inside the control polygon, and
    tangent to its first and last legs at the ends (so a profile starting horizontally on the
    axis gives a smooth pole when revolved).
    """
    points = np.asarray(control, dtype=np.float64)
    for _ in range(iterations):
        a, b = points[:-1], points[1:]
        cut = np.empty((2 * len(a), points.shape[1]))
        cut[0::2] = 0.75 * a + 0.25 * b
        cut[1::2] = 0.25 * a + 0.75 * b
        points = np.vstack([points[:1], cut[1:-1], points[-1:]])
    return points


class Profile:
    """A revolution profile: #P by 2 (radius, height) points from the bottom pole to the top
    pole (radius 0 at both), parameterized by normalized arclength ``t`` in [0, 1]."""

    def __init__(self, radius_height):
        samples = np.asarray(radius_height, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != 2 or len(samples) < 3:
            raise ValueError(f"a profile needs at least 3 (radius, height) points, got shape {samples.shape}")
        samples = samples.copy()
        samples[[0, -1], 0] = 0.0
        lengths = np.linalg.norm(np.diff(samples, axis=0), axis=1)
        keep = np.concatenate([[True], lengths > 1e-12])
        samples = samples[keep]
        arclength = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(samples, axis=0), axis=1))])
        self.samples = samples
        self.t = arclength / arclength[-1]
        self.length = float(arclength[-1])

    def at(self, t):
        """Radius and height at parameters ``t`` (#T): two #T arrays."""
        t = np.asarray(t, dtype=np.float64)
        return np.interp(t, self.t, self.samples[:, 0]), np.interp(t, self.t, self.samples[:, 1])

    def t_at_height(self, height, lo: float, hi: float):
        """Parameters where the profile reaches ``height`` (#H) within the part ``lo <= t <= hi``,
        which must rise monotonically there (a neck, an upper arm)."""
        mask = (self.t >= lo) & (self.t <= hi)
        h, t = self.samples[mask, 1], self.t[mask]
        if np.any(np.diff(h) <= 0):
            raise ValueError("t_at_height: the profile does not rise monotonically between the given parameters")
        return np.interp(height, h, t)


def revolve(profile: Profile, rings: int, segments: int):
    """A closed surface of revolution around +Y.

    ``rings`` rings of ``segments`` vertices at even arclength along the profile, plus a pole at
    each end. Angle 0 is +Z (the front) and angles grow toward +X. Returns #V by 3 points, #F by 3
    faces (counter-clockwise seen from outside), and the #V profile parameter ``t`` and #V
    angle of each vertex.
    """
    if rings < 2 or segments < 3:
        raise ValueError(f"revolve needs rings >= 2 and segments >= 3, got {rings} and {segments}")
    t_rings = np.arange(1, rings + 1) / (rings + 1)
    theta = 2.0 * np.pi * np.arange(segments) / segments
    t = np.concatenate([[0.0], np.repeat(t_rings, segments), [1.0]])
    angle = np.concatenate([[0.0], np.tile(theta, rings), [0.0]])
    points = surface_points(profile, t, angle)

    ring = 1 + np.arange(rings - 1)[:, None] * segments
    j = np.arange(segments)[None, :]
    a = ring + j
    b = ring + (j + 1) % segments
    c = b + segments
    d = a + segments
    quads = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2).reshape(-1, 3)
    bottom, top = 0, 1 + rings * segments
    first = 1 + np.arange(segments)
    last = 1 + (rings - 1) * segments + np.arange(segments)
    fan_bottom = np.stack([np.full(segments, bottom), np.roll(first, -1), first], -1)
    fan_top = np.stack([np.full(segments, top), last, np.roll(last, -1)], -1)
    faces = np.vstack([fan_bottom, quads, fan_top]).astype(np.int64)
    return points, faces, t, angle


def surface_points(profile: Profile, t, angle) -> np.ndarray:
    """#T by 3 points of the revolved profile at parameters ``t`` and angles (radians)."""
    radius, height = profile.at(t)
    angle = np.asarray(angle, dtype=np.float64)
    return np.stack([radius * np.sin(angle), height, radius * np.cos(angle)], axis=-1)


def chain_weights(height, joint_heights, blend_widths, max_influences: int = 4):
    """Smooth skin weights along a joint chain lying on an axis.

    - ``height``: #V positions of the vertices along the axis.
    - ``joint_heights``: #J increasing positions of the joints along the axis; joint ``j`` owns
      the stretch from itself to joint ``j + 1`` (the last one owns everything beyond it, the
      first everything before it).
    - ``blend_widths``: #J widths of the blend window centred on each joint (the first is
      unused); a window must fit in the stretches on either side (see :func:`fit_blend_widths`).

    Joint ``j``'s weight is ``step_j - step_{j+1}`` with ``step_j`` a C2 smootherstep rising
    across joint ``j``'s window (``step_0 = 1``, ``step_J = 0``), so the weights are smooth,
    non-negative and sum to 1. Returns #V by N ``indices`` and ``weights`` with
    ``N = min(#J, max_influences)``, the heaviest influences first (renormalized).
    """
    height = np.asarray(height, dtype=np.float64)
    joint_heights = np.asarray(joint_heights, dtype=np.float64)
    widths = np.asarray(blend_widths, dtype=np.float64)
    count = len(joint_heights)
    if count and np.any(np.diff(joint_heights) <= 0):
        raise ValueError(f"chain_weights: joint heights must increase, got {joint_heights.tolist()}")
    steps = np.ones((len(height), count + 1))
    steps[:, count] = 0.0
    for j in range(1, count):  # loop over joints, vectorized over vertices
        width = max(widths[j], 1e-12)
        steps[:, j] = smootherstep((height - joint_heights[j]) / width + 0.5)
    weights = np.clip(steps[:, :-1] - steps[:, 1:], 0.0, None)
    keep = min(count, max_influences)
    order = np.argsort(-weights, axis=1, kind="stable")[:, :keep]
    kept = np.take_along_axis(weights, order, axis=1)
    kept /= kept.sum(axis=1, keepdims=True)
    return order.astype(np.int64), kept


def fit_blend_widths(joint_heights, blend: float) -> np.ndarray:
    """#J blend window widths: ``blend`` (in (0, 1]) times the shorter stretch beside each joint,
    so neighbouring windows never overlap (at 1 they touch and the whole chain blends)."""
    joint_heights = np.asarray(joint_heights, dtype=np.float64)
    stretches = np.diff(joint_heights)
    before = np.concatenate([[np.inf], stretches])
    after = np.concatenate([stretches, [np.inf]])
    shorter = np.minimum(before, after)
    shorter[~np.isfinite(shorter)] = stretches.min() if len(stretches) else 1.0
    return blend * shorter


def chain_along_axis(names, heights, axis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A chain of joints (each the parent of the next) at ``heights`` along a unit ``axis``.

    Returns #J parents, #J by 4 by 4 ``rest_local`` and #J by 4 by 4 ``rest_world``
    (translations only).
    """
    heights = np.asarray(heights, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    count = len(names)
    parents = np.arange(count, dtype=np.int64) - 1
    rest_world = np.tile(np.eye(4), (count, 1, 1))
    rest_world[:, :3, 3] = heights[:, None] * axis
    rest_local = rest_world.copy()
    rest_local[1:, :3, 3] -= rest_world[:-1, :3, 3]
    return parents, rest_local, rest_world


#: Rotations taking the build axis (+Y) to the part's axis (proper rotations: winding is kept).
AXES = {
    "y": np.eye(3),
    "x": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # +Y -> +X, +X -> -Y
    "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # +Y -> +Z, +Z -> -Y
}


def _check_resolution(rings: int, segments: int):
    if rings < 4:
        raise ValueError(f"rings must be at least 4, got {rings}")
    if segments < 6:
        raise ValueError(f"segments must be at least 6, got {segments}")


# --------------------------------------------------------------------------------------------
# Parts


def capsule(radius: float = 0.1, length: float = 1.0, joints: int = 2, rings: int = 48,
            segments: int = 32, blend: float = 0.5, axis: str = "y") -> Part:
    """A capsule (a tube of ``radius`` and ``length`` with hemispherical caps) around a chain.

    The tube starts at the origin and runs ``length`` along ``axis`` ('x', 'y' or 'z'), with
    caps beyond both ends. ``joints`` joints ``joint_0...`` are evenly spaced from the origin,
    ``length / joints`` apart (each owns one stretch of the tube; the last also the far cap);
    ``blend`` in (0, 1] sets the width of the weight blend across each joint as a fraction of
    the stretch. ``rings`` rings of ``segments`` vertices. Curves: ``axis`` (the centre line,
    tip to tip of the tube).
    """
    if radius <= 0 or length <= 0:
        raise ValueError(f"capsule: radius and length must be > 0, got {radius} and {length}")
    if joints < 1:
        raise ValueError(f"capsule: joints must be at least 1, got {joints}")
    if not 0 < blend <= 1:
        raise ValueError(f"capsule: blend must be in (0, 1], got {blend}")
    _check_resolution(rings, segments)
    if axis not in AXES:
        raise ValueError(f"capsule: axis must be one of {sorted(AXES)}, got {axis!r}")
    angle = np.linspace(-0.5 * np.pi, 0.0, 65)
    bottom = np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    top = np.stack([radius * np.cos(-angle[::-1]), length + radius * np.sin(-angle[::-1])], -1)
    profile = Profile(np.vstack([bottom, top]))
    # Rings at even arclength would leave the tube with a share of length / (length + pi r);
    # that is what we want: the caps get rings in proportion to their size.
    points, faces, _, _ = revolve(profile, rings, segments)
    heights = np.arange(joints) * (length / joints)
    names = tuple(f"joint_{j}" for j in range(joints))
    widths = fit_blend_widths(np.append(heights, length), blend)[:joints]
    indices, weights = chain_weights(points[:, 1], heights, widths)
    rotation = AXES[axis]
    direction = rotation @ np.array([0.0, 1.0, 0.0])
    parents, rest_local, rest_world = chain_along_axis(names, heights, direction)
    line = np.linspace(0.0, length, 5)[:, None] * direction
    return Part(points @ rotation.T, faces, names, parents, rest_local, rest_world, indices, weights,
                widths, {"axis": line})


def arm(radius: float = 0.08, upper_length: float = 0.3, forearm_length: float = 0.26,
        rings: int = 72, segments: int = 32, blend: float = 0.6) -> Part:
    """A straight arm along +X (a T-pose left arm): shoulder cap, upper arm, elbow, forearm,
    wrist and a rounded hand, around the chain ``shoulder`` (at the origin), ``elbow`` (at
    ``upper_length``) and ``wrist`` (``forearm_length`` further).

    ``radius`` is the upper arm's radius near the shoulder; the arm tapers to about 0.8 of it at
    the elbow and 0.55 at the wrist. ``blend`` (in (0, 1]) is the weight blend's width across the
    elbow and wrist as a fraction of the shorter bone. Curves, on the surface: ``bicep`` (along
    the top, +Y, of the upper arm), ``elbow`` (along the back, -Y, from mid upper arm to mid
    forearm: the skin that slides over the elbow), ``axis`` (shoulder to wrist).
    """
    if min(radius, upper_length, forearm_length) <= 0:
        raise ValueError(f"arm: radius and lengths must be > 0, got {radius}, {upper_length}, {forearm_length}")
    if not 0 < blend <= 1:
        raise ValueError(f"arm: blend must be in (0, 1], got {blend}")
    _check_resolution(rings, segments)
    r, u, f = radius, upper_length, forearm_length
    wrist = u + f
    hand = 0.35 * f
    control = [
        (0.0, -0.9 * r), (0.7 * r, -0.85 * r), (1.0 * r, -0.3 * r),  # shoulder cap
        (1.0 * r, 0.25 * u), (0.93 * r, 0.6 * u), (0.8 * r, 0.92 * u),  # upper arm
        (0.8 * r, u + 0.1 * f), (0.85 * r, u + 0.3 * f),  # elbow, forearm muscles
        (0.62 * r, u + 0.8 * f), (0.55 * r, wrist),  # wrist
        (0.62 * r, wrist + 0.4 * hand), (0.6 * r, wrist + 0.8 * hand),  # hand
        (0.4 * r, wrist + hand), (0.0, wrist + 1.1 * hand),
    ]
    profile = Profile(smooth_polyline(control))
    points, faces, _, _ = revolve(profile, rings, segments)
    names = ("shoulder", "elbow", "wrist")
    heights = np.array([0.0, u, wrist])
    # the half of the wrist's window beyond the wrist fits in the hand (1.1 hand long)
    widths = fit_blend_widths(np.append(heights, wrist + 2.2 * hand), blend)[:3]
    indices, weights = chain_weights(points[:, 1], heights, widths)
    rotation = AXES["x"]
    parents, rest_local, rest_world = chain_along_axis(names, heights, rotation @ [0.0, 1.0, 0.0])
    # Curves on the surface: the upper arm's top is angle -90 degrees before the rotation to +X.
    span = _rising_span(profile, 0.1 * u, u + 0.6 * f)
    bicep_h = np.linspace(0.15 * u, 0.85 * u, 5)
    elbow_h = np.linspace(0.45 * u, u + 0.5 * f, 6)
    bicep = surface_points(profile, profile.t_at_height(bicep_h, *span), -0.5 * np.pi)
    elbow = surface_points(profile, profile.t_at_height(elbow_h, *span), 0.5 * np.pi)
    axis_line = np.linspace(0.0, wrist, 5)[:, None] * np.array([0.0, 1.0, 0.0])
    curves = {name: c @ rotation.T for name, c in (("bicep", bicep), ("elbow", elbow), ("axis", axis_line))}
    return Part(points @ rotation.T, faces, names, parents, rest_local, rest_world, indices, weights, widths, curves)


def _rising_span(profile: Profile, low: float, high: float) -> tuple[float, float]:
    """The profile parameters bracketing the first part of it that rises from ``low`` to ``high``."""
    h = profile.samples[:, 1]
    start = int(np.argmax(h >= low))
    stop = start + int(np.argmax(h[start:] >= high))
    return float(profile.t[max(start - 1, 0)]), float(profile.t[stop])


def head_on_neck(neck_radius: float = 0.09, neck_length: float = 0.3, head_size: float = 0.3,
                 neck_joints: int = 2, rings: int = 96, segments: int = 48, blend: float = 0.9,
                 shoulder_width: float = 2.2) -> Part:
    """A bust: a torso top (shoulders), a neck of ``neck_radius`` and ``neck_length`` rising
    from y = 0, and a head about ``head_size`` tall with a jaw overhanging the neck and a nose
    toward +Z, around the chain ``torso`` (the root, inside the chest), ``neck_0`` (at the neck's
    base)... ``neck_{n-1}`` and ``head`` (at the top of the neck, under the skull).

    ``blend`` (in (0, 1]) is the width of the weight blend across each neck joint and the head
    as a fraction of the neck bones (1: the whole neck blends). ``shoulder_width`` is the
    torso's width over its depth. Curves, on the surface: ``front`` (the front of the neck,
    base to chin: the resculptor of the talk's Figure 1), ``back`` (the nape), ``axis`` (the
    neck's centre line).
    """
    if min(neck_radius, neck_length, head_size, shoulder_width) <= 0:
        raise ValueError("head_on_neck: sizes must be > 0, got "
                         f"{neck_radius}, {neck_length}, {head_size}, {shoulder_width}")
    if neck_joints < 1:
        raise ValueError(f"head_on_neck: neck_joints must be at least 1, got {neck_joints}")
    if not 0 < blend <= 1:
        raise ValueError(f"head_on_neck: blend must be in (0, 1], got {blend}")
    _check_resolution(rings, segments)
    if neck_length < 0.5 * head_size:
        raise ValueError(f"head_on_neck: neck_length ({neck_length}) must be at least half of head_size "
                         f"({head_size}), or the jaw swallows the neck")
    n, top, s = neck_radius, neck_length, head_size
    torso = 2.0 * n  # the torso's half-depth
    base = 0.12 * top  # where the neck leaves the shoulders
    chin = top  # the head starts at the top of the neck
    control = [
        (0.0, -1.5 * torso), (0.9 * torso, -1.5 * torso), (torso, -1.2 * torso),  # chest
        (torso, -0.75 * torso), (0.85 * torso, -0.35 * torso),  # shoulders
        (0.6 * torso, -0.1 * torso), (1.15 * n, 0.5 * base),  # trapezius
        (n, base), (0.96 * n, 0.5 * (base + chin)), (n, chin - 0.05 * s),  # neck
        (1.2 * n, chin + 0.02 * s), (0.5 * s, chin + 0.08 * s),  # under the jaw
        (0.6 * s, chin + 0.35 * s), (0.55 * s, chin + 0.8 * s),  # skull
        (0.3 * s, chin + 0.98 * s), (0.0, chin + 1.0 * s),
    ]
    profile = Profile(smooth_polyline(control))
    points, faces, _, angle = revolve(profile, rings, segments)
    raw_height = points[:, 1].copy()

    def shape(p, raw_h, theta):
        """Head deeper than wide and pushed forward, a nose; shoulders wider than deep."""
        p = p.copy()
        head = smootherstep((raw_h - (chin - 0.05 * s)) / (0.3 * s))
        p[:, 2] = p[:, 2] * (1.0 + 0.15 * head) + 0.2 * s * head
        p[:, 0] = p[:, 0] * (1.0 - 0.08 * head)
        nose = 0.1 * s * np.exp(-((np.angle(np.exp(1j * theta))) / 0.22) ** 2
                                 - ((raw_h - (chin + 0.42 * s)) / (0.09 * s)) ** 2)
        p[:, 0] += nose * np.sin(theta)
        p[:, 2] += nose * np.cos(theta)
        shoulders = 1.0 - smootherstep((raw_h + 0.3 * torso) / (0.3 * torso + base))
        p[:, 0] = p[:, 0] * (1.0 + (shoulder_width - 1.0) * shoulders)
        return p

    points = shape(points, raw_height, angle)
    names = ("torso",) + tuple(f"neck_{j}" for j in range(neck_joints)) + ("head",)
    heights = np.concatenate([[-0.8 * torso], np.linspace(base, chin, neck_joints + 1)])
    widths = fit_blend_widths(heights, blend)
    widths[1] = widths[2]  # the torso bone is long; blend into the neck as softly as along it
    indices, weights = chain_weights(raw_height, heights, widths)
    parents, rest_local, rest_world = chain_along_axis(names, heights, [0.0, 1.0, 0.0])

    span = _rising_span(profile, base, chin - 0.03 * s)
    curve_h = np.linspace(base + 0.1 * (chin - base), chin - 0.05 * s, 5)
    curve_t = profile.t_at_height(curve_h, *span)

    def on_surface(theta):
        theta = np.full(len(curve_t), theta)
        return shape(surface_points(profile, curve_t, theta), profile.at(curve_t)[1], theta)

    axis_line = np.stack([np.zeros(5), np.linspace(base, chin, 5), np.zeros(5)], -1)
    curves = {"front": on_surface(0.0), "back": on_surface(np.pi), "axis": axis_line}
    return Part(points, faces, names, parents, rest_local, rest_world, indices, weights, widths, curves)
