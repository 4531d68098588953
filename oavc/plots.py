"""The paper's run figures as PNG: trajectories (Fig. 4), configuration cost (Fig. 5), cells (Fig. 3).

matplotlib is imported inside the functions with the Agg backend, so importing this module is free.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from oavc.outputs import RUN_FIGURES, write_bytes


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_world(ax, obstacles: np.ndarray, bounds) -> None:
    from matplotlib.patches import Circle, Rectangle

    xmin, ymin, xmax, ymax = bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, color="k", lw=1))
    for x, y, r in obstacles:
        ax.add_patch(Circle((x, y), r, color="tab:blue", alpha=0.45, lw=0))
    ax.set_xlim(xmin - 0.2, xmax + 0.2)
    ax.set_ylim(ymin - 0.2, ymax + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def trajectories_figure(trajectory: dict, path: Path, title: str = "") -> Path:
    """Fig. 4: every pursuer's path (black), the target's (red), over the obstacles."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _draw_world(ax, trajectory["obstacles"], trajectory["bounds"])
    agents = trajectory["agents"]
    for i in range(agents.shape[1]):
        ax.plot(agents[:, i, 0], agents[:, i, 1], color="k", lw=0.9)
        ax.plot(*agents[0, i, :2], marker="o", color="k", ms=3)
        ax.plot(*agents[-1, i, :2], marker="^", color="k", ms=7)
    target = trajectory["target"]
    ax.plot(target[:, 0], target[:, 1], color="tab:red", lw=1.2, label="target")
    ax.plot(*target[-1], marker="x", color="tab:green", ms=10, mew=2, label="target (end)")
    est = trajectory["estimate"]
    ax.plot(est[:, 0], est[:, 1], color="tab:red", lw=0.6, ls=":", label="estimate")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "Trajectories of pursuers (black) and target (red)")
    return _save(fig, path)


def cost_figure(trajectory: dict, path: Path, title: str = "") -> Path:
    """Fig. 5: the configuration cost H (eq. 5) over time."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(trajectory["cost_t"], trajectory["cost"], color="k", lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("configuration cost H [m$^2$]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.set_title(title or "Configuration cost over time")
    return _save(fig, path)


def cells_figure(snapshots: list, trajectory: dict, path: Path, title: str = "") -> Path:
    """Fig. 3: the agents' cells at (up to) four moments (:class:`oavc.runlog.CellSnapshot`
    each), target and estimate marked."""
    plt = _pyplot()
    from matplotlib.patches import Polygon

    k = len(snapshots)
    fig, axes = plt.subplots(1, max(k, 1), figsize=(4.2 * max(k, 1), 4.4), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, snap in zip(axes[0], snapshots, strict=False):
        _draw_world(ax, trajectory["obstacles"], trajectory["bounds"])
        for i, cell in enumerate(snap.cells):
            if len(cell):
                ax.add_patch(Polygon(cell, closed=True, color=colours(i % 10), alpha=0.35, lw=0.8))
        pos = snap.positions
        ax.plot(pos[:, 0], pos[:, 1], "k^", ms=5)
        ax.plot(*snap.target, marker="x", color="tab:green", ms=9, mew=2)
        ax.plot(*snap.estimate, marker="x", color="tab:red", ms=7, mew=1.5)
        ax.set_title(f"t = {snap.time:.1f} s")
    fig.suptitle(
        title or "Cells (shaded), pursuers (triangles), target (green x), estimate (red x)"
    )
    return _save(fig, path)


def write_run_figures(result, out_dir: Path) -> list[Path]:
    """Write Fig. 3, 4 and 5 of a run into ``out_dir`` (:data:`oavc.outputs.RUN_FIGURES`)."""
    out_dir = Path(out_dir)
    s = result.summary
    label = f"{s.scenario} (seed {s.seed}, {s.planner} + {s.controller})"
    trajectories, cost, cells = (out_dir / name for name in RUN_FIGURES)
    return [
        trajectories_figure(result.trajectory, trajectories, label),
        cost_figure(result.trajectory, cost, label),
        cells_figure(result.snapshots, result.trajectory, cells),
    ]


def _save(fig, path: Path) -> Path:
    """Write ``fig`` as PNG atomically (:func:`oavc.outputs.write_bytes`) and close it."""
    path = Path(path)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    write_bytes(path, buffer.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
