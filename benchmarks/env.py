"""Learning-environment speed (issue 16): steps per second at the planner rate, with and without
the MPC.

For each controller ("mpc", the default, and "direct", the paper's law without the MPC), flies
``--repeats`` episodes of ``--duration`` simulated seconds of paper_moving_target (10 pursuers,
30 pillars, realistic knowledge; one environment step = one planner period, 50 ms) through
``oavc.env.parallel_env`` with seeded uniform random actions, and prints the medians of:

- environment steps per second (wall and process CPU time), i.e. agent-decisions / 10 per second,
- the real-time factor of those episodes,
- the real-time factor of ``oavc run`` on the same scenario, seed and controller (the loop alone,
  oavc planner), for what the environment adds (observations, projection, reward shares),
- the time of a reset (building the world, the plant and the controller for a new seed).

Usage: python benchmarks/env.py [--duration S] [--repeats K]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from oavc.env import parallel_env
from oavc.loop import prepare
from oavc.recording import NullRecorder


def episode(env, seed: int) -> dict[str, float]:
    """One episode with seeded random actions: steps, wall and CPU time of the steps, reset time."""
    rng = np.random.default_rng(seed)
    r0 = time.perf_counter()
    env.reset(seed=seed)
    reset = time.perf_counter() - r0
    steps = 0
    w0, c0 = time.perf_counter(), time.process_time()
    while env.agents:
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        steps += 1
    return {
        "steps": steps,
        "wall": time.perf_counter() - w0,
        "cpu": time.process_time() - c0,
        "reset": reset,
    }


def loop_alone(scenario, seed: int) -> tuple[float, float]:
    """Real-time factor (wall, CPU) of the plain loop (oavc planner) on the environment's
    scenario."""
    from oavc.scenario import vary

    simulation = prepare(vary(scenario, {"seed": seed}))
    w0, c0 = time.perf_counter(), time.process_time()
    simulation.fly(NullRecorder())
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return scenario.duration / wall, scenario.duration / cpu


def measure(controller: str, duration: float, repeats: int) -> dict[str, float]:
    env = parallel_env("paper_moving_target", duration=duration, controller=controller)
    warm = parallel_env("paper_moving_target", duration=0.2, controller=controller)
    episode(warm, 0)  # kernels loaded, solvers built once in this process
    runs = [episode(env, seed) for seed in range(1, repeats + 1)]
    loops = [loop_alone(env.scenario, seed) for seed in range(1, repeats + 1)]
    steps = runs[0]["steps"]
    return {
        "steps": steps,
        "steps_per_s": statistics.median(r["steps"] / r["wall"] for r in runs),
        "steps_per_cpu_s": statistics.median(r["steps"] / r["cpu"] for r in runs),
        "rtf": statistics.median(duration / r["wall"] for r in runs),
        "cpu_rtf": statistics.median(duration / r["cpu"] for r in runs),
        "loop_rtf": statistics.median(w for w, _ in loops),
        "loop_cpu_rtf": statistics.median(c for _, c in loops),
        "reset": statistics.median(r["reset"] for r in runs),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per episode")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(
        f"paper_moving_target, 10 agents, {args.duration:g} s episodes, one step per planner "
        f"period (20 Hz), medians of {args.repeats} episodes (seeds 1..{args.repeats})"
    )
    for controller in ("mpc", "direct"):
        f = measure(controller, args.duration, args.repeats)
        print(
            f"  {controller:6s}  {f['steps_per_s']:6.1f} env steps/s (cpu {f['steps_per_cpu_s']:.1f})"
            f" = {10 * f['steps_per_s']:5.0f} agent decisions/s; real-time factor {f['rtf']:.2f}x "
            f"(cpu {f['cpu_rtf']:.2f}x), oavc run alone {f['loop_rtf']:.2f}x "
            f"(cpu {f['loop_cpu_rtf']:.2f}x); reset {1000 * f['reset']:.0f} ms"
        )


if __name__ == "__main__":
    main()
