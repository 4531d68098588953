"""Line of sight to the target: which agents see it past the obstacle cylinders, and in range.

Pure numpy, no MuJoCo. The segment from an agent at ``a`` to the target at ``b`` is blocked by the
circle ``(c, R)`` (an obstacle cylinder seen from above: the drones and the target fly at one
altitude, below the cylinders' tops) when some point of the segment lies strictly inside it:

    min_{s in [0, 1]} |a + s (b - a) - c| < R,

the minimum taken at ``s* = clip((c - a).(b - a) / |b - a|^2, 0, 1)`` (the foot of the
perpendicular from ``c``, clamped to the segment). A segment that only touches the circle (the
distance equals R) is not blocked. The circle is the obstacle's raw radius: what hides the target
is the physical pillar, not the safety margin around it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["segment_circle_distance", "line_of_sight", "target_visibility"]


def segment_circle_distance(starts: np.ndarray, end: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Least distance from each circle centre to each segment ``starts[i] -> end``.

    Parameters
    ----------
    starts : numpy.ndarray
        Segment starts (the agents), m, shape (n, 2).
    end : numpy.ndarray
        The common segment end (the target), m, shape (2,).
    centres : numpy.ndarray
        Circle centres, m, shape (m, 2).

    Returns
    -------
    numpy.ndarray
        ``d[i, j]``, m, shape (n, m). A zero-length segment gives the point distance.
    """
    a = np.asarray(starts, dtype=float).reshape(-1, 2)
    b = np.asarray(end, dtype=float).reshape(2)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    d = b - a  # (n, 2)
    length2 = np.einsum("ij,ij->i", d, d)  # (n,)
    ac = c[None, :, :] - a[:, None, :]  # (n, m, 2)
    along = np.einsum("imk,ik->im", ac, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(length2[:, None] > 0.0, along / length2[:, None], 0.0)
    s = np.clip(s, 0.0, 1.0)
    foot = a[:, None, :] + s[..., None] * d[:, None, :]
    return np.hypot(foot[..., 0] - c[None, :, 0], foot[..., 1] - c[None, :, 1])


def line_of_sight(starts: np.ndarray, end: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Which segments ``starts[i] -> end`` cross no circle (module docstring).

    Parameters
    ----------
    starts : numpy.ndarray
        Segment starts, m, shape (n, 2).
    end : numpy.ndarray
        Segment end, m, shape (2,).
    circles : numpy.ndarray
        Rows ``x, y, R``, m, shape (m, 3) (may be empty).

    Returns
    -------
    numpy.ndarray
        Bool, shape (n,): True where no circle holds a point of the segment strictly inside it.
    """
    circles = np.asarray(circles, dtype=float).reshape(-1, 3)
    n = np.asarray(starts).reshape(-1, 2).shape[0]
    if not len(circles):
        return np.ones(n, dtype=bool)
    distance = segment_circle_distance(starts, end, circles[:, :2])
    return ~(distance < circles[None, :, 2]).any(axis=1)


def target_visibility(
    agents: np.ndarray,
    target: np.ndarray,
    circles: np.ndarray,
    *,
    line_of_sight_on: bool,
    max_range: float | None,
) -> np.ndarray | None:
    """Which agents measure the target: in line of sight (if asked) and within ``max_range``.

    Parameters
    ----------
    agents : numpy.ndarray
        The agents' true positions, m, shape (n, 2).
    target : numpy.ndarray
        The target's true position, m, shape (2,).
    circles : numpy.ndarray
        Obstacles ``x, y, R``, m, shape (m, 3).
    line_of_sight_on : bool
        Apply the occlusion test.
    max_range : float or None
        Sensing range, m (an agent exactly at it still measures); None: unlimited.

    Returns
    -------
    numpy.ndarray or None
        Bool mask, shape (n,); None when neither limit is on (every agent measures).
    """
    if not line_of_sight_on and max_range is None:
        return None
    agents = np.asarray(agents, dtype=float).reshape(-1, 2)
    target = np.asarray(target, dtype=float).reshape(2)
    seen = np.ones(len(agents), dtype=bool)
    if max_range is not None:
        seen &= np.hypot(*(agents - target).T) <= max_range
    if line_of_sight_on:
        seen &= line_of_sight(agents, target, circles)
    return seen
