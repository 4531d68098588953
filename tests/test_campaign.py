"""The safety campaign: its definition (``make campaign``) and the fixed CI subset of it.

``make campaign`` flies every file of ``scenarios/campaign/`` over many seeds (the coordinator
runs it); here a fixed subset of short runs of every file (4 seeds, 4 s each) must be free of
contacts and of overlapping cells, with the realistic knowledge the campaign states.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from oavc.batch import plan_batch, run_batch
from oavc.paths import scenarios_dir
from oavc.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = sorted((scenarios_dir() / "campaign").glob("*.toml"))
CI_SEEDS = 4
CI_DURATION = 4.0  # s


def _make_campaign() -> list[str]:
    """The arguments of the ``oavc batch`` command of the Makefile's ``campaign`` target."""
    text = (ROOT / "Makefile").read_text(encoding="utf-8").replace("\\\n", " ")
    recipe = re.search(r"^campaign:.*\n\t(.*)$", text, flags=re.MULTILINE)
    assert recipe, "the Makefile has no campaign target"
    words = shlex.split(recipe.group(1))
    assert words[0].endswith("oavc") and words[1] == "batch", words
    return words[2:]


def test_make_campaign_flies_1000_runs_of_oavc_and_mpc_over_every_family():
    args = _make_campaign()
    files = [word for word in args if word.endswith(".toml")]
    assert files == ["scenarios/campaign/*.toml"], files  # every family, whatever is added
    seeds = int(args[args.index("--seeds") + 1])
    assert len(CAMPAIGN) >= 7 and seeds * len(CAMPAIGN) >= 1000, (len(CAMPAIGN), seeds)
    assert args[args.index("--planners") + 1] == "oavc"
    assert args[args.index("--controllers") + 1] == "mpc"
    assert args[args.index("--workers") + 1] == "2"
    assert "--duration" not in args  # each file states its own (8-10 s)


def test_the_campaign_covers_the_families_the_issue_names():
    scenarios = {path.stem: load_scenario(path) for path in CAMPAIGN}
    for path, scenario in zip(CAMPAIGN, scenarios.values(), strict=True):
        assert path.read_text().startswith("#:schema ../scenario.schema.json\n")
        assert scenario.planner.name == "oavc" and scenario.controller.name == "mpc"
        # realistic knowledge: an on-board estimate, the radio, the derived margin, rotor drag
        assert scenario.localization.model in ("lighthouse", "uwb")
        assert scenario.communication.model == "radio"
        assert scenario.safety.margin == "derived"
        assert scenario.disturbances.rotor_drag is not None
        assert 8.0 <= scenario.duration <= 15.0
    forests = [
        f.coverage for s in scenarios.values() for f in s.obstacles.forests if f.region is None
    ]
    assert any(0.3 <= c < 0.35 for c in forests) and any(0.35 <= c <= 0.4 for c in forests)
    assert any(w.gaps for s in scenarios.values() for w in s.obstacles.walls)
    assert min(c.width for s in scenarios.values() for c in s.obstacles.corridors) <= 0.6
    assert max(s.n_agents for s in scenarios.values()) >= 25
    assert any(s.target.speed > s.agents.max_speed for s in scenarios.values())
    windy = [s for s in scenarios.values() if s.disturbances.wind is not None]
    assert any(s.sensing.noise_std > 0.1 for s in windy)
    faults = {
        name
        for s in scenarios.values()
        for name, table in s.faults.model_dump().items()
        if table is not None
    }
    assert {"solver_failure", "measurement_dropout", "target_dropout"} <= faults, faults
    assert {"measurement_outliers", "rotor_loss", "loss_burst"} <= faults, faults
    assert scenarios["paper"].obstacles.random.count == 30  # the paper's Sec. IV-A world


@pytest.fixture(scope="module")
def ci_subset(tmp_path_factory):
    """The fixed CI subset: every campaign file, seeds 0-3, 4 s each, in one batch."""
    specs = plan_batch(CAMPAIGN, seeds=CI_SEEDS, duration=CI_DURATION)
    outcome = run_batch(specs, tmp_path_factory.mktemp("campaign"), workers=2, progress=False)
    return specs, list(outcome.records.values())


def _report(records: list[dict]) -> str:
    """Per scenario: runs, contacts, overlaps, cell exits, fallbacks, least clearances."""
    lines = ["scenario runs contacts overlaps exits fallbacks min_obstacle min_agent"]
    for name in sorted({r["scenario"] for r in records}):
        rows = [r for r in records if r["scenario"] == name]
        lines.append(
            f"{name} {len(rows)} {sum(r['contacts'] for r in rows)} "
            f"{sum(r['cell_overlaps'] for r in rows)} {sum(r['cell_exits'] for r in rows)} "
            f"{sum(r['mpc_fallbacks'] for r in rows)} "
            f"{min(r['min_obstacle_clearance'] for r in rows):.3f} "
            f"{min(r['min_agent_clearance'] for r in rows):.3f}"
        )
    return "\n".join(lines)


def test_the_ci_subset_of_the_campaign_has_no_contact_and_no_overlap(ci_subset):
    specs, records = ci_subset
    report = _report(records)
    print("\n" + report)  # exits and fallbacks are reported, not bounded (pytest -s shows them)
    assert len(records) == len(specs) == CI_SEEDS * len(CAMPAIGN)
    errors = [(r["run_id"], r.get("error")) for r in records if r["status"] == "error"]
    assert not errors, errors
    assert all(r["duration"] == pytest.approx(CI_DURATION) for r in records)
    assert sum(r["contacts"] for r in records) == 0, report
    assert sum(r["cell_overlaps"] for r in records) == 0, report
    assert all(r["status"] == "ok" for r in records), report
    assert min(r["min_obstacle_clearance"] for r in records) > 0.0, report
    assert min(r["min_agent_clearance"] for r in records) > 0.0, report
