"""Safety and tracking figures computed every physics step (pure numpy, vectorized over agents).

Clearance is surface distance (DESIGN): ``|p_i - z_j| - R_j - r_i`` for obstacles and
``|p_i - p_k| - r_i - r_k`` for agents, r_i drone i's physical collision radius (all equal
unless ``[agents] radius`` lists different ones). Positions are handled
as complex numbers ``x + iy`` so that every distance table is one ``np.abs`` call.

The minimum clearances are exact but do not scan every (drone, obstacle) and (drone, drone) pair
every step: at a refresh the full tables are computed at anchor positions, and only the pairs that
could still hold the minimum are kept. A distance changes by at most the displacement of its
ends, so while no drone has moved more than ``slack`` from its anchor, a pair whose anchor
distance exceeds the anchor minimum by more than 2 slack (obstacles) or 4 slack (two drones)
cannot be the minimum. A drone moving farther triggers a refresh. This makes the per-step cost
independent of the number of obstacles for large scenes.

The per-step figures are one compiled call (:func:`_figures`, numba, cached on disk) over the
candidate pairs; :meth:`StepMetrics.figures_numpy` is the numpy formulation of the same figures,
kept as the reference the tests compare it with (equal to rounding: numpy's complex ``abs`` and
``math.hypot`` may differ in the last bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from oavc.validation import check_obstacles

DEFAULT_SLACK = 0.25  # m a drone may move from its anchor before the candidate pairs are renewed


@dataclass(frozen=True)
class StepFigures:
    """Figures of one physics step.

    Attributes
    ----------
    obstacle_clearance : float
        Smallest drone-obstacle surface distance, m (inf without obstacles).
    agent_clearance : float
        Smallest drone-drone surface distance, m (inf for one drone).
    tracking_error : float
        Distance from the true target to the nearest pursuer, m.
    excursions : np.ndarray
        How far each drone's centre is outside its cell, m (0 inside), shape (n,): the largest
        violation ``a . p - b`` over the cell's rows with a non-zero normal (0 for an empty cell).
    empty : np.ndarray
        Shape (n,), bool: the drone was given no cell (no row with a non-zero normal, or a row
        ``0 . p <= b`` with ``b < 0``, the padding of an overflowing cell). Such a drone is
        outside its cell wherever it is.
    max_excursion : float
        ``excursions.max()``, m.
    exit_onsets : int
        Drones outside their cell now (excursion above the ``allowance`` given to
        :meth:`StepMetrics.__call__`, or ``empty``) that were not outside at the previous call
        (its ``outside`` array); 0 when no ``outside`` was given.
    """

    obstacle_clearance: float
    agent_clearance: float
    tracking_error: float
    excursions: np.ndarray
    empty: np.ndarray
    max_excursion: float = 0.0
    exit_onsets: int = 0


class StepMetrics:
    """Computes :class:`StepFigures` for a fixed set of obstacles and drones.

    Parameters
    ----------
    obstacles : np.ndarray
        Rows (x, y, R), m, shape (m, 3).
    radius : float or array_like
        Drone collision radius r, m: one for all, or one per drone, shape (n,).
    n_agents : int
        Number of drones.
    slack : float
        How far (m) a drone may move before the candidate pairs are renewed (see module doc).
    """

    def __init__(
        self, obstacles: np.ndarray, radius: float, n_agents: int, slack: float = DEFAULT_SLACK
    ):
        obstacles = check_obstacles(obstacles)
        if not slack > 0:
            raise ValueError(f"slack must be > 0, got {slack!r}")
        self._centres = obstacles[:, 0] + 1j * obstacles[:, 1]
        radii = np.broadcast_to(np.asarray(radius, dtype=float), (n_agents,))
        if not np.all(np.isfinite(radii)) or np.any(radii < 0):
            raise ValueError(f"radius must be finite and >= 0, got {radius!r}")
        # obstacle radius plus drone radius, (n, m); drone radii summed per pair
        self._reach = obstacles[None, :, 2] + radii[:, None]
        self._pairs = np.triu_indices(n_agents, 1)
        self._pair_reach = radii[self._pairs[0]] + radii[self._pairs[1]]
        self._slack = float(slack)
        self._anchor: np.ndarray | None = None
        self._anchor_xy = np.zeros((n_agents, 2))

    def __call__(
        self,
        positions: np.ndarray,
        target: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        allowance: float | np.ndarray = math.inf,
        outside: np.ndarray | None = None,
    ) -> StepFigures:
        """Figures for drone ``positions`` (n, 2), true ``target`` (2,) and padded cells.

        ``A`` (n, K, 2) holds unit-normal half-plane rows, ``b`` (n, K) their offsets (m): the
        cells as handed to the controller (:func:`oavc.validation.pad_halfplanes`). Padded rows
        are ``0 . p <= 1``; an empty cell is all padding; an overflowing one is ``0 . p <= -1``.

        With ``outside`` (bool, shape (n,), C-contiguous: which drones were outside their cell
        at the previous call), the cell-exit onsets against ``allowance`` (m) are counted into
        ``exit_onsets`` and ``outside`` is updated in place, in the same compiled call (the
        loop's per-step exit count). ``allowance`` may be one per drone, shape (n,).
        """
        xy = np.ascontiguousarray(positions[:, :2], dtype=np.float64)
        n = len(xy)
        excursions, empty = np.empty(n), np.empty(n, dtype=np.bool_)
        out = np.empty(5)
        A = np.ascontiguousarray(A, dtype=np.float64)
        b = np.ascontiguousarray(b, dtype=np.float64)
        tx, ty = float(target[0]), float(target[1])
        if isinstance(allowance, np.ndarray):  # one per drone (drones of different sizes)
            allowances = np.ascontiguousarray(allowance, dtype=np.float64).reshape(n)
        else:
            allowances = np.full(n, float(allowance))
        counting = outside is not None
        if not counting:
            outside = np.zeros(n, dtype=np.bool_)
        elif outside.shape != (n,) or outside.dtype != np.bool_ or not outside.flags.c_contiguous:
            raise ValueError(f"outside must be a C-contiguous bool array of shape ({n},)")
        for _ in range(2):  # a second pass after renewing the candidate pairs
            if self._anchor is not None and _figures(
                xy, tx, ty, A, b, self._anchor_xy, self._slack, self._kernel_pairs,
                allowances, outside, out, excursions, empty,
            ):  # fmt: skip
                return StepFigures(
                    float(out[0]), float(out[1]), float(out[2]), excursions, empty,
                    float(out[3]), int(out[4]) if counting else 0,
                )  # fmt: skip
            self._refresh(xy[:, 0] + 1j * xy[:, 1])
        raise RuntimeError("the candidate pairs were renewed at these positions")  # unreachable

    def figures_numpy(
        self, positions: np.ndarray, target: np.ndarray, A: np.ndarray, b: np.ndarray
    ) -> StepFigures:
        """The numpy formulation of :meth:`__call__` (the reference its tests compare with)."""
        x, y = positions[:, 0], positions[:, 1]
        z = x + 1j * y
        if self._anchor is None or np.abs(z - self._anchor).max() > self._slack:
            self._refresh(z)
        obstacle = (
            float(
                (
                    np.abs(z[self._obstacle_agent] - self._obstacle_centre) - self._obstacle_reach
                ).min()
            )
            if self._obstacle_agent.size
            else float("inf")
        )
        agent = (
            float((np.abs(z[self._first] - z[self._second]) - self._kept_reach).min())
            if self._first.size
            else float("inf")
        )
        tracking = float(np.abs(z - complex(target[0], target[1])).min())
        violation = A[:, :, 0] * x[:, None] + A[:, :, 1] * y[:, None] - b
        padding = (A[:, :, 0] == 0.0) & (A[:, :, 1] == 0.0)
        # a padded row's violation is -b: below 0 for 0 . p <= 1, so it never sets the maximum
        excursions = np.maximum(np.where(padding, 0.0, violation).max(axis=1), 0.0)
        empty = padding.all(axis=1) | (padding & (b < 0.0)).any(axis=1)
        return StepFigures(obstacle, agent, tracking, excursions, empty, float(excursions.max()))

    def _refresh(self, z: np.ndarray) -> None:
        """Anchor at ``z`` and keep the pairs that can hold a minimum until the next refresh."""
        self._anchor = z.copy()
        slack = self._slack
        if self._centres.size:
            gap = np.abs(z[:, None] - self._centres) - self._reach
            agent, obstacle = np.nonzero(gap <= gap.min() + 2.0 * slack)
            self._obstacle_agent = agent
            self._obstacle_centre = self._centres[obstacle]
            self._obstacle_reach = self._reach[agent, obstacle]
        else:
            self._obstacle_agent = np.zeros(0, dtype=np.intp)
        first, second = self._pairs
        if first.size:
            gap = np.abs(z[first] - z[second]) - self._pair_reach
            keep = gap <= gap.min() + 4.0 * slack
            self._first, self._second = first[keep], second[keep]
            self._kept_reach = self._pair_reach[keep]
        else:
            self._first = self._second = first
            self._kept_reach = np.zeros(0)
        self._anchor_xy = np.column_stack([z.real, z.imag])
        agent = self._obstacle_agent
        centres = self._obstacle_centre if agent.size else np.zeros(0, dtype=complex)
        reach = self._obstacle_reach if agent.size else np.zeros(0)
        self._kernel_pairs = (
            np.ascontiguousarray(agent, dtype=np.intp),
            np.ascontiguousarray(centres.real),
            np.ascontiguousarray(centres.imag),
            np.ascontiguousarray(reach, dtype=np.float64),
            np.ascontiguousarray(self._first, dtype=np.intp),
            np.ascontiguousarray(self._second, dtype=np.intp),
            np.ascontiguousarray(self._kept_reach, dtype=np.float64),
        )


@njit(cache=True)
def _figures(
    xy, tx, ty, A, b, anchor, slack, pairs, allowance, outside, out, excursions, empty
):  # pragma: no cover - compiled; tested against StepMetrics.figures_numpy
    """The figures of :meth:`StepMetrics.__call__` into ``out`` (obstacle, agent, tracking
    clearance, largest excursion, exit onsets against ``allowance`` (n,), ``outside`` updated),
    ``excursions`` and ``empty``; False (nothing written) when a drone is farther than ``slack``
    from its anchor, so that the candidate pairs must be renewed first."""
    agent_of, cx, cy, reach, first, second, pair_reach = pairs
    n = xy.shape[0]
    for i in range(n):
        if math.hypot(xy[i, 0] - anchor[i, 0], xy[i, 1] - anchor[i, 1]) > slack:
            return False
    obstacle = np.inf
    for k in range(agent_of.size):
        i = agent_of[k]
        obstacle = min(obstacle, math.hypot(xy[i, 0] - cx[k], xy[i, 1] - cy[k]) - reach[k])
    # min_k (d_k - r_i - r_j): with equal radii exactly min_k d_k - 2 r (rounding is monotone)
    agent = np.inf
    for k in range(first.size):
        i, j = first[k], second[k]
        agent = min(agent, math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]) - pair_reach[k])
    tracking = np.inf
    for i in range(n):
        tracking = min(tracking, math.hypot(xy[i, 0] - tx, xy[i, 1] - ty))
    rows = A.shape[1]
    largest, onsets = -np.inf, 0
    for i in range(n):
        worst, all_padding, overflow = -np.inf, True, False
        x, y = xy[i, 0], xy[i, 1]
        for k in range(rows):
            a0, a1 = A[i, k, 0], A[i, k, 1]
            if a0 == 0.0 and a1 == 0.0:
                value = 0.0
                overflow = overflow or b[i, k] < 0.0
            else:
                value = a0 * x + a1 * y - b[i, k]
                all_padding = False
            worst = max(worst, value)
        excursion = max(worst, 0.0)
        excursions[i] = excursion
        empty[i] = all_padding or overflow
        largest = max(largest, excursion)
        now = excursion > allowance[i] or empty[i]
        if now and not outside[i]:
            onsets += 1
        outside[i] = now
    out[0], out[1], out[2], out[3], out[4] = obstacle, agent, tracking, largest, onsets
    return True


def time_to_capture(tracking_error: np.ndarray, dt: float, radius: float) -> float | None:
    """First time the nearest pursuer is within ``radius`` of the target, s; None if never.

    ``summary.json`` ``time_to_capture`` (with the scenario's ``[target] capture_radius``); the
    batch's result lines carry the summary's value.

    Parameters
    ----------
    tracking_error : np.ndarray
        Distance from the target to the nearest pursuer after each physics step, m, shape (T,).
    dt : float
        Physics step, s (sample k is at time (k + 1) dt).
    radius : float
        Capture radius, m.
    """
    error = np.asarray(tracking_error, dtype=float).reshape(-1)
    hits = np.flatnonzero(error <= radius)
    return float((hits[0] + 1) * dt) if hits.size else None
