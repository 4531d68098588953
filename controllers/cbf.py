"""A barrier-certificate safety filter: the move-to-centroid law filtered through CBFs (no cells).

The baseline from the literature that the cell-constrained MPC is compared with: Wang, Ames and
Egerstedt, "Safety barrier certificates for collisions-free multirobot systems" (IEEE T-RO 2017,
the Robotarium's certificates), extended to the double integrator with exponential / high-order
control barrier functions (Nguyen and Sreenath 2016; Xiao and Belta 2019). It ignores the cells:
it is the alternative, not a variant, so it is not ``cell_constrained``.

Per agent i, every controller tick, from its OWN view (its own estimate, the neighbours' positions
and velocities as it last heard them; with the ideal link, everyone's current estimates):

1. nominal law (double integrator): ``a_nom = k_p (w - p) - k_d v``, saturated to ``a_max``;
   ``w`` is the planner's waypoint (as the ``direct`` law uses it);
2. barriers, each ``h >= 0`` on the safe set, with ``psi1 = hdot + alpha1 h`` and the
   constraint ``psi1dot + alpha2 psi1 >= 0``, linear in a_i:

   - neighbour j: ``h = |p_i - p_j|^2 - D^2``; with ``dp = p_i - p_j``, ``dv = v_i - v_j`` and j's
     acceleration taken as 0 in i's view,
     ``2 dp . a_i >= s (-2 |dv|^2 - (alpha1 + alpha2) 2 dp . dv - alpha1 alpha2 h)``,
     ``s = 1/2``: each agent of a pair takes half (as the Robotarium does), so that the two
     halves add up to the pair's constraint when both act on the same view;
   - obstacle (z, R): ``h = |p_i - z|^2 - (R + r_o)^2``, the full constraint (s = 1);
   - arena side, e.g. ``x >= x_min + r_o``: ``h = x - x_min - r_o``,
     ``a_x >= -(alpha1 + alpha2) v_x - alpha1 alpha2 h``;
3. limits: ``|a|_2 <= a_max`` (``input_norm = "2"``: the regular 16-gon inscribed in that disc)
   or ``|a|_inf <= a_max / sqrt 2`` (``"inf"``: the box inscribed in the disc, so the vehicle's
   tilt limit holds either way), and the speed after the step ``|v + a T| <= v_max`` (16-gon
   inscribed in the disc; where the speed already reaches a facet, only ``n . a <= 0``);
4. one QP, ``min |a - a_nom|^2`` subject to all of it, solved with daqp (two variables).

Infeasible (no input satisfies every barrier within the limits): a relaxed QP. First only the
neighbours' rows are relaxed, by one common slack ``delta >= 0`` weighted ``relax_weight``
(a neighbour also filters and takes its share of the pair; an obstacle or a wall cannot yield),
then, if that is infeasible too, every barrier row. The agent flies that answer and the call
counts it as ``SolveStatus.FAILED``, so ``summary.json`` ``mpc_fallbacks`` counts the agent-ticks
at which the certificate did not hold. If daqp fails on every relaxation: full braking.

An inactive agent (the loop flags one without a cell or with information on a neighbour older
than the margin's age bound) brakes to rest, its first input filtered through the obstacle and
arena barriers (not the neighbours', on which it lacks fresh information).

Plans: the filtered input held for one controller period T, then braking to rest at up to
``a_max`` (so a controller tick that does not come, a dropped solve, leaves a plan that stops).
Each constant-acceleration step bulges at most ``a_max T^2 / 8`` from its chord:
``discretisation_margin``. The CBF is enforced at the sampling instants only; between them the
input is held, so the barriers are kept only up to the sampling error (measured in
``tests/test_cbf.py`` and in README "Baselines and the standard suite").

Safety distances (decided): by default the run's own derived margins, as the cells use them:
``D = 2 r_s`` between agents (r_s = ``ControllerContext.agent_margin``, the shift of the agent
bisectors, so the pair distance the cells keep) and ``R + r_o`` to obstacles and ``r_o`` to the
arena sides (r_o = ``ControllerContext.obstacle_margin``). ``agent_distance`` and
``obstacle_distance`` override them. Without a world in the context (a controller built outside
a run, e.g. the contract tests) there are no obstacle or wall rows and ``D`` falls back to
``agent_distance`` or 0.

Scenario options (``[controller.options]`` of ``name = "cbf"``): `CBFOptions`.
"""

from __future__ import annotations

import math
import time
from typing import Literal

import daqp
import numpy as np
from pydantic import Field

from oavc.controllers.base import (
    ControllerContext,
    ControlStep,
    NeighbourViews,
    Plan,
    SolveStatus,
)
from oavc.options import StrictModel

N_FACETS = 16  # sides of the polygons inscribed in the acceleration and speed discs
_NO_BOUND = 1e30  # daqp's infinity
_DAQP = {"primal_tol": 1e-9}


class CBFOptions(StrictModel):
    """``[controller.options]`` of the barrier-certificate filter."""

    kp: float = Field(
        1.0, gt=0, description="k_p of the nominal law a = k_p (w - p) - k_d v, 1/s^2"
    )
    kd: float = Field(2.0, ge=0, description="k_d of the nominal law, 1/s")
    alpha1: float = Field(1.0, gt=0, description="alpha1 of psi1 = hdot + alpha1 h, 1/s")
    alpha2: float = Field(1.0, gt=0, description="alpha2 of psi1dot + alpha2 psi1 >= 0, 1/s")
    agent_distance: float | None = Field(
        None,
        gt=0,
        description="centre distance D kept between agents, m (default: 2 r_s, the run's agent "
        "bisector margin)",
    )
    obstacle_distance: float | None = Field(
        None,
        gt=0,
        description="distance r_o added to obstacle radii and kept from the arena sides, m "
        "(default: the run's obstacle margin)",
    )
    input_norm: Literal["2", "inf"] = Field(
        "2",
        description='"2": |a|_2 <= a_max (inscribed 16-gon); "inf": |a|_inf <= a_max / sqrt 2',
    )
    relax_weight: float = Field(
        1e4, gt=0, description="weight of the common slack of the relaxed QP when infeasible"
    )


def _polygon(n_facets: int) -> tuple[np.ndarray, float]:
    """Unit outward normals (n_facets, 2) of the regular polygon inscribed in the unit disc, and
    the distance of its facets from the centre, cos(pi / n_facets)."""
    angles = 2 * np.pi * (np.arange(n_facets) + 0.5) / n_facets
    return np.column_stack([np.cos(angles), np.sin(angles)]), math.cos(math.pi / n_facets)


_NORMALS, _INSCRIBED = _polygon(N_FACETS)
_BOX = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def barrier_rows(
    position: np.ndarray,
    velocity: np.ndarray,
    others: np.ndarray,
    others_velocity: np.ndarray,
    distance: float,
    alpha1: float,
    alpha2: float,
    *,
    share: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``G a >= g`` of the pairwise (or obstacle: ``share = 1``, zero velocities) barriers.

    Parameters
    ----------
    position, velocity : np.ndarray
        Agent i's position and velocity, m and m/s, shape (2,).
    others, others_velocity : np.ndarray
        The other discs' centres and velocities, shape (k, 2).
    distance : float or np.ndarray
        Centre distance to keep from each, m (scalar or (k,)).
    alpha1, alpha2 : float
        Class-K gains, 1/s.
    share : float
        Part of the constraint agent i takes (1/2 for a pair, 1 for a static obstacle).

    Returns
    -------
    G : np.ndarray
        Shape (k, 2): ``2 (p_i - p_j)``.
    g : np.ndarray
        Shape (k,): ``share (-2 |dv|^2 - (alpha1 + alpha2) hdot - alpha1 alpha2 h)``.
    """
    dp = position - others
    dv = velocity - others_velocity
    h = np.einsum("ij,ij->i", dp, dp) - np.asarray(distance, dtype=float) ** 2
    hdot = 2.0 * np.einsum("ij,ij->i", dp, dv)
    g = share * (
        -2.0 * np.einsum("ij,ij->i", dv, dv) - (alpha1 + alpha2) * hdot - alpha1 * alpha2 * h
    )
    return 2.0 * dp, g


def wall_rows(
    position: np.ndarray, velocity: np.ndarray, bounds, margin: float, alpha1: float, alpha2: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``G a >= g`` keeping the position ``margin`` inside each arena side (4 rows)."""
    xmin, ymin, xmax, ymax = bounds
    G = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    h = np.array(
        [
            position[0] - xmin - margin,
            position[1] - ymin - margin,
            xmax - margin - position[0],
            ymax - margin - position[1],
        ]
    )
    hdot = G @ velocity
    return G, -(alpha1 + alpha2) * hdot - alpha1 * alpha2 * h


def limit_rows(
    velocity: np.ndarray, max_accel: float, max_speed: float, period: float, input_norm: str
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``L a <= l`` of the input and speed limits (see the module docstring)."""
    speed = np.maximum(max_speed * _INSCRIBED - _NORMALS @ velocity, 0.0) / period
    if input_norm == "2":
        return _NORMALS, np.minimum(max_accel * _INSCRIBED, speed)
    box = np.full(4, max_accel / math.sqrt(2.0))
    return np.vstack([_NORMALS, _BOX]), np.concatenate([speed, box])


def filter_input(
    nominal: np.ndarray,
    G: np.ndarray,
    g: np.ndarray,
    L: np.ndarray,
    lim: np.ndarray,
    relax_weight: float,
    soft: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """The QP ``min |a - nominal|^2`` s.t. ``G a >= g``, ``L a <= lim`` (daqp), relaxed in tiers.

    Parameters
    ----------
    nominal : np.ndarray
        The nominal input, shape (2,).
    G, g : np.ndarray
        Barrier rows ``G a >= g``, shapes (k, 2) and (k,).
    L, lim : np.ndarray
        Limit rows ``L a <= lim`` (always hard; ``a = 0`` satisfies them).
    relax_weight : float
        Weight of the slack in the relaxed QPs.
    soft : np.ndarray, optional
        Shape (k,), bool: the rows the first relaxation may relax (the neighbours', who take
        their own share of each pair); None: every row.

    Returns
    -------
    a : np.ndarray
        Shape (2,): the QP's answer, else the first relaxed QP's (the ``soft`` rows relaxed by
        one common slack ``delta >= 0``, cost ``+ relax_weight delta^2``), else the second's
        (every barrier row relaxed); NaN when daqp fails on all of them.
    tier : int
        0 the QP was feasible, 1 or 2 the relaxation flown, 3 none solved.
    """
    rows = np.ascontiguousarray(np.vstack([G, L]))
    upper = np.concatenate([np.full(len(g), _NO_BOUND), lim])
    lower = np.concatenate([g, np.full(len(lim), -_NO_BOUND)])
    x, _, flag, _ = daqp.solve(np.eye(2), -nominal, rows, upper, lower, None, **_DAQP)
    if flag >= 1:
        return np.asarray(x, dtype=float), 0
    k = len(g)
    soft = np.ones(k, bool) if soft is None else np.asarray(soft, bool)
    tiers = (soft, np.ones(k, bool)) if soft.any() and not soft.all() else (np.ones(k, bool),)
    for tier, relaxed_rows in enumerate(tiers, start=1):
        # x = (a, delta): G a + delta >= g on the relaxed rows, delta >= 0, L a <= lim
        relaxed = np.zeros((k + len(lim) + 1, 3))
        relaxed[:k, :2], relaxed[:k, 2] = G, relaxed_rows
        relaxed[k : k + len(lim), :2] = L
        relaxed[-1, 2] = 1.0
        x, _, flag, _ = daqp.solve(
            np.diag([1.0, 1.0, relax_weight]),
            np.array([-nominal[0], -nominal[1], 0.0]),
            relaxed,
            np.concatenate([upper, [_NO_BOUND]]),
            np.concatenate([lower, [0.0]]),
            None,
            **_DAQP,
        )
        if flag >= 1:
            return np.asarray(x[:2], dtype=float), tier if len(tiers) == 2 else 2
    return np.full(2, np.nan), 3


class CBFController:
    """The move-to-centroid law through high-order barrier certificates, one QP per agent.

    Parameters
    ----------
    options : CBFOptions
        Gains, distances, input norm and relaxation weight.
    context : ControllerContext
        Limits, period, and (in a run) the obstacles, the arena and the margins.
    """

    name = "cbf"
    cell_constrained = False
    wants_views = True  # solve() takes views= (each agent's own view of its neighbours)

    def __init__(self, options: CBFOptions, context: ControllerContext):
        self.options = options
        self.context = context
        self.max_speed = float(context.max_speed)
        self.max_accel = float(context.max_accel)
        self.period = float(context.period)
        if options.agent_distance is not None:
            self.agent_distance = float(options.agent_distance)
        elif context.agent_margin is not None:
            self.agent_distance = 2.0 * float(context.agent_margin)
        else:
            self.agent_distance = 0.0
        if options.obstacle_distance is not None:
            self.obstacle_distance = float(options.obstacle_distance)
        else:
            self.obstacle_distance = float(context.obstacle_margin or 0.0)
        obstacles = context.obstacles
        self.obstacles = (
            np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 3)
        )
        self.bounds = None if context.bounds is None else tuple(float(v) for v in context.bounds)
        self.total_solves = 0
        self.total_fallbacks = 0

    @property
    def discretisation_margin(self) -> float:
        """``a_max T^2 / 8``, m: the bulge of one constant-acceleration step of the period T."""
        return self.max_accel * self.period**2 / 8.0

    def nominal(self, position: np.ndarray, velocity: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """``k_p (w - p) - k_d v`` with its norm clipped to ``a_max``, shape (n, 2)."""
        accel = self.options.kp * (goal - position) - self.options.kd * velocity
        norm = np.linalg.norm(accel, axis=1, keepdims=True)
        return accel * np.minimum(1.0, self.max_accel / np.maximum(norm, 1e-300))

    def rows(
        self, i: int, own_p, own_v, view_p, view_v, *, neighbours: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Agent i's barrier rows ``G a >= g`` from its view: its n - 1 neighbours first (unless
        ``neighbours`` is False), then the obstacles, then the four arena sides."""
        o = self.options
        parts = [(np.zeros((0, 2)), np.zeros(0))]
        if neighbours:
            others = np.arange(view_p.shape[0]) != i
            parts.append(
                barrier_rows(
                    own_p, own_v, view_p[others], view_v[others], self.agent_distance, o.alpha1,
                    o.alpha2, share=0.5,
                )
            )  # fmt: skip
        if len(self.obstacles):
            parts.append(
                barrier_rows(
                    own_p, own_v, self.obstacles[:, :2], np.zeros((len(self.obstacles), 2)),
                    self.obstacles[:, 2] + self.obstacle_distance, o.alpha1, o.alpha2, share=1.0,
                )
            )  # fmt: skip
        if self.bounds is not None:
            parts.append(
                wall_rows(own_p, own_v, self.bounds, self.obstacle_distance, o.alpha1, o.alpha2)
            )
        return np.vstack([G for G, _ in parts]), np.concatenate([g for _, g in parts])

    def accelerations(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        goal: np.ndarray,
        views: NeighbourViews | None = None,
        agents=None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Filtered inputs of ``agents`` (default all): (accel (k, 2), feasible (k,) bool).

        The pure part of :meth:`solve` (no plans), used by the rollouts of the tests."""
        n = position.shape[0]
        agents = np.arange(n) if agents is None else np.asarray(agents, dtype=int)
        nominal = self.nominal(position, velocity, goal)
        accel, feasible = np.zeros((len(agents), 2)), np.zeros(len(agents), bool)
        for k, i in enumerate(agents):
            view_p = position if views is None else views.position[i]
            view_v = velocity if views is None else views.velocity[i]
            G, g = self.rows(i, position[i], velocity[i], view_p, view_v)
            L, lim = limit_rows(
                velocity[i], self.max_accel, self.max_speed, self.period, self.options.input_norm
            )
            soft = np.arange(len(g)) < n - 1  # the neighbours' rows
            a, tier = filter_input(nominal[i], G, g, L, lim, self.options.relax_weight, soft)
            feasible[k] = tier == 0
            if not np.isfinite(a).all():  # daqp failed on the relaxed QP too: full braking
                a = self._braking(velocity[i])
            accel[k] = a
        return accel, feasible

    def braking(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """An inactive agent's first input: full braking filtered through the obstacle and arena
        barriers (not the neighbours': it is inactive because it lacks fresh information on
        them, or a cell), so that braking never carries it into an obstacle. Shape (n, 2)."""
        accel = np.zeros_like(velocity)
        for i in range(len(velocity)):
            nominal = self._braking(velocity[i])
            G, g = self.rows(i, position[i], velocity[i], position, velocity, neighbours=False)
            L, lim = limit_rows(
                velocity[i], self.max_accel, self.max_speed, self.period, self.options.input_norm
            )
            a, _ = filter_input(nominal, G, g, L, lim, self.options.relax_weight)
            accel[i] = a if np.isfinite(a).all() else nominal
        return accel

    def _braking(self, velocity: np.ndarray) -> np.ndarray:
        speed = float(np.linalg.norm(velocity))
        if speed == 0.0:
            return np.zeros(2)
        return -velocity / speed * min(self.max_accel, speed / self.period)

    def plans(self, t: float, position, velocity, accel) -> Plan:
        """Constant ``accel`` for one period, then braking to rest at up to ``a_max`` (step T; the
        horizon is the longest braking of the agents, the others rest at their end)."""
        n, T = position.shape[0], self.period
        v1 = velocity + T * accel
        speed = np.linalg.norm(v1, axis=1)
        steps = np.maximum(np.ceil(speed / (self.max_accel * T) - 1e-9), 1)
        horizon = 1 + int(steps.max(initial=1))
        inputs = np.zeros((n, horizon, 2))
        inputs[:, 0] = accel
        brake = -v1 / (steps[:, None] * T)
        for k in range(1, horizon):
            inputs[:, k] = np.where((k <= steps)[:, None], brake, 0.0)
        positions, velocities = [position], [velocity]
        p, v = position, velocity
        for k in range(horizon):
            a = inputs[:, k]
            p, v = p + T * v + 0.5 * T**2 * a, v + T * a
            positions.append(p)
            velocities.append(v)
        velocity_grid = np.stack(velocities, axis=1)
        velocity_grid[:, -1] = 0.0  # exactly at rest (the braking ends there up to rounding)
        return Plan(t, inputs, np.stack(positions, axis=1), velocity_grid, T)

    def solve(
        self,
        t: float,
        position: np.ndarray,
        velocity: np.ndarray,
        A: np.ndarray | None = None,
        b: np.ndarray | None = None,
        goal: np.ndarray | None = None,
        active: np.ndarray | None = None,
        *,
        views: NeighbourViews | None = None,
    ) -> ControlStep:
        """Filtered inputs for every active agent, each from its own view.

        Parameters
        ----------
        t : float
            Current time, s.
        position, velocity : np.ndarray
            Each agent's own estimate, m and m/s, shape (n, 2).
        A, b : np.ndarray, optional
            Cell rows, ignored (the filter is the alternative to cells).
        goal : np.ndarray
            The planner's waypoints, m, shape (n, 2).
        active : np.ndarray, optional
            Shape (n,), bool; an inactive agent brakes to rest (status ``inactive``), its first
            input filtered through the obstacle and arena barriers (:meth:`braking`).
        views : NeighbourViews, optional
            ``views.position[i, j]``, ``views.velocity[i, j]``: what agent i knows of j (the
            diagonal is ignored: i's own estimate is ``position[i]``). None: every agent sees
            ``position`` and ``velocity`` (the ideal link).

        Returns
        -------
        ControlStep
            Status ``ok`` where the QP was feasible, ``failed`` (counted in ``fallbacks``) where
            the relaxed QP was flown.
        """
        start = time.perf_counter()
        position = np.asarray(position, dtype=float)
        velocity = np.asarray(velocity, dtype=float)
        n = position.shape[0] if position.ndim == 2 else -1
        goal = np.asarray(goal, dtype=float)
        for name, array in (("position", position), ("velocity", velocity), ("goal", goal)):
            if array.shape != (n, 2) or not np.isfinite(array).all():
                raise ValueError(f"{name} must be a finite (n, 2) array like position")
        if views is not None:
            for name in ("position", "velocity"):
                array = getattr(views, name)
                if array.shape != (n, n, 2) or not np.isfinite(array).all():
                    raise ValueError(f"views.{name} must be a finite ({n}, {n}, 2) array")
        active = np.ones(n, bool) if active is None else np.asarray(active, bool)
        if active.shape != (n,):
            raise ValueError(f"active must have shape ({n},), got {active.shape}")
        accel = np.zeros((n, 2))
        if not active.all():
            accel[~active] = self.braking(position[~active], velocity[~active])
        status = [SolveStatus.INACTIVE] * n
        solved = np.flatnonzero(active)
        if solved.size:
            filtered, feasible = self.accelerations(position, velocity, goal, views, solved)
            accel[solved] = filtered
            for i, ok in zip(solved, feasible, strict=True):
                status[i] = SolveStatus.OK if ok else SolveStatus.FAILED
        ok = np.array([s is SolveStatus.OK for s in status], dtype=bool)
        fallbacks = int((active & ~ok).sum())
        self.total_solves += int(solved.size)
        self.total_fallbacks += fallbacks
        plan = self.plans(t, position, velocity, accel)
        return ControlStep(plan, ok, fallbacks, time.perf_counter() - start, status)


def make_controller(options: CBFOptions, context: ControllerContext) -> CBFController:
    """The barrier-certificate filter of a run (see :class:`CBFController`)."""
    return CBFController(options, context)


make_controller.options_model = CBFOptions
