"""Obstacle families: walls, corridors, rings and forests of cylinders, from a few parameters.

Pure numpy (and scipy's k-d tree); no MuJoCo. Every function returns rows ``x, y, R`` (m) that the
layout (:mod:`oavc.layout`) appends to a scenario's obstacles, and raises :class:`FamilyError`
naming the parameter at fault (the layout turns it into a ``FILE: obstacles.walls[0].KEY:
message`` error) when the parameters describe no such structure.

Geometry (each property is tested, ``tests/test_families.py``):

* **wall**: cylinders of radius R with centres on the segment ``start``-``end``, both ends
  centred on the endpoints, neighbours at most ``spacing`` apart (< 2 R, so they overlap: no gap
  between neighbours). Gap i is centred at ``gap_at[i]`` x the length; the cylinders on either
  side are centred ``w / 2 + R`` from it, so the strip across the wall of width ``w`` at the gap
  is free of every cylinder of the wall and the flanking surfaces are exactly ``w`` apart.
* **corridor**: two gapless walls parallel to the centre line ``start``-``end``, their centres
  ``w / 2 + R`` to either side: the free width between them is ``w`` at its narrowest (across
  the cylinder centres), wider between them.
* **ring**: a wall bent into a circle of centre-line radius rho; neighbours at most ``spacing``
  apart along the chord; gap i centred at angle ``2 pi gap_at[i]`` (counter-clockwise from +x),
  its flanking centres ``w + 2 R`` apart (surfaces ``w`` apart).
* **forest**: non-overlapping trunks of radii uniform in ``[lo, hi]``, each wholly inside the
  region and at least ``min_gap`` (surface to surface) from every other trunk and every obstacle
  placed before it, drawn by random sequential addition until the trunks cover ``coverage`` of
  the region's area. The last trunks are shrunk (never below ``lo``) so that the covered fraction
  is within ``pi lo^2 / 2`` of the stated area. Random sequential addition jams near 55 %
  coverage (less with a gap): a forest that cannot be completed within
  :data:`MAX_FOREST_CANDIDATES` draws is an error on ``coverage``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "MAX_FAMILY_CYLINDERS",
    "MAX_FOREST_CANDIDATES",
    "FamilyError",
    "corridor",
    "forest",
    "ring",
    "wall",
]

#: cylinders of one family (a wall 1 km long at 1 cm spacing would be 100,000: refused beyond)
MAX_FAMILY_CYLINDERS = 100_000
#: random candidates a forest may draw before it is declared impossible
MAX_FOREST_CANDIDATES = 1_000_000
_NEIGHBOURS = 16  # nearest placed discs checked per forest candidate (more: a ball query)


class FamilyError(ValueError):
    """Parameters that describe no structure; ``key`` names the parameter at fault.

    Parameters
    ----------
    key : str
        The family's parameter (``"gap_width"``, ``"coverage"``, ...).
    message : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key
        self.message = message


def _check_count(count: int, key: str) -> None:
    if count > MAX_FAMILY_CYLINDERS:
        raise FamilyError(key, f"needs {count} cylinders (at most {MAX_FAMILY_CYLINDERS})")


def _check_spacing(radius: float, spacing: float | None) -> float:
    if not radius > 0.0:
        raise FamilyError("radius", f"must be > 0, got {radius:g}")
    spacing = radius if spacing is None else float(spacing)
    if not 0.0 < spacing < 2.0 * radius:
        raise FamilyError(
            "spacing",
            f"{spacing:g} m: neighbouring cylinders of radius {radius:g} m overlap only for "
            f"0 < spacing < {2 * radius:g} m",
        )
    return spacing


def _gap_centres(gaps: int, gap_width: float | None, gap_at, default) -> np.ndarray:
    """Gap centres as fractions in (0, 1), strictly increasing (``default(gaps)`` if absent)."""
    if gaps < 0:
        raise FamilyError("gaps", f"must be >= 0, got {gaps}")
    if gaps and not (gap_width is not None and gap_width > 0.0):
        raise FamilyError("gap_width", "required (> 0) when gaps > 0")
    at = default(gaps) if gap_at is None else np.asarray(gap_at, dtype=float).reshape(-1)
    if len(at) != gaps:
        raise FamilyError("gap_at", f"needs {gaps} entries (one per gap), got {len(at)}")
    if np.any((at <= 0.0) | (at >= 1.0)):
        raise FamilyError("gap_at", f"fractions must lie in (0, 1), got {at.tolist()}")
    if np.any(np.diff(at) <= 0.0):
        raise FamilyError("gap_at", f"must be strictly increasing, got {at.tolist()}")
    return at


def _fill(low: float, high: float, step: float) -> np.ndarray:
    """Evenly spaced parameters from ``low`` to ``high`` (both included), at most ``step`` apart."""
    intervals = max(0, math.ceil((high - low) / step - 1e-9))
    if intervals == 0:
        return np.array([0.5 * (low + high)])
    return low + (high - low) * np.arange(intervals + 1) / intervals


def _solid_runs(centres: np.ndarray, half: float, total: float, closed: bool, unit: str):
    """The [low, high] runs of a wall's parameter between gaps ``half`` each side of ``centres``.

    Raises :class:`FamilyError` on ``gap_width`` when two gaps (or a gap and an open end) leave no
    room for one cylinder between them.
    """
    if closed and len(centres) == 0:
        return []
    edges = [(c - half, c + half) for c in centres]
    runs = []
    if closed:
        for i, (_, after) in enumerate(edges):
            before = edges[(i + 1) % len(edges)][0] + (total if i + 1 == len(edges) else 0.0)
            runs.append((after, before))
    else:
        bounds = [0.0, *[e for edge in edges for e in edge], total]
        runs = list(zip(bounds[::2], bounds[1::2], strict=True))
    k = len(centres)
    for i, (low, high) in enumerate(runs):
        if high < low - 1e-12:
            if closed:
                where = f"gap {i} and gap {(i + 1) % k}"
            else:
                first = "the wall's start" if i == 0 else f"gap {i - 1}"
                where = f"{first} and " + ("the wall's end" if i == k else f"gap {i}")
            raise FamilyError(
                "gap_width",
                f"no room for a cylinder between {where}: each gap takes {half:g} {unit} each "
                "side of its centre (gap_width / 2 + radius); use fewer or narrower gaps",
            )
    return [(low, max(low, high)) for low, high in runs]


def wall(
    start,
    end,
    radius: float,
    spacing: float | None = None,
    gaps: int = 0,
    gap_width: float | None = None,
    gap_at=None,
) -> np.ndarray:
    """A straight wall of overlapping cylinders with ``gaps`` gaps of width ``gap_width``.

    Parameters
    ----------
    start, end : array_like of 2 float
        The wall's centre line, m; the end cylinders are centred on these points.
    radius : float
        R, every cylinder's radius, m.
    spacing : float, optional
        Most distance between neighbouring centres, m, 0 < spacing < 2 R (default R).
    gaps : int
        k, number of gaps.
    gap_width : float, optional
        w, m: the free width of every gap (required when ``gaps`` > 0).
    gap_at : sequence of float, optional
        Gap centres as strictly increasing fractions of the length in (0, 1); default evenly
        spaced, ``(i + 1) / (k + 1)``.

    Returns
    -------
    numpy.ndarray
        Rows ``x, y, R`` (m), ordered from ``start`` to ``end``.

    Raises
    ------
    FamilyError
        A zero length (on ``end``), no overlap between neighbours (``spacing``), gaps that do
        not fit (``gap_width``, ``gap_at``), more than :data:`MAX_FAMILY_CYLINDERS`.
    """
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.hypot(*(b - a)))
    if not length > 0.0:
        raise FamilyError("end", "the wall has no length (end == start)")
    spacing = _check_spacing(radius, spacing)
    at = _gap_centres(gaps, gap_width, gap_at, lambda k: np.arange(1, k + 1) / (k + 1))
    half = 0.5 * (gap_width or 0.0) + radius
    runs = _solid_runs(at * length, half, length, closed=False, unit="m")
    _check_count(sum(math.ceil((hi - lo) / spacing) + 1 for lo, hi in runs), "spacing")
    t = np.concatenate([_fill(lo, hi, spacing) for lo, hi in runs])
    centres = a + np.outer(t / length, b - a)
    return np.column_stack([centres, np.full(len(t), float(radius))])


def corridor(start, end, width: float, radius: float, spacing: float | None = None) -> np.ndarray:
    """Two gapless walls either side of the centre line, ``width`` apart at their narrowest.

    Parameters
    ----------
    start, end : array_like of 2 float
        The corridor's centre line, m.
    width : float
        w, m: the free width between the walls' inner surfaces (> 0).
    radius, spacing : float
        As in :func:`wall`.

    Returns
    -------
    numpy.ndarray
        Rows ``x, y, R`` (m): the left wall (seen from ``start``), then the right one.
    """
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.hypot(*(b - a)))
    if not length > 0.0:
        raise FamilyError("end", "the corridor has no length (end == start)")
    if not width > 0.0:
        raise FamilyError("width", f"must be > 0, got {width:g}")
    u = (b - a) / length
    offset = (0.5 * width + radius) * np.array([-u[1], u[0]])
    left = wall(a + offset, b + offset, radius, spacing)
    _check_count(2 * len(left), "spacing")
    return np.vstack([left, wall(a - offset, b - offset, radius, spacing)])


def ring(
    centre,
    radius: float,
    cylinder_radius: float,
    spacing: float | None = None,
    gaps: int = 0,
    gap_width: float | None = None,
    gap_at=None,
) -> np.ndarray:
    """A circular wall of overlapping cylinders with ``gaps`` gaps of width ``gap_width``.

    Parameters
    ----------
    centre : array_like of 2 float
        The ring's centre, m.
    radius : float
        rho, the radius of the circle through the cylinder centres, m (> 0).
    cylinder_radius : float
        R, every cylinder's radius, m.
    spacing : float, optional
        Most distance (chord) between neighbouring centres, m, 0 < spacing < 2 R (default R).
    gaps, gap_width : optional
        As in :func:`wall`; a gap's flanking centres are ``w + 2 R`` apart, which needs
        ``w / 2 + R < rho``.
    gap_at : sequence of float, optional
        Gap centres as strictly increasing fractions of the turn in (0, 1), counter-clockwise
        from +x; default ``i / k + 1 / (2 k)`` (evenly spaced).

    Returns
    -------
    numpy.ndarray
        Rows ``x, y, R`` (m), counter-clockwise.
    """
    if not radius > 0.0:
        raise FamilyError("radius", f"must be > 0, got {radius:g}")
    try:
        spacing = _check_spacing(cylinder_radius, spacing)
    except FamilyError as error:
        key = "cylinder_radius" if error.key == "radius" else error.key
        raise FamilyError(key, error.message) from None
    at = _gap_centres(gaps, gap_width, gap_at, lambda k: (np.arange(k) + 0.5) / max(k, 1))
    chord = 0.5 * (gap_width or 0.0) + cylinder_radius  # half the flanking centres' distance
    if gaps and chord >= radius:
        raise FamilyError(
            "gap_width",
            f"a gap needs gap_width / 2 + cylinder_radius < radius ({chord:g} m >= {radius:g} m)",
        )
    step = 2.0 * math.asin(min(1.0, spacing / (2.0 * radius)))  # angle of a chord of `spacing`
    if gaps == 0:
        count = max(3, math.ceil(2.0 * math.pi / step - 1e-9))
        _check_count(count, "spacing")
        angles = 2.0 * math.pi * np.arange(count) / count
    else:
        half = math.asin(chord / radius)
        runs = _solid_runs(2.0 * math.pi * at, half, 2.0 * math.pi, closed=True, unit="rad")
        _check_count(sum(math.ceil((hi - lo) / step) + 1 for lo, hi in runs), "spacing")
        angles = np.concatenate([_fill(lo, hi, step) for lo, hi in runs])
    points = np.asarray(centre, dtype=float) + radius * np.column_stack(
        [np.cos(angles), np.sin(angles)]
    )
    return np.column_stack([points, np.full(len(angles), float(cylinder_radius))])


def forest(
    rng: np.random.Generator,
    region,
    coverage: float,
    radius,
    min_gap: float = 0.0,
    existing: np.ndarray | None = None,
) -> np.ndarray:
    """Trunks covering ``coverage`` of ``region`` by random sequential addition.

    Parameters
    ----------
    rng : numpy.random.Generator
        The stream to draw from (the layout passes the family's own sub-stream of "obstacles").
    region : sequence of 4 float
        ``(xmin, ymin, xmax, ymax)``, m: every trunk lies wholly inside it.
    coverage : float
        Fraction of the region's area to cover, in (0, 1).
    radius : (float, float)
        Trunk radii uniform in ``[lo, hi]``, m, 0 < lo <= hi.
    min_gap : float
        Least surface distance between trunks, and from a trunk to every ``existing`` obstacle,
        m (>= 0).
    existing : numpy.ndarray, optional
        Obstacles placed before, rows ``x, y, R`` (m).

    Returns
    -------
    numpy.ndarray
        Rows ``x, y, R`` (m), in the order placed; ``sum(pi R^2)`` is within ``pi lo^2 / 2`` of
        ``coverage`` x the region's area.

    Raises
    ------
    FamilyError
        On ``coverage`` when it cannot be reached in :data:`MAX_FOREST_CANDIDATES` draws or
        would need more than :data:`MAX_FAMILY_CYLINDERS` trunks; on ``radius`` when a trunk of
        the largest radius does not fit in the region.
    """
    xmin, ymin, xmax, ymax = (float(v) for v in region)
    lo, hi = (float(v) for v in radius)
    if not 0.0 < lo <= hi:
        raise FamilyError("radius", f"need 0 < lo <= hi, got [{lo:g}, {hi:g}]")
    if not 0.0 < coverage < 1.0:
        raise FamilyError("coverage", f"must lie in (0, 1), got {coverage:g}")
    if not min_gap >= 0.0:
        raise FamilyError("min_gap", f"must be >= 0, got {min_gap:g}")
    size = np.array([xmax - xmin, ymax - ymin])
    if np.any(size < 2.0 * hi):
        raise FamilyError(
            "radius",
            f"a trunk of radius {hi:g} m does not fit in the {size[0]:g} x {size[1]:g} m region",
        )
    target = coverage * float(size[0] * size[1])
    smallest = math.pi * lo * lo
    _check_count(math.floor(target / smallest + 0.5) + 1, "coverage")
    fixed = np.zeros((0, 3)) if existing is None else np.asarray(existing, dtype=float)
    placed = np.empty((0, 3))
    covered, drawn, batch = 0.0, 0, 64
    while target - covered >= 0.5 * smallest:
        if drawn >= MAX_FOREST_CANDIDATES:
            raise FamilyError(
                "coverage",
                f"reached {covered / (size[0] * size[1]):.3f} of {coverage:g} after {drawn} random "
                f"candidates (trunks {min_gap:g} m apart jam): lower the coverage or min_gap, or "
                "use larger trunks",
            )
        radii = rng.uniform(lo, hi, size=batch)
        centres = (
            np.array([xmin, ymin])
            + radii[:, None]
            + rng.random((batch, 2)) * (size - 2.0 * radii[:, None])
        )
        drawn += batch
        blocking = np.vstack([fixed, placed])
        keep = _clear(centres, radii, blocking, min_gap)
        fresh: list[np.ndarray] = []
        for centre, r in zip(centres[keep], radii[keep], strict=True):
            if fresh:
                others = np.array(fresh)
                if np.any(np.hypot(*(others[:, :2] - centre).T) - others[:, 2] - r < min_gap):
                    continue
            remaining = target - covered
            if remaining < 0.5 * smallest:
                break
            r = max(lo, min(r, math.sqrt(remaining / math.pi)))  # shrinking keeps every gap
            fresh.append(np.array([centre[0], centre[1], r]))
            covered += math.pi * r * r
        if fresh:
            placed = np.vstack([placed, fresh])
        batch = min(4096, 2 * batch)
    return placed


def _clear(centres: np.ndarray, radii: np.ndarray, discs: np.ndarray, gap: float) -> np.ndarray:
    """Mask of candidates (centres, radii) at least ``gap`` (surface) from every disc."""
    keep = np.ones(len(centres), dtype=bool)
    if len(discs) == 0:
        return keep
    reach = radii + float(discs[:, 2].max()) + gap  # no disc farther than this can conflict
    k = min(_NEIGHBOURS, len(discs))
    distance, index = cKDTree(discs[:, :2]).query(
        centres, k=k, distance_upper_bound=float(reach.max())
    )
    distance, index = distance.reshape(len(centres), k), index.reshape(len(centres), k)
    found = index < len(discs)
    surface = np.where(
        found, distance - discs[np.minimum(index, len(discs) - 1), 2] - radii[:, None], np.inf
    )
    keep = np.all(surface >= gap, axis=1)
    unsure = np.flatnonzero(keep & found[:, -1] & (distance[:, -1] < reach))
    for i in unsure:  # more than k discs within reach: check them all
        surface_all = np.hypot(*(discs[:, :2] - centres[i]).T) - discs[:, 2] - radii[i]
        keep[i] = bool(np.all(surface_all >= gap))
    return keep
