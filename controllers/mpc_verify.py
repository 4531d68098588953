"""Checks and fallbacks of the MPC: cell rows in, plans verified, braking and carried-over plans.

Every answer of the QP is VERIFIED here, independently of the solver (cell, terminal rest, limits:
`verify_plans`, one compiled pass over all agents whose numpy formulation is kept in
tests/test_mpc_kernels.py and gives the same verdicts); an unverified answer is a fallback: the
agent follows its previous plan continued on its own grid (`continue_plan`: inside its previous
cell, ending at rest), or, without one, brakes to rest as hard as the limits allow (`brake_inputs`).
`merge_plans` puts fresh and fallback plans together agent by agent. Cell rows come in through
`normalize_cells` (unit rows, padded with :func:`oavc.validation.pad_halfplanes`);
`halfplanes_from_vertices` builds them from polygons.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from oavc.controllers.base import Plan
from oavc.controllers.mpc_model import (
    MPCConfig,
    maximum_zero,
    octagon_rows,
    recovery_profile,
    rollout,
)
from oavc.validation import pad_halfplanes

VERIFY_TOL = 1e-6  # m, m/s, m/s^2: slack allowed on every checked constraint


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
    unit_a, unit_b = np.zeros((n_agents, n_rows, 2)), np.ones((n_agents, n_rows))
    valid = np.empty(n_agents, dtype=np.bool_)
    if n_given > n_rows:  # as `pad_halfplanes` reports it
        raise ValueError(f"{n_given} cell half-planes given, the MPC was built for {n_rows}")
    _normalize_cells(
        np.ascontiguousarray(cell_a), np.ascontiguousarray(cell_b), unit_a, unit_b, valid
    )
    return unit_a, unit_b, valid


@njit(cache=True)
def _normalize_cells(
    cell_a, cell_b, unit_a, unit_b, valid
):  # pragma: no cover - compiled; tested against the numpy formulation (tests/test_mpc_kernels.py)
    """`normalize_cells` into ``unit_a`` (zeros) and ``unit_b`` (ones), agent by agent: a
    non-finite entry counts as 0 (normal) or 1 (offset) and makes the agent invalid; rows of norm
    <= 1e-12 are dropped (invalid if b < 0); the others, scaled to unit normals, keep their order."""
    for i in range(cell_b.shape[0]):
        finite = True
        for k in range(cell_b.shape[1]):
            for d in range(2):
                finite &= np.isfinite(cell_a[i, k, d])
            finite &= np.isfinite(cell_b[i, k])
        ok, row = finite, 0
        for k in range(cell_b.shape[1]):
            a0, a1, offset = cell_a[i, k, 0], cell_a[i, k, 1], cell_b[i, k]
            if not finite:
                a0 = a0 if np.isfinite(a0) else 0.0
                a1 = a1 if np.isfinite(a1) else 0.0
                offset = offset if np.isfinite(offset) else 1.0
            norm = np.sqrt(a0 * a0 + a1 * a1)
            if norm <= 1e-12:
                if offset < 0:
                    ok = False
                continue
            unit_a[i, row, 0], unit_a[i, row, 1] = a0 / norm, a1 / norm
            unit_b[i, row] = offset / norm
            row += 1
        valid[i] = ok


@njit(cache=True)
def all_finite(values) -> bool:  # pragma: no cover - compiled; tested in test_mpc_kernels
    """``np.isfinite(values).all()`` for a 2-D array (one compiled pass, no temporary)."""
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            if not np.isfinite(values[i, j]):
                return False
    return True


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
    normals, offsets = [], []
    for vertices in cells:
        vertices = np.asarray(vertices, dtype=float).reshape(-1, 2)
        edges = np.roll(vertices, -1, axis=0) - vertices
        lengths = np.linalg.norm(edges, axis=1)
        keep = lengths > 1e-12
        if len(vertices) < 3 or keep.sum() < 3:  # no free cell (or a degenerate one): empty
            normals.append(np.zeros((1, 2)))
            offsets.append(np.array([-1.0]))
            continue
        unit = np.column_stack([edges[keep, 1], -edges[keep, 0]]) / lengths[keep, None]
        normals.append(unit)
        offsets.append(np.einsum("kd,kd->k", unit, vertices[keep]))
    cell_a, cell_b, too_many = pad_halfplanes(normals, offsets, n_rows)
    if too_many.any():
        i = int(np.flatnonzero(too_many)[0])
        raise ValueError(f"cell {i} has {len(offsets[i])} edges, more than the {n_rows} rows")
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
    normals_v, bound_v, normals_a, bound_a, recovery, speed_recovery = _limits(config)
    arrays = [np.ascontiguousarray(x, dtype=np.float64) for x in (unit_a, unit_b, positions)]
    velocities = np.ascontiguousarray(velocities, dtype=np.float64)
    accel = np.ascontiguousarray(accel, dtype=np.float64)
    n_agents, n_steps = accel.shape[:2]
    if positions.shape != (n_agents, n_steps + 1, 2) or velocities.shape != positions.shape:
        raise ValueError(f"plans of {n_steps} steps need states (n, {n_steps + 1}, 2)")
    if unit_a.shape[0] != n_agents or unit_b.shape != unit_a.shape[:2]:
        raise ValueError(f"cell rows must cover the {n_agents} plans")
    ok = np.empty(n_agents, dtype=np.bool_)
    limits = (normals_v, bound_v, normals_a, bound_a, recovery, speed_recovery)
    _verify_plans(*arrays, velocities, accel, *limits, float(tol), ok)
    return ok


@njit(cache=True)
def _verify_plans(
    unit_a,
    unit_b,
    positions,
    velocities,
    accel,
    normals_v,
    bound_v,
    normals_a,
    bound_a,
    recovery,
    speed_recovery,
    tol,
    ok,
):  # pragma: no cover - compiled; tested against the numpy formulation (tests/test_mpc_kernels.py)
    """`verify_plans` into ``ok``: the same checks with the same tolerance, agent by agent (the
    products are summed in their own order: values may differ from numpy's in the last bit)."""
    n_steps, n_rows = accel.shape[1], unit_b.shape[1]
    for i in range(accel.shape[0]):
        good = True
        for k in range(n_steps + 1):  # finite plan
            for c in range(2):
                good &= np.isfinite(positions[i, k, c])
                if k < n_steps:
                    good &= np.isfinite(accel[i, k, c])
        vx, vy = velocities[i, n_steps, 0], velocities[i, n_steps, 1]
        good &= np.sqrt(vx * vx + vy * vy) <= tol  # rest at N
        for j in range(n_rows):  # cell, with the decaying allowance where p_0 is outside
            a0, a1, offset = unit_a[i, j, 0], unit_a[i, j, 1], unit_b[i, j]
            if a0 == 0.0 and a1 == 0.0 and offset >= 0.0:
                continue  # padding: slack -b <= 0 <= tol at every finite position (else not good)
            excursion = positions[i, 0, 0] * a0 + positions[i, 0, 1] * a1 - offset
            excursion = maximum_zero(excursion)
            for k in range(1, n_steps + 1):
                slack = positions[i, k, 0] * a0 + positions[i, k, 1] * a1 - offset
                good &= slack <= recovery[k - 1] * excursion + tol
        for j in range(normals_v.shape[0]):  # speed octagon at 1..N-1, accel octagon at 0..N-1
            n0, n1 = normals_v[j, 0], normals_v[j, 1]
            excess = velocities[i, 0, 0] * n0 + velocities[i, 0, 1] * n1 - bound_v
            excess = maximum_zero(excess)
            for k in range(1, n_steps):
                speed = velocities[i, k, 0] * n0 + velocities[i, k, 1] * n1
                good &= speed <= bound_v + speed_recovery[k - 1] * excess + tol
        for j in range(normals_a.shape[0]):
            n0, n1 = normals_a[j, 0], normals_a[j, 1]
            for k in range(n_steps):
                good &= accel[i, k, 0] * n0 + accel[i, k, 1] * n1 <= bound_a + tol
        ok[i] = good


@functools.lru_cache(maxsize=16)
def _limits(config: MPCConfig) -> tuple:
    """Octagons and recovery profiles of ``config`` for `verify_plans` (computed once per config)."""
    normals_v, bound_v = octagon_rows(config.max_speed)
    normals_a, bound_a = octagon_rows(config.max_accel)
    recovery = recovery_profile(config)
    speed_recovery = recovery_profile(config, True)[:-1]
    return normals_v, bound_v, normals_a, bound_a, recovery, speed_recovery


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


def merge_plans(use_first: np.ndarray, first: Plan, second: Plan) -> Plan:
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
