"""The Controller protocol: from each agent's state and cell to a plan the flight controller tracks.

Every controller tick the loop hands a controller the current time, every agent's own position and
velocity estimate, its cell as padded half-planes, its goal (the planner's waypoint) and whether it
is active (an agent without a free cell is not); the controller answers with a :class:`ControlStep`:
one :class:`Plan` per agent (a piecewise-constant acceleration profile on a grid, exact
double-integrator states at the grid times) and a :class:`SolveStatus` per agent.

Controllers are built by :mod:`oavc.controllers.registry` from their name, their own options model
(``[controller.options]``) and a :class:`ControllerContext` (what the loop knows about the vehicles
and the cells). No physics, no recording here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np
from numba import njit


class SolveStatus(StrEnum):
    """What a controller did for one agent in one call (serialized as the plain string)."""

    OK = "ok"
    """A fresh plan, solved and verified."""
    EMERGENCY = "emergency"
    """The nominal problem failed; a fresh plan using the full acceleration limit was verified."""
    FAILED = "failed"
    """No fresh plan passed verification (infeasible or a solver failure): the agent falls back."""
    INVALID_CELL = "invalid_cell"
    """The agent's cell rows are empty (a zero row with b < 0) or not finite: it falls back."""
    INACTIVE = "inactive"
    """The caller flagged the agent inactive: it was not solved."""

    @property
    def fresh(self) -> bool:
        """True for a fresh, verified plan (``OK`` or ``EMERGENCY``)."""
        return self in (SolveStatus.OK, SolveStatus.EMERGENCY)


@dataclass(frozen=True)
class ControllerContext:
    """What the loop knows when it builds a controller (the rest comes from its options).

    Attributes
    ----------
    n_agents : int
        Number of agents n the controller plans for (fixed for a run).
    max_speed : float
        Speed limit v_max, m/s (scenario ``agents.max_speed``).
    max_accel : float
        Horizontal acceleration limit a_max, m/s^2 (the scenario's, capped by what the vehicle can
        hold at altitude).
    n_halfplanes : int
        K, rows of every agent's cell in :meth:`Controller.solve` (smaller cells are padded with
        ``0 . q <= 1``).
    period : float
        Time between two controller calls, s (1 / ``controller.rate``).
    obstacles : np.ndarray or None
        The run's circular obstacles, rows (x, y, R), m, shape (m, 3); None when the controller
        is built without a world (the loop gives it only to controllers that declare
        ``wants_views``, see :class:`Controller`).
    bounds : tuple of 4 float or None
        Arena (xmin, ymin, xmax, ymax), m; None without a world.
    agent_margin : float or None
        r_s, the shift of the agent bisectors the cells are built with, m (cells keep agent
        centres 2 r_s apart); None without a world.
    obstacle_margin : float or None
        The shift of the obstacle boundaries and the arena sides, m; None without a world.
    """

    n_agents: int
    max_speed: float
    max_accel: float
    n_halfplanes: int
    period: float
    obstacles: np.ndarray | None = field(default=None, compare=False)
    bounds: tuple[float, float, float, float] | None = None
    agent_margin: float | None = None
    obstacle_margin: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.n_agents, int) and self.n_agents >= 1):
            raise ValueError(f"n_agents must be an int >= 1, got {self.n_agents!r}")
        if not (isinstance(self.n_halfplanes, int) and self.n_halfplanes >= 1):
            raise ValueError(f"n_halfplanes must be an int >= 1, got {self.n_halfplanes!r}")
        for name in ("max_speed", "max_accel", "period"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("agent_margin", "obstacle_margin"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.obstacles is not None:
            obstacles = np.asarray(self.obstacles, dtype=float)
            if obstacles.ndim != 2 or obstacles.shape[1] != 3 or not np.isfinite(obstacles).all():
                raise ValueError("obstacles must be a finite (m, 3) array of rows x, y, R")
        if self.bounds is not None:
            xmin, ymin, xmax, ymax = (float(v) for v in self.bounds)
            if not (xmin < xmax and ymin < ymax):
                raise ValueError(f"bounds must be (xmin, ymin, xmax, ymax), got {self.bounds!r}")


@dataclass(frozen=True)
class NeighbourViews:
    """What each agent knows of every other, for controllers that act on their own view.

    Attributes
    ----------
    position : np.ndarray
        ``position[i, j]``: agent i's view of agent j's horizontal position, m, shape (n, n, 2)
        (over a link: j's last broadcast dead-reckoned to now; ideal link: j's current estimate).
    velocity : np.ndarray
        ``velocity[i, j]``: the velocity j sent with it, m/s, shape (n, n, 2).

    The diagonal holds each agent's own estimate.
    """

    position: np.ndarray
    velocity: np.ndarray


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
        out = np.empty((3, self.accel.shape[0], 2))  # one compiled call (every physics step)
        _reference(
            float(t),
            np.asarray(self.start_time, dtype=np.float64),
            float(self.dt),
            self.position,
            self._velocity_table,
            self._accel_table,
            out,
        )
        return out[0], out[1], out[2]


@njit(cache=True)
def _reference(
    t, start_time, dt, position, velocity_table, accel_table, out
):  # pragma: no cover - compiled; tested against the numpy formula (tests/test_kernels.py)
    """:meth:`Plan.reference` into ``out`` (position, velocity, accel; each (n, 2)):
    ``p_k + (v_k + a_k tau / 2) tau`` and ``v_k + a_k tau`` at step ``k`` of each plan."""
    horizon = accel_table.shape[1] - 1
    for i in range(start_time.shape[0]):
        elapsed = max(t - start_time[i], 0.0)
        step = min(int(elapsed / dt + 1e-9), horizon)
        tau = elapsed - step * dt
        for c in range(2):
            a = accel_table[i, step, c]
            v = velocity_table[i, step, c]
            out[0, i, c] = position[i, step, c] + (v + 0.5 * a * tau) * tau
            out[1, i, c] = v + a * tau
            out[2, i, c] = a


@dataclass
class ControlStep:
    """Result of one controller call for all agents.

    Attributes
    ----------
    plan : Plan
        Plans to follow (fresh where ``ok``, a fallback elsewhere).
    ok : np.ndarray
        True where a fresh plan was solved AND verified, shape (n,), bool.
    fallbacks : int
        Number of active agents that fell back in this call (invalid cell or failed solve).
    solve_time : float
        Wall time of the call, s.
    status : list[SolveStatus]
        One per agent; ``ok[i]`` is ``status[i].fresh``.
    emergency : int
        Number of agents solved by an emergency tier in this call (``SolveStatus.EMERGENCY``).
    """

    plan: Plan
    ok: np.ndarray
    fallbacks: int
    solve_time: float
    status: list[SolveStatus] = field(default_factory=list)
    emergency: int = 0


@runtime_checkable
class Controller(Protocol):
    """A controller for all agents of a run, called every controller tick.

    Attributes
    ----------
    name : str
        Registry name (``"mpc"``).
    cell_constrained : bool
        True when every fresh plan keeps its grid positions p_1..p_N inside the agent's cell and
        every plan ends at rest (a fallback inside the previous cell): the promise the cell margin
        builds on.
    discretisation_margin : float
        How far, m, the continuous reference can bulge beyond the polyline of its grid positions
        (a_max dt^2 / 8 for constant-acceleration steps of length dt). It is part of the cell
        margin r_s (DESIGN "From points to quadrotors").
    wants_views : bool, optional
        A class attribute a controller MAY declare (absent means False). When True the loop
        builds it a second time, once the margins are known, with the world in its context
        (``obstacles``, ``bounds``, ``agent_margin``, ``obstacle_margin``), and calls ``solve``
        with the keyword ``views=`` (:class:`NeighbourViews`, each agent's own view of its
        neighbours). Controllers without it are built and called exactly as before.
    """

    name: str
    cell_constrained: bool

    @property
    def discretisation_margin(self) -> float: ...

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
        """Plans for every agent from time ``t``.

        Parameters
        ----------
        t : float
            Current time, s (non-decreasing between calls).
        position, velocity : np.ndarray
            Each agent's own estimate of its horizontal position and velocity, m and m/s, (n, 2).
        A, b : np.ndarray
            Cells as half-planes ``A q <= b``, shapes (n, K, 2) and (n, K); rows need not be unit;
            padding rows are ``0 . q <= 1``, and a zero row with b < 0 marks an empty cell.
        goal : np.ndarray
            Where each agent should go (the planner's waypoint), m, shape (n, 2).
        active : np.ndarray, optional
            Shape (n,), bool; an inactive agent is not solved and gets a plan that ends at rest
            (status ``INACTIVE``). None: all active.
        """
        ...
