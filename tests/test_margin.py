"""The derived margin: its terms, and the property it exists for (README "Safety argument under
imperfect knowledge"): cells built from bounded-wrong views keep true positions apart."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oavc.geometry import compute_cells, compute_view_cells
from oavc.margin import communication_term, derived_terms

R, TRACK, DISC = 0.07, 0.04, 0.0025  # drone radius, tracking, discretisation (m)
V, T = 1.0, 0.05  # v_max (m/s), planner period (s)
BOUNDS = (0.0, 0.0, 3.0, 3.0)
OBSTACLES = np.array([[1.5, 1.5, 0.2], [0.6, 2.4, 0.1]])


def _shifts(eps, age, *, derived=True, simultaneous=False):
    """(obstacle/arena shift, agent-bisector shift), m."""
    nominal = R + TRACK + DISC
    if not derived:
        return nominal, nominal
    terms = derived_terms(
        position_bound=eps, tracking=TRACK, discretisation=DISC, max_speed=V, age_bound=age,
        plan_period=T, simultaneous=simultaneous,
    )  # fmt: skip
    obstacle = nominal + terms.localization
    return obstacle, obstacle + terms.communication


def _point_segment(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _inside(p, poly):
    edges = np.roll(poly, -1, axis=0) - poly
    rel = p - poly
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -1e-12))


def _point_polygon(p, poly):
    """Distance from point p to the convex polygon (0 inside), m."""
    if _inside(p, poly):
        return 0.0
    nxt = np.roll(poly, -1, axis=0)
    return min(_point_segment(p, a, b) for a, b in zip(poly, nxt, strict=True))


def _segments_cross(a, b, c, d):
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    return orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0


def _polygon_polygon(p, q):
    """Distance between two convex polygons (0 if they meet), m."""
    if _inside(p[0], q) or _inside(q[0], p):
        return 0.0
    best = np.inf
    for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
        for c, d in zip(q, np.roll(q, -1, axis=0), strict=True):
            if _segments_cross(a, b, c, d):
                return 0.0
            best = min(best, _point_segment(a, c, d), _point_segment(c, a, b))
            best = min(best, _point_segment(b, c, d), _point_segment(d, a, b))
    return best


def _offset(rng, bound):
    """A random vector of length at most ``bound``, often exactly ``bound`` (the worst case)."""
    angle = rng.uniform(0, 2 * np.pi)
    length = bound if rng.random() < 0.5 else bound * np.sqrt(rng.random())
    return length * np.array([np.cos(angle), np.sin(angle)])


def _one_sided_clearances(true, own_views, eps, age, obstacle, bisector):
    """Smallest (pair, obstacle) clearance minus 2r / r over agents with a cell, m.

    Agent i's true position is anywhere in its cell grown by tracking + discretisation + eps;
    neighbour j's true position anywhere within v_max T of where it is at the planner tick.
    """
    allowance = TRACK + DISC + eps
    worst_pair, worst_obstacle = np.inf, np.inf
    for i, view in enumerate(own_views):
        cell = compute_cells(
            view, OBSTACLES, BOUNDS, agent_radius=obstacle, neighbour_radius=bisector, agents=[i]
        )
        if cell.empty[0]:
            continue
        poly = cell.vertices[0]
        for j in range(len(true)):
            if j != i:
                d = _point_polygon(true[j], poly) - allowance - V * T
                worst_pair = min(worst_pair, d - 2 * R)
        for x, y, radius in OBSTACLES:
            d = _point_polygon(np.array([x, y]), poly) - allowance
            worst_obstacle = min(worst_obstacle, d - radius - R)
    return worst_pair, worst_obstacle


@st.composite
def _configurations(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(2, 6))
    eps = draw(st.sampled_from([0.0, 0.005, 0.02, 0.05]))
    age = draw(st.sampled_from([0.0, 0.02, 0.1, 0.2]))
    spread = draw(st.sampled_from([0.35, 0.6, 1.5]))  # clustered or spread out
    rng = np.random.default_rng(seed)
    centre = rng.uniform(0.8, 2.2, 2)
    true = np.clip(centre + rng.uniform(-spread, spread, (n, 2)), 0.2, 2.8)
    return rng, true, eps, age


def _views(rng, true, eps, age):
    """Each agent's view: its own estimate off by <= eps, each neighbour off by <= eps + v A."""
    n = len(true)
    views = np.empty((n, n, 2))
    for i in range(n):
        for j in range(n):
            bound = eps if i == j else eps + V * age
            views[i, j] = true[j] + _offset(rng, bound)
    return views


@settings(max_examples=150, deadline=None)
@given(_configurations())
def test_cells_from_bounded_wrong_views_keep_true_positions_apart(config):
    rng, true, eps, age = config
    pairwise = np.linalg.norm(true[:, None] - true[None], axis=-1) + np.eye(len(true))
    assume(pairwise.min() > 1e-3)
    views = _views(rng, true, eps, age)
    obstacle, bisector = _shifts(eps, age)
    worst_pair, worst_obstacle = _one_sided_clearances(true, views, eps, age, obstacle, bisector)
    assert worst_pair >= -1e-9
    assert worst_obstacle >= -1e-9


@settings(max_examples=100, deadline=None)
@given(_configurations())
def test_one_simultaneous_snapshot_keeps_the_cells_apart_with_no_communication_term(config):
    """Ideal link, synchronous planners: everyone plans from the same estimates (each off by
    <= eps); the derived margin adds eps only, and the two-sided argument holds."""
    rng, true, eps, _ = config
    estimates = true + np.array([_offset(rng, eps) for _ in true])
    pairwise = np.linalg.norm(estimates[:, None] - estimates[None], axis=-1) + np.eye(len(true))
    assume(pairwise.min() > 1e-3)
    obstacle, bisector = _shifts(eps, 0.0, simultaneous=True)
    assert bisector == obstacle
    cells = compute_cells(estimates, OBSTACLES, BOUNDS, agent_radius=obstacle)
    allowance = TRACK + DISC + eps
    for i in range(len(true)):
        for j in range(i + 1, len(true)):
            if not (cells.empty[i] or cells.empty[j]):
                gap = _polygon_polygon(cells.vertices[i], cells.vertices[j])
                assert gap - 2 * allowance >= 2 * R - 1e-9


def test_the_nominal_margin_breaks_the_property_and_the_derived_one_keeps_it():
    """Two agents 0.3 m apart; agent 0 hears agent 1 0.1 m farther than it is (100 ms old at
    1 m/s): with the nominal margin agent 0's cell reaches within 2r of agent 1."""
    true = np.array([[1.0, 0.6], [1.3, 0.6]])
    views = np.array([[true[0], true[1] + [0.1, 0.0]], [true[0], true[1]]])
    nominal = _shifts(0.0, 0.1, derived=False)
    derived = _shifts(0.0, 0.1)
    broken, _ = _one_sided_clearances(true[:, :], views, 0.0, 0.1, *nominal)
    kept, _ = _one_sided_clearances(true, views, 0.0, 0.1, *derived)
    assert broken < -0.01  # 2 cm short of 2r
    assert kept >= 0.0
    # and a localization bound alone (3 cm): the cell reaches the obstacle's nominal tangent,
    # and the true position may be 3 cm beyond where the estimate says
    true = np.array([[1.5, 1.1]])
    views = np.array([[true[0] + [0.0, 0.03]]])
    _, broken = _one_sided_clearances(true, views, 0.03, 0.0, *_shifts(0.03, 0.0, derived=False))
    _, kept = _one_sided_clearances(true, views, 0.03, 0.0, *_shifts(0.03, 0.0))
    assert broken < -0.01 and kept >= 0.0


def _stale_clearance(true, views, eps, age_bound, ages, *, grown):
    """Smallest pair clearance minus 2r over the agents with a cell, for views whose entries
    are ``ages`` old (beyond the bound ``age_bound``): the bisectors grown by
    v_max (age - A) / 2 (``grown``) or not. Agent i's true position anywhere in its cell grown
    by tracking + discretisation + eps, neighbour j's within v_max T of its tick position."""
    obstacle, bisector = _shifts(eps, age_bound)
    shift = 0.5 * V * np.maximum(ages - age_bound, 0.0) if grown else None
    cells = compute_view_cells(
        views, OBSTACLES, BOUNDS, agent_radius=obstacle, neighbour_radius=bisector,
        view_shift=shift,
    )  # fmt: skip
    allowance = TRACK + DISC + eps
    worst = np.inf
    for i, poly in enumerate(cells.vertices):
        if cells.empty[i]:
            continue
        for j in range(len(true)):
            if j != i:
                d = _point_polygon(true[j], poly) - allowance - V * T
                worst = min(worst, d - 2 * R)
    return worst


def _stale_views(rng, true, eps, age_bound):
    """Views with information up to 1 s older than the bound: each neighbour off by
    eps + v_max age (the capped dead reckoning's bound), its age drawn per pair."""
    n = len(true)
    ages = age_bound + rng.uniform(0.0, 1.0, (n, n)) * (rng.random((n, n)) < 0.6)
    np.fill_diagonal(ages, 0.0)
    views = np.empty((n, n, 2))
    for i in range(n):
        for j in range(n):
            bound = eps if i == j else eps + V * ages[i, j]
            views[i, j] = true[j] + _offset(rng, bound)
    return views, ages


@settings(max_examples=150, deadline=None)
@given(_configurations())
def test_bisectors_grown_with_the_age_of_old_information_keep_true_positions_apart(config):
    """``[safety] stale = "grow"``: information older than A, however old, with the bisector
    moved by v_max (age - A) / 2: every cell still keeps every true neighbour 2r away."""
    rng, true, eps, age_bound = config
    pairwise = np.linalg.norm(true[:, None] - true[None], axis=-1) + np.eye(len(true))
    assume(pairwise.min() > 1e-3)
    views, ages = _stale_views(rng, true, eps, age_bound)
    assert _stale_clearance(true, views, eps, age_bound, ages, grown=True) >= -1e-9


def test_old_information_without_the_grown_bisector_breaks_the_property():
    """The same kind of draws, spread out: without the growth many cells reach within 2r of a
    neighbour's true position, with it none."""
    failures, with_cells = {False: 0, True: 0}, 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        true = np.clip(1.5 + rng.uniform(-0.8, 0.8, (4, 2)), 0.2, 2.8)
        views, ages = _stale_views(rng, true, 0.02, 0.1)
        for grown in failures:
            worst = _stale_clearance(true, views, 0.02, 0.1, ages, grown=grown)
            failures[grown] += worst < -1e-9
            with_cells += grown and np.isfinite(worst)
    assert failures[True] == 0 and with_cells >= 25  # not by emptying every cell (29 of 40)
    assert failures[False] >= 10  # 23 of 40


def test_the_terms():
    args = dict(tracking=TRACK, discretisation=DISC, max_speed=V, plan_period=T)
    assert communication_term(age_bound=0.3, simultaneous=True, **args) == 0.0
    assert communication_term(age_bound=0.0, simultaneous=False, **args) == pytest.approx(
        max(0.0, 0.5 * (V * T - TRACK - DISC))
    )
    assert communication_term(age_bound=0.1, simultaneous=False, **args) == pytest.approx(
        0.5 * (V * 0.15 - TRACK - DISC)
    )
    terms = derived_terms(position_bound=0.0, age_bound=0.0, simultaneous=True, **args)
    assert terms.localization == terms.communication == 0.0
    with pytest.raises(ValueError, match="age_bound"):
        communication_term(age_bound=-1.0, simultaneous=False, **args)
    with pytest.raises(ValueError, match="position_bound"):
        derived_terms(position_bound=float("nan"), age_bound=0.0, simultaneous=True, **args)


def test_the_same_random_views_break_the_nominal_margin():
    """The property test's draws, clustered: the nominal margin fails many, the derived none."""
    failures = {"nominal": 0, "derived": 0}
    for seed in range(40):
        rng = np.random.default_rng(seed)
        true = np.clip(1.5 + rng.uniform(-0.35, 0.35, (4, 2)), 0.2, 2.8)
        views = _views(rng, true, 0.02, 0.1)
        for name in failures:
            shifts = _shifts(0.02, 0.1, derived=name == "derived")
            pair, obstacle = _one_sided_clearances(true, views, 0.02, 0.1, *shifts)
            failures[name] += (pair < -1e-9) or (obstacle < -1e-9)
    assert failures["derived"] == 0
    assert failures["nominal"] >= 10


def test_wind_term_is_the_closed_loop_dc_gain_of_the_bounded_drag_force():
    from oavc.margin import WIND_GAIN_FACTOR, wind_term

    term = wind_term(speed_bound=3.0, drag_coefficient=6.8e-3, mass=0.027, position_gain=16.0)
    assert term == pytest.approx(WIND_GAIN_FACTOR * 6.8e-3 * 3.0 / (0.027 * 16.0))
    assert wind_term(speed_bound=0.0, drag_coefficient=6.8e-3, mass=0.027, position_gain=16) == 0
    with pytest.raises(ValueError, match="speed_bound"):
        wind_term(speed_bound=-1.0, drag_coefficient=6.8e-3, mass=0.027, position_gain=16.0)
    with pytest.raises(ValueError, match="mass"):
        wind_term(speed_bound=1.0, drag_coefficient=6.8e-3, mass=0.0, position_gain=16.0)
    terms = derived_terms(
        position_bound=0.02, tracking=0.05, discretisation=0.0025, max_speed=1.0,
        age_bound=0.1, plan_period=0.05, simultaneous=False, wind=term,
    )  # fmt: skip
    assert terms.wind == term
