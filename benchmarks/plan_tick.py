"""CPU time per call of the planner's ``plan`` on the inputs of real runs, and their outputs.

``--record FILE`` flies paper_moving_target 20 s (10 agents, radio link) and the n = 100 scale
scene 3 s (``scale.py``) and pickles every :class:`oavc.planners.base.PlannerInput` handed to
the planner, in order. ``--replay FILE`` feeds those inputs to a fresh planner of the same kind
(its caches kept across the calls, as in a run), ``--repeats`` times, and prints the median CPU
time (``time.process_time``) per call for each run; ``--digest`` also prints a SHA-256 of every
output array (cells, half-planes, sources, empty flags, masses, centroids, waypoints), to check
that two versions of the code plan the same bits. Run the replay with another checkout's Python
(``cd OTHER && .venv/bin/python PATH/TO/plan_tick.py --replay FILE``) alternating with this one
to compare the two in one shell; asserts nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import statistics
import time

import numpy as np
from scale import scale_scenario  # benchmarks/scale.py (benchmarks/ is on sys.path)

from oavc.loop import prepare
from oavc.paths import scenarios_dir
from oavc.planners import registry
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario


class _Recording:
    """A planner that hands every input to ``planner`` and keeps a copy of it."""

    def __init__(self, planner, inputs: list):
        self._planner, self._inputs = planner, inputs
        self.name, self.obstacle_safe = planner.name, planner.obstacle_safe

    def plan(self, snapshot):
        self._inputs.append(pickle.loads(pickle.dumps(snapshot)))
        return self._planner.plan(snapshot)


def record(path: str) -> None:
    """Fly both runs and pickle {run name: (planner name, [PlannerInput, ...])} to ``path``."""
    here = scenarios_dir()
    runs = {
        "paper_moving_target_20s": load_scenario(here / "paper_moving_target.toml", duration=20.0),
        "scale_n100_3s": scale_scenario(100, 3.0),
    }
    captured = {}
    for name, scenario in runs.items():
        simulation = prepare(scenario)
        inputs: list = []
        simulation.planner = _Recording(simulation.planner, inputs)
        simulation.fly(NullRecorder())
        captured[name] = (scenario.planner.name, inputs)
        print(f"{name}: {len(inputs)} planner calls")
    with open(path, "wb") as file:
        pickle.dump(captured, file)


def _digest(outputs) -> str:
    """SHA-256 of every array of the planner outputs, in order (values, dtypes and shapes)."""
    sha = hashlib.sha256()

    def add(array):
        array = np.ascontiguousarray(array)
        sha.update(f"{array.dtype}{array.shape}".encode())
        sha.update(array.tobytes())

    for out in outputs:
        cells = out.cells
        for vertices, (a, b), sources in zip(
            cells.vertices, cells.halfplanes, cells.sources, strict=True
        ):
            for array in (vertices, a, b, sources):
                add(array)
        for array in (cells.empty, out.masses, out.centroids, out.waypoints):
            add(array)
    return sha.hexdigest()[:16]


def replay(path: str, repeats: int, digest: bool) -> None:
    """Time a fresh planner on each recorded run's inputs; print medians (and digests)."""
    with open(path, "rb") as file:
        captured = pickle.load(file)
    for name, (planner_name, inputs) in captured.items():
        times, outputs = [], []
        for repeat in range(repeats + 1):  # the first pass warms the caches and kernels
            planner = registry.make(planner_name)
            for snapshot in inputs:
                start = time.process_time()
                out = planner.plan(snapshot)
                elapsed = time.process_time() - start
                if repeat:
                    times.append(elapsed)
                elif digest:
                    outputs.append(out)
        line = f"{name}: {len(inputs)} calls, median {1e6 * statistics.median(times):.0f} us CPU"
        line += f", mean {1e6 * statistics.fmean(times):.0f} us"
        if digest:
            line += f", outputs {_digest(outputs)}"
        print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--record", metavar="FILE", help="fly the runs and save the inputs")
    action.add_argument("--replay", metavar="FILE", help="time the planner on saved inputs")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--digest", action="store_true", help="also print the outputs' digest")
    args = parser.parse_args()
    if args.record:
        record(args.record)
    else:
        replay(args.replay, args.repeats, args.digest)


if __name__ == "__main__":
    main()
