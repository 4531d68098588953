"""Faults survived (issue 11): the wind term of the margin, and the envelope under faults.

``wind``: the flight controller's extra tracking error in wind, against the margin's wind term
(:func:`oavc.margin.wind_term`, ``k_xy W / (m kp)`` times ``WIND_GAIN_FACTOR``). Drones hover
(perfect state: the error is the wind's alone) in steady wind W and in periodic gusts of
amplitude W at several periods, at true motor tau 0.03 and 0.07 s; prints the worst error over
``k_xy W / (m kp)`` (the factor the margin needs). Then flies random references at the MPC's
limits with the Lighthouse estimate in wind W and checks the worst error against
``TRACKING_MARGIN + wind_term``.

``sweep``: paper_moving_target (realistic knowledge, oavc + mpc, derived margin; ``--margins
derived,nominal`` also the nominal one) flown at increasing wind bound (steady W/2 plus a
periodic gust of amplitude W/2, period 3 s), target dropout length and message loss burst
length (every agent, from t = 3 s), a few seeds each, in this one process; prints contacts,
minimum clearances, cell exits, fallbacks, stale holds and the mean distance to the target per
cell as Markdown.

Run: ``.venv/bin/python benchmarks/faults.py wind`` /
``.venv/bin/python benchmarks/faults.py sweep [--seeds 2] [--duration 15]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tracking import open_arena_plant, tracking_errors  # benchmarks/ is on sys.path

from oavc.controllers.flight import TRACKING_MARGIN, FlightController, FlightGains
from oavc.faults.wind import DRAG_COEFFICIENTS, WindOptions
from oavc.margin import WIND_GAIN_FACTOR, wind_term

ALTITUDE = 1.0


def hover_error(wind: WindOptions, tau: float, duration: float, drones: int = 4) -> float:
    """Worst horizontal distance from the hover point in ``wind``, m (true state fed back)."""
    plant = open_arena_plant(drones, wind=wind, motor_time_constant=tau, seed=3)
    controller = FlightController(plant.params, drones, ALTITUDE, timestep=plant.timestep)
    home = plant.state().position[:, :2].copy()
    zeros = np.zeros((drones, 2))
    worst = 0.0
    for _ in range(int(round(duration / plant.timestep))):
        state = plant.state()
        worst = max(worst, float(np.linalg.norm(state.position[:, :2] - home, axis=1).max()))
        plant.command(controller(state, home, zeros, zeros))
        plant.step()
    return worst


def report_wind(duration: float) -> None:
    plant = open_arena_plant(1)
    mass, kp, k = float(plant.params.mass), FlightGains().kp_xy, float(DRAG_COEFFICIENTS[0])
    print(
        f"k_xy {k:.3e} N s/m, m {mass} kg, kp {kp} 1/s^2: k_xy / (m kp) = "
        f"{k / (mass * kp) * 100:.2f} cm per m/s; WIND_GAIN_FACTOR {WIND_GAIN_FACTOR}"
    )
    worst_ratio = 0.0
    for speed in (1.0, 3.0, 6.0):
        per_unit = k * speed / (mass * kp)
        cases = [("steady", WindOptions(velocity=(speed, 0.0)))]
        cases += [
            (f"gust period {p:g} s", WindOptions(gust_amplitude=speed, gust_period=p))
            for p in (0.5, 1.0, 2.0, 4.0, 8.0)
        ]
        for label, wind in cases:
            for tau in (0.03, 0.07):
                error = hover_error(wind, tau, duration)
                ratio = error / per_unit
                worst_ratio = max(worst_ratio, ratio)
                print(
                    f"W {speed:g} m/s {label}, tau {tau:g} s: hover error "
                    f"{error * 100:.2f} cm = {ratio:.2f} x k_xy W / (m kp)",
                    flush=True,
                )
    print(
        f"worst ratio {worst_ratio:.2f} (WIND_GAIN_FACTOR {WIND_GAIN_FACTOR}"
        + (")" if worst_ratio <= WIND_GAIN_FACTOR else ": EXCEEDED)")
    )
    for speed in (1.0, 3.0, 6.0):
        allowed = TRACKING_MARGIN + wind_term(
            speed_bound=speed, drag_coefficient=k, mass=mass, position_gain=kp
        )
        worst = 0.0
        for seed in range(2):
            for tau in (0.03, 0.07):
                wind = WindOptions(
                    velocity=(speed / 2, 0.0), gust_amplitude=speed / 2, gust_period=2.0
                )
                plant = open_arena_plant(4, wind=wind, motor_time_constant=tau, seed=seed)
                horizontal, _ = tracking_errors(plant, seed, duration, "lighthouse")
                worst = max(worst, float(horizontal.max()))
        print(
            f"random references, Lighthouse estimate, W {speed:g} m/s (steady W/2 + gust "
            f"W/2, 2 s): worst {worst * 100:.2f} cm vs TRACKING_MARGIN + wind term "
            f"{allowed * 100:.2f} cm" + ("" if worst <= allowed else "  <-- EXCEEDED"),
            flush=True,
        )


SCENARIO = "paper_moving_target"
FAULT_AT = 3.0  # s: when a dropout or a burst begins


def sweep_cells() -> list[tuple[str, str, dict]]:
    """(family, value label, scenario changes) of every cell of the sweep."""
    cells = []
    for bound in (0.0, 3.0, 6.0, 10.0, 15.0, 20.0):
        wind = {"velocity": [bound / 2, 0.0], "gust_amplitude": bound / 2, "gust_period": 3.0}
        cells.append(("wind bound, m/s", f"{bound:g}", {"disturbances.wind": wind}))
    for length in (1.0, 3.0, 6.0, 10.0):
        table = {"intervals": [[FAULT_AT, FAULT_AT + length]]}
        cells.append(("target dropout, s", f"{length:g}", {"faults.target_dropout": table}))
    for length in (0.05, 0.2, 0.5, 1.0, 3.0, 8.0):
        table = {"intervals": [[FAULT_AT, FAULT_AT + length]]}
        cells.append(("loss burst, s", f"{length:g}", {"faults.loss_burst": table}))
    for leave in (0.5, 0.2, 0.1, 0.05):  # mean burst 2, 5, 10, 20 copies (max_lost 3)
        table = {"burst_enter": 0.02, "burst_leave": leave}
        cells.append(
            (
                "random loss bursts (Gilbert-Elliott), mean copies",
                f"{1 / leave:g}",
                {"faults.loss_burst": table},
            )
        )
    for fraction in (0.2, 0.3, 0.4, 0.6, 0.8):
        table = {"agent": 0, "rotor": 0, "at": FAULT_AT, "fraction": fraction}
        cells.append(("rotor loss (agent 0), 1", f"{fraction:g}", {"faults.rotor_loss": table}))
    for every in (10, 4, 2):
        table = {"every": every}
        cells.append(("solver failure every k", f"{every}", {"faults.solver_failure": table}))
    return cells


def fly_cell(base, changes: dict, seed: int, duration: float, margin: str) -> dict:
    """One run of ``base`` with ``changes``: its summary's figures (or why it did not start)."""
    from oavc.errors import InputError
    from oavc.loop import prepare
    from oavc.recording import NullRecorder
    from oavc.scenario import vary

    scenario = vary(base, {**changes, "seed": seed, "duration": duration, "safety.margin": margin})
    try:
        simulation = prepare(scenario)
    except InputError as error:
        return {"started": False, "why": str(error)}
    summary = simulation.fly(NullRecorder()).summary
    return {
        "started": True,
        "status": str(summary.status),
        "contacts": summary.contacts,
        "obstacle": summary.min_obstacle_clearance,
        "agent": summary.min_agent_clearance,
        "exits": summary.cell_exits,
        "excursion": summary.max_cell_excursion - summary.safety_margin.allowance,
        "fallbacks": summary.mpc_fallbacks,
        "holds": summary.stale_holds,
        "margin": summary.safety_margin.total,
        "track": summary.mean_tracking_error,
    }


def report_sweep(
    seeds: int, duration: float, margins: tuple[str, ...], only: str | None = None
) -> None:
    from oavc.paths import scenarios_dir
    from oavc.scenario import load_scenario

    base = load_scenario(scenarios_dir() / f"{SCENARIO}.toml")
    print(
        f"{SCENARIO}, realistic knowledge (Lighthouse, radio), oavc + mpc, {duration:g} s, "
        f"seeds 0-{seeds - 1}; dropouts and bursts from t = {FAULT_AT:g} s (every agent)\n"
    )
    print(
        "| fault | value | margin | r_s, m | runs | contacts | min obstacle / agent clearance, "
        "m | cell exits (worst beyond the allowance, cm) | fallbacks | stale holds | mean distance to target, m |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for family, label, changes in sweep_cells():
        if only is not None and not family.startswith(only):
            continue
        for margin in margins:
            runs = [fly_cell(base, changes, seed, duration, margin) for seed in range(seeds)]
            flown = [r for r in runs if r["started"]]
            if not flown:
                print(
                    f"| {family} | {label} | {margin} | - | 0 of {seeds} start | "
                    f"{runs[0]['why'].split(': ', 2)[-1][:60]} | | | | | |",
                    flush=True,
                )
                continue
            contacts = sum(r["contacts"] for r in flown)
            hit = sum(r["contacts"] > 0 for r in flown)
            print(
                f"| {family} | {label} | {margin} | {flown[0]['margin']:.3f} | {len(flown)}"
                + (f" of {seeds} start" if len(flown) < seeds else "")
                + f" | {contacts} ({hit} runs) | {min(r['obstacle'] for r in flown):.3f} / "
                f"{min(r['agent'] for r in flown):.3f} | {sum(r['exits'] for r in flown)} "
                f"({max(r['excursion'] for r in flown) * 100:.1f}) | "
                f"{sum(r['fallbacks'] for r in flown)} | {sum(r['holds'] for r in flown)} | "
                f"{np.mean([r['track'] for r in flown]):.2f} |",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    wind = sub.add_parser("wind", help="the wind term against measured tracking errors")
    wind.add_argument("--duration", type=float, default=10.0)
    sweep = sub.add_parser("sweep", help="paper_moving_target under faults")
    sweep.add_argument("--seeds", type=int, default=2)
    sweep.add_argument("--duration", type=float, default=15.0)
    sweep.add_argument(
        "--only", help="only the cells whose fault starts so: wind, target, loss, rotor, solver"
    )
    sweep.add_argument(
        "--margins", default="derived", help="comma-separated: derived, nominal (default derived)"
    )
    args = parser.parse_args()
    start = time.perf_counter()
    if args.what == "wind":
        report_wind(args.duration)
    else:
        report_sweep(args.seeds, args.duration, tuple(args.margins.split(",")), args.only)
    print(f"wall {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
