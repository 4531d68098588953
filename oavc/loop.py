"""The closed loop: one scenario flown in MuJoCo, tick by tick (DESIGN "One tick").

sense -> estimate -> plan (cells, centroids, waypoints) -> MPC inside each cell -> flight controller
-> mj_step -> contacts and metrics -> record. Every rate is an integer divisor of the physics rate
(the scenario loader rejects others), so a tick is a step counter modulo a ratio.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from oavc.controllers import registry as controller_registry
from oavc.controllers.base import ControllerContext, NeighbourViews
from oavc.controllers.flight import TRACKING_MARGIN, FlightController
from oavc.density import configuration_cost
from oavc.errors import ScenarioError
from oavc.estimation import TargetEstimator, measure
from oavc.faults.base import Context as HookContext
from oavc.faults.hooks import Hooks
from oavc.faults.wind import DRAG_COEFFICIENTS
from oavc.geometry import compute_cells, into_free_space
from oavc.layout import START_TOLERANCE, Layout
from oavc.link import Link, LinkModel, view_conflicts
from oavc.margin import derived_terms, wind_term
from oavc.metrics import StepMetrics, time_to_capture
from oavc.onboard import OnboardEstimator, finite_estimate
from oavc.overlap import overlapping_pairs
from oavc.planners import registry as planner_registry
from oavc.planners.base import PlannerInput, PlannerOutput, merge_outputs
from oavc.plant import Plant
from oavc.recording import Frame, NullRecorder, Recorder
from oavc.runlog import CellSnapshot, RunLog
from oavc.scenario import Scenario
from oavc.seeding import scenario_rng
from oavc.summary import Margins, RunStatus, RunSummary
from oavc.target import make_target
from oavc.validation import pad_halfplanes
from oavc.world import build_world

# Rows of the MPC's cell constraint. A cell with more edges is not given to the MPC (the agent
# keeps its previous plan; summary.json halfplane_overflows): open cells have ~5 edges, but one
# beside a wall of overlapping cylinders has one per cylinder it sees, and one inside a ring of
# them more (16 rows overflowed in 3,816 agent-ticks of the campaign's walls and 2,469 of its
# rings, each a fallback and a cell exit; 32 still 1,389 in rings; 48 and 64: none). The MPC hands
# the solver only each cell's own rows, so unused rows cost nothing there (padding rows, 0 x <= 1,
# never bind: a run without an overflowing cell is byte-identical with 16 or 64 rows).
MAX_HALFPLANES = 64
N_SNAPSHOTS = 4  # cells kept for Fig. 3


@dataclass
class RunResult:
    """Everything a run produced.

    Attributes
    ----------
    summary : RunSummary
        The run's evidence (``summary.json`` is ``summary.to_json()``).
    trajectory : dict of str to np.ndarray
        The arrays of ``trajectory.npz``.
    snapshots : list of CellSnapshot
        The cells at ``N_SNAPSHOTS`` planner ticks from start to end.
    """

    summary: RunSummary
    trajectory: dict[str, np.ndarray]
    snapshots: list[CellSnapshot] = field(default_factory=list)

    @property
    def status(self) -> RunStatus:
        """How the run ended."""
        return self.summary.status


def run(
    scenario: Scenario,
    *,
    recorder: Recorder | None = None,
    progress: bool = False,
) -> RunResult:
    """Fly ``scenario`` in MuJoCo and return its summary and trajectory.

    A ``KeyboardInterrupt`` (SIGINT, or SIGTERM turned into one by the CLI) ends the run early with
    status ``"interrupted"``; an exception inside a stage (a planner plug-in that raises, say) ends
    it with status ``"error"`` and the message in ``summary.error``. Either way the result
    covers everything up to the stop.

    Raises
    ------
    InputError
        If the planner is unknown or an agent starts without a free cell (too close to an obstacle,
        another agent or the arena edge for the safety margin).
    """
    return prepare(scenario).fly(recorder or NullRecorder(), progress=progress)


def prepare(scenario: Scenario) -> Simulation:
    """Build and check everything a run needs, without flying it (see :func:`run`).

    All input checks happen here, so a caller can validate before it opens any output.
    """
    return Simulation(scenario)


class Simulation:
    """One run, set up and checked (:func:`prepare`); ``fly`` is the tick loop."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.planner = planner_registry.make(
            scenario.planner.name, scenario.planner.options, source=scenario.source
        )
        arena = scenario.arena
        self.bounds = tuple(float(v) for v in arena.bounds)
        self._build_plant(scenario.layout())
        params = self.plant.params
        self.n = self.plant.n_drones
        ctrl = scenario.controller
        context = ControllerContext(
            n_agents=int(self.n),
            max_speed=scenario.agents.max_speed,
            max_accel=min(scenario.agents.max_accel, _accel_limit(params)),
            n_halfplanes=MAX_HALFPLANES,
            period=1.0 / ctrl.rate,
        )
        self.controller = controller_registry.make(
            ctrl.name, ctrl.options, context, source=scenario.source
        )
        tracking = scenario.physics.tracking_margin
        self.margins = Margins(
            radius=params.collision_radius,
            tracking=TRACKING_MARGIN if tracking is None else tracking,
            discretisation=self.controller.discretisation_margin,
        )
        self.metrics = StepMetrics(self.obstacles, self.margins.radius, self.plant.n_drones)
        self.flight = FlightController(params, self.n, arena.altitude, timestep=self.plant.timestep)
        self.onboard = OnboardEstimator(
            scenario.localization,
            self.n,
            self.plant.timestep,
            scenario_rng(scenario.seed, "localization"),
        )
        self.link_model = LinkModel.from_config(scenario.communication)
        self.margins = self._knowledge_margins(self.margins)
        # random starts keep at least r_s (so whether a run starts never depends on the seed);
        # the margin needs the vehicle, so a raised clearance means building the plant again
        layout = scenario.layout(clearance=self.margins.total + START_TOLERANCE)
        if layout is not self.layout:
            self._build_plant(layout)
        self._check_starts()
        self.wants_views = bool(getattr(self.controller, "wants_views", False))
        if self.wants_views:
            self._rebuild_controller(context)
        self.estimator = TargetEstimator.from_scenario(scenario)
        self.target = make_target(scenario.target, self.bounds)
        self.rng_sensing = scenario_rng(scenario.seed, "sensing")
        self.rng_target = scenario_rng(scenario.seed, "target")
        dt = self.plant.timestep
        self.dt = dt
        self.every_sense = _ratio(scenario.sensing.rate, dt)
        self.every_plan = _ratio(scenario.planner.rate, dt)
        staggered = scenario.planner.phase == "staggered"
        # agent i plans at the steps where (step - offset_i) % every_plan == 0 (and at step 0)
        self.plan_offsets = (np.arange(self.n) * self.every_plan) // self.n * staggered
        self.every_broadcast = None if self.link_model.ideal else _ratio(self.link_model.rate, dt)
        self.every_mpc = _ratio(ctrl.rate, dt)
        self.every_record = _ratio(scenario.physics.record_rate, dt)
        self.n_steps = int(round(scenario.duration / dt))

    def _build_plant(self, layout: Layout) -> None:
        """The MuJoCo world of ``layout``, its plant and the fault hooks attached to it."""
        sc = self.scenario
        self.layout = layout
        self.obstacles = layout.obstacles
        self.world = build_world(
            self.bounds,
            sc.arena.altitude,
            self.obstacles,
            layout.agents,
            layout.target,
            timestep=sc.physics.timestep,
        )
        self.plant = Plant(self.world)
        self.hooks = Hooks.from_scenario(
            sc, HookContext(n_drones=self.plant.n_drones, timestep=self.plant.timestep)
        )
        self.hooks.attach(self.plant)

    def _rebuild_controller(self, context: ControllerContext) -> None:
        """A controller that declares ``wants_views`` built again with the world in its context
        (obstacles, arena, the margins just derived); its discretisation margin, part of them,
        must not change."""
        sc = self.scenario
        world = replace(
            context,
            obstacles=np.asarray(self.obstacles, dtype=float).reshape(-1, 3),
            bounds=self.bounds,
            agent_margin=float(self.margins.total),
            obstacle_margin=float(self.margins.obstacle_total),
        )
        margin = self.controller.discretisation_margin
        self.controller = controller_registry.make(
            sc.controller.name, sc.controller.options, world, source=sc.source
        )
        if self.controller.discretisation_margin != margin:
            raise ScenarioError(
                sc.source,
                "controller.name",
                f"controller {sc.controller.name!r} changed its discretisation margin when "
                "built with the world",
            )

    def _views(self, t: float) -> NeighbourViews:
        """Every agent's view of everyone now (the diagonal: its own estimate): over a link, the
        last broadcasts dead-reckoned to t; with the ideal link, the current estimates."""
        own_p, own_v = self.state.position[:, :2], self.state.velocity[:, :2]
        if self.link is None:
            shape = (self.n, self.n, 2)
            return NeighbourViews(np.broadcast_to(own_p, shape), np.broadcast_to(own_v, shape))
        position, velocity = self.link.predicted(t), self.link.velocities.copy()
        position[self._everyone, self._everyone] = own_p
        velocity[self._everyone, self._everyone] = own_v
        return NeighbourViews(position, velocity)

    def _check_starts(self) -> None:
        """Every agent must start with a non-empty cell at the safety margin r_s."""
        cells = compute_cells(
            self.layout.agents,
            self.obstacles,
            self.bounds,
            kind="oavc",
            agent_radius=self.margins.obstacle_total,
            neighbour_radius=self.margins.total,
        )
        key = "agents.positions" if self.scenario.agents.positions is not None else "agents.count"
        for i in np.flatnonzero(cells.empty):
            x, y = self.layout.agents[i]
            raise ScenarioError(
                self.scenario.source,
                f"{key}[{i}]" if key == "agents.positions" else key,
                f"agent {i} at ({x:.3f}, {y:.3f}) has no free cell at the safety margin "
                f"r_s = {self.margins.total:.3f} m (too close to an obstacle, another agent or "
                "the arena edge)",
            )

    def _knowledge_margins(self, nominal: Margins) -> Margins:
        """The cell margin of ``[safety] margin`` (README "Safety argument under imperfect
        knowledge"): the nominal one, or it plus the localization, communication and wind terms
        (the wind's from its stated speed bound, ``[disturbances.wind]``)."""
        sc = self.scenario
        if sc.safety.margin == "nominal":
            return nominal
        simultaneous = self.link_model.ideal and sc.planner.phase == "synchronous"
        air = sc.disturbances.wind
        wind = 0.0
        if air is not None and air.speed_bound() > 0:
            wind = wind_term(
                speed_bound=air.speed_bound(),
                drag_coefficient=float(DRAG_COEFFICIENTS[0]),
                mass=float(self.plant.params.mass),
                position_gain=self.flight.gains.kp_xy,
            )
        terms = derived_terms(
            position_bound=self.onboard.position_bound,
            tracking=nominal.tracking,
            discretisation=nominal.discretisation,
            max_speed=sc.agents.max_speed,
            age_bound=self.link_model.age_bound,
            plan_period=1.0 / sc.planner.rate,
            simultaneous=simultaneous,
            wind=wind,
        )
        return replace(
            nominal,
            localization=terms.localization,
            communication=terms.communication,
            wind=terms.wind,
        )

    def _reset_link(self) -> None:
        """The link's copies in flight and views (None for the ideal link), no agent held."""
        self.held = np.zeros(self.n, dtype=bool)  # agents keeping their previous plan
        self.stale_holds = 0
        self.view_conflicts = 0
        self.link = None
        if not self.link_model.ideal:
            self.link = Link(
                self.link_model,
                self.state.position[:, :2],
                scenario_rng(self.scenario.seed, "link"),
                # no message hooks: no stage to pass (the link then applies the due copies
                # chunk by chunk, without joining them into one batch first)
                on_delivery=self.hooks.message if self.hooks._message else None,
            )

    def _planning(self, step: int) -> np.ndarray | None:
        """The agents whose planner ticks at ``step`` (every agent at step 0), or None."""
        if not self.plan_offsets.any() or step == 0:
            return self._everyone if step % self.every_plan == 0 else None
        due = np.flatnonzero((step - self.plan_offsets) % self.every_plan == 0)
        return due if due.size else None

    # ------------------------------------------------------------------ the tick loop
    def fly(self, recorder: Recorder, *, progress: bool = False) -> RunResult:
        """Fly the run once, reporting to ``recorder``; see :func:`run`."""
        sc = self.scenario
        self.recorder = recorder
        self.log = RunLog(self.n_steps)
        self._reset_tick_state()
        recorder.begin(
            {
                "scenario": sc.name,
                "seed": sc.seed,
                "planner": self.planner.name,
                "controller": sc.controller.name,
                "scenario_text": sc.text,
            },
            self.obstacles,
            self.bounds,
            sc.arena.altitude,
        )
        bar = _progress_bar(self.n_steps, self.dt, enabled=progress)
        status, error, step = RunStatus.OK, None, 0
        wall0 = time.perf_counter()
        try:
            self._check_estimate(0.0)
            for step in range(self.n_steps):
                self._tick(step)
                if bar is not None and step % self.every_plan == 0:
                    bar.update(self.every_plan * self.dt)
                    bar.set_postfix(contacts=self.log.n_contacts, refresh=False)
            step = self.n_steps
        except KeyboardInterrupt:
            status = RunStatus.INTERRUPTED
        except Exception as exc:  # a failing stage ends the run; what came before is kept
            status, error = RunStatus.ERROR, f"{type(exc).__name__}: {exc}"
        except BaseException:
            recorder.end(None)
            raise
        finally:
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - wall0
        if status is RunStatus.OK and self.log.n_contacts:
            status = RunStatus.COLLISION
        summary = self._summary(status, step * self.dt, wall, error)
        recorder.end(summary.to_json())
        return RunResult(
            summary=summary, trajectory=self._trajectory(), snapshots=self.log.snapshots
        )

    def _reset_tick_state(self) -> None:
        """What the stages hand each other between ticks."""
        n = self.n
        # the simulator's truth (metrics, contacts, recording, the target's view of the drones)
        # and the on-board estimate (flight controller, MPC, own cell) are kept apart
        self.truth = self.plant.state()
        self.state = self.hooks.own_state(0.0, self.onboard.reset(self.truth))
        self.target_xy = np.array(self.layout.target, dtype=float)
        self.plan_out: PlannerOutput | None = None
        self.A = np.zeros((n, MAX_HALFPLANES, 2))  # the cells as padded half-planes
        self.b = np.ones((n, MAX_HALFPLANES))
        self.reference_plan = None  # what the flight controller tracks (MPC plans)
        self.outside = np.zeros(n, dtype=bool)  # agents outside their cell (for exit onsets)
        self._allowance = float(self.margins.allowance)
        self._everyone = np.arange(n)
        self._reset_link()
        self.fresh: dict = {}  # what changed since the last recorded frame
        # wall time per stage: flight = references + flight controller + command, physics =
        # mj_step + reading the state, estimate = on-board estimator + own-state hooks
        self.timers = dict.fromkeys(
            ("plan", "mpc", "flight", "physics", "estimate", "metrics"), 0.0
        )
        plan_steps = np.arange(0, self.n_steps, self.every_plan)
        wanted = np.linspace(0, plan_steps[-1], N_SNAPSHOTS)
        self.snapshot_steps = set(plan_steps[np.searchsorted(plan_steps, wanted)].tolist())

    def _tick(self, step: int) -> None:
        """One physics step, with every stage whose rate falls on it (DESIGN "One tick")."""
        t = step * self.dt
        if step % self.every_sense == 0:
            self._sense(step)
        if self.every_broadcast is not None and step % self.every_broadcast == 0:
            # each agent's own estimates, position and velocity
            self.link.broadcast(t, self.state.position[:, :2], self.state.velocity[:, :2])
        planning = self._planning(step)
        if planning is not None:
            self._plan(step, t, planning)
        if step % self.every_mpc == 0:
            self._solve_mpc(t)
        self._fly_step(t)
        self._observe(step, t)

    def _sense(self, step: int) -> None:
        """Noisy target measurements (after the measurement hooks), Kalman predict and update."""
        if step:
            self.estimator.predict(self.every_sense * self.dt)
        z = measure(self.target_xy, self.n, self.scenario.sensing.noise_std, self.rng_sensing)
        z, valid = self.hooks.measurement(step * self.dt, z)
        self.estimator.update(z, valid)
        self.fresh["measurements"] = z if valid is None else z[valid]

    def _plan(self, step: int, t: float, agents: np.ndarray) -> None:
        """Move the target (at the common planner ticks), then cells, centroids and waypoints
        of ``agents``, each from its own view; H.

        With the ideal link every agent sees the current estimates (one batched pass); over a
        link each agent's cell comes from its own view (own estimate, neighbours' last
        broadcasts). An agent whose information on some neighbour is older than the margin's
        age bound keeps its previous cell and plan (``stale_holds``).
        """
        c0 = time.perf_counter()
        common = step % self.every_plan == 0
        xy = self._into_arena(self.state.position[:, :2])  # the agents' own estimates
        true_xy = self.truth.position[:, :2]  # the target evades the drones themselves
        if common:
            self.target_xy = self.target.step(
                self.target_xy, true_xy, self.every_plan * self.dt, self.rng_target
            )
            self.plant.set_target(self.target_xy)
        views = None
        if self.link is not None:
            self.link.deliver(t)
            if self.plan_out is not None:  # the first plan has everyone's start positions
                stale = self.link.stale(t, agents)
                self.held[agents[stale]] = True
                self.stale_holds += int(stale.sum())
                agents = agents[~stale]
            views = self._into_arena(self.link.predicted(t))  # dead reckoning from the stamps
            views[self._everyone, self._everyone] = xy
            self.view_conflicts += self._conflicts(views, agents)
        self.held[agents] = False
        if agents.size:
            self._plan_agents(agents, xy, views)
        if common:
            mean, cov = self.estimator.estimate()
            self.log.cost(t, configuration_cost(true_xy, self.bounds, mean, cov))
        self.timers["plan"] += time.perf_counter() - c0
        if step in self.snapshot_steps:
            mean, _ = self.estimator.estimate()
            self.log.snapshot(t, true_xy, self.target_xy, mean, self.plan_out)

    def _into_arena(self, points: np.ndarray) -> np.ndarray:
        """``points`` (..., 2) moved into the free space of the cells (a copy).

        Into the arena shrunk by the obstacle margin and, for an obstacle-safe planner, out of
        every obstacle inflated by it (radially, to its boundary; repeated, for overlapping ones).
        A drone a tracking error outside that space would get an empty cell (geometry gives a
        point outside it none); planned from the nearest point inside, it keeps a cell it can
        return to. The move is at most the drone's excursion, within the allowance unless a cell
        exit is counted. Every position a drone plans from goes through here, so every view of
        one drone agrees.
        """
        return into_free_space(
            points,
            self.obstacles,
            self.bounds,
            self.margins.obstacle_total + 1e-9,
            around_obstacles=self.planner.obstacle_safe,
        )

    def _conflicts(self, views: np.ndarray, agents: np.ndarray) -> int:
        """Agents of ``agents`` whose own view puts a neighbour within 2 x the bisector margin."""
        return view_conflicts(views, agents, 2.0 * self.margins.total)

    def _plan_agents(self, agents: np.ndarray, xy: np.ndarray, views: np.ndarray | None) -> None:
        """The planner for ``agents``; their rows of the cells handed to the controller."""
        means, covs = self.estimator.densities()
        everyone = agents.size == self.n
        out = self.planner.plan(
            PlannerInput(
                positions=xy.copy(),
                obstacles=self.obstacles,
                bounds=self.bounds,
                means=means,
                covariances=covs,
                agent_radius=self.margins.obstacle_total,
                sensing_radius=self.scenario.sensing.range,
                neighbour_radius=self.margins.total,
                agents=None if everyone else agents,
                views=views,
            )
        )
        self.plan_out = out if everyone else merge_outputs(self.plan_out, agents, out)
        halfplanes = self.plan_out.cells.halfplanes
        self.A, self.b, too_many = pad_halfplanes(
            [A for A, _ in halfplanes], [b for _, b in halfplanes], MAX_HALFPLANES
        )
        self.log.halfplane_overflows += int(too_many[agents].sum())
        self.fresh["cells"] = self.plan_out

    def _solve_mpc(self, t: float) -> None:
        """The controller for all agents (the MPC in each cell, the direct law, a plug-in)."""
        c0 = time.perf_counter()
        extra = {"views": self._views(t)} if self.wants_views else {}
        mpc_step = self.hooks.solve(
            t,
            lambda active: self.controller.solve(
                t,
                self.state.position[:, :2],
                self.state.velocity[:, :2],
                self.A,
                self.b,
                self.plan_out.waypoints,
                active=active,
                **extra,
            ),
            ~self.plan_out.cells.empty & ~self.held,  # a held agent keeps its previous plan
        )
        self.reference_plan = mpc_step.plan
        self.fresh["paths"] = mpc_step.plan.position
        self.log.mpc(mpc_step)
        self.timers["mpc"] += time.perf_counter() - c0

    def _fly_step(self, t: float) -> None:
        """Flight controller for all drones on the plans' references, then one mj_step.

        The command and physics hooks (thrust noise, wind, ...) act inside ``plant.step``.
        """
        c0 = time.perf_counter()
        p_ref, v_ref, a_ref = self.reference_plan.reference(t)
        self.plant.command(self.flight(self.state, p_ref, v_ref, a_ref))
        c1 = time.perf_counter()
        self.plant.step()
        self.truth = self.plant.state()
        c2 = time.perf_counter()
        self.state = self.hooks.own_state(
            t + self.dt, self.onboard.step(t + self.dt, self.truth, self.plant)
        )
        self._check_estimate(t + self.dt)
        timers = self.timers
        timers["flight"] += c1 - c0
        timers["physics"] += c2 - c1
        timers["estimate"] += time.perf_counter() - c2

    def _check_estimate(self, t: float) -> None:
        """Stop at a non-finite own-state estimate where it enters, before anything flies on it.

        Raises
        ------
        FloatingPointError
            Naming the first drone whose position or velocity estimate is not finite and the
            time (the run then ends with status ``error`` and this message).
        """
        if finite_estimate(self.state):
            return
        position, velocity = self.state.position, self.state.velocity
        bad = ~(np.isfinite(position).all(axis=1) & np.isfinite(velocity).all(axis=1))
        raise FloatingPointError(
            f"drone {int(np.argmax(bad))}'s own-state estimate is not finite at t = {t:.3f} s "
            "(position or velocity NaN or infinite); the run was stopped before flying on it"
        )

    def _observe(self, step: int, t: float) -> None:
        """Clearances, cell exits, tracking error, contacts; the recording frame when due."""
        c0 = time.perf_counter()
        log = self.log
        # the true position against the cell the controller was given (self.A, self.b); an agent
        # given no cell (empty, or overflowing) is outside it; an exit counts at its onset
        # (self.outside, which agents are outside, is updated in place by the same call)
        figures = self.metrics(
            self.truth.position, self.target_xy, self.A, self.b, self._allowance, self.outside
        )
        log.cell_exits += figures.exit_onsets
        log.step(step, figures)
        if step % self.every_plan == 0:  # the cells handed out at this planner tick
            pairs = overlapping_pairs(self.plan_out.cells.vertices)
            log.cell_overlaps += len(pairs)
            log.last_cell_overlaps = len(pairs)
            self.fresh["overlaps"] = pairs
        if self.plant.in_contact():
            for event in log.contacts(self.plant.new_contacts()):
                self.recorder.contact(event.to_json())
        if step % self.every_record == 0:
            self._record(t + self.dt)
            self.fresh = {}
        self.timers["metrics"] += time.perf_counter() - c0

    def _record(self, t: float) -> None:
        """Sample the trajectory and hand the recorder a frame."""
        state, log, fresh = self.truth, self.log, self.fresh
        mean, cov = self.estimator.estimate()
        log.sample(t, state.position, self.target_xy, mean)
        plan_out = fresh.get("cells")
        self.recorder.frame(
            Frame(
                time=t,
                positions=state.position,
                quaternions=state.quaternion,
                target=self.target_xy.copy(),
                estimate_mean=mean,
                estimate_cov=cov,
                measurements=fresh.get("measurements"),
                cells=None if plan_out is None else plan_out.cells.vertices,
                centroids=None if plan_out is None else plan_out.centroids,
                waypoints=None if plan_out is None else plan_out.waypoints,
                predicted_paths=fresh.get("paths"),
                overlaps=fresh.get("overlaps"),
                scalars={
                    "cost": log.cost_values[-1] if log.cost_values else float("nan"),
                    "min_obstacle_clearance": log.last_obstacle_clearance,
                    "min_agent_clearance": log.last_agent_clearance,
                    "tracking_error": float(log.track[log.n_logged - 1]),
                    "mpc_solve_time": log.last_solve_time,
                    "mpc_fallbacks": float(log.fallbacks),
                    "cell_overlaps": float(log.last_cell_overlaps),
                },
            )
        )

    def _trajectory(self) -> dict[str, np.ndarray]:
        return self.log.trajectory(self.n) | {
            "obstacles": np.asarray(self.obstacles, dtype=float).reshape(-1, 3),
            "bounds": np.asarray(self.bounds, dtype=float),
            "agent_radius": np.asarray(self.margins.radius),
            "safety_radius": np.asarray(self.margins.total),
        }

    def _summary(
        self, status: RunStatus, sim_time: float, wall: float, error: str | None
    ) -> RunSummary:
        sc, log = self.scenario, self.log
        return RunSummary(
            scenario=sc.name,
            seed=sc.seed,
            planner=self.planner.name,
            controller=sc.controller.name,
            duration=sim_time,
            wall_time=wall,
            real_time_factor=sim_time / wall if wall > 0 else float("inf"),
            status=status,
            contacts=log.n_contacts,
            contacts_by_kind=log.contacts_by_kind,
            contact_events=tuple(log.contact_events),
            min_obstacle_clearance=log.min_obstacle_clearance,
            min_agent_clearance=log.min_agent_clearance,
            cell_exits=log.cell_exits,
            max_cell_excursion=log.max_excursion,
            mpc_fallbacks=log.fallbacks,
            mpc_solves=log.solves,
            halfplane_overflows=log.halfplane_overflows,
            mean_tracking_error=log.mean_tracking_error,
            final_cost=log.cost_values[-1] if log.cost_values else None,
            agent_radius=self.margins.radius,
            safety_margin=self.margins,
            n_agents=self.n,
            n_obstacles=int(len(self.obstacles)),
            time_per_stage=dict(self.timers),
            error=error,
            cell_overlaps=log.cell_overlaps,
            stale_holds=self.stale_holds,
            view_conflicts=self.view_conflicts,
            capture_radius=sc.target.capture_radius,
            time_to_capture=time_to_capture(
                log.track[: log.n_logged], self.dt, sc.target.capture_radius
            ),
            cost_integral=_integral(log.cost_times, log.cost_values),
        )


def _integral(times: list[float], values: list[float]) -> float | None:
    """Trapezoidal time integral of ``values`` at ``times``; None with fewer than two samples."""
    if len(times) < 2:
        return None
    t, v = np.asarray(times, dtype=float), np.asarray(values, dtype=float)
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))


def _ratio(rate: float, dt: float) -> int:
    return max(1, int(round(1.0 / (rate * dt))))


def _accel_limit(params) -> float:
    """Horizontal acceleration the vehicle can hold at altitude with a 25 degree tilt limit, m/s^2."""
    from oavc.controllers.mpc_model import limits_from_vehicle

    return limits_from_vehicle(params.thrust_max, params.mass, params.gravity, np.deg2rad(25.0))


def _progress_bar(n_steps: int, dt: float, *, enabled: bool):
    """A bar on a terminal, a few plain lines on any other stderr (see :mod:`oavc.progress`)."""
    if not enabled or n_steps * dt < 5.0:
        return None
    from oavc.progress import progress

    return progress(
        round(n_steps * dt, 3),
        unit="sim s",
        desc="oavc run",
        leave=False,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim s "
        "[{elapsed}<{remaining}{postfix}]",
    )
