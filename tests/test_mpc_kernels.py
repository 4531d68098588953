"""The MPC's compiled passes (numba) against their numpy formulations, kept here as references.

`rollout`, `normalize_cells` and the bounds of `LeastDistanceQP.data` must give the numpy
formulation's numbers bit for bit (same operations in the same order); `verify_plans` must give
the same verdicts (it sums its dot products in its own order), including at the tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest

from oavc.controllers.mpc import CellMPC, MPCConfig
from oavc.controllers.mpc_daqp import LeastDistanceQP
from oavc.controllers.mpc_model import octagon_rows, recovery_profile, rollout
from oavc.controllers.mpc_verify import VERIFY_TOL, all_finite, normalize_cells, verify_plans
from oavc.validation import pad_halfplanes

CONFIG = MPCConfig()


# ---- numpy formulations (the code the kernels replaced) ----------------------------------------


def rollout_numpy(position, velocity, accel, dt):
    velocities = velocity[:, None, :] + dt * np.concatenate(
        [np.zeros_like(accel[:, :1]), np.cumsum(accel, axis=1)], axis=1
    )
    steps = dt * velocities[:, :-1] + 0.5 * dt**2 * accel
    positions = position[:, None, :] + np.concatenate(
        [np.zeros_like(accel[:, :1]), np.cumsum(steps, axis=1)], axis=1
    )
    return positions, velocities


def normalize_cells_numpy(cell_a, cell_b, n_rows):
    cell_a, cell_b = np.asarray(cell_a, dtype=float), np.asarray(cell_b, dtype=float)
    n_agents, n_given = cell_b.shape
    finite = np.isfinite(cell_a).all(axis=(1, 2)) & np.isfinite(cell_b).all(axis=1)
    if finite.all():
        a_clean, b_clean = cell_a, cell_b
    else:
        a_clean = np.where(np.isfinite(cell_a), cell_a, 0.0)
        b_clean = np.where(np.isfinite(cell_b), cell_b, 1.0)
    norms = np.sqrt(np.einsum("nkd,nkd->nk", a_clean, a_clean))
    zero_row = norms <= 1e-12
    valid = finite & ~(zero_row & (b_clean < 0)).any(axis=1)
    scale = np.where(zero_row, 1.0, norms)
    unit_rows = np.where(zero_row[..., None], 0.0, a_clean / scale[..., None])
    unit_offsets = np.where(zero_row, 1.0, b_clean / scale)
    if (zero_row[:, :-1] > zero_row[:, 1:]).any():
        order = np.argsort(zero_row, axis=1, kind="stable")
        rows = np.arange(n_agents)[:, None]
        unit_rows, unit_offsets = unit_rows[rows, order], unit_offsets[rows, order]
    unit_a, unit_b, too_many = pad_halfplanes(unit_rows, unit_offsets, n_rows)
    if too_many.any():
        raise ValueError(f"{n_given} cell half-planes given, the MPC was built for {n_rows}")
    return unit_a, unit_b, valid


@np.errstate(invalid="ignore")
def verify_plans_numpy(config, unit_a, unit_b, positions, velocities, accel, tol=VERIFY_TOL):
    normals_v, bound_v = octagon_rows(config.max_speed)
    normals_a, bound_a = octagon_rows(config.max_accel)
    recovery = recovery_profile(config)
    speed_recovery = recovery_profile(config, True)[:-1]
    rows_t = unit_a.transpose(0, 2, 1)
    excursion = np.maximum((positions[:, :1] @ rows_t)[:, 0] - unit_b, 0.0)
    allowed = recovery[None, :, None] * excursion[:, None, :]
    slack = positions[:, 1:] @ rows_t - unit_b[:, None, :]
    inside = (slack <= allowed + tol).all(axis=(1, 2))
    speed_excess = np.maximum(velocities[:, 0] @ normals_v.T - bound_v, 0.0)
    speed_allowed = speed_recovery[None, :, None] * speed_excess[:, None, :]
    speed_ok = (velocities[:, 1:-1] @ normals_v.T <= bound_v + speed_allowed + tol).all(axis=(1, 2))
    accel_ok = (accel @ normals_a.T <= bound_a + tol).all(axis=(1, 2))
    rest = np.linalg.norm(velocities[:, -1], axis=1) <= tol
    finite = np.isfinite(accel).all(axis=(1, 2)) & np.isfinite(positions).all(axis=(1, 2))
    return inside & speed_ok & accel_ok & rest & finite


def bounds_numpy(qp: LeastDistanceQP, state, unit_a, unit_b):
    """The bounds `LeastDistanceQP.data` wrote before its kernel: (upper, lower) copies."""
    upper, lower = qp.upper.copy(), qp.lower.copy()
    config, n_agents, n_steps = qp.config, qp.n_agents, qp.config.horizon
    p0, v0 = state[:, :2], state[:, 2:]
    used = unit_a.any(axis=2).sum(axis=1)
    used_rows = max(int(used.max(initial=0)), 1)
    cell_a, cell_b = unit_a[:, :used_rows], unit_b[:, :used_rows]
    cells = slice(qp._cell_start, qp._cell_start + used_rows * n_steps)
    a_p0 = (cell_a @ p0[:, :, None])[:, :, None, 0]
    a_v0 = (cell_a @ v0[:, :, None])[:, :, None, 0]
    offset = cell_b[:, :, None] - a_p0
    cell_upper = upper[:, cells].reshape(n_agents, used_rows, n_steps)
    np.multiply(a_v0, -qp._step_times[None, None, :], out=cell_upper)
    cell_upper += offset
    if config.recovery_steps:
        cell_upper += recovery_profile(config)[None, None, :] * np.maximum(-offset, 0.0)
    upper[:, cells] = cell_upper.reshape(n_agents, -1)
    n_speed = qp._speed_recovery.shape[0]
    speed_recovery = qp._speed_recovery[None, :, None]
    speed_now = (v0 @ qp._normals_v)[:, None, :]
    excess_hi = np.maximum(speed_now - qp._bound_v, 0.0)
    excess_lo = np.maximum(-speed_now - qp._bound_v, 0.0)
    speed_upper = speed_recovery * excess_hi
    speed_upper += qp._bound_v - speed_now
    speed_lower = speed_recovery * -excess_lo
    speed_lower -= qp._bound_v + speed_now
    upper[:, qp._speed] = speed_upper.reshape(n_agents, 4 * n_speed)
    lower[:, qp._speed] = speed_lower.reshape(n_agents, 4 * n_speed)
    upper[:, qp._rest] = -v0
    lower[:, qp._rest] = -v0
    return upper, lower


# ---- inputs ---------------------------------------------------------------------------------


def random_cells(rng, n_agents, n_given, zero_rows=0.2, non_finite=0.0):
    """Rows of any scale, some zero (padding or empty cells), optionally non-finite entries."""
    cell_a = rng.normal(size=(n_agents, n_given, 2)) * rng.uniform(0.01, 10, (n_agents, n_given, 1))
    cell_b = rng.normal(size=(n_agents, n_given)) * 3
    zero = rng.random((n_agents, n_given)) < zero_rows
    cell_a[zero] = 0.0
    cell_a[rng.random((n_agents, n_given)) < 0.05] = [-0.0, 1e-13]  # below the zero-row norm
    if non_finite:
        bad = rng.random(cell_a.shape) < non_finite
        cell_a[bad] = rng.choice([np.nan, np.inf, -np.inf], size=int(bad.sum()))
        bad_b = rng.random(cell_b.shape) < non_finite
        cell_b[bad_b] = rng.choice([np.nan, np.inf, -np.inf], size=int(bad_b.sum()))
    return cell_a, cell_b


# ---- tests ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n_steps", [1, 2, 20])
def test_rollout_matches_numpy_bit_for_bit(n_steps):
    rng = np.random.default_rng(n_steps)
    for scale in (1e-3, 1.0, 1e3):
        position = rng.normal(size=(7, 2)) * scale
        velocity = rng.normal(size=(7, 2)) * scale
        accel = rng.normal(size=(7, n_steps, 2)) * scale
        accel[0] = -0.0  # signed zeros: the first partial sum is the term itself
        velocity[1] = -0.0
        position[1] = -0.0
        for dt in (0.1, 0.05, 0.3):
            got = rollout(position, velocity, accel, dt)
            expected = rollout_numpy(position, velocity, accel, dt)
            for g, e in zip(got, expected, strict=True):
                assert g.tobytes() == e.tobytes()


def test_rollout_takes_views():
    rng = np.random.default_rng(0)
    state = rng.normal(size=(5, 4))
    accel = rng.normal(size=(20, 5, 2)).transpose(1, 0, 2)  # not C-contiguous
    got = rollout(state[:, :2], state[:, 2:], accel, 0.1)
    expected = rollout_numpy(state[:, :2], state[:, 2:], accel, 0.1)
    assert all(np.array_equal(g, e) for g, e in zip(got, expected, strict=True))
    with pytest.raises(ValueError, match="velocity must have shape"):
        rollout(state[:, :2], state[0, 2:], accel, 0.1)


@pytest.mark.parametrize(("n_given", "non_finite"), [(1, 0.0), (6, 0.0), (16, 0.0), (9, 0.05)])
def test_normalize_cells_matches_numpy_bit_for_bit(n_given, non_finite):
    rng = np.random.default_rng(n_given)
    for _ in range(50):
        cell_a, cell_b = random_cells(rng, 8, n_given, non_finite=non_finite)
        got = normalize_cells(cell_a, cell_b, 16)
        expected = normalize_cells_numpy(cell_a, cell_b, 16)
        for g, e in zip(got, expected, strict=True):
            assert g.dtype == e.dtype and g.shape == e.shape
            assert g.tobytes() == e.tobytes()


def test_normalize_cells_refuses_the_same_inputs():
    with pytest.raises(ValueError, match="17 cell half-planes given"):
        normalize_cells(np.ones((2, 17, 2)), np.ones((2, 17)), 16)
    with pytest.raises(ValueError, match="17 cell half-planes given"):
        normalize_cells_numpy(np.ones((2, 17, 2)), np.ones((2, 17)), 16)
    with pytest.raises(ValueError, match="must be"):
        normalize_cells(np.ones((2, 3)), np.ones((2, 3)), 16)


def plans_near_the_limits(rng, config, n_agents):
    """Plans from the MPC's own answers, perturbed so that some cross each check by little."""
    mpc = CellMPC(config, n_agents)
    position = rng.uniform(-1, 1, (n_agents, 2))
    velocity = rng.uniform(-0.6, 0.6, (n_agents, 2))
    box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    cell_a = np.repeat(box[None], n_agents, axis=0)
    cell_b = np.abs(position[:, [0, 0, 1, 1]]) * 0 + 1.2 + rng.uniform(0, 0.3, (n_agents, 4))
    goal = rng.uniform(-4, 4, (n_agents, 2))
    step = mpc.solve(0.0, position, velocity, cell_a, cell_b, goal)
    unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, config.n_halfplanes)
    return step.plan, unit_a, unit_b


@pytest.mark.parametrize("recovery_steps", [0, 4])
def test_verify_plans_gives_the_numpy_verdicts(recovery_steps):
    config = MPCConfig(recovery_steps=recovery_steps)
    rng = np.random.default_rng(recovery_steps)
    verdicts = []
    for _ in range(20):
        plan, unit_a, unit_b = plans_near_the_limits(rng, config, 12)
        accel = (
            plan.accel
            + rng.normal(size=plan.accel.shape) * rng.choice([0, 1e-7, 1e-3], 12)[:, None, None]
        )
        start = plan.position[:, 0] + rng.normal(size=(12, 2)) * 0.2  # some starts outside
        velocity = plan.velocity[:, 0] * rng.choice([1.0, 1.3], 12)[:, None]  # some too fast
        positions, velocities = rollout(start, velocity, accel, config.dt)
        accel[0, 3, 0] = np.nan
        positions[1, 5, 1] = np.inf
        unit_a, unit_b = unit_a.copy(), unit_b.copy()  # zero rows with b < 0 (within tol or not)
        unit_b[2, 6], unit_b[3, 7], unit_b[4, 15] = -0.5 * VERIFY_TOL, -2 * VERIFY_TOL, -1.0
        got = verify_plans(config, unit_a, unit_b, positions, velocities, accel)
        expected = verify_plans_numpy(config, unit_a, unit_b, positions, velocities, accel)
        np.testing.assert_array_equal(got, expected)
        verdicts.append(got)
    verdicts = np.concatenate(verdicts)
    assert 0.1 < verdicts.mean() < 0.9  # both verdicts are exercised


def test_verify_plans_at_the_tolerance():
    """A plan that meets a cell row, a speed facet, an acceleration facet or the rest exactly at
    the tolerance passes; a little more fails, in both formulations."""
    config = MPCConfig()
    n_steps = config.horizon
    normals_a, bound_a = octagon_rows(config.max_accel)
    unit_a, unit_b, _ = normalize_cells(np.array([[[1.0, 0.0]]]), np.array([[0.5]]), 16)
    for excess in (0.0, 0.5 * VERIFY_TOL, 2 * VERIFY_TOL):
        accel = np.zeros((1, n_steps, 2))
        accel[0, 0, 0] = bound_a + excess  # acceleration facet
        accel[0, 1, 0] = -(bound_a + excess)
        positions, velocities = rollout(np.zeros((1, 2)), np.zeros((1, 2)), accel, config.dt)
        got = verify_plans(config, unit_a, unit_b, positions, velocities, accel)
        expected = verify_plans_numpy(config, unit_a, unit_b, positions, velocities, accel)
        assert got[0] == expected[0] == (excess <= VERIFY_TOL)
        positions = positions.copy()
        positions[0, 3, 0] = 0.5 + excess  # cell row
        got = verify_plans(config, unit_a, unit_b, positions, velocities, accel * 0)
        expected = verify_plans_numpy(config, unit_a, unit_b, positions, velocities, accel * 0)
        assert got[0] == expected[0] == (excess <= VERIFY_TOL)
        velocities = np.zeros_like(velocities)
        velocities[0, -1, 1] = excess  # rest
        got = verify_plans(config, unit_a, unit_b, positions * 0, velocities, accel * 0)
        expected = verify_plans_numpy(config, unit_a, unit_b, positions * 0, velocities, accel * 0)
        assert got[0] == expected[0] == (excess <= VERIFY_TOL)


@pytest.mark.parametrize("recovery_steps", [0, 3])
def test_bounds_match_numpy_bit_for_bit(recovery_steps):
    config = MPCConfig(recovery_steps=recovery_steps, nominal_accel_fraction=0.8)
    rng = np.random.default_rng(10 + recovery_steps)
    n_agents = 9
    qp = LeastDistanceQP(config, n_agents)
    for _ in range(30):
        cell_a, cell_b = random_cells(rng, n_agents, int(rng.integers(1, 17)))
        unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, config.n_halfplanes)
        state = np.hstack([rng.normal(size=(n_agents, 2)), rng.normal(size=(n_agents, 2)) * 1.5])
        goal, a_prev = rng.normal(size=(n_agents, 2)), rng.normal(size=(n_agents, 2))
        upper, lower = bounds_numpy(qp, state, unit_a, unit_b)
        linear, _ = qp.data(state, unit_a, unit_b, goal, a_prev)
        offsets = np.hstack([state[:, :2] - goal, state[:, 2:], a_prev])  # the gradient's inputs
        assert linear.tobytes() == (offsets @ qp._gradient_w).tobytes()
        assert qp.upper.tobytes() == upper.tobytes()
        assert qp.lower.tobytes() == lower.tobytes()


def test_row_count_and_active_set_match_numpy():
    from oavc.controllers.mpc_daqp import _ACTIVE, _LOWER, _active_set, _count_rows  # noqa: PLC0415

    rng = np.random.default_rng(5)
    for _ in range(20):
        unit_a = rng.normal(size=(7, 16, 2)) * (rng.random((7, 16, 1)) < 0.6)
        unit_a[0, 3] = [-0.0, 0.0]
        unit_a[1, 2] = [np.nan, 0.0]
        np.testing.assert_array_equal(_count_rows(unit_a), unit_a.any(axis=2).sum(axis=1))
        multipliers = rng.normal(size=(4, 50)) * (rng.random((4, 50)) < 0.2)
        multipliers[0, :2] = [-0.0, np.nan]
        agents = rng.choice(7, 4, replace=False).astype(np.intp)
        warm = rng.integers(0, 4, (7, 60)).astype(np.intc)
        expected = warm.copy()
        expected[agents, :50] = (multipliers != 0.0) * _ACTIVE + (multipliers < 0.0) * _LOWER
        _active_set(multipliers, agents, warm)
        np.testing.assert_array_equal(warm, expected)


def test_all_finite_matches_numpy():
    rng = np.random.default_rng(3)
    for bad in (None, np.nan, np.inf, -np.inf):
        values = rng.normal(size=(6, 4))
        if bad is not None:
            values[rng.integers(6), rng.integers(4)] = bad
        for array in (values, values[:, :2], values.T):  # contiguous, sliced, transposed
            assert all_finite(array) == bool(np.isfinite(array).all())
