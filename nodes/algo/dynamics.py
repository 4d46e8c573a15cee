"""Curve dynamics: control points that follow a goal curve, one frame at a time.

Model, per control point of mass ``m`` at ``x`` with velocity ``v``, its goal ``g`` moving at
``vg`` (the goal's velocity over the frame):

    m a = k (g - x) - c (v - vg) + m gravity

integrated with ``substeps`` implicit (backward) Euler steps of ``h = dt / substeps`` each, the
goal moving linearly from its previous to its current position across the substeps. The spring
and damper are solved implicitly, per point in closed form::

    v' = (v + h k/m (g - x) + h c/m vg + h gravity) / (1 + h c/m + h^2 k/m)

which is unconditionally stable (it only removes energy) for any ``k >= 0``, ``c >= 0``,
``m > 0``. Damping acts on the velocity relative to the goal, so a goal in steady motion is
followed without lag. After each substep, length constraints keep every segment of the control
polygon from stretching beyond the goal's current segment length (inextensible like a rope;
shortening is resisted by the goal springs only, which keeps the constraint set convex):
``iterations`` Gauss-Seidel passes of a position projection (position-based dynamics), each
moving the two points of a stretched segment by ``strength`` of the excess (only the child when
the root is pinned); the velocity is then the position change over the substep. A pinned root
sits on its goal.

Energy (kinetic + goal springs + gravity potential) never grows while the goal is still: the
projection can add a little, so when a substep without input ends with more energy than it
began with, its velocities are scaled down to the energy it began with; if the positions alone
hold more, the substep's motion is first halved until they do not (a blend of two states that
satisfy the constraints satisfies them too: the set is convex). With a pinned root and
``strength`` 1 a last root-to-tip pass makes every segment exactly satisfy its constraint, so
each substep starts feasible. With the goal moving no clamp applies.

State (:class:`DynamicsState`): positions, velocities and the goal at the state's frame, all
#P by 3, read-only. The kernel is compiled with numba; :func:`dynamics_step_reference` is the
plain numpy reference the tests compare it with.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from rigraph.values import readonly


@dataclass(frozen=True, eq=False)
class DynamicsState:
    """Simulation state at one frame: #P by 3 ``positions``, ``velocities`` and ``goal``."""

    positions: np.ndarray
    velocities: np.ndarray
    goal: np.ndarray

    def __post_init__(self):
        for name in ("positions", "velocities", "goal"):
            object.__setattr__(self, name, readonly(getattr(self, name), np.float64))


def dynamics_rest(goal) -> DynamicsState:
    """The state at the start frame: at rest on the #P by 3 ``goal``."""
    goal = np.array(goal, dtype=np.float64)
    return DynamicsState(goal, np.zeros_like(goal), goal)


@numba.njit(cache=True)
def _step_kernel(x, v, goal_previous, goal, dt, stiffness, damping, mass, gravity, strength,
                 iterations, substeps, pin_root):
    count = x.shape[0]
    h = dt / substeps
    spring = h * stiffness / mass
    drag = h * damping / mass
    denominator = 1.0 + drag + h * spring
    old = np.empty(3)
    current_goal = np.empty((count, 3))
    rest = np.empty(count - 1)
    goal_velocity = (goal - goal_previous) / dt
    still = True
    for p in range(count):
        for d in range(3):
            if goal[p, d] != goal_previous[p, d]:
                still = False
    before = _energy(x, v, goal, stiffness, mass, gravity)
    for step in range(1, substeps + 1):
        t = step / substeps
        for p in range(count):
            for d in range(3):
                current_goal[p, d] = goal_previous[p, d] + t * (goal[p, d] - goal_previous[p, d])
        for s in range(count - 1):
            length = 0.0
            for d in range(3):
                delta = current_goal[s + 1, d] - current_goal[s, d]
                length += delta * delta
            rest[s] = np.sqrt(length)
        start = x.copy()
        for p in range(count):
            for d in range(3):
                velocity = (v[p, d] + spring * (current_goal[p, d] - x[p, d]) + drag * goal_velocity[p, d]
                            + h * gravity[d]) / denominator
                x[p, d] += h * velocity
        if pin_root:
            for d in range(3):
                x[0, d] = current_goal[0, d]
        if strength > 0.0:
            for _ in range(iterations):
                for s in range(count - 1):
                    length = 0.0
                    for d in range(3):
                        old[d] = x[s + 1, d] - x[s, d]
                        length += old[d] * old[d]
                    length = np.sqrt(length)
                    if length <= 1e-300:
                        continue
                    if length <= rest[s]:
                        continue
                    scale = strength * (length - rest[s]) / length
                    if pin_root and s == 0:
                        for d in range(3):
                            x[1, d] -= scale * old[d]
                    else:
                        for d in range(3):
                            x[s, d] += 0.5 * scale * old[d]
                            x[s + 1, d] -= 0.5 * scale * old[d]
            if pin_root and strength == 1.0:
                _follow_the_leader(x, rest)
        for p in range(count):
            for d in range(3):
                v[p, d] = (x[p, d] - start[p, d]) / h
        if still:
            after = _energy(x, v, current_goal, stiffness, mass, gravity)
            if after > before:
                _clamp_energy(x, v, start, current_goal, stiffness, mass, gravity, before, h)
            before = _energy(x, v, current_goal, stiffness, mass, gravity)
    return x, v


@numba.njit(cache=True)
def _follow_the_leader(x, rest):
    """From the root out, pull every point within its segment's rest length of its parent."""
    for s in range(x.shape[0] - 1):
        length = 0.0
        for d in range(3):
            length += (x[s + 1, d] - x[s, d]) ** 2
        length = np.sqrt(length)
        if length > rest[s]:
            scale = rest[s] / length
            for d in range(3):
                x[s + 1, d] = x[s, d] + scale * (x[s + 1, d] - x[s, d])


@numba.njit(cache=True)
def _potential(x, goal, stiffness, mass, gravity):
    total = 0.0
    for p in range(x.shape[0]):
        for d in range(3):
            delta = x[p, d] - goal[p, d]
            total += 0.5 * stiffness * delta * delta - mass * gravity[d] * x[p, d]
    return total


@numba.njit(cache=True)
def _energy(x, v, goal, stiffness, mass, gravity):
    kinetic = 0.0
    for p in range(x.shape[0]):
        for d in range(3):
            kinetic += 0.5 * mass * v[p, d] * v[p, d]
    return kinetic + _potential(x, goal, stiffness, mass, gravity)


@numba.njit(cache=True)
def _clamp_energy(x, v, start, goal, stiffness, mass, gravity, budget, h):
    potential = _potential(x, goal, stiffness, mass, gravity)
    kinetic = 0.0
    for p in range(x.shape[0]):
        for d in range(3):
            kinetic += 0.5 * mass * v[p, d] * v[p, d]
    if potential <= budget and kinetic > 0.0:
        factor = np.sqrt(max(budget - potential, 0.0) / kinetic)
        for p in range(x.shape[0]):
            for d in range(3):
                v[p, d] *= factor
    else:
        target = x.copy()
        fraction = 1.0
        for _ in range(30):
            fraction *= 0.5
            for p in range(x.shape[0]):
                for d in range(3):
                    x[p, d] = start[p, d] + fraction * (target[p, d] - start[p, d])
            if _potential(x, goal, stiffness, mass, gravity) <= budget:
                break
        if _potential(x, goal, stiffness, mass, gravity) > budget:
            fraction = 0.0
            for p in range(x.shape[0]):
                for d in range(3):
                    x[p, d] = start[p, d]
        potential = _potential(x, goal, stiffness, mass, gravity)
        kinetic = 0.0
        for p in range(x.shape[0]):
            for d in range(3):
                v[p, d] = (x[p, d] - start[p, d]) / h
                kinetic += 0.5 * mass * v[p, d] * v[p, d]
        if potential + kinetic > budget:
            factor = np.sqrt(max(budget - potential, 0.0) / kinetic) if kinetic > 0.0 else 0.0
            for p in range(x.shape[0]):
                for d in range(3):
                    v[p, d] *= factor


def _check(goal, state, dt, mass, substeps, iterations):
    if goal.shape != state.positions.shape:
        raise ValueError(f"dynamics: the goal curve has {goal.shape[0]} control points but the simulated curve "
                         f"has {state.positions.shape[0]}; the control point count changed during the "
                         f"simulation (re-simulate from the start frame)")
    if not (dt > 0.0 and mass > 0.0 and substeps >= 1 and iterations >= 1):
        raise ValueError(f"dynamics: need dt > 0, mass > 0, substeps >= 1 and iterations >= 1, got dt {dt}, "
                         f"mass {mass}, substeps {substeps}, iterations {iterations}")


def dynamics_step(state: DynamicsState, goal, dt: float, stiffness: float = 100.0, damping: float = 5.0,
                  mass: float = 1.0, gravity=(0.0, 0.0, 0.0), length_strength: float = 1.0,
                  iterations: int = 4, substeps: int = 4, pin_root: bool = True) -> DynamicsState:
    """Advance ``state`` by one frame of ``dt`` seconds toward the #P by 3 ``goal`` (module doc).

    - ``stiffness`` >= 0, ``damping`` >= 0 (per second, times mass), ``mass`` > 0 (per point).
    - ``gravity``: acceleration 3-vector, world units per second squared.
    - ``length_strength`` in [0, 1]: how strongly segment lengths are held at the goal's;
      ``iterations`` constraint passes per substep.
    """
    goal = np.asarray(goal, dtype=np.float64)
    _check(goal, state, dt, mass, substeps, iterations)
    x, v = _step_kernel(np.array(state.positions), np.array(state.velocities), np.asarray(state.goal),
                        np.ascontiguousarray(goal), float(dt), float(stiffness), float(damping), float(mass),
                        np.asarray(gravity, dtype=np.float64), float(length_strength), int(iterations),
                        int(substeps), bool(pin_root))
    return DynamicsState(x, v, goal)


def dynamics_step_reference(state: DynamicsState, goal, dt: float, stiffness: float = 100.0,
                            damping: float = 5.0, mass: float = 1.0, gravity=(0.0, 0.0, 0.0),
                            length_strength: float = 1.0, iterations: int = 4, substeps: int = 4,
                            pin_root: bool = True) -> DynamicsState:
    """Plain numpy reference of :func:`dynamics_step` (same arguments, same result)."""
    goal = np.asarray(goal, dtype=np.float64)
    _check(goal, state, dt, mass, substeps, iterations)
    gravity = np.asarray(gravity, dtype=np.float64)
    x, v = np.array(state.positions), np.array(state.velocities)
    previous = np.asarray(state.goal)
    h = dt / substeps
    spring, drag = h * stiffness / mass, h * damping / mass
    goal_velocity = (goal - previous) / dt
    still = bool(np.all(goal == previous))

    def energy(x, v, target):
        return dynamics_energy(DynamicsState(x, v, target), stiffness, mass, gravity)

    before = energy(x, v, goal)
    for step in range(1, substeps + 1):
        current = previous + (step / substeps) * (goal - previous)
        rest = np.linalg.norm(np.diff(current, axis=0), axis=1)
        start = x.copy()
        v = (v + spring * (current - x) + drag * goal_velocity + h * gravity) / (1.0 + drag + h * spring)
        x = x + h * v
        if pin_root:
            x[0] = current[0]
        if length_strength > 0.0:
            for _ in range(iterations):
                for s in range(len(x) - 1):
                    delta = x[s + 1] - x[s]
                    length = np.linalg.norm(delta)
                    if length <= 1e-300 or length <= rest[s]:
                        continue
                    correction = length_strength * (length - rest[s]) / length * delta
                    if pin_root and s == 0:
                        x[1] -= correction
                    else:
                        x[s] += 0.5 * correction
                        x[s + 1] -= 0.5 * correction
            if pin_root and length_strength == 1.0:
                for s in range(len(x) - 1):
                    length = np.linalg.norm(x[s + 1] - x[s])
                    if length > rest[s]:
                        x[s + 1] = x[s] + rest[s] / length * (x[s + 1] - x[s])
        v = (x - start) / h
        if still and energy(x, v, current) > before:
            potential = energy(x, np.zeros_like(v), current)
            kinetic = 0.5 * mass * float((v ** 2).sum())
            if potential <= before and kinetic > 0.0:
                v = v * np.sqrt(max(before - potential, 0.0) / kinetic)
            else:
                target, fraction = x, 1.0
                for _ in range(30):
                    fraction *= 0.5
                    x = start + fraction * (target - start)
                    if energy(x, np.zeros_like(v), current) <= before:
                        break
                if energy(x, np.zeros_like(v), current) > before:
                    x = start.copy()
                potential = energy(x, np.zeros_like(v), current)
                v = (x - start) / h
                kinetic = 0.5 * mass * float((v ** 2).sum())
                if potential + kinetic > before:
                    v = v * (np.sqrt(max(before - potential, 0.0) / kinetic) if kinetic > 0.0 else 0.0)
        if still:
            before = energy(x, v, current)
    return DynamicsState(x, v, goal)


def dynamics_energy(state: DynamicsState, stiffness: float, mass: float, gravity=(0.0, 0.0, 0.0)) -> float:
    """Kinetic + spring + gravity potential energy of a state against its own goal."""
    gravity = np.asarray(gravity, dtype=np.float64)
    kinetic = 0.5 * mass * float((state.velocities ** 2).sum())
    spring = 0.5 * stiffness * float(((state.positions - state.goal) ** 2).sum())
    return kinetic + spring - mass * float((state.positions @ gravity).sum())
