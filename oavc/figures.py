"""Paper figures drawn from the geometry core (matplotlib is imported inside each function)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oavc.geometry import cells

_OVERLAP_TOLERANCE = 1e-9  # m: a cell reaching deeper than this into an obstacle intersects it


def _random_world(rng: np.random.Generator, n_agents: int, n_obstacles: int, bounds):
    """Overlapping random circles and agents placed at least 0.15 m clear of every circle."""
    xmin, ymin, xmax, ymax = bounds
    centres = rng.uniform((xmin, ymin), (xmax, ymax), size=(n_obstacles, 2))
    obstacles = np.column_stack([centres, rng.uniform(0.3, 0.9, n_obstacles)])
    agents: list[np.ndarray] = []
    for _ in range(100_000):
        if len(agents) == n_agents:
            break
        q = rng.uniform((xmin + 0.1, ymin + 0.1), (xmax - 0.1, ymax - 0.1))
        surface = np.hypot(*(obstacles[:, :2] - q).T) - obstacles[:, 2]
        if np.all(surface > 0.15) and all(np.hypot(*(q - a)) > 0.3 for a in agents):
            agents.append(q)
    if len(agents) < n_agents:
        raise ValueError(f"could not place {n_agents} agents clear of {n_obstacles} obstacles")
    return np.array(agents), obstacles


def _cells_meeting_obstacles(cell_vertices, obstacles) -> np.ndarray:
    """(n,) bool: the cell overlaps the interior of at least one obstacle disc."""
    import shapely

    centres = shapely.points(obstacles[:, :2])
    hits = []
    for vertices in cell_vertices:
        if len(vertices) < 3:
            hits.append(False)
            continue
        depth = obstacles[:, 2] - shapely.distance(shapely.Polygon(vertices), centres)
        hits.append(bool(np.any(depth > _OVERLAP_TOLERANCE)))
    return np.array(hits, dtype=bool)


def cell_comparison_figure(
    path, seed: int = 0, n_agents: int = 8, n_obstacles: int = 20, bounds=(0, 0, 10, 10)
) -> dict:
    """Fig. 2: OAVC cells next to Voronoi cells that treat obstacle centres as sites.

    Parameters
    ----------
    path : str or pathlib.Path
        PNG file to write.
    seed : int
        Seed of the random world (numpy Generator).
    n_agents, n_obstacles : int
        Numbers of point agents and of (possibly overlapping) circular obstacles.
    bounds : sequence of 4 float
        Arena ``(xmin, ymin, xmax, ymax)`` (m).

    Returns
    -------
    dict
        ``path``; ``area_ratio`` (list, per agent, OAVC area / Voronoi-with-obstacle-sites area);
        ``oavc_meets_obstacle`` and ``voronoi_meets_obstacle`` (lists of bool per agent);
        ``oavc_cells_intersecting_obstacles`` and ``voronoi_cells_intersecting_obstacles``
        (counts, measured from the polygons).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely

    rng = np.random.default_rng(seed)
    agents, obstacles = _random_world(rng, n_agents, n_obstacles, bounds)
    oavc = cells(agents, obstacles, bounds, kind="oavc")
    voronoi = cells(agents, obstacles, bounds, kind="voronoi_obstacles")
    area_oavc = np.array([shapely.Polygon(v).area if len(v) else 0.0 for v in oavc])
    area_voronoi = np.array([shapely.Polygon(v).area if len(v) else 0.0 for v in voronoi])
    ratio = np.divide(
        area_oavc, area_voronoi, out=np.full(n_agents, np.nan), where=area_voronoi > 0
    )
    oavc_hits = _cells_meeting_obstacles(oavc, obstacles)
    voronoi_hits = _cells_meeting_obstacles(voronoi, obstacles)

    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), constrained_layout=True)
    panels = (
        (axes[0], oavc, dict(facecolor="#4caf50", alpha=0.45, edgecolor="#1b5e20", lw=1.2)),
        (axes[1], voronoi, dict(fill=False, edgecolor="#d62728", ls="--", lw=1.5)),
    )
    titles = (
        f"OAVC: {int(oavc_hits.sum())} cells meet an obstacle",
        f"Voronoi, obstacle centres as sites: {int(voronoi_hits.sum())} cells meet an obstacle",
    )
    for (ax, cell_vertices, style), title in zip(panels, titles, strict=True):
        for x, y, radius in obstacles:
            ax.add_patch(plt.Circle((x, y), radius, color="#1f77b4", alpha=0.55, lw=0))
        for vertices in cell_vertices:
            if len(vertices):
                ax.add_patch(plt.Polygon(vertices, closed=True, **style))
        ax.plot(agents[:, 0], agents[:, 1], "k^", ms=8)
        ax.set_xlim(bounds[0], bounds[2])
        ax.set_ylim(bounds[1], bounds[3])
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    fig.savefig(path, dpi=120)
    plt.close(fig)

    return {
        "path": str(Path(path)),
        "area_ratio": ratio.tolist(),
        "oavc_meets_obstacle": oavc_hits.tolist(),
        "voronoi_meets_obstacle": voronoi_hits.tolist(),
        "oavc_cells_intersecting_obstacles": int(oavc_hits.sum()),
        "voronoi_cells_intersecting_obstacles": int(voronoi_hits.sum()),
    }
