"""The MPC's model: its configuration, limits, prediction matrices, rollout and costs.

Model (planar double integrator, exact zero-order hold with step ``dt``)::

    p_{k+1} = p_k + dt v_k + dt^2/2 a_k,        v_{k+1} = v_k + dt a_k

State ``x_k = (p_k, v_k)`` in R^4 (m, m/s), input ``a_k`` in R^2 (m/s^2), horizon ``N``.
The states are eliminated (condensed): ``P = S x_0 + G_p U``, ``V = T x_0 + G_v U`` with
``U = (a_0, ..., a_{N-1})`` in R^{2N} (`prediction_matrices`). The cost (see `oavc.controllers.mpc`)
is ``1/2 U' H U + f' U`` with a constant Hessian H, positive definite when r_a > 0
(`cost_matrices`).

The norm limits are replaced by the regular octagon inscribed in the disc (vertices on the circle,
facets at distance ``limit cos(pi/8)``, `octagon_rows`): an INNER approximation, so every feasible
plan respects the true disc limit, at the price of 7.6% of the limit in the facet directions.

Numpy, and one compiled pass (`rollout`, numba, its numpy formulation kept in
tests/test_mpc_kernels.py): the QP built from these pieces is in `oavc.controllers.mpc_qp`, the
checks of its answers in `oavc.controllers.mpc_verify`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

SOLVERS = ("daqp", "casadi-daqp", "qpoases", "osqp", "ipopt")
SPEED_RECOVERY_STEPS = 3  # steps over which a speed above the limit must be brought back


def limits_from_vehicle(
    thrust_max: float,
    mass: float,
    gravity: float,
    tilt_max: float,
    safety_factor: float = 0.8,
) -> float:
    """Horizontal acceleration limit at which the collective thrust still holds altitude.

    ``a_max = safety_factor * min(g tan(tilt_max), sqrt((4 f_max / m)^2 - g^2))``: the first term is
    the tilt limit of the attitude loop, the second the thrust left over after cancelling gravity.
    The safety factor (default 0.8) leaves thrust for the attitude and altitude loops and for the
    tracking error the flight controller must correct.

    Parameters
    ----------
    thrust_max : float
        Maximum thrust of ONE rotor, N (the vehicle has four).
    mass : float
        Vehicle mass, kg.
    gravity : float
        Gravitational acceleration, m/s^2.
    tilt_max : float
        Largest tilt of the thrust axis from vertical, rad, in (0, pi/2).
    safety_factor : float
        Fraction of the physical limit to use, in (0, 1].

    Returns
    -------
    float
        a_max, m/s^2.
    """
    if not (thrust_max > 0 and mass > 0 and gravity > 0):
        raise ValueError("thrust_max, mass and gravity must be positive")
    if not 0 < tilt_max < math.pi / 2:
        raise ValueError(f"tilt_max must be in (0, pi/2) rad, got {tilt_max}")
    if not 0 < safety_factor <= 1:
        raise ValueError(f"safety_factor must be in (0, 1], got {safety_factor}")
    thrust_accel = 4.0 * thrust_max / mass
    if thrust_accel <= gravity:
        raise ValueError(f"thrust-to-weight {thrust_accel / gravity:.3f} <= 1: cannot hover")
    a_tilt = gravity * math.tan(tilt_max)
    a_thrust = math.sqrt(thrust_accel**2 - gravity**2)
    return safety_factor * min(a_tilt, a_thrust)


def octagon_rows(limit: float) -> tuple[np.ndarray, float]:
    """Inner octagon approximation of the disc ``|x| <= limit``.

    Parameters
    ----------
    limit : float
        Disc radius (m/s or m/s^2).

    Returns
    -------
    normals : np.ndarray
        Unit facet normals, shape (8, 2), at angles 0, 45, ..., 315 degrees.
    bound : float
        Right-hand side: ``normals @ x <= bound`` with ``bound = limit cos(pi/8)``; the octagon's
        vertices lie on the circle, so it is inside the disc.
    """
    angles = np.arange(8) * (np.pi / 4)
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    return normals, float(limit * math.cos(math.pi / 8))


@dataclass(frozen=True)
class MPCConfig:
    """Parameters of the cell MPC.

    Attributes
    ----------
    horizon : int
        Number of steps N.
    dt : float
        Step of the prediction grid, s.
    max_speed : float
        Speed limit v_max, m/s (scenario ``agents.max_speed``).
    max_accel : float
        Horizontal acceleration limit a_max, m/s^2 (see `limits_from_vehicle`).
    n_halfplanes : int
        Fixed number K of cell rows in the QP; smaller cells are padded with ``0.p <= 1``.
    solver : str
        "daqp" (default): the dense QP built in numpy and solved with daqp directly, warm-started
        (`oavc.controllers.mpc_daqp`); "casadi-daqp" and "qpoases": the same dense QP as one
        CasADi Function with that plugin; "osqp" or "ipopt": the sparse form through CasADi.
    position_weight : float
        q_p, weight of ``||p_k - goal||^2`` on every stage, 1/m^2.
    terminal_weight : float
        q_N, extra weight of ``||p_N - goal||^2``, 1/m^2.
    accel_weight : float
        r_a, weight of ``||a_k||^2``, s^4/m^2 (must be > 0: it makes the Hessian definite).
    accel_change_weight : float
        r_da, weight of ``||a_k - a_{k-1}||^2``, s^4/m^2.
    batching : str
        CasADi solvers only: "map": one Function mapped over all agents (one call); "loop": one
        call per agent.
    recovery_steps : int
        R. Where the current position is outside a cell row by e (tracking error), the predicted
        position p_k may exceed that row by at most ``e max(0, 1 - (k-1)/R)``: never farther out
        than now, back inside from step R+1 on. Inside the cell (e = 0) the constraints are the
        hard ones. R = 0 (default) makes p_1..p_N hard. Measured (benchmarks/mpc.py) R = 5 did not
        lower the fallback rate under tracking noise and doubled the worst excursion.
        The speed octagon rows are relaxed the same way by the current speed excess, with
        R >= `SPEED_RECOVERY_STEPS`.
    nominal_accel_fraction : float
        Plans are made with ``nominal_accel_fraction * max_accel``; an agent whose nominal QP fails
        is re-solved with the full ``max_accel`` (the emergency tier), so the reserve can absorb a
        cell that shrank or a tracking error. 1.0 disables the emergency tier.
    """

    horizon: int = 20
    dt: float = 0.1
    max_speed: float = 1.0
    max_accel: float = 2.0
    n_halfplanes: int = 16
    solver: str = "daqp"
    position_weight: float = 1.0
    terminal_weight: float = 10.0
    accel_weight: float = 0.05
    accel_change_weight: float = 0.2
    batching: str = "map"
    recovery_steps: int = 0
    nominal_accel_fraction: float = 0.8

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and self.horizon >= 2):
            raise ValueError(f"horizon must be an int >= 2, got {self.horizon!r}")
        if not (isinstance(self.n_halfplanes, int) and self.n_halfplanes >= 1):
            raise ValueError(f"n_halfplanes must be an int >= 1, got {self.n_halfplanes!r}")
        for name in ("dt", "max_speed", "max_accel", "accel_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("position_weight", "terminal_weight", "accel_change_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (isinstance(self.recovery_steps, int) and 0 <= self.recovery_steps <= self.horizon):
            raise ValueError(
                f"recovery_steps must be an int in [0, horizon], got {self.recovery_steps!r}"
            )
        if not 0 < self.nominal_accel_fraction <= 1:
            raise ValueError(
                f"nominal_accel_fraction must be in (0, 1], got {self.nominal_accel_fraction!r}"
            )
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.batching not in ("map", "loop"):
            raise ValueError(f"batching must be 'map' or 'loop', got {self.batching!r}")


@dataclass(frozen=True)
class Prediction:
    """Condensed prediction ``P = p_0 + dt k v_0 + G_p U``, ``V = v_0 + G_v U``.

    Attributes
    ----------
    position_gain : np.ndarray
        G_p, shape (2N, 2N): rows 2(k-1), 2(k-1)+1 give p_k, block j is ``dt^2 (k - j - 1/2) I``.
    velocity_gain : np.ndarray
        G_v, shape (2N, 2N): block (k, j) is ``dt I`` for j < k.
    step_times : np.ndarray
        ``k dt`` for k = 1..N, s, shape (N,).
    """

    position_gain: np.ndarray
    velocity_gain: np.ndarray
    step_times: np.ndarray


def prediction_matrices(horizon: int, dt: float) -> Prediction:
    """Exact ZOH prediction matrices of the planar double integrator.

    Parameters
    ----------
    horizon : int
        N, number of steps.
    dt : float
        Step, s.

    Returns
    -------
    Prediction
        Gains mapping the stacked inputs U (2N,) to positions and velocities at k = 1..N.
    """
    k = np.arange(1, horizon + 1)[:, None]
    j = np.arange(horizon)[None, :]
    lower = (j < k).astype(float)
    position_blocks = dt**2 * (k - j - 0.5) * lower  # (N, N) scalar blocks
    velocity_blocks = dt * lower
    eye = np.eye(2)
    return Prediction(
        position_gain=np.kron(position_blocks, eye),
        velocity_gain=np.kron(velocity_blocks, eye),
        step_times=dt * k[:, 0],
    )


def rollout(
    position: np.ndarray, velocity: np.ndarray, accel: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the double integrator exactly under piecewise-constant inputs.

    ``v_k = v_0 + dt (a_0 + ... + a_{k-1})``, ``p_k = p_0 + sum_{j<k} (dt v_j + dt^2/2 a_j)``,
    the sums running in step order (one compiled pass; its numpy formulation, cumulative sums
    along the horizon, is kept in tests/test_mpc_kernels.py and agrees bit for bit).

    Parameters
    ----------
    position, velocity : np.ndarray
        Initial state, m and m/s, shape (n, 2).
    accel : np.ndarray
        Inputs, m/s^2, shape (n, N, 2).
    dt : float
        Step, s.

    Returns
    -------
    positions, velocities : np.ndarray
        States at the grid times, shape (n, N+1, 2) each.
    """
    accel = np.ascontiguousarray(accel, dtype=np.float64)
    n_agents, n_steps = accel.shape[:2]
    start = np.empty((2, n_agents, 2))
    for k, (name, value) in enumerate((("position", position), ("velocity", velocity))):
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (n_agents, 2):
            raise ValueError(f"{name} must have shape ({n_agents}, 2), got {value.shape}")
        start[k] = value
    positions = np.empty((n_agents, n_steps + 1, 2))
    velocities = np.empty((n_agents, n_steps + 1, 2))
    _rollout(start, accel, float(dt), 0.5 * dt**2, positions, velocities)
    return positions, velocities


@njit(cache=True)
def _rollout(
    start, accel, dt, half_dt2, positions, velocities
):  # pragma: no cover - compiled; tested against the numpy formulation (tests/test_mpc_kernels.py)
    """`rollout` into ``positions`` and ``velocities``; ``start`` = (p_0, v_0), each (n, 2).

    The same operations in the same order as the cumulative sums: the first partial sum is the
    first term itself, the state at k = 0 is ``x_0 + 0.0`` (as ``x_0 + dt * 0``)."""
    n_agents, n_steps = accel.shape[0], accel.shape[1]
    for i in range(n_agents):
        for c in range(2):
            p0, v0 = start[0, i, c], start[1, i, c]
            velocities[i, 0, c] = v0 + dt * 0.0
            positions[i, 0, c] = p0 + 0.0
            accel_sum = 0.0
            step_sum = 0.0
            for k in range(n_steps):
                step = dt * velocities[i, k, c] + half_dt2 * accel[i, k, c]
                if k == 0:
                    accel_sum, step_sum = accel[i, k, c], step
                else:
                    accel_sum, step_sum = accel_sum + accel[i, k, c], step_sum + step
                velocities[i, k + 1, c] = v0 + dt * accel_sum
                positions[i, k + 1, c] = p0 + step_sum


@njit(cache=True)
def maximum_zero(x):  # pragma: no cover - compiled
    """``np.maximum(x, 0.0)`` in compiled code (NaN stays NaN)."""
    return x if (x > 0.0 or x != x) else 0.0


def cost_matrices(config: MPCConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant parts of the condensed cost ``1/2 U' H U + f' U``.

    Parameters
    ----------
    config : MPCConfig
        Weights and horizon.

    Returns
    -------
    hessian : np.ndarray
        H, shape (2N, 2N), symmetric positive definite.
    position_weights : np.ndarray
        Diagonal W of the position cost over the stacked positions, shape (2N,).
    difference : np.ndarray
        D with ``(D U)_k = a_k - a_{k-1}`` (a_{-1} term left out), shape (2N, 2N).
    """
    n_steps = config.horizon
    pred = prediction_matrices(n_steps, config.dt)
    weights = np.full(2 * n_steps, config.position_weight)
    weights[-2:] += config.terminal_weight
    difference = np.eye(2 * n_steps) - np.eye(2 * n_steps, k=-2)
    gain = pred.position_gain
    hessian = 2.0 * (
        gain.T @ (weights[:, None] * gain)
        + config.accel_weight * np.eye(2 * n_steps)
        + config.accel_change_weight * difference.T @ difference
    )
    return 0.5 * (hessian + hessian.T), weights, difference


def recovery_profile(config: MPCConfig, speed: bool = False) -> np.ndarray:
    """Fraction ``max(0, 1 - (k-1)/R)`` of the current excess allowed at k = 1..N, shape (N,).

    R is ``config.recovery_steps`` for the cell rows; for the speed rows (``speed=True``) it is at
    least `SPEED_RECOVERY_STEPS`: a drone faster than the limit (tracking error) is slowed down over
    a few steps rather than declared infeasible.
    """
    steps_allowed = config.recovery_steps
    if speed:
        steps_allowed = max(steps_allowed, SPEED_RECOVERY_STEPS)
    if steps_allowed == 0:
        return np.zeros(config.horizon)
    steps = np.arange(1, config.horizon + 1)
    return np.maximum(0.0, 1.0 - (steps - 1) / steps_allowed)
