"""The compiled per-step kernels (numba) give the numbers of their numpy reference formulations.

Each kernel replaces numpy code that ran every physics step (flight controller, on-board
estimator, plant state, step metrics). The numpy formulation is kept beside it; here both are fed
the same fixed inputs and must agree to rounding (the kernels sum in their own order, so the last
bits may differ; the tolerance is a few ulps of the values' size).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from oavc.controllers.flight import FlightController
from oavc.metrics import StepMetrics
from oavc.onboard import OnboardEstimator
from oavc.plant import Plant, quaternion_to_rotation
from oavc.scenario import LocalizationConfig
from oavc.world import build_world

ROUNDING = 1e-13


@pytest.fixture(scope="module")
def plant():
    starts = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, 3.0], [3.0, 3.0]])
    world = build_world((0, 0, 5, 5), 1.0, np.array([[2.0, 2.0, 0.3]]), starts, (4.5, 4.5))
    return Plant(world)


def random_states(rng, n, count, tilt=0.3, spin=2.0, spread=1.0):
    """Drones near the flight altitude, tilted and turning at random."""
    for _ in range(count):
        axis = rng.normal(size=(n, 3)) * tilt
        q = np.column_stack([np.ones(n), 0.5 * axis])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        yield SimpleNamespace(
            position=rng.normal(size=(n, 3)) * 0.2 * spread + [0.0, 0.0, 1.0],
            velocity=rng.normal(size=(n, 3)) * 0.5 * spread,
            rotation=quaternion_to_rotation(q),
            quaternion=q,
            angular_velocity=rng.normal(size=(n, 3)) * spin,
        )


@pytest.mark.parametrize(("spread", "saturating"), [(0.02, False), (1.0, True)])
def test_flight_kernel_matches_the_numpy_stages(plant, spread, saturating):
    """Commands and the own motor model, with and without the saturating mixer."""
    n, rng = 6, np.random.default_rng(1)
    compiled = FlightController(plant.params, n, 1.0)
    reference = FlightController(plant.params, n, 1.0)
    saturated = 0
    for state in random_states(rng, n, 200, 0.3 * spread, 3.0 * spread, spread):
        p_ref = state.position[:, :2] + rng.normal(size=(n, 2)) * 0.05 * spread
        v_ref = rng.normal(size=(n, 2)) * 0.3 * spread
        a_ref = rng.normal(size=(n, 2)) * 0.5 * spread
        expected = reference.attitude_loop(
            state, reference.position_loop(state, p_ref, v_ref, a_ref)
        )
        mixed = reference.wrench(state, reference._targets) @ reference.mixer.T
        saturated += bool(mixed.min() < 0.0 or mixed.max() > plant.params.thrust_max)
        got = compiled(state, p_ref, v_ref, a_ref)
        np.testing.assert_allclose(got, expected, rtol=0, atol=ROUNDING)
        np.testing.assert_allclose(
            compiled.motor_thrust, reference.motor_thrust, rtol=0, atol=ROUNDING
        )
    assert (saturated > 0) == saturating  # both branches of the kernel are exercised


def test_flight_kernel_rejects_non_finite_states(plant):
    controller = FlightController(plant.params, 2, 1.0)
    state = next(random_states(np.random.default_rng(2), 2, 1))
    state.velocity[1, 0] = np.nan
    before = controller.motor_thrust.copy()
    with pytest.raises(ValueError, match="non-finite"):
        controller(state, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
    np.testing.assert_array_equal(controller.motor_thrust, before)  # nothing advanced


@pytest.mark.parametrize("model", ["lighthouse", "uwb"])
def test_onboard_kernel_matches_the_numpy_step(model):
    """Same draws, same estimate, covariance and random stream position, fixes included."""
    n, rng = 5, np.random.default_rng(3)
    config = LocalizationConfig(model=model)
    compiled = OnboardEstimator(config, n, 0.002, np.random.default_rng(9))
    reference = OnboardEstimator(config, n, 0.002, np.random.default_rng(9))
    states = list(random_states(rng, n, 121))  # 120 steps: both fix rates end on a fix
    compiled.reset(states[0])
    reference.reset(states[0])
    for truth in states[1:]:
        gyro = rng.normal(size=(n, 3))
        accel = rng.normal(size=(n, 3)) + [0.0, 0.0, 9.81]
        got = compiled.step_imu(truth, gyro, accel)
        expected = reference.step_imu_numpy(truth, gyro, accel)
        for name in ("position", "velocity", "rotation", "quaternion", "angular_velocity"):
            np.testing.assert_allclose(
                getattr(got, name), getattr(expected, name), rtol=0, atol=ROUNDING, err_msg=name
            )
        np.testing.assert_allclose(compiled.covariance, reference.covariance, rtol=0, atol=1e-18)
    assert compiled.step_count == reference.step_count > compiled.filter.every  # fixes happened
    assert compiled.rng.bit_generator.state == reference.rng.bit_generator.state


def test_plant_state_rotation_matches_quaternion_to_rotation(plant):
    plant.reset()
    plant.command(np.array([[0.08, 0.06, 0.07, 0.05]] * plant.n_drones))
    plant.step(200)  # tumbling a little
    state = plant.state()
    np.testing.assert_allclose(
        state.rotation, quaternion_to_rotation(state.quaternion), rtol=0, atol=1e-15
    )
    qpos = plant.data.qpos[plant._qpos_rows].reshape(-1, 7)
    np.testing.assert_array_equal(state.position, qpos[:, :3])
    np.testing.assert_array_equal(state.quaternion, qpos[:, 3:])
    plant.reset()


@pytest.mark.parametrize("seed", range(3))
def test_metrics_kernel_matches_the_numpy_figures(seed):
    """Along a random walk (refreshes included), padded, empty and overflowing cells."""
    rng = np.random.default_rng(seed)
    n, m, k = 8, 15, 6
    obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.2, 1.0, m)])
    compiled, reference = StepMetrics(obstacles, 0.05, n), StepMetrics(obstacles, 0.05, n)
    xy = rng.uniform(0, 10, (n, 2))
    normals = rng.normal(size=(n, k, 2))
    A = normals / np.linalg.norm(normals, axis=2, keepdims=True)
    b = rng.normal(size=(n, k))
    A[:, -1], b[:, -1] = 0.0, 1.0  # padding
    A[0], b[0] = 0.0, 1.0  # an empty cell
    A[1, -1], b[1, -1] = 0.0, -1.0  # an overflowing one
    for _ in range(300):
        xy = xy + rng.normal(size=(n, 2)) * 0.03
        target = rng.uniform(0, 10, 2)
        got = compiled(xy, target, A, b)
        expected = reference.figures_numpy(xy, target, A, b)
        for name in ("obstacle_clearance", "agent_clearance", "tracking_error"):
            assert getattr(got, name) == pytest.approx(getattr(expected, name), rel=0, abs=ROUNDING)
        np.testing.assert_allclose(got.excursions, expected.excursions, rtol=0, atol=ROUNDING)
        np.testing.assert_array_equal(got.empty, expected.empty)
    assert got.empty[0] and got.empty[1] and not got.empty[2:].any()


def test_plan_reference_kernel_gives_the_numpy_formula():
    """Exact double-integrator samples along staggered plans, past the horizon too."""
    from oavc.controllers.base import Plan

    rng = np.random.default_rng(4)
    n, horizon, dt = 5, 20, 0.1
    accel = rng.normal(size=(n, horizon, 2))
    velocity = np.concatenate([np.zeros((n, 1, 2)), np.cumsum(accel * dt, axis=1)], axis=1)
    position = rng.normal(size=(n, horizon + 1, 2))
    start = 1.0 + rng.uniform(0.0, 0.05, n)
    plan = Plan(t0=1.0, accel=accel, position=position, velocity=velocity, dt=dt, start_time=start)
    for t in np.linspace(1.0, 4.0, 301):
        elapsed = np.maximum(t - start, 0.0)
        step = np.minimum((elapsed / dt + 1e-9).astype(np.intp), horizon)
        tau = (elapsed - step * dt)[:, None]
        rows = np.arange(n)
        a = np.concatenate([accel, np.zeros((n, 1, 2))], axis=1)[rows, step]
        v_table = velocity.copy()
        v_table[:, -1] = 0.0
        v = v_table[rows, step]
        got = plan.reference(t)
        np.testing.assert_array_equal(got[0], position[rows, step] + (v + 0.5 * a * tau) * tau)
        np.testing.assert_array_equal(got[1], v + a * tau)
        np.testing.assert_array_equal(got[2], a)


@pytest.mark.parametrize("seed", range(3))
def test_overlap_kernel_matches_the_numpy_test(seed):
    """Cells from per-agent views (some overlapping), empty and degenerate ones among them."""
    from oavc.geometry import compute_view_cells
    from oavc.overlap import overlapping_pairs, overlapping_pairs_numpy

    rng = np.random.default_rng(seed)
    n = 12
    views = rng.uniform(0, 10, (n, 2))[None] + rng.normal(size=(n, n, 2)) * 0.4
    cells = list(compute_view_cells(views, [], (0, 0, 10, 10), agent_radius=0.05).vertices)
    cells[1] = np.zeros((0, 2))
    cells[2] = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])  # no interior
    got, expected = overlapping_pairs(cells), overlapping_pairs_numpy(cells)
    np.testing.assert_array_equal(got, expected)
    assert len(got) > 0


def _into_free_space_numpy(points, obstacles, bounds, inset):
    """The loop's former numpy formulation (the reference)."""
    xmin, ymin, xmax, ymax = bounds
    low, high = (xmin + inset, ymin + inset), (xmax - inset, ymax - inset)
    flat = np.clip(points, low, high).reshape(-1, 2)
    reach = obstacles[:, 2] + inset
    for _ in range(8):
        offset = flat[:, None, :] - obstacles[None, :, :2]
        gap = np.hypot(offset[..., 0], offset[..., 1])
        depth = reach - gap
        j = np.argmax(depth, axis=1)
        inside = np.flatnonzero(depth[np.arange(len(flat)), j] > 0.0)
        if not inside.size:
            break
        k = j[inside]
        direction = offset[inside, k] / np.maximum(gap[inside, k], 1e-12)[:, None]
        flat[inside] = obstacles[k, :2] + direction * reach[k, None]
    return np.clip(flat.reshape(points.shape), low, high)


def test_into_free_space_kernel_gives_the_numpy_numbers():
    """Points inside overlapping inflated pillars, outside the arena, at a centre."""
    from oavc.geometry import into_free_space

    rng = np.random.default_rng(5)
    obstacles = np.array([[2.0, 2.0, 0.5], [2.6, 2.0, 0.5], [6.0, 6.0, 0.8], [8.0, 3.0, 0.3]])
    points = rng.uniform(-1.0, 11.0, (40, 6, 2))
    points[0, 0] = obstacles[0, :2]  # exactly at a centre
    points[0, 1] = [2.3, 2.0]  # in both overlapping pillars
    bounds = (0.0, 0.0, 10.0, 10.0)
    got = into_free_space(points, obstacles, bounds, 0.2)
    np.testing.assert_array_equal(got, _into_free_space_numpy(points, obstacles, bounds, 0.2))
    assert got.shape == points.shape and not np.shares_memory(got, points)
    np.testing.assert_array_equal(
        into_free_space(points, obstacles, bounds, 0.2, around_obstacles=False),
        np.clip(points, 0.2, 9.8),
    )
    # a large scene (the kernel buckets the obstacles on a grid): still the same numbers
    crowd = np.column_stack([rng.uniform(-1, 31, (300, 2)), rng.uniform(0.3, 0.8, 300)])
    many = rng.uniform(-2.0, 32.0, (3000, 2))
    wide = (0.0, 0.0, 30.0, 30.0)
    moved = into_free_space(many, crowd, wide, 0.25)
    np.testing.assert_array_equal(moved, _into_free_space_numpy(many, crowd, wide, 0.25))
    assert np.any(moved != np.clip(many, 0.25, 29.75))  # points were moved out of pillars


@pytest.mark.parametrize("seed", range(4))
def test_link_delivery_kernel_matches_the_sorted_numpy_delivery(seed):
    """A delivered batch with several copies per pair, equal stamps and copies older than the
    view: the compiled pass leaves the views, velocities and stamps of the lexsort path."""
    from oavc.link import Link, LinkModel, Messages

    rng = np.random.default_rng(seed)
    n, k = 6, 400
    model = LinkModel(model="custom", latency=0.01, jitter=0.0, loss=0.0, rate=50.0, max_lost=3)
    compiled, reference = (Link(model, rng.normal(size=(n, 2)), rng) for _ in range(2))
    reference.views[...] = compiled.views
    for link in (compiled, reference):
        link.stamps[...] = 0.5  # some copies below are older than the views
    receiver = rng.integers(0, n, k)
    sender = (receiver + rng.integers(1, n, k)) % n
    batch = Messages(
        receiver=receiver,
        sender=sender,
        position=rng.normal(size=(k, 2)),
        velocity=rng.normal(size=(k, 2)),
        sent=rng.integers(0, 8, k) * 0.1,  # many ties
    )
    assert compiled._apply_compiled(batch)
    reference._apply(batch)
    for name in ("views", "velocities", "stamps"):
        assert np.array_equal(getattr(compiled, name), getattr(reference, name)), name
    odd = Messages(receiver, sender, batch.position, batch.velocity, np.full(k, np.nan))
    assert not compiled._apply_compiled(odd)  # a NaN stamp: the numpy path decides
    assert np.array_equal(compiled.stamps, reference.stamps)


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_link_broadcast_kernel_matches_the_numpy_broadcast(loss):
    """Same draws, same kept copies in the same order, same stamps and arrival times (bits),
    hence the same views after delivery."""
    from oavc.link import Link, LinkModel

    n = 7
    model = LinkModel(model="custom", latency=0.013, jitter=0.0171, loss=loss, rate=50.0)
    rng = np.random.default_rng(5)
    start = rng.normal(size=(n, 2))
    compiled, reference = (
        Link(model, start, np.random.default_rng(9)),
        Link(model, start, np.random.default_rng(9)),
    )
    for k in range(12):
        t = k * 0.02 + 1e-3 / 3.0
        positions, velocities = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
        compiled.broadcast(t, positions, velocities)
        reference.broadcast_numpy(t, positions, velocities)
        if k % 3 == 2:
            compiled.deliver(t)
            reference.deliver(t)
    assert (compiled.sent, compiled.lost) == (reference.sent, reference.lost)
    assert np.array_equal(compiled._arrival, reference._arrival)
    pending = zip(compiled.pending(), reference.pending(), strict=True)
    for (a, arrival_a), (b, arrival_b) in pending:
        assert np.array_equal(arrival_a, arrival_b)
        for name in ("sender", "receiver", "position", "velocity", "sent"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
    for name in ("views", "velocities", "stamps"):
        assert np.array_equal(getattr(compiled, name), getattr(reference, name)), name


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_link_delivery_kernel_matches_the_batched_delivery(loss):
    """Delivery in one compiled pass per broadcast (no fault stage) against the Messages
    batches of the fault-stage path (an identity stage, :meth:`Link._apply`): same views,
    velocities, stamps and counts after every tick, same copies left in flight."""
    from oavc.link import Link, LinkModel

    n = 9
    model = LinkModel(model="custom", latency=0.01, jitter=0.013, loss=loss, rate=50.0)
    rng = np.random.default_rng(3)
    start = rng.normal(size=(n, 2))

    def batched(t, messages):  # the fault stage seeing everything, changing nothing
        return messages

    compiled = Link(model, start, np.random.default_rng(4))
    reference = Link(model, start, np.random.default_rng(4), on_delivery=batched)
    reference._apply_compiled = lambda batch: False  # the numpy formulation applies it
    for k in range(40):
        t = k * 0.002
        if k % 10 == 0:
            positions, velocities = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
            for link in (compiled, reference):
                link.broadcast(t, positions, velocities)
        if k % 7 == 3:  # ticks that catch broadcasts part-way through their arrivals
            compiled.deliver(t)
            reference.deliver(t)
            for name in ("views", "velocities", "stamps", "delivered"):
                a, b = getattr(compiled, name), getattr(reference, name)
                assert np.array_equal(a, b), name
            assert np.array_equal(compiled._arrival, reference._arrival)
    assert compiled.delivered > 0 and len(compiled._arrival) > 0


@pytest.mark.parametrize("kind", ["voronoi", "oavc", "bvc"])
@pytest.mark.parametrize("sensing", [None, 1.5])
def test_candidate_table_kernel_matches_the_numpy_table(kind, sensing):
    """The per-agent candidate rows (views, k-d tree): same h and distances, bit for bit,
    with each agent's own site, sites out of sensing range and repeated ids in the rows."""
    from oavc import geometry as g

    rng = np.random.default_rng(11)
    n, m = 9, 6
    p = rng.uniform(0, 6, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, 6, (m, 2)), rng.uniform(0.1, 0.4, m)])
    p, obstacle_set, box, r_s, s = g._validate(p, obstacles, (0, 0, 6, 6), kind, 0.1, sensing)
    world = g._make_world(p, obstacle_set, box, kind, r_s, s, 0.15)
    agents = np.array([0, 2, 3, 7])
    site_ids = rng.integers(0, m + n, (agents.size, 12))
    site_ids[:, 0] = m + agents  # each row holds its own site
    compiled = g._candidate_table(world, agents, site_ids)
    reference = g._candidate_table(world, agents, site_ids, compiled=False)
    assert np.array_equal(compiled.h, reference.h) and np.array_equal(compiled.dist, reference.dist)
    assert np.isinf(compiled.h[:, 0]).all()


def test_view_conflicts_kernel_matches_the_numpy_count():
    """Agents whose own view puts a neighbour nearer than the limit (loop._conflicts)."""
    from oavc.link import view_conflicts

    rng = np.random.default_rng(3)
    n = 30
    views = rng.uniform(0, 5, (n, n, 2))
    agents = np.array([0, 3, 4, 9, 17, 29])
    for limit in (0.05, 0.2, 0.5, 1.0):
        own = views[agents, agents][:, None, :]
        gaps = np.hypot(*(views[agents] - own).transpose(2, 0, 1))
        gaps[np.arange(agents.size), agents] = np.inf
        expected = int(np.count_nonzero(gaps.min(axis=1) < limit))
        assert view_conflicts(views, agents, limit) == expected
    views[3, 5] = np.nan  # a NaN distance is no conflict, as with np.min
    assert view_conflicts(views, np.array([3]), 10.0) == 0
