"""Scale curve: n pursuers among m = 3n random pillars, set-up time and real-time factor.

The scenarios are paper_moving_target (realistic knowledge: Lighthouse estimate, radio link,
rotor drag; physics 500 Hz) grown at the paper's density, built with :func:`oavc.scenario.vary`:
a square arena of side ``sqrt(10 n)`` m (10 m at n = 10, 31.6 m at n = 100: 0.3 pillars per
square metre like the paper's 30 in 10 m x 10 m), the pursuers starting in its lower-left
quarter, the target at 85% of the diagonal, and local sensing (``sensing.range`` 4 m, as
``benchmarks/swarm100.toml``) so that every cell has a bounded number of neighbours.

Per n: the set-up time (``oavc.loop.prepare``: layout, MuJoCo world, controllers, start checks),
then one flight of ``--duration`` simulated seconds without recording: real-time factor (wall and
process time), contacts, and the share of loop time per stage.

Run: ``.venv/bin/python benchmarks/scale.py [--sizes 10 25 50 100 250] [--duration 5]``.
"""

from __future__ import annotations

import argparse
import math
import time

from oavc.loop import prepare
from oavc.paths import scenarios_dir
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario, vary

SIZES = (10, 25, 50, 100, 250)
SENSING_RANGE = 4.0  # m


def scale_scenario(n: int, duration: float):
    """paper_moving_target with n pursuers and 3 n pillars at the paper's density."""
    side = round(math.sqrt(10.0 * n), 1)
    base = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=duration)
    return vary(
        base,
        {
            "name": f"scale_n{n}",
            "arena.bounds": [0.0, 0.0, side, side],
            "obstacles": {"random": {"count": 3 * n, "radius": [0.3, 0.8]}},
            "agents.count": n,
            "agents.start_region": [0.0, 0.0, side / 2, side / 2],
            "target.position": [0.85 * side, 0.85 * side],
            "sensing.range": SENSING_RANGE,
        },
    )


def measure(n: int, duration: float) -> dict:
    """Set-up time, real-time factors, contacts and stage shares of one run at size n."""
    scenario = scale_scenario(n, duration)
    t0 = time.perf_counter()
    simulation = prepare(scenario)
    setup = time.perf_counter() - t0
    w, c = time.perf_counter(), time.process_time()
    summary = simulation.fly(NullRecorder()).summary
    w, c = time.perf_counter() - w, time.process_time() - c
    stages = summary.time_per_stage
    total = sum(stages.values()) or 1.0
    return {
        "n": n,
        "m": 3 * n,
        "setup": setup,
        "rtf": summary.duration / w,
        "rtf_cpu": summary.duration / c,
        "status": str(summary.status),
        "contacts": summary.contacts,
        "shares": {k: v / total for k, v in stages.items()},
    }


def print_table(rows: list[dict], duration: float) -> None:
    stages = list(rows[0]["shares"])
    print(f"scale curve, m = 3n pillars, {duration:g} s simulated each, no recording")
    head = " ".join(f"{k:>7s}" for k in stages)
    print(f"{'n':>5} {'m':>5} {'set-up s':>9} {'rtf':>7} {'rtf cpu':>8} {'contacts':>8}  {head}")
    for r in rows:
        shares = " ".join(f"{r['shares'][k]:7.1%}" for k in stages)
        print(
            f"{r['n']:>5} {r['m']:>5} {r['setup']:9.2f} {r['rtf']:6.2f}x {r['rtf_cpu']:7.2f}x "
            f"{r['contacts']:>8}  {shares}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds per size")
    args = parser.parse_args()
    measure(min(args.sizes), 0.2)  # warm-up: the compiled kernels load from their cache
    print_table([measure(n, args.duration) for n in args.sizes], args.duration)


if __name__ == "__main__":
    main()
