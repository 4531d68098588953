"""Covariance intersection (oavc.fusion): positive definite, never more information than its
sources, consistent under unknown correlation, and the fused mode of the estimator."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.estimation import TargetEstimator, measure, ncv_process_noise, ncv_transition
from oavc.fusion import covariance_intersection, fuse_pair, fuse_sources, predict


def spd(rng: np.random.Generator, d: int = 4, condition: float = 1e3) -> np.ndarray:
    """A random symmetric positive definite matrix with eigenvalues in [1/condition, 1] x scale."""
    q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    eig = np.exp(rng.uniform(np.log(1.0 / condition), 0.0, d)) * rng.uniform(0.01, 10.0)
    return (q * eig) @ q.T


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sources=st.integers(2, 6), d=st.sampled_from([2, 4]))
def test_ci_is_positive_definite_and_claims_no_extra_information(seed, sources, d):
    rng = np.random.default_rng(seed)
    covs = np.stack([spd(rng, d) for _ in range(sources)])
    means = rng.normal(size=(sources, d))
    x, P = covariance_intersection(means, covs)
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(P, P.T, atol=1e-12 * np.abs(P).max())
    assert np.linalg.eigvalsh(P).min() > 0.0
    # P^-1 <= sum_i P_i^-1 (Loewner): the difference is positive semi-definite
    info = sum(np.linalg.inv(C) for C in covs)
    gap = np.linalg.eigvalsh(info - np.linalg.inv(P))
    assert gap.min() >= -1e-9 * np.abs(np.linalg.eigvalsh(info)).max()
    # and never worse than the best single source it started from (det)
    assert np.linalg.det(P) <= min(np.linalg.det(C) for C in covs) * (1 + 1e-9)


def test_ci_weight_minimises_the_determinant():
    rng = np.random.default_rng(3)
    A, B = spd(rng), spd(rng)
    a, b = rng.normal(size=4), rng.normal(size=4)
    x, P, w = fuse_pair(a[None], A[None], b[None], B[None])
    grid = np.linspace(0.0, 1.0, 2001)
    dets = [
        np.linalg.det(np.linalg.inv(v * np.linalg.inv(A) + (1 - v) * np.linalg.inv(B)))
        for v in grid
    ]
    assert np.linalg.det(P[0]) <= min(dets) * (1 + 1e-9)
    assert abs(w[0] - grid[int(np.argmin(dets))]) < 2e-3
    # the closed form with that weight
    info = w[0] * np.linalg.inv(A) + (1 - w[0]) * np.linalg.inv(B)
    expected = np.linalg.solve(
        info, w[0] * np.linalg.solve(A, a) + (1 - w[0]) * np.linalg.solve(B, b)
    )
    np.testing.assert_allclose(x[0], expected, rtol=1e-9, atol=1e-12)


def test_ci_of_identical_estimates_is_that_estimate():
    """Fusing an estimate with a copy of itself gains nothing (a sum of informations would halve
    the covariance: double counting)."""
    rng = np.random.default_rng(1)
    A, a = spd(rng), rng.normal(size=4)
    x, P = covariance_intersection(np.stack([a, a, a]), np.stack([A, A, A]))
    np.testing.assert_allclose(P, A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x, a, rtol=1e-9, atol=1e-12)


def test_ci_is_consistent_for_fully_correlated_errors():
    """Two estimates with the same error (correlation 1): the fused covariance still covers the
    error (NEES ~ dimension or less), where naive information summing is overconfident."""
    rng = np.random.default_rng(7)
    A, B = np.diag([1.0, 0.1]), np.diag([0.1, 1.0])
    k = 4000
    e = rng.normal(size=(k, 2)) @ np.linalg.cholesky(np.minimum(A, B)).T  # one common error
    x, P, _ = fuse_pair(e, np.broadcast_to(A, (k, 2, 2)), e, np.broadcast_to(B, (k, 2, 2)))
    ci = np.einsum("ki,ki->k", x, np.linalg.solve(P, x[..., None])[..., 0])
    info = np.linalg.inv(A) + np.linalg.inv(B)
    xn = np.linalg.solve(info, (np.linalg.inv(A) + np.linalg.inv(B)) @ e.T).T  # = e
    naive = np.einsum("ki,ij,kj->k", xn, info, xn)
    assert np.mean(ci) <= 2.0 * 1.05  # consistent: NEES at most the dimension
    assert np.mean(naive) > np.mean(ci)


@settings(max_examples=40, deadline=None)
@given(dt=st.lists(st.floats(0.0, 3.0), min_size=1, max_size=5), q=st.floats(1e-3, 5.0))
def test_predict_is_the_filters_model(dt, q):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(len(dt), 4))
    P = np.stack([spd(rng) for _ in dt])
    xp, Pp = predict(x, P, np.array(dt), q)
    for k, t in enumerate(dt):
        F, Q = ncv_transition(t), ncv_process_noise(t, q)
        np.testing.assert_allclose(xp[k], F @ x[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pp[k], F @ P[k] @ F.T + Q, rtol=1e-12, atol=1e-12)


def test_fuse_sources_uses_only_the_chosen_sources():
    rng = np.random.default_rng(2)
    n = 4
    x = rng.normal(size=(n, 4))
    P = np.stack([spd(rng) for _ in range(n)])
    xs, Ps = np.broadcast_to(x[None], (n, n, 4)), np.broadcast_to(P[None], (n, n, 4, 4))
    use = np.zeros((n, n), dtype=bool)
    use[0, 1] = use[0, 2] = use[3, 3] = True  # the diagonal is ignored
    xf, Pf = fuse_sources(x, P, xs, Ps, use)
    expected = covariance_intersection(x[[0, 1, 2]], P[[0, 1, 2]])
    np.testing.assert_allclose(xf[0], expected[0])
    np.testing.assert_allclose(Pf[0], expected[1])
    np.testing.assert_array_equal(xf[1:], x[1:])
    np.testing.assert_array_equal(Pf[1:], P[1:])


def test_fused_filters_track_with_few_measurements_and_stay_consistent():
    """Only agent 0 sees the target; with CI fusion every agent's estimate follows it and the
    normalized error stays bounded (no overconfidence from repeated fusion)."""
    n, dt = 4, 0.1
    rng = np.random.default_rng(5)
    est = TargetEstimator(n, np.zeros(2), 0.1, 0.5, 3.0, mode="fused")
    lonely = TargetEstimator(n, np.zeros(2), 0.1, 0.5, 3.0, mode="per-agent")
    valid = np.array([True, False, False, False])
    position, velocity = np.array([1.0, 2.0]), np.array([0.3, -0.2])
    nees = []
    for step in range(300):
        position = position + velocity * dt
        z = measure(position, n, 0.1, rng)
        for e in (est, lonely):
            e.predict(dt)
            e.update(z, valid)
        x, P = est.states()
        use = ~np.eye(n, dtype=bool)
        est.set_states(
            *fuse_sources(
                x,
                P,
                np.broadcast_to(x[None], (n, n, 4)),
                np.broadcast_to(P[None], (n, n, 4, 4)),
                use,
            )
        )
        if step >= 50:
            means, covs = est.densities()
            err = means - position
            nees.extend(np.einsum("ki,ki->k", err, np.linalg.solve(covs, err[..., None])[..., 0]))
    means, _ = est.densities()
    alone, _ = lonely.densities()
    assert np.hypot(*(means - position).T).max() < 0.5
    assert np.hypot(*(alone[1:] - position).T).min() > 5.0  # without fusion they are lost
    assert np.mean(nees) < 2.0 * 1.5  # consistent (dimension 2), with slack for 1,000 samples


def test_set_states_checks_its_input():
    est = TargetEstimator(3, np.zeros(2), 0.1, 0.5, 3.0, mode="fused")
    with pytest.raises(ValueError, match="need means"):
        est.set_states(np.zeros((2, 4)), np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="one state"):
        TargetEstimator(3, np.zeros(2), 0.1, 0.5, 3.0).set_states(
            np.zeros((3, 4)), np.zeros((3, 4, 4))
        )
