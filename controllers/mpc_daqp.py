"""The MPC's condensed QP built in numpy for all agents at once and solved with daqp directly.

Same problem as `oavc.controllers.mpc_qp.build_condensed_qp` (rows, bounds and cost term by term),
without CasADi in the loop:

- **Factored once.** The Hessian H is constant for fixed weights: ``H = L L'`` is factored when the
  controller is built. With ``U = L'^-1 w`` the QP becomes daqp's least-distance form
  ``min 1/2 |w|^2 + (L^-1 f)' w  s.t.  lower <= A L'^-1 w <= upper`` with H = I, for which daqp
  skips its own factorization and forms its internal matrices by a copy (with the real H it would
  multiply every row by ``L'^-1`` on each update). The input bounds
  ``|a_k,x|, |a_k,y| <= a_max cos(pi/8)`` become ordinary rows (rows of ``L'^-1``).
- **Constant rows stored.** Only the cell rows ``kron(I_N, A_cell) G_p L'^-1`` change per agent
  (one (K, 2) x (2, N 2N) product); the speed, rest and acceleration rows are computed once, the
  bounds for all agents at once. The gradient is linear in
  ``(p_0 - goal, v_0, a_prev)``: one (6, 2N) matrix, one product per tick.
- **Only the rows in use.** The cell rows are laid out by cell row (its N steps together), so an
  agent's used rows are a prefix of its rows and daqp gets just those: the constant rows and N per
  edge of the agent's cell (cells have about 5 edges, at most 8 were seen, of the 16 rows the loop
  allows). Speed rows at steps where the rest at N is too close to allow that speed anyway,
  ``(N - k) dt a_max <= v_max cos(pi/8)``, cannot bind and are left out (the last 5 of 19 at the
  defaults); the plans are verified against every row anyway.
- **Small working set.** One daqp workspace and one constraint matrix per row count, shared by
  the agents with that count: an agent's cell rows are formed into it just before its solve
  (measured with 50 agents: 6x faster than one matrix and one workspace per agent, which left the
  caches). The workspace is driven through daqp's C functions, renewing only the cell rows of its
  normalized matrix, one compiled pass per row count and tick
  (`oavc.controllers.mpc_workspace`).
- **Warm start.** Each agent starts from the active set of its own previous solve, kept by the
  controller and handed to daqp as constraint senses, rows matched by identity (measured on
  paper_moving_target: about 3 iterations per solve instead of about 20 from scratch).
  A warm start that daqp rejects is retried from scratch. The warm start is part of the
  controller's state, so a run stays deterministic (same inputs in the same order give the same
  answers).

Leaving out, per agent and tick, the rows that provably cannot bind (reach of p_k and v_k under the
acceleration and speed limits and the rest at N) was measured too, twice: it left 184 of 229 rows
per solve on paper_moving_target's calls, the same plans, but gathering the kept rows cost more
than daqp saved (0.124 against 0.091 ms per agent-solve, CPU, same run), so it was dropped.

A solver exit flag below 1 gives NaN inputs, so the plan fails verification
(`oavc.controllers.mpc_verify.verify_plans`, unchanged); the CasADi path left that to verification
alone.

Compiled passes (numba, ``cache=True``; issue 12): the bounds of every agent's speed, rest and cell
rows and the gradient's inputs (`_fill_bounds`), the row count and the warm-start senses are one
compiled pass each, with the numpy formulation's operations in its order (the same bounds bit for
bit: tests/test_mpc_kernels.py). The products that numpy hands to BLAS (``A p_0``, ``A v_0``, the
speed normals, the gradient, ``w -> U``) stay numpy calls: a kernel would sum them
in its own order (and BLAS may fuse multiply-adds), and daqp would see other last bits.

Where the time of a solve went through ``daqp.Model`` (paper_moving_target's 4,016 calls, CPU,
measured on the loaded machine): daqp's ``update`` about 30 us (it copies and normalizes every
one of the ~229 rows, 40 columns, each call; the warm working set has only ~4 rows, 2 iterations
warm against 6 from scratch), its ``solve`` about 10 us, the cell-row product about 5 us.
Driving daqp's C functions through ctypes with the same full update measured no faster (1.12
against 1.10 ms per tick); what the compiled pass of `oavc.controllers.mpc_workspace` saves is
the constant rows' copy and normalization, most of daqp's ``update_d`` (several rows at a time
there) and the Python per agent: on the recorded calls of real runs (CPU, median,
A/B alternating in one shell) 0.75 -> 0.43 ms per MPC tick on paper_moving_target (75 -> 43 us
per agent-solve), 5.8 -> 2.3 ms at n = 100, m = 300 (58 -> 23 us), the same plans bit for bit.
The Python around the solves then went too (issue 12, 4th pass): the agents are grouped by row
count with plain Python on their ~10 sizes (``np.unique`` and one ``flatnonzero`` per size cost
more), the gradient's inputs are written by the bounds pass into a kept buffer (no ``hstack``), and
`oavc.controllers.mpc` returns early on a tick where every agent was solved and verified: replaying
the 400 recorded calls of paper_moving_target (CPU, median, alternating in one shell) 0.40 -> 0.31
ms per tick.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from oavc.controllers.mpc_model import (
    MPCConfig,
    cost_matrices,
    maximum_zero,
    octagon_rows,
    prediction_matrices,
    recovery_profile,
)
from oavc.controllers.mpc_workspace import Workspace

DAQP_SETTINGS = {"primal_tol": 1e-9}  # as the CasADi path (mpc_qp._QP_OPTIONS): see there
_ACTIVE, _LOWER = 1, 2  # daqp's constraint sense flags
_NO_BOUND = 1e30  # daqp's infinity (DAQP_INF)


class LeastDistanceQP:
    """The condensed QP of every agent, solved with daqp (one workspace per agent).

    Parameters
    ----------
    config : MPCConfig
        Horizon, limits, weights and the most cell rows K (``n_halfplanes``).
    n_agents : int
        Agents n.
    warm_start : bool
        Start each agent from the active set of its previous solve (False: always from scratch).

    Attributes
    ----------
    iterations, solves, rows_used : int
        daqp iterations, daqp calls and rows handed to daqp since construction (benchmarks).
    """

    def __init__(self, config: MPCConfig, n_agents: int, warm_start: bool = True):
        self.config, self.n_agents, self.warm_start = config, n_agents, warm_start
        n_steps, n_inputs, n_rows = config.horizon, 2 * config.horizon, config.n_halfplanes
        pred = prediction_matrices(n_steps, config.dt)
        hessian, weights, _ = cost_matrices(config)
        lower = np.linalg.cholesky(hessian)
        lower_inv = np.linalg.solve(lower, np.eye(n_inputs))  # L^-1
        self.to_inputs = np.ascontiguousarray(lower_inv)  # U' = w' L^-1 (rows: agents)
        # f = 2 G_p' W (P(0) - goal) - 2 r_da (a_prev, 0, ..., 0),
        # P(0) - goal = repeat(p0 - goal) + kron(times, v0)
        weighted = 2.0 * pred.position_gain.T * weights
        eye = np.eye(2)
        first_step = np.zeros((n_inputs, 2))
        first_step[:2] = eye
        gradient = np.hstack(
            [
                weighted @ np.tile(eye, (n_steps, 1)),
                weighted @ np.kron(pred.step_times[:, None], eye),
                -2.0 * config.accel_change_weight * first_step,
            ]
        )
        self._gradient_w = (lower_inv @ gradient).T  # (6, 2N): L^-1 f from (p0 - goal, v0, a_prev)
        # (2, N 2N): column block k maps a cell normal to the row of p_k (times L'^-1)
        basis = (pred.position_gain @ lower_inv.T).reshape(n_steps, 2, n_inputs)
        self._cell_basis = np.ascontiguousarray(basis.transpose(1, 0, 2).reshape(2, -1))
        self._step_times = pred.step_times
        self._recovery = recovery_profile(config)
        normals_v, self._bound_v = octagon_rows(config.max_speed)
        self._normals_v = np.ascontiguousarray(normals_v[:4].T)  # (2, 4): two-sided rows
        normals_a, bound_a = octagon_rows(config.max_accel)
        # Speed rows at steps k where rest at N is too close to allow the speed anyway,
        # (N - k) dt a_max <= v_max cos(pi/8), cannot bind (|v_k| = |v_N - v_k| is at most that):
        # left out. Steps 1..n_speed keep them (14 of 19 at the defaults' nominal 0.8 a_max).
        stop_reach = (n_steps - np.arange(1, n_steps)) * config.dt * config.max_accel
        self._n_speed = n_speed = int(np.count_nonzero(stop_reach > self._bound_v - 1e-9))
        rows_speed = np.kron(np.eye(n_speed), normals_v[:4]) @ pred.velocity_gain[: 2 * n_speed]
        rows_accel = np.kron(np.eye(n_steps), normals_a[[1, 3]])
        # Row layout of every agent's problem: input bounds, acceleration diagonals, speed
        # (4 per step k < N), v_N = 0, then the cell rows (for each used cell row, N steps).
        constant_rows = np.vstack(
            [np.eye(n_inputs), rows_accel, rows_speed, pred.velocity_gain[-2:]]
        )
        n_accel = n_inputs + rows_accel.shape[0]
        self._speed = slice(n_accel, n_accel + rows_speed.shape[0])
        self._rest = slice(self._speed.stop, self._speed.stop + 2)
        self._cell_start = self._rest.stop
        n_full = self._cell_start + n_steps * n_rows
        self._constant_rows = constant_rows @ lower_inv.T
        self.upper = np.full((n_agents, n_full), _NO_BOUND)
        self.lower = np.full((n_agents, n_full), -_NO_BOUND)
        self.upper[:, :n_accel], self.lower[:, :n_accel] = bound_a, -bound_a
        self._speed_recovery = recovery_profile(config, speed=True)[:n_speed]
        self._cell_recovery = self._recovery if config.recovery_steps else self._recovery[:0]
        self._starts = (self._cell_start, self._speed.start, self._rest.start)
        self._offsets = np.empty((n_agents, 6))  # scratch of `data`
        # one daqp workspace per row count, shared by the agents of that count: the warm start is
        # each agent's own (its active set, passed in as constraint senses)
        self._workspaces: dict[int, Workspace] = {}
        self._warm = np.zeros((n_agents, n_full), dtype=np.intc)
        self.iterations = self.solves = self.rows_used = 0
        self.used = np.zeros(n_agents, int)  # cell rows of each agent in the last call

    def data(self, state, unit_a, unit_b, goal, a_prev) -> tuple[np.ndarray, int]:
        """Fill every agent's bounds (its cell rows are formed by its workspace).

        Returns
        -------
        linear : np.ndarray
            ``L^-1 f``, shape (n, 2N).
        n_used : int
            Rows written: the constant rows, then N per cell row up to the most any agent uses.
        """
        p0, v0 = state[:, :2], state[:, 2:]
        self.used = _count_rows(unit_a)  # cell rows of each agent (used rows first)
        used_rows = max(int(self.used.max(initial=0)), 1)
        cell_a = unit_a[:, :used_rows]  # used rows come first
        a_p0 = (cell_a @ p0[:, :, None])[:, :, 0]  # (n, K)
        a_v0 = (cell_a @ v0[:, :, None])[:, :, 0]
        speed_now = v0 @ self._normals_v  # (n, 4)
        _fill_bounds(
            unit_b, a_p0, a_v0, self._step_times, self._cell_recovery, speed_now, self._bound_v,
            self._speed_recovery, state, goal, a_prev, self._starts, self.upper, self.lower,
            self._offsets,
        )  # fmt: skip
        linear = self._offsets @ self._gradient_w
        return linear, self._cell_start + used_rows * self.config.horizon

    def solve(self, state, unit_a, unit_b, goal, a_prev, agents) -> np.ndarray:
        """Inputs of ``agents`` (indices), shape (len(agents), N, 2); NaN where daqp failed.

        The arrays cover every agent (shapes (n, ...)); only ``agents`` are solved.
        """
        linear, n_used = self.data(state, unit_a, unit_b, goal, a_prev)
        # agent i's rows: the constant ones and N per used cell row (its used rows come first)
        agents = np.asarray(agents, dtype=np.intp)
        sizes = (self._cell_start + self.config.horizon * self.used[agents]).tolist()
        solutions = np.empty((len(agents), 2 * self.config.horizon))
        multipliers = np.zeros((len(agents), n_used))
        groups: dict[int, list[int]] = {}
        for j, size in enumerate(sizes):
            groups.setdefault(size, []).append(j)
        for size in sorted(groups):  # each workspace sees its agents in their order
            members = np.array(groups[size], dtype=np.intp)
            workspace, first_set_up = self._workspaces.get(size), False
            if workspace is None:
                first_set_up = True
                workspace = self._workspaces[size] = self._workspace(
                    agents[members[0]], unit_a, linear, size
                )
            self.iterations += workspace.solve(
                members, agents, unit_a, self._cell_basis, linear, self.upper, self.lower,
                self._warm, first_set_up, solutions, multipliers,
            )  # fmt: skip
        self.solves += len(agents)
        self.rows_used += sum(sizes)
        if self.warm_start:  # next time, each agent starts from this active set (rows by identity)
            _active_set(multipliers, agents, self._warm)
        return (solutions @ self.to_inputs).reshape(len(agents), self.config.horizon, 2)

    def _workspace(self, i: int, unit_a, linear, size: int) -> Workspace:
        """The daqp workspace for ``size`` rows, set up with agent i's problem (its cell rows
        formed in the workspace's matrix, which the later agents of that size reuse)."""
        rows = np.zeros((size, 2 * self.config.horizon))
        rows[: self._cell_start] = self._constant_rows
        cell = rows[self._cell_start :].reshape(-1, self._cell_basis.shape[1])
        np.matmul(unit_a[i, : len(cell)], self._cell_basis, out=cell)
        return Workspace(
            rows, self._cell_start, linear[i], self.upper[i, :size], self.lower[i, :size],
            self._warm[i, :size], DAQP_SETTINGS,
        )  # fmt: skip


@njit(cache=True)
def _fill_bounds(
    cell_b,
    a_p0,
    a_v0,
    step_times,
    recovery,
    speed_now,
    bound_v,
    speed_recovery,
    state,
    goal,
    a_prev,
    starts,
    upper,
    lower,
    offsets,
):  # pragma: no cover - compiled; tested against the numpy formulation (tests/test_mpc_kernels.py)
    """The bounds of every agent's speed, rest and cell rows (the first ``a_p0.shape[1]`` cell
    rows, N steps each) into ``upper`` and ``lower``, element by element with the operations of
    the numpy formulation in its order (so the same values bit for bit):

    - cell row j, step k: ``A p_k <= b + r_k e`` with ``e = max(A p_0 - b, 0)`` gives
      ``A G_p,k U <= -t_k A v_0 + (b - A p_0) + r_k max(-(b - A p_0), 0)`` (``recovery`` empty:
      R = 0, no allowance term);
    - speed row (step k, normal j): ``-bound - r_k e_lo <= n.v_k <= bound + r_k e_hi``, the
      excesses ``e`` of the current speed over the octagon;
    - rest: ``v_N = 0``, i.e. ``G_v,N U = -v_0``;

    and the gradient's inputs ``(p_0 - goal, v_0, a_prev)`` of every agent into ``offsets`` (its
    row ``i`` is agent i's; ``state`` holds ``(p_0, v_0)``).
    """
    cell_start, speed_start, rest_start = starts
    n_steps, n_speed = step_times.shape[0], speed_recovery.shape[0]
    for i in range(a_p0.shape[0]):
        for j in range(a_p0.shape[1]):
            offset = cell_b[i, j] - a_p0[i, j]
            column = cell_start + j * n_steps
            for k in range(n_steps):
                bound = a_v0[i, j] * -step_times[k] + offset
                if recovery.shape[0]:
                    bound = bound + recovery[k] * maximum_zero(-offset)
                upper[i, column + k] = bound
        for j in range(4):
            speed = speed_now[i, j]
            excess_hi = maximum_zero(speed - bound_v)
            excess_lo = maximum_zero(-speed - bound_v)
            for k in range(n_speed):
                column = speed_start + 4 * k + j
                upper[i, column] = speed_recovery[k] * excess_hi + (bound_v - speed)
                lower[i, column] = speed_recovery[k] * -excess_lo - (bound_v + speed)
        for c in range(2):
            upper[i, rest_start + c] = -state[i, 2 + c]
            lower[i, rest_start + c] = -state[i, 2 + c]
            offsets[i, c] = state[i, c] - goal[i, c]
            offsets[i, 2 + c] = state[i, 2 + c]
            offsets[i, 4 + c] = a_prev[i, c]


@njit(cache=True)
def _active_set(
    multipliers, agents, warm
):  # pragma: no cover - compiled; tested in test_mpc_kernels
    """daqp's constraint senses of each solved agent's active set into its row of ``warm``:
    ``(lam != 0) ACTIVE + (lam < 0) LOWER`` for its first ``multipliers.shape[1]`` rows."""
    for j in range(agents.shape[0]):
        for k in range(multipliers.shape[1]):
            lam = multipliers[j, k]
            warm[agents[j], k] = (_ACTIVE if lam != 0.0 else 0) + (_LOWER if lam < 0.0 else 0)


@njit(cache=True)
def _count_rows(unit_a):  # pragma: no cover - compiled; tested in tests/test_mpc_kernels.py
    """``unit_a.any(axis=2).sum(axis=1)``: rows with a nonzero (or NaN) entry, per agent."""
    counts = np.zeros(unit_a.shape[0], dtype=np.int64)
    for i in range(unit_a.shape[0]):
        for k in range(unit_a.shape[1]):
            if unit_a[i, k, 0] != 0.0 or unit_a[i, k, 1] != 0.0:
                counts[i] += 1
    return counts


def solve_cold(config: MPCConfig, state, cell_a, cell_b, goal, a_prev) -> np.ndarray:
    """One agent's inputs (N, 2) from scratch (no warm start): tests and benchmarks.

    Parameters
    ----------
    config : MPCConfig
        Problem (``n_halfplanes`` rows).
    state : np.ndarray
        (p, v), shape (4,).
    cell_a, cell_b : np.ndarray
        Unit cell rows (K, 2), used rows first, and offsets (K,).
    goal, a_prev : np.ndarray
        Goal and the input applied before the solve, shape (2,) each.

    Returns
    -------
    np.ndarray
        Inputs, m/s^2, shape (N, 2); NaN where daqp failed.
    """
    qp = LeastDistanceQP(config, 1, warm_start=False)
    return qp.solve(state[None], cell_a[None], cell_b[None], goal[None], a_prev[None], [0])[0]
