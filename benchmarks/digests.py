"""Trajectory digests of a fixed set of scenarios: the check that a speed change flies the same.

Every performance change of issue 12 is meant to keep trajectories bit for bit. This script flies
ten short runs that between them take every path of the loop (the realistic defaults, a static
target, drones of different sizes, line-of-sight sensing with fused estimates, flight and sensing
faults, wind with noisy sensing, ``[safety] stale = "grow"``, the ``cbf`` controller, the
``voronoi`` planner with its contacts, the n = 100 scale scene) and prints one line per run: its
name, the first 16 hex digits of ``trajectory_sha256`` and the summary's contacts, clearances,
cell exits, MPC fallbacks and final H. Run it on the old and the new code and compare:

    .venv/bin/python benchmarks/digests.py > new.txt      # about 30 s
    diff old.txt new.txt                                   # no output: the same flights

``--only NAME ...`` flies a subset.
"""

from __future__ import annotations

import argparse

from scale import scale_scenario

from oavc.loop import prepare
from oavc.outputs import trajectory_digest
from oavc.paths import scenarios_dir
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario, vary

FIGURES = (
    "status",
    "contacts",
    "min_obstacle_clearance",
    "min_agent_clearance",
    "cell_exits",
    "mpc_fallbacks",
    "final_cost",
)


def cases():
    """(name, scenario) of every run, in order."""
    here = scenarios_dir()
    base = load_scenario(here / "paper_moving_target.toml", duration=10.0)
    yield "paper_moving_target_20s", load_scenario(here / "paper_moving_target.toml", duration=20.0)
    yield "static_target_10s", load_scenario(here / "static_target.toml", duration=10.0)
    yield "mixed_sizes_10s", load_scenario(here / "mixed_sizes.toml", duration=10.0)
    yield "occluded_forest_10s", load_scenario(here / "occluded_forest.toml", duration=10.0)
    campaign = here / "campaign"
    yield "faults_flight_10s", load_scenario(campaign / "faults_flight.toml", duration=10.0)
    yield "wind_noisy_10s", load_scenario(campaign / "wind_noisy.toml", duration=10.0)
    yield "grow_stale_10s", vary(base, {"safety.stale": "grow"})
    yield "cbf_10s", vary(base, {"controller.name": "cbf", "controller.options": {}})
    yield "voronoi_contacts_10s", vary(base, {"planner.name": "voronoi"})
    yield "scale_n100_3s", scale_scenario(100, 3.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="fly only these runs")
    args = parser.parse_args()
    for name, scenario in cases():
        if args.only and name not in args.only:
            continue
        result = prepare(scenario).fly(NullRecorder())
        figures = result.summary.to_json()
        line = " ".join(f"{key}={figures.get(key)}" for key in FIGURES)
        print(name, trajectory_digest(result.trajectory)[:16], line, flush=True)


if __name__ == "__main__":
    main()
