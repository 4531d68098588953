"""Model predictive control that keeps each drone's planned path inside its cell.

Every controller tick, one QP per agent (`oavc.controllers.mpc_qp`) plans N steps of a planar
double integrator (`oavc.controllers.mpc_model`) toward the agent's goal with every predicted
position p_1..p_N inside its cell (hard linear constraints ``A p_k <= b``), speed and acceleration
limits (inner octagons) and rest at the end of the horizon (``v_N = 0``: a safe stop inside the
cell always exists).

The current position p_0 is not constrained: it is whatever tracking made it; by default p_1..p_N
must be inside (a slightly-outside drone is brought back in one step, or the solve falls back).
Optionally (``recovery_steps`` R > 0), where p_0 is outside a row of its cell by e > 0 (tracking
error), that row's bound at step k is relaxed to ``b + e max(0, 1 - (k-1)/R)``: the plan never goes
farther out than the drone already is and is back inside from step R+1 on. With p_0 inside (e = 0)
every p_1..p_N is hard-constrained to the cell. The speed rows are always relaxed the same way
(R >= 3) when |v_0| exceeds the limit.
Only the grid points are constrained: between them the constant-acceleration arc bulges at most
``a_max dt^2 / 8`` beyond its chord (2.5 mm at the defaults), which the cell margin must cover
(DESIGN; `CellMPC.discretisation_margin`).

The Hessian is constant and positive definite (r_a > 0); only the gradient, the cell rows and the
bounds change per agent. By default (``solver = "daqp"``) the dense QP is built in numpy for all
agents at once, with H factored once, and each agent's QP is solved by daqp directly, warm-started
from that agent's previous active set (`oavc.controllers.mpc_daqp`): measured about 4x faster than
the CasADi path with the same answers to 1e-9 (benchmarks/mpc.py). ``solver = "casadi-daqp"`` keeps
the former path (one CasADi Function, mapped over agents, with CasADi's daqp plugin); qpoases, osqp
and ipopt go through CasADi too.
Plans are made with a reserve (``nominal_accel_fraction`` of a_max); an agent whose nominal QP fails
is re-solved with the full a_max (status ``emergency``). Every answer is VERIFIED independently of
the solver (`oavc.controllers.mpc_verify`); an unverified answer is a fallback: the agent follows
its previous plan (inside its previous cell, ending at rest), or, without one, brakes to rest as
hard as the limits allow.

Warm start: the direct daqp path starts from each agent's previous active set. On the CasADi paths
the previous inputs shifted by one step are passed as the initial guess ``x0``; the CasADi 3.8.2
daqp interface ignores it (it sets up and solves from scratch each call); qpOASES, OSQP and ipopt
use it.

Scenario options (``[controller.options]`` of ``name = "mpc"``): `MPCOptions`.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import Field, field_validator

from oavc.controllers.base import ControllerContext, ControlStep, Plan, SolveStatus
from oavc.controllers.mpc_daqp import LeastDistanceQP
from oavc.controllers.mpc_model import SOLVERS, MPCConfig, prediction_matrices, rollout
from oavc.controllers.mpc_qp import build_qp
from oavc.controllers.mpc_verify import (
    all_finite,
    brake_inputs,
    continue_plan,
    merge_plans,
    normalize_cells,
    verify_plans,
)
from oavc.options import StrictModel

__all__ = ["CellMPC", "MPCConfig", "MPCOptions", "make_controller"]

ROW_VARIANT = 8  # rows of the smaller QP variant (typical cells have <= 8 edges)
_DEFAULT = MPCConfig()


class MPCOptions(StrictModel):
    """``[controller.options]`` of the cell MPC (the limits and cell rows come from the run)."""

    horizon: int = Field(_DEFAULT.horizon, ge=2, description="N, steps of the prediction horizon")
    dt: float = Field(_DEFAULT.dt, gt=0, description="step of the prediction grid, s")
    solver: Literal[SOLVERS] = Field(  # type: ignore[valid-type]
        _DEFAULT.solver,
        description="QP solver: daqp (direct, warm-started), or through CasADi casadi-daqp or"
        " qpoases (dense), osqp or ipopt (sparse)",
    )
    position_weight: float = Field(
        _DEFAULT.position_weight, ge=0, description="q_p, weight of ||p_k - goal||^2, 1/m^2"
    )
    terminal_weight: float = Field(
        _DEFAULT.terminal_weight, ge=0, description="q_N, extra weight of ||p_N - goal||^2, 1/m^2"
    )
    accel_weight: float = Field(
        _DEFAULT.accel_weight, gt=0, description="r_a, weight of ||a_k||^2, s^4/m^2"
    )
    accel_change_weight: float = Field(
        _DEFAULT.accel_change_weight,
        ge=0,
        description="r_da, weight of ||a_k - a_{k-1}||^2, s^4/m^2",
    )
    recovery_steps: int = Field(
        _DEFAULT.recovery_steps,
        ge=0,
        description="R, steps over which a start outside the cell must be brought back in",
    )
    nominal_accel_fraction: float = Field(
        _DEFAULT.nominal_accel_fraction,
        gt=0,
        le=1,
        description="share of a_max plans are made with (the rest is the emergency reserve), 1",
    )

    @field_validator("recovery_steps")
    @classmethod
    def _recovery_within_horizon(cls, value: int, info) -> int:
        horizon = info.data.get("horizon")
        if horizon is not None and value > horizon:
            raise ValueError(f"must be <= horizon ({horizon}), got {value}")
        return value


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

    name = "mpc"
    cell_constrained = True

    def __init__(self, config: MPCConfig, n_agents: int):
        if not (isinstance(n_agents, int | np.integer) and n_agents >= 1):
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        self.config = config
        self.n_agents = int(n_agents)
        self.prediction = prediction_matrices(config.horizon, config.dt)
        self.nominal = replace(config, max_accel=config.nominal_accel_fraction * config.max_accel)
        self._direct = config.solver == "daqp"
        self._functions: dict[int, tuple[ca.Function, ca.Function | None]] = {}
        reserve = config.nominal_accel_fraction < 1
        if self._direct:  # one problem: rows that cannot bind (and padding) are left out
            self._direct_qp = LeastDistanceQP(self.nominal, self.n_agents)
            self._everyone = np.arange(self.n_agents)
            self._emergency = (
                LeastDistanceQP(config, self.n_agents, warm_start=False) if reserve else None
            )
        else:
            # One Function per row count (8 and K): a call uses the smallest that holds every
            # agent's rows (padding does not change the answer; fewer rows make daqp faster).
            for n_rows in sorted({min(ROW_VARIANT, config.n_halfplanes), config.n_halfplanes}):
                single = build_qp(replace(self.nominal, n_halfplanes=n_rows))
                mapped = single.map(self.n_agents) if config.batching == "map" else None
                self._functions[n_rows] = (single, mapped)
            self._emergency = build_qp(config) if reserve else None
        self._plan: Plan | None = None
        self._state = np.empty((self.n_agents, 4))
        self.total_solves = 0
        self.total_fallbacks = 0
        self.total_emergency = 0

    @property
    def plan(self) -> Plan | None:
        """The plan returned by the last call (None before the first)."""
        return self._plan

    @property
    def discretisation_margin(self) -> float:
        """Bulge of a constant-acceleration step beyond its chord, ``a_max dt^2 / 8``, m."""
        return self.config.max_accel * self.config.dt**2 / 8.0

    def _check_state(self, position, velocity, goal) -> tuple[np.ndarray, ...]:
        arrays = []
        for name, value in (("position", position), ("velocity", velocity), ("goal", goal)):
            array = np.asarray(value, dtype=float)
            if array.shape != (self.n_agents, 2):
                raise ValueError(f"{name} must have shape ({self.n_agents}, 2), got {array.shape}")
            if not all_finite(array):
                raise ValueError(f"{name} contains non-finite values")
            arrays.append(array)
        return tuple(arrays)

    def _warm_start_and_previous_input(self, t: float) -> tuple[np.ndarray | None, np.ndarray]:
        """Initial guess (previous inputs shifted by one step; None on the direct path, which
        starts from the previous active set instead) and the input applied now."""
        n_steps = self.config.horizon
        if self._plan is None:
            return np.zeros((self.n_agents, n_steps, 2)), np.zeros((self.n_agents, 2))
        _, _, applied = self._plan.reference(t)
        if self._direct:
            return None, applied
        guess = np.concatenate([self._plan.accel[:, 1:], np.zeros_like(self._plan.accel[:, :1])], 1)
        return guess, applied

    def _call_direct(self, state, unit_a, unit_b, goal, applied, agents, everyone) -> np.ndarray:
        """Solve the QPs of ``agents`` (bool; ``everyone``: all of them) with daqp directly;
        inputs (n, N, 2), 0 elsewhere."""
        if everyone:  # the usual tick: the inputs as the QP returns them
            return self._direct_qp.solve(state, unit_a, unit_b, goal, applied, self._everyone)
        accel = np.zeros((self.n_agents, self.config.horizon, 2))
        group = np.flatnonzero(agents)
        if group.size:
            accel[group] = self._direct_qp.solve(state, unit_a, unit_b, goal, applied, group)
        return accel

    def _call_solver(self, state, unit_a, unit_b, goal, applied, guess) -> np.ndarray:
        """Solve all agents' QPs through CasADi (one mapped call, or one call per agent)."""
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
    ) -> ControlStep:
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
        ControlStep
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
        everyone = bool(to_solve.all())
        if not everyone:
            unit_a[~to_solve], unit_b[~to_solve] = 0.0, 1.0  # trivially feasible dummy problems
        guess, applied = self._warm_start_and_previous_input(t)
        state = self._state  # (p, v) of every agent, refilled each call
        state[:, :2], state[:, 2:] = position, velocity
        if self._direct:
            accel = self._call_direct(state, unit_a, unit_b, goal, applied, to_solve, everyone)
        else:
            accel = self._call_solver(state, unit_a, unit_b, goal, applied, guess)
        positions, velocities = rollout(position, velocity, accel, self.config.dt)
        ok = to_solve & verify_plans(self.nominal, unit_a, unit_b, positions, velocities, accel)
        all_ok = bool(ok.all())
        if all_ok:  # the usual tick: every agent solved and verified
            plan = Plan(t, accel, positions, velocities, self.config.dt)
            self.total_solves += self.n_agents
            self._plan = plan
            status = [SolveStatus.OK] * self.n_agents
            return ControlStep(plan, ok, 0, time.perf_counter() - start, status, 0)
        rescued = self._solve_emergency(to_solve & ~ok, state, unit_a, unit_b, goal, applied)
        for i, agent_accel in rescued.items():
            accel[i] = agent_accel
        if rescued:
            positions, velocities = rollout(position, velocity, accel, self.config.dt)
        emergency = np.zeros(self.n_agents, bool)
        emergency[list(rescued)] = True
        ok |= emergency
        plan = Plan(t, accel, positions, velocities, self.config.dt)
        all_ok = bool(ok.all())
        if not all_ok:
            plan = merge_plans(ok, plan, self._fallback_plan(t, position, velocity))
        status = np.full(self.n_agents, SolveStatus.FAILED, dtype=object)
        status[ok] = SolveStatus.OK
        status[emergency] = SolveStatus.EMERGENCY
        status[active & ~valid] = SolveStatus.INVALID_CELL
        status[~active] = SolveStatus.INACTIVE
        status = list(status)
        fallbacks = int((active & ~ok).sum())
        self.total_solves += int(active.sum())
        self.total_fallbacks += fallbacks
        self.total_emergency += len(rescued)
        self._plan = plan
        elapsed = time.perf_counter() - start
        return ControlStep(plan, ok, fallbacks, elapsed, status, len(rescued))

    def _solve_emergency(self, agents, state, unit_a, unit_b, goal, applied) -> dict:
        """Re-solve the given agents with the full acceleration limit; verified inputs by agent."""
        if self._emergency is None or not agents.any():
            return {}
        cfg, rescued = self.config, {}
        zero_guess = np.zeros(2 * cfg.horizon)
        for i in np.flatnonzero(agents):
            if self._direct:
                accel = self._emergency.solve(state, unit_a, unit_b, goal, applied, [i])
            else:
                u = self._emergency(state[i], unit_a[i], unit_b[i], goal[i], applied[i], zero_guess)
                accel = np.asarray(u).reshape(1, cfg.horizon, 2)
            positions, velocities = rollout(state[None, i, :2], state[None, i, 2:], accel, cfg.dt)
            if verify_plans(
                cfg, unit_a[i : i + 1], unit_b[i : i + 1], positions, velocities, accel
            )[0]:
                rescued[int(i)] = accel[0]
        return rescued


def make_controller(options: MPCOptions, context: ControllerContext) -> CellMPC:
    """The cell MPC of a run: ``options`` from the scenario, limits and rows from ``context``.

    Parameters
    ----------
    options : MPCOptions
        ``[controller.options]``.
    context : ControllerContext
        Agents, speed and acceleration limits, cell rows.

    Returns
    -------
    CellMPC
    """
    config = MPCConfig(
        **options.model_dump(),
        max_speed=context.max_speed,
        max_accel=context.max_accel,
        n_halfplanes=context.n_halfplanes,
    )
    return CellMPC(config, context.n_agents)


make_controller.options_model = MPCOptions
