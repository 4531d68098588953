"""Safety and tracking figures computed every physics step (pure numpy, vectorized over agents).

Clearance is surface distance (DESIGN): ``|p_i - z_j| - R_j - r`` for obstacles and
``|p_i - p_k| - 2 r`` for agents, r the drone's physical collision radius. Positions are handled
as complex numbers ``x + iy`` so that every distance table is one ``np.abs`` call: this runs at
the physics rate, where per-call overhead matters more than arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        How far each drone's centre is outside its cell, m (0 inside), shape (n,).
    """

    obstacle_clearance: float
    agent_clearance: float
    tracking_error: float
    excursions: np.ndarray


class StepMetrics:
    """Computes :class:`StepFigures` for a fixed set of obstacles and drones.

    Parameters
    ----------
    obstacles : np.ndarray
        Rows (x, y, R), m, shape (m, 3).
    radius : float
        Drone collision radius r, m.
    n_agents : int
        Number of drones.
    """

    def __init__(self, obstacles: np.ndarray, radius: float, n_agents: int):
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        self._centres = obstacles[:, 0] + 1j * obstacles[:, 1]
        self._reach = obstacles[:, 2] + radius  # obstacle radius plus drone radius
        self._pairs = np.triu_indices(n_agents, 1)
        self._radius = float(radius)

    def __call__(
        self, positions: np.ndarray, target: np.ndarray, A: np.ndarray, b: np.ndarray
    ) -> StepFigures:
        """Figures for drone ``positions`` (n, 2), true ``target`` (2,) and padded cells.

        ``A`` (n, K, 2) holds unit-normal half-plane rows, ``b`` (n, K) their offsets; padded rows
        are ``0 . p <= 1``.
        """
        x, y = positions[:, 0], positions[:, 1]
        z = x + 1j * y
        obstacle = (
            float((np.abs(z[:, None] - self._centres) - self._reach).min())
            if self._centres.size
            else float("inf")
        )
        first, second = self._pairs
        agent = (
            float(np.abs(z[first] - z[second]).min()) - 2.0 * self._radius
            if first.size
            else float("inf")
        )
        tracking = float(np.abs(z - complex(target[0], target[1])).min())
        violation = A[:, :, 0] * x[:, None] + A[:, :, 1] * y[:, None] - b
        excursions = np.maximum(violation.max(axis=1), 0.0)
        return StepFigures(obstacle, agent, tracking, excursions)
