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
from oavc.controllers.flight import (
    TRACKING_MARGIN,
    FleetFlightController,
    FlightController,
    scaled_tracking_margin,
)
from oavc.density import configuration_cost
from oavc.errors import ScenarioError, caused_by_interrupt, raise_lost_interrupt
from oavc.estimation import TargetEstimator, measure
from oavc.fastpath import (
    CONTACT,
    DIVERGED,
    FLIGHT_NOT_FINITE,
    FLY_FAILED,
    OWN_FAILED,
    REFERENCE_EARLY,
    FastPath,
)
from oavc.faults.base import Context as HookContext
from oavc.faults.hooks import Hooks
from oavc.faults.wind import DRAG_COEFFICIENTS
from oavc.fusion import fuse_sources, predict
from oavc.geometry import compute_cells, into_free_space
from oavc.layout import START_TOLERANCE, Layout
from oavc.link import Link, LinkModel, distinct_columns, view_conflicts
from oavc.margin import derived_terms, wind_term
from oavc.metrics import StepMetrics, time_to_capture
from oavc.occlusion import target_visibility
from oavc.onboard import OnboardEstimator, finite_estimate
from oavc.overlap import overlapping_pairs
from oavc.planners import registry as planner_registry
from oavc.planners.base import Planner, PlannerInput, PlannerOutput, merge_outputs
from oavc.plant import PhysicsDiverged, Plant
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
# "fused": broadcast estimates kept at most this long (s): a view older than it carries none, so
# a neighbour never heard again (a dead radio) does not make the store grow for the whole run
FUSION_HORIZON = 60.0
DISTINCT_VIEWS_FROM = 20  # agents from which the views are moved per distinct point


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
    """One run, set up and checked (:func:`prepare`); ``fly`` is the tick loop.

    ``fly`` is :meth:`start`, the ticks, :meth:`finish`. The same steps are public for callers
    that drive the run themselves (the learning environment, :mod:`oavc.env`):
    :meth:`start`, then :meth:`advance_to_plan` (to the next common planner tick, stopping between
    its plan and its controller, where :meth:`set_waypoints` may replace the plan's waypoints)
    or :meth:`step_ticks`, then :meth:`finish`. Stages that raise propagate to that caller.

    Parameters
    ----------
    scenario : Scenario
        The run.
    planner : Planner, optional
        Used instead of the planner the scenario names (default: that one, from the registry).
    """

    _fast: FastPath | None = None  # the per-step fast path of a started run (oavc.fastpath)
    _fast_dirty = False  # its buffers hold a newer step than ``truth`` and ``state``

    def __init__(self, scenario: Scenario, *, planner: Planner | None = None):
        self.scenario = scenario
        # a planner object given by the caller (oavc.env's, which observes the scenario's cells)
        # stands in for the scenario's named one
        self.planner = planner or planner_registry.make(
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
            max_accel=min(
                scenario.agents.max_accel, min(_accel_limit(p) for p in self.plant.fleet)
            ),
            n_halfplanes=MAX_HALFPLANES,
            period=1.0 / ctrl.rate,
        )
        self.controller = controller_registry.make(
            ctrl.name, ctrl.options, context, source=scenario.source
        )
        tracking = scenario.physics.tracking_margin
        radii = self.plant.collision_radii  # each drone's, read from its compiled geoms
        tracking = TRACKING_MARGIN if tracking is None else tracking
        scales = self.world.drone_scales  # None: every drone the robot file's
        trackings = None
        if scales is not None:  # the tracking share grows with the drone (README "Drones of
            # different sizes"): one per agent, or one number when they are all alike
            trackings = tuple(scaled_tracking_margin(tracking, L) for L in scales.tolist())
            tracking = max(trackings)
        differ = scales is not None and not np.all(scales == scales[0])
        self.margins = Margins(
            radius=float(radii.max()),
            tracking=tracking,
            discretisation=self.controller.discretisation_margin,
            radii=tuple(radii.tolist()) if differ else None,
            trackings=trackings if differ else None,
        )
        self.metrics = StepMetrics(
            self.obstacles,
            self.margins.radius if self.margins.radii is None else radii,
            self.plant.n_drones,
        )
        if scales is None:
            self.flight = FlightController(
                params, self.n, arena.altitude, timestep=self.plant.timestep
            )
        else:  # scaled drones: each flown with its own vehicle parameters and gains
            self.flight = FleetFlightController(
                self.plant.fleet, scales, arena.altitude, timestep=self.plant.timestep
            )
        self.onboard = OnboardEstimator(
            scenario.localization,
            self.n,
            self.plant.timestep,
            scenario_rng(scenario.seed, "localization"),
        )
        self.link_model = LinkModel.from_config(scenario.communication)
        self.margins = self._knowledge_margins(self.margins)
        self._per_agent_shifts()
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
        self.fused = scenario.sensing.mode == "fused"
        self.rng_target = scenario_rng(scenario.seed, "target")
        dt = self.plant.timestep
        self.dt = dt
        self.every_sense = _ratio(scenario.sensing.rate, dt)
        self.every_plan = _ratio(scenario.planner.rate, dt)
        staggered = scenario.planner.phase == "staggered"
        # agent i plans at the steps where (step - offset_i) % every_plan == 0 (and at step 0)
        self.plan_offsets = (np.arange(self.n) * self.every_plan) // self.n * staggered
        self._staggered = bool(self.plan_offsets.any())  # (asked at every tick)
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
            drone_radii=sc.agents.radii(),
        )
        self.plant = Plant(self.world)
        self.hooks = Hooks.from_scenario(
            sc,
            HookContext(
                n_drones=self.plant.n_drones,
                timestep=self.plant.timestep,
                drone_scales=None
                if self.world.drone_scales is None
                else tuple(self.world.drone_scales.tolist()),
            ),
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

    @property
    def _horizon(self) -> float | None:
        """How long a neighbour's last broadcast is dead-reckoned, s: however old it is when
        stale information is held, at most the age bound A when it is planned on
        (``[safety] stale = "grow"``, :meth:`Link.predicted`); planner and controller alike."""
        return None if self.scenario.safety.stale == "hold" else self.link_model.age_bound

    def _views(self, t: float) -> NeighbourViews:
        """Every agent's view of everyone now (the diagonal: its own estimate): over a link, the
        last broadcasts dead-reckoned to t; with the ideal link, the current estimates."""
        own_p, own_v = self.state.position[:, :2], self.state.velocity[:, :2]
        if self.link is None:
            shape = (self.n, self.n, 2)
            return NeighbourViews(np.broadcast_to(own_p, shape), np.broadcast_to(own_v, shape))
        position = self.link.predicted(t, self._horizon)
        velocity = self.link.velocities.copy()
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
            agent_radius=self.obstacle_shift,
            neighbour_radius=self.bisector_shift,
        )
        key = "agents.positions" if self.scenario.agents.positions is not None else "agents.count"
        for i in np.flatnonzero(cells.empty):
            x, y = self.layout.agents[i]
            r_s = np.broadcast_to(self.bisector_shift, (self.n,))[i]
            raise ScenarioError(
                self.scenario.source,
                f"{key}[{i}]" if key == "agents.positions" else key,
                f"agent {i} at ({x:.3f}, {y:.3f}) has no free cell at the safety margin "
                f"r_s = {r_s:.3f} m (too close to an obstacle, another agent or "
                "the arena edge)",
            )

    def _per_agent_shifts(self) -> None:
        """The cells' shifts: numbers (every drone the same size: today's floats exactly), or
        one per agent, shape (n,), for drones of different sizes (README "Drones of different
        sizes"): r_o,i for the arena and the obstacles, r_a,i for the bisectors."""
        m = self.margins
        if m.radii is None:
            self.obstacle_shift, self.bisector_shift = m.obstacle_total, m.total
        else:
            self.obstacle_shift = np.array(m.obstacle_shifts())
            self.bisector_shift = np.array(m.bisector_shifts())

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
            wind = max(
                wind_term(
                    speed_bound=air.speed_bound(),
                    drag_coefficient=float(DRAG_COEFFICIENTS[0]) * factor,
                    mass=float(params.mass),
                    position_gain=gain,
                )
                for params, factor, gain in self._drag_and_gains()
            )
        terms = derived_terms(
            position_bound=self.onboard.position_bound,
            # drones of different sizes: the smallest tracking share (the communication term
            # covers what neighbour j's own share does not: README "Drones of different sizes")
            tracking=nominal.tracking if nominal.trackings is None else min(nominal.trackings),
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

    def _drag_and_gains(self) -> list[tuple]:
        """Per distinct drone: its vehicle, rotor-drag factor and horizontal position gain (all
        drones one entry when they are the robot file's: today's wind term exactly)."""
        if self.world.drone_scales is None:
            return [(self.plant.params, 1.0, self.flight.gains.kp_xy)]
        return [
            (self.plant.fleet[i], float(scale) ** 3, self.flight.gains_of(i).kp_xy)
            for i, scale in enumerate(self.world.drone_scales)
        ]

    def _reset_link(self) -> None:
        """The link's copies in flight and views (None for the ideal link), no agent held."""
        self.held = np.zeros(self.n, dtype=bool)  # agents keeping their previous plan
        self.stale_holds = 0
        self.stale_plans = 0  # agent-ticks planned on old information with grown bisectors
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

    def _busy_steps(self) -> np.ndarray:
        """``out[k]``: the first step from k on (n_steps: none) where a stage other than flight
        control, the estimator and the step metrics is due (sensing, broadcast, a planner,
        the controller, overlaps, the recording frame, the progress bar), shape (n_steps + 1,)."""
        steps = np.arange(self.n_steps + 1)
        busy = (steps % self.every_sense == 0) | (steps % self.every_plan == 0)
        busy |= (steps % self.every_mpc == 0) | (steps % self.every_record == 0)
        if self.every_broadcast is not None:
            busy |= steps % self.every_broadcast == 0
        for offset in np.unique(self.plan_offsets):  # staggered planners
            busy |= (steps - offset) % self.every_plan == 0
        busy[0] = busy[-1] = True
        where = np.flatnonzero(busy)
        return where[np.searchsorted(where, steps)]

    def _planning(self, step: int) -> np.ndarray | None:
        """The agents whose planner ticks at ``step`` (every agent at step 0), or None."""
        if not self._staggered or step == 0:
            return self._everyone if step % self.every_plan == 0 else None
        due = np.flatnonzero((step - self.plan_offsets) % self.every_plan == 0)
        return due if due.size else None

    # ------------------------------------------------------------------ the tick loop
    def fly(self, recorder: Recorder, *, progress: bool = False) -> RunResult:
        """Fly the run once, reporting to ``recorder``; see :func:`run`."""
        self.start(recorder)
        bar = _progress_bar(self.n_steps, self.dt, enabled=progress)
        status, error = RunStatus.OK, None
        wall0 = time.perf_counter()
        try:
            self._advance(self.n_steps, bar)
        except KeyboardInterrupt:
            status = RunStatus.INTERRUPTED
        except Exception as exc:  # a failing stage ends the run; what came before is kept
            if caused_by_interrupt(exc):  # an interrupt that a library wrapped (errors.py)
                status = RunStatus.INTERRUPTED
            else:
                status, error = RunStatus.ERROR, f"{type(exc).__name__}: {exc}"
        except BaseException:
            recorder.end(None)
            raise
        finally:
            if bar is not None:
                bar.close()
        return self.finish(status, error, wall=time.perf_counter() - wall0)

    def start(self, recorder: Recorder | None = None) -> None:
        """Begin the run at t = 0: the logs, the stages' state, ``recorder.begin`` (default: none).

        Everything a previous start of this object did is reset; the world is not (a
        :class:`Simulation` flies once: build another for another run).
        """
        sc = self.scenario
        recorder = recorder or NullRecorder()
        self.recorder = recorder
        self.log = RunLog(self.n_steps)
        self._fast_dirty = False
        self._reset_tick_state()
        # the fast path (oavc.fastpath) stands for _fly_step and _observe: not where those are
        # replaced (a subclass, or an instance attribute that watches every step)
        replaced = any(
            name in vars(self) or getattr(type(self), name) is not getattr(Simulation, name)
            for name in ("_fly_step", "_observe")
        )
        self._fast = None if replaced else FastPath.build(self)
        self._fast_loaded = False  # its arrays packed since the last general step
        if self._fast is not None:
            self._next_busy = self._busy_steps()
        self.next_step = 0  # the next physics step to run
        self._halfway = False  # True: next_step's plan half ran, its controller half has not
        self._wall0 = time.perf_counter()
        recorder.begin(
            {
                "scenario": sc.name,
                "seed": sc.seed,
                "planner": self.planner.name,
                "controller": sc.controller.name,
                "scenario_text": sc.text,
            }
            | (
                {}
                if self.world.drone_scales is None
                else {"drone_scales": self.world.drone_scales.tolist()}
            ),
            self.obstacles,
            self.bounds,
            sc.arena.altitude,
        )

    @property
    def now(self) -> float:
        """Simulated time of the next physics step, s."""
        return self.next_step * self.dt

    @property
    def done(self) -> bool:
        """True once every physics step of the run's duration has been flown."""
        return self.next_step >= self.n_steps

    def step_ticks(self, k: int) -> int:
        """Fly ``k`` more physics steps (fewer at the run's end); returns how many were flown.

        A tick stopped at by :meth:`advance_to_plan` is completed first (it counts as one).
        """
        before = self.next_step
        self._advance(min(self.n_steps, self.next_step + max(int(k), 0)))
        return self.next_step - before

    def advance_to_plan(self) -> bool:
        """Fly to the next common planner tick and run its sensing and planning stages.

        The run stops between that tick's plan (``self.plan_out``: cells, centroids, waypoints)
        and its controller; the next :meth:`advance_to_plan`, :meth:`step_ticks` or
        :meth:`finish` completes the tick. Returns False, having flown to the end, when no
        planner tick is left.
        """
        first = self.next_step + self._halfway
        tick = -(-first // self.every_plan) * self.every_plan  # next multiple of every_plan
        if tick >= self.n_steps:
            self._advance(self.n_steps)
            return False
        self._advance(tick)
        if tick == 0:
            self._check_estimate(0.0)
        self._tick_plan(tick)
        self._halfway = True
        return True

    def set_waypoints(self, waypoints: np.ndarray, agents: np.ndarray | None = None) -> None:
        """Replace the waypoints of the plan :meth:`advance_to_plan` stopped after.

        The controller of that tick then tracks these (the caller keeps them inside the cells:
        the cells, not the waypoints, carry the guarantee, since the MPC constrains every
        predicted position to them).

        Parameters
        ----------
        waypoints : np.ndarray
            Shape (k, 2), m: the new waypoints of ``agents`` (default: all n, k = n).
        agents : np.ndarray, optional
            Agent indices, shape (k,).
        """
        if not self._halfway:
            raise RuntimeError("set_waypoints: no plan is pending (call advance_to_plan first)")
        index = self._everyone if agents is None else np.asarray(agents, dtype=np.intp)
        new = np.asarray(waypoints, dtype=float).reshape(len(index), 2)
        if not np.isfinite(new).all():
            raise ValueError("set_waypoints: waypoints must be finite")
        # in place: the frame and snapshot of this tick see the same array
        self.plan_out.waypoints[index] = new

    def finish(
        self,
        status: RunStatus = RunStatus.OK,
        error: str | None = None,
        *,
        wall: float | None = None,
    ) -> RunResult:
        """End the run where it stands (a pending tick is not completed); summary, trajectory.

        ``status`` OK becomes COLLISION after a contact; ``wall`` is the flight's wall time, s
        (default: since :meth:`start`). ``recorder.end`` is called with the summary.
        """
        if wall is None:
            wall = time.perf_counter() - self._wall0
        self._sync()
        if status is RunStatus.OK and self.log.n_contacts:
            status = RunStatus.COLLISION
        summary = self._summary(status, self.next_step * self.dt, wall, error)
        self.recorder.end(summary.to_json())
        return RunResult(
            summary=summary, trajectory=self._trajectory(), snapshots=self.log.snapshots
        )

    def _advance(self, stop: int, bar=None) -> None:
        """Fly the ticks up to (not including) step ``stop``, completing a pending one first."""
        first = self.next_step
        if self._halfway:
            self._halfway = False
            self._tick_act(first)
            first = self.next_step = first + 1
        elif first == 0:
            self._check_estimate(0.0)
        every_plan = self.every_plan
        # fast path: the runs of steps where no Python stage is due in one tight loop
        quiet = self._next_busy if self._fast is not None else None
        step = first
        try:
            while step < stop:
                if quiet is not None and quiet[step] > step and self._fast_usable():
                    end = min(stop, int(quiet[step]))
                    self._fast_steps(step, end)
                    step = end
                    continue
                raise_lost_interrupt()  # one that landed in a finalizer (errors.py)
                self._tick(step)
                self.next_step = step + 1
                if bar is not None and step % every_plan == 0:
                    bar.update(every_plan * self.dt)
                    bar.set_postfix(contacts=self.log.n_contacts, refresh=False)
                step += 1
        finally:
            self._sync()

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
        allowances = self.margins.allowances()  # per agent for drones of different sizes
        self._allowance = (
            float(self.margins.allowance) if allowances is None else np.array(allowances)
        )
        self._everyone = np.arange(n)
        self._reset_link()
        # "fused": the estimates each broadcast carried, by its stamp: (x, P, time of x), the
        # time being the sensing tick the estimate is of (broadcasts outpace sensing)
        self.sent_estimates: dict[float, tuple[np.ndarray, np.ndarray, float]] = {}
        self.estimate_time = 0.0  # the last sensing tick, s
        self.estimate_error_sum = np.zeros(n)  # each agent's own estimate vs the true target
        self.estimate_error_ticks = 0
        self.seen_ticks = 0  # agent-ticks with the target measurable (line of sight, range)
        self.sight_ticks = 0  # agent-ticks a visibility mask was computed
        self.fresh: dict = {}  # what changed since the last recorded frame
        # wall time per stage. General path: flight = references + flight controller +
        # command, physics = mj_step (with the physics hooks) + reading the state, estimate =
        # on-board estimator + own-state hooks + finite check, metrics = step metrics,
        # overlaps, contacts, frame. Fast path (_fast_steps): flight also the rotor wrench (with
        # rotor drag), physics mj_step1 + mj_step2 alone, estimate also the motor lag and the
        # state read; the stages add up to the same whole
        self.timers = dict.fromkeys(
            ("plan", "mpc", "flight", "physics", "estimate", "metrics"), 0.0
        )
        plan_steps = np.arange(0, self.n_steps, self.every_plan)
        wanted = np.linspace(0, plan_steps[-1], N_SNAPSHOTS)
        self.snapshot_steps = set(plan_steps[np.searchsorted(plan_steps, wanted)].tolist())

    def _tick(self, step: int) -> None:
        """One physics step, with every stage whose rate falls on it (DESIGN "One tick")."""
        self._tick_plan(step)
        self._tick_act(step)

    def _tick_plan(self, step: int) -> None:
        """The first half of a tick: sense, broadcast, plan (those whose rate falls on it)."""
        t = step * self.dt
        if step % self.every_sense == 0:
            self._sense(step)
        if self.every_broadcast is not None and step % self.every_broadcast == 0:
            # each agent's own estimates, position and velocity
            self.link.broadcast(t, *self._own_xy())
            if self.fused:  # the target estimate rides in the same packet (same loss and delay)
                self.sent_estimates[t] = (*self.estimator.states(), self.estimate_time)
        planning = self._planning(step)
        if planning is not None:
            self._plan(step, t, planning)

    def _tick_act(self, step: int) -> None:
        """The second half of a tick: controller (when due), flight control, physics, metrics."""
        t = step * self.dt
        if step % self.every_mpc == 0:
            self._solve_mpc(t)
        if self._fast_usable():
            self._fast_step(step, t)
            return
        self._sync()
        self._fast_loaded = False
        self._fly_step(t)
        self._observe(step, t)

    def _own_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """The own-state estimates' horizontal positions and velocities, m and m/s, (n, 2) each
        (views): after fast steps read from the fast path's workspace, where :meth:`_sync` would
        copy them from (a broadcast alone, 4 of 6 ticks at the default rates, needs no sync)."""
        if self._fast_dirty:
            views = self._fast.views
            if self._fast.realistic:
                kinematics = views["kinematics"]  # position, velocity, angular velocity
                return kinematics[0, :, :2], kinematics[1, :, :2]
            return views["true_position"][:, :2], views["true_velocity"][:, :2]
        state = self.state
        return state.position[:, :2], state.velocity[:, :2]

    def _sense(self, step: int) -> None:
        """Noisy target measurements (after the measurement hooks and the line-of-sight and range
        mask), Kalman predict and update; in ``"fused"`` mode the fusion with the neighbours."""
        sensing = self.scenario.sensing
        t = step * self.dt
        if step:
            self.estimator.predict(self.every_sense * self.dt)
        true_xy = self.truth.position[:, :2]
        # noise is drawn for every agent, seen or not: the "sensing" stream is used as before
        z = measure(self.target_xy, self.n, sensing.noise_std, self.rng_sensing)
        std = None
        if sensing.noise_growth > 0.0:  # std = noise_std (1 + g d), d the true range
            growth = 1.0 + sensing.noise_growth * np.hypot(*(true_xy - self.target_xy).T)
            z = self.target_xy + (z - self.target_xy) * growth[:, None]
        seen = target_visibility(
            true_xy,
            self.target_xy,
            self.obstacles,
            line_of_sight_on=sensing.line_of_sight,
            max_range=sensing.target_range,
        )
        z, valid = self.hooks.measurement(t, z)
        if sensing.noise_growth > 0.0:
            # the filter's R from the range the drone can know: its own estimate to the
            # measurement it got (after the hooks: an outlier is weighed as the drone sees it)
            known = np.hypot(*(z - self.state.position[:, :2]).T)
            if valid is not None:  # a lost row's value is never used
                known = np.where(valid, known, 0.0)
            std = sensing.noise_std * (1.0 + sensing.noise_growth * known)
        if seen is not None:  # an unseen target is a lost measurement
            valid = seen if valid is None else valid & seen
            self.seen_ticks += int(seen.sum())
            self.sight_ticks += self.n
            self.fresh["sight"] = seen
        self.estimator.update(z, valid, std)
        self.estimate_time = t
        if self.fused:
            self._fuse(t)
        self.fresh["measurements"] = z if valid is None else z[valid]
        means, _ = self.estimator.densities()
        self.estimate_error_sum += np.hypot(*(means - self.target_xy).T)
        self.estimate_error_ticks += 1

    def _fuse(self, t: float) -> None:
        """Each agent's filter fused (covariance intersection, :mod:`oavc.fusion`) with the
        target estimates it has of its neighbours within ``fusion_range`` of its own view.

        Over a link: the estimates that arrived in the neighbours' broadcasts (the packet of the
        view's stamp), predicted to ``t`` from the sensing tick each is of; the start views
        (stamp 0) and views older than ``FUSION_HORIZON`` carry none. Ideal link: the
        neighbours' current estimates (after this tick's update), all fused at once.
        """
        x, P = self.estimator.states()
        own = self.state.position[:, :2]
        n = self.n
        if self.link is None:
            xs = np.broadcast_to(x[None], (n, n, 4))
            Ps = np.broadcast_to(P[None], (n, n, 4, 4))
            use = ~np.eye(n, dtype=bool)
            views = np.broadcast_to(own[None], (n, n, 2))
        else:
            stamps = self.link.stamps
            oldest = np.where(np.eye(n, dtype=bool), np.inf, stamps).min(initial=np.inf)
            oldest = max(oldest, t - FUSION_HORIZON)
            for stamp in [s for s in self.sent_estimates if s < oldest]:
                del self.sent_estimates[stamp]  # no view refers to it any more, or too old
            use = (stamps > 0.0) & np.isin(stamps, list(self.sent_estimates))
            np.fill_diagonal(use, False)
            xs, Ps = np.zeros((n, n, 4)), np.zeros((n, n, 4, 4))
            i, j = np.nonzero(use)
            age = np.zeros(i.size)
            for stamp in np.unique(stamps[i, j]):
                sel = stamps[i, j] == stamp
                sent_x, sent_P, of = self.sent_estimates[float(stamp)]
                xs[i[sel], j[sel]], Ps[i[sel], j[sel]] = sent_x[j[sel]], sent_P[j[sel]]
                age[sel] = t - of
            xs[i, j], Ps[i, j] = predict(
                xs[i, j], Ps[i, j], age, self.scenario.sensing.process_noise
            )
            views = self.link.predicted(t)
        limit = self.scenario.sensing.fusion_range
        if limit is not None:
            use = use & (np.hypot(*(views - own[:, None, :]).transpose(2, 0, 1)) <= limit)
        if use.any():
            self.estimator.set_states(*fuse_sources(x, P, xs, Ps, use))

    def _plan(self, step: int, t: float, agents: np.ndarray) -> None:
        """Move the target (at the common planner ticks), then cells, centroids and waypoints
        of ``agents``, each from its own view; H.

        With the ideal link every agent sees the current estimates (one batched pass); over a
        link each agent's cell comes from its own view (own estimate, neighbours' last
        broadcasts). Information on a neighbour older than the margin's age bound A
        (``[safety] stale``): "grow" moves that bisector further towards the agent by
        v_max (age - A) / 2 (``stale_plans`` counts such agent-ticks); "hold" keeps the agent's
        previous cell and plan (``stale_holds``).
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
        views = shift = None
        if self.link is not None:
            self.link.deliver(t)
            hold = self.scenario.safety.stale == "hold"
            if self.plan_out is not None:  # the first plan has everyone's start positions
                stale = self.link.stale(t, agents)
                if hold:
                    self.held[agents[stale]] = True
                    self.stale_holds += int(stale.sum())
                    agents = agents[~stale]
                elif stale.any():
                    self.stale_plans += int(stale.sum())
                    shift = self.link.extra_shift(t, self.scenario.agents.max_speed)
            views = self._views_into_arena(self.link.predicted(t, self._horizon))
            views[self._everyone, self._everyone] = xy
            self.view_conflicts += self._conflicts(views, agents, shift)
        self.held[agents] = False
        if agents.size:
            self._plan_agents(agents, xy, views, shift)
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
        if self.margins.radii is None:
            return into_free_space(
                points,
                self.obstacles,
                self.bounds,
                self.margins.obstacle_total + 1e-9,
                around_obstacles=self.planner.obstacle_safe,
            )
        moved = np.array(points, dtype=float)  # (..., n, 2): agent k's rows at its own margin
        for k, inset in enumerate(self.obstacle_shift):
            moved[..., k, :] = into_free_space(
                moved[..., k, :],
                self.obstacles,
                self.bounds,
                float(inset) + 1e-9,
                around_obstacles=self.planner.obstacle_safe,
            )
        return moved

    def _views_into_arena(self, views: np.ndarray) -> np.ndarray:
        """:meth:`_into_arena` of the (n, n, 2) views (a copy), each distinct point moved once
        (:func:`oavc.link.distinct_columns`: a receiver's view of a sender is mostly the same
        broadcast as the other receivers', and the move is a function of the point alone).
        Drones of different sizes: column k at agent k's margin, as :meth:`_into_arena`; fewer
        than ``DISTINCT_VIEWS_FROM`` agents: all views at once (the search would cost more than
        the moves it saves)."""
        if self.margins.radii is not None or self.n < DISTINCT_VIEWS_FROM:
            return self._into_arena(views)
        points, inverse = distinct_columns(views)
        return np.take(self._into_arena(points), inverse, axis=0)  # (take: 10x a fancy index)

    def _conflicts(
        self, views: np.ndarray, agents: np.ndarray, shift: np.ndarray | None = None
    ) -> int:
        """Agents of ``agents`` whose own view puts a neighbour within 2 x the bisector margin
        (for drones of different sizes, within r_a,i + r_a,k of neighbour k; plus twice the
        extra ``shift[i, k]`` of old information)."""
        if self.margins.radii is None and shift is None:
            return view_conflicts(views, agents, 2.0 * self.margins.total)
        r_a = np.broadcast_to(self.bisector_shift, (self.n,))
        gaps = np.linalg.norm(views[agents] - views[agents, agents][:, None, :], axis=-1)
        gaps -= r_a[agents][:, None] + r_a[None, :]
        if shift is not None:
            gaps -= 2.0 * shift[agents]
        gaps[np.arange(agents.size), agents] = np.inf
        return int(np.count_nonzero((gaps < 0.0).any(axis=1)))

    def _plan_agents(
        self,
        agents: np.ndarray,
        xy: np.ndarray,
        views: np.ndarray | None,
        shift: np.ndarray | None = None,
    ) -> None:
        """The planner for ``agents``; their rows of the cells handed to the controller
        (``shift``: the views' extra bisector shifts, :attr:`PlannerInput.view_shift`)."""
        means, covs = self.estimator.densities()
        everyone = agents.size == self.n
        out = self.planner.plan(
            PlannerInput(
                positions=xy.copy(),
                obstacles=self.obstacles,
                bounds=self.bounds,
                means=means,
                covariances=covs,
                agent_radius=self.obstacle_shift,
                sensing_radius=self.scenario.sensing.range,
                neighbour_radius=self.bisector_shift,
                agents=None if everyone else agents,
                views=views,
                view_shift=shift,
                velocities=self.state.velocity[:, :2].copy(),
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
        if self._fast is not None:
            self._fast.set_plan(mpc_step.plan)
        self.fresh["paths"] = mpc_step.plan.position
        self.log.mpc(mpc_step)
        self.timers["mpc"] += time.perf_counter() - c0

    @property
    def truth(self):
        """The simulator's true drone state after the last physics step (a DroneState)."""
        if self._fast_dirty:
            self._sync()
        return self._truth

    @truth.setter
    def truth(self, value) -> None:
        self._truth = value

    @property
    def state(self):
        """The drones' own-state estimates after the last physics step (after the hooks)."""
        if self._fast_dirty:
            self._sync()
        return self._state

    @state.setter
    def state(self, value) -> None:
        self._state = value

    def _fast_usable(self) -> bool:
        """Whether the next step can take the fast path: built, given a plan, and its plant
        perturbations unchanged (else, from then on, the general path, after a sync)."""
        fast = self._fast
        if fast is None or fast.plan_pack is None:
            return False
        if fast.current():
            return True
        self._sync()
        self._fast = None
        self._fast_loaded = False
        return False

    def _sync(self) -> None:
        """After fast steps: the truth and the estimate as fresh objects, the estimator's and the
        log's figures back in their Python objects (what the general path keeps there)."""
        if not self._fast_dirty:
            return
        fast = self._fast
        truth = fast.truth()
        state = fast.state(truth)
        self._truth, self._state = truth, state
        if fast.realistic:
            self.onboard.state = state
        fast.store()
        # cleared last: an interrupt inside leaves it set, and the next read syncs again (every
        # part of a sync can be repeated)
        self._fast_dirty = False

    def _fast_step(self, step: int, t: float) -> None:
        """:meth:`_fly_step` and :meth:`_observe` of a tick's step on the fast path
        (:meth:`_fast_steps`), with the cell overlaps and the recording frame when due."""
        self._fast_steps(step, step + 1)
        c0 = time.perf_counter()
        self._overlaps_and_frame(step, t)
        self.timers["metrics"] += time.perf_counter() - c0

    def _overlaps_and_frame(self, step: int, t: float) -> None:
        """The end of a step on either path: the cell overlaps at a planner tick, the recording
        frame when due."""
        if step % self.every_plan == 0:  # the cells handed out at this planner tick
            pairs = overlapping_pairs(self.plan_out.cells.vertices)
            self.log.cell_overlaps += len(pairs)
            self.log.last_cell_overlaps = len(pairs)
            self.fresh["overlaps"] = pairs
        if step % self.every_record == 0:
            self._record(t + self.dt)
            self.fresh = {}

    def _fast_steps(self, first: int, stop: int) -> None:
        """Physics steps ``first`` to ``stop`` (excluded) on the fast path, with no stage but
        flight control, the estimator and the step metrics due: per step ``mj_step1``, then
        three compiled calls around ``mj_step2`` (:meth:`FastPath.run`, most steps in one
        compiled loop; the numbers of :meth:`_fly_step` and :meth:`_observe`), then the contact
        check.

        Stage timers: flight = reference, flight controller, command and the rotor wrench
        (with rotor drag); physics = ``mj_step1`` + ``mj_step2``; estimate = the motor lag, the
        state read, the on-board estimator and the finite check; metrics = the step metrics and
        the contact check (and the contacts, the overlaps and the recording frame).
        """
        fast = self._fast
        if not self._fast_loaded:
            fast.load()
            self._fast_loaded = True
        step = first
        while step < stop:
            try:
                reason, at, status, start = fast.run(
                    step, stop, self.dt, self.target_xy, self.A, self.b, self.timers
                )
            finally:  # the steps flown are the state (the workspace written from the first)
                self.next_step = fast.reached
                self._fast_dirty = True
            if reason == CONTACT:
                c0 = time.perf_counter()
                for event in self.log.contacts(self.plant.new_contacts()):
                    self.recorder.contact(event.to_json())
                self.timers["metrics"] += time.perf_counter() - c0
                step = at + 1
                continue
            if reason == FLY_FAILED:
                self._fast_failed(status, at * self.dt)
            if reason == OWN_FAILED:
                plant = self.plant
                if status == DIVERGED:
                    raise PhysicsDiverged(start + plant.timestep, plant._bad_state)
                self._check_estimate(at * self.dt + self.dt)  # raises: not finite
            break

    def _fast_failed(self, status: int, t: float) -> None:
        """Raise the general path's error for a failed :meth:`FastPath.fly` at ``t``."""
        if status == REFERENCE_EARLY:
            message = f"reference time {t} is before the plan time {self.reference_plan.t0}"
        elif status == FLIGHT_NOT_FINITE:
            message = "non-finite rotor thrusts: check the state and the references"
        else:
            message = "thrusts must be finite"
        raise ValueError(message)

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
        if self.plant.in_contact():
            for event in log.contacts(self.plant.new_contacts()):
                self.recorder.contact(event.to_json())
        self._overlaps_and_frame(step, t)
        self.timers["metrics"] += time.perf_counter() - c0

    def _record(self, t: float) -> None:
        """Sample the trajectory and hand the recorder a frame."""
        log = self.log
        mean, cov = self.estimator.estimate()
        if type(self.recorder) is NullRecorder:  # no frame: the trajectory's sample alone
            # (after fast steps the positions from the fast path's workspace, without a sync)
            dirty = self._fast_dirty
            position = self._fast.views["true_position"] if dirty else self.truth.position
            log.sample(t, position, self.target_xy, mean)
            return
        state, fresh = self.truth, self.fresh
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
                sight=fresh.get("sight"),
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
            # per agent, shape (n,), for every run (equal values when the drones are equal)
            "agent_radius": self.plant.collision_radii
            if self.margins.radii is not None
            else np.full(self.n, self.margins.radius),
            "safety_radius": np.broadcast_to(self.bisector_shift, (self.n,)).astype(float),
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
            stale_plans=self.stale_plans,
            view_conflicts=self.view_conflicts,
            capture_radius=sc.target.capture_radius,
            time_to_capture=time_to_capture(
                log.track[: log.n_logged], self.dt, sc.target.capture_radius
            ),
            **self._estimate_figures(),
            cost_integral=_integral(log.cost_times, log.cost_values),
        )

    def _estimate_figures(self) -> dict:
        """``mean_estimate_error`` (overall and per agent) and ``target_visible_fraction``."""
        ticks = self.estimate_error_ticks
        per_agent = self.estimate_error_sum / ticks if ticks else None
        return {
            "mean_estimate_error": None if per_agent is None else float(per_agent.mean()),
            "estimate_error_by_agent": ()
            if per_agent is None
            else tuple(float(v) for v in per_agent),
            "target_visible_fraction": self.seen_ticks / self.sight_ticks
            if self.sight_ticks
            else None,
        }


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
