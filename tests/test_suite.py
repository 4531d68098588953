"""The standard suite: its definition pinned to its version, a tiny end-to-end call, bad input."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import run_oavc as oavc

from oavc.controllers import registry as controller_registry
from oavc.planners import registry as planner_registry
from oavc.scenario import load_scenario
from oavc.suite import (
    DEFAULT_SEEDS,
    FAMILIES,
    PAIRS,
    SUITE_VERSION,
    family_path,
    fingerprint,
    plan_suite,
    suite_options,
)

#: The definition of suite "standard-1". Changing a family file, the families, the seeds or the
#: pairs changes the fingerprint: bump SUITE_VERSION (and pin the new fingerprint here), so
#: that tables of different definitions never carry the same version.
PINNED = {
    "standard-1": "19dccf193d29bcdf684dd0c28c01522d4d925618985ea2d2b52ee6d5db9a37a5",
}


def test_the_suite_definition_is_pinned_to_its_version():
    assert SUITE_VERSION in PINNED, "a new suite version: pin its fingerprint here"
    assert fingerprint() == PINNED[SUITE_VERSION], (
        "the suite changed (a family file, the families, seeds or pairs): bump SUITE_VERSION"
    )
    assert DEFAULT_SEEDS >= 20
    assert FAMILIES == (
        "paper_moving_target", "paper_barricade", "forest", "wall_with_gap", "corridor",
        "crowd", "wind_noisy",
    )  # fmt: skip


def test_every_family_loads_and_every_pair_is_registered():
    for family in FAMILIES:
        scenario = load_scenario(family_path(family))
        assert scenario.name == family and scenario.duration == 15.0
    for planner, controller in PAIRS:
        assert planner in planner_registry.names() and controller in controller_registry.names()
    assert {c for _, c in PAIRS} == {"mpc", "direct", "cbf"}
    crowd = load_scenario(family_path("crowd"))
    assert crowd.agents.count >= 20
    wind = load_scenario(family_path("wind_noisy"))
    assert wind.disturbances.wind is not None and wind.sensing.noise_std > 0.1
    specs = plan_suite(suite_options("standard"))
    assert len(specs) == len(FAMILIES) * len(PAIRS) * DEFAULT_SEEDS
    assert len({s.run_id for s in specs}) == len(specs)


def test_a_tiny_suite_writes_the_leaderboard_with_the_version_in_every_row(tmp_path):
    out = tmp_path / "suite"
    args = (
        "compare", "--suite", "standard", "--seeds", "1", "--families", "paper_moving_target",
        "--controllers", "cbf,direct", "--duration", "1", "--out", str(out), "--quiet",
    )  # fmt: skip
    proc = oavc(*args)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "leaderboard.csv").open()))
    pairs = [(p, c) for p, c in PAIRS if c in ("cbf", "direct")]
    assert len(rows) == 2 * len(pairs)  # "all" and the one family
    assert all(row["suite"] == SUITE_VERSION for row in rows)
    assert [(r["planner"], r["controller"]) for r in rows[: len(pairs)]] == pairs
    for row in rows:
        assert row["runs"] == "1" and row["errors"] == "0"
        assert float(row["compute_ms_per_tick"]) > 0 and float(row["mean_cost_integral"]) > 0
        assert (row["cell_overlaps_per_run"] == "") == (row["controller"] == "cbf")  # n/a
    text = (out / "leaderboard.md").read_text()
    table = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line]
    body = [line for line in table if not line.startswith("| suite")]
    assert len(body) == len(rows) and all(line.startswith(f"| {SUITE_VERSION} |") for line in body)
    assert "PARTIAL" in text
    for name in ("leaderboard_scatter.png", "collision_free_by_family.png"):
        assert (out / "plots" / name).stat().st_size > 10_000
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert {r["controller"] for r in records} == {"cbf", "direct"}
    assert all(r["cost_integral"] > 0 for r in records)
    # the same command resumes: nothing is flown again
    again = oavc(*args)
    assert again.returncode == 0 and f"{SUITE_VERSION}: 0 run now, {len(pairs)} already done" in (
        again.stdout
    )
    # a folder of another suite version is refused, before any run
    meta = json.loads((out / "suite.json").read_text())
    (out / "suite.json").write_text(json.dumps(meta | {"version": "standard-0"}))
    refused = oavc(*args)
    assert refused.returncode == 2 and "standard-0" in refused.stderr
    assert "Traceback" not in refused.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--suite", "huge"], "--suite: suite: unknown suite 'huge'"),
        (["--suite", "standard", "--families", "moon"], "--families: families: unknown family"),
        (["--suite", "standard", "--controllers", "pid"], "--controllers"),
        (["--suite", "standard", "--seeds", "0"], "--seeds"),
        (["--suite", "standard", "--set", "agents.count=3"], "--set"),
        (["paper_moving_target", "--suite", "standard"], "not both"),
        (["--suite", "standard", "--workers", "0"], "--workers"),  # no suite.json left behind
        (["--suite", "standard", "--record"], "--record"),
        ([], "--suite standard"),
    ],
)
def test_bad_suite_options_get_one_line_exit_2(tmp_path, args, needle):
    proc = oavc("compare", *args, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert needle in proc.stderr
    assert not (tmp_path / "o").exists()
