"""Every figure of BENCHMARKS.md, measured in this one run.

1. ``benchmarks/run.py``: paper_moving_target with realistic knowledge, unrecorded and recorded,
   physics alone on the same scene, the truth (perfect / ideal), stage shares and time per tick,
   flight controller and on-board estimator against one physics step;
2. ``benchmarks/scale.py``: n = 10, 25, 50, 100, 250 pursuers among m = 3n pillars, set-up time
   and real-time factor;
3. ``benchmarks/peer.py``: PyFlyt with 10 drones hovering (its own throw-away venv, created on
   first use; ``--no-peer`` skips it);
4. the first-call cost of the compiled kernels: a fresh process importing oavc and flying 0.1 s,
   with the kernels loaded from their on-disk cache, and (``--compile``) with an empty cache.

Run: ``.venv/bin/python benchmarks/report.py [--duration 20] [--repeats 3]``. Wall-clock figures
depend on the machine's load; each line also gives the process's CPU time where it matters.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import peer
import run
import scale

FIRST_FLIGHT = (
    "import time; t = time.perf_counter(); from oavc.loop import run; "
    "from oavc.paths import scenarios_dir; from oavc.scenario import load_scenario; "
    "run(load_scenario(scenarios_dir() / 'paper_moving_target.toml', duration=0.1)); "
    "print(time.perf_counter() - t)"
)


def first_flight_seconds(cache_dir: str | None = None) -> float:
    """Wall time of a fresh process that imports oavc and flies 0.1 s (kernels' first calls).

    With ``cache_dir``, numba's cache goes there (empty: every kernel is compiled).
    """
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run(
        [sys.executable, "-c", FIRST_FLIGHT], env=env, check=True, capture_output=True, text=True
    )
    return float(out.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="paper_moving_target runs, s")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scale-duration", type=float, default=5.0, help="scale runs, s")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(scale.SIZES))
    parser.add_argument("--no-peer", action="store_true", help="skip the PyFlyt peer")
    parser.add_argument("--compile", action="store_true", help="also time an empty kernel cache")
    args = parser.parse_args()
    started = time.perf_counter()
    run.print_figures(run.measure(args.duration, args.repeats))
    print()
    if not args.no_peer:
        wall, cpu, drift = peer.measure(args.duration, args.repeats, peer.default_venv())
        print(
            f"peer in the same run: PyFlyt, 10 drones hovering (240 Hz, PID), real-time factor "
            f"{wall:.1f}x (cpu {cpu:.1f}x), largest drift {drift * 100:.1f} cm"
        )
        print()
    scale.print_table(
        [scale.measure(n, args.scale_duration) for n in args.sizes], args.scale_duration
    )
    print()
    cached = first_flight_seconds()
    print(f"fresh process, import oavc + fly 0.1 s, kernels from the cache: {cached:.2f} s")
    if args.compile:
        with tempfile.TemporaryDirectory() as empty:
            compiled = first_flight_seconds(empty)
        print(f"the same with an empty numba cache (every kernel compiled): {compiled:.2f} s")
    print(f"(report took {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
