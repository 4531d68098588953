"""Cell MPC: solve time and accuracy of candidate QP solvers, and the closed-loop fallback rate.

Run: ``.venv/bin/python benchmarks/mpc.py [--ticks 150] [--seed 0] [--duration 20]``. Prints
medians; no pass/fail.

0. The real closed loop: paper_moving_target flown in MuJoCo (realistic defaults, ``--duration``
   simulated seconds) with the default MPC (daqp called directly); every call is also handed, with
   the same inputs, to a shadow controller on the former CasADi path (``casadi-daqp``), the two in
   alternating order. Median wall and CPU (``time.process_time``) time per agent-solve of each, in
   the same run, and the largest difference of their plans.
1. Time: a closed loop without physics (agents crowding toward a moving target inside buffered
   Voronoi cells, exact double-integrator tracking of the plan references, MPC at 50 Hz), median
   wall time per call and per agent, for n = 10 and 50: daqp called directly (the default), daqp
   through CasADi (mapped over agents, and in a Python loop), qpOASES dense and OSQP sparse.
2. Accuracy: the first input and the whole plan against ipopt (sparse form, tol 1e-10) on the
   problems met in that loop, for the direct daqp path and the CasADi plugins.
3. Fallbacks: failed solves / active agent-solves in the daqp loop, and the largest excursion of
   the tracked position beyond its cell.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from oavc.controllers.mpc import CellMPC, MPCConfig
from oavc.controllers.mpc_daqp import solve_cold
from oavc.controllers.mpc_qp import build_condensed_qp, build_sparse_qp
from oavc.controllers.mpc_verify import normalize_cells
from oavc.loop import prepare
from oavc.paths import scenarios_dir
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario

ARENA = (-5.0, -5.0, 5.0, 5.0)
SAFETY_RADIUS = 0.15  # m, buffered-Voronoi shift r_s
TICK = 0.02  # s, MPC period


def buffered_voronoi_rows(positions: np.ndarray, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Buffered Voronoi cells (nearest n_rows - 4 neighbours) and the shrunk arena as half-planes.

    Parameters
    ----------
    positions : np.ndarray
        Agent positions, m, shape (n, 2).
    n_rows : int
        Rows per cell (4 arena rows + n_rows - 4 bisectors).

    Returns
    -------
    A, b : np.ndarray
        Shapes (n, n_rows, 2) and (n, n_rows).
    """
    n_agents = positions.shape[0]
    n_neighbours = min(n_rows - 4, n_agents - 1)
    offsets = positions[None, :, :] - positions[:, None, :]
    distance = np.linalg.norm(offsets, axis=2)
    np.fill_diagonal(distance, np.inf)
    nearest = np.argsort(distance, axis=1)[:, :n_neighbours]
    rows = np.arange(n_agents)[:, None]
    normals = offsets[rows, nearest] / distance[rows, nearest][..., None]
    midpoints = 0.5 * (positions[:, None, :] + positions[nearest])
    bisector_b = np.einsum("nkd,nkd->nk", normals, midpoints) - SAFETY_RADIUS
    xmin, ymin, xmax, ymax = ARENA
    box_a = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    box_b = np.array([xmax, -xmin, ymax, -ymin]) - SAFETY_RADIUS
    cell_a = np.zeros((n_agents, n_rows, 2))
    cell_b = np.ones((n_agents, n_rows))
    cell_a[:, :4], cell_b[:, :4] = box_a, box_b
    cell_a[:, 4 : 4 + n_neighbours], cell_b[:, 4 : 4 + n_neighbours] = normals, bisector_b
    return cell_a, cell_b


def start_positions(rng: np.random.Generator, n_agents: int) -> np.ndarray:
    """Random positions at least 4 r_s apart inside the arena."""
    points: list[np.ndarray] = []
    while len(points) < n_agents:
        candidate = rng.uniform(-4.5, 4.5, 2)
        if all(np.linalg.norm(candidate - p) > 4 * SAFETY_RADIUS for p in points):
            points.append(candidate)
    return np.array(points)


def closed_loop(
    config: MPCConfig,
    n_agents: int,
    ticks: int,
    seed: int,
    keep_problems: int = 0,
    tracking_noise: float = 0.0,
):
    """Run the loop; returns (call times, fallbacks, solves, worst cell excursion, problems).

    ``tracking_noise`` (m): standard deviation of a position error added to the tracked state each
    tick (and ``tracking_noise / TICK / 5`` m/s on the velocity), a stand-in for the flight
    controller's tracking error.
    """
    rng = np.random.default_rng(seed)
    mpc = CellMPC(config, n_agents)
    position = start_positions(rng, n_agents)
    velocity = np.zeros_like(position)
    times, problems, worst_exit = [], [], 0.0
    for tick in range(ticks):
        t = tick * TICK
        target = 2.5 * np.array([np.cos(0.2 * t), np.sin(0.2 * t)])
        goal = target + 0.05 * rng.standard_normal((n_agents, 2))
        cell_a, cell_b = buffered_voronoi_rows(position, config.n_halfplanes)
        exit_now = np.einsum("nkd,nd->nk", cell_a, position) - cell_b
        worst_exit = max(worst_exit, float(exit_now.max()))
        if len(problems) < keep_problems and tick % 10 == 5:
            problems.append((position.copy(), velocity.copy(), cell_a, cell_b, goal, mpc.plan))
        step = mpc.solve(t, position, velocity, cell_a, cell_b, goal)
        times.append(step.solve_time)
        position, velocity, _ = step.plan.reference(t + TICK)
        if tracking_noise > 0:
            position = position + tracking_noise * rng.standard_normal(position.shape)
            velocity = velocity + tracking_noise / TICK / 5 * rng.standard_normal(position.shape)
    rates = (mpc.total_fallbacks, mpc.total_solves, mpc.total_emergency)
    return np.array(times), rates, worst_exit, problems


def real_loop(duration: float) -> None:
    """Section 0: the default MPC and a CasADi shadow on the same calls of the real closed loop."""
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=duration)
    sim = prepare(scenario)
    flown = sim.controller
    shadow = CellMPC(replace(flown.config, solver="casadi-daqp"), flown.n_agents)
    timings: dict[str, list[tuple[float, float, int]]] = {"daqp": [], "casadi-daqp": []}
    worst = [0.0, 0]  # plan difference where both are fresh; agents whose verdicts differ
    solve = flown.solve

    def timed(name, controller, args, kwargs):
        wall, cpu = time.perf_counter(), time.process_time()
        step = controller(*args, **kwargs)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        active = kwargs.get("active")
        timings[name].append((wall, cpu, flown.n_agents if active is None else int(active.sum())))
        return step

    def both(*args, **kwargs):
        pair = [("daqp", solve), ("casadi-daqp", shadow.solve)]
        if len(timings["daqp"]) % 2:
            pair.reverse()
        steps = {name: timed(name, controller, args, kwargs) for name, controller in pair}
        fresh = steps["daqp"].ok & steps["casadi-daqp"].ok
        gap = np.abs(steps["daqp"].plan.accel[fresh] - steps["casadi-daqp"].plan.accel[fresh])
        worst[0] = max(worst[0], float(gap.max(initial=0.0)))
        worst[1] += int((steps["daqp"].ok != steps["casadi-daqp"].ok).sum())
        return steps["daqp"]

    flown.solve = both
    result = sim.fly(NullRecorder())
    summary = result.summary
    print(
        f"real closed loop: paper_moving_target, {duration:g} s, seed {scenario.seed}:"
        f" {summary.status}, contacts {summary.contacts}, MPC fallbacks {flown.total_fallbacks}"
        f" / {flown.total_solves} solves (shadow: {shadow.total_fallbacks})"
    )
    print(f"{'solver':>12} {'ms/agent wall':>14} {'ms/agent CPU':>13}   (medians over calls)")
    for name, rows in timings.items():
        wall, cpu, agents = (np.array(column, dtype=float) for column in zip(*rows, strict=True))
        print(
            f"{name:>12} {np.median(wall / agents) * 1e3:14.4f} {np.median(cpu / agents) * 1e3:13.4f}"
        )
    print(
        f"plans, daqp vs casadi-daqp: largest input difference {worst[0]:.1e} m/s^2,"
        f" agent-solves verified by one and not the other: {worst[1]}"
    )


def accuracy_against_ipopt(config: MPCConfig, problems, solver_names) -> dict[str, tuple]:
    """Max |first input| and |whole plan| differences against ipopt on the recorded problems."""
    reference = build_sparse_qp(config, "ipopt")
    errors = {name: [0.0, 0.0] for name in solver_names}
    solvers = {
        name: build_condensed_qp(config, name) if name != "osqp" else build_sparse_qp(config, name)
        for name in solver_names
        if name != "direct daqp"
    }
    if "direct daqp" in solver_names:

        def direct(state, cell_a, cell_b, goal, a_prev, _guess):
            return solve_cold(config, state, cell_a, cell_b, goal, a_prev).ravel()

        solvers = {"direct daqp": direct, **solvers}
    for position, velocity, cell_a, cell_b, goal, _ in problems:
        unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, config.n_halfplanes)
        for i in range(position.shape[0]):
            state = np.r_[position[i], velocity[i]]
            args = (state, unit_a[i], unit_b[i], goal[i], np.zeros(2), np.zeros(2 * config.horizon))
            u_ref = np.asarray(reference(*args)).ravel()
            for name, mpc in solvers.items():
                u = np.asarray(mpc(*args)).ravel()
                errors[name][0] = max(errors[name][0], float(np.abs(u[:2] - u_ref[:2]).max()))
                errors[name][1] = max(errors[name][1], float(np.abs(u - u_ref).max()))
    return {name: tuple(value) for name, value in errors.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=400, help="MPC ticks per run (50 Hz)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-slow", action="store_true", help="time daqp only")
    parser.add_argument(
        "--duration", type=float, default=20.0, help="simulated s of the real loop (0: skip it)"
    )
    args = parser.parse_args()
    if args.duration > 0:
        real_loop(args.duration)
        print()
    candidates = [
        ("daqp", "map"),
        ("casadi-daqp", "map"),
        ("casadi-daqp", "loop"),
        ("qpoases", "map"),
        ("osqp", "map"),
    ]
    if args.skip_slow:
        candidates = candidates[:3]
    print("closed loop without physics (buffered Voronoi cells, 16 rows)")
    print(f"{'solver':>11} {'batch':>5} {'n':>3} {'ms/call':>8} {'ms/agent':>9} {'fallback':>9}")
    problems = []
    for n_agents in (10, 50):
        for solver, batching in candidates:
            config = MPCConfig(solver=solver, batching=batching)
            keep = 3 if (solver, batching, n_agents) == ("daqp", "map", 10) else 0
            start = time.perf_counter()
            fast = solver in ("daqp", "casadi-daqp")
            ticks = args.ticks if fast else max(args.ticks // 4, 10)  # slow ones
            times, (fallbacks, solves, _), worst_exit, kept = closed_loop(
                config, n_agents, ticks, args.seed, keep
            )
            problems += kept
            median = np.median(times[5:]) * 1e3
            batching = "-" if solver == "daqp" else batching
            print(
                f"{solver:>11} {batching:>5} {n_agents:>3} {median:8.3f} {median / n_agents:9.4f}"
                f" {fallbacks / solves:9.2%}  (run {time.perf_counter() - start:.1f} s,"
                f" worst exit {worst_exit * 1e3:.3f} mm)"
            )
    print("\ndaqp fallback rate with a tracking error (position noise std per tick);")
    print(
        "R = recovery_steps (0: hard cell from p_1 on), f = nominal_accel_fraction (1: no reserve)"
    )
    for recovery, fraction in ((0, 1.0), (0, 0.8), (5, 0.8)):
        for noise in (0.002, 0.005):
            for n_agents in (10, 50):
                config = MPCConfig(recovery_steps=recovery, nominal_accel_fraction=fraction)
                _, (fallbacks, solves, emergency), worst_exit, _ = closed_loop(
                    config, n_agents, args.ticks, args.seed, tracking_noise=noise
                )
                print(
                    f"  R {recovery}, f {fraction}, noise {noise * 1e3:.0f} mm, n = {n_agents:>2}:"
                    f" fallbacks {fallbacks}/{solves} = {fallbacks / solves:.2%},"
                    f" emergency {emergency / solves:.2%}, worst exit {worst_exit * 1e3:.2f} mm"
                )
    solvers = ["direct daqp", "daqp", "qpoases", "osqp"]
    errors = accuracy_against_ipopt(MPCConfig(), problems, solvers)
    n_problems = sum(p[0].shape[0] for p in problems)
    print(f"\naccuracy vs ipopt on {n_problems} closed-loop problems (max abs, m/s^2):")
    for name, (first, whole) in errors.items():
        label = "CasADi " + name if name in ("daqp", "qpoases") else name
        print(f"{label:>14}: first input {first:.2e}, whole plan {whole:.2e}")


if __name__ == "__main__":
    main()
