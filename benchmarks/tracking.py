"""Measure the flight controller: its tracking error at the MPC's limits, and its cost per call.

The worst horizontal tracking error |p - p_ref| across the published motor range with the
Lighthouse estimate, rounded up to the centimetre, is ``controllers.flight.TRACKING_MARGIN``
(part of the cell margin r_s; the sweep also prints worst x 1.5, the former rule). References:
random double-integrator trajectories (|v| <= 1 m/s, |a| <= 2 m/s^2, a new acceleration every
0.1 s, :func:`controllers.flight.random_reference`), fed as position, velocity and acceleration
at every physics step (500 Hz), flown in MuJoCo through ``oavc.plant.Plant``.

Run: ``.venv/bin/python benchmarks/tracking.py [--seeds 5] [--drones 6] [--duration 20]``.

Drones of other sizes (``[agents] radius``, the quadrotor model scaled by L,
models/quadrotor/SCALING.md): ``--scales 2 4`` flies the same sweep (Lighthouse estimate, rotor
drag, true motor tau 0.015, 0.03 and 0.07 s) with every drone scaled by each L and compares the
worst error with TRACKING_MARGIN.
"""

from __future__ import annotations

import argparse
import math
import time
from types import SimpleNamespace

import numpy as np

from oavc.controllers.flight import (
    TRACKING_MARGIN,
    FlightController,
    FlightGains,
    random_reference,
    scaled_gains,
    scaled_tracking_margin,
)
from oavc.faults.base import Context
from oavc.faults.hooks import Hooks
from oavc.faults.rotor_drag import RotorDragOptions
from oavc.faults.wind import WindOptions
from oavc.onboard import OnboardEstimator
from oavc.plant import Plant
from oavc.world import build_world, robot_collision_radius

ALTITUDE = 1.0
SPACING = 45.0  # m between drone starts: references drift at most 20 m in 20 s


def open_arena_plant(
    n_drones: int,
    actuation: str = "xfrc",
    wind: WindOptions | None = None,
    seed: int = 99,
    motor_time_constant: float | None = None,
    rotor_drag: bool = False,
    scale: float = 1.0,
) -> Plant:
    """``n_drones`` in a line, far apart, with one obstacle far away; optionally in wind.

    The wind is attached the way a run attaches it (:class:`oavc.faults.hooks.Hooks`), its gusts
    drawn from the wind's stream of ``seed``, always with rotor drag (the wind gives only the
    air-motion part of the drag, :mod:`oavc.faults.wind`); ``rotor_drag``: rotor drag also
    without wind. ``scale``: every drone the quadrotor model scaled by L = ``scale``.
    """
    starts = np.column_stack([SPACING * np.arange(n_drones), np.zeros(n_drones)])
    half = SPACING * n_drones + 50.0
    radii = None
    if scale != 1.0:
        import mujoco

        from oavc.paths import quadrotor_xml

        r_cf = robot_collision_radius(mujoco.MjSpec.from_file(str(quadrotor_xml())))
        radii = np.full(n_drones, scale * r_cf)
    world = build_world(
        (-half, -half, half, half),
        ALTITUDE,
        np.array([[half - 5.0, half - 5.0, 0.3]]),
        starts,
        np.array([-half + 5.0, -half + 5.0]),
        drone_radii=radii,
    )
    plant = Plant(world, actuation=actuation, motor_time_constant=motor_time_constant)
    context = Context(
        n_drones=n_drones,
        timestep=plant.timestep,
        drone_scales=None if scale == 1.0 else (scale,) * n_drones,
    )
    drag = RotorDragOptions() if (rotor_drag or wind is not None) else None
    Hooks.build({"wind": wind, "rotor_drag": drag}, context, seed).attach(plant)
    return plant


def tracking_errors(
    plant: Plant,
    seed: int,
    duration: float,
    localization: str = "perfect",
    gains: FlightGains | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly seeded random references; return horizontal and vertical errors, m, shape (T, n).

    The controller reads the on-board estimate of ``localization`` (``oavc.onboard``) and keeps
    its nominal motor model (``gains``: default ``FlightGains()``); the errors are of the TRUE
    positions.
    """
    n = plant.n_drones
    starts = plant.state().position[:, :2].copy()
    controller = FlightController(plant.params, n, ALTITUDE, gains, timestep=plant.timestep)
    onboard = OnboardEstimator(
        SimpleNamespace(model=localization), n, plant.timestep, np.random.default_rng(1000 + seed)
    )
    estimate = onboard.reset(plant.state())
    position, velocity, accel = random_reference(
        np.random.default_rng(seed), n, duration, plant.timestep
    )
    position = position + starts
    horizontal = np.empty((len(position), n))
    vertical = np.empty((len(position), n))
    for k in range(len(position)):
        state = plant.state()
        horizontal[k] = np.linalg.norm(state.position[:, :2] - position[k], axis=1)
        vertical[k] = np.abs(state.position[:, 2] - ALTITUDE)
        if not np.all(horizontal[k] < 10.0):
            horizontal[k:], vertical[k:] = np.inf, np.inf  # diverged
            break
        plant.command(controller(estimate, position[k], velocity[k], accel[k]))
        plant.step()
        estimate = onboard.step(0.0, plant.state(), plant)
    if plant.new_contacts():
        raise RuntimeError("contact during the tracking benchmark: the arena is too small")
    return horizontal, vertical


def report_tracking(
    label: str,
    seeds: int,
    drones: int,
    duration: float,
    localization: str = "perfect",
    **plant_options,
) -> float:
    worst_per_seed, all_errors, worst_vertical = [], [], 0.0
    gains = scaled_gains(FlightGains(), plant_options.get("scale", 1.0))
    for seed in range(seeds):
        plant = open_arena_plant(drones, seed=seed, **plant_options)
        horizontal, vertical = tracking_errors(plant, seed, duration, localization, gains)
        worst_per_seed.append(horizontal.max())
        all_errors.append(horizontal.ravel())
        worst_vertical = max(worst_vertical, vertical.max())
    errors = np.concatenate(all_errors)
    worst = max(worst_per_seed)
    print(
        f"{label}: {seeds} seeds x {drones} drones x {duration:g} s: horizontal error "
        f"worst {worst * 100:.2f} cm, p99 {np.percentile(errors, 99) * 100:.2f} cm, "
        f"median {np.median(errors) * 100:.2f} cm; worst per seed "
        f"{', '.join(f'{w * 100:.2f}' for w in worst_per_seed)} cm; "
        f"worst vertical {worst_vertical * 100:.2f} cm"
    )
    return worst


def median_microseconds(function, calls: int = 2000, repeats: int = 7) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return float(np.median(samples))


def report_cost(drones: int = 10, obstacles: int = 30) -> None:
    """Controller call vs one physics step, 10 drones and 30 cylinders, hovering clear."""
    rng = np.random.default_rng(0)
    starts = np.column_stack([np.arange(drones) * 1.0, np.zeros(drones)])
    cylinders = np.column_stack(
        [rng.uniform(0, 10, obstacles), rng.uniform(5, 15, obstacles), np.full(obstacles, 0.2)]
    )
    world = build_world((-5.0, -5.0, 20.0, 20.0), ALTITUDE, cylinders, starts, np.array([0.0, -3]))
    plant = Plant(world)
    controller = FlightController(plant.params, drones, ALTITUDE)
    state = plant.state()
    p_ref = starts + 0.01
    zeros = np.zeros((drones, 2))
    targets = controller.position_loop(state, p_ref, zeros, zeros)
    physics = median_microseconds(plant.step)
    full = median_microseconds(lambda: controller(state, p_ref, zeros, zeros))
    position = median_microseconds(lambda: controller.position_loop(state, p_ref, zeros, zeros))
    attitude = median_microseconds(lambda: controller.attitude_loop(state, targets))
    read = median_microseconds(plant.state)
    print(
        f"cost, {drones} drones + {obstacles} cylinders (median us): physics step {physics:.1f}, "
        f"controller call {full:.1f} ({full / physics:.2f}x physics; position stage "
        f"{position:.1f}, attitude stage {attitude:.1f}), plant.state() {read:.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--drones", type=int, default=6)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--wind", action="store_true", help="also fly with wind and gusts")
    parser.add_argument("--range-only", action="store_true", help="only the motor-lag sweep")
    parser.add_argument(
        "--scales", type=float, nargs="+", help="only the sweep on drones scaled by these L"
    )
    args = parser.parse_args()
    if args.scales:
        for scale in args.scales:
            worst = 0.0
            for tau in (0.015, 0.03, 0.07):
                worst = max(
                    worst,
                    report_tracking(
                        f"L = {scale:g}, lighthouse estimate, true motor tau {tau:g} s",
                        args.seeds,
                        args.drones,
                        args.duration,
                        localization="lighthouse",
                        motor_time_constant=tau,
                        rotor_drag=True,
                        scale=scale,
                    ),
                )
            margin = scaled_tracking_margin(TRACKING_MARGIN, scale)
            print(
                f"L = {scale:g}: worst horizontal {worst * 100:.2f} cm (its tracking margin "
                f"{margin * 100:.3g} cm" + (")" if worst < margin else ": EXCEEDED)")
            )
        return
    # the published vehicle range, estimation and rotor drag on (the scenario defaults): true
    # motor time constant (the controller keeps its nominal 0.03 s model)
    worst_range = 0.0
    for tau in (0.015, 0.03, 0.05, 0.06, 0.07):
        worst_range = max(
            worst_range,
            report_tracking(
                f"lighthouse estimate, true motor tau {tau:g} s",
                args.seeds,
                args.drones,
                args.duration,
                localization="lighthouse",
                motor_time_constant=tau,
                rotor_drag=True,
            ),
        )
    covered = math.ceil(worst_range * 100) / 100
    suggested = math.ceil(worst_range * 1.5 * 100) / 100
    print(
        f"across the range with estimation: worst rounded up = {covered:.2f} m (TRACKING_MARGIN "
        f"= {TRACKING_MARGIN} m"
        + ("" if covered <= TRACKING_MARGIN else ": EXCEEDED")
        + f"); worst x 1.5 rounded up = {suggested:.2f} m"
    )
    if args.range_only:
        return
    report_cost()
    worst = report_tracking("wind off (default)", args.seeds, args.drones, args.duration)
    suggested = math.ceil(worst * 1.5 * 100) / 100
    print(
        f"TRACKING_MARGIN = {TRACKING_MARGIN} m; measured worst x 1.5 rounded up to cm = "
        f"{suggested:.2f} m" + ("" if suggested <= TRACKING_MARGIN else "  <-- EXCEEDS THE MARGIN")
    )
    report_tracking(
        "actuators mode", max(1, args.seeds // 2), args.drones, args.duration, actuation="actuators"
    )
    if args.wind:
        for wind, gust in ((1.0, 0.0), (1.0, 0.5), (3.0, 0.5)):
            report_tracking(
                f"wind {wind:g} m/s + gusts std {gust:g} m/s",
                max(1, args.seeds // 2),
                args.drones,
                args.duration,
                wind=WindOptions(velocity=(wind, 0.0), gust_std=gust),
            )


if __name__ == "__main__":
    main()
