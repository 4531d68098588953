"""The MPC's quadratic programs as CasADi Functions, built once and called every tick.

Problem of one agent (``a_{-1}`` is the input applied just before the solve)::

    min_a  sum_{k=1..N} q_p ||p_k - goal||^2 + q_N ||p_N - goal||^2
           + sum_{k=0..N-1} r_a ||a_k||^2 + r_da ||a_k - a_{k-1}||^2
    s.t.   A p_k <= b + r_k e         k = 1..N   (cell half-planes, K unit rows, padded 0.p <= 1)
           |v_k| <= v_max             k = 1..N-1 (inner octagon, 8 rows)
           v_N = 0                               (a safe stop inside the cell always exists)
           |a_k| <= a_max             k = 0..N-1 (inner octagon, 8 rows)

where ``e = max(A p_0 - b, 0)`` is the current excursion and ``r_k`` the recovery profile
(`oavc.controllers.mpc_model.recovery_profile`; zero unless ``recovery_steps`` > 0).

Two forms with one signature ``F(x0 (4,), A (K, 2), b (K,), goal (2,), a_prev (2,), u_init (2N,))
-> u (2N,)``: the dense condensed QP (`build_condensed_qp`, solved with ``daqp`` or ``qpOASES``)
and the sparse form with the states kept as variables (`build_sparse_qp`, an independent check of
the condensing, solved with OSQP or ipopt). Solvers never raise on failure: every answer is
checked (`oavc.controllers.mpc_verify.verify_plans`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from oavc.controllers.mpc_model import (
    MPCConfig,
    cost_matrices,
    octagon_rows,
    prediction_matrices,
    recovery_profile,
)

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
    The solver never raises on failure: check the answer (see `oavc.controllers.mpc.CellMPC`).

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
    if solver is None:  # the direct "daqp" path solves this same problem (mpc_daqp)
        solver = "daqp" if config.solver == "casadi-daqp" else config.solver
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


def build_qp(config: MPCConfig) -> ca.Function:
    """The problem of ``config`` as a CasADi Function (dense for daqp and qpOASES).

    Parameters
    ----------
    config : MPCConfig
        Horizon, limits, weights, rows and solver.

    Returns
    -------
    casadi.Function
        See `build_condensed_qp` for the signature.
    """
    if config.solver in ("daqp", "casadi-daqp", "qpoases"):
        return build_condensed_qp(config)
    return build_sparse_qp(config, config.solver)
