"""Target estimation: the paper's Kalman filter with a near-constant-velocity (NCV) model.

State x = [x, y, vx, vy] (m, m/s); measurements z = [x, y] + v, v ~ N(0, R) (paper Sec. III-A):

    F = [[1, 0, t, 0],          Q = q~ [[t^4/4, 0,     t^3/2, 0    ],
         [0, 1, 0, t],                  [0,     t^4/4, 0,     t^3/2],
         [0, 0, 1, 0],                  [t^3/2, 0,     t^2,   0    ],
         [0, 0, 0, 1]]                  [0,     t^3/2, 0,     t^2  ]]

    H = [I_2 0_2],  R = noise_std^2 I_2,  x_0 = [arena centre, 0, 0],
    P_0 = diag(initial_std^2, initial_std^2, 1, 1).

Three modes: ``"shared"`` (one filter fusing every agent's measurement; every agent sees the same
density), ``"per-agent"`` (each agent its own filter fed only its own measurement) and ``"fused"``
(as per-agent here; the loop then fuses each agent's filter with the estimates it received from
its neighbours, :mod:`oavc.fusion`, and writes the result back with
:meth:`TargetEstimator.set_states`). The densities handed to the planners are always per agent:
means (n, 2), covariances (n, 2, 2).

Range-dependent noise. :meth:`TargetEstimator.update` takes an optional per-measurement noise
std (``[sensing] noise_growth``): measurement i then has ``R_i = std_i^2 I`` (shared mode fuses the
valid ones by their information, ``z_bar = sum w_i z_i / sum w_i``, ``R = I / sum w_i``,
``w_i = std_i^-2``, exact for a common H); without it every R is ``noise_std^2 I`` as before.

Outlier gate. Before an update every measurement's innovation ``y = z - H x`` is tested against
its predicted covariance ``S = H P H' + R`` (of that one measurement, in both modes): with
``d^2 = y' S^-1 y`` (the squared Mahalanobis distance, chi-square with 2 degrees of freedom for a
measurement that fits the model), a measurement with ``d^2 > -2 ln(gate)`` is rejected as an
outlier and treated like a lost one (the filter only predicts for it). ``gate`` is the chance of
rejecting a measurement that does fit: ``GATE_PROBABILITY`` = 1e-6 (threshold 27.6, 5.3 sigma), so
a well-modelled run practically never loses a measurement to it, while a fix metres off with
centimetres of noise is rejected (d^2 in the hundreds). The gate widens by itself when the filter
is uncertain: after a dropout ``P`` has grown with every prediction. A gate can still lock a
filter out of the truth (a target farther from the prior ``x_0`` than ``initial_std`` allows, a
manoeuvre the model lost: every true fix rejected while the estimate drifts), so a filter that
rejected every measurement it had at ``GATE_PATIENCE`` = 5 sensing ticks in a row takes the next
ones ungated (at 20% outliers five in a row happen at 3e-4 of the ticks; a prior 6 sigma off costs
half a second at 10 Hz). The rejected count is :attr:`TargetEstimator.rejected`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from filterpy.kalman import KalmanFilter
from numba import njit

if TYPE_CHECKING:
    from oavc.scenario import Scenario

__all__ = [
    "ESTIMATION_MODES",
    "GATE_PROBABILITY",
    "TargetEstimator",
    "measure",
    "ncv_process_noise",
    "ncv_transition",
]

ESTIMATION_MODES = ("shared", "per-agent", "fused")
GATE_PROBABILITY = 1e-6  # chance that the outlier gate rejects a measurement that fits the model
GATE_PATIENCE = 5  # sensing ticks of all-rejected measurements after which a filter takes them
MEASUREMENT_MATRIX = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # H = [I 0]
INITIAL_VELOCITY_STD = 1.0  # m/s, P_0 velocity block


def _positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0, got {value}")
    return value


def ncv_transition(dt: float) -> np.ndarray:
    """State-transition matrix F of the NCV model.

    Parameters
    ----------
    dt : float
        Time step t, s, >= 0.

    Returns
    -------
    numpy.ndarray
        F, shape (4, 4).
    """
    t = _positive("dt", dt, allow_zero=True)
    return np.array(
        [[1.0, 0.0, t, 0.0], [0.0, 1.0, 0.0, t], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def ncv_process_noise(dt: float, process_noise: float) -> np.ndarray:
    """Process-noise covariance Q of the NCV model (the paper's Q_k).

    Parameters
    ----------
    dt : float
        Time step t, s, >= 0.
    process_noise : float
        Spectral density q~, m^2/s^3, > 0.

    Returns
    -------
    numpy.ndarray
        Q, shape (4, 4), m^2 / m^2 s^-1 / m^2 s^-2 blocks.
    """
    t = _positive("dt", dt, allow_zero=True)
    q = _positive("process_noise", process_noise)
    a, b, c = t**4 / 4.0, t**3 / 2.0, t**2
    return q * np.array([[a, 0.0, b, 0.0], [0.0, a, 0.0, b], [b, 0.0, c, 0.0], [0.0, b, 0.0, c]])


def measure(
    true_position: np.ndarray, n_agents: int, noise_std: float, rng: np.random.Generator
) -> np.ndarray:
    """Noisy target position measurements, one per agent.

    Parameters
    ----------
    true_position : numpy.ndarray
        Target position, m, shape (2,).
    n_agents : int
        Number of agents n, >= 1.
    noise_std : float
        Measurement noise standard deviation per axis, m, >= 0.
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    numpy.ndarray
        z_i = p_T + v_i, v_i ~ N(0, noise_std^2 I), shape (n, 2), m.
    """
    position = np.asarray(true_position, dtype=float)
    if position.shape != (2,) or not np.isfinite(position).all():
        raise ValueError(f"true_position must be a finite (2,) array, got {position!r}")
    if isinstance(n_agents, bool) or int(n_agents) != n_agents or n_agents < 1:
        raise ValueError(f"n_agents must be an integer >= 1, got {n_agents!r}")
    std = _positive("noise_std", noise_std, allow_zero=True)
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    return position + rng.normal(0.0, std, size=(int(n_agents), 2))


def _batch_predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
    """In place, for every filter k: x = F x;  P = F P F' + Q.  x (k, 4), P (k, 4, 4)."""
    x[...] = x @ F.T
    P[...] = F @ P @ F.T + Q


def _batch_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> None:
    """In place, H = [I 0], Joseph form (as filterpy):

    y = z - H x;  S = H P H' + R;  K = P H' S^-1;  x = x + K y;
    P = (I - K H) P (I - K H)' + K R K'.   x (k, 4), P (k, 4, 4), z (k, 2).
    """
    y = z - x[:, :2]
    S = P[:, :2, :2] + R
    K = np.linalg.solve(S, P[:, :2, :]).transpose(0, 2, 1)  # P H' S^-1 (S, P symmetric)
    x += np.einsum("kij,kj->ki", K, y)
    I_KH = np.broadcast_to(np.eye(4), P.shape).copy()
    I_KH[:, :, :2] -= K
    P[...] = I_KH @ P @ I_KH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)


class TargetEstimator:
    """Kalman-filter target estimate, per agent, in ``"shared"`` or ``"per-agent"`` mode.

    Parameters
    ----------
    n_agents : int
        Number of agents n, >= 1.
    arena_centre : array_like
        Initial mean position (the paper starts at the arena centre), m, shape (2,).
    noise_std : float
        Measurement noise std per axis, m, > 0 (R = noise_std^2 I).
    process_noise : float
        q~ of the NCV model, m^2/s^3, > 0.
    initial_std : float
        Initial position std, m, > 0 (velocity std 1 m/s).
    mode : {"shared", "per-agent", "fused"}
        ``"shared"``: one filterpy ``KalmanFilter`` fusing all valid measurements;
        ``"per-agent"``: n independent filters (the same equations, batched in numpy);
        ``"fused"``: as ``"per-agent"`` (the fusion between agents is the caller's,
        :mod:`oavc.fusion`).
    gate : float or None
        Chance that the outlier gate rejects a measurement that fits the model, in (0, 1)
        (module docstring; threshold ``-2 ln(gate)`` on the squared Mahalanobis distance of the
        innovation); None: no gate, every valid measurement is used.

    Attributes
    ----------
    rejected : int
        Measurements the gate has rejected so far.
    """

    def __init__(
        self,
        n_agents: int,
        arena_centre: np.ndarray,
        noise_std: float,
        process_noise: float,
        initial_std: float,
        mode: str = "shared",
        gate: float | None = GATE_PROBABILITY,
    ):
        if isinstance(n_agents, bool) or int(n_agents) != n_agents or n_agents < 1:
            raise ValueError(f"n_agents must be an integer >= 1, got {n_agents!r}")
        centre = np.asarray(arena_centre, dtype=float)
        if centre.shape != (2,) or not np.all(np.isfinite(centre)):
            raise ValueError(f"arena_centre must be a finite (2,) array, got {arena_centre!r}")
        if mode not in ESTIMATION_MODES:
            raise ValueError(f"mode must be one of {ESTIMATION_MODES}, got {mode!r}")
        self.n_agents, self.mode = int(n_agents), mode
        if gate is not None and not 0.0 < gate < 1.0:
            raise ValueError(f"gate must be in (0, 1) or None, got {gate!r}")
        self.gate_threshold = np.inf if gate is None else -2.0 * float(np.log(gate))
        self.rejected = 0
        self._misses = np.zeros(self.n_agents, dtype=int)  # ticks in a row all rejected
        self.noise_std = _positive("noise_std", noise_std)
        self.process_noise = _positive("process_noise", process_noise)
        self.initial_std = _positive("initial_std", initial_std)
        self._R = self.noise_std**2 * np.eye(2)  # R = sigma^2 I
        x0 = np.array([centre[0], centre[1], 0.0, 0.0])  # x_0 = [centre, 0, 0]
        P0 = np.diag([self.initial_std**2] * 2 + [INITIAL_VELOCITY_STD**2] * 2)
        self._models: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # (F, Q) by dt, q
        # the densities of the current states, made on the first call after a change (the loop
        # asks for them several times per sensing tick: planner, H, metrics, recording)
        self._densities: tuple[np.ndarray, np.ndarray] | None = None
        if mode == "shared":
            self._filter = KalmanFilter(dim_x=4, dim_z=2)
            self._filter.x, self._filter.P = x0.copy(), P0.copy()
            self._filter.H, self._filter.R = MEASUREMENT_MATRIX.copy(), self._R.copy()
        else:
            self._x = np.tile(x0, (self.n_agents, 1))
            self._P = np.tile(P0, (self.n_agents, 1, 1))

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> TargetEstimator:
        """Build from an :class:`oavc.scenario.Scenario` (its sensing section, arena, n)."""
        sensing = scenario.sensing
        return cls(
            scenario.n_agents,
            np.asarray(scenario.arena.centre),
            sensing.noise_std,
            sensing.process_noise,
            sensing.initial_std,
            sensing.mode,
        )

    def predict(self, dt: float) -> None:
        """Propagate by ``dt`` seconds (>= 0): x = F x, P = F P F' + Q (F and Q made once per
        ``dt`` and process noise: the loop predicts by the same sensing period every tick)."""
        key = (dt, self.process_noise)
        models = self._models.get(key)
        if models is None:
            models = self._models[key] = (
                ncv_transition(dt),
                ncv_process_noise(dt, self.process_noise),
            )
        F, Q = models
        self._densities = None
        if self.mode == "shared":
            self._filter.predict(F=F, Q=Q)
        else:
            _batch_predict(self._x, self._P, F, Q)

    def _valid_rows(self, measurements: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
        z = np.asarray(measurements, dtype=float)
        if z.shape != (self.n_agents, 2):
            raise ValueError(f"measurements must have shape ({self.n_agents}, 2), got {z.shape}")
        if valid is None:
            mask = np.ones(self.n_agents, dtype=bool)
        else:
            mask = np.asarray(valid)
            if mask.shape != (self.n_agents,) or mask.dtype != bool:
                raise ValueError(f"valid must be a bool array of shape ({self.n_agents},)")
        if not np.isfinite(z[mask]).all():
            raise ValueError("valid measurements must be finite (mark dropouts invalid)")
        return mask

    def update(
        self,
        measurements: np.ndarray,
        valid: np.ndarray | None = None,
        noise_std: np.ndarray | None = None,
    ) -> None:
        """Correct with one measurement per agent.

        Parameters
        ----------
        measurements : numpy.ndarray
            z_i, m, shape (n, 2). Rows marked invalid are ignored (may be NaN).
        valid : numpy.ndarray, optional
            Bool mask, shape (n,): which agents measured this tick (default: all).
        noise_std : numpy.ndarray, optional
            Per-measurement noise std, m, > 0, shape (n,) (module docstring); default: every
            measurement has the filter's ``noise_std``.

        Notes
        -----
        Shared mode fuses the k valid measurements exactly: with a common H and R, k updates
        equal one update with their mean z_bar and covariance R / k. Measurements outside the
        outlier gate are dropped first (module docstring; counted in :attr:`rejected`).
        """
        mask = self._valid_rows(measurements, valid)
        z = np.asarray(measurements, dtype=float)
        variance = self._variances(noise_std)
        mask = self._gated(z, mask, variance)
        count = int(mask.sum())
        if count == 0:
            return
        self._densities = None
        if self.mode == "shared":
            if variance is None:
                self._filter.update(z[mask].mean(axis=0), R=self._R / count)  # z_bar, R / k
            else:
                w = 1.0 / variance[mask]  # information weights
                z_bar = (w[:, None] * z[mask]).sum(axis=0) / w.sum()
                self._filter.update(z_bar, R=np.eye(2) / w.sum())
        else:
            x, P = self._x[mask], self._P[mask]
            R = self._R if variance is None else variance[mask, None, None] * np.eye(2)
            _batch_update(x, P, z[mask], R)
            self._x[mask], self._P[mask] = x, P

    def _variances(self, noise_std: np.ndarray | None) -> np.ndarray | None:
        """Per-measurement variances std_i^2, shape (n,), or None (every R is noise_std^2 I)."""
        if noise_std is None:
            return None
        std = np.asarray(noise_std, dtype=float)
        if std.shape != (self.n_agents,) or not np.isfinite(std).all() or std.min() <= 0.0:
            raise ValueError(f"noise_std must be finite and > 0, shape ({self.n_agents},)")
        return std**2

    def mahalanobis2(
        self, measurements: np.ndarray, variances: np.ndarray | None = None
    ) -> np.ndarray:
        """Squared Mahalanobis distance of each agent's measurement from its prediction.

        Parameters
        ----------
        measurements : numpy.ndarray
            z_i, m, shape (n, 2).
        variances : numpy.ndarray, optional
            Per-measurement noise variances, m^2, shape (n,) (``R_i = variances[i] I``);
            default: ``R``.

        Returns
        -------
        numpy.ndarray
            ``d_i^2 = y_i' S_i^-1 y_i`` with ``y_i = z_i - H x_i``, ``S_i = H P_i H' + R`` (the
            shared filter's x and P for every agent in shared mode), shape (n,).
        """
        if self.mode == "shared":  # one x and P for every agent (their rows broadcast)
            x, P = self._filter.x.reshape(1, 4), self._filter.P.reshape(1, 4, 4)
        else:
            x, P = self._x, self._P
        y = np.asarray(measurements, dtype=float) - x[:, :2]
        R = self._R if variances is None else variances[:, None, None] * np.eye(2)
        S = P[:, :2, :2] + R  # (1, 2, 2) in shared mode: the solve broadcasts it over y
        return np.einsum("ki,ki->k", y, np.linalg.solve(S, y[..., None])[..., 0])

    def _gated(
        self, z: np.ndarray, mask: np.ndarray, variances: np.ndarray | None = None
    ) -> np.ndarray:
        """``mask`` without the measurements outside the gate (counted in ``rejected``)."""
        if not np.isfinite(self.gate_threshold) or not mask.any():
            return mask
        d2 = self.mahalanobis2(np.where(mask[:, None], z, 0.0), variances)
        kept, rejected = _gate(d2, mask, self._misses, self.gate_threshold, self.mode == "shared")
        self.rejected += rejected
        return kept

    def _states(self) -> tuple[np.ndarray, np.ndarray]:
        if self.mode == "shared":
            x, P = self._filter.x.reshape(1, 4), self._filter.P.reshape(1, 4, 4)
            return np.repeat(x, self.n_agents, 0), np.repeat(P, self.n_agents, 0)
        return self._x.copy(), self._P.copy()

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """Full per-agent states: means (n, 4) [m, m, m/s, m/s] and covariances (n, 4, 4)."""
        return self._states()

    def set_states(self, means: np.ndarray, covariances: np.ndarray) -> None:
        """Replace the per-agent filters' states (``"per-agent"``, ``"fused"``; after fusion).

        Parameters
        ----------
        means : numpy.ndarray
            States [x, y, vx, vy], shape (n, 4).
        covariances : numpy.ndarray
            Symmetric positive definite covariances, shape (n, 4, 4).
        """
        if self.mode == "shared":
            raise ValueError("the shared filter has one state; set_states is per agent")
        x = np.asarray(means, dtype=float)
        P = np.asarray(covariances, dtype=float)
        if x.shape != (self.n_agents, 4) or P.shape != (self.n_agents, 4, 4):
            raise ValueError(
                f"need means ({self.n_agents}, 4) and covariances ({self.n_agents}, 4, 4)"
            )
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ValueError("states must be finite")
        self._x, self._P = x.copy(), P.copy()
        self._densities = None

    def densities(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent Gaussian target densities phi_T.

        Returns
        -------
        means : numpy.ndarray
            Position means, m, shape (n, 2).
        covs : numpy.ndarray
            Position covariances, m^2, shape (n, 2, 2) (symmetrized).
        """
        if self._densities is None:
            if self.mode == "shared":  # the one filter's, a row per agent
                x, P = self._filter.x.reshape(1, 4), self._filter.P.reshape(1, 4, 4)
            else:
                x, P = self._x, self._P
            covs = P[:, :2, :2]
            means, covs = x[:, :2], 0.5 * (covs + covs.transpose(0, 2, 1))
            if self.mode == "shared":
                means, covs = np.repeat(means, self.n_agents, 0), np.repeat(covs, self.n_agents, 0)
            self._densities = (means.copy(), covs)
        means, covs = self._densities
        return means.copy(), covs.copy()

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """One estimate for metrics: the shared filter's, or agent 0's in per-agent and fused modes.

        Returns
        -------
        mean : numpy.ndarray
            Position, m, shape (2,).
        cov : numpy.ndarray
            Position covariance, m^2, shape (2, 2).
        """
        if self._densities is None:
            self.densities()
        means, covs = self._densities
        return means[0].copy(), covs[0].copy()


@njit(cache=True)
def _gate(d2, mask, misses, threshold, shared):  # pragma: no cover - compiled; tested vs numpy
    """The outlier gate's bookkeeping (:meth:`TargetEstimator._gated`) from the squared
    Mahalanobis distances ``d2`` (n,) of this tick's measurements ``mask`` (n,): the measurements
    kept and how many were rejected; ``misses`` (each filter's ticks in a row with all its
    measurements rejected) updated in place. A measurement is outside when ``d2 > threshold``;
    a filter missed when it keeps none of its measurements (shared: of all of them); a filter
    that missed after ``GATE_PATIENCE`` misses takes its measurements ungated (shared: all)."""
    n = mask.size
    outside = np.zeros(n, np.bool_)
    any_mask, any_kept = False, False
    for i in range(n):
        if mask[i]:
            any_mask = True
            outside[i] = d2[i] > threshold
            any_kept = any_kept or not outside[i]
    rejected = 0
    kept = np.zeros(n, np.bool_)
    if shared:
        missed = any_mask and not any_kept  # (a tick with no measurement is no miss)
        patient = np.zeros(n, np.bool_)
        for i in range(n):
            patient[i] = missed and misses[i] >= GATE_PATIENCE  # locked out: all taken
        any_patient = patient.any()
        for i in range(n):
            if any_patient:
                outside[i] = False
            if missed and not patient[i]:
                misses[i] += 1
            elif any_mask:
                misses[i] = 0
    else:
        for i in range(n):
            missed = outside[i]
            if missed and misses[i] >= GATE_PATIENCE:  # locked out: taken ungated
                outside[i], missed = False, False
            if missed:
                misses[i] += 1
            elif mask[i]:
                misses[i] = 0
    for i in range(n):
        kept[i] = mask[i] and not outside[i]
        rejected += outside[i]
    return kept, rejected
