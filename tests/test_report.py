"""The batch report's safety distributions (oavc.report.safety_rows) on hand-made result lines."""

from __future__ import annotations

import pytest

from oavc.report import render_safety, safety_rows, summary_row


def line(scenario, seed, planner="oavc", **values):
    base = {
        "run_id": f"{scenario}/{planner}/mpc/{seed}",
        "scenario": scenario,
        "planner": planner,
        "controller": "mpc",
        "seed": seed,
        "status": "ok",
        "contacts": 0,
        "min_obstacle_clearance": 0.05,
        "min_agent_clearance": 0.2,
        "cell_exits": 0,
        "cell_overlaps": 0,
        "mpc_fallbacks": 0,
        "mpc_solves": 100,
    }
    return summary_row(base | values)


def test_safety_rows_give_shares_quantiles_and_counts_per_scenario_and_method_and_overall():
    rows = [
        line("walls", s, min_obstacle_clearance=0.01 * (s + 1), cell_exits=s % 2) for s in range(20)
    ]
    rows += [line("walls", 0, planner="voronoi", contacts=3, status="collision")]
    rows += [line("forest", 0, cell_overlaps=4, mpc_fallbacks=7)]
    rows += [line("forest", 1, status="error", min_obstacle_clearance=None)]
    safety = safety_rows(rows)
    assert list(safety) == [
        ("forest", "oavc", "mpc"),
        ("walls", "oavc", "mpc"),
        ("walls", "voronoi", "mpc"),
        ("all", "oavc", "mpc"),
        ("all", "voronoi", "mpc"),
    ]
    walls = safety[("walls", "oavc", "mpc")]
    assert walls["runs"] == 20 and walls["errors"] == 0 and walls["collision_free"] == 1.0
    low, p5, median = walls["obstacle"]
    assert low == pytest.approx(0.01) and p5 == pytest.approx(0.0195) and median == pytest.approx(0.105)
    assert walls["cell_exits"] == (10, 10) and walls["solves"] == 2000
    assert safety[("walls", "voronoi", "mpc")]["collision_free"] == 0.0  # never pooled with oavc
    forest = safety[("forest", "oavc", "mpc")]
    assert forest["errors"] == 1 and forest["cell_overlaps"] == (1, 4)
    assert forest["mpc_fallbacks"] == (1, 7) and forest["solves"] == 100  # errors excluded
    everything = safety[("all", "oavc", "mpc")]
    assert everything["runs"] == 22 and everything["obstacle"][0] == pytest.approx(0.01)
    table = render_safety(safety)
    assert "| **all** | oavc | mpc | 22 | 1 | 100% |" in table
    assert "| walls | voronoi | mpc | 1 | 0 | 0% |" in table


def test_one_scenario_has_no_overall_row():
    assert list(safety_rows([line("walls", 0), line("walls", 1)])) == [("walls", "oavc", "mpc")]
