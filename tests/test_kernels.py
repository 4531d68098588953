"""The compiled per-step kernels (numba) give the numbers of their numpy reference formulations.

Each kernel replaces numpy code that ran every physics step (flight controller, on-board
estimator, plant state, step metrics). The numpy formulation is kept beside it; here both are fed
the same fixed inputs and must agree to rounding (the kernels sum in their own order, so the last
bits may differ; the tolerance is a few ulps of the values' size).
"""

from __future__ import annotations

import itertools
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


def _intersect_halfplanes_numpy(frames, offsets, edge_tolerance):
    """The numpy formulation of ``geometry._intersect_halfplanes`` (the kernel's reference):
    pair products as (C, b, C) tables from ``np.matmul``, then masked reductions."""
    b, c = offsets.shape
    normals = frames[..., :2]
    feet = np.empty((b, 3, c))
    np.multiply(normals.transpose(0, 2, 1), offsets[:, None, :], out=feet[:, :2])
    feet[:, 2] = -1.0
    overshoot, slope = np.empty((c, b, c)), np.empty((c, b, c))
    np.matmul(frames[..., :3], feet, out=overshoot.transpose(1, 0, 2))
    np.matmul(normals, frames[..., 3:].transpose(0, 2, 1), out=slope.transpose(1, 0, 2))
    parallel, tie = 1e-13, 1e-3 * edge_tolerance
    with np.errstate(divide="ignore", invalid="ignore"):
        backwards = overshoot / slope
    upper_end = np.where(slope > parallel, backwards, -np.inf).max(axis=0)
    lower_end = np.where(slope < -parallel, backwards, np.inf).min(axis=0)
    earlier = np.tri(c, k=-1, dtype=bool).T  # [l, k] True where l < k
    negated = np.where(earlier, -tie, tie)[:, None, :]
    shadow = (np.abs(slope) <= parallel) & (overshoot > negated)
    interval = lower_end - upper_end
    active = (interval > edge_tolerance) & (interval < np.inf) & ~shadow.any(axis=0)
    rho_squared = np.where(active, offsets * offsets + lower_end * lower_end, 0.0).max(axis=1)
    return active, -lower_end, np.sqrt(rho_squared)


def _emit_numpy(agents, p, frames, ids, active, lower, certified, views=(0, 0)):
    """The numpy formulation of ``geometry._emit``'s rows (the kernel's reference)."""
    rows = active & certified[:, None]
    b, c = rows.shape
    flat = np.flatnonzero(rows)
    ends = np.searchsorted(flat, np.arange(c, (b + 1) * c, c))
    edge_frames = frames.reshape(-1, 5).take(flat, axis=0)
    origins = p.take(flat // c, axis=0)
    corners = edge_frames[:, :2] * edge_frames[:, 2:3]
    corners += lower.take(flat)[:, None] * edge_frames[:, 3:]
    corners += origins
    normals = edge_frames[:, :2].copy()
    origins *= normals
    rhs = edge_frames[:, 2] + (origins[:, 0] + origins[:, 1])
    keep = certified.tolist()
    starts = [0, *ends[:-1].tolist()]
    listed = [
        [value for value, kept in zip(values, keep, strict=True) if kept]
        for values in (agents.tolist(), starts, ends.tolist())
    ]
    sources = ids.take(flat)
    m, n = views
    if n:
        sources = np.where(sources >= m, m + (sources - m) % n, sources)
    return (*listed, corners, normals, rhs, sources)


def _sorted_frames(kind, sensing, seed, n=12, m=8, k=8, duplicate=False):
    """The angle-sorted frames of a random scene as ``geometry._certified_cells`` builds them."""
    from oavc import geometry as g

    rng = np.random.default_rng(seed)
    p = rng.uniform(0.5, 5.5, (n, 2))
    p[1] = [0.1 + 0.1 * (kind == "voronoi"), 3.0]  # near (or on) the shrunk arena side
    p[2], p[3] = [3.0, 1.0], [3.0, 2.0]  # axis-aligned bisectors, parallel to arena sides
    obstacles = np.column_stack([rng.uniform(0, 6, (m, 2)), rng.uniform(0.05, 0.3, m)])
    if duplicate:  # two identical sites: identical (parallel, equal) rows
        obstacles[1] = obstacles[0]
    p, obstacle_set, box, r_s, s = g._validate(p, obstacles, (0, 0, 6, 6), kind, 0.1, sensing)
    world = g._make_world(p, obstacle_set, box, kind, r_s, s, 0.1)
    agents = np.arange(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        table = g._candidate_table(world, agents)
        k = min(k, table.h.shape[1])
        frames, offsets, ids, _ = g._select_sorted(world, agents, p, table, k)
    return p, frames, offsets, ids


@pytest.mark.parametrize("kind", ["voronoi", "voronoi_obstacles", "oavc", "bvc"])
@pytest.mark.parametrize("sensing", [None, 1.5])
@pytest.mark.parametrize("duplicate", [False, True])
def test_intersection_kernel_matches_the_numpy_intersection(kind, sensing, duplicate):
    """Active rows, edge starts and rho bit for bit (the pair products are formed as numpy's
    matmul forms them), with parallel and identical rows and unusable (zero) rows."""
    from oavc.geometry import _intersect_halfplanes

    for seed in range(6):
        _, frames, offsets, _ = _sorted_frames(kind, sensing, seed, duplicate=duplicate)
        for tolerance in (6e-9, 1e-3):
            compiled = _intersect_halfplanes(frames, offsets, tolerance)
            reference = _intersect_halfplanes_numpy(frames, offsets, tolerance)
            for x, y in zip(compiled, reference, strict=True):
                assert x.dtype == y.dtype and np.array_equal(x, y)
                assert np.array_equal(np.signbit(x), np.signbit(y))  # zeros' signs too


def test_intersection_kernel_keeps_nan_as_numpy_does():
    """A NaN pair product makes the bounds NaN (the row inactive), as numpy's max/min."""
    from oavc.geometry import _intersect_halfplanes

    _, frames, offsets, _ = _sorted_frames("oavc", None, 1)
    frames = frames.copy()
    frames[2, 5, 2] = np.nan
    compiled = _intersect_halfplanes(frames, frames[..., 2], 6e-9)
    reference = _intersect_halfplanes_numpy(frames, frames[..., 2], 6e-9)
    for x, y in zip(compiled, reference, strict=True):
        assert np.array_equal(x, y, equal_nan=True)
    assert not compiled[0][2].any()


@pytest.mark.parametrize("kind", ["voronoi", "oavc"])
def test_emit_kernel_matches_the_numpy_rows(kind):
    """Vertices, normals, right-hand sides, sources (views' sources mapped to their agents) and
    row ranges of the certified agents."""
    from oavc.geometry import _emit, _intersect_halfplanes

    rng = np.random.default_rng(5)
    for seed in range(4):
        p, frames, offsets, ids = _sorted_frames(kind, 1.5, seed)
        active, lower, _ = _intersect_halfplanes(frames, offsets, 6e-9)
        agents = np.arange(len(p))
        masks = (np.ones(len(p), dtype=bool), rng.random(len(p)) < 0.5)
        for certified, views in itertools.product(masks, [(0, 0), (8, 5)]):
            args = (p, frames, offsets, ids, active, lower, certified, views)
            compiled = _emit(agents, *args)
            reference = _emit_numpy(agents, *args[:2], *args[3:])
            assert list(compiled[:3]) == list(reference[:3])
            for x, y in zip(compiled[3:], reference[3:], strict=True):
                assert x.dtype == y.dtype and np.array_equal(x, y)


def _select_sorted_numpy(world, agents, p, table, k):
    """The numpy formulation of ``geometry._select_sorted`` (the frame kernel's reference)."""
    from oavc import geometry as g

    b, width = table.h.shape
    if k >= width:
        h, dist, ids, bound = table.h, table.dist, table.ids, np.full(b, np.inf)
        if ids is None:
            ids = np.broadcast_to(np.arange(width), (b, width))
    else:
        part = np.argpartition(table.h, k, axis=1)
        chosen = part[:, : k + 1] + g._row_starts(b, width)
        h = table.h.take(chosen)
        h, bound, chosen = h[:, :k], h[:, k], chosen[:, :k]
        dist = table.dist.take(chosen)
        ids = part[:, :k] if table.ids is None else table.ids.take(chosen)
    c = 4 + h.shape[1]
    normals = (world.sites.take(ids, axis=0) - p[:, None, :]) / dist[..., None]
    frames = np.empty((b, c, 5))
    frames[:, :4] = g._ARENA_FRAMES
    np.matmul(normals, g._NORMAL_AND_DIRECTION, out=frames[:, 4:])
    offsets = frames[..., 2]
    offsets[:, :4] = world.arena_h if b == len(world.p) else world.arena_h[agents]
    offsets[:, 4:] = np.where(h < np.inf, h, 1.0)
    sources = np.empty((b, c), dtype=np.intp)
    sources[:, :4] = -1
    sources[:, 4:] = ids
    order = np.argsort(np.arctan2(frames[..., 1], frames[..., 0]), axis=1)
    order += g._row_starts(b, c)
    frames = frames.reshape(-1, 5).take(order, axis=0)
    return frames, frames[..., 2], sources.take(order), bound


@pytest.mark.parametrize("kind", ["voronoi", "voronoi_obstacles", "oavc"])
@pytest.mark.parametrize("sensing", [None, 1.5])
@pytest.mark.parametrize("view", [False, True])
def test_frame_kernel_matches_the_numpy_selection(kind, sensing, view):
    """Selected, angle-sorted frames, offsets, sources and bounds bit for bit (zero normals of
    unusable rows keep their signs), from every site and from per-agent site rows."""
    from oavc import geometry as g

    rng = np.random.default_rng(7)
    n, m = 12, 8
    for _ in range(4):
        p = rng.uniform(0.3, 5.7, (n, 2))
        obstacles = np.column_stack([rng.uniform(0, 6, (m, 2)), rng.uniform(0.05, 0.3, m)])
        p, obstacle_set, box, r_s, s = g._validate(p, obstacles, (0, 0, 6, 6), kind, 0.1, sensing)
        world = g._make_world(p, obstacle_set, box, kind, r_s, s, 0.1)
        agents = np.arange(n)
        with np.errstate(divide="ignore", invalid="ignore"):
            if view:
                site_ids = rng.integers(0, m + n, (n, 14))
                site_ids[:, 0] = m + agents
                table = g._candidate_table(world, agents, site_ids)
            else:
                table = g._candidate_table(world, agents)
            for k in (1, 5, 16, table.h.shape[1]):
                compiled = g._select_sorted(world, agents, p, table, k)
                reference = _select_sorted_numpy(world, agents, p, table, k)
                _assert_same_selection(compiled, reference, p)


def _assert_same_selection(compiled, reference, p):
    """Two ``_select_sorted`` results agree: bounds, and per agent the usable rows (arena
    sides and finite candidates, nonzero normals) in the same order bit for bit (signs of
    zeros too) with their sources; as many unusable rows (zero normal and direction, offset 1),
    wherever they sort; and so the same cells, row for row."""
    from oavc import geometry as g

    frames, offsets, sources, bound = compiled
    assert np.array_equal(bound, reference[3]) and np.array_equal(offsets, frames[..., 2])
    assert frames.shape == reference[0].shape and sources.dtype == reference[2].dtype
    for i in range(len(frames)):
        rows = []
        for x, ids in ((frames[i], sources[i]), (reference[0][i], reference[2][i])):
            usable = (x[:, 0] != 0.0) | (x[:, 1] != 0.0)
            assert np.all(x[~usable][:, [0, 1, 3, 4]] == 0.0) and np.all(x[~usable][:, 2] == 1.0)
            rows.append((x[usable], ids[usable]))
        (x, x_ids), (y, y_ids) = rows
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))
        assert np.array_equal(x_ids, y_ids)
    agents = np.arange(len(p))
    cells = []
    for frames, offsets, ids, _ in (compiled, reference):
        active, lower, rho = g._intersect_halfplanes(frames, offsets, 6e-9)
        certified = np.ones(len(p), dtype=bool)
        cells.append((rho, g._emit(agents, p, frames, offsets, ids, active, lower, certified)))
    (rho, emitted), (expected_rho, expected) = cells
    assert np.array_equal(rho, expected_rho) and list(emitted[:3]) == list(expected[:3])
    for x, y in zip(emitted[3:], expected[3:], strict=True):
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))


@pytest.mark.parametrize("kind", ["voronoi_obstacles", "oavc"])
def test_frame_selection_with_ties_takes_numpy_orders(kind):
    """Where ties decide the rows (two identical sites: two usable rows with one angle; or equal
    finite offsets at the selection boundary), the one-pass selection declines and the result
    is numpy's partition and sort, bit for bit including the unusable rows."""
    from oavc import geometry as g

    rng = np.random.default_rng(8)
    n, m = 10, 8
    p = rng.uniform(0.3, 5.7, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, 6, (m, 2)), rng.uniform(0.05, 0.3, m)])
    obstacles[1] = obstacles[0]
    p, obstacle_set, box, r_s, s = g._validate(p, obstacles, (0, 0, 6, 6), kind, 0.1, 2.0)
    world = g._make_world(p, obstacle_set, box, kind, r_s, s, 0.1)
    agents = np.arange(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        table = g._candidate_table(world, agents)
        k = table.h.shape[1]
        arena_h = world.arena_h
        ids = g._NO_IDS
        *_, unique = g._selected_frames(
            world.sites, p, table.h, table.dist, ids, k, arena_h, g._ARENA_FRAMES
        )
        assert not unique  # obstacles 0 and 1 give the agents near them two identical rows
        compiled = g._select_sorted(world, agents, p, table, k)
        reference = _select_sorted_numpy(world, agents, p, table, k)
        for x, y in zip(compiled, reference, strict=True):
            assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))
        h = table.h.copy()
        h[0, :3] = 0.5  # three equal finite offsets across the boundary of k = 2
        tied = table._replace(h=h)
        *_, unique = g._selected_frames(
            world.sites, p, h, table.dist, ids, 2, arena_h, g._ARENA_FRAMES
        )
        assert not unique
        compiled = g._select_sorted(world, agents, p, tied, 2)
        reference = _select_sorted_numpy(world, agents, p, tied, 2)
        for x, y in zip(compiled, reference, strict=True):
            assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))


def _edge_table_numpy(padded, means, chol):
    """The numpy formulation of ``density._Edges._table`` and its clockwise test (the edge
    table kernel's reference)."""
    from oavc import density as d

    l00, l10, l11 = (c[:, None] if isinstance(c, np.ndarray) else c for c in chol)
    wx = (padded[:, :, 0] - means[:, :1]) / l00
    wy = (padded[:, :, 1] - means[:, 1:] - l10 * wx) / l11
    table = np.empty((8,) + (wx.shape[0], wx.shape[1] - 1))
    ax, ay = wx[:, :-1], wy[:, :-1]
    table[d._AX], table[d._AY] = ax, ay
    ex, ey = wx[:, 1:] - ax, wy[:, 1:] - ay
    length = np.hypot(ex, ey, out=table[d._LENGTH])
    safe = length + (length == 0.0)
    ux = np.divide(ex, safe, out=table[d._UX])
    uy = np.divide(ey, safe, out=table[d._UY])
    t_a = np.add(ax * ux, ay * uy, out=table[d._T_A])
    np.add(t_a, length, out=table[d._T_B])
    np.subtract(ax * uy, ay * ux, out=table[d._H])
    return table, (table[d._LENGTH] * table[d._H]).sum(axis=1) < 0.0


def _near_moments_numpy(table, winding, second):
    """The numpy formulation of ``density._near_moments`` (the near-moment kernel's reference)."""
    from oavc import density as d

    h = table[d._H]
    mass_terms, tails, sigma = d._near_edge_terms(table[:2], np.where(h == 0.0, np.inf, h))
    mass = winding + mass_terms.sum(axis=1)
    g = np.exp(-0.5 * h * h) * (0.5 * d._INV_SQRT_2PI / d._SQRT_HALF) * sigma * tails
    first = (table[d._UY : d._UX + 1] * g).sum(axis=2).T * np.array([-1.0, 1.0])
    if not second:
        return mass, first, None
    ax, ay = table[d._AX], table[d._AY]
    phi_a = np.exp(-0.5 * (ax * ax + ay * ay)) / d._TWO_PI
    dphi = phi_a - np.roll(phi_a, -1, axis=1)
    return mass, first, d._second_from_edges(table, mass, g, dphi)


def _first_cell(cells):
    """The first non-empty cell."""
    return next(cell for cell in cells if len(cell))


def _random_cells(rng, n=9, m=6):
    """OAVC cells of a random scene, with an empty one, and the padded vertices."""
    from oavc import density as d
    from oavc.geometry import compute_cells

    p = rng.uniform(0.3, 5.7, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, 6, (m, 2)), rng.uniform(0.05, 0.4, m)])
    cells = compute_cells(p, obstacles, (0, 0, 6, 6), "oavc", 0.1).vertices
    cells = [
        *cells,
        np.zeros((0, 2)),
        _first_cell(cells)[::-1].copy(),
    ]  # an empty and a clockwise cell
    padded, counts = d._padded_vertices(cells)
    return cells, padded, counts


@pytest.mark.parametrize("shared", [True, False])
def test_edge_table_kernel_matches_the_numpy_table(shared):
    """The whitened edge table and the clockwise flags, bit for bit, shared or per-cell
    densities, with an empty (all one vertex) and a clockwise cell."""
    from oavc import density as d

    rng = np.random.default_rng(21)
    for _ in range(5):
        cells, padded, counts = _random_cells(rng)
        n = len(cells)
        if shared:
            means = rng.uniform(0, 6, (1, 2))
            chol = d._as_cholesky(np.array([[0.6, 0.2], [0.2, 0.4]]) * rng.uniform(0.01, 3), n)
        else:
            means = rng.uniform(0, 6, (n, 2))
            a = rng.uniform(0.01, 2.0, (n, 1, 1))
            chol = d._as_cholesky(np.array([[0.5, -0.1], [-0.1, 0.3]]) * a, n)
        table, clockwise = d._edge_table(padded, means, chol)
        expected, expected_clockwise = _edge_table_numpy(padded, means, chol)
        assert np.array_equal(table, expected) and np.array_equal(clockwise, expected_clockwise)
        assert clockwise[-1] and not clockwise[:-1].any()


@pytest.mark.parametrize("second", [True, False])
def test_near_moment_kernel_matches_the_numpy_moments(second):
    """Masses, first and second moments of the closed-form path bit for bit (scipy's own Owen's
    T and erfc, numpy's pairwise row sums), with padded edges, a boundary winding and an edge
    line through the origin."""
    from oavc import density as d

    rng = np.random.default_rng(22)
    for trial in range(6):
        cells, _, _ = _random_cells(rng)
        cells = cells[:-2]
        mean = _first_cell(cells)[0].copy() if trial == 0 else rng.uniform(1, 5, 2)  # on a vertex
        cov = np.array([[0.9, 0.3], [0.3, 0.7]]) * rng.uniform(0.05, 4.0)
        n = len(cells)
        edges = d._Edges(cells, d._as_means(mean, n), d._as_cholesky(cov, n))
        winding = edges.inside.astype(float)
        winding[1] = 0.25 if trial == 0 else winding[1]
        table = edges.table
        if trial == 1:  # an edge line through the origin on the outside of a cell
            table = table.copy()
            table[d._H, 2, 0] = 0.0
        mass, first, moments = d._near_moments(table, winding, second)
        expected = _near_moments_numpy(table, winding, second)
        assert np.array_equal(mass, expected[0]) and np.array_equal(first, expected[1])
        assert (moments is None) == (not second)
        if second:
            assert np.array_equal(moments, expected[2])


def _flat_moments_numpy(flat, means, chol):
    """The numpy formulation of ``density._flat_moments`` (the flat-path kernels' reference):
    whitened edges as complex numbers, the closed form on the near cells' edges, the pieces of
    ``density._far_pieces`` on the far cells' edges, per-cell sums by ``np.add.reduceat``.
    Masses (c,) and whitened centroids (c, 2), or None where the fast path gives up."""
    from oavc import density as d

    def repeat(per_cell):
        return np.repeat(per_cell, flat.counts, axis=0)

    l00, l10, l11 = chol
    rel = flat.verts - (means if len(means) == 1 else repeat(means))
    pair = np.empty((2, len(rel)), dtype=np.complex128)
    w = pair[0]
    if isinstance(l00, float):  # shared covariance: one 2 x 2 map
        inverse_t = np.array([[1.0 / l00, -l10 / (l00 * l11)], [0.0, 1.0 / l11]])
        np.matmul(rel, inverse_t, out=w.view(np.float64).reshape(-1, 2))
    else:
        l00, l10, l11 = (repeat(c) for c in chol)
        w.real = rel[:, 0] / l00
        w.imag = (rel[:, 1] - l10 * w.real) / l11
    pair[1, :-1] = w[1:]
    pair[1, flat.lasts] = w[flat.starts]
    direction = pair[1] - pair[0]
    length = np.abs(direction)
    if not length.all():
        return None
    u_conj = direction.conj() / length
    foot = pair * u_conj  # (t_a - i h, t_b - i h)
    ends = foot.real
    h = -foot[0].imag
    if not h.all() or (np.add.reduceat(length * h, flat.starts) < 0.0).any():
        return None

    def near_terms(ends, h, h2):
        mass_e, tails, sigma = d._near_edge_terms(ends, h)
        g = tails * np.copysign(0.5 * d._INV_SQRT_2PI, sigma)
        g *= np.exp(-0.5 * h2)
        return mass_e, g

    inside = np.minimum.reduceat(h, flat.starts) > 0.0
    h2 = h * h
    t_c = np.maximum(ends[0], np.minimum(ends[1], 0.0))
    dist2 = np.minimum.reduceat(h2 + t_c * t_c, flat.starts)
    dist2[inside] = 0.0
    far = dist2 > d.FAR_DISTANCE**2
    log_scale = 0.0
    if not far.any():
        mass_e, g = near_terms(ends, h, h2)
    else:
        far_edges = repeat(far)
        pieces = d._far_pieces(ends, h2, repeat(dist2), far_edges)
        edge, count = pieces.edge, len(h)
        mass_e = np.bincount(edge, h[edge] * pieces.k, minlength=count) * (-1.0 / d._TWO_PI)
        g = np.bincount(edge, pieces.g, minlength=count) * (1.0 / d._TWO_PI)
        if 2 * np.count_nonzero(far) < len(far):  # mostly near: all edges, then pick
            near_mass, near_g = near_terms(ends, h, h2)
            mass_e = np.where(far_edges, mass_e, near_mass)
            g = np.where(far_edges, g, near_g)
        elif not far.all():
            near = np.flatnonzero(~far_edges)
            mass_e[near], g[near] = near_terms(ends[:, near], h[near], h2[near])
        log_scale = np.where(far, -0.5 * dist2, 0.0)
    mass = np.maximum(inside + np.add.reduceat(mass_e, flat.starts), 0.0)
    # first moment -sum n g, outward normal n = -i u: i * sum(u g) = i * conj(sum(conj(u) g))
    centroid = 1j * np.add.reduceat(u_conj * g, flat.starts).conj() / mass
    if not (mass > 0.0).all() or not np.isfinite(centroid).all():
        return None
    side = (u_conj * (repeat(centroid) - pair[0])).imag  # cross(u, c - a) >= 0 inside
    if (np.minimum.reduceat(side, flat.starts) < 0.0).any():
        return None
    masses = mass * np.exp(log_scale) if isinstance(log_scale, np.ndarray) else mass
    return masses, np.column_stack([centroid.real, centroid.imag])


def _flat_scene(rng, n):
    """The stacked OAVC cells of a random scene at the paper's density (side 6 m per 9 agents),
    or None when every agent is blocked."""
    from oavc import density as d
    from oavc.geometry import compute_cells

    side = 6.0 * np.sqrt(n / 9)
    p = rng.uniform(0.3, side - 0.3, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(0.05, 0.3, n)])
    flat, _ = d._flat_cells(compute_cells(p, obstacles, (0, 0, side, side), "oavc", 0.1).vertices)
    return flat, side


@pytest.mark.parametrize("n", [1, 2, 9, 40, 150])
@pytest.mark.parametrize("shared", [True, False])
def test_flat_moment_kernels_match_the_numpy_moments(n, shared):
    """Masses and whitened centroids of the planner's flat path bit for bit (signs of zeros
    too), and the same verdict where it gives up: near, far and mixed cells (sharp and wide
    densities; far pieces on both sides of the foot, cut, in both integration variables),
    shared or per-cell densities, a clockwise cell, a zero-length edge, the mean on an edge
    line."""
    from oavc import density as d

    rng = np.random.default_rng(31 + n + 100 * shared)
    compared = given_up = 0
    for trial in range(12):
        flat, side = _flat_scene(rng, n)
        if flat is None:
            continue
        c = len(flat.starts)
        sigma = rng.choice([0.05, 0.3, 1.0, 4.0])
        cov = sigma**2 * np.array([[1.0, 0.3], [0.3, 0.6]])
        if shared:
            means, chol = d._as_means(rng.uniform(0, side, 2), c), d._as_cholesky(cov, c)
        else:
            means = d._as_means(rng.uniform(0, side, (c, 2)), c)
            chol = d._as_cholesky(cov * rng.uniform(0.5, 2.0, (c, 1, 1)), c)
        if trial == 1:  # a clockwise cell
            start, end = flat.starts[0], flat.ends[0]
            flat.verts[start:end] = flat.verts[start:end][::-1].copy()
        elif trial == 2:  # a zero-length edge
            flat.verts[flat.starts[0] + 1] = flat.verts[flat.starts[0]]
        elif trial == 3:  # the mean on an edge line (at a vertex)
            means = means.copy()
            means[0] = flat.verts[flat.starts[0]]
        compiled, reference = (
            d._flat_moments(flat, means, chol),
            _flat_moments_numpy(flat, means, chol),
        )
        assert (compiled is None) == (reference is None)
        if reference is None:
            given_up += 1
            continue
        compared += 1
        for x, y in zip(compiled, reference, strict=True):
            assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))
    assert compared >= 4 and given_up >= 1


def test_view_site_ids_kernel_gives_the_numpy_table():
    """The views' site ids of every agent subset, refilled in a kept buffer, as numpy builds
    them: the obstacles, then view i's agents, its own entry at site m + i."""
    from oavc import geometry as g

    rng = np.random.default_rng(9)
    workspace = g.Workspace()
    for m, n in ((0, 1), (3, 4), (30, 10), (7, 25)):
        for _ in range(3):
            selected = np.flatnonzero(rng.random(n) < 0.7) if n > 1 else np.arange(n)
            expected = np.empty((selected.size, m + n), dtype=np.intp)
            expected[:, :m] = np.arange(m)
            expected[:, m:] = m + selected[:, None] * n + np.arange(n)
            expected[np.arange(selected.size), m + selected] = m + selected
            site_ids = g._view_site_ids(m, n, selected, workspace)
            assert site_ids.dtype == expected.dtype and np.array_equal(site_ids, expected)
            assert not site_ids.flags.writeable


def test_onboard_covariance_step_is_numpys_matmul_bit_for_bit():
    """The estimator kernel's ``P <- F P F^T + Q`` gives numpy's (BLAS) products to the last bit,
    for the presets' filters along their runs and for random matrices."""
    from oavc.onboard import PRESETS, ImuModel, PositionFilter, _imu_step

    rng = np.random.default_rng(4)
    cases = []
    for fix in PRESETS.values():
        flt = PositionFilter(fix, ImuModel(), 0.002)
        cases.append((flt.F, flt.Q, flt.P0.copy(), 300))
    for _ in range(300):
        F = rng.normal(size=(4, 4)) * 10.0 ** rng.integers(-4, 2, (4, 4))
        root = rng.normal(size=(4, 4))
        cases.append((F, rng.normal(size=(4, 4)) * 1e-6, root @ root.T, 1))
    n = 1
    for F, Q, P, steps in cases:
        scratch = [np.zeros((n, 3)) for _ in range(6)]
        for _ in range(steps):
            expected = F @ P @ F.T + Q
            _imu_step(
                np.eye(3)[None], np.zeros((n, 3)), *scratch[:2], np.zeros((4, n, 3)),
                np.zeros((2, n, 3)), False, *scratch[2:], np.zeros((n, 3, 4)), P, F,
                np.zeros(4), Q, np.zeros(9), np.zeros((3, n, 3)), np.zeros((n, 3, 3)),
                np.zeros((n, 4)),
            )  # fmt: skip
            np.testing.assert_array_equal(P, expected)


def _numpy_screen(h, dist, m, arena_h, selected, yielding, tolerance, offset, n):
    """The numpy formulation of ``geometry._screen_view_rows`` (compute_view_cells' checks)."""
    agent_dist = dist[:, m:]
    if agent_dist.size and agent_dist.min() <= tolerance:
        row, k = np.argwhere(agent_dist <= tolerance)[0]
        return (row, k), None, None
    if yielding:
        np.maximum(h[:, m:], offset, out=h[:, m:])
    blocked = (arena_h[selected].min(axis=1) < 0.0) | (h.min(axis=1, initial=np.inf) <= 0.0)
    empty = np.zeros(n, dtype=bool)
    empty[selected[blocked]] = True
    return None, h, empty


@pytest.mark.parametrize("yielding", [False, True])
def test_view_screen_kernel_matches_the_numpy_checks(yielding):
    """Coincident neighbours (first entry, row-major; none when a NaN is among them),
    yielded rows (NaN kept) and blocked agents (NaN minima block nothing), as numpy finds
    them."""
    from oavc import geometry as g

    rng = np.random.default_rng(13)
    m, n, tolerance, offset = 5, 8, 1e-6, 0.02
    for trial in range(60):
        selected = np.flatnonzero(rng.random(n) < 0.7)
        h = rng.uniform(-0.1, 2.0, (selected.size, m + n))
        dist = rng.uniform(0.0, 3.0, (selected.size, m + n))
        arena_h = rng.uniform(-0.05, 3.0, (n, 4))
        if trial % 3 == 0 and dist.size:  # coincident neighbours
            dist[rng.integers(0, selected.size, 2), m + rng.integers(0, n, 2)] = 0.0
        if trial % 4 == 1 and h.size:  # NaN entries
            h.reshape(-1)[rng.integers(0, h.size, 3)] = np.nan
            arena_h.reshape(-1)[rng.integers(0, arena_h.size, 2)] = np.nan
            dist.reshape(-1)[rng.integers(0, dist.size, 1)] = np.nan
        where, h_ref, empty_ref = _numpy_screen(
            h.copy(), dist, m, arena_h, selected, yielding, tolerance, offset, n
        )
        empty = np.zeros(n, dtype=bool)
        row, k, blocked = g._screen_view_rows(
            h, dist, m, arena_h, selected, yielding, tolerance, offset, empty
        )
        if where is not None:
            assert (row, k) == tuple(where)
            continue
        assert row < 0 and blocked == empty_ref.sum()
        assert np.array_equal(h, h_ref, equal_nan=True) and np.array_equal(empty, empty_ref)
