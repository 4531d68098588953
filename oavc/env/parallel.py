"""The PettingZoo ``ParallelEnv``: every pursuer an agent, its waypoint its action (issue 16).

One environment step is one planner period of the scenario (20 Hz in ``paper_moving_target``),
flown by the same loop as ``oavc run`` (:class:`oavc.loop.Simulation`, through its stepping API):

1. at a planner tick the ``oavc`` planner computes every agent's cell from the agent's own view
   (margins, views and link as in any run); the observations are built from that tick's planner
   input and cells (:func:`oavc.env.observation.observe`) and returned;
2. ``step(actions)`` turns each action ``a`` in [-1, 1]^2 into the point ``p + step a`` (p the
   agent's own position estimate) projected into its cell
   (:func:`oavc.env.observation.waypoints_from_actions`), hands those waypoints to the
   controller of the same tick (the MPC keeps every predicted position inside the cell) and flies
   to the next planner tick.

Reward of agent i over a step (README "Learning inside the safe cells"):
``share_i + capture_bonus [i captures the target for the first time] - contact_penalty x (i's
new contact events)``. ``H_i`` is agent i's term of the configuration cost H: the integral of
``||q - p_i||^2 phi(q)`` over i's plain Voronoi cell clipped to the arena, with the true
positions and the estimate the run's H uses, so the terms add up to H. ``share_i`` is
``(H(before) - H(after)) / n`` (``share = "equal"``, the default) or ``H_i(before) -
H_i(after)`` (``share = "own_cell"``); either way the shares add up to H's decrease. Truncation at the scenario's duration;
termination only with ``terminate_on_capture``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from oavc.density import cell_costs
from oavc.env.observation import Interface, listed, observe, waypoints_from_actions
from oavc.errors import ScenarioError
from oavc.geometry import cells as plain_cells
from oavc.loop import Simulation
from oavc.options import Field, StrictModel, validate
from oavc.planners.base import CentroidPlanner, PlannerInput, PlannerOutput
from oavc.recording import Frame
from oavc.scenario import Scenario, load_scenario, vary

SOURCE = "oavc.env.parallel_env"


class EnvOptions(StrictModel):
    """Options of :func:`oavc.env.parallel_env` (dotted keywords are scenario overrides)."""

    duration: float | None = Field(
        None, gt=0.0, le=1e6, description="episode length, s (default: the scenario's duration)"
    )
    seed: int | None = Field(
        None, ge=0, description="seed of the first reset without one (default: the scenario's)"
    )
    controller: str = Field(
        "mpc", description='"mpc" (default) or "direct" (the paper\'s law, without the MPC)'
    )
    max_halfplanes: int = Field(16, ge=1, le=256, description="K, cell edges observed")
    max_neighbours: int = Field(6, ge=0, le=256, description="M, neighbours observed")
    neighbour_range: float = Field(3.0, gt=0.0, le=1e6, description="neighbours observed within, m")
    step: float = Field(1.0, gt=0.0, le=1e3, description="action scale: a names p + step a, m")
    capture_bonus: float = Field(
        1.0, ge=0.0, le=1e6, description="reward for an agent's first capture of the target"
    )
    contact_penalty: float = Field(
        10.0, ge=0.0, le=1e6, description="reward subtracted per contact event of the agent"
    )
    terminate_on_capture: bool = Field(
        False, description="end the episode (terminations) at the first capture by any agent"
    )
    share: Literal["equal", "own_cell"] = Field(
        "equal",
        description='how H\'s decrease is shared: "equal" (each agent 1/n of it) or "own_cell" '
        "(the decrease of the agent's own term H_i)",
    )
    overrides: dict[str, Any] = Field(
        {}, description="dotted scenario keys and values (oavc.scenario.vary)"
    )


class _ObservingPlanner:
    """The ``oavc`` planner, keeping the last planner input and output for the observations.

    Its waypoints array is a copy (the centroids stay untouched when the environment writes the
    actions' waypoints into it through :meth:`oavc.loop.Simulation.set_waypoints`).
    """

    name = "oavc"
    obstacle_safe = True

    def __init__(self):
        self._cells = CentroidPlanner(name="oavc", kind="oavc", obstacle_safe=True)
        self.snapshot: PlannerInput | None = None
        self.output: PlannerOutput | None = None

    def plan(self, snapshot: PlannerInput) -> PlannerOutput:
        out = self._cells.plan(snapshot)
        out = PlannerOutput(out.cells, out.masses, out.centroids, out.centroids.copy())
        self.snapshot, self.output = snapshot, out
        return out


class _ContactCounter:
    """A recorder that counts each drone's contact events (truth: the plant's contact onsets)."""

    def __init__(self, n: int):
        self.counts = np.zeros(n, dtype=np.int64)

    def begin(self, info, obstacles, bounds, altitude) -> None:
        """Nothing to set up."""

    def frame(self, frame: Frame) -> None:
        """Frames are not kept."""

    def contact(self, event: dict[str, Any]) -> None:
        """One contact onset: +1 for every drone it involves."""
        for drone in event.get("drones", ()):
            self.counts[int(drone)] += 1

    def end(self, summary) -> None:
        """Nothing to close."""


def _scenario(scenario: str | Scenario) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    from oavc.paths import resolve_scenario

    return load_scenario(resolve_scenario(scenario))


class OavcParallelEnv(ParallelEnv):
    """The pursuers of a scenario as PettingZoo agents ``pursuer_0``, ``pursuer_1``, ...

    Parameters
    ----------
    scenario : str or Scenario
        A bundled scenario's name, a TOML file, or a loaded :class:`oavc.scenario.Scenario`.
    **options
        :class:`EnvOptions` (duration, seed, controller, max_halfplanes, max_neighbours,
        neighbour_range, step, capture_bonus, contact_penalty, terminate_on_capture,
        overrides); a keyword with a dot in it (passed as ``**{"agents.count": 4}``) is a
        scenario override too.

    Raises
    ------
    oavc.errors.ScenarioError
        ``oavc.env.parallel_env: KEY: message`` for a bad option; the scenario's own errors
        (a bad override is named by its dotted key); ``planner.phase: ...`` for a staggered
        planner (the environment steps at the common planner ticks).
    """

    metadata = {"name": "oavc_pursuers_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: str | Scenario = "paper_moving_target", **options):
        overrides = {key: options.pop(key) for key in list(options) if "." in key}
        self.options = validate(EnvOptions, options, source=SOURCE)
        base = _scenario(scenario)
        changes: dict[str, Any] = {**self.options.overrides, **overrides}
        if self.options.duration is not None:
            changes["duration"] = self.options.duration
        changes["controller.name"] = self.options.controller
        changes["planner.name"] = "oavc"
        if base.controller.name != self.options.controller:
            changes["controller.options"] = {}
        changes["planner.options"] = {}
        self.scenario = vary(base, changes, source=f"{base.source} ({SOURCE})")
        if self.scenario.planner.phase != "synchronous":
            raise ScenarioError(
                self.scenario.source,
                "planner.phase",
                'the environment steps at the common planner ticks: only "synchronous" is '
                "supported",
            )
        self.interface = Interface(
            max_halfplanes=self.options.max_halfplanes,
            max_neighbours=self.options.max_neighbours,
            neighbour_range=self.options.neighbour_range,
            step=self.options.step,
        )
        self.n = len(self.scenario.layout().agents)
        self.possible_agents = [f"pursuer_{i}" for i in range(self.n)]
        self.agents: list[str] = []
        self._next_seed = self.scenario.seed if self.options.seed is None else self.options.seed
        self.simulation: Simulation | None = None
        self.result = None  # the last finished episode's oavc.loop.RunResult
        self.episode_seed: int | None = None
        self._observation_space = self._make_observation_space()
        self._action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    # ----------------------------------------------------------------- spaces
    def _make_observation_space(self) -> spaces.Dict:
        boxes = {}
        for key, shape in self.interface.shapes().items():
            if key.endswith("mask"):
                low, high = 0.0, 1.0
            elif key == "cell_normals":
                low, high = -1.0, 1.0
            else:
                low, high = -np.inf, np.inf
            boxes[key] = spaces.Box(low, high, shape=shape, dtype=np.float32)
        return spaces.Dict(boxes)

    def observation_space(self, agent: str) -> spaces.Dict:
        """The same :class:`gymnasium.spaces.Dict` for every agent (see the module)."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (2,))``: the waypoint offset over ``step``."""
        return self._action_space

    # ----------------------------------------------------------------- episodes
    def reset(self, seed: int | None = None, options: Mapping | None = None):
        """Start an episode: the scenario flown with ``seed`` (its obstacles, starts, noise).

        Without a seed: the previous episode's seed plus one (the first: ``options.seed`` or the
        scenario's). ``options`` is accepted for the Gymnasium signature and not used.

        Returns
        -------
        observations, infos : dict of agent to dict
        """
        if self.simulation is not None and self.result is None:
            self.simulation.finish()
        episode_seed = self._next_seed if seed is None else int(seed)
        self._next_seed = episode_seed + 1
        self.episode_seed = episode_seed
        scenario = vary(self.scenario, {"seed": episode_seed}, source=self.scenario.source)
        self._planner = _ObservingPlanner()
        self._counter = _ContactCounter(self.n)
        self.simulation = Simulation(scenario, planner=self._planner)
        self.simulation.start(self._counter)
        self.result = None
        self.agents = self.possible_agents[:]
        self._observations: dict[str, dict[str, np.ndarray]] = {}
        self._captured = np.zeros(self.n, dtype=bool)
        self._contacts = np.zeros(self.n, dtype=np.int64)
        self.simulation.advance_to_plan()  # the tick at t = 0 always exists
        self._refresh_observations()
        self._shares = self._cost_shares()
        return dict(self._observations), self._infos()

    def step(self, actions: Mapping[str, np.ndarray]):
        """Fly one planner period with the agents' waypoints; see the module for the reward.

        A live agent missing from ``actions`` is sent to its own position (it holds).

        Returns
        -------
        observations, rewards, terminations, truncations, infos : dict of agent to value
        """
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        sim, planner = self.simulation, self._planner
        if planner.snapshot is not None:  # None: the link held every agent at this tick
            agents = listed(planner.snapshot)
            chosen = np.zeros((len(agents), 2))
            for row, i in enumerate(agents):
                action = actions.get(self.possible_agents[i])
                if action is not None:
                    chosen[row] = np.asarray(action, dtype=float).reshape(2)
            waypoints = waypoints_from_actions(
                planner.snapshot, planner.output, chosen, self.interface
            )
            sim.set_waypoints(waypoints, agents)
        planner.snapshot = planner.output = None  # set again if the next tick plans anyone
        more = sim.advance_to_plan()
        if more:
            self._refresh_observations()
        shares = self._cost_shares()
        rewards = self._shares - shares
        if self.options.share == "equal":
            rewards = np.full(self.n, rewards.sum() / self.n)
        self._shares = shares
        captured = self._capturing() & ~self._captured
        self._captured |= captured
        new_contacts = self._counter.counts - self._contacts
        self._contacts = self._counter.counts.copy()
        opts = self.options
        rewards = rewards + opts.capture_bonus * captured - opts.contact_penalty * new_contacts
        terminate = opts.terminate_on_capture and bool(self._captured.any())
        truncate = not more and not terminate
        live = self.agents
        observations = {agent: self._observations[agent] for agent in live}
        reward = {agent: float(rewards[self._index(agent)]) for agent in live}
        terminations = dict.fromkeys(live, terminate)
        truncations = dict.fromkeys(live, truncate)
        infos = self._infos()
        if terminate or truncate:
            self.result = sim.finish()
            self.agents = []
        return observations, reward, terminations, truncations, infos

    def render(self) -> None:
        """Nothing to draw here: record with ``oavc run`` (Rerun) instead."""
        return None

    def close(self) -> None:
        """End a running episode."""
        if self.simulation is not None and self.result is None:
            self.result = self.simulation.finish()
        self.agents = []

    # ----------------------------------------------------------------- internals
    @staticmethod
    def _index(agent: str) -> int:
        return int(agent.rsplit("_", 1)[1])

    def _refresh_observations(self) -> None:
        """The observations of the agents planned at the pending tick (a held agent keeps its
        last one)."""
        planner = self._planner
        if planner.snapshot is None:  # nobody planned at this tick: the last observations stand
            return
        obs = observe(planner.snapshot, planner.output, self.interface)
        for row, i in enumerate(listed(planner.snapshot)):
            self._observations[self.possible_agents[i]] = {k: v[row] for k, v in obs.items()}

    def _cost_shares(self) -> np.ndarray:
        """Each agent's term of H: true positions, the estimate the run's H uses (m^2)."""
        sim = self.simulation
        xy = sim.truth.position[:, :2]
        mean, cov = sim.estimator.estimate()
        voronoi = plain_cells(xy, np.zeros((0, 3)), sim.bounds, kind="voronoi")
        return cell_costs(voronoi, xy, mean, cov)

    def _capturing(self) -> np.ndarray:
        sim = self.simulation
        gap = np.hypot(*(sim.truth.position[:, :2] - sim.target_xy).T)
        return gap <= self.scenario.target.capture_radius

    def _infos(self) -> dict[str, dict[str, Any]]:
        t = self.simulation.now
        return {
            agent: {
                "contacts": int(self._contacts[self._index(agent)]),
                "cost_share": float(self._shares[self._index(agent)]),
                "captured": bool(self._captured[self._index(agent)]),
                "time": t,
                "seed": self.episode_seed,
            }
            for agent in self.agents
        }
