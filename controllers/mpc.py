"""Model predictive control that keeps each drone's planned path inside its cell.

Model (planar double integrator, exact zero-order hold with step ``dt``)::

    p_{k+1} = p_k + dt v_k + dt^2/2 a_k,        v_{k+1} = v_k + dt a_k

State ``x_k = (p_k, v_k)`` in R^4 (m, m/s), input ``a_k`` in R^2 (m/s^2), horizon ``N``.
Problem solved every MPC tick for every agent (one QP per agent)::

    min_a  sum_{k=1..N} q_p ||p_k - goal||^2 + q_N ||p_N - goal||^2
           + sum_{k=0..N-1} r_a ||a_k||^2 + r_da ||a_k - a_{k-1}||^2
    s.t.   A p_k <= b                 k = 1..N   (cell half-planes, K rows, padded 0.p <= 1)
           |v_k| <= v_max             k = 1..N-1 (inner octagon, 8 rows)
           v_N = 0                               (a safe stop inside the cell always exists)
           |a_k| <= a_max             k = 0..N-1 (inner octagon, 8 rows)

``a_{-1}`` is the input applied just before the solve (the previous plan at time t).
The current position p_0 is not constrained: it is whatever tracking made it; by default p_1..p_N
must be inside (a slightly-outside drone is brought back in one step, or the solve falls back).
Optionally (``recovery_steps`` R > 0), where p_0 is outside a row of its cell by e > 0 (tracking
error), that row's bound at step k is relaxed to
``b + e max(0, 1 - (k-1)/R)`` (R = ``recovery_steps``): the plan never goes farther out than the
drone already is and is back inside from step R+1 on. With p_0 inside (e = 0) every p_1..p_N is
hard-constrained to the cell. The speed rows are always relaxed the same way (R >= 3) when |v_0|
exceeds the limit.
Only the grid points are constrained: between them the constant-acceleration arc bulges at most
``a_max dt^2 / 8`` beyond its chord (2.5 mm at the defaults), which the cell margin must cover
(DESIGN).

The norm limits are replaced by the regular octagon inscribed in the disc (vertices on the circle,
facets at distance ``limit cos(pi/8)``): an INNER approximation, so every feasible plan respects the
true disc limit, at the price of 7.6% of the limit in the facet directions.

The states are eliminated (condensed): ``P = S x_0 + G_p U``, ``V = T x_0 + G_v U`` with
``U = (a_0, ..., a_{N-1})`` in R^{2N}. The Hessian is constant and positive definite (r_a > 0);
only the gradient, the cell rows and the bounds change per agent. The dense QP is built once as one
CasADi Function (mapped over agents) and solved with the ``daqp`` plugin: measured fastest, with
accuracy matching ipopt (benchmarks/mpc.py). Every answer is VERIFIED in numpy (cell, terminal
rest, limits); an unverified answer is a fallback: the agent follows its previous plan (inside its
previous cell, ending at rest), or, without one, brakes to rest as hard as the limits allow.

Warm start: the previous inputs shifted by one step are passed as the initial guess ``x0``. The
CasADi 3.8.2 daqp interface ignores it (it sets up and solves from scratch each call; measured: no
change in solve time); qpOASES, OSQP and ipopt use it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

SOLVERS = ("daqp", "qpoases", "osqp", "ipopt")
STATUS_OK = "ok"
STATUS_EMERGENCY = "emergency"  # solved and verified with the full acceleration limit
STATUS_FAILED = "failed"  # the solver gave no plan that passed verification (infeasible or failed)
STATUS_INVALID_CELL = "invalid_cell"  # empty cell (a zero row with b < 0) or non-finite rows
STATUS_INACTIVE = "inactive"  # the caller flagged the agent inactive
SPEED_RECOVERY_STEPS = 3  # steps over which a speed above the limit must be brought back
ROW_VARIANT = 8  # rows of the smaller QP variant (typical cells have <= 8 edges)
VERIFY_TOL = 1e-6  # m, m/s, m/s^2: slack allowed on every checked constraint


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
        QP plugin: "daqp" (dense, default), "qpoases" (dense), "osqp" or "ipopt" (sparse form).
    position_weight : float
        q_p, weight of ``||p_k - goal||^2`` on every stage, 1/m^2.
    terminal_weight : float
        q_N, extra weight of ``||p_N - goal||^2``, 1/m^2.
    accel_weight : float
        r_a, weight of ``||a_k||^2``, s^4/m^2 (must be > 0: it makes the Hessian definite).
    accel_change_weight : float
        r_da, weight of ``||a_k - a_{k-1}||^2``, s^4/m^2.
    batching : str
        "map": one CasADi Function mapped over all agents (one call); "loop": one call per agent.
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


@dataclass
class Plan:
    """Per-agent plans (arrays over agents) on a grid of step ``dt``.

    Agent i's plan starts at ``start_time[i]`` (= ``t0`` for a fresh solve; earlier, by less than
    ``dt``, for a plan carried over from a previous solve so that its grid is unchanged).

    Attributes
    ----------
    t0 : float
        Time the plan was made, s.
    accel : np.ndarray
        Piecewise-constant inputs, m/s^2, shape (n, N, 2).
    position : np.ndarray
        Predicted positions at the grid times, m, shape (n, N+1, 2) (``position[:, 0]`` initial).
    velocity : np.ndarray
        Predicted velocities at the grid times, m/s, shape (n, N+1, 2).
    dt : float
        Grid step, s.
    start_time : np.ndarray or None
        Start time of each agent's plan, s, shape (n,); None means all start at ``t0``.
    """

    t0: float
    accel: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    dt: float = 0.1
    start_time: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.start_time is None:
            self.start_time = np.full(self.accel.shape[0], float(self.t0))
        # Lookup tables for ``reference`` (called every physics step): one extra grid point at the
        # end of the horizon holds the rest state (zero input, zero velocity), so that past the
        # horizon the same formula gives ``position[:, N]`` at rest. Plans are not mutated.
        n_agents = self.accel.shape[0]
        self._accel_table = np.concatenate([self.accel, np.zeros((n_agents, 1, 2))], axis=1)
        self._velocity_table = self.velocity.copy()
        self._velocity_table[:, -1] = 0.0
        self._rows = np.arange(n_agents)

    @property
    def horizon(self) -> int:
        """Number of steps N of the plan."""
        return self.accel.shape[1]

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact double-integrator state along the plan at time t (vectorized over agents).

        After the horizon the reference is at rest at ``position[:, N]``.

        Parameters
        ----------
        t : float
            Time, s; must not be earlier than ``t0``.

        Returns
        -------
        position, velocity, accel : np.ndarray
            m, m/s, m/s^2, each shape (n, 2).
        """
        if not t >= self.t0 - 1e-9:
            raise ValueError(f"reference time {t} is before the plan time {self.t0}")
        elapsed = np.maximum(t - self.start_time, 0.0)
        step = np.minimum((elapsed / self.dt + 1e-9).astype(np.intp), self.accel.shape[1])
        tau = (elapsed - step * self.dt)[:, None]
        rows = self._rows
        accel = self._accel_table[rows, step]
        v_k = self._velocity_table[rows, step]
        position = self.position[rows, step] + (v_k + 0.5 * accel * tau) * tau
        velocity = v_k + accel * tau
        return position, velocity, accel


@dataclass
class MPCStep:
    """Result of one MPC call for all agents.

    Attributes
    ----------
    plan : Plan
        Plans to follow (fresh where ``ok``, fallback elsewhere).
    ok : np.ndarray
        True where a fresh plan was solved AND verified, shape (n,), bool.
    fallbacks : int
        Number of active agents that fell back in this call (invalid cell or failed solve).
    solve_time : float
        Wall time of the call, s.
    status : list[str]
        Per agent: "ok", "emergency" (nominal QP failed, the full-acceleration QP succeeded; also
        ``ok``), "failed", "invalid_cell" or "inactive".
    emergency : int
        Number of agents solved by the emergency tier in this call.
    """

    plan: Plan
    ok: np.ndarray
    fallbacks: int
    solve_time: float
    status: list[str] = field(default_factory=list)
    emergency: int = 0


# ----------------------------------------------------------------------------- prediction matrices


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
    velocities = velocity[:, None, :] + dt * np.concatenate(
        [np.zeros_like(accel[:, :1]), np.cumsum(accel, axis=1)], axis=1
    )
    steps = dt * velocities[:, :-1] + 0.5 * dt**2 * accel
    positions = position[:, None, :] + np.concatenate(
        [np.zeros_like(accel[:, :1]), np.cumsum(steps, axis=1)], axis=1
    )
    return positions, velocities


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


# ----------------------------------------------------------------------------- CasADi problems

_QP_OPTIONS: dict[str, dict] = {
    # daqp's default primal tolerance (1e-6) let degenerate plans (resting against a wall) differ
    # from ipopt by 1e-4 m/s^2; 1e-9 brings them to 2e-6 (tests/test_mpc.py)
    "daqp": {"error_on_fail": False, "daqp": {"primal_tol": 1e-9}},
    "qpoases": {"error_on_fail": False, "printLevel": "none", "sparse": False},
    "osqp": {"error_on_fail": False, "osqp": {"verbose": False}},
    "ipopt": {
        "error_on_fail": False,
        "print_time": False,
        "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10, "acceptable_tol": 1e-10},
    },
}


def _symbolic_inputs(config: MPCConfig) -> list[ca.MX]:
    """Symbols (x0 (4), A (K, 2), b (K), goal (2), a_prev (2), u_init (2N)) of the QP Function."""
    n_rows, n_inputs = config.n_halfplanes, 2 * config.horizon
    return [
        ca.MX.sym("x0", 4),
        ca.MX.sym("A", n_rows, 2),
        ca.MX.sym("b", n_rows),
        ca.MX.sym("goal", 2),
        ca.MX.sym("a_prev", 2),
        ca.MX.sym("u_init", n_inputs),
    ]


def build_condensed_qp(config: MPCConfig, solver: str | None = None) -> ca.Function:
    """Build the dense condensed QP of one agent as a CasADi Function (once; call many times).

    Signature ``F(x0 (4,), A (K, 2), b (K,), goal (2,), a_prev (2,), u_init (2N,)) -> u (2N,)``,
    x0 = (p, v); A must have unit (or zero) rows; u is the stacked inputs (a_0, ..., a_{N-1}).
    The solver never raises on failure: check the answer (see `CellMPC`).

    Parameters
    ----------
    config : MPCConfig
        Horizon, limits, weights, rows.
    solver : str, optional
        Dense QP plugin ("daqp" or "qpoases"); default ``config.solver``.

    Returns
    -------
    casadi.Function
    """
    solver = config.solver if solver is None else solver
    if solver not in ("daqp", "qpoases"):
        raise ValueError(f"dense condensed QP supports 'daqp' or 'qpoases', got {solver!r}")
    n_inputs = 2 * config.horizon
    hessian, _, _ = cost_matrices(config)
    symbols = [ca.SX.sym(arg.name(), arg.sparsity()) for arg in _symbolic_inputs(config)]
    data = ca.Function("cell_qp_data", symbols[:5], list(_condensed_data(config, *symbols[:5])))
    args = _symbolic_inputs(config)
    gradient, a_mat, lower, upper = data(*args[:5])
    input_bound = octagon_rows(config.max_accel)[1] * np.ones(n_inputs)
    qp = ca.conic(
        "cell_qp",
        solver,
        {"h": ca.Sparsity.dense(n_inputs, n_inputs), "a": ca.Sparsity.dense(*a_mat.shape)},
        _QP_OPTIONS[solver],
    )
    sol = qp(
        h=ca.DM(hessian),
        g=gradient,
        a=a_mat,
        lba=lower,
        uba=upper,
        lbx=-input_bound,
        ubx=input_bound,
        x0=args[5],
    )
    return ca.Function(
        "cell_mpc", args, [sol["x"]], ["x0", "A", "b", "goal", "a_prev", "u_init"], ["u"]
    )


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


def _condensed_data(config: MPCConfig, x0, cell_a, cell_b, goal, a_prev):
    """Gradient, constraint matrix and row bounds of the condensed QP (symbolic, SX).

    Rows: cell (K N), speed octagon as 4 two-sided rows per step k = 1..N-1, v_N = 0 (2 rows),
    acceleration octagon diagonals (2 two-sided rows per step; its axis rows are bounds on U).
    """
    n_steps, n_inputs = config.horizon, 2 * config.horizon
    pred = prediction_matrices(n_steps, config.dt)
    _, weights, _ = cost_matrices(config)
    p0, v0 = x0[:2], x0[2:]
    times = ca.DM(pred.step_times)
    offset = ca.repmat(p0 - goal, n_steps, 1) + ca.kron(times, v0)  # P - goal at U = 0
    e_prev = ca.vertcat(a_prev, ca.DM.zeros(n_inputs - 2))
    # f = 2 G_p' W (P(0) - goal) - 2 r_da (a_prev, 0, ..., 0)
    gradient = 2.0 * ca.mtimes(ca.DM(pred.position_gain.T * weights), offset)
    gradient -= 2.0 * config.accel_change_weight * e_prev
    normals_v, bound_v = octagon_rows(config.max_speed)
    normals_a, bound_a = octagon_rows(config.max_accel)
    rows_cell = ca.mtimes(ca.kron(ca.DM.eye(n_steps), cell_a), ca.DM(pred.position_gain))
    rows_speed = np.kron(np.eye(n_steps - 1), normals_v[:4]) @ pred.velocity_gain[:-2]
    rows_accel = np.kron(np.eye(n_steps), normals_a[[1, 3]])
    a_mat = ca.densify(
        ca.vertcat(rows_cell, ca.DM(rows_speed), ca.DM(pred.velocity_gain[-2:]), ca.DM(rows_accel))
    )
    # A (p0 + k dt v0 + G_p,k U) <= b + r_k e  ->  A G_p,k U <= b - A p0 - k dt A v0 + r_k e,
    # e = max(A p0 - b, 0) the current excursion, r_k the recovery profile
    excursion = ca.fmax(ca.mtimes(cell_a, p0) - cell_b, 0)
    ub_cell = ca.repmat(cell_b - ca.mtimes(cell_a, p0), n_steps, 1) - ca.kron(
        times, ca.mtimes(cell_a, v0)
    )
    ub_cell += ca.kron(ca.DM(recovery_profile(config)), excursion)
    # speed rows: -bound - r_k e_lo <= n.v_k <= bound + r_k e_hi (e: current excess over octagon)
    speed_now = ca.mtimes(ca.DM(normals_v[:4]), v0)
    speed_shift = ca.repmat(speed_now, n_steps - 1, 1)
    speed_profile = ca.DM(recovery_profile(config, speed=True)[:-1])
    excess_hi = ca.kron(speed_profile, ca.fmax(speed_now - bound_v, 0))
    excess_lo = ca.kron(speed_profile, ca.fmax(-speed_now - bound_v, 0))
    n_cell, n_accel = rows_cell.shape[0], rows_accel.shape[0]
    upper = ca.vertcat(
        ub_cell, bound_v - speed_shift + excess_hi, -v0, ca.DM.ones(n_accel) * bound_a
    )
    lower = ca.vertcat(
        -ca.inf * ca.DM.ones(n_cell),
        -bound_v - speed_shift - excess_lo,
        -v0,
        -ca.DM.ones(n_accel) * bound_a,
    )
    return gradient, a_mat, lower, upper


def build_sparse_qp(config: MPCConfig, solver: str = "ipopt") -> ca.Function:
    """Build the same problem in sparse form (states kept as variables): an independent check.

    Same signature as `build_condensed_qp`. The dynamics are equality constraints, so this also
    checks the condensing. Plugins: "osqp", "ipopt" (through nlpsol), or any sparse conic plugin.

    Parameters
    ----------
    config : MPCConfig
        Horizon, limits, weights, rows.
    solver : str
        Plugin name.

    Returns
    -------
    casadi.Function
    """
    n_steps = config.horizon
    u, p, v = (ca.SX.sym(name, 2, n_steps) for name in ("u", "p", "v"))
    x0, cell_a, cell_b = ca.SX.sym("x0", 4), ca.SX.sym("A", config.n_halfplanes, 2), None
    cell_b, goal, a_prev = (
        ca.SX.sym("b", config.n_halfplanes),
        ca.SX.sym("g", 2),
        ca.SX.sym("ap", 2),
    )
    p_prev, v_prev, u_prev = x0[:2], x0[2:], a_prev
    normals_v, bound_v = octagon_rows(config.max_speed)
    excursion = ca.fmax(ca.mtimes(cell_a, p_prev) - cell_b, 0)
    speed_excess = ca.fmax(ca.mtimes(ca.DM(normals_v), v_prev) - bound_v, 0)
    recovery = recovery_profile(config)
    speed_recovery = recovery_profile(config, speed=True)
    cost, dynamics, inequalities = 0, [], []
    normals_a, bound_a = octagon_rows(config.max_accel)
    dt = config.dt
    for k in range(n_steps):
        a_k = u[:, k]
        dynamics += [
            p[:, k] - (p_prev + dt * v_prev + 0.5 * dt**2 * a_k),
            v[:, k] - (v_prev + dt * a_k),
        ]
        weight = config.position_weight + (config.terminal_weight if k == n_steps - 1 else 0.0)
        cost += weight * ca.sumsqr(p[:, k] - goal) + config.accel_weight * ca.sumsqr(a_k)
        cost += config.accel_change_weight * ca.sumsqr(a_k - u_prev)
        inequalities += [
            ca.mtimes(cell_a, p[:, k]) - cell_b - recovery[k] * excursion,
            ca.mtimes(ca.DM(normals_a), a_k) - bound_a,
        ]
        if k < n_steps - 1:
            inequalities.append(
                ca.mtimes(ca.DM(normals_v), v[:, k]) - bound_v - speed_recovery[k] * speed_excess
            )
        p_prev, v_prev, u_prev = p[:, k], v[:, k], a_k
    dynamics.append(v[:, -1])
    decision = ca.vertcat(ca.vec(u), ca.vec(p), ca.vec(v))
    params = ca.vertcat(x0, ca.vec(cell_a), cell_b, goal, a_prev)
    constraints = ca.vertcat(*dynamics, *inequalities)
    n_eq = ca.vertcat(*dynamics).shape[0]
    problem = {"x": decision, "p": params, "f": cost, "g": constraints}
    if solver == "ipopt":
        inner = ca.nlpsol("cell_nlp", "ipopt", problem, _QP_OPTIONS["ipopt"])
    else:
        inner = ca.qpsol("cell_sparse_qp", solver, problem, _QP_OPTIONS.get(solver, {}))
    upper = np.concatenate([np.zeros(n_eq), np.zeros(constraints.shape[0] - n_eq)])
    lower = np.concatenate([np.zeros(n_eq), -np.inf * np.ones(constraints.shape[0] - n_eq)])
    args = _symbolic_inputs(config)
    x_in, a_in, b_in, g_in, ap_in, u_init = args
    guess = ca.vertcat(u_init, ca.DM.zeros(4 * n_steps))
    sol = inner(x0=guess, p=ca.vertcat(x_in, ca.vec(a_in), b_in, g_in, ap_in), lbg=lower, ubg=upper)
    return ca.Function(
        "cell_mpc_sparse",
        args,
        [sol["x"][: 2 * n_steps]],
        ["x0", "A", "b", "goal", "a_prev", "u_init"],
        ["u"],
    )


# ----------------------------------------------------------------------------- checks and fallbacks


def normalize_cells(
    cell_a: np.ndarray, cell_b: np.ndarray, n_rows: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scale cell rows to unit normals and pad them to ``n_rows`` rows with ``0.p <= 1``.

    Parameters
    ----------
    cell_a : np.ndarray
        Normals, shape (n, K', 2), K' <= n_rows.
    cell_b : np.ndarray
        Offsets, m (after scaling), shape (n, K').
    n_rows : int
        K, rows of the QP.

    Returns
    -------
    unit_a : np.ndarray
        Shape (n, K, 2): unit rows first (in their given order), then padding and zero rows as 0.
    unit_b : np.ndarray
        Shape (n, K): offsets in metres, padding as 1.
    valid : np.ndarray
        Shape (n,), bool: False where a row is non-finite or a zero row has b < 0 (empty cell).
    """
    cell_a, cell_b = np.asarray(cell_a, dtype=float), np.asarray(cell_b, dtype=float)
    if cell_a.ndim != 3 or cell_a.shape[2] != 2 or cell_b.shape != cell_a.shape[:2]:
        raise ValueError(
            f"A must be (n, K', 2) and b (n, K'), got {cell_a.shape} and {cell_b.shape}"
        )
    n_agents, n_given = cell_b.shape
    if n_given > n_rows:
        raise ValueError(f"{n_given} cell half-planes given, the MPC was built for {n_rows}")
    finite = np.isfinite(cell_a).all(axis=(1, 2)) & np.isfinite(cell_b).all(axis=1)
    a_clean = np.where(np.isfinite(cell_a), cell_a, 0.0)
    b_clean = np.where(np.isfinite(cell_b), cell_b, 1.0)
    norms = np.linalg.norm(a_clean, axis=2)
    zero_row = norms <= 1e-12
    valid = finite & ~(zero_row & (b_clean < 0)).any(axis=1)
    scale = np.where(zero_row, 1.0, norms)
    unit_a = np.zeros((n_agents, n_rows, 2))
    unit_b = np.ones((n_agents, n_rows))
    order = np.argsort(zero_row, axis=1, kind="stable")  # used rows first, then padding
    rows = np.arange(n_agents)[:, None]
    unit_a[:, :n_given] = np.where(zero_row[..., None], 0.0, a_clean / scale[..., None])[
        rows, order
    ]
    unit_b[:, :n_given] = np.where(zero_row, 1.0, b_clean / scale)[rows, order]
    return unit_a, unit_b, valid


def halfplanes_from_vertices(cells: list[np.ndarray], n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-plane rows ``A q <= b`` of convex polygons given by counter-clockwise vertices.

    Parameters
    ----------
    cells : list of np.ndarray
        One (k, 2) array of counter-clockwise vertices per agent, m (as ``oavc.cells`` returns);
        a (0, 2) array (no free cell) gives the empty-cell row ``0.q <= -1``.
    n_rows : int
        Rows per agent K; unused rows are padded with ``0.q <= 1``.

    Returns
    -------
    A : np.ndarray
        Unit outward edge normals, shape (n, K, 2).
    b : np.ndarray
        Offsets, m, shape (n, K).
    """
    cell_a = np.zeros((len(cells), n_rows, 2))
    cell_b = np.ones((len(cells), n_rows))
    for i, vertices in enumerate(cells):
        vertices = np.asarray(vertices, dtype=float).reshape(-1, 2)
        edges = np.roll(vertices, -1, axis=0) - vertices
        lengths = np.linalg.norm(edges, axis=1)
        keep = lengths > 1e-12
        if len(vertices) < 3 or keep.sum() < 3:
            cell_b[i, 0] = -1.0  # no free cell (or a degenerate one): empty
            continue
        if keep.sum() > n_rows:
            raise ValueError(f"cell {i} has {keep.sum()} edges, more than the {n_rows} rows")
        normals = np.column_stack([edges[keep, 1], -edges[keep, 0]]) / lengths[keep, None]
        cell_a[i, : keep.sum()] = normals
        cell_b[i, : keep.sum()] = np.einsum("kd,kd->k", normals, vertices[keep])
    return cell_a, cell_b


def verify_plans(
    config: MPCConfig,
    unit_a: np.ndarray,
    unit_b: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    accel: np.ndarray,
    tol: float = VERIFY_TOL,
) -> np.ndarray:
    """Check plans against the cell, the terminal rest and the limits (independently of the QP).

    Parameters
    ----------
    config : MPCConfig
        Limits.
    unit_a, unit_b : np.ndarray
        Unit cell rows (n, K, 2) and offsets (n, K), m.
    positions, velocities : np.ndarray
        Predicted states, shape (n, N+1, 2).
    accel : np.ndarray
        Inputs, shape (n, N, 2).
    tol : float
        Allowed violation of each constraint (m, m/s, m/s^2).

    Returns
    -------
    np.ndarray
        Shape (n,), bool: True where every predicted position p_1..p_N satisfies A p <= b + tol
        (plus the decaying excursion allowance of `MPCConfig.recovery_steps` when p_0 is outside),
        |v_N| <= tol, the speed octagon holds for v_1..v_{N-1} and the acceleration octagon for
        every a_k.
    """
    normals_v, bound_v = octagon_rows(config.max_speed)
    normals_a, bound_a = octagon_rows(config.max_accel)
    excursion = np.maximum(np.einsum("nkd,nd->nk", unit_a, positions[:, 0]) - unit_b, 0.0)
    allowed = recovery_profile(config)[None, :, None] * excursion[:, None, :]
    slack = np.einsum("nkd,ntd->ntk", unit_a, positions[:, 1:]) - unit_b[:, None, :]
    inside = (slack <= allowed + tol).all(axis=(1, 2))
    speed_excess = np.maximum(velocities[:, 0] @ normals_v.T - bound_v, 0.0)  # (n, 8)
    speed_allowed = recovery_profile(config, True)[None, :-1, None] * speed_excess[:, None, :]
    speed_ok = (velocities[:, 1:-1] @ normals_v.T <= bound_v + speed_allowed + tol).all(axis=(1, 2))
    accel_ok = (accel @ normals_a.T <= bound_a + tol).all(axis=(1, 2))
    rest = np.linalg.norm(velocities[:, -1], axis=1) <= tol
    finite = np.isfinite(accel).all(axis=(1, 2)) & np.isfinite(positions).all(axis=(1, 2))
    return inside & speed_ok & accel_ok & rest & finite


def brake_inputs(velocity: np.ndarray, max_accel: float, horizon: int, dt: float) -> np.ndarray:
    """Inputs that brake to rest as hard as the limits allow, along the current velocity.

    Deceleration ``a_max cos(pi/8)`` (inside the acceleration octagon in every direction) opposite
    to the velocity, the last step shortened so the speed reaches exactly zero on the grid. A speed
    above ``a_max cos(pi/8) N dt`` does not reach rest within the horizon.

    Parameters
    ----------
    velocity : np.ndarray
        Current velocity, m/s, shape (n, 2).
    max_accel : float
        a_max, m/s^2.
    horizon : int
        N.
    dt : float
        Step, s.

    Returns
    -------
    np.ndarray
        Inputs, m/s^2, shape (n, N, 2).
    """
    decel = max_accel * math.cos(math.pi / 8)
    speed = np.linalg.norm(velocity, axis=1)
    direction = np.divide(
        velocity, speed[:, None], out=np.zeros_like(velocity), where=speed[:, None] > 0
    )
    removed_before = decel * dt * np.arange(horizon)  # speed removed before step k at full braking
    step_decel = np.clip((speed[:, None] - removed_before[None, :]) / dt, 0.0, decel)
    return -step_decel[:, :, None] * direction[:, None, :]


def continue_plan(plan: Plan, t: float) -> Plan:
    """The previous plan's continuation from time t, on its own grid (exact, same cell, same rest).

    Whole steps already elapsed are dropped and zero inputs appended (the plan ended at rest), so
    agent i's plan then starts at ``start_time[i]`` in (t - dt, t].

    Parameters
    ----------
    plan : Plan
        The previous plan.
    t : float
        Current time, s.

    Returns
    -------
    Plan
        Same shapes, ``t0 = t``.
    """
    n_agents, n_steps = plan.accel.shape[:2]
    elapsed = np.maximum(t - plan.start_time, 0.0)
    shift = np.minimum(np.floor(elapsed / plan.dt + 1e-9).astype(int), n_steps)
    index = np.arange(n_steps)[None, :] + shift[:, None]
    rows = np.arange(n_agents)[:, None]
    in_range = index < n_steps
    accel = np.where(in_range[..., None], plan.accel[rows, np.minimum(index, n_steps - 1)], 0.0)
    start_rows = np.arange(n_agents)
    positions, velocities = rollout(
        plan.position[start_rows, shift], plan.velocity[start_rows, shift], accel, plan.dt
    )
    ended = shift >= n_steps  # past the horizon: at rest at the final position
    positions[ended] = plan.position[ended, -1][:, None, :]
    velocities[ended] = 0.0
    return Plan(t, accel, positions, velocities, plan.dt, plan.start_time + shift * plan.dt)


# ----------------------------------------------------------------------------- the controller


class CellMPC:
    """Cell-constrained MPC for n agents: one QP Function built once, called every tick.

    Parameters
    ----------
    config : MPCConfig
        Problem definition and solver.
    n_agents : int
        Number of agents n (fixed: the Function is mapped over exactly n).

    Attributes
    ----------
    total_solves, total_fallbacks, total_emergency : int
        Active agent-solves, fallbacks and emergency-tier solves since construction.
    """

    def __init__(self, config: MPCConfig, n_agents: int):
        if not (isinstance(n_agents, int | np.integer) and n_agents >= 1):
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        self.config = config
        self.n_agents = int(n_agents)
        self.prediction = prediction_matrices(config.horizon, config.dt)
        self.nominal = replace(config, max_accel=config.nominal_accel_fraction * config.max_accel)
        # One Function per row count (8 and K): a call uses the smallest that holds every agent's
        # rows (padding does not change the answer; fewer rows make daqp faster).
        self._functions: dict[int, tuple[ca.Function, ca.Function | None]] = {}
        for n_rows in sorted({min(ROW_VARIANT, config.n_halfplanes), config.n_halfplanes}):
            single = self._build(replace(self.nominal, n_halfplanes=n_rows))
            mapped = single.map(self.n_agents) if config.batching == "map" else None
            self._functions[n_rows] = (single, mapped)
        self._emergency = self._build(config) if config.nominal_accel_fraction < 1 else None
        self._plan: Plan | None = None
        self.total_solves = 0
        self.total_fallbacks = 0
        self.total_emergency = 0

    @staticmethod
    def _build(config: MPCConfig) -> ca.Function:
        if config.solver in ("daqp", "qpoases"):
            return build_condensed_qp(config)
        return build_sparse_qp(config, config.solver)

    @property
    def plan(self) -> Plan | None:
        """The plan returned by the last call (None before the first)."""
        return self._plan

    def _check_state(self, position, velocity, goal) -> tuple[np.ndarray, ...]:
        arrays = []
        for name, value in (("position", position), ("velocity", velocity), ("goal", goal)):
            array = np.asarray(value, dtype=float)
            if array.shape != (self.n_agents, 2):
                raise ValueError(f"{name} must have shape ({self.n_agents}, 2), got {array.shape}")
            if not np.isfinite(array).all():
                raise ValueError(f"{name} contains non-finite values")
            arrays.append(array)
        return tuple(arrays)

    def _warm_start_and_previous_input(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Initial guess (previous inputs shifted by one step) and the input applied now."""
        n_steps = self.config.horizon
        if self._plan is None:
            return np.zeros((self.n_agents, n_steps, 2)), np.zeros((self.n_agents, 2))
        _, _, applied = self._plan.reference(t)
        guess = np.concatenate([self._plan.accel[:, 1:], np.zeros_like(self._plan.accel[:, :1])], 1)
        return guess, applied

    def _call_solver(self, state, unit_a, unit_b, goal, applied, guess) -> np.ndarray:
        """Solve all agents' QPs (one mapped call, or one call per agent); inputs (n, N, 2)."""
        n_steps, n_agents = self.config.horizon, self.n_agents
        flat_guess = guess.reshape(n_agents, 2 * n_steps)
        used = int((np.abs(unit_a).sum(axis=2) > 0).sum(axis=1).max())
        n_rows = min(k for k in self._functions if k >= used)
        single, mapped = self._functions[n_rows]
        unit_a, unit_b = unit_a[:, :n_rows], unit_b[:, :n_rows]
        if mapped is None:
            per_agent = [
                np.asarray(
                    single(state[i], unit_a[i], unit_b[i], goal[i], applied[i], flat_guess[i])
                )
                for i in range(n_agents)
            ]
            return np.hstack(per_agent).T.reshape(n_agents, n_steps, 2)
        stacked_a = unit_a.transpose(1, 0, 2).reshape(n_rows, 2 * n_agents)
        inputs = mapped(state.T, stacked_a, unit_b.T, goal.T, applied.T, flat_guess.T)
        return np.asarray(inputs).T.reshape(n_agents, n_steps, 2)

    def _fallback_plan(self, t: float, position: np.ndarray, velocity: np.ndarray) -> Plan:
        """Previous plan continued to t, or (first call) braking to rest from the current state."""
        if self._plan is not None:
            return continue_plan(self._plan, t)
        cfg = self.config
        accel = brake_inputs(velocity, cfg.max_accel, cfg.horizon, cfg.dt)
        positions, velocities = rollout(position, velocity, accel, cfg.dt)
        return Plan(t, accel, positions, velocities, cfg.dt)

    def solve(
        self,
        t: float,
        position: np.ndarray,
        velocity: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        goal: np.ndarray,
        active: np.ndarray | None = None,
    ) -> MPCStep:
        """Plan every agent's next N steps inside its cell.

        Parameters
        ----------
        t : float
            Current time, s (non-decreasing between calls).
        position, velocity : np.ndarray
            Current horizontal state, m and m/s, shape (n, 2). The current position is not
            constrained (it may be slightly outside the cell through tracking error); p_1..p_N are.
        A : np.ndarray
            Cell half-plane normals, shape (n, K', 2), K' <= K; rows need not be unit; zero rows
            with b >= 0 are ignored, a zero row with b < 0 marks an empty cell.
        b : np.ndarray
            Offsets, shape (n, K'): the cell is ``{q : A q <= b}``.
        goal : np.ndarray
            Goal (the density centroid), m, shape (n, 2). It may lie outside the cell.
        active : np.ndarray, optional
            Shape (n,), bool; inactive agents are not solved and follow their fallback.

        Returns
        -------
        MPCStep
            Plans (fresh where ``ok``, fallback elsewhere), per-agent status, fallback count (active
            agents only) and the wall time of the call.
        """
        start = time.perf_counter()
        position, velocity, goal = self._check_state(position, velocity, goal)
        unit_a, unit_b, valid = normalize_cells(A, b, self.config.n_halfplanes)
        if unit_a.shape[0] != self.n_agents:
            raise ValueError(f"A must cover {self.n_agents} agents, got {unit_a.shape[0]}")
        active = np.ones(self.n_agents, bool) if active is None else np.asarray(active, bool)
        if active.shape != (self.n_agents,):
            raise ValueError(f"active must have shape ({self.n_agents},), got {active.shape}")
        if self._plan is not None and t < self._plan.t0 - 1e-9:
            raise ValueError(f"time went backwards: {t} < {self._plan.t0}")
        to_solve = active & valid
        unit_a[~to_solve], unit_b[~to_solve] = 0.0, 1.0  # trivially feasible dummy problems
        guess, applied = self._warm_start_and_previous_input(t)
        state = np.hstack([position, velocity])
        accel = self._call_solver(state, unit_a, unit_b, goal, applied, guess)
        positions, velocities = rollout(position, velocity, accel, self.config.dt)
        ok = to_solve & verify_plans(self.nominal, unit_a, unit_b, positions, velocities, accel)
        rescued = self._solve_emergency(to_solve & ~ok, state, unit_a, unit_b, goal, applied)
        for i, agent_accel in rescued.items():
            accel[i] = agent_accel
        positions, velocities = rollout(position, velocity, accel, self.config.dt)
        emergency = np.zeros(self.n_agents, bool)
        emergency[list(rescued)] = True
        ok |= emergency
        plan = Plan(t, accel, positions, velocities, self.config.dt)
        if not ok.all():
            plan = _merge_plans(ok, plan, self._fallback_plan(t, position, velocity))
        status = np.where(ok, STATUS_OK, STATUS_FAILED).astype(object)
        status[emergency] = STATUS_EMERGENCY
        status[active & ~valid] = STATUS_INVALID_CELL
        status[~active] = STATUS_INACTIVE
        fallbacks = int((active & ~ok).sum())
        self.total_solves += int(active.sum())
        self.total_fallbacks += fallbacks
        self.total_emergency += len(rescued)
        self._plan = plan
        elapsed = time.perf_counter() - start
        return MPCStep(plan, ok, fallbacks, elapsed, list(status), len(rescued))

    def _solve_emergency(self, agents, state, unit_a, unit_b, goal, applied) -> dict:
        """Re-solve the given agents with the full acceleration limit; verified inputs by agent."""
        if self._emergency is None or not agents.any():
            return {}
        cfg, rescued = self.config, {}
        zero_guess = np.zeros(2 * cfg.horizon)
        for i in np.flatnonzero(agents):
            u = self._emergency(state[i], unit_a[i], unit_b[i], goal[i], applied[i], zero_guess)
            accel = np.asarray(u).reshape(1, cfg.horizon, 2)
            positions, velocities = rollout(state[None, i, :2], state[None, i, 2:], accel, cfg.dt)
            if verify_plans(
                cfg, unit_a[i : i + 1], unit_b[i : i + 1], positions, velocities, accel
            )[0]:
                rescued[int(i)] = accel[0]
        return rescued


def _merge_plans(use_first: np.ndarray, first: Plan, second: Plan) -> Plan:
    """Agent-wise choice between two plans with the same shapes and t0."""
    pick = use_first[:, None, None]
    return Plan(
        first.t0,
        np.where(pick, first.accel, second.accel),
        np.where(pick, first.position, second.position),
        np.where(pick, first.velocity, second.velocity),
        first.dt,
        np.where(use_first, first.start_time, second.start_time),
    )
