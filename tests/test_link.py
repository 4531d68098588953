"""oavc.link: delivery after latency and jitter, loss, newest stamp wins, the message fault
stage, the age bound and stale views; and the loop flying over a link."""

from __future__ import annotations

import numpy as np
import pytest

from oavc.geometry import compute_cells
from oavc.link import RADIO, Link, LinkModel, view_conflicts
from oavc.loop import run
from oavc.scenario import load_scenario, vary

START = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def _link(rng_seed=0, **values):
    model = LinkModel(model="custom", **{**dict(RADIO, loss=0.0, jitter=0.0), **values})
    return Link(model, START, np.random.default_rng(rng_seed))


def test_views_start_at_the_start_and_update_after_the_latency():
    link = _link(latency=0.05, rate=50.0)
    moved = START + 0.5
    link.broadcast(0.1, moved)
    link.deliver(0.14)
    assert np.array_equal(link.views[0, 1:], START[1:])  # not yet
    link.deliver(0.15)
    assert np.array_equal(link.views[0, 1:], moved[1:])
    assert np.allclose(link.ages(0.2, 0), 0.1)


def test_the_newest_stamp_wins_when_jitter_reorders():
    link = _link(latency=0.0, jitter=0.2, rate=50.0)
    link.broadcast(0.00, START + 1.0)
    link.broadcast(0.02, START + 2.0)
    link.deliver(1.0)  # both arrived, in whatever order
    assert np.array_equal(link.views[0, 1], START[1] + 2.0)
    assert np.allclose(link.stamps[~np.eye(3, dtype=bool)], 0.02)


def test_loss_is_per_copy_seeded_and_counted():
    a, b = _link(3, loss=0.3), _link(3, loss=0.3)
    for k in range(200):
        a.broadcast(k * 0.02, START)
        b.broadcast(k * 0.02, START)
    assert a.lost == b.lost and 0.25 < a.lost / a.sent < 0.35
    assert len(a._arrival) == a.sent - a.lost


def test_information_older_than_the_bound_is_stale():
    model = LinkModel(model="custom", latency=0.01, jitter=0.0, loss=0.0, rate=50.0, max_lost=1)
    assert model.age_bound == pytest.approx(0.01 + 2 / 50.0)
    link = Link(model, START, np.random.default_rng(0))
    link.broadcast(0.0, START)
    link.deliver(0.05)
    assert not link.stale(0.05, [0]).any()
    assert link.stale(0.0501 + 0.01, [0, 1, 2]).all()  # nothing newer than t = 0 arrived
    assert LinkModel().age_bound == 0.0 and LinkModel().ideal


def test_the_message_fault_stage_sees_and_can_drop_what_is_delivered():
    seen = []

    def drop_from_agent_1(t, messages):
        seen.append((t, len(messages)))
        keep = messages.sender != 1
        messages.sender, messages.receiver = messages.sender[keep], messages.receiver[keep]
        messages.position, messages.sent = messages.position[keep], messages.sent[keep]
        return messages

    link = Link(_link().model, START, np.random.default_rng(0), on_delivery=drop_from_agent_1)
    link.broadcast(0.0, START + 1.0)
    link.deliver(1.0)
    assert seen == [(1.0, 6)]
    assert np.array_equal(link.views[0, 1], START[1]) and np.array_equal(
        link.views[0, 2], START[2] + 1
    )


def test_one_agents_cell_from_its_own_view_is_the_batched_cell_when_views_coincide():
    rng = np.random.default_rng(1)
    p = rng.uniform(0.2, 3.8, (12, 2))
    obstacles = np.array([[2.0, 2.0, 0.3]])
    everyone = compute_cells(p, obstacles, (0, 0, 4, 4), agent_radius=0.1, neighbour_radius=0.15)
    for i in range(12):
        one = compute_cells(
            p, obstacles, (0, 0, 4, 4), agent_radius=0.1, neighbour_radius=0.15, agents=[i]
        )
        assert np.array_equal(one.vertices[0], everyone.vertices[i])
        assert np.array_equal(one.halfplanes[0][1], everyone.halfplanes[i][1])
    some = compute_cells(p, obstacles, (0, 0, 4, 4), agent_radius=0.1, agents=[2, 5])
    assert np.array_equal(
        some.vertices[1], compute_cells(p, obstacles, (0, 0, 4, 4), 0.1 and "oavc", 0.1).vertices[5]
    )
    with pytest.raises(ValueError, match="strictly increasing"):
        compute_cells(p, obstacles, (0, 0, 4, 4), agents=[5, 2])
    with pytest.raises(ValueError, match="neighbour_radius"):
        compute_cells(p, obstacles, (0, 0, 4, 4), agent_radius=0.2, neighbour_radius=0.1)


@pytest.fixture(scope="module")
def base():
    return load_scenario("scenarios/paper_moving_target.toml")


def _variant(base, **changes):
    """``base`` flown 1.5 s with seed 0 and ``changes`` (dotted keys with "__" for ".")."""
    keys = {key.replace("__", "."): value for key, value in changes.items()}
    return vary(base, {"duration": 1.5, "seed": 0, **keys})


def test_ideal_synchronous_derived_is_the_nominal_run(base):
    truth = dict(localization={"model": "perfect"}, communication={"model": "ideal"})
    derived = run(_variant(base, **truth))
    nominal = run(_variant(base, safety__margin="nominal", **truth))
    assert derived.summary.safety_margin == nominal.summary.safety_margin
    for key, value in derived.trajectory.items():
        assert np.array_equal(value, nominal.trajectory[key]), key


@pytest.mark.parametrize("stale", ["hold", "grow"])
def test_flying_over_a_lossy_late_link_acts_on_stale_information(base, stale):
    lossy = _variant(
        base,
        communication__model="custom",
        communication__latency=0.05,
        communication__jitter=0.02,
        communication__loss=0.5,
        communication__rate=20.0,
        communication__max_lost=0,
        planner__phase="staggered",
        safety__stale=stale,
    )
    result = run(lossy)
    s = result.summary
    assert s.status.value in ("ok", "collision") and s.error is None
    # half the copies lost, no lost copy assumed: the bound breaks; held or planned on
    counted, other = (s.stale_holds, s.stale_plans)[:: 1 if stale == "hold" else -1]
    assert counted > 0 and other == 0
    margin = s.safety_margin.to_json()
    age = 0.05 + 0.02 + 1 / 20.0
    tracking = margin["tracking"]
    assert margin["communication"] == pytest.approx(0.5 * (1.0 * (age + 0.05) - tracking - 0.0025))
    assert margin["total"] == pytest.approx(margin["obstacle_total"] + margin["communication"])


def test_a_neighbour_too_near_in_the_view_is_yielded_to_not_a_lost_cell():
    """Views 0.3 m apart with a 0.2 m bisector margin: the premise broke; the cell stays, away."""
    view = np.array([[1.0, 1.0], [1.3, 1.0], [3.0, 3.0]])
    arguments = dict(agent_radius=0.1, neighbour_radius=0.2, agents=[0])
    strict = compute_cells(view, np.zeros((0, 3)), (0, 0, 4, 4), **arguments)
    yielded = compute_cells(
        view, np.zeros((0, 3)), (0, 0, 4, 4), yield_to_neighbours=True, **arguments
    )
    assert strict.empty[0] and not yielded.empty[0]
    towards = (view[1] - view[0]) / np.linalg.norm(view[1] - view[0])
    assert np.all((yielded.vertices[0] - view[0]) @ towards <= 1e-6 + 1e-12)  # only away
    inside_obstacle = compute_cells(  # obstacles still empty a cell: yielding is for neighbours
        view, np.array([[1.1, 1.0, 0.05]]), (0, 0, 4, 4), yield_to_neighbours=True, **arguments
    )
    assert inside_obstacle.empty[0]


def test_a_late_link_that_used_to_collide_flies_clear_with_the_derived_margin(base):
    """Seed 0 with 100 ms latency: with views taken as sent (no dead reckoning) and no yielding,
    drones 6 and 8 came nearer than 2 r_a in each other's view and flew into each other at
    5.2-5.6 s; with both they stay apart."""
    late = _variant(
        base,
        duration=7.0,
        localization={"model": "perfect"},
        communication__model="custom",
        communication__latency=0.1,
        communication__jitter=0.0,
        communication__loss=0.0,
        communication__rate=20.0,
        communication__max_lost=0,
    )
    s = run(late).summary
    assert s.contacts == 0 and s.cell_exits == 0 and s.min_agent_clearance > 0.05


def test_views_are_moved_on_by_dead_reckoning_from_their_stamps():
    link = _link(latency=0.02)
    velocity = np.array([[1.0, 0.0], [0.0, -0.5], [0.0, 0.0]])
    link.broadcast(0.1, START, velocity)
    link.deliver(0.12)
    predicted = link.predicted(0.2)
    assert np.allclose(predicted[0, 1], START[1] + 0.1 * velocity[1])  # 0.1 s after the stamp
    assert np.allclose(predicted[1, 0], START[0] + 0.1 * velocity[0])
    assert np.array_equal(link.predicted(0.1)[2, 0], START[0])  # at its stamp: as sent


def conflicts_numpy(views, agents, limit) -> int:
    """view_conflicts as np.hypot and np.min (the formulation the kernel replaces)."""
    own = views[agents, agents][:, None, :]
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf, 1e200 squared
        gaps = np.hypot(*(views[agents] - own).transpose(2, 0, 1))
    gaps[np.arange(agents.size), agents] = np.inf
    return int(np.count_nonzero(gaps.min(axis=1, initial=np.inf) < limit))


@pytest.mark.parametrize("seed", range(4))
def test_view_conflicts_count_at_the_limit_and_with_non_finite_views(seed):
    """Gaps at the limit to the last bit, tiny, huge, infinite and NaN offsets: the count of
    the np.hypot / np.min formulation."""
    rng = np.random.default_rng(seed)
    n = 12
    agents = np.arange(n)
    for _ in range(200):
        views = rng.uniform(0, 3, (n, n, 2))
        limit = float(rng.choice([0.0, -1.0, 1e-300, 0.3, 1.0, np.inf, np.nan]))
        i, k = rng.integers(n, size=2)
        if i != k and np.isfinite(limit) and limit > 0:  # a gap at the limit, +- a few ulps
            angle = rng.uniform(0, 2 * np.pi)
            gap = limit + rng.integers(-3, 4) * np.spacing(limit)
            views[i, k] = views[i, i] + gap * np.array([np.cos(angle), np.sin(angle)])
        for _ in range(rng.integers(0, 3)):
            a, b, c = rng.integers(n), rng.integers(n), rng.integers(2)
            views[a, b, c] = rng.choice([np.nan, np.inf, -np.inf, 1e200, 1e-200, 0.0])
        assert view_conflicts(views, agents, limit) == conflicts_numpy(views, agents, limit)


def _predicted_numpy(link, t, horizon=None):
    """:meth:`Link.predicted` in numpy (the reference of its compiled pass)."""
    ages = t - link.stamps
    if horizon is not None:
        ages = np.minimum(ages, horizon)
    return link.views + link.velocities * ages[..., None]


def _stale_numpy(link, t, agents):
    """:meth:`Link.stale` in numpy (the reference of its compiled pass)."""
    agents = np.atleast_1d(np.asarray(agents, dtype=np.intp))
    ages = t - link.stamps[agents]
    ages[np.arange(agents.size), agents] = 0.0
    return ages.max(axis=1, initial=0.0) > link.model.age_bound + 1e-9


@pytest.mark.parametrize("n", [2, 5, 13])
def test_dead_reckoning_and_staleness_are_bit_identical_to_numpy(n):
    """Random views, velocities and stamps (some in the future, some NaN, some at the bound):
    the compiled passes give numpy's bits and flags, for any agents, negative indices too."""
    rng = np.random.default_rng(n)
    model = LinkModel(model="radio", latency=0.01, jitter=0.01, loss=0.1, rate=50.0, max_lost=3)
    link = Link(model, rng.uniform(0.0, 10.0, (n, 2)), np.random.default_rng(0))
    for _ in range(200):
        link.views[...] = rng.uniform(-5.0, 15.0, (n, n, 2))
        link.velocities[...] = rng.normal(0.0, 1.0, (n, n, 2))
        t = float(rng.uniform(0.0, 2.0))
        link.stamps[...] = t - rng.choice([0.0, model.age_bound + 1e-9, 0.5], (n, n))
        link.stamps[...] -= rng.uniform(-0.1, 0.2, (n, n)) * (rng.random((n, n)) < 0.5)
        if rng.random() < 0.2:
            link.stamps[rng.integers(n), rng.integers(n)] = np.nan
        for horizon in (None, model.age_bound, 0.0, np.nan):
            np.testing.assert_array_equal(
                link.predicted(t, horizon), _predicted_numpy(link, t, horizon)
            )
        agents = rng.integers(-n, n, int(rng.integers(0, 2 * n)))
        np.testing.assert_array_equal(link.stale(t, agents), _stale_numpy(link, t, agents))
    with pytest.raises(IndexError):
        link.stale(0.0, [n])
    with pytest.raises(IndexError):
        _stale_numpy(link, 0.0, [n])


def test_distinct_columns_reproduce_the_views_bit_for_bit():
    """Repeated broadcasts, signed zeros, NaNs, columns with more distinct points than the
    searched slots: ``points[inverse]`` is ``views`` bit for bit, each column's points listed
    once each (within the slots), and a point function gathered gives its value on the views."""
    from oavc.geometry import into_free_space
    from oavc.link import DISTINCT_SLOTS, distinct_columns

    rng = np.random.default_rng(11)
    for _ in range(200):
        n, m = int(rng.integers(1, 14)), int(rng.integers(1, 14))
        sources = rng.uniform(-1.0, 11.0, (int(rng.integers(1, 2 * DISTINCT_SLOTS)), m, 2))
        views = sources[rng.integers(0, len(sources), (n, 1)), np.arange(m)[None, :]].copy()
        views[rng.random((n, m)) < 0.05] = 0.0
        views[rng.random((n, m)) < 0.05] = -0.0
        views[rng.random((n, m)) < 0.03] = np.nan
        points, inverse = distinct_columns(views)
        gathered = points[inverse]
        np.testing.assert_array_equal(gathered.view(np.int64), views.view(np.int64))
        assert len(points) <= n * m
        for j in range(m):  # each distinct point of a column once (within the slots)
            distinct = len({tuple(p) for p in views[:, j].view(np.int64)})
            if distinct <= DISTINCT_SLOTS:
                assert np.unique(inverse[:, j]).size == distinct
        obstacles = np.array([[5.0, 5.0, 1.0], [2.0, 7.0, 0.5]])
        moved = into_free_space(points, obstacles, (0.0, 0.0, 10.0, 10.0), 0.3)[inverse]
        want = into_free_space(views, obstacles, (0.0, 0.0, 10.0, 10.0), 0.3)
        np.testing.assert_array_equal(moved.view(np.int64), want.view(np.int64))
    with pytest.raises(ValueError, match="shape"):
        distinct_columns(np.zeros((3, 2)))
