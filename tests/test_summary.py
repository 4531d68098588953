"""The run summary's JSON form: summary.json keys, in order, and the values of its parts."""

from __future__ import annotations

import json

import pytest

from oavc.outputs import write_json
from oavc.summary import ContactEvent, Margins, RunStatus, RunSummary

#: The keys of summary.json, in the file's order (DESIGN "Public contracts"; tools read them).
SUMMARY_KEYS = [
    "scenario", "seed", "planner", "controller", "duration", "wall_time", "real_time_factor",
    "status", "contacts", "contacts_by_kind", "contact_events", "min_obstacle_clearance",
    "min_agent_clearance", "cell_exits", "max_cell_excursion", "mpc_fallbacks", "mpc_solves",
    "halfplane_overflows", "mean_tracking_error", "final_cost", "agent_radius", "safety_margin",
    "n_agents", "n_obstacles", "time_per_stage", "cell_overlaps", "stale_holds", "stale_plans",
    "view_conflicts", "capture_radius", "time_to_capture", "mean_estimate_error",
    "estimate_error_by_agent", "target_visible_fraction", "cost_integral",
]  # fmt: skip

EVENT = ContactEvent(
    time=0.866,
    kind="drone-obstacle",
    geom1="uav6/collision_prop4",
    geom2="obstacle3",
    drones=(6,),
    obstacle=3,
    position=(1.5, 3.4, 1.0),
    penetration=7.7e-4,
)


def summary(**changes) -> RunSummary:
    fields = dict(
        scenario="s", seed=3, planner="oavc", controller="mpc", duration=2.0, wall_time=0.5,
        real_time_factor=4.0, status=RunStatus.COLLISION, contacts=1,
        contacts_by_kind={"drone-obstacle": 1}, contact_events=(EVENT,),
        min_obstacle_clearance=-0.01, min_agent_clearance=float("inf"), cell_exits=0,
        max_cell_excursion=0.0, mpc_fallbacks=0, mpc_solves=200, halfplane_overflows=0,
        mean_tracking_error=1.25, final_cost=None, agent_radius=0.07,
        safety_margin=Margins(radius=0.07, tracking=0.04, discretisation=0.0025), n_agents=2,
        n_obstacles=1, time_per_stage={"plan": 0.1},
    )  # fmt: skip
    return RunSummary(**(fields | changes))


def test_the_json_has_the_summary_keys_in_order_and_error_only_when_set():
    assert list(summary().to_json()) == SUMMARY_KEYS
    failed = summary(status=RunStatus.ERROR, error="RuntimeError: boom").to_json()
    assert list(failed) == [*SUMMARY_KEYS, "error"] and failed["error"] == "RuntimeError: boom"


def test_the_parts_serialize_as_plain_json(tmp_path):
    data = summary().to_json()
    assert data["status"] == "collision" and type(data["status"]) is str
    assert data["contact_events"] == [
        {
            "time": 0.866,
            "kind": "drone-obstacle",
            "geom1": "uav6/collision_prop4",
            "geom2": "obstacle3",
            "drones": [6],
            "obstacle": 3,
            "position": [1.5, 3.4, 1.0],
            "penetration": 7.7e-4,
        }
    ]
    margin = data["safety_margin"]
    assert list(margin) == [
        "total", "radius", "tracking", "discretisation", "localization", "communication",
        "wind", "obstacle_total",
    ]  # fmt: skip
    assert margin["localization"] == margin["communication"] == margin["wind"] == 0.0
    assert margin["obstacle_total"] == margin["total"]
    assert margin["total"] == pytest.approx(0.1125)
    write_json(tmp_path / "summary.json", data)
    read = json.loads((tmp_path / "summary.json").read_text())
    assert read["min_agent_clearance"] is None and read["final_cost"] is None  # strict JSON
    assert read == {**data, "min_agent_clearance": None}


def test_the_json_is_a_copy_not_a_view_of_the_summary():
    run = summary()
    data = run.to_json()
    data["contacts_by_kind"]["drone-drone"] = 5
    data["time_per_stage"]["mpc"] = 1.0
    assert run.contacts_by_kind == {"drone-obstacle": 1} and run.time_per_stage == {"plan": 0.1}


def test_the_run_status_is_one_enum_of_the_four_strings():
    assert [s.value for s in RunStatus] == ["ok", "collision", "error", "interrupted"]
    assert RunStatus("ok") is RunStatus.OK and RunStatus.ERROR == "error"
