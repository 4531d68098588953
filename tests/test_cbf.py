"""The barrier-certificate filter on its own: pure numpy rollouts of its QP, no MuJoCo.

Every agent applies the controller's own filtered input (from an exact view of the others) for
one controller period, integrated exactly (constant acceleration, sampled finely in between); the
pairwise and obstacle barriers must stay non-negative, and every input must respect the limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.controllers import registry
from oavc.controllers.base import ControllerContext, NeighbourViews
from oavc.controllers.cbf import CBFController, CBFOptions, barrier_rows, filter_input, limit_rows

PERIOD, A_MAX, V_MAX = 0.05, 2.0, 1.0
D, R_O = 0.4, 0.15  # agent centre distance, obstacle margin
BOUNDS = (0.0, 0.0, 6.0, 6.0)
SUBSTEPS = 10


def _layout(rng: np.random.Generator, n: int, m: int):
    """Obstacles and agent starts at rest with some clearance (inside every barrier's safe set:
    at rest psi1 = alpha1 h > 0, as the high-order barrier's invariance needs)."""
    obstacles = np.column_stack([rng.uniform(1, 5, (m, 2)), rng.uniform(0.2, 0.5, m)])
    starts: list[np.ndarray] = []
    while len(starts) < n:
        p = rng.uniform(0.6, 5.4, 2)
        if all(np.linalg.norm(p - q) > D + 0.3 for q in starts) and all(
            np.linalg.norm(p - o[:2]) > o[2] + R_O + 0.3 for o in obstacles
        ):
            starts.append(p)
    return obstacles, np.array(starts), np.zeros((n, 2))


def _controller(n: int, obstacles: np.ndarray, **options) -> CBFController:
    context = ControllerContext(
        n_agents=n, max_speed=V_MAX, max_accel=A_MAX, n_halfplanes=4, period=PERIOD,
        obstacles=obstacles, bounds=BOUNDS, agent_margin=D / 2, obstacle_margin=R_O,
    )  # fmt: skip
    return CBFController(CBFOptions(**options), context)


def _clearances(p, obstacles):
    n = len(p)
    pair = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 1e9
    obstacle = np.linalg.norm(p[:, None] - obstacles[None, :, :2], axis=2) - obstacles[None, :, 2]
    lo = np.array(BOUNDS[:2]) + R_O
    hi = np.array(BOUNDS[2:]) - R_O
    wall = np.minimum(p - lo, hi - p)
    return (pair - D).min(), (obstacle - R_O).min(initial=np.inf), wall.min()


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 7),
    m=st.integers(0, 6),
    input_norm=st.sampled_from(["2", "inf"]),
)
def test_rollouts_keep_every_barrier_non_negative_and_inputs_within_limits(seed, n, m, input_norm):
    rng = np.random.default_rng(seed)
    obstacles, p, v = _layout(rng, n, m)
    controller = _controller(n, obstacles, input_norm=input_norm)
    goal = rng.uniform(0.3, 5.7, (n, 2))  # anywhere: inside obstacles, on top of each other
    worst = np.inf
    for tick in range(80):
        if tick % 30 == 29:
            goal = rng.uniform(0.3, 5.7, (n, 2))
        a, _ = controller.accelerations(p, v, goal)
        norms = np.linalg.norm(a, axis=1)
        assert norms.max() <= A_MAX + 1e-9
        if input_norm == "inf":
            assert np.abs(a).max() <= A_MAX / math.sqrt(2) + 1e-9
        assert np.linalg.norm(v + PERIOD * a, axis=1).max() <= V_MAX + 1e-9
        dt = PERIOD / SUBSTEPS
        for _ in range(SUBSTEPS):
            p, v = p + dt * v + 0.5 * dt**2 * a, v + dt * a
            worst = min(worst, *_clearances(p, obstacles))
    # sampled, not continuous: the barriers hold at the samples up to the sampling error,
    # which stays far below the discretisation margin the loop adds (a_max T^2 / 8 = 0.6 mm)
    assert worst >= -controller.discretisation_margin, worst


def test_pairwise_rows_are_the_high_order_barrier_and_split_between_the_pair():
    p_i, v_i = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    p_j, v_j = np.array([1.0, 0.0]), np.array([-1.0, 0.0])
    G, g = barrier_rows(p_i, v_i, p_j[None], v_j[None], 0.5, 2.0, 3.0)
    h, hdot = 1.0 - 0.25, 2 * (-1.0) * 2.0
    np.testing.assert_allclose(G, [[-2.0, 0.0]])
    np.testing.assert_allclose(g, [0.5 * (-2 * 4.0 - 5.0 * hdot - 6.0 * h)])
    # the two agents' halves add up to the pair's constraint on a_i - a_j
    G_j, g_j = barrier_rows(p_j, v_j, p_i[None], v_i[None], 0.5, 2.0, 3.0)
    np.testing.assert_allclose(G_j, -G)
    np.testing.assert_allclose(g + g_j, -2 * 4.0 - 5.0 * hdot - 6.0 * h)


def test_infeasible_certificates_fly_the_relaxed_qp_and_are_counted_as_failed():
    # two agents 1 cm apart, D = 0.4 m: getting out within one barrier's rate needs more than
    # a_max (2 dp . a >= -alpha1 alpha2 h / 2 with |dp| = 0.01: a >= 4 m/s^2)
    controller = _controller(2, np.zeros((0, 3)))
    p = np.array([[2.0, 3.0], [2.01, 3.0]])
    step = controller.solve(0.0, p, np.zeros((2, 2)), goal=p.copy())
    assert [s.value for s in step.status] == ["failed"] * 2
    assert step.fallbacks == 2 and not step.ok.any()
    # the relaxed answers push apart as hard as the limits allow, along the line of the pair
    np.testing.assert_allclose(step.plan.accel[:, 0, 1], 0.0, atol=1e-6)
    assert step.plan.accel[0, 0, 0] < -1.8 and step.plan.accel[1, 0, 0] > 1.8
    assert np.abs(step.plan.velocity[:, -1]).max() == 0.0  # every plan ends at rest
    # an agent deep inside an obstacle's margin: radially out, also counted
    alone = _controller(1, np.array([[3.0, 3.0, 1.0]]))
    step = alone.solve(0.0, np.array([[3.0, 2.9]]), np.zeros((1, 2)), goal=np.array([[3.0, 3.0]]))
    assert step.status[0].value == "failed" and step.fallbacks == 1
    assert abs(step.plan.accel[0, 0, 0]) < 1e-6 and step.plan.accel[0, 0, 1] < -1.9


def test_feasible_qp_returns_the_nominal_input_when_no_barrier_binds():
    L, lim = limit_rows(np.zeros(2), A_MAX, V_MAX, PERIOD, "2")
    nominal = np.array([0.3, -0.2])
    a, tier = filter_input(nominal, np.zeros((1, 2)), np.array([-1.0]), L, lim, 1e4)
    assert tier == 0
    np.testing.assert_allclose(a, nominal, atol=1e-9)


def test_each_agent_acts_on_its_own_view():
    controller = _controller(2, np.zeros((0, 3)))
    p = np.array([[2.0, 3.0], [4.0, 3.0]])
    v = np.zeros((2, 2))
    goal = np.array([[4.0, 3.0], [4.0, 3.0]])  # agent 0 wants to go where agent 1 is
    ideal = controller.accelerations(p, v, goal)[0]
    # agent 0 believes agent 1 is far away (a stale view): it is not held back by it
    views = NeighbourViews(np.stack([p, p]), np.zeros((2, 2, 2)))
    views.position[0, 1] = [5.9, 5.9]
    wrong = controller.accelerations(p, v, goal, views)[0]
    np.testing.assert_allclose(wrong[1], ideal[1])
    assert not np.allclose(wrong[0], ideal[0])


def test_registered_with_its_options_and_default_distances_from_the_context():
    context = ControllerContext(
        n_agents=3, max_speed=1.0, max_accel=2.0, n_halfplanes=4, period=0.05,
        obstacles=np.array([[1.0, 1.0, 0.3]]), bounds=BOUNDS, agent_margin=0.2,
        obstacle_margin=0.15,
    )  # fmt: skip
    controller = registry.make("cbf", {}, context)
    assert controller.name == "cbf" and not controller.cell_constrained and controller.wants_views
    assert controller.agent_distance == 0.4 and controller.obstacle_distance == 0.15
    assert controller.discretisation_margin == 2.0 * 0.05**2 / 8
    custom = registry.make("cbf", {"agent_distance": 0.5, "obstacle_distance": 0.2}, context)
    assert custom.agent_distance == 0.5 and custom.obstacle_distance == 0.2


def test_a_non_finite_view_is_refused_not_flown():
    controller = _controller(2, np.zeros((0, 3)))
    p = np.array([[2.0, 3.0], [4.0, 3.0]])
    views = NeighbourViews(np.stack([p, p]), np.zeros((2, 2, 2)))
    views.position[0, 1] = np.nan
    with pytest.raises(ValueError, match="views.position"):
        controller.solve(0.0, p, np.zeros((2, 2)), goal=p, views=views)
