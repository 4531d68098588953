"""Fusing target estimates between neighbours by covariance intersection (CI).

Pure numpy, no MuJoCo. In ``[sensing] mode = "fused"`` every agent runs its own Kalman filter on
its own measurements and, at every sensing tick, fuses into it the estimates of the target it has
received from neighbours (``oavc.loop``). The estimates being fused are correlated in ways nobody
tracks: they share the target's process noise, and they are fused again and again (agent i's
estimate goes into j's, which comes back to i). An information filter that adds the sources'
information ``sum_i P_i^-1`` treats them as independent and so counts the common part many times:
its covariance shrinks without bound while the error does not (the filter becomes overconfident
and its outlier gate then rejects true measurements). CI does not need the cross-correlations:
for two estimates (a, A) and (b, B)

    P^-1 = w A^-1 + (1 - w) B^-1,      x = P (w A^-1 a + (1 - w) B^-1 b),      w in [0, 1],

is consistent (P >= the true error covariance whenever A and B are, for ANY correlation between
their errors; Julier and Uhlmann, "A non-divergent estimation algorithm in the presence of unknown
correlations", ACC 1997). It never claims more information than its sources:
P^-1 <= A^-1 + B^-1 (Loewner order), and its P is positive definite whenever A and B are.

The weight ``w`` minimises ``det P`` (equivalently maximises ``log det P^-1``, which is concave in
w, so the 1-D maximisation has a single maximum): det is invariant to the units of the state
(metres and metres per second scale it by a constant), trace is not. It is found by a grid search
refined in stages (``GRID_POINTS`` weights on [0, 1], then on the two grid steps around the best,
``GRID_STAGES`` times: w to 7.6e-6; concavity keeps the maximum inside each refined bracket), one
batched ``slogdet`` per stage for many pairs at once. The first grid holds w = 0 and w = 1 (one
source alone), so the result is never worse than the better source.

More than two sources: sequential CI. An agent folds its neighbours in one at a time, in index
order, each fold a two-source CI of the running result and the next source. Each fold is
consistent, so the result is; it depends on the order a little (the batch CI with weights on the
simplex does not), which is the price of a cheap vectorized step (one staged grid search per neighbour
slot for all agents at once instead of an n-dimensional optimisation per agent).

Received estimates are first predicted to the fusion time with the filter's own near-constant-
velocity model (:func:`predict`), so an old estimate carries the uncertainty its age adds.
"""

from __future__ import annotations

import numpy as np

from oavc.estimation import ncv_process_noise, ncv_transition

__all__ = [
    "GRID_POINTS",
    "GRID_STAGES",
    "covariance_intersection",
    "fuse_pair",
    "fuse_sources",
    "predict",
]

GRID_POINTS = 33  # weights tried per stage (0 and 1 among them at the first)
GRID_STAGES = 4  # refinements: w to (1/32) (2/32)^3 = 7.6e-6


def predict(
    x: np.ndarray, P: np.ndarray, dt: np.ndarray, process_noise: float
) -> tuple[np.ndarray, np.ndarray]:
    """NCV prediction of many estimates, each by its own time step.

    Parameters
    ----------
    x : numpy.ndarray
        States [x, y, vx, vy], shape (k, 4).
    P : numpy.ndarray
        Covariances, shape (k, 4, 4).
    dt : numpy.ndarray
        Time steps, s, >= 0, shape (k,).
    process_noise : float
        q~ of the NCV model, m^2/s^3, > 0.

    Returns
    -------
    x, P : numpy.ndarray
        ``F x`` and ``F P F' + Q`` for each row, shapes (k, 4) and (k, 4, 4).
    """
    x = np.asarray(x, dtype=float).reshape(-1, 4)
    P = np.asarray(P, dtype=float).reshape(-1, 4, 4)
    dt = np.asarray(dt, dtype=float).reshape(-1)
    if dt.size and (not np.all(np.isfinite(dt)) or dt.min() < 0.0):
        raise ValueError("dt must be finite and >= 0")
    # ncv_transition and ncv_process_noise, one per row: F = I + dt E, Q = q~ (dt^p blocks)
    F = np.broadcast_to(ncv_transition(0.0), (len(dt), 4, 4)).copy()
    F[:, 0, 2] = F[:, 1, 3] = dt
    unit = ncv_process_noise(1.0, process_noise)  # q~ times the coefficients 1/4, 1/2, 1
    power = np.array([[4, 0, 3, 0], [0, 4, 0, 3], [3, 0, 2, 0], [0, 3, 0, 2]])
    Q = unit * dt[:, None, None] ** power
    return np.einsum("kij,kj->ki", F, x), F @ P @ F.transpose(0, 2, 1) + Q


def _logdet_information(w: np.ndarray, Ia: np.ndarray, Ib: np.ndarray) -> np.ndarray:
    """log det (w Ia + (1 - w) Ib) for weights w (k, g), shape (k, g) (larger: more information)."""
    W = w[..., None, None]
    sign, value = np.linalg.slogdet(W * Ia[:, None] + (1.0 - W) * Ib[:, None])
    return np.where(sign > 0, value, -np.inf)


def fuse_pair(
    xa: np.ndarray, Pa: np.ndarray, xb: np.ndarray, Pb: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-source CI of many pairs at once, w minimising det P (module docstring).

    Parameters
    ----------
    xa, xb : numpy.ndarray
        Means, shape (k, d).
    Pa, Pb : numpy.ndarray
        Covariances, symmetric positive definite, shape (k, d, d).

    Returns
    -------
    x : numpy.ndarray
        Fused means, shape (k, d).
    P : numpy.ndarray
        Fused covariances (symmetrized), shape (k, d, d).
    w : numpy.ndarray
        The weight of source a, in [0, 1], shape (k,).
    """
    xa, xb = np.asarray(xa, dtype=float), np.asarray(xb, dtype=float)
    Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
    Ia, Ib = 0.5 * (Ia + Ia.transpose(0, 2, 1)), 0.5 * (Ib + Ib.transpose(0, 2, 1))
    k = len(xa)
    rows = np.arange(k)
    lo, hi = np.zeros(k), np.ones(k)
    ticks = np.linspace(0.0, 1.0, GRID_POINTS)
    for _ in range(GRID_STAGES):  # the concave log det's maximum is within a step of the best
        grid = lo[:, None] + (hi - lo)[:, None] * ticks
        best = np.argmax(_logdet_information(grid, Ia, Ib), axis=1)
        step = (hi - lo) / (GRID_POINTS - 1)
        w = grid[rows, best]
        lo, hi = np.maximum(w - step, 0.0), np.minimum(w + step, 1.0)
    info = w[:, None, None] * Ia + (1.0 - w)[:, None, None] * Ib
    P = np.linalg.inv(info)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    rhs = w[:, None] * np.einsum("kij,kj->ki", Ia, xa) + (1.0 - w)[:, None] * np.einsum(
        "kij,kj->ki", Ib, xb
    )
    x = np.einsum("kij,kj->ki", P, rhs)
    return x, P, w


def covariance_intersection(
    means: np.ndarray, covariances: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sequential CI of several estimates of one state, in their order (module docstring).

    Parameters
    ----------
    means : numpy.ndarray
        Shape (s, d), s >= 1.
    covariances : numpy.ndarray
        Symmetric positive definite, shape (s, d, d).

    Returns
    -------
    x, P : numpy.ndarray
        The fused mean (d,) and covariance (d, d).
    """
    means = np.asarray(means, dtype=float)
    covariances = np.asarray(covariances, dtype=float)
    if means.ndim != 2 or len(means) < 1 or covariances.shape != means.shape + means.shape[1:]:
        raise ValueError("need means (s, d), s >= 1, and covariances (s, d, d)")
    x, P = means[:1], covariances[:1]
    for k in range(1, len(means)):
        x, P, _ = fuse_pair(x, P, means[k : k + 1], covariances[k : k + 1])
    return x[0], P[0]


def fuse_sources(
    x: np.ndarray, P: np.ndarray, xs: np.ndarray, Ps: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's own estimate fused with the sources it uses (sequential CI, index order).

    Parameters
    ----------
    x : numpy.ndarray
        Own estimates, shape (n, d).
    P : numpy.ndarray
        Own covariances, shape (n, d, d).
    xs : numpy.ndarray
        ``xs[i, j]``: agent i's copy of agent j's estimate (already predicted to now), (n, n, d).
    Ps : numpy.ndarray
        Their covariances, shape (n, n, d, d).
    use : numpy.ndarray
        Bool, shape (n, n): which sources each agent fuses (the diagonal is ignored).

    Returns
    -------
    x, P : numpy.ndarray
        Fused estimates, shapes (n, d) and (n, d, d); an agent with no source keeps its own.
    """
    x, P = np.array(x, dtype=float), np.array(P, dtype=float)
    use = np.array(use, dtype=bool)
    np.fill_diagonal(use, False)
    for j in range(use.shape[1]):  # neighbour slot j, all agents that use it at once
        rows = np.flatnonzero(use[:, j])
        if rows.size:
            x[rows], P[rows], _ = fuse_pair(x[rows], P[rows], xs[rows, j], Ps[rows, j])
    return x, P
