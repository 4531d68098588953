"""Target behaviours: evasion, static, waypoints."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.paths import scenarios_dir
from oavc.scenario import TargetConfig, load_scenario
from oavc.target import EvadeTarget, StaticTarget, WaypointTarget, make_target

BOUNDS = (0.0, 0.0, 10.0, 10.0)
LOW, HIGH = np.array(BOUNDS[:2]), np.array(BOUNDS[2:])


def test_evade_moves_away_from_single_pursuer_at_full_speed():
    target = EvadeTarget(speed=0.4, repulsion_range=3.0, bounds=BOUNDS)
    position, pursuer = np.array([5.0, 5.0]), np.array([[4.0, 4.5]])
    new = target.step(position, pursuer, 0.1, np.random.default_rng(0))
    step = new - position
    away = (position - pursuer[0]) / np.linalg.norm(position - pursuer[0])
    np.testing.assert_allclose(np.linalg.norm(step), 0.04, rtol=1e-12)
    np.testing.assert_allclose(step / np.linalg.norm(step), away, atol=1e-12)


def test_evade_balances_two_pursuers():
    target = EvadeTarget(speed=0.5, repulsion_range=3.0, bounds=BOUNDS)
    pursuers = np.array([[4.0, 5.0], [6.0, 5.0], [5.0, 4.0]])
    new = target.step(np.array([5.0, 5.0]), pursuers, 0.2, np.random.default_rng(0))
    np.testing.assert_allclose(new, [5.0, 5.1], atol=1e-12)  # squeezed out of the open side


def test_evade_ignores_pursuers_out_of_range_and_wanders_slowly():
    target = EvadeTarget(speed=0.4, repulsion_range=2.0, bounds=BOUNDS, wander_fraction=0.25)
    rng = np.random.default_rng(1)
    position = np.array([5.0, 5.0])
    far = np.array([[1.0, 1.0], [9.0, 9.0]])
    steps = []
    for _ in range(50):
        new = target.step(position, far, 0.1, rng)
        steps.append(np.linalg.norm(new - position))
        position = new
    np.testing.assert_allclose(steps, 0.01, rtol=1e-9)


def test_evade_wander_is_seeded():
    paths = []
    for _ in range(2):
        target, rng, position = EvadeTarget(0.4, 3.0, BOUNDS), np.random.default_rng(7), np.ones(2)
        for _ in range(100):
            position = target.step(position, np.zeros((0, 2)), 0.1, rng)
        paths.append(position)
    np.testing.assert_array_equal(paths[0], paths[1])


def herd_run(corner, speed=0.5, steps=3000, dt=0.05, seed=0):
    """Pursuers follow the target, always on the side away from ``corner``; track the target."""
    target = EvadeTarget(speed=speed, repulsion_range=3.0, bounds=BOUNDS)
    rng = np.random.default_rng(seed)
    position, corner = np.array([5.0, 5.0]), np.asarray(corner, dtype=float)
    trajectory, speeds = [], []
    for k in range(steps):
        toward = (corner - position) / max(np.linalg.norm(corner - position), 1e-9)
        side = np.array([-toward[1], toward[0]])
        spread = 0.3 * np.sin(0.01 * k)
        pursuers = position - 0.8 * toward + np.outer([-1.0, 0.0, 1.0], side) * 0.4 + spread
        new = target.step(position, pursuers, dt, rng)
        speeds.append(np.linalg.norm(new - position) / dt)
        position = new
        trajectory.append(position)
    return np.array(trajectory), np.array(speeds)


@pytest.mark.parametrize("corner", [(0.0, 0.0), (10.0, 10.0), (0.0, 10.0), (10.0, 3.0)])
def test_evade_herded_into_corner_stays_in_arena_and_under_speed(corner):
    trajectory, speeds = herd_run(corner)
    assert np.all(trajectory >= LOW) and np.all(trajectory <= HIGH)
    assert np.all(speeds <= 0.5 * (1 + 1e-12))
    assert np.linalg.norm(trajectory[-1] - np.asarray(corner)) < 3.0  # it was herded there


@settings(max_examples=60, deadline=None)
@given(
    position=st.tuples(st.floats(0, 10), st.floats(0, 10)),
    pursuers=st.lists(st.tuples(st.floats(-2, 12), st.floats(-2, 12)), max_size=12),
    speed=st.floats(0.0, 3.0),
    dt=st.floats(0.0, 1.0),
)
def test_evade_never_exceeds_speed_nor_leaves_arena(position, pursuers, speed, dt):
    target = EvadeTarget(speed=speed, repulsion_range=3.0, bounds=BOUNDS)
    current = np.array(position)
    new = target.step(current, np.array(pursuers).reshape(-1, 2), dt, np.random.default_rng(0))
    assert np.all(np.isfinite(new))
    assert np.linalg.norm(new - current) <= speed * dt * (1 + 1e-9) + 1e-12
    assert np.all(new >= LOW) and np.all(new <= HIGH)


def test_evade_is_vectorized_over_many_pursuers():
    target = EvadeTarget(speed=1.0, repulsion_range=3.0, bounds=BOUNDS)
    rng = np.random.default_rng(3)
    pursuers = rng.uniform(0, 10, size=(500, 2))
    expected = np.zeros(2)
    position = np.array([5.0, 5.0])
    for p in pursuers:  # reference: explicit sum of the truncated inverse-square terms
        offset = position - p
        d = np.linalg.norm(offset)
        if d < 3.0:
            expected += offset / d * (1 / d**2 - 1 / 9.0)
    np.testing.assert_allclose(target.pursuer_field(position, pursuers), expected, rtol=1e-10)


def test_static_never_moves():
    target = StaticTarget()
    position = np.array([3.0, 4.0])
    for _ in range(10):
        new = target.step(position, np.array([[3.1, 4.0]]), 0.5, np.random.default_rng(0))
        np.testing.assert_array_equal(new, position)


def point_at(path: np.ndarray, arclength: float) -> np.ndarray:
    """Point at ``arclength`` along the polyline ``path`` (k, 2), m."""
    legs = np.linalg.norm(np.diff(path, axis=0), axis=1)
    ends = np.cumsum(legs)
    i = min(int(np.searchsorted(ends, arclength)), len(legs) - 1)
    start = ends[i] - legs[i]
    return path[i] + (path[i + 1] - path[i]) * (arclength - start) / legs[i]


def test_waypoints_reached_in_order_at_the_right_time():
    waypoints = np.array([[2.0, 0.0], [2.0, 3.0], [0.0, 3.0]])
    target = WaypointTarget(waypoints, speed=0.5, loop=True)
    position, dt, speed = np.array([0.0, 0.0]), 0.1, 0.5
    # from the start through the waypoints, then looping: start -> w0 -> w1 -> w2 -> w0 -> ...
    path = np.vstack([position, waypoints, waypoints, waypoints])
    arrivals = {40: waypoints[0], 100: waypoints[1], 140: waypoints[2]}  # 2, 3, 2 m at 0.5 m/s
    headed_for = []
    for k in range(1, 300):
        position = target.step(position, np.zeros((0, 2)), dt, np.random.default_rng(0))
        headed_for.append(target.next_index)
        np.testing.assert_allclose(position, point_at(path, speed * dt * k), atol=1e-9)
        if k in arrivals:
            np.testing.assert_allclose(position, arrivals[k], atol=1e-9)
    # 15 m of travel: the index cycles 0, 1, 2, 0, 1, 2 in order (looping), never skipping
    changes = [headed_for[0]] + [
        b for a, b in zip(headed_for[:-1], headed_for[1:], strict=True) if a != b
    ]
    assert changes == [0, 1, 2, 0, 1, 2]


def test_waypoints_corner_cut_keeps_path_length():
    target = WaypointTarget(np.array([[1.0, 0.0], [1.0, 1.0]]), speed=1.0, loop=False)
    new = target.step(np.array([0.0, 0.0]), np.zeros((0, 2)), 1.5, np.random.default_rng(0))
    np.testing.assert_allclose(new, [1.0, 0.5], atol=1e-12)
    final = target.step(new, np.zeros((0, 2)), 10.0, np.random.default_rng(0))
    np.testing.assert_allclose(final, [1.0, 1.0])
    assert target.finished
    np.testing.assert_array_equal(target.step(final, np.zeros((0, 2)), 1.0, None), final)


def test_waypoints_all_coincident_does_not_hang():
    target = WaypointTarget(np.array([[1.0, 1.0], [1.0, 1.0]]), speed=1.0)
    new = target.step(np.array([1.0, 1.0]), np.zeros((0, 2)), 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(new, [1.0, 1.0])


def test_make_target_from_config_and_scenario():
    assert isinstance(make_target(TargetConfig(behavior="static"), BOUNDS), StaticTarget)
    waypoint = make_target(
        TargetConfig(behavior="waypoints", speed=1.0, waypoints=((1.0, 1.0),)), BOUNDS
    )
    assert isinstance(waypoint, WaypointTarget)
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml")
    evade = make_target(scenario.target, scenario.arena.bounds)
    assert isinstance(evade, EvadeTarget)
    assert evade.speed == scenario.target.speed == 0.4


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: EvadeTarget(-1.0, 3.0, BOUNDS), "speed"),
        (lambda: EvadeTarget(1.0, 0.0, BOUNDS), "repulsion_range"),
        (lambda: EvadeTarget(1.0, 3.0, (0, 0, -1, 1)), "bounds"),
        (lambda: WaypointTarget(np.zeros((0, 2)), 1.0), "waypoints"),
        (lambda: StaticTarget().step(np.array([np.nan, 0]), np.zeros((0, 2)), 0.1, None), "target"),
        (lambda: StaticTarget().step(np.zeros(2), np.zeros((3, 3)), 0.1, None), "pursuers"),
        (lambda: StaticTarget().step(np.zeros(2), np.zeros((0, 2)), -0.1, None), "dt"),
    ],
)
def test_bad_input_rejected(call, match):
    with pytest.raises(ValueError, match=match):
        call()


class _NumpyEvade:
    """:meth:`EvadeTarget.step` in numpy (the reference of its scalar and compiled form)."""

    def __init__(self, target: EvadeTarget):
        self.t, self.heading = target, None

    def strength(self, distance):
        r = self.t.repulsion_range
        d = np.maximum(distance, 1e-3)
        return np.where(distance < r, 1.0 / d**2 - r**-2, 0.0)

    def step(self, position, pursuers, dt, rng):
        t = self.t
        offsets = position - pursuers
        distance = np.hypot(offsets[:, 0], offsets[:, 1])
        if len(offsets):
            units = offsets / np.where(distance > 0.0, distance, 1.0)[:, None]
            chased = self.strength(distance) @ units
        else:
            chased = np.zeros(2)
        walls = self.strength(position - t.low) - self.strength(t.high - position)
        if np.any(chased):
            direction, speed = chased + walls, t.speed
        else:
            if self.heading is None:
                self.heading = float(rng.uniform(-math.pi, math.pi))
            self.heading += float(rng.normal(0.0, t.turn_std * math.sqrt(dt)))
            direction = np.array([math.cos(self.heading), math.sin(self.heading)]) + walls
            speed = t.wander_fraction * t.speed
        norm = float(np.hypot(*direction))
        if norm == 0.0 or speed == 0.0 or dt == 0.0:
            return position.copy()
        direction = direction / norm
        if not np.any(chased):
            self.heading = math.atan2(direction[1], direction[0])
        return np.clip(position + speed * dt * direction, t.low, t.high)


@pytest.mark.parametrize("n", [0, 1, 3, 10, 40])
def test_evade_step_is_bit_identical_to_its_numpy_formulation(n):
    """Chased, wandering, at the walls, on a pursuer, beyond the arena: the same bits, the same
    draws."""
    rng = np.random.default_rng(n)
    for _ in range(300):
        target = EvadeTarget(
            speed=float(rng.uniform(0.1, 2.0)),
            repulsion_range=float(rng.uniform(0.5, 6.0)),
            bounds=BOUNDS,
        )
        reference = _NumpyEvade(target)
        seed = int(rng.integers(1 << 30))
        mine, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
        position = rng.uniform(-0.5, 10.5, 2)
        for _ in range(20):
            pursuers = rng.uniform(-1.0, 11.0, (n, 2))
            if n and rng.random() < 0.2:
                pursuers[0] = position  # coincident: skipped
            if n and rng.random() < 0.2:
                pursuers += 30.0  # all out of range: wander
            dt = float(rng.choice([0.0, 0.05, 0.1]))
            got = target.step(position, pursuers, dt, mine)
            want = reference.step(position, pursuers, dt, theirs)
            np.testing.assert_array_equal(got, want)
            assert target.heading == reference.heading
            position = got
