"""The standard comparison suite: fixed scenario families x seeds x planner/controller pairs.

``oavc compare --suite standard [--seeds N] [--families a,b] [--controllers c] [--duration S]
[--workers K] [--out DIR]`` flies every run of the suite through the batch machinery
(:func:`oavc.batch.run_batch`: resumable, ``results.jsonl``, ``summary.csv``, ``report.md``) and
writes, in ``DIR`` (default ``out/suite/<version>``):

- ``leaderboard.md`` and ``leaderboard.csv``: one row per planner/controller pair over all the
  families (``family = "all"``) and one per family and pair (:data:`COLUMNS`); the suite version
  is in every row, so tables from different suite versions are never mixed;
- ``plots/leaderboard_scatter.png`` (worst clearance against mean distance to the target, one
  point per family and pair) and ``plots/collision_free_by_family.png`` (bars);
- ``suite.json``: the version, its fingerprint and the options of the call. Resuming in a folder
  made by another suite version is refused (exit 2).

The suite (version :data:`SUITE_VERSION`) is the scenario files ``scenarios/suite/*.toml``
(:data:`FAMILIES`), seeds ``0 .. N-1`` (``N`` = :data:`DEFAULT_SEEDS` unless ``--seeds``) and
the pairs :data:`PAIRS`. Which pairs "apply" (decided; README "Baselines and the standard
suite"): the MPC with every built-in planner (it is defined on any cell); the direct law with
the obstacle-safe planners only (on a cell that is not obstacle-safe it flies into obstacles by
construction: nothing to measure); the barrier-certificate filter with ``voronoi`` (the
Robotarium's Lloyd descent through certificates, the literature's baseline) and ``oavc`` (the
same waypoint as OAVC + MPC, so only the safety layer differs); the learned planner
(``learned``, the shipped policy, ``oavc.env``) with the MPC, as the issue of learned planners
asks (a policy only picks waypoints inside the cells). Plug-ins are not part of the
standard suite (it would change with what is installed). :func:`fingerprint` hashes the
families' files, the seeds and the pairs; ``tests/test_suite.py`` pins it, so changing any of
them without a new version fails the test.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from oavc.errors import InputError
from oavc.summary import RunStatus

SUITE_VERSION = "standard-1"
SUITE_NAMES = ("standard",)
DEFAULT_SEEDS = 20
#: Scenario families, in the table's order (file ``scenarios/suite/<family>.toml``).
FAMILIES = (
    "paper_moving_target",
    "paper_barricade",
    "forest",
    "wall_with_gap",
    "corridor",
    "crowd",
    "wind_noisy",
)
#: (planner, controller) pairs, in the table's order.
PAIRS = (
    ("voronoi", "mpc"),
    ("voronoi_obstacles", "mpc"),
    ("bvc", "mpc"),
    ("oavc", "mpc"),
    ("oavc_geodesic", "mpc"),
    ("learned", "mpc"),
    ("oavc", "direct"),
    ("oavc_geodesic", "direct"),
    ("voronoi", "cbf"),
    ("oavc", "cbf"),
)
#: Controllers that do not use the cells: their cell overlaps are not reported (n/a).
CELL_FREE = ("cbf",)
COLUMNS = (
    "suite",
    "family",
    "planner",
    "controller",
    "runs",
    "seeds",
    "errors",
    "collision_free",
    "min_obstacle_clearance",
    "median_obstacle_clearance",
    "min_agent_clearance",
    "median_agent_clearance",
    "cell_overlaps_per_run",
    "captured",
    "median_time_to_capture",
    "mean_distance_to_target",
    "mean_cost_integral",
    "controller_fallbacks_per_run",
    "compute_ms_per_tick",
)
SUITE_FILE = "suite.json"


def suite_dir() -> Path:
    """The folder of the suite's scenario files (``scenarios/suite``, bundled as package data)."""
    from oavc.paths import scenarios_dir

    return scenarios_dir() / "suite"


def family_path(family: str) -> Path:
    """The scenario file of ``family``."""
    return suite_dir() / f"{family}.toml"


def fingerprint() -> str:
    """SHA-256 of the suite's definition: every family file's bytes, the seeds and the pairs."""
    digest = hashlib.sha256()
    definition = {"families": list(FAMILIES), "seeds": DEFAULT_SEEDS, "pairs": list(PAIRS)}
    digest.update(json.dumps(definition, sort_keys=True).encode())
    for family in FAMILIES:
        digest.update(family.encode() + b"\0" + family_path(family).read_bytes() + b"\0")
    return digest.hexdigest()


@dataclass(frozen=True)
class SuiteOptions:
    """What a call of the suite flies (the defaults are the standard suite).

    Attributes
    ----------
    seeds : int
        Seeds ``0 .. seeds - 1``.
    families : tuple of str
        Families to fly (a subset of :data:`FAMILIES`, in its order).
    controllers : tuple of str
        Controllers whose pairs are flown (a subset of those in :data:`PAIRS`).
    duration : float or None
        Duration override, s (None: the files' 15 s).
    """

    seeds: int = DEFAULT_SEEDS
    families: tuple[str, ...] = FAMILIES
    controllers: tuple[str, ...] = tuple(dict.fromkeys(c for _, c in PAIRS))
    duration: float | None = None

    @property
    def complete(self) -> bool:
        """True when this is the whole standard suite (at least the default seeds)."""
        return (
            self.seeds >= DEFAULT_SEEDS
            and self.families == FAMILIES
            and set(self.controllers) == {c for _, c in PAIRS}
            and self.duration is None
        )

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        return tuple(p for p in PAIRS if p[1] in self.controllers)


def suite_options(
    name: str,
    *,
    seeds: int | None = None,
    families: Sequence[str] | None = None,
    controllers: Sequence[str] | None = None,
    duration: float | None = None,
) -> SuiteOptions:
    """Checked options of a suite call (``--suite``, ``--seeds``, ``--families``, ...).

    Raises
    ------
    oavc.errors.InputError
        ``--suite: ...`` for an unknown suite, ``--families``/``--controllers``/``--seeds``/
        ``--duration: ...`` for a name not in the suite or a bad count.
    """
    from oavc.validation import check_name

    check_name(name, SUITE_NAMES, what="suite", source="--suite", key="suite")
    if seeds is not None and not (isinstance(seeds, int) and seeds >= 1):
        raise InputError("--seeds", "seeds", f"must be an integer >= 1, got {seeds!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError("--duration", "duration", f"must be > 0, got {duration!r}")
    chosen_families = FAMILIES
    if families:
        for family in families:
            check_name(family, FAMILIES, what="family", source="--families", key="families")
        chosen_families = tuple(f for f in FAMILIES if f in set(families))
    known_controllers = tuple(dict.fromkeys(c for _, c in PAIRS))
    chosen_controllers = known_controllers
    if controllers:
        for controller in controllers:
            check_name(
                controller, known_controllers, what="controller of the suite",
                source="--controllers", key="controllers",
            )  # fmt: skip
        chosen_controllers = tuple(c for c in known_controllers if c in set(controllers))
    return SuiteOptions(
        seeds=DEFAULT_SEEDS if seeds is None else seeds,
        families=chosen_families,
        controllers=chosen_controllers,
        duration=duration,
    )


def plan_suite(options: SuiteOptions):
    """Every run of the call, as :class:`oavc.batch.RunSpec`, seed by seed (then family, pair):
    a suite stopped early has whole seeds of every family and pair, and ``--seeds k`` on the
    same folder then tables the first k."""
    from oavc.batch import plan_batch

    specs = []
    for path in (family_path(family) for family in options.families):
        for planner, controller in options.pairs:
            specs += plan_batch(
                [path],
                seeds=options.seeds,
                planners=[planner],
                controllers=[controller],
                duration=options.duration,
            )
    return sorted(specs, key=lambda spec: spec.seed)  # stable: family, pair order kept


def _check_folder(out: Path, options: SuiteOptions, *, write: bool = True) -> None:
    """Refuse a folder holding another suite version's runs; record this call's options
    (unless ``write`` is False)."""
    meta = out / SUITE_FILE
    if meta.exists():
        try:
            previous = json.loads(meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(str(meta), "version", f"cannot be read: {exc}") from None
        if previous.get("version") != SUITE_VERSION or previous.get("fingerprint") != fingerprint():
            raise InputError(
                str(meta),
                "version",
                f"the folder holds runs of suite {previous.get('version')!r} (another "
                f"definition); this is {SUITE_VERSION!r}: use another --out",
            )
    if not write:
        return
    out.mkdir(parents=True, exist_ok=True)
    meta.write_text(
        json.dumps(
            {
                "suite": "standard",
                "version": SUITE_VERSION,
                "fingerprint": fingerprint(),
                "seeds": options.seeds,
                "families": list(options.families),
                "pairs": [list(p) for p in options.pairs],
                "duration": options.duration,
                "complete": options.complete,
            },
            indent=2,
        )
        + "\n"
    )


def run_suite(options: SuiteOptions, out: str | Path, **batch_options: Any):
    """Fly the suite (resuming what ``out`` holds) and write the leaderboard.

    Parameters
    ----------
    options : SuiteOptions
        From :func:`suite_options`.
    out : str or Path
        Output folder.
    **batch_options
        Passed to :func:`oavc.batch.run_batch` (``workers``, ``backend``, ``progress``, ...).

    Returns
    -------
    (BatchOutcome, Path)
        The batch's outcome and the path of ``leaderboard.md``.
    """
    from oavc.batch import check_batch, run_batch

    out = Path(out)
    specs = plan_suite(options)  # every input checked before anything is written
    _check_folder(out, options, write=False)
    check_batch(specs, out, **batch_options)  # workers, backend, the runs already there
    _check_folder(out, options)
    outcome = run_batch(specs, out, **batch_options)
    wanted = {spec.run_id for spec in specs}
    records = [r for run_id, r in outcome.records.items() if run_id in wanted]
    rows = leaderboard_rows(records, options)
    path = write_leaderboard(rows, out, options, n_runs=len(specs))
    return outcome, path


# ---------------------------------------------------------------------------- the leaderboard
def _values(records: list[dict], key: str) -> list[float]:
    out = []
    for record in records:
        value = record.get(key)
        if isinstance(value, (int, float)) and math.isfinite(value):
            out.append(float(value))
    return out


def compute_per_tick(record: dict) -> float | None:
    """Plan + controller wall time per planner tick, ms (``time_per_stage`` / ``planner_ticks``)."""
    stages, ticks = record.get("time_per_stage") or {}, record.get("planner_ticks")
    if not ticks:
        return None
    return 1e3 * (stages.get("plan", 0.0) + stages.get("mpc", 0.0)) / ticks


def _row(family: str, planner: str, controller: str, records: list[dict]) -> dict[str, Any]:
    finished = [r for r in records if r.get("status") in (RunStatus.OK, RunStatus.COLLISION)]
    obstacle = _values(finished, "min_obstacle_clearance")
    agent = _values(finished, "min_agent_clearance")
    captures = [r for r in finished if r.get("time_to_capture") is not None]
    ticks = [c for c in map(compute_per_tick, finished) if c is not None]

    def mean(values):
        return float(np.mean(values)) if values else None

    def median(values):
        return float(np.median(values)) if values else None

    overlaps = None
    if controller not in CELL_FREE:
        overlaps = mean(_values(finished, "cell_overlaps"))
    return {
        "suite": SUITE_VERSION,
        "family": family,
        "planner": planner,
        "controller": controller,
        "runs": len(records),
        "seeds": len({r.get("seed") for r in records}),
        "errors": sum(r.get("status") == RunStatus.ERROR for r in records),
        "collision_free": (
            sum(r.get("status") == RunStatus.OK for r in finished) / len(finished)
            if finished
            else None
        ),
        "min_obstacle_clearance": min(obstacle) if obstacle else None,
        "median_obstacle_clearance": median(obstacle),
        "min_agent_clearance": min(agent) if agent else None,
        "median_agent_clearance": median(agent),
        "cell_overlaps_per_run": overlaps,
        "captured": len(captures) / len(finished) if finished else None,
        "median_time_to_capture": median(_values(captures, "time_to_capture")),
        "mean_distance_to_target": mean(_values(finished, "mean_tracking_error")),
        "mean_cost_integral": mean(_values(finished, "cost_integral")),
        "controller_fallbacks_per_run": mean(_values(finished, "mpc_fallbacks")),
        "compute_ms_per_tick": median(ticks),
    }


def leaderboard_rows(records: Sequence[dict], options: SuiteOptions) -> list[dict[str, Any]]:
    """The leaderboard: per pair over all families (``family = "all"``), then per family."""
    by_key: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for record in records:
        by_key[(record["scenario"], record["planner"], record["controller"])].append(record)
    rows = []
    for planner, controller in options.pairs:
        pooled = [r for f in options.families for r in by_key.get((f, planner, controller), [])]
        rows.append(_row("all", planner, controller, pooled))
    for family in options.families:
        for planner, controller in options.pairs:
            rows.append(
                _row(family, planner, controller, by_key.get((family, planner, controller), []))
            )
    return rows


def _cell(value: Any, key: str) -> str:
    if value is None:
        return "n/a"
    if key in ("collision_free", "captured"):
        return f"{100 * value:.0f} %"
    if isinstance(value, float):
        if key == "compute_ms_per_tick":
            return f"{value:.2f}"
        if "clearance" in key:
            return f"{100 * value:.1f}"  # cm
        return f"{value:.2f}"
    return str(value)


MD_COLUMNS = (
    ("planner", "planner"),
    ("controller", "controller"),
    ("runs", "runs"),
    ("errors", "errors"),
    ("collision_free", "collision-free"),
    ("min_obstacle_clearance", "min obst. clear. (cm)"),
    ("min_agent_clearance", "min agent clear. (cm)"),
    ("cell_overlaps_per_run", "cell overlaps / run"),
    ("captured", "captured"),
    ("median_time_to_capture", "median capture (s)"),
    ("mean_distance_to_target", "mean dist. to target (m)"),
    ("mean_cost_integral", "∫H dt (m² s)"),
    ("controller_fallbacks_per_run", "fallbacks / run"),
    ("compute_ms_per_tick", "compute (ms/tick)"),
)


def _table(rows: list[dict]) -> list[str]:
    lines = [
        "| suite | " + " | ".join(title for _, title in MD_COLUMNS) + " |",
        "|---|" + "---|" * len(MD_COLUMNS),
    ]
    for row in rows:
        cells = [_cell(row[key], key) for key, _ in MD_COLUMNS]
        lines.append(f"| {row['suite']} | " + " | ".join(cells) + " |")
    return lines


def write_leaderboard(
    rows: list[dict], out: str | Path, options: SuiteOptions, *, n_runs: int
) -> Path:
    """``leaderboard.md``, ``leaderboard.csv`` and the plots in ``out``; the path of the .md."""
    out = Path(out)
    with (out / "leaderboard.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row[k] is None else row[k] for k in COLUMNS})
    plots = _plots(rows, out / "plots")
    scope = "the complete standard suite" if options.complete else "a PARTIAL run of the suite"
    lines = [
        f"# Leaderboard, suite {SUITE_VERSION}",
        "",
        f"{scope}: {len(options.families)} families x {options.seeds} seeds x "
        f"{len(options.pairs)} planner/controller pairs = {n_runs} runs"
        + (f", duration {options.duration:g} s" if options.duration else ", 15 s each")
        + f". Fingerprint `{fingerprint()[:16]}`.",
        "",
        "Clearances are surface distances (worst run), collision-free and captured are shares "
        "of the finished runs, compute is plan + controller wall time per planner tick "
        "(median run). Cell overlaps are n/a for controllers that do not use cells.",
        "",
        "## All families",
        "",
        *_table([r for r in rows if r["family"] == "all"]),
    ]
    for family in options.families:
        lines += ["", f"## {family}", "", *_table([r for r in rows if r["family"] == family])]
    if plots:
        lines += ["", "## Plots", ""] + [f"![{name}](plots/{name})" for name in plots]
    path = out / "leaderboard.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _label(row: dict) -> str:
    return f"{row['planner']}+{row['controller']}"


def _plots(rows: list[dict], folder: Path) -> list[str]:
    """The scatter and the per-family bars (matplotlib object API, no pyplot)."""
    from matplotlib.figure import Figure

    folder.mkdir(parents=True, exist_ok=True)
    family_rows = [r for r in rows if r["family"] != "all"]
    labels = list(dict.fromkeys(_label(r) for r in family_rows))
    families = list(dict.fromkeys(r["family"] for r in family_rows))
    written = []
    cmap = __import__("matplotlib").colormaps["tab10"]
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    ax = fig.add_subplot()
    markers = "osD^v<>pP*"
    for k, label in enumerate(labels):
        points = [
            (
                r["mean_distance_to_target"],
                100 * min(r["min_obstacle_clearance"], r["min_agent_clearance"]),
            )
            for r in family_rows
            if _label(r) == label
            and None
            not in (
                r["mean_distance_to_target"],
                r["min_obstacle_clearance"],
                r["min_agent_clearance"],
            )
        ]
        if points:
            x, y = zip(*points, strict=True)
            ax.scatter(
                x, y, label=label, color=cmap(k % 10), marker=markers[k % len(markers)], alpha=0.8
            )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("mean distance to the target (m)")
    ax.set_ylabel("worst clearance, obstacle or agent (cm)")
    ax.set_title(f"{SUITE_VERSION}: safety vs tracking (one point per family and pair)")
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(folder / "leaderboard_scatter.png", dpi=110)
    written.append("leaderboard_scatter.png")
    fig = Figure(figsize=(max(9, 1.3 * len(families) + 3), 4.5), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(labels))
    for k, label in enumerate(labels):
        shares = []
        for family in families:
            row = next(r for r in family_rows if r["family"] == family and _label(r) == label)
            shares.append(100 * (row["collision_free"] or 0.0))
        ax.bar(np.arange(len(families)) + (k - (len(labels) - 1) / 2) * width, shares, width,
               label=label, color=cmap(k % 10))  # fmt: skip
    ax.set_xticks(np.arange(len(families)), families, rotation=15)
    ax.set_ylabel("collision-free runs (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{SUITE_VERSION}: collision-free share per family")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the bars
    fig.savefig(folder / "collision_free_by_family.png", dpi=110)
    written.append("collision_free_by_family.png")
    return written
