"""Measure how far the sampled barrier certificate (``--controller cbf``) lets the barriers go.

The filter enforces the continuous-time high-order barrier condition at the sampling instants
only; the input is then held for the controller period T. Pure numpy rollouts (no MuJoCo): n
agents (2-8) among m obstacles (0-6) in a 6 x 6 m arena, starting at rest with clearance, each
flying the controller's own QP from an exact view of the others toward random goals (changed
every 1.5 s, anywhere, inside obstacles too), integrated exactly at 1 ms. Printed per controller
rate: the worst barrier value over all rollouts as a distance (mm; negative: the designed
distance was crossed), the share of agent-ticks whose QP was infeasible (the relaxed QP flown,
``mpc_fallbacks`` in a run) and, with ``--lag``, the same with a first-order lag of the applied
acceleration (time constant TAU: the attitude loop of a real vehicle, which the double-integrator
certificate does not model).

Run: ``.venv/bin/python benchmarks/cbf_sampling.py [--rollouts 100] [--lag 0.05]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from oavc.controllers.base import ControllerContext
from oavc.controllers.cbf import CBFController, CBFOptions

A_MAX, V_MAX, D, R_O = 2.0, 1.0, 0.4, 0.15
BOUNDS = (0.0, 0.0, 6.0, 6.0)
DT = 0.001  # s, integration step


def rollout(seed: int, rate: float, lag: float, duration: float = 4.0) -> tuple[float, int, int]:
    """One rollout: (worst barrier distance m, infeasible agent-ticks, agent-ticks)."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 9)), int(rng.integers(0, 7))
    obstacles = np.column_stack([rng.uniform(1, 5, (m, 2)), rng.uniform(0.2, 0.5, m)])
    starts: list[np.ndarray] = []
    while len(starts) < n:
        q = rng.uniform(0.6, 5.4, 2)
        if all(np.linalg.norm(q - s) > D + 0.3 for s in starts) and all(
            np.linalg.norm(q - o[:2]) > o[2] + R_O + 0.3 for o in obstacles
        ):
            starts.append(q)
    p, v, applied = np.array(starts), np.zeros((n, 2)), np.zeros((n, 2))
    period = 1.0 / rate
    context = ControllerContext(
        n_agents=n, max_speed=V_MAX, max_accel=A_MAX, n_halfplanes=4, period=period,
        obstacles=obstacles, bounds=BOUNDS, agent_margin=D / 2, obstacle_margin=R_O,
    )  # fmt: skip
    controller = CBFController(CBFOptions(), context)
    substeps = max(1, round(period / DT))
    worst, infeasible, ticks = np.inf, 0, 0
    goal = rng.uniform(0.3, 5.7, (n, 2))
    for tick in range(round(duration * rate)):
        if tick % round(1.5 * rate) == 0 and tick:
            goal = rng.uniform(0.3, 5.7, (n, 2))
        command, feasible = controller.accelerations(p, v, goal)
        infeasible += int((~feasible).sum())
        ticks += n
        h = period / substeps
        for _ in range(substeps):
            if lag > 0:
                applied = applied + (command - applied) * (h / lag)
            else:
                applied = command
            p, v = p + h * v + 0.5 * h**2 * applied, v + h * applied
            pair = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 1e9
            values = [(pair - D).min()]
            if m:
                to_obstacle = np.linalg.norm(p[:, None] - obstacles[None, :, :2], axis=2)
                values.append((to_obstacle - obstacles[None, :, 2] - R_O).min())
            worst = min(worst, *values)
    return float(worst), infeasible, ticks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=100)
    parser.add_argument("--lag", type=float, default=0.05, help="actuation lag TAU, s (0: none)")
    args = parser.parse_args()
    print(f"{args.rollouts} rollouts of 4 s per row; worst barrier distance, mm (min over all)")
    print("| rate (Hz) | lag (s) | worst barrier (mm) | rollouts < 0 | infeasible agent-ticks |")
    print("|---|---|---|---|---|")
    for lag in sorted({0.0, args.lag}):
        for rate in (10.0, 20.0, 50.0):
            results = [rollout(seed, rate, lag) for seed in range(args.rollouts)]
            worst = min(r[0] for r in results)
            below = sum(r[0] < 0 for r in results)
            share = sum(r[1] for r in results) / sum(r[2] for r in results)
            print(
                f"| {rate:g} | {lag:g} | {1e3 * worst:+.2f} | {below} / {len(results)} "
                f"| {100 * share:.2f} % |"
            )


if __name__ == "__main__":
    main()
