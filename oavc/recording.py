"""The Recorder protocol the loop talks to, the frame it hands over, and the do-nothing recorder.

The Rerun implementation lives in :mod:`oavc.rerun_recorder` (the only module importing rerun).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class Frame:
    """What the loop hands the recorder at the record rate.

    Attributes
    ----------
    time : float
        Simulation time, s.
    positions : np.ndarray
        Drone positions, m, shape (n, 3).
    quaternions : np.ndarray
        Drone attitudes, w, x, y, z (MuJoCo order), shape (n, 4).
    target : np.ndarray
        True target position, m, shape (2,).
    estimate_mean : np.ndarray
        Target estimate mean, m, shape (2,).
    estimate_cov : np.ndarray
        Target estimate position covariance, m^2, shape (2, 2).
    measurements : np.ndarray | None
        The latest noisy measurements, m, shape (n, 2), or None if none since the last frame.
    cells : list[np.ndarray] | None
        Per-agent cell vertices (k, 2), counter-clockwise, or None if the cells did not change.
    centroids : np.ndarray | None
        Density centroids, m, shape (n, 2) (with ``cells``).
    waypoints : np.ndarray | None
        Waypoints, m, shape (n, 2) (with ``cells``).
    predicted_paths : np.ndarray | None
        MPC predicted positions, m, shape (n, N+1, 2), or None if unchanged.
    sight : np.ndarray | None
        Which agents could measure the target at the latest sensing tick (line of sight and
        range), bool, shape (n,); None when neither limit is on or no sensing tick since the
        last frame.
    overlaps : np.ndarray | None
        Pairs ``(i, j)``, int, shape (P, 2), of ``cells`` that overlap
        (:func:`oavc.overlap.overlapping_pairs`; drawn as their intersections), or None.
    scalars : dict[str, float]
        Time series: ``cost`` (H, m^2), ``min_obstacle_clearance``, ``min_agent_clearance``,
        ``tracking_error`` (m), ``mpc_solve_time`` (s), ``mpc_fallbacks`` (count so far),
        ``cell_overlaps`` (overlapping pairs at the latest planner tick).
    """

    time: float
    positions: np.ndarray
    quaternions: np.ndarray
    target: np.ndarray
    estimate_mean: np.ndarray
    estimate_cov: np.ndarray
    measurements: np.ndarray | None = None
    cells: list[np.ndarray] | None = None
    centroids: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    predicted_paths: np.ndarray | None = None
    overlaps: np.ndarray | None = None
    sight: np.ndarray | None = None
    scalars: dict[str, float] = field(default_factory=dict)


class Recorder(Protocol):
    """Receives a run as it happens: ``begin`` once, ``frame`` and ``contact`` as they come, ``end``.

    ``end`` must also be called when the run stops early (exception, SIGINT): the output then holds
    everything up to the stop.
    """

    def begin(
        self, info: dict[str, Any], obstacles: np.ndarray, bounds: tuple, altitude: float
    ) -> None: ...

    def frame(self, frame: Frame) -> None: ...

    def contact(self, event: dict[str, Any]) -> None: ...

    def end(self, summary: dict[str, Any] | None) -> None: ...


class NullRecorder:
    """Records nothing (``oavc run --no-record``); documents the contract."""

    def begin(self, info, obstacles, bounds, altitude) -> None:
        """Static data: ``info`` (scenario name and text, seed, planner, controller), obstacles
        (m, 3), arena bounds (xmin, ymin, xmax, ymax) and flight altitude, m."""

    def frame(self, frame: Frame) -> None:
        """One :class:`Frame`."""

    def contact(self, event) -> None:
        """A contact onset: dict with time, kind, geom1, geom2, position (3,), penetration."""

    def end(self, summary) -> None:
        """The run's summary (None if it died before one existed); flush and close the output."""
