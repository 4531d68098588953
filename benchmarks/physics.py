"""Physics speed: steps/s and real-time factor of the plant, alone and with the flight controller.

Run: ``.venv/bin/python benchmarks/physics.py [--repeats 5]``. Drones hover on a grid clear of
randomly placed cylinders (no contacts). Medians over ``--repeats`` repetitions, all measured in
one run.

Rows:
- ``mj_step (xfrc model)``: bare ``mujoco.mj_step(m, d, N)`` on the actuator-free scene, no forces
  (the floor under the plant's cost).
- ``plant xfrc`` / ``plant actuators``: ``Plant.step(N)`` holding the hover command (contact
  detection skipped on the steps where nothing can touch, :mod:`oavc.contact_bound`: here all).
- ``plant xfrc, detect always``: the same with ``skip_contact_detection = False`` (MuJoCo's
  contact detection every step).
- ``plant xfrc + wind``: the same with steady wind and gusts attached through
  :class:`oavc.faults.hooks.Hooks` (what a perturbation costs: the per-step Python path).
- ``+ flight (xfrc / actuators)``: per step ``state() -> FlightController -> command() -> step()``,
  the loop the testbed runs (flight control every physics step).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable

import mujoco
import numpy as np

from oavc.controllers.flight import FlightController
from oavc.faults.base import Context
from oavc.faults.hooks import Hooks
from oavc.faults.rotor_drag import RotorDragOptions
from oavc.faults.wind import WindOptions
from oavc.plant import Plant
from oavc.world import World, build_world

CASES = ((10, 30, 4000), (50, 150, 800), (200, 600, 200))  # drones, cylinders, steps per repeat
ALTITUDE = 1.0
SPACING = 1.0  # m between drones


def hover_world(n_drones: int, n_obstacles: int, rng: np.random.Generator) -> World:
    """Drones on a square grid; cylinders at random, each keeping 0.3 m from every drone."""
    side = int(np.ceil(np.sqrt(n_drones)))
    grid = np.array([(i % side, i // side) for i in range(n_drones)], dtype=float) * SPACING
    starts = grid + SPACING / 2
    extent = max(side * SPACING, np.sqrt(n_obstacles) * 1.2) + SPACING
    obstacles = []
    while len(obstacles) < n_obstacles:
        x, y = rng.uniform(0.0, extent, 2)
        radius = rng.uniform(0.1, 0.3)
        if np.min(np.hypot(starts[:, 0] - x, starts[:, 1] - y)) > radius + 0.3:
            obstacles.append((x, y, radius))
    bounds = (0.0, 0.0, extent, extent)
    return build_world(bounds, ALTITUDE, np.array(obstacles), starts, (extent / 2, extent / 2))


def median_rate(run: Callable[[], None], steps: int, repeats: int) -> float:
    """Median steps per second of ``run`` (which advances ``steps`` physics steps)."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def bare_mujoco(world: World, steps: int) -> Callable[[], None]:
    model = copy.deepcopy(world.model_xfrc)  # forces do not change the cost: hold the drones
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_GRAVITY  # up without thrust
    data = mujoco.MjData(model)

    def run() -> None:
        mujoco.mj_step(model, data, steps)

    return run


def plant_only(plant: Plant, steps: int) -> Callable[[], None]:
    def run() -> None:
        plant.step(steps)

    return run


def plant_with_flight(plant: Plant, steps: int) -> Callable[[], None]:
    flight = FlightController(plant.params, plant.n_drones, ALTITUDE)
    p_ref = plant.world.drone_starts.copy()
    zero = np.zeros_like(p_ref)

    def run() -> None:
        for _ in range(steps):
            plant.command(flight(plant.state(), p_ref, zero, zero))
            plant.step()

    return run


def flight_only(plant: Plant, steps: int) -> Callable[[], None]:
    """The flight controller call alone, on a fixed state (its cost per physics step)."""
    flight = FlightController(plant.params, plant.n_drones, ALTITUDE)
    state = plant.state()
    p_ref = state.position[:, :2].copy()
    zero = np.zeros_like(p_ref)

    def run() -> None:
        for _ in range(steps):
            flight(state, p_ref, zero, zero)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'drones':>6} {'cyl':>4}  {'what':<26} {'steps/s':>10} {'x real time':>11}")
    for n_drones, n_obstacles, steps in CASES:
        world = hover_world(n_drones, n_obstacles, rng)
        dt = world.model.opt.timestep
        rows = [("mj_step (xfrc model)", bare_mujoco(world, steps))]
        plants = {mode: Plant(world, actuation=mode) for mode in ("xfrc", "actuators")}
        for mode, plant in plants.items():
            rows.append((f"plant {mode}", plant_only(plant, steps)))
        detecting = Plant(world)
        detecting.skip_contact_detection = False
        rows.append(("plant xfrc, detect always", plant_only(detecting, steps)))
        windy = Plant(world)
        wind = WindOptions(velocity=(1.0, 0.0), gust_std=0.5)
        drag = RotorDragOptions()  # the wind's own-motion part (oavc.faults.wind)
        effects = {"wind": wind, "rotor_drag": drag}
        Hooks.build(effects, Context(n_drones, windy.timestep), seed=0).attach(windy)
        rows.append(("plant xfrc + wind", plant_only(windy, steps)))
        for mode, plant in plants.items():
            rows.append((f"+ flight ({mode})", plant_with_flight(plant, steps)))
        rows.append(("flight controller alone", flight_only(plants["xfrc"], steps)))
        rates = {}
        for label, run in rows:
            rates[label] = rate = median_rate(run, steps, args.repeats)
            print(f"{n_drones:>6} {n_obstacles:>4}  {label:<26} {rate:>10.0f} {rate * dt:>11.1f}")
        ratio = rates["plant xfrc"] / rates["flight controller alone"]
        print(f"{'':>13}flight controller / physics (xfrc plant step) time ratio: {ratio:.2f}")
        contacts = sum(plant.contact_count() for plant in plants.values())
        print(f"{'':>13}contacts at the end: {contacts}")


if __name__ == "__main__":
    main()
