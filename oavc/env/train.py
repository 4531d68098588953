"""Train a small policy inside the safe cells: CMA-ES on a linear numpy policy (issue 16).

Usage::

    python -m oavc.env.train --minutes 3 --out out/train      # or: make train

Needs the ``train`` extra (``cma``, with ``pettingzoo`` and ``gymnasium``). Every pursuer flies
the same policy (parameter sharing). Each generation, CMA-ES proposes ``--popsize`` parameter
vectors; each is flown for one episode of ``--duration`` s of the scenario (the MPC inside the
OAVC cells, the default environment options) on that generation's seed (``--seed`` + generation:
every candidate of a generation meets the same obstacles, starts and noise), and its fitness is
the episode's return summed over the agents. The distribution's mean is flown too, on the same
seed, as "the current policy". Training stops after the first generation that ends past
``--minutes``.

Writes into ``--out``: ``episodes.csv`` (one line per episode: generation, candidate, seed,
return, contacts, minimum clearances, status), ``learning_curve.png`` (return per episode and per
generation, contacts per episode), ``policy.npz`` (the final mean, in the format of
:mod:`oavc.env.policy`; the ``learned`` planner flies it with ``policy = "out/train/policy.npz"``)
and ``summary.json``. cma draws its samples from numpy's global generator, which it seeds with
``--seed``; the simulation never reads global random state, so flights are unaffected by it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from oavc.env.observation import Interface
from oavc.env.policy import Policy
from oavc.errors import InputError

#: what the shipped policy sees: the oavc centroid, the target estimate, its own velocity
INPUTS = ("centroid", "target_mean", "velocity")
#: feature scales, m, m, m/s (so every feature is of order 1)
SCALE = np.array([1.0, 1.0, 5.0, 5.0, 1.0, 1.0])


def episode(env, policy: Policy, seed: int) -> dict:
    """Fly one episode with ``policy`` for every agent; its return and safety figures."""
    obs, _ = env.reset(seed=seed)
    total, contacts = 0.0, 0
    while env.agents:
        agents = list(obs)
        stacked = {key: np.stack([obs[a][key] for a in agents]) for key in policy.inputs}
        actions = dict(zip(agents, policy.act(stacked), strict=True))
        obs, rewards, _, _, infos = env.step(actions)
        total += sum(rewards.values())
        contacts = sum(info["contacts"] for info in infos.values())
    s = env.result.summary
    return {
        "seed": seed,
        "return": total,
        "contacts": int(s.contacts),
        "agent_contacts": contacts,
        "min_obstacle_clearance": s.min_obstacle_clearance,
        "min_agent_clearance": s.min_agent_clearance,
        "cell_exits": s.cell_exits,
        "status": s.status.value,
        "final_cost": s.final_cost,
    }


def plot(rows: list[dict], path: Path) -> None:
    """Return per episode and per generation; contacts per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=False)
    candidates = [r for r in rows if r["candidate"] not in ("mean", "hover")]
    means = [r for r in rows if r["candidate"] == "mean"]
    hover = [r for r in rows if r["candidate"] == "hover"]
    top.scatter(
        [r["generation"] for r in candidates],
        [r["return"] for r in candidates],
        s=10,
        color="0.6",
        label="candidate episodes",
    )
    gens = sorted({r["generation"] for r in candidates})
    top.plot(
        gens,
        [np.mean([r["return"] for r in candidates if r["generation"] == g]) for g in gens],
        color="tab:blue",
        label="mean over the generation's candidates",
    )
    top.plot(
        [r["generation"] for r in means],
        [r["return"] for r in means],
        color="tab:orange",
        marker="o",
        ms=3,
        label="current policy (CMA-ES mean)",
    )
    top.plot(
        [r["generation"] for r in hover],
        [r["return"] for r in hover],
        color="0.3",
        ls="--",
        label="hover (zero policy), same seed",
    )
    top.set_xlabel("generation (episode seed = --seed + generation)")
    top.set_ylabel("episode return (sum over agents)")
    top.legend(fontsize=8)
    top.grid(alpha=0.3)
    episodes = np.arange(len(rows))
    bottom.plot(
        episodes, [r["contacts"] for r in rows], "o", ms=4, color="tab:red", label="contacts"
    )
    bottom.plot(
        episodes, [r["cell_exits"] for r in rows], "x", ms=4, color="0.4", label="cell exits"
    )
    top_count = max(1, *(max(r["contacts"], r["cell_exits"]) for r in rows))
    bottom.set_xlim(-0.5, len(rows) - 0.5)
    bottom.set_ylim(-0.1 * top_count, top_count * 1.1)
    bottom.set_xlabel("episode (in training order)")
    bottom.set_ylabel("per episode")
    bottom.legend(fontsize=8)
    bottom.grid(alpha=0.3)
    bottom.set_title(
        f"{len(rows)} episodes: {sum(r['contacts'] for r in rows)} contacts, "
        f"{sum(r['cell_exits'] for r in rows)} cell exits",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m oavc.env.train", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--minutes", type=float, default=3.0, help="training budget (wall clock)")
    parser.add_argument("--out", type=Path, default=Path("out/train"))
    parser.add_argument("--scenario", default="paper_moving_target")
    parser.add_argument("--duration", type=float, default=6.0, help="episode length, s")
    parser.add_argument("--popsize", type=int, default=6)
    parser.add_argument("--sigma", type=float, default=0.5, help="CMA-ES initial step size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluate", type=int, default=3, help="held-out seeds flown at the end")
    args = parser.parse_args(argv)
    for name, value, low in (
        ("--minutes", args.minutes, 0.0), ("--duration", args.duration, 0.0),
        ("--sigma", args.sigma, 0.0),
    ):  # fmt: skip
        if not (math.isfinite(value) and value > low):
            parser.error(f"{name} must be a finite number > {low:g}, got {value}")
    if args.popsize < 2:
        parser.error(f"--popsize must be >= 2 (CMA-ES needs two candidates), got {args.popsize}")
    if args.evaluate < 0:
        parser.error(f"--evaluate must be >= 0, got {args.evaluate}")
    import cma

    from oavc.env import parallel_env

    args.out.mkdir(parents=True, exist_ok=True)
    interface = Interface()
    try:
        env = parallel_env(args.scenario, duration=args.duration)
    except InputError as error:  # a scenario that does not load: one line, exit 2
        parser.error(str(error))

    def policy_of(theta) -> Policy:
        return Policy.linear(INPUTS, np.asarray(theta), interface, scale=SCALE)

    n_parameters = 2 * len(SCALE) + 2
    es = cma.CMAEvolutionStrategy(
        np.zeros(n_parameters),
        args.sigma,
        {"popsize": args.popsize, "seed": args.seed + 1, "verbose": -9},
    )
    rows: list[dict] = []
    start = time.perf_counter()
    generation = 0
    with open(args.out / "episodes.csv", "w", newline="") as handle:
        writer = None
        while True:
            seed = args.seed + generation
            candidates = es.ask()
            results = [episode(env, policy_of(x), seed) for x in candidates]
            results.append(episode(env, policy_of(es.mean), seed))
            results.append(episode(env, policy_of(np.zeros(n_parameters)), seed))
            names = [*range(len(candidates)), "mean", "hover"]
            for name, result in zip(names, results, strict=True):
                row = {"generation": generation, "candidate": name}
                row |= result
                rows.append(row)
                if writer is None:
                    writer = csv.DictWriter(handle, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
            handle.flush()
            es.tell(candidates, [-r["return"] for r in results[: len(candidates)]])
            elapsed = time.perf_counter() - start
            returns = [r["return"] for r in results[: len(candidates)]]
            print(
                f"generation {generation:3d}  seed {seed:3d}  return mean {np.mean(returns):8.3f}  "
                f"best {max(returns):8.3f}  policy {results[-2]['return']:8.3f}  hover "
                f"{results[-1]['return']:8.3f}  contacts "
                f"{sum(r['contacts'] for r in results)}  {elapsed:6.1f} s",
                flush=True,
            )
            generation += 1
            if elapsed > 60.0 * args.minutes:
                break
    final = policy_of(es.mean)
    final.save(args.out / "policy.npz")
    # held-out seeds: the trained policy against hovering and against the paper's law (move to
    # the oavc centroid: the action centroid / step, clipped, which this linear policy can express)
    law = np.zeros(n_parameters)
    law[[0, 7]] = 1e3  # tanh(1e3 x) ~ sign: a saturating step towards the centroid
    held_out = range(1000, 1000 + args.evaluate)
    evaluation = {
        name: [episode(env, policy_of(theta), s) for s in held_out]
        for name, theta in (
            ("trained", es.mean),
            ("hover", np.zeros(n_parameters)),
            ("to_centroid", law),
        )
    }
    plot(rows, args.out / "learning_curve.png")
    means = [r for r in rows if r["candidate"] == "mean"]
    summary = {
        "scenario": args.scenario,
        "episode_duration": args.duration,
        "generations": generation,
        "episodes": len(rows),
        "contacts": sum(r["contacts"] for r in rows),
        "cell_exits": sum(r["cell_exits"] for r in rows),
        "min_obstacle_clearance": min(r["min_obstacle_clearance"] for r in rows),
        "min_agent_clearance": min(r["min_agent_clearance"] for r in rows),
        "policy_return_first": means[0]["return"],
        "policy_return_last": means[-1]["return"],
        "held_out_seeds": list(held_out),
        "held_out_return": {k: [r["return"] for r in v] for k, v in evaluation.items()},
        "held_out_contacts": {k: sum(r["contacts"] for r in v) for k, v in evaluation.items()},
        "wall_time": time.perf_counter() - start,
        "parameters": final.n_parameters,
        "inputs": list(INPUTS),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/policy.npz, learning_curve.png, episodes.csv, summary.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
