"""Batch reports: ``summary.csv``, ``report.md`` and box/band plots, from ``results.jsonl``.

:func:`write_report` reads a batch folder's ``results.jsonl`` (see :mod:`oavc.results`) and writes

- ``summary.csv``: one row per run (:data:`CSV_COLUMNS`, and after ``seed`` one column per key
  swept with ``oavc batch --set``, holding the run's value);
- ``report.md``: first the safety distributions (:func:`safety_rows`: per scenario and over the
  whole batch, the share of collision-free runs, quantiles of the minimum clearances, how many
  runs had cell exits, cell overlaps or MPC fallbacks and how many), then per scenario a table
  with one row per planner, controller and ``--set`` combination (a ``set`` column appears when
  the scenario's runs were swept);
- ``plots/<scenario>_clearance.png`` and ``_tracking.png`` (box plots per planner) and
  ``_cost.png`` (H over time: median and interquartile band per planner), linked from the report.

Plots use matplotlib's object API (``Figure``), never pyplot, so no global backend is touched.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from oavc.results import RESULTS_NAME, latest, read_results
from oavc.summary import RunStatus

CSV_COLUMNS = (
    "run_id",
    "scenario",
    "planner",
    "controller",
    "seed",
    "status",
    "error",
    "duration",
    "contacts",
    "min_obstacle_clearance",
    "min_agent_clearance",
    "min_clearance",
    "cell_exits",
    "max_cell_excursion",
    "cell_overlaps",
    "stale_holds",
    "stale_plans",
    "mpc_fallbacks",
    "mpc_solves",
    "mean_tracking_error",
    "final_cost",
    "time_to_capture",
    "capture_radius",
    "mean_cell_area",
    "plan_ms_per_tick",
    "mpc_ms_per_tick",
    "wall_time",
    "real_time_factor",
    "n_agents",
    "n_obstacles",
)


def write_report(out_dir: str | Path, records: Sequence[dict] | None = None) -> Path:
    """Write ``summary.csv``, ``report.md`` and the plots of a batch folder.

    Parameters
    ----------
    out_dir : str or Path
        The batch folder.
    records : sequence of dict, optional
        Result lines; default: read ``out_dir/results.jsonl`` (the last line of a run id wins).

    Returns
    -------
    Path
        The ``report.md`` written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if records is None:
        records = read_results(out / RESULTS_NAME)
    runs = list(latest(records).values())
    rows = [summary_row(r) for r in runs]
    write_summary_csv(rows, out / "summary.csv", swept_keys(runs))
    groups = group_rows(rows)
    plots = _write_plots(runs, rows, out / "plots")
    path = out / "report.md"
    path.write_text(render_report(groups, plots, safety_rows(rows)), encoding="utf-8")
    return path


def safety_rows(rows: Sequence[dict]) -> dict[tuple[str, str, str], dict]:
    """The batch's safety distributions per (scenario, planner, controller), and per (planner,
    controller) over all scenarios (scenario ``"all"``) when there are several.

    Each value has ``runs``, ``errors``, ``collision_free`` (share of the completed runs),
    ``obstacle`` and ``agent`` (the minimum, 5th percentile and median over the runs of each
    run's minimum obstacle / agent clearance, m), and for ``cell_exits``, ``cell_overlaps`` and
    ``mpc_fallbacks`` a pair (runs with at least one, total); ``solves`` (MPC solves).
    """
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for row in rows:
        method = (str(row["planner"]), str(row["controller"]))
        groups[(str(row["scenario"]), *method)].append(row)
        groups[("all", *method)].append(row)
    scenarios = {key[0] for key in groups} - {"all"}
    return {
        key: _safety(group)
        for key, group in sorted(groups.items(), key=lambda item: (item[0][0] == "all", item[0]))
        if key[0] != "all" or len(scenarios) > 1
    }


def _safety(rows: list[dict]) -> dict:
    done = [r for r in rows if r["status"] != RunStatus.ERROR]

    def quantiles(key: str) -> tuple[float, float, float] | None:
        values = [float(r[key]) for r in done if r.get(key) is not None]
        if not values:
            return None
        return (min(values), float(np.percentile(values, 5)), float(np.median(values)))

    def counted(key: str) -> tuple[int, int]:
        values = [int(r.get(key) or 0) for r in done]
        return sum(v > 0 for v in values), sum(values)

    return {
        "runs": len(rows),
        "errors": len(rows) - len(done),
        "collision_free": sum(int(r["contacts"] or 0) == 0 for r in done) / len(done)
        if done
        else None,
        "obstacle": quantiles("min_obstacle_clearance"),
        "agent": quantiles("min_agent_clearance"),
        "cell_exits": counted("cell_exits"),
        "cell_overlaps": counted("cell_overlaps"),
        "mpc_fallbacks": counted("mpc_fallbacks"),
        "solves": sum(int(r.get("mpc_solves") or 0) for r in done),
    }


def min_clearance(record: dict) -> float | None:
    """Smaller of the run's obstacle and agent clearances, m (None if neither is known)."""
    values = [record.get("min_obstacle_clearance"), record.get("min_agent_clearance")]
    values = [float(v) for v in values if v is not None]
    return min(values) if values else None


def swept_keys(records: Sequence[dict]) -> list[str]:
    """The dotted keys swept with ``--set`` in any of the result lines, in first-seen order."""
    keys: dict[str, None] = {}
    for record in records:
        keys.update(dict.fromkeys(record.get("set") or {}))
    return list(keys)


def set_label(record: dict) -> str:
    """``"agents.count=5 communication.loss=0.2"`` of a line's ``set`` field; ``""`` if none."""
    return " ".join(f"{k}={_set_value(v)}" for k, v in (record.get("set") or {}).items())


def _set_value(value) -> str:
    return (
        json.dumps(value, separators=(",", ":")) if isinstance(value, list | dict) else str(value)
    )


def summary_row(record: dict) -> dict:
    """One flat ``summary.csv`` row (:data:`CSV_COLUMNS`, plus the swept keys) of a result line.

    Times per tick are in ms; ``set`` is the :func:`set_label` (used for grouping, not a column).
    """
    row = {key: record.get(key) for key in CSV_COLUMNS}
    for key, value in (record.get("set") or {}).items():
        row[key] = _set_value(value)
    row["set"] = set_label(record)
    row["min_clearance"] = min_clearance(record)
    for key, source in (
        ("plan_ms_per_tick", "plan_time_per_tick"),
        ("mpc_ms_per_tick", "mpc_time_per_tick"),
    ):
        value = record.get(source)
        row[key] = None if value is None else 1e3 * float(value)
    return row


def write_summary_csv(rows: Sequence[dict], path: str | Path, swept: Sequence[str] = ()) -> None:
    """Write rows (from :func:`summary_row`) as CSV, sorted; missing values are empty.

    ``swept`` keys (:func:`swept_keys`) become columns after ``seed``.
    """
    at = CSV_COLUMNS.index("seed") + 1
    columns = [*CSV_COLUMNS[:at], *swept, *CSV_COLUMNS[at:]]
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in sorted(rows, key=_order):
            writer.writerow({k: "" if v is None else v for k, v in row.items()})


def _order(row: dict) -> tuple:
    return (
        str(row["scenario"]),
        str(row["planner"]),
        str(row["controller"]),
        str(row.get("set") or ""),
        int(row["seed"] or 0),
    )


def group_rows(rows: Sequence[dict]) -> dict[str, dict[tuple[str, str, str], dict]]:
    """Statistics per scenario, then per (planner, controller, ``--set`` label).

    Returns
    -------
    dict
        ``{scenario: {(planner, controller, set label): stats}}`` (the label is ``""`` for
        runs without ``--set``) with stats keys ``runs``, ``errors``,
        ``collision_free`` (share of the completed runs without contact), ``contacts``,
        ``clearance_min``, ``clearance_median`` (m), ``cell_exits``, ``mpc_fallbacks``,
        ``tracking_error`` (mean, m), ``capture_time`` (median over captured runs, s),
        ``captured``, ``cell_area`` (mean, m^2), ``plan_ms``, ``mpc_ms`` (mean per tick).
    """
    buckets: dict[str, dict[tuple[str, str, str], list[dict]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for row in rows:
        key = (str(row["planner"]), str(row["controller"]), str(row.get("set") or ""))
        buckets[str(row["scenario"])][key].append(row)
    return {
        scenario: {key: _stats(group) for key, group in sorted(by_planner.items())}
        for scenario, by_planner in sorted(buckets.items())
    }


def _stats(rows: list[dict]) -> dict:
    done = [r for r in rows if r["status"] != RunStatus.ERROR]

    def values(key: str) -> list[float]:
        return [float(r[key]) for r in done if r.get(key) is not None]

    clearance = values("min_clearance")
    captures = values("time_to_capture")
    return {
        "runs": len(rows),
        "errors": len(rows) - len(done),
        "collision_free": (sum(int(r["contacts"] or 0) == 0 for r in done) / len(done))
        if done
        else None,
        "contacts": int(sum(values("contacts"))),
        "clearance_min": min(clearance) if clearance else None,
        "clearance_median": float(np.median(clearance)) if clearance else None,
        "cell_exits": int(sum(values("cell_exits"))),
        "mpc_fallbacks": int(sum(values("mpc_fallbacks"))),
        "tracking_error": _mean(values("mean_tracking_error")),
        "capture_time": float(np.median(captures)) if captures else None,
        "captured": len(captures),
        "cell_area": _mean(values("mean_cell_area")),
        "plan_ms": _mean(values("plan_ms_per_tick")),
        "mpc_ms": _mean(values("mpc_ms_per_tick")),
    }


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


_TABLE_HEADER = (
    "| planner | controller | runs | errors | collision-free | contacts | min clearance (m) "
    "| median min clearance (m) | cell exits | MPC fallbacks | mean tracking error (m) "
    "| time to capture (s) | mean cell area (m²) | planner ms/tick | MPC ms/tick |\n"
    "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
)
_SET_HEADER = _TABLE_HEADER.replace("| controller |", "| controller | set |", 1).replace(
    "|---|---|", "|---|---|---|", 1
)


def render_report(
    groups: dict[str, dict[tuple[str, str, str], dict]],
    plots: dict[str, dict[str, str]],
    safety: dict[tuple[str, str, str], dict] | None = None,
) -> str:
    """The Markdown of ``report.md`` from :func:`group_rows`, the plot paths per scenario and
    :func:`safety_rows`."""
    parts = [
        "# Batch report\n\n",
        "Generated from `results.jsonl` (one line per run). Clearances are surface distances "
        "(the smaller of the obstacle and agent clearance of a run); collision-free is the share "
        "of completed runs (errors excluded) without a MuJoCo contact; time to capture is the "
        "median over the runs that captured (first time a pursuer is within the capture radius "
        "of the target), with the count of those runs; mean cell area is over the non-empty "
        "cells of each run's four cell snapshots (start to end); times per tick are the planner "
        "and MPC stage times divided by duration x rate. Per-run values are in `summary.csv`.\n",
    ]
    if safety:
        parts.append(render_safety(safety))
    for scenario, by_planner in groups.items():
        swept = any(label for _, _, label in by_planner)
        parts.append(f"\n## {scenario}\n\n{_SET_HEADER if swept else _TABLE_HEADER}")
        for (planner, controller, label), s in by_planner.items():
            capture = "n/a" if s["capture_time"] is None else f"{s['capture_time']:.2f}"
            cells = [
                planner, controller, *([f"`{label}`" if label else ""] if swept else []),
                str(s["runs"]), str(s["errors"]),
                _percent(s["collision_free"]),
                str(s["contacts"]), _num(s["clearance_min"]), _num(s["clearance_median"]),
                str(s["cell_exits"]), str(s["mpc_fallbacks"]), _num(s["tracking_error"]),
                f"{capture} ({s['captured']}/{s['runs'] - s['errors']})", _num(s["cell_area"]),
                _num(s["plan_ms"], 2), _num(s["mpc_ms"], 2),
            ]  # fmt: skip
            parts.append("| " + " | ".join(cells) + " |\n")
        for title, link in plots.get(scenario, {}).items():
            parts.append(f"\n![{title}]({link})\n")
    return "".join(parts)


_SAFETY_HEADER = (
    "\n## Safety\n\nPer run: its minimum obstacle and agent clearance (m, surface distances) "
    "and its counts; the table gives the minimum, 5th percentile and median of the clearances "
    "over the completed runs, and for exits, overlaps and fallbacks the runs with any / the "
    "total.\n\n"
    "| scenario | planner | controller | runs | errors | collision-free "
    "| obstacle clearance min / p5 / median "
    "| agent clearance min / p5 / median | runs with cell exits / exits "
    "| runs with cell overlaps / overlaps | runs with fallbacks / fallbacks / solves |\n"
    "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
)


def render_safety(safety: dict[tuple[str, str, str], dict]) -> str:
    """The report's safety section from :func:`safety_rows`."""
    lines = [_SAFETY_HEADER]
    for (name, planner, controller), s in safety.items():
        cells = [
            f"**{name}**" if name == "all" else name,
            planner,
            controller,
            str(s["runs"]),
            str(s["errors"]),
            _percent(s["collision_free"]),
            *(_triple(s[key]) for key in ("obstacle", "agent")),
            *(f"{a} / {b}" for a, b in (s["cell_exits"], s["cell_overlaps"])),
            f"{s['mpc_fallbacks'][0]} / {s['mpc_fallbacks'][1]} / {s['solves']}",
        ]
        lines.append("| " + " | ".join(cells) + " |\n")
    return "".join(lines)


def _triple(values: tuple[float, float, float] | None) -> str:
    return "n/a" if values is None else " / ".join(_num(v) for v in values)


def _num(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}"


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.0f}%"


# ---------------------------------------------------------------------------- plots
def _write_plots(records: list[dict], rows: list[dict], folder: Path) -> dict[str, dict[str, str]]:
    """Box plots and H bands per scenario; returns ``{scenario: {title: relative path}}``."""
    by_scenario: dict[str, list[tuple[dict, dict]]] = defaultdict(list)
    for record, row in zip(records, rows, strict=True):
        if row["status"] != RunStatus.ERROR:
            by_scenario[str(row["scenario"])].append((record, row))
    links: dict[str, dict[str, str]] = {}
    for scenario, pairs in sorted(by_scenario.items()):
        folder.mkdir(parents=True, exist_ok=True)
        stem = _safe(scenario)
        links[scenario] = {}
        for key, label, suffix in (
            ("min_clearance", "minimum clearance per run (m)", "clearance"),
            ("mean_tracking_error", "mean tracking error per run (m)", "tracking"),
        ):
            path = folder / f"{stem}_{suffix}.png"
            if _box_plot([row for _, row in pairs], key, label, f"{scenario}: {label}", path):
                links[scenario][label] = f"plots/{path.name}"
        path = folder / f"{stem}_cost.png"
        if _cost_plot([record for record, _ in pairs], f"{scenario}: configuration cost H", path):
            links[scenario]["H over time (median, interquartile band)"] = f"plots/{path.name}"
    return links


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _label(row: dict) -> str:
    label = f"{row['planner']}\n{row['controller']}"
    return f"{label}\n{row['set']}" if row.get("set") else label


def _box_plot(rows: list[dict], key: str, ylabel: str, title: str, path: Path) -> bool:
    from matplotlib.figure import Figure

    data: dict[str, list[float]] = defaultdict(list)
    for row in sorted(rows, key=_order):
        if row.get(key) is not None:
            data[_label(row)].append(float(row[key]))
    if not data:
        return False
    fig = Figure(figsize=(max(5.5, 1.4 * len(data)), 3.6), layout="constrained")
    ax = fig.add_subplot()
    ax.boxplot(list(data.values()), tick_labels=list(data.keys()))
    if key == "min_clearance":
        ax.axhline(0.0, color="tab:red", linewidth=1.0, linestyle="--")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=110)
    return True


def _cost_plot(records: list[dict], title: str, path: Path) -> bool:
    from matplotlib.figure import Figure

    series: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for record in sorted(records, key=_order):
        cost = record.get("cost_series") or {}
        if cost.get("t"):
            t = np.asarray(cost["t"], dtype=float)
            h = np.asarray([np.nan if v is None else v for v in cost["H"]], dtype=float)
            label = f"{record['planner']} / {record['controller']}"
            variant = set_label(record)
            series[f"{label} {variant}" if variant else label].append((t, h))
    if not series:
        return False
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for label, runs in series.items():
        length = min(len(t) for t, _ in runs)
        t = runs[0][0][:length]
        stack = np.vstack([h[:length] for _, h in runs])
        low, median, high = np.nanpercentile(stack, [25, 50, 75], axis=0)
        (line,) = ax.plot(t, median, label=f"{label} (n={len(runs)})")
        ax.fill_between(t, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("H (m²)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return True
