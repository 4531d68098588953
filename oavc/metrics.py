"""Safety and tracking figures computed every physics step (pure numpy, vectorized over agents).

Clearance is surface distance (DESIGN): ``|p_i - z_j| - R_j - r`` for obstacles and
``|p_i - p_k| - 2 r`` for agents, r the drone's physical collision radius.
"""

from __future__ import annotations

import numpy as np


def obstacle_clearance(positions: np.ndarray, obstacles: np.ndarray, radius: float) -> float:
    """Smallest surface distance between any drone and any obstacle, m (inf without obstacles).

    Parameters
    ----------
    positions : np.ndarray
        Drone centres, m, shape (n, 2).
    obstacles : np.ndarray
        Rows (x, y, R), m, shape (m, 3).
    radius : float
        Drone collision radius r, m.
    """
    if len(obstacles) == 0:
        return float("inf")
    diff = positions[:, None, :] - obstacles[None, :, :2]
    dist = np.sqrt(np.einsum("nmk,nmk->nm", diff, diff))
    return float(np.min(dist - obstacles[None, :, 2]) - radius)


def agent_clearance(positions: np.ndarray, radius: float) -> float:
    """Smallest surface distance between two drones, m (inf for a single drone)."""
    n = len(positions)
    if n < 2:
        return float("inf")
    diff = positions[:, None, :] - positions[None, :, :]
    dist2 = np.einsum("abk,abk->ab", diff, diff)
    dist2[np.diag_indices(n)] = np.inf
    return float(np.sqrt(dist2.min()) - 2.0 * radius)


def tracking_error(positions: np.ndarray, target: np.ndarray) -> float:
    """Distance from the true target to the nearest pursuer, m."""
    d = positions - target[None, :]
    return float(np.sqrt(np.min(np.einsum("nk,nk->n", d, d))))


def cell_excursions(positions: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How far each agent is outside its cell, m (0 inside), from padded half-planes.

    Parameters
    ----------
    positions : np.ndarray
        Agent positions, m, shape (n, 2).
    A : np.ndarray
        Unit-normal half-plane rows per agent, shape (n, K, 2); padded rows are zero with b = 1.
    b : np.ndarray
        Offsets, shape (n, K).
    """
    violation = np.einsum("nkd,nd->nk", A, positions) - b
    return np.maximum(violation.max(axis=1), 0.0)
