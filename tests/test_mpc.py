"""Cell MPC and direct controller: answers, safety properties, fallbacks, exact references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from oavc.controllers.base import Plan, SolveStatus
from oavc.controllers.direct import DirectController
from oavc.controllers.mpc import CellMPC, MPCConfig
from oavc.controllers.mpc_daqp import solve_cold
from oavc.controllers.mpc_model import limits_from_vehicle, rollout
from oavc.controllers.mpc_qp import build_condensed_qp, build_sparse_qp
from oavc.controllers.mpc_verify import halfplanes_from_vertices, normalize_cells

CONFIG = MPCConfig()
SQUARE_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def random_cell(rng: np.random.Generator, center: np.ndarray, n_rows: int):
    """A random bounded convex cell containing ``center`` with clearance >= 0.3 m."""
    angles = rng.uniform(0, 2 * np.pi, n_rows - 4)
    normals = np.vstack([SQUARE_A, np.column_stack([np.cos(angles), np.sin(angles)])])
    scale = rng.uniform(0.5, 3.0, n_rows)[:, None]  # rows need not be unit
    offsets = normals @ center + rng.uniform(0.3, 2.0, n_rows)
    return normals * scale, offsets * scale[:, 0]


def random_problem(rng: np.random.Generator):
    """(x0, A (16, 2) unit, b, goal, a_prev) with a feasible braking plan."""
    center = rng.uniform(-2, 2, 2)
    n_rows = int(rng.integers(4, 17))
    cell_a, cell_b = random_cell(rng, center, n_rows)
    unit_a, unit_b, valid = normalize_cells(cell_a[None], cell_b[None], CONFIG.n_halfplanes)
    assert valid.all()
    speed = rng.uniform(0, 0.6)
    heading = rng.uniform(0, 2 * np.pi)
    x0 = np.r_[center, speed * np.cos(heading), speed * np.sin(heading)]
    goal = center + rng.uniform(-3, 3, 2)  # inside and outside the cell
    a_prev = rng.uniform(-1, 1, 2)
    return x0, unit_a[0], unit_b[0], goal, a_prev


def check_plan_independently(plan: Plan, cell_a, cell_b, config=CONFIG, agents=None):
    """Cell, terminal rest and the TRUE disc limits, from the plan's accelerations alone."""
    agents = np.arange(plan.accel.shape[0]) if agents is None else agents
    positions, velocities = rollout(plan.position[:, 0], plan.velocity[:, 0], plan.accel, plan.dt)
    np.testing.assert_allclose(positions, plan.position, atol=1e-9)
    for i in agents:
        rows = np.linalg.norm(cell_a[i], axis=1) > 0  # padding rows 0.p <= 1 hold trivially
        norms = np.linalg.norm(cell_a[i][rows], axis=1)
        slack = (positions[i, 1:] @ cell_a[i][rows].T - cell_b[i][rows]) / norms
        assert slack.max() <= 1e-6
        assert np.linalg.norm(velocities[i, -1]) <= 1e-6
        assert np.linalg.norm(velocities[i], axis=1).max() <= config.max_speed + 1e-6
        assert np.linalg.norm(plan.accel[i], axis=1).max() <= config.max_accel + 1e-6


def test_daqp_matches_ipopt_on_random_feasible_problems():
    rng = np.random.default_rng(1)
    dense = build_condensed_qp(CONFIG, "daqp")
    reference = build_sparse_qp(CONFIG, "ipopt")
    zero_guess = np.zeros(2 * CONFIG.horizon)
    worst_first, worst_plan, touching = 0.0, 0.0, 0
    for _ in range(40):
        args = (*random_problem(rng), zero_guess)
        u_dense = np.asarray(dense(*args)).ravel()
        u_ref = np.asarray(reference(*args)).ravel()
        worst_first = max(worst_first, np.abs(u_dense[:2] - u_ref[:2]).max())
        worst_plan = max(worst_plan, np.abs(u_dense - u_ref).max())
        x0, unit_a, unit_b = args[0], args[1], args[2]
        positions, _ = rollout(x0[None, :2], x0[None, 2:], u_dense.reshape(1, -1, 2), CONFIG.dt)
        touching += (positions[0, 1:] @ unit_a.T - unit_b).max() > -1e-6
    assert worst_first < 1e-4
    assert worst_plan < 1e-4
    assert touching >= 10  # the cell constraints were active in many of the problems


def test_direct_daqp_matches_ipopt_and_the_casadi_path_on_random_feasible_problems():
    # the default path (numpy rows, H factored once, daqp called directly) solves the same QP
    rng = np.random.default_rng(11)
    casadi_daqp = build_condensed_qp(CONFIG, "daqp")
    reference = build_sparse_qp(CONFIG, "ipopt")
    zero_guess = np.zeros(2 * CONFIG.horizon)
    worst_first, worst_plan, worst_casadi, touching = 0.0, 0.0, 0.0, 0
    for _ in range(40):
        problem = random_problem(rng)
        u_direct = solve_cold(CONFIG, *problem).ravel()
        u_ref = np.asarray(reference(*problem, zero_guess)).ravel()
        u_casadi = np.asarray(casadi_daqp(*problem, zero_guess)).ravel()
        worst_first = max(worst_first, np.abs(u_direct[:2] - u_ref[:2]).max())
        worst_plan = max(worst_plan, np.abs(u_direct - u_ref).max())
        worst_casadi = max(worst_casadi, np.abs(u_direct - u_casadi).max())
        x0, unit_a, unit_b = problem[:3]
        positions, _ = rollout(x0[None, :2], x0[None, 2:], u_direct.reshape(1, -1, 2), CONFIG.dt)
        touching += (positions[0, 1:] @ unit_a.T - unit_b).max() > -1e-6
    assert worst_first < 1e-4 and worst_plan < 1e-4
    assert worst_casadi < 1e-8  # same problem, same solver: equal to round-off
    assert touching >= 10


def closed_loop_plans(config: MPCConfig, ticks: int = 60, n_agents: int = 6):
    """Plans of a closed loop of crowding agents in shrinking square cells (warm starts matter)."""
    rng = np.random.default_rng(12)
    position = rng.uniform(-2.0, 2.0, (n_agents, 2))
    velocity = np.zeros((n_agents, 2))
    mpc, steps = CellMPC(config, n_agents), []
    for tick in range(ticks):
        t = 0.05 * tick
        half = 0.8 + 0.3 * np.cos(0.5 * t)  # a square cell around each agent, breathing
        x, y = position.T
        cell_b = np.column_stack([x + half, half - x, y + half, half - y])
        goal = np.array([[2.0 * np.cos(t), 2.0 * np.sin(t)]]).repeat(n_agents, 0)
        step = mpc.solve(t, position, velocity, np.tile(SQUARE_A, (n_agents, 1, 1)), cell_b, goal)
        steps.append(step)
        position, velocity, _ = step.plan.reference(t + 0.05)
    return mpc, steps


def test_direct_path_equals_casadi_path_in_closed_loop_and_is_deterministic():
    direct, direct_steps = closed_loop_plans(CONFIG)
    _, casadi_steps = closed_loop_plans(MPCConfig(solver="casadi-daqp"))
    _, again = closed_loop_plans(CONFIG)
    assert direct.total_solves == 360 and direct.total_fallbacks == 0
    assert direct._direct_qp.iterations < 5 * direct._direct_qp.solves  # warm starts worked
    for ours, theirs, repeat in zip(direct_steps, casadi_steps, again, strict=True):
        assert ours.status == theirs.status
        np.testing.assert_allclose(ours.plan.accel, theirs.plan.accel, atol=1e-8)
        assert ours.plan.accel.tobytes() == repeat.plan.accel.tobytes()  # same run, same bytes
        assert ours.plan.position.tobytes() == repeat.plan.position.tobytes()


def test_qpoases_dense_agrees_with_daqp():
    rng = np.random.default_rng(2)
    dense = build_condensed_qp(CONFIG, "daqp")
    other = build_condensed_qp(CONFIG, "qpoases")
    for _ in range(10):
        args = (*random_problem(rng), np.zeros(2 * CONFIG.horizon))
        np.testing.assert_allclose(np.asarray(dense(*args)), np.asarray(other(*args)), atol=1e-4)


def batch_of_random_problems(rng, n_agents):
    problems = [random_problem(rng) for _ in range(n_agents)]
    x0, unit_a, unit_b, goal, _ = (np.array(column) for column in zip(*problems, strict=True))
    return x0[:, :2], x0[:, 2:], unit_a, unit_b, goal


def test_batched_plans_inside_cell_at_rest_and_within_limits():
    rng = np.random.default_rng(3)
    n_agents = 12
    position, velocity, cell_a, cell_b, goal = batch_of_random_problems(rng, n_agents)
    mpc = CellMPC(CONFIG, n_agents)
    step = mpc.solve(0.0, position, velocity, cell_a, cell_b, goal)
    assert step.ok.all() and step.fallbacks == 0 and step.status == [SolveStatus.OK] * n_agents
    check_plan_independently(step.plan, cell_a, cell_b)
    np.testing.assert_allclose(step.plan.position[:, 0], position)


def test_map_and_loop_batching_and_the_direct_path_give_the_same_plans():
    rng = np.random.default_rng(4)
    problem = batch_of_random_problems(rng, 5)
    configs = [MPCConfig(solver="casadi-daqp", batching=mode) for mode in ("map", "loop")]
    steps = [CellMPC(config, 5).solve(0.0, *problem) for config in [*configs, CONFIG]]
    np.testing.assert_allclose(steps[0].plan.accel, steps[1].plan.accel, atol=1e-9)
    np.testing.assert_allclose(steps[0].plan.accel, steps[2].plan.accel, atol=1e-9)


def tiny_cell_problem():
    """Agent at the origin moving at 1 m/s toward a wall 2 cm away: no way to stop inside."""
    cell_b = np.array([[0.02, 0.02, 0.02, 0.02]])
    return np.zeros((1, 2)), np.array([[1.0, 0.0]]), SQUARE_A[None], cell_b


def test_infeasible_solve_falls_back_to_previous_plan():
    mpc = CellMPC(CONFIG, 1)
    big_b = np.full((1, 4), 2.0)
    first = mpc.solve(0.0, np.zeros((1, 2)), np.zeros((1, 2)), SQUARE_A[None], big_b, [[1.5, 0.5]])
    assert first.ok.all()
    t = 0.13  # not on the previous plan's grid
    expected = first.plan.reference(t)
    position, velocity, cell_a, cell_b = tiny_cell_problem()
    step = mpc.solve(t, position, velocity, cell_a, cell_b, [[0.0, 0.0]])
    assert not step.ok[0] and step.status == [SolveStatus.FAILED] and step.fallbacks == 1
    assert mpc.total_fallbacks == 1 and mpc.total_solves == 2
    for got, want in zip(step.plan.reference(t), expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    for later in np.linspace(t, t + 3.0, 50):  # the continuation is the previous plan
        for got, want in zip(step.plan.reference(later), first.plan.reference(later), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-9)
    check_plan_independently(step.plan, SQUARE_A[None], big_b)  # previous cell, ends at rest
    again = mpc.solve(t + 0.02, position, velocity, cell_a, cell_b, [[0.0, 0.0]])
    assert again.fallbacks == 1 and mpc.total_fallbacks == 2


def test_first_call_infeasible_brakes_to_rest():
    mpc = CellMPC(CONFIG, 1)
    position, velocity, cell_a, cell_b = tiny_cell_problem()
    step = mpc.solve(0.0, position, velocity, cell_a, cell_b, [[0.0, 0.0]])
    assert not step.ok[0] and step.fallbacks == 1
    plan = step.plan
    assert np.linalg.norm(plan.velocity[0, -1]) < 1e-12
    decel = np.linalg.norm(plan.accel[0], axis=1)
    assert decel.max() <= CONFIG.max_accel + 1e-12
    assert decel[0] == pytest.approx(CONFIG.max_accel * math.cos(math.pi / 8))
    assert (plan.accel[0, :, 1] == 0).all() and (plan.accel[0, :, 0] <= 0).all()


def test_empty_cell_and_inactive_agents_fall_back():
    mpc = CellMPC(CONFIG, 3)
    cell_a = np.tile(SQUARE_A, (3, 1, 1))
    cell_b = np.ones((3, 4))
    cell_a[1] = 0.0
    cell_b[1, 0] = -1.0  # 0.p <= -1: empty
    active = np.array([True, True, False])
    step = mpc.solve(
        0.0, np.zeros((3, 2)), np.zeros((3, 2)), cell_a, cell_b, np.ones((3, 2)), active
    )
    assert step.status == [SolveStatus.OK, SolveStatus.INVALID_CELL, SolveStatus.INACTIVE]
    assert step.ok.tolist() == [True, False, False] and step.fallbacks == 1
    np.testing.assert_allclose(step.plan.velocity[1:], 0.0)  # at rest: braking from rest


def test_plan_reference_is_exact_continuous_and_ends_at_rest():
    rng = np.random.default_rng(5)
    n_agents = 4
    position, velocity, cell_a, cell_b, goal = batch_of_random_problems(rng, n_agents)
    mpc = CellMPC(CONFIG, n_agents)
    plan = mpc.solve(1.0, position, velocity, cell_a, cell_b, goal).plan
    # integrate a(t) from the reference with a fine explicit scheme (exact for piecewise constant a)
    fine_dt = 1e-3
    p, v = position.copy(), velocity.copy()
    for step in range(int(round(CONFIG.horizon * CONFIG.dt / fine_dt))):
        _, _, a = plan.reference(1.0 + (step + 0.5) * fine_dt)
        p, v = p + fine_dt * v + 0.5 * fine_dt**2 * a, v + fine_dt * a
        if (step + 1) % 37 == 0:
            ref_p, ref_v, _ = plan.reference(1.0 + (step + 1) * fine_dt)
            np.testing.assert_allclose(ref_p, p, atol=1e-9)
            np.testing.assert_allclose(ref_v, v, atol=1e-9)
    for k in range(1, CONFIG.horizon + 1):  # continuous across grid times
        before, after = (
            plan.reference(1.0 + k * CONFIG.dt - 1e-7),
            plan.reference(1.0 + k * CONFIG.dt + 1e-7),
        )
        np.testing.assert_allclose(before[0], after[0], atol=1e-6)
        np.testing.assert_allclose(before[1], after[1], atol=1e-5)
    end_p, end_v, end_a = plan.reference(10.0)
    np.testing.assert_allclose(end_p, plan.position[:, -1])
    assert not end_v.any() and not end_a.any()
    with pytest.raises(ValueError):
        plan.reference(0.5)


def test_padding_and_row_scaling_do_not_change_the_answer_and_too_many_rows_raise():
    rng = np.random.default_rng(6)
    position, velocity, cell_a, cell_b, goal = batch_of_random_problems(rng, 2)
    mpc = CellMPC(CONFIG, 2)
    base_a, base_b = cell_a[:, :6], cell_b[:, :6]
    plain = mpc.solve(0.0, position, velocity, base_a, base_b, goal).plan.accel
    padded_a = np.concatenate([3.0 * base_a, np.zeros((2, 5, 2))], axis=1)
    padded_b = np.concatenate([3.0 * base_b, np.full((2, 5), 7.0)], axis=1)
    fresh = CellMPC(CONFIG, 2)
    padded = fresh.solve(0.0, position, velocity, padded_a, padded_b, goal).plan.accel
    np.testing.assert_allclose(plain, padded, atol=1e-9)
    full = build_condensed_qp(mpc.nominal)  # all 16 rows (the controller used its 8-row variant)
    unit_a, unit_b, _ = normalize_cells(base_a, base_b, CONFIG.n_halfplanes)
    for i in range(2):
        state = np.r_[position[i], velocity[i]]
        u = full(state, unit_a[i], unit_b[i], goal[i], np.zeros(2), np.zeros(2 * CONFIG.horizon))
        np.testing.assert_allclose(np.asarray(u).reshape(-1, 2), plain[i], atol=1e-9)
    many_a = np.concatenate([base_a, base_a, np.zeros((2, 2, 2))], axis=1)  # 12 rows: 16 variant
    many_b = np.concatenate([base_b, base_b + 1.0, np.ones((2, 2))], axis=1)
    repeated = CellMPC(CONFIG, 2).solve(0.0, position, velocity, many_a, many_b, goal).plan.accel
    np.testing.assert_allclose(plain, repeated, atol=1e-7)
    with pytest.raises(ValueError, match="half-planes"):
        mpc.solve(0.0, position, velocity, np.zeros((2, 17, 2)), np.ones((2, 17)), goal)


def test_bad_inputs_raise_value_error():
    mpc = CellMPC(CONFIG, 2)
    good = dict(position=np.zeros((2, 2)), velocity=np.zeros((2, 2)), goal=np.ones((2, 2)))
    cells = (np.tile(SQUARE_A, (2, 1, 1)), np.ones((2, 4)))
    with pytest.raises(ValueError, match="position"):
        mpc.solve(0.0, np.zeros((3, 2)), good["velocity"], *cells, good["goal"])
    with pytest.raises(ValueError, match="non-finite"):
        mpc.solve(0.0, good["position"], np.full((2, 2), np.nan), *cells, good["goal"])
    with pytest.raises(ValueError, match="A must be"):
        mpc.solve(
            0.0, good["position"], good["velocity"], np.ones((2, 4)), np.ones((2, 4)), good["goal"]
        )
    with pytest.raises(ValueError):
        MPCConfig(horizon=1)
    with pytest.raises(ValueError):
        MPCConfig(solver="fatrop")
    with pytest.raises(ValueError):
        MPCConfig(accel_weight=0.0)


def simulate_closed_loop(mpc: CellMPC, position, cell_a, cell_b, goal, duration, tick=0.02):
    """Exact double-integrator closed loop along the plan references; returns the trajectory."""
    velocity = np.zeros_like(position)
    trajectory = [position]
    t = 0.0
    for _ in range(int(round(duration / tick))):
        step = mpc.solve(t, position, velocity, cell_a, cell_b, goal)
        for sub in np.linspace(t, t + tick, 5)[1:]:  # between ticks too
            trajectory.append(step.plan.reference(sub)[0])
        t += tick
        position, velocity, _ = step.plan.reference(t)
    return np.array(trajectory), velocity


def test_closed_loop_converges_to_goal_or_closest_point_and_never_leaves_the_cell():
    pentagon_angles = np.arange(5) * 2 * np.pi / 5
    pentagon_a = np.column_stack([np.cos(pentagon_angles), np.sin(pentagon_angles)])
    cell_a = np.stack([pentagon_a, SQUARE_A[[0, 1, 2, 3, 0]]])
    cell_b = np.stack([np.full(5, 1.0), np.array([1.0, 1.0, 1.0, 1.0, 1.0])])
    goal = np.array([[0.5, -0.3], [3.0, 0.5]])  # inside the pentagon; outside the square
    start = np.array([[-0.6, 0.4], [-0.8, -0.8]])
    mpc = CellMPC(CONFIG, 2)
    trajectory, final_velocity = simulate_closed_loop(mpc, start, cell_a, cell_b, goal, 8.0)
    # Grid points of every plan are inside (verified); between them a constant-acceleration arc
    # bulges at most a_max dt^2 / 8 beyond its chord (DESIGN: part of the cell margin).
    bulge = CONFIG.max_accel * CONFIG.dt**2 / 8
    for i in range(2):
        assert (trajectory[:, i] @ cell_a[i].T - cell_b[i]).max() <= bulge
    np.testing.assert_allclose(trajectory[-1, 0], goal[0], atol=1e-3)
    np.testing.assert_allclose(trajectory[-1, 1], [1.0, 0.5], atol=1e-3)
    assert np.abs(final_velocity).max() < 1e-3
    assert mpc.total_fallbacks == 0


def test_limits_from_vehicle():
    # Crazyflie-like: 4 x 0.15 N, 27 g, 30 degree tilt -> tilt-limited
    a_max = limits_from_vehicle(0.15, 0.027, 9.81, math.radians(30.0), safety_factor=1.0)
    assert a_max == pytest.approx(9.81 * math.tan(math.radians(30.0)))
    # weak motors -> thrust-limited: sqrt((4 f / m)^2 - g^2)
    a_weak = limits_from_vehicle(0.075, 0.027, 9.81, math.radians(60.0), safety_factor=0.5)
    assert a_weak == pytest.approx(0.5 * math.sqrt((4 * 0.075 / 0.027) ** 2 - 9.81**2))
    with pytest.raises(ValueError, match="hover"):
        limits_from_vehicle(0.05, 0.027, 9.81, 0.5)
    with pytest.raises(ValueError):
        limits_from_vehicle(0.15, 0.027, 9.81, 2.0)


def test_direct_controller_follows_the_paper_law_clipped():
    controller = DirectController(gain=1.0, max_speed=0.5, max_accel=2.0, hold=0.1)
    position = np.array([[0.0, 0.0], [1.0, 1.0]])
    goal = np.array([[0.2, 0.0], [5.0, 1.0]])
    step = controller.solve(2.0, position, np.zeros((2, 2)), None, None, goal)
    assert step.ok.all() and step.fallbacks == 0
    p, v, a = step.plan.reference(2.05)
    np.testing.assert_allclose(v, [[0.2, 0.0], [0.5, 0.0]])
    np.testing.assert_allclose(p, position + 0.05 * v)
    assert not a.any()
    rest_p, rest_v, _ = step.plan.reference(2.5)
    np.testing.assert_allclose(rest_p, position + 0.1 * v)
    assert not rest_v.any()
    with pytest.raises(ValueError):
        DirectController(gain=0.0, max_speed=1.0, max_accel=2.0)


def test_halfplanes_from_vertices_describe_the_polygon():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])  # counter-clockwise
    cell_a, cell_b = halfplanes_from_vertices([square, np.zeros((0, 2))], 16)
    inside, outside = np.array([1.0, 0.5]), np.array([2.1, 0.5])
    assert (cell_a[0] @ inside <= cell_b[0]).all()
    assert not (cell_a[0] @ outside <= cell_b[0]).all()
    np.testing.assert_allclose(cell_a[0] @ square.T - cell_b[0][:, None] <= 1e-12, True)
    _, _, valid = normalize_cells(cell_a, cell_b, 16)
    assert valid.tolist() == [True, False]
    with pytest.raises(ValueError, match="edges"):
        halfplanes_from_vertices([square], 3)


def test_start_outside_the_cell_recovers_within_the_funnel_and_matches_ipopt():
    config = MPCConfig(recovery_steps=5)
    cell_a, cell_b = SQUARE_A[None], np.ones((1, 4))
    position, velocity = np.array([[1.02, 0.3]]), np.array([[0.05, 0.2]])  # 2 cm out, moving out
    goal = np.array([[2.0, 0.0]])
    strict = CellMPC(MPCConfig(recovery_steps=0), 1)
    assert strict.solve(0.0, position, velocity, cell_a, cell_b, goal).status == [
        SolveStatus.FAILED
    ]
    step = CellMPC(config, 1).solve(0.0, position, velocity, cell_a, cell_b, goal)
    assert step.ok.all()
    x_out = step.plan.position[0, 1:, 0] - 1.0
    allowed = 0.02 * np.maximum(0.0, 1 - np.arange(config.horizon) / config.recovery_steps)
    assert (x_out <= allowed + 1e-6).all()
    assert (x_out[config.recovery_steps :] <= 1e-6).all()  # inside from step R + 1 on
    assert x_out.max() > 1e-3  # the relaxation was needed
    unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, config.n_halfplanes)
    args = (np.r_[position[0], velocity[0]], unit_a[0], unit_b[0], goal[0], np.zeros(2))
    guess = np.zeros(2 * config.horizon)
    nominal = CellMPC(config, 1).nominal  # the tier that solved it
    u_dense = np.asarray(build_condensed_qp(nominal)(*args, guess)).ravel()
    u_ref = np.asarray(build_sparse_qp(nominal, "ipopt")(*args, guess)).ravel()
    np.testing.assert_allclose(u_dense, u_ref, atol=1e-4)
    np.testing.assert_allclose(u_dense, step.plan.accel[0].ravel(), atol=1e-9)


def test_emergency_tier_uses_the_acceleration_reserve_before_falling_back():
    cell_a, goal = SQUARE_A[None], np.array([[3.0, 0.0]])
    velocity = np.array([[0.92, 0.0]])  # toward a wall 0.26 m ahead: too close at 0.8 a_max
    near_b = np.array([[0.26, 1.0, 1.0, 1.0]])
    mpc = CellMPC(CONFIG, 1)
    step = mpc.solve(0.0, np.zeros((1, 2)), velocity, cell_a, near_b, goal)
    assert step.status == [SolveStatus.EMERGENCY] and step.ok.all() and step.fallbacks == 0
    assert step.emergency == 1 and mpc.total_emergency == 1
    check_plan_independently(step.plan, cell_a, near_b)
    peak = np.linalg.norm(step.plan.accel[0], axis=1).max()
    assert peak > CONFIG.nominal_accel_fraction * CONFIG.max_accel  # the reserve was needed
    closer_b = np.array([[0.15, 1.0, 1.0, 1.0]])  # impossible even at a_max
    again = mpc.solve(0.02, np.zeros((1, 2)), velocity, cell_a, closer_b, goal)
    assert again.status == [SolveStatus.FAILED] and again.fallbacks == 1


def test_speed_above_the_limit_is_brought_down_instead_of_failing():
    velocity = np.array([[1.3, 0.0]])  # tracking error: 0.38 m/s above the octagon facet
    step = CellMPC(CONFIG, 1).solve(
        0.0, np.zeros((1, 2)), velocity, SQUARE_A[None], np.full((1, 4), 3.0), [[2.0, 0.0]]
    )
    assert step.ok.all()
    speeds = np.linalg.norm(step.plan.velocity[0], axis=1)
    assert speeds[1] < 1.3 and (speeds[4:] <= CONFIG.max_speed + 1e-6).all()  # from step R + 1
    args = (
        np.r_[0.0, 0.0, 1.3, 0.0],
        *normalize_cells(SQUARE_A[None], np.full((1, 4), 3.0), 16)[:2],
    )
    args = (args[0], args[1][0], args[2][0], np.array([2.0, 0.0]), np.zeros(2), np.zeros(40))
    u_dense = np.asarray(build_condensed_qp(CONFIG)(*args)).ravel()
    u_ref = np.asarray(build_sparse_qp(CONFIG, "ipopt")(*args)).ravel()
    np.testing.assert_allclose(u_dense, u_ref, atol=1e-4)
