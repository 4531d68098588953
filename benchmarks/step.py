"""The loop's per-physics-step path: the fast path (oavc/fastpath.py) against the general one.

Measured in this one run, alternating, CPU time of this process (robust on a shared machine),
paper_moving_target (10 drones, realistic defaults: Lighthouse estimator, radio link, rotor drag):

- per physics step of the steps where no Python stage is due (no sensing, planner, controller,
  broadcast or frame), mid-flight: the whole step (MuJoCo included) on each path (the fast
  path's in its compiled run of steps, MuJoCo's C functions called directly, with contact
  detection skipped where nothing can touch), and bare ``mj_step1`` + ``mj_step2`` on the same
  data (detection every step);
- the closed loop of ``--duration`` simulated seconds on each path (the general path forced by
  the rotor drag behind a Python wrapper: the same forces, bit-identical trajectories).

Usage: python benchmarks/step.py [--duration S] [--repeats K]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from oavc.loop import prepare
from oavc.paths import scenarios_dir
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario

QUIET_STEPS = 400


def general(sim):
    """``sim`` with its rotor drag behind a Python wrapper: the general path."""
    drag = sim.plant._force_hook
    sim.plant.perturb(force=lambda t, p, v: drag(t, p, v))
    return sim


def quiet_step_us(scenario, fast: bool) -> tuple[float, float]:
    """CPU microseconds per quiet physics step mid-flight on one path, and of bare
    ``mj_step1`` + ``mj_step2`` on the same data afterwards."""
    sim = prepare(scenario)
    if not fast:
        general(sim)
    sim.start(NullRecorder())
    sim.step_ticks(1000)
    busy = sim._busy_steps() if sim._fast is None else sim._next_busy
    spent, steps = 0.0, 0
    step = sim.next_step
    while steps < QUIET_STEPS:
        end = int(busy[step])
        if end > step:  # the quiet run of steps [step, end)
            c = time.process_time()
            if fast:
                sim._fast_steps(step, end)
            else:
                for k in range(step, end):
                    sim._tick(k)
            spent += time.process_time() - c
            steps += end - step
        sim._sync()
        sim.next_step = end
        sim.step_ticks(1)  # the busy step, not timed
        step = sim.next_step
    model, data = sim.plant.model, sim.plant.data
    c = time.process_time()
    for _ in range(QUIET_STEPS):
        mujoco.mj_step1(model, data)
        mujoco.mj_step2(model, data)
    bare = (time.process_time() - c) / QUIET_STEPS
    return spent / steps * 1e6, bare * 1e6


def loop_cpu(scenario, fast: bool) -> tuple[float, dict]:
    """CPU seconds of one closed-loop run on one path, and its stage timers."""
    sim = prepare(scenario)
    if not fast:
        general(sim)
    c = time.process_time()
    result = sim.fly(NullRecorder())
    return time.process_time() - c, dict(result.summary.time_per_stage)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=args.duration)
    short = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=6.0)
    loop_cpu(load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=0.2), True)
    figures: dict[str, list] = {k: [] for k in ("fast", "general", "bare", "loop_f", "loop_g")}
    stages: dict[str, list] = {"fast": [], "general": []}
    for _ in range(args.repeats):
        for fast, key in ((True, "fast"), (False, "general")):
            us, bare = quiet_step_us(short, fast)
            figures[key].append(us)
            figures["bare"].append(bare)
        for fast, key in ((True, "loop_f"), (False, "loop_g")):
            cpu, timers = loop_cpu(scenario, fast)
            figures[key].append(cpu)
            stages["fast" if fast else "general"].append(timers)
    med = {k: statistics.median(v) for k, v in figures.items()}
    print(f"paper_moving_target, CPU time, median of {args.repeats} (alternating fast/general)")
    print(
        f"  quiet physics step, whole: fast {med['fast']:.1f} us, general {med['general']:.1f} us "
        f"({med['general'] / med['fast']:.2f}x); bare mj_step1 + mj_step2 {med['bare']:.1f} us"
    )
    print(
        f"  per-step overhead over bare MuJoCo: fast {med['fast'] - med['bare']:.1f} us, "
        f"general {med['general'] - med['bare']:.1f} us"
    )
    print(
        f"  closed loop {args.duration:.0f} s simulated: fast {med['loop_f']:.2f} s CPU "
        f"({args.duration / med['loop_f']:.1f}x real time), general {med['loop_g']:.2f} s CPU "
        f"({args.duration / med['loop_g']:.1f}x); saved {med['loop_g'] - med['loop_f']:.2f} s"
    )
    steps = args.duration / scenario.physics.timestep
    for key in ("flight", "physics", "estimate", "metrics"):
        f = statistics.median(s[key] for s in stages["fast"]) / steps * 1e6
        g = statistics.median(s[key] for s in stages["general"]) / steps * 1e6
        print(f"    {key:9s} fast {f:6.1f} us  general {g:6.1f} us per step (stage timer, wall)")


if __name__ == "__main__":
    main()
