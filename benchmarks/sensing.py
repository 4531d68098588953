"""Line-of-sight sensing and fused estimates (issue 14): the table of a sensing batch.

Reads the ``results.jsonl`` of an ``oavc batch`` run with ``--set sensing.mode=...`` and
``--set sensing.line_of_sight=...`` and prints one Markdown row per variant: runs, contacts,
cell exits, mean tracking error (nearest pursuer to the target, per run, then the mean over
runs), mean estimate error (each agent's own estimate against the true target, over agents and
sensing ticks; ``summary.json`` ``mean_estimate_error``), the share of agent-ticks that could
measure the target, how many runs captured it and the median time to capture of those.

Run (the README's table)::

    .venv/bin/oavc batch scenarios/occluded_forest.toml --seeds 20 --workers 1 --quiet \\
        --set sensing.mode=shared,per-agent,fused --set sensing.line_of_sight=false,true \\
        --out out/sensing
    .venv/bin/python benchmarks/sensing.py out/sensing/results.jsonl
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np

MODES = ("shared", "per-agent", "fused")


def _key(row: dict) -> tuple:
    chosen = row.get("set") or {}
    mode = chosen.get("sensing.mode", "?")
    return (
        str(chosen.get("sensing.line_of_sight", "?")).lower(),
        MODES.index(mode) if mode in MODES else len(MODES),
        mode,
    )


def _fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table(rows: list[dict]) -> str:
    """The Markdown table of the result lines ``rows`` (the last line of a run id wins)."""
    latest = {row["run_id"]: row for row in rows}
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in latest.values():
        groups[_key(row)].append(row)
    lines = [
        "| line of sight | mode | runs | errors | contacts | cell exits | tracking error (m) "
        "| estimate error (m) | target measurable | captured | time to capture (s, median) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (sight, _, mode), group in sorted(groups.items()):
        done = [r for r in group if r.get("status") != "error"]

        def values(key: str, runs: list[dict] = done) -> list[float]:
            return [float(r[key]) for r in runs if r.get(key) is not None]

        captures = values("time_to_capture")
        visible = values("target_visible_fraction")
        lines.append(
            f"| {sight} | {mode} | {len(group)} | {len(group) - len(done)} "
            f"| {int(sum(values('contacts')))} | {int(sum(values('cell_exits')))} "
            f"| {_fmt(np.mean(values('mean_tracking_error')) if done else None)} "
            f"| {_fmt(np.mean(values('mean_estimate_error')) if done else None)} "
            f"| {_fmt(100 * np.mean(visible) if visible else None, 0)}{'%' if visible else ''} "
            f"| {len(captures)}/{len(done)} "
            f"| {_fmt(float(np.median(captures)) if captures else None, 1)} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", help="results.jsonl of the batch")
    args = parser.parse_args()
    with open(args.results, encoding="utf-8") as handle:
        rows = [json.loads(line) for line in handle if line.strip()]
    print(table(rows))


if __name__ == "__main__":
    main()
