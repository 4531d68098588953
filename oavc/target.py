"""Target behaviours: how the tracked target moves (static, waypoints, potential-field evasion).

Every behaviour follows the :class:`Target` protocol: ``step(target_pos, pursuers, dt, rng)``
returns the new position. Targets fly over obstacles (the paper's target may enter them), so
obstacles play no part here; the arena bounds do. Behaviours may keep state between steps
(the next waypoint, the wander heading): make a fresh one per run with :func:`make_target`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numba import njit

from oavc.validation import check_bounds

if TYPE_CHECKING:
    from oavc.scenario import TargetConfig

__all__ = ["EvadeTarget", "StaticTarget", "Target", "WaypointTarget", "make_target"]


class Target(Protocol):
    """A target behaviour."""

    def step(
        self, target_pos: np.ndarray, pursuers: np.ndarray, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Advance the target by ``dt``.

        Parameters
        ----------
        target_pos : numpy.ndarray
            Current position, m, shape (2,).
        pursuers : numpy.ndarray
            Pursuer positions, m, shape (n, 2) (n may be 0).
        dt : float
            Time step, s, >= 0.
        rng : numpy.random.Generator
            Randomness for behaviours that need it.

        Returns
        -------
        numpy.ndarray
            New position, m, shape (2,).
        """
        ...


def _check_step(target_pos: np.ndarray, pursuers: np.ndarray, dt: float):
    position = np.asarray(target_pos, dtype=float)
    if position.shape != (2,) or not np.isfinite(position).all():
        raise ValueError(f"target_pos must be a finite (2,) array, got {target_pos!r}")
    others = np.asarray(pursuers, dtype=float)
    if others.size == 0:
        others = others.reshape(0, 2)
    if others.ndim != 2 or others.shape[1] != 2 or not np.isfinite(others).all():
        raise ValueError(f"pursuers must be a finite (n, 2) array, got shape {others.shape}")
    if not math.isfinite(dt) or dt < 0.0:
        raise ValueError(f"dt must be finite and >= 0, got {dt}")
    return position, others, float(dt)


def _check_bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    box = np.array(check_bounds(bounds))
    return box[:2], box[2:]


def _check_speed(speed: float) -> float:
    if not math.isfinite(speed) or speed < 0.0:
        raise ValueError(f"speed must be finite and >= 0, got {speed}")
    return float(speed)


class StaticTarget:
    """A target that never moves."""

    def step(
        self, target_pos: np.ndarray, pursuers: np.ndarray, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Return ``target_pos`` unchanged (a copy), m, shape (2,)."""
        position, _, _ = _check_step(target_pos, pursuers, dt)
        return position.copy()


class WaypointTarget:
    """Constant speed along a list of waypoints, in order, looping back to the first if ``loop``.

    Parameters
    ----------
    waypoints : array_like
        Points, m, shape (k, 2), k >= 1. The target first heads for ``waypoints[0]``.
    speed : float
        Ground speed, m/s, >= 0.
    loop : bool
        After the last waypoint go back to the first (else stop at the last).
    """

    def __init__(self, waypoints: np.ndarray, speed: float, loop: bool = True):
        points = np.asarray(waypoints, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
            raise ValueError(f"waypoints must have shape (k, 2), k >= 1, got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("waypoints must be finite")
        self.waypoints, self.speed, self.loop = points, _check_speed(speed), bool(loop)
        self.next_index = 0  # the waypoint currently headed for
        self.finished = False

    def _advance(self) -> None:
        if self.next_index + 1 < len(self.waypoints):
            self.next_index += 1
        elif self.loop:
            self.next_index = 0
        else:
            self.finished = True

    def step(
        self, target_pos: np.ndarray, pursuers: np.ndarray, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Move ``speed * dt`` along the polyline (across several waypoints if need be)."""
        position, _, dt = _check_step(target_pos, pursuers, dt)
        remaining = self.speed * dt
        idle_hops = 0  # guards a loop whose waypoints all coincide
        while remaining > 0.0 and not self.finished and idle_hops <= len(self.waypoints):
            goal = self.waypoints[self.next_index]
            gap = float(np.hypot(*(goal - position)))
            if gap > remaining + 1e-12:  # (tolerance: arrive exactly despite rounding)
                return position + (goal - position) * (remaining / gap)
            position, remaining = goal.copy(), max(remaining - gap, 0.0)
            idle_hops = idle_hops + 1 if gap == 0.0 else 0
            self._advance()
        return position


class EvadeTarget:
    """Potential-field evasion from the pursuers (paper Sec. IV), capped at ``speed``.

    The field is a sum of truncated inverse-square repulsions, each continuous at the range:
    pursuers within ``repulsion_range`` push with (p_T - p_i)/|p_T - p_i| (1/d^2 - 1/r^2), and
    each arena wall within range pushes along its inward normal with (1/d^2 - 1/r^2). With a
    pursuer in range the target moves at full ``speed`` along the field; with none, it wanders
    at ``wander_fraction * speed`` with a random-walk heading (drawn from ``rng``), turned away
    from nearby walls. It ignores obstacles and is clipped to the arena.

    Parameters
    ----------
    speed : float
        Top speed, m/s, >= 0.
    repulsion_range : float
        Range r of pursuer and wall repulsion, m, > 0.
    bounds : array_like
        Arena (xmin, ymin, xmax, ymax), m.
    wander_fraction : float
        Wander speed as a fraction of ``speed``, in [0, 1].
    turn_std : float
        Heading random-walk intensity, rad/sqrt(s), >= 0.
    """

    def __init__(
        self,
        speed: float,
        repulsion_range: float,
        bounds,
        wander_fraction: float = 0.25,
        turn_std: float = 1.0,
    ):
        if not math.isfinite(repulsion_range) or repulsion_range <= 0.0:
            raise ValueError(f"repulsion_range must be finite and > 0, got {repulsion_range}")
        if not 0.0 <= wander_fraction <= 1.0:
            raise ValueError(f"wander_fraction must be in [0, 1], got {wander_fraction}")
        if not math.isfinite(turn_std) or turn_std < 0.0:
            raise ValueError(f"turn_std must be finite and >= 0, got {turn_std}")
        self.speed, self.repulsion_range = _check_speed(speed), float(repulsion_range)
        self.low, self.high = _check_bounds(bounds)
        self.wander_fraction, self.turn_std = float(wander_fraction), float(turn_std)
        self.heading: float | None = None  # wander heading, rad
        self._inverse_range2 = self.repulsion_range**-2  # 1/r^2 (as a Python float power)
        self._box = (*self.low.tolist(), *self.high.tolist())  # the bounds as floats

    def _strength(self, distance: float) -> float:
        """1/d^2 - 1/r^2 inside the range, 0 outside (the distance floored at 1 mm)."""
        if not distance < self.repulsion_range:
            return 0.0
        d = max(distance, 1e-3)
        return 1.0 / (d * d) - self._inverse_range2

    def pursuer_field(self, position: np.ndarray, pursuers: np.ndarray) -> np.ndarray:
        """Repulsion from the pursuers at ``position`` (2,), shape (2,); coincident ones skipped.

        The sum over the pursuers is numpy's product (OpenBLAS ``gemv``, its summation order);
        the terms come from one compiled pass."""
        if len(pursuers) == 0:
            return np.zeros(2)
        strength, units = _pursuer_terms(
            position, np.ascontiguousarray(pursuers), self.repulsion_range, self._inverse_range2
        )
        return strength @ units

    def _walls(self, x: float, y: float) -> tuple[float, float]:
        """:meth:`wall_field` at (x, y) in Python floats."""
        x0, y0, x1, y1 = self._box
        strength = self._strength
        return strength(x - x0) - strength(x1 - x), strength(y - y0) - strength(y1 - y)

    def wall_field(self, position: np.ndarray) -> np.ndarray:
        """Repulsion from the four arena walls at ``position`` (2,), shape (2,)."""
        return np.array(self._walls(float(position[0]), float(position[1])))

    def step(
        self, target_pos: np.ndarray, pursuers: np.ndarray, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Flee along the field at ``speed`` (or wander), clipped to the arena."""
        position, pursuers, dt = _check_step(target_pos, pursuers, dt)
        cx, cy = self.pursuer_field(position, pursuers).tolist()
        x, y = position.tolist()
        wx, wy = self._walls(x, y)
        chased = cx != 0.0 or cy != 0.0  # (a NaN is a push, as for np.any)
        if chased:
            dx, dy, speed = cx + wx, cy + wy, self.speed
        else:
            if self.heading is None:
                self.heading = float(rng.uniform(-math.pi, math.pi))
            self.heading += float(rng.normal(0.0, self.turn_std * math.sqrt(dt)))
            dx, dy = math.cos(self.heading) + wx, math.sin(self.heading) + wy
            speed = self.wander_fraction * self.speed
        norm = float(np.hypot(dx, dy))  # (numpy's hypot, libm's: math.hypot may round apart)
        if norm == 0.0 or speed == 0.0 or dt == 0.0:
            return position.copy()
        dx, dy = dx / norm, dy / norm
        if not chased:
            self.heading = math.atan2(dy, dx)
        x0, y0, x1, y1 = self._box
        step = speed * dt
        return np.array([min(max(x + step * dx, x0), x1), min(max(y + step * dy, y0), y1)])


@njit(cache=True)
def _pursuer_terms(
    position, pursuers, repulsion_range, inverse_range2
):  # pragma: no cover - compiled; tested against the numpy formulation
    """Each pursuer's repulsion strength (1/d^2 - 1/r^2 within the range r, distance floored at
    1 mm) and unit vector from it to ``position`` (zero if they coincide), shapes (n,), (n, 2)."""
    n = pursuers.shape[0]
    strength, units = np.empty(n), np.empty((n, 2))
    for i in range(n):
        ox, oy = position[0] - pursuers[i, 0], position[1] - pursuers[i, 1]
        distance = math.hypot(ox, oy)
        scale = distance if distance > 0.0 else 1.0
        units[i, 0], units[i, 1] = ox / scale, oy / scale
        if distance < repulsion_range:
            d = max(distance, 1e-3)
            strength[i] = 1.0 / (d * d) - inverse_range2
        else:
            strength[i] = 0.0
    return strength, units


def make_target(config: TargetConfig, bounds) -> Target:
    """Build the behaviour a scenario's ``[target]`` section asks for.

    Parameters
    ----------
    config : oavc.scenario.TargetConfig
        ``behavior`` ("evade" | "static" | "waypoints"), ``speed`` (m/s), ``waypoints``,
        ``loop``, ``repulsion_range`` (m).
    bounds : array_like
        Arena (xmin, ymin, xmax, ymax), m.

    Returns
    -------
    Target
        A fresh (stateful) behaviour.
    """
    if config.behavior == "static":
        return StaticTarget()
    if config.behavior == "waypoints":
        return WaypointTarget(np.asarray(config.waypoints, dtype=float), config.speed, config.loop)
    if config.behavior == "evade":
        return EvadeTarget(config.speed, config.repulsion_range, bounds)
    raise ValueError(f"unknown target behavior {config.behavior!r}")
