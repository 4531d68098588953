"""Whole-loop speed on paper_moving_target: loop vs physics alone, stage shares, recording cost.

Prints, measured in this one run (medians over repetitions):
- the real-time factor of the closed loop without recording,
- the real-time factor of physics alone on the same world, drones hovering, no controllers:
  bare MuJoCo ``mj_step`` (contact detection every step: the honest baseline any alternative
  would pay, and the one the "loop / physics" ratio is against), and the plant's ``Plant.step``
  + ``Plant.state`` (which skips contact detection on the steps that cannot touch,
  :mod:`oavc.contact_bound`),
- the share of loop time per stage (plan, MPC, flight control, physics, on-board estimate,
  metrics) and each stage's time per tick of its rate,
- the flight controller's and the on-board estimator's time per step against one physics step
  (the general path's calls, and the fast path's two kernels as the default loop calls them:
  inside its compiled run of quiet steps, and from Python on the steps handed back),
- the closed loop with the Rerun recording, and its overhead over the unrecorded run,
- the closed loop with the simulator's truth (``model = "perfect"`` / ``"ideal"``), for what the
  realistic defaults (on-board estimation, radio link) cost.

Usage: python benchmarks/run.py [--duration S] [--repeats K]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from oavc.fastpath import _PENDING, _fly, _own
from oavc.loop import prepare, run
from oavc.paths import scenarios_dir
from oavc.plant import Plant
from oavc.recording import NullRecorder
from oavc.rerun_recorder import RerunRecorder
from oavc.scenario import load_scenario, vary
from oavc.world import build_world


def scenario_world(scenario):
    """The scenario's MuJoCo world (layout, obstacles, drones at their starts)."""
    layout = scenario.layout()
    return build_world(
        scenario.arena.bounds, scenario.arena.altitude, layout.obstacles, layout.agents,
        layout.target,
    )  # fmt: skip


def bare_mujoco_alone(scenario, duration: float, clock=time.perf_counter) -> float:
    """Real-time factor of bare ``mujoco.mj_step`` on the scenario's world (the plant's
    actuator-free model), each drone held at hover by a constant upward force ``m g`` on its
    free joint, contact detection on every step (MuJoCo's defaults)."""
    world = scenario_world(scenario)
    model = world.model_xfrc
    data = mujoco.MjData(model)
    mass = model.body_subtreemass[world.drone_body_ids]
    data.qfrc_applied[world.drone_qvel_adr + 2] = mass * -model.opt.gravity[2]  # level: hover
    steps = int(round(duration / model.opt.timestep))
    mujoco.mj_forward(model, data)
    t0 = clock()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return duration / (clock() - t0)


def physics_alone(scenario, duration: float, clock=time.perf_counter) -> float:
    """Real-time factor of the plant stepping the scenario's world with hover thrust held
    (``clock``: wall time, or ``time.process_time`` for this process's CPU time)."""
    plant = Plant(scenario_world(scenario))
    thrust = np.full((plant.n_drones, 4), plant.params.hover_thrust)
    steps = int(round(duration / plant.timestep))
    t0 = clock()
    for _ in range(steps):
        plant.command(thrust)
        plant.step()
        plant.state()
    return duration / (clock() - t0)


def per_step_costs(scenario, steps: int = 2000) -> dict[str, float]:
    """Microseconds per physics step of the flight controller and of the on-board estimator, on
    a state of a short flight of ``scenario``, and of one physics step (hover, same world)."""
    simulation = prepare(scenario)
    simulation.fly(NullRecorder())
    flight, onboard, plant = simulation.flight, simulation.onboard, simulation.plant
    truth, state = simulation.truth, simulation.state
    p_ref, v_ref = state.position[:, :2].copy(), np.zeros((simulation.n, 2))
    a_ref = np.zeros_like(v_ref)
    gyro, accel = (a.copy() for a in plant.imu())

    def timed(call) -> float:  # CPU time of this process: robust on a shared machine
        call()
        t0 = time.process_time()
        for _ in range(steps):
            call()
        return (time.process_time() - t0) / steps * 1e6

    flight_us = timed(lambda: flight(state, p_ref, v_ref, a_ref))
    motor = flight.motor_thrust.copy()
    estimate_us = timed(lambda: onboard.step_imu(truth, gyro, accel))
    flight.motor_thrust[...] = motor
    physics_us = 1e6 * simulation.dt / bare_mujoco_alone(scenario, 4.0, time.process_time)
    plant_us = 1e6 * simulation.dt / physics_alone(scenario, 4.0, time.process_time)
    costs = {
        "flight": flight_us, "estimate": estimate_us, "physics_step": physics_us,
        "plant_step": plant_us,
    }  # fmt: skip
    fast = simulation._fast  # the loop's per-step fast path (oavc/fastpath.py), if it ran
    if fast is not None and fast.plan_pack is not None:
        t = simulation.now - simulation.dt  # the last step's time: the last plan's reference
        # its two kernels: reference + flight controller + command + rotor wrench; motor lag +
        # state read + on-board estimator + finite check. As the compiled run of quiet steps
        # calls them (most steps: no call overhead, the draws taken from Python once per fix
        # period), and as the steps handed back to Python call them
        fly_args = (
            t, fast.work, fast.ints, fast.plan_pack, plant._qvel_view, plant._xmat_view,
            plant._applied_view,
        )  # fmt: skip
        costs["fast_flight"] = timed_cpu(lambda: _repeat_fly(steps, *fly_args)) / steps
        costs["fast_estimate"] = timed_cpu(lambda: _own_periods(fast, steps)) / steps
        costs["python_flight"] = timed(lambda: fast.fly(t))
        costs["python_estimate"] = timed(fast.own)
    return costs


def timed_cpu(call) -> float:
    """CPU microseconds of one ``call()`` after a first one (compilation, caches)."""
    call()
    t0 = time.process_time()
    call()
    return (time.process_time() - t0) * 1e6


@njit
def _repeat_fly(count, t, work, ints, plan, qvel, rotations, applied):  # pragma: no cover
    for _ in range(count):
        _fly(t, work, ints, plan, qvel, rotations, applied)


@njit
def _repeat_own(count, work, ints, qpos, qvel, sensordata, bad, imu, fix):  # pragma: no cover
    for _ in range(count):
        _own(work, ints, qpos, qvel, sensordata, bad, imu, fix)


def _own_periods(fast, steps: int) -> None:
    """``steps`` estimator steps of the fast path as its compiled run makes them: per fix
    period the draws (Python, :meth:`FastPath._draw`), then the period's steps of ``_own``."""
    plant = fast.plant
    done = 0
    while done < steps:
        if fast.ints[_PENDING] == len(fast._imu_noise):
            fast._draw()
        count = min(steps - done, len(fast._imu_noise) - int(fast.ints[_PENDING]))
        _repeat_own(
            count, fast.work, fast.ints, plant._qpos_view, plant._qvel_view,
            plant.data.sensordata, plant._bad_state, fast._imu_noise, fast._fix_noise,
        )  # fmt: skip
        done += count


def measure(duration: float, repeats: int) -> dict:
    """Every figure of this script, medians over ``repeats``, all measured in this one run."""
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=duration)
    truth = vary(
        scenario, {"localization": {"model": "perfect"}, "communication": {"model": "ideal"}}
    )
    run(vary(scenario, {"duration": 0.2}))  # warm-up: the compiled kernels load from their cache
    figures: dict[str, list] = {
        key: []
        for key in (
            "loop",
            "loop_cpu",
            "recorded",
            "physics",
            "physics_cpu",
            "plant",
            "plant_cpu",
            "truth",
            "stages",
        )  # fmt: skip
    }
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        s = run(scenario).summary
        w, c = time.perf_counter() - w, time.process_time() - c
        figures["loop"].append(s.duration / w)
        figures["loop_cpu"].append(s.duration / c)
        figures["stages"].append(dict(s.time_per_stage))
        with tempfile.TemporaryDirectory() as tmp:
            rec = RerunRecorder(Path(tmp) / "recording.rrd")
            figures["recorded"].append(run(scenario, recorder=rec).summary.real_time_factor)
        figures["physics"].append(bare_mujoco_alone(scenario, duration))
        figures["physics_cpu"].append(bare_mujoco_alone(scenario, duration, time.process_time))
        figures["plant"].append(physics_alone(scenario, duration))
        figures["plant_cpu"].append(physics_alone(scenario, duration, time.process_time))
        figures["truth"].append(run(truth).summary.real_time_factor)
    result = {key: statistics.median(values) for key, values in figures.items() if key != "stages"}
    ticks = {
        "plan": duration * scenario.planner.rate,
        "mpc": duration * scenario.controller.rate,
    }
    steps = duration / scenario.physics.timestep
    stages = figures["stages"]
    result["shares"] = {
        key: statistics.median(s[key] / sum(s.values()) for s in stages) for key in stages[0]
    }
    result["per_tick_ms"] = {
        key: statistics.median(s[key] for s in stages) / ticks.get(key, steps) * 1e3
        for key in stages[0]
    }
    result["per_step_us"] = per_step_costs(vary(scenario, {"duration": 1.0}))
    result["duration"], result["repeats"] = duration, repeats
    result["agent_solves_per_tick"] = scenario.agents.count
    return result


def print_figures(f: dict) -> None:
    loop, physics, recorded = f["loop"], f["physics"], f["recorded"]
    print(
        f"paper_moving_target (realistic knowledge), {f['duration']:.0f} s simulated, "
        f"median of {f['repeats']}"
    )
    print(f"  closed loop, no recording   real-time factor {loop:7.1f}x (cpu {f['loop_cpu']:.1f}x)")
    print(f"  closed loop, recording      real-time factor {recorded:7.1f}x")
    print(f"  recording overhead          {loop / recorded - 1:7.1%} of the unrecorded wall time")
    print(
        f"  physics alone (hover), bare MuJoCo mj_step, contacts detected every step\n"
        f"                              real-time factor {physics:7.1f}x (cpu {f['physics_cpu']:.1f}x)"
    )
    print(
        f"  physics alone (hover), Plant.step + state, detection skipped where nothing can touch\n"
        f"                              real-time factor {f['plant']:7.1f}x (cpu {f['plant_cpu']:.1f}x)"
    )
    print(
        f"  loop cost / physics cost    {physics / loop:7.2f} (cpu "
        f"{f['physics_cpu'] / f['loop_cpu']:.2f}; against bare MuJoCo mj_step)"
    )
    print(f"  closed loop, truth          real-time factor {f['truth']:7.1f}x (perfect / ideal)")
    print("  share of loop time and time per tick of each stage (median):")
    units = {"plan": "planner tick (20 Hz)", "mpc": "MPC tick (20 Hz)"}
    for key, share in f["shares"].items():
        per = f["per_tick_ms"][key]
        where = units.get(key, "physics step (500 Hz)")
        value = f"{per:7.3f} ms" if key in units else f"{per * 1e3:7.1f} us"
        print(f"    {key:10s} {share:6.1%}  {value} per {where}")
    mpc_agent = f["per_tick_ms"]["mpc"] / f["agent_solves_per_tick"]
    print(f"    (MPC {mpc_agent:.3f} ms per agent-solve, whole tick / agents)")
    s = f["per_step_us"]
    both = s["flight"] + s["estimate"]
    print(
        f"  flight controller {s['flight']:.1f} us + on-board estimator {s['estimate']:.1f} us "
        f"per step = {both / s['physics_step']:.2f} x one physics step (bare mj_step "
        f"{s['physics_step']:.1f} us; Plant.step + state {s['plant_step']:.1f} us; CPU time; "
        "the calls of the general path)"
    )
    if "fast_flight" in s:
        both = s["fast_flight"] + s["fast_estimate"]
        print(
            f"  fast path: flight {s['fast_flight']:.1f} us (reference, controller, command, "
            f"rotor wrench) + estimate {s['fast_estimate']:.1f} us (motor lag, state, estimator, "
            f"the draws) = {both / s['physics_step']:.2f} x one physics step (its kernels as "
            "the compiled run of quiet steps calls them)"
        )
        both = s["python_flight"] + s["python_estimate"]
        print(
            f"    called from Python (the steps handed back): flight {s['python_flight']:.1f} us"
            f" + estimate {s['python_estimate']:.1f} us = {both / s['physics_step']:.2f} x"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print_figures(measure(args.duration, args.repeats))


if __name__ == "__main__":
    main()
