"""Kalman-filter target estimation: the paper's model, convergence, consistency, fusion."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.estimation import TargetEstimator, measure, ncv_process_noise, ncv_transition
from oavc.paths import scenarios_dir
from oavc.scenario import load_scenario

CENTRE = np.array([5.0, 5.0])


def make(mode: str = "shared", n: int = 5, noise: float = 0.1, q: float = 0.5, init: float = 3.0):
    return TargetEstimator(n, CENTRE, noise, q, init, mode=mode)


def constant_velocity_run(estimator, rng, steps, dt=0.1, noise=0.1, start=(1.0, 2.0)):
    """Track a target at constant velocity; return per-step errors and NEES of estimate()."""
    position, velocity = np.array(start), np.array([0.4, -0.2])
    errors, nees = [], []
    for _ in range(steps):
        position = position + velocity * dt
        estimator.predict(dt)
        estimator.update(measure(position, estimator.n_agents, noise, rng))
        mean, cov = estimator.estimate()
        error = mean - position
        errors.append(np.linalg.norm(error))
        nees.append(error @ np.linalg.solve(cov, error))
    return np.array(errors), np.array(nees)


@settings(max_examples=30, deadline=None)
@given(t=st.floats(0.0, 5.0), q=st.floats(1e-3, 10.0))
def test_model_matrices_are_the_papers(t, q):
    np.testing.assert_array_equal(
        ncv_transition(t), [[1, 0, t, 0], [0, 1, 0, t], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    expected = q * np.array(
        [
            [t**4 / 4, 0, t**3 / 2, 0],
            [0, t**4 / 4, 0, t**3 / 2],
            [t**3 / 2, 0, t**2, 0],
            [0, t**3 / 2, 0, t**2],
        ]
    )
    np.testing.assert_allclose(ncv_process_noise(t, q), expected, rtol=1e-15, atol=0)


def test_initial_density_is_arena_centre():
    means, covs = make("per-agent", n=3, init=2.0).densities()
    np.testing.assert_array_equal(means, np.tile(CENTRE, (3, 1)))
    np.testing.assert_array_equal(covs, np.tile(np.diag([4.0, 4.0]), (3, 1, 1)))
    x, P = make("shared", n=2).states()
    np.testing.assert_array_equal(P[0], np.diag([9.0, 9.0, 1.0, 1.0]))
    np.testing.assert_array_equal(x[1], [5.0, 5.0, 0.0, 0.0])


@pytest.mark.parametrize("mode", ["shared", "per-agent"])
def test_converges_on_constant_velocity_target(mode):
    rng = np.random.default_rng(0)
    estimator = make(mode, n=5)
    assert np.linalg.norm(estimator.estimate()[0] - [1.0, 2.0]) > 3.0  # starts at the centre
    errors, _ = constant_velocity_run(estimator, rng, steps=100)
    bound = 0.5 if mode == "shared" else 0.8  # one measurement per filter in per-agent mode
    assert np.mean(errors[50:]) < bound * 0.1  # well below noise_std after 5 s
    assert np.max(errors[50:]) < 0.25


@pytest.mark.parametrize("mode", ["shared", "per-agent"])
def test_nees_is_consistent(mode):
    """On a target that follows the filter's own NCV model, mean NEES is near 2 (chi2, 2 dof)."""
    rng = np.random.default_rng(1)
    dt, q, n = 0.1, 0.05, 3
    estimator = make(mode, n=n, q=q)
    F, Q = ncv_transition(dt), ncv_process_noise(dt, q)
    state, nees = np.array([1.0, 2.0, 0.3, -0.1]), []
    for _ in range(2000):
        state = F @ state + rng.multivariate_normal(np.zeros(4), Q)
        estimator.predict(dt)
        estimator.update(measure(state[:2], n, 0.1, rng))
        mean, cov = estimator.estimate()
        error = mean - state[:2]
        nees.append(error @ np.linalg.solve(cov, error))
    assert 1.7 < np.mean(nees[100:]) < 2.3


def test_shared_fuses_better_than_per_agent():
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    shared, per_agent = make("shared", n=6), make("per-agent", n=6)
    errors_shared, _ = constant_velocity_run(shared, rng_a, steps=80)
    errors_single, _ = constant_velocity_run(per_agent, rng_b, steps=80)
    trace_shared = np.trace(shared.estimate()[1])
    traces_single = np.trace(per_agent.densities()[1], axis1=1, axis2=2)
    assert np.all(trace_shared < 0.5 * traces_single)
    assert np.mean(errors_shared[40:]) < np.mean(errors_single[40:])


def test_shared_equals_sequential_filterpy_updates():
    rng = np.random.default_rng(3)
    estimator = make("shared", n=4)
    reference = KalmanFilter(dim_x=4, dim_z=2)
    reference.x, reference.P = np.array([5.0, 5.0, 0, 0]), np.diag([9.0, 9, 1, 1])
    reference.H, reference.R = np.hstack([np.eye(2), np.zeros((2, 2))]), 0.01 * np.eye(2)
    for step in range(30):
        z = measure(np.array([2.0 + 0.1 * step, 3.0]), 4, 0.1, rng)
        valid = rng.random(4) < 0.7
        estimator.predict(0.1)
        estimator.update(z, valid)
        reference.predict(F=ncv_transition(0.1), Q=ncv_process_noise(0.1, 0.5))
        for row in z[valid]:
            reference.update(row)
    x, P = estimator.states()
    np.testing.assert_allclose(x[2], reference.x, atol=1e-10)
    np.testing.assert_allclose(P[2], reference.P, atol=1e-10)


def test_per_agent_matches_one_filterpy_filter_per_agent():
    rng = np.random.default_rng(4)
    n = 3
    estimator = make("per-agent", n=n)
    references = []
    for _ in range(n):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x, kf.P = np.array([5.0, 5.0, 0, 0]), np.diag([9.0, 9, 1, 1])
        kf.H, kf.R = np.hstack([np.eye(2), np.zeros((2, 2))]), 0.01 * np.eye(2)
        references.append(kf)
    for _ in range(40):
        z = measure(np.array([7.0, 1.0]), n, 0.1, rng)
        valid = rng.random(n) < 0.6
        z[~valid] = np.nan  # dropouts may carry NaN
        estimator.predict(0.05)
        estimator.update(z, valid)
        for i, kf in enumerate(references):
            kf.predict(F=ncv_transition(0.05), Q=ncv_process_noise(0.05, 0.5))
            if valid[i]:
                kf.update(z[i])
    x, P = estimator.states()
    for i, kf in enumerate(references):
        np.testing.assert_allclose(x[i], kf.x, atol=1e-10)
        np.testing.assert_allclose(P[i], kf.P, atol=1e-10)
    means, covs = estimator.densities()
    assert not np.allclose(means[0], means[1])  # each agent its own estimate
    np.testing.assert_array_equal(covs, covs.transpose(0, 2, 1))


def test_shared_densities_identical_for_every_agent():
    estimator = make("shared", n=4)
    estimator.predict(0.1)
    estimator.update(measure(np.array([1.0, 1.0]), 4, 0.1, np.random.default_rng(5)))
    means, covs = estimator.densities()
    assert means.shape == (4, 2) and covs.shape == (4, 2, 2)
    np.testing.assert_array_equal(means, np.tile(means[0], (4, 1)))
    np.testing.assert_array_equal(covs, np.tile(covs[0], (4, 1, 1)))


def test_no_valid_measurement_only_predicts():
    estimator = make("shared", n=2)
    estimator.predict(1.0)
    before = estimator.states()
    estimator.update(np.full((2, 2), np.nan), np.array([False, False]))
    after = estimator.states()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_deterministic_with_same_rng():
    runs = []
    for _ in range(2):
        errors, _ = constant_velocity_run(make("per-agent", n=3), np.random.default_rng(9), 20)
        runs.append(errors)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_measure_statistics_and_determinism():
    z = measure(np.array([1.0, -2.0]), 20000, 0.3, np.random.default_rng(6))
    assert z.shape == (20000, 2)
    np.testing.assert_allclose(z.mean(axis=0), [1.0, -2.0], atol=0.01)
    np.testing.assert_allclose(z.std(axis=0), [0.3, 0.3], rtol=0.03)
    again = measure(np.array([1.0, -2.0]), 20000, 0.3, np.random.default_rng(6))
    np.testing.assert_array_equal(z, again)


def test_from_scenario():
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml")
    estimator = TargetEstimator.from_scenario(scenario)
    assert estimator.n_agents == 10 and estimator.mode == scenario.sensing.mode
    np.testing.assert_array_equal(estimator.estimate()[0], scenario.arena.centre)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_agents": 0},
        {"n_agents": 2.5},
        {"noise_std": 0.0},
        {"process_noise": -1.0},
        {"initial_std": np.nan},
        {"mode": "gossip"},
        {"arena_centre": np.array([1.0, np.inf])},
    ],
)
def test_bad_construction_rejected(kwargs):
    args = {"n_agents": 2, "arena_centre": CENTRE, "noise_std": 0.1, "process_noise": 0.5}
    args |= {"initial_std": 3.0} | kwargs
    with pytest.raises(ValueError):
        TargetEstimator(**args)


def test_bad_calls_rejected():
    estimator = make("shared", n=2)
    with pytest.raises(ValueError, match="dt"):
        estimator.predict(-0.1)
    with pytest.raises(ValueError, match="shape"):
        estimator.update(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        estimator.update(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="valid"):
        estimator.update(np.zeros((2, 2)), np.array([1, 0]))
    with pytest.raises(ValueError):
        measure(np.array([0.0, 0.0]), 2, -0.1, np.random.default_rng(0))


def _gate_numpy(d2, mask, misses, threshold, shared):
    """The outlier gate's bookkeeping in numpy (the reference of ``estimation._gate``): the
    kept measurements, the rejected count and the new ``misses``."""
    from oavc.estimation import GATE_PATIENCE

    n = mask.size
    d2 = np.where(mask, d2, 0.0)
    outside = mask & (d2 > threshold)
    if shared:
        missed = np.full(n, not (mask & ~outside).any())
    else:
        missed = outside
    patient = missed & (misses >= GATE_PATIENCE)
    if patient.any():
        outside = outside & ~patient if not shared else np.zeros_like(outside)
        missed = missed & ~patient
    had = mask.any() if shared else mask
    misses = np.where(missed, misses + 1, np.where(had, 0, misses))
    return mask & ~outside, int(outside.sum()), misses


@pytest.mark.parametrize("shared", [True, False])
def test_gate_kernel_matches_the_numpy_bookkeeping(shared):
    from oavc.estimation import _gate

    rng = np.random.default_rng(7)
    for _ in range(3000):
        n = int(rng.integers(1, 8))
        mask = rng.random(n) < 0.7
        if not mask.any():
            mask[0] = True  # _gated returns before the gate without a measurement
        d2 = rng.exponential(20.0, n)
        d2[rng.random(n) < 0.05] = np.nan
        misses = rng.integers(0, 8, n) if not shared else np.full(n, rng.integers(0, 8))
        want_kept, want_rejected, want_misses = _gate_numpy(d2, mask, misses, 27.6, shared)
        got_misses = misses.copy()
        kept, rejected = _gate(d2, mask, got_misses, 27.6, shared)
        np.testing.assert_array_equal(kept, want_kept)
        assert rejected == want_rejected
        np.testing.assert_array_equal(got_misses, want_misses)


@pytest.mark.parametrize("mode", ["shared", "per-agent"])
def test_densities_follow_every_change_and_are_the_callers_own(mode):
    """The densities are kept between changes: each predict, update and set_states gives new
    ones, equal to those made from the states; mutating a returned array changes nothing."""
    rng = np.random.default_rng(3)
    estimator = make(mode)

    def from_states():
        x, P = estimator.states()
        covs = P[:, :2, :2]
        return x[:, :2], 0.5 * (covs + covs.transpose(0, 2, 1))

    for k in range(12):
        if k % 3 == 0:
            estimator.predict(0.1)
        elif k % 3 == 1:
            estimator.update(CENTRE + 0.1 * rng.standard_normal((5, 2)))
        elif mode != "shared":
            x, P = estimator.states()
            estimator.set_states(x + 0.01, P)
        means, covs = estimator.densities()
        want_means, want_covs = from_states()
        np.testing.assert_array_equal(means, want_means)
        np.testing.assert_array_equal(covs, want_covs)
        mean, cov = estimator.estimate()
        np.testing.assert_array_equal(mean, want_means[0])
        np.testing.assert_array_equal(cov, want_covs[0])
        means[:] = np.nan
        covs[:] = np.nan
        mean[:] = np.nan
        assert np.isfinite(estimator.densities()[0]).all()
        assert np.isfinite(estimator.estimate()[0]).all()


@pytest.mark.parametrize("mode", ["shared", "per-agent"])
def test_a_changed_process_noise_is_used_by_the_next_predict(mode):
    """F and Q are kept per dt and process noise: a process noise set later still reaches the
    next prediction."""
    estimator = make(mode)
    estimator.predict(0.1)
    estimator.process_noise = 2.5
    before = estimator.states()[1].copy()
    estimator.predict(0.1)
    F, Q = ncv_transition(0.1), ncv_process_noise(0.1, 2.5)
    assert np.allclose(estimator.states()[1], F @ before @ F.T + Q, rtol=1e-12, atol=1e-12)
