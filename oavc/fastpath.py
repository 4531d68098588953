"""The loop's per-physics-step fast path: the Python calls of one step folded into three compiled
calls around MuJoCo's two (DESIGN "One tick").

Between two ticks that run Python stages (sensing, planning, the controller, recording), a
physics step of the general path (:meth:`oavc.loop.Simulation._fly_step` and ``_observe``) makes
about 25 Python-level calls: the plan's reference, the flight controller, the command, the plant's
step with its force hook (rotor drag, on by default), the state read, the on-board estimator, the
finite check, the step metrics and the log. :class:`FastPath` makes them three compiled calls
(numba, cached on disk), with MuJoCo's ``mj_step1`` and ``mj_step2`` between them::

    mj_step1 -> fly (reference, flight controller, command, rotor wrench with rotor drag)
    mj_step2 -> own (motor lag, state read, on-board estimator, finite check)
             -> figures (clearances, tracking error, cell exits, the log's running figures)

The steps whose contact detection the gate (:mod:`oavc.contact_bound`) turns off, nearly all
of them, run in one compiled loop (:func:`_run_quiet`) that does the same per step, calling
MuJoCo's ``mj_step1`` / ``mj_step2`` C functions directly (:mod:`oavc.native`: the same library,
safe on those steps) and the gate's bound, with the stage timers read from the monotonic clock
inside it; the steps it hands back (one that may touch, a renewal of the metrics' pairs) and
models it cannot serve take the three calls from Python.

Each kernel calls the very kernels of the general path (:func:`oavc.plant._joint_wrench`,
:func:`controllers.flight._control`, :func:`oavc.onboard._imu_step`, :func:`oavc.metrics._figures`,
...) in the general path's order on the same numbers, so the two paths give bit-identical
trajectories (tests/test_fastpath.py flies both). The flight controller runs after ``mj_step1``
instead of before it: ``mj_step1`` reads nothing it writes (the command acts through the motor
lag after ``mj_step2``; the wrench uses the lagged thrusts).

A kernel's arguments cost about 65 ns each to unbox (a tuple of arrays more), so the state a
step reads and writes lives in one float64 workspace (the stages' arrays copied in when a run of
fast steps begins, :meth:`FastPath.load`, and back when Python objects must see them,
:meth:`FastPath.store`), its layout and the kernels' integers in one int64 array; beside them
the live ``MjData`` views, the plan, the cells and the metrics' candidate pairs, each packed into
one array when it changes (controller tick, planner tick, renewal); per step only the kernels'
own small temporaries are allocated (the IMU step's, and the noise draws once per fix period). The
truth and the estimate of the last step live in this object's buffers: :meth:`truth` and :meth:`state`
copy them into fresh :class:`~oavc.plant.DroneState` / :class:`~oavc.onboard.OwnState` objects
(the loop does so when a Python stage reads them), so an object handed out is never changed
afterwards, as on the general path.

Used when nothing Python must see the step (:meth:`FastPath.build`): the fast plant path (xfrc
actuation, consecutive free joints at the centres of mass), drones of one size, no command-stage
hook, no physics hook other than :class:`~oavc.faults.rotor_drag.RotorDrag`, no own-state hook,
the plain :class:`~controllers.flight.FlightController`, and at each controller tick a plain
:class:`~controllers.base.Plan` (otherwise that tick's steps take the general path). A fault
hook that is a Python callable (thrust noise, wind, ...) keeps the general path.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
from numba import njit

from oavc.contact_bound import _may_touch_packed
from oavc.controllers.base import Plan, _reference
from oavc.controllers.flight import FlightController, _control
from oavc.faults.rotor_drag import RotorDrag
from oavc.metrics import _figures
from oavc.native import (
    CLOCK,
    CLOCK_ID,
    STEP1,
    STEP2,
    addresses,
    call_step,
    clock_ns,
    direct_calls_safe,
    no_callbacks,
    no_joint_constraints,
)
from oavc.onboard import OwnState, _all_finite, _imu_step
from oavc.plant import DroneState, _clip_finite, _joint_wrench, _lag, _read_state

#: Status codes of :meth:`FastPath.fly` and :meth:`FastPath.own` (0: the step went through).
REFERENCE_EARLY, FLIGHT_NOT_FINITE, COMMAND_NOT_FINITE = 1, 2, 3
DIVERGED, ESTIMATE_NOT_FINITE = 1, 2
#: Why :meth:`FastPath.run` stopped before its last step (with the step it stopped at).
DONE, CONTACT, FLY_FAILED, OWN_FAILED = 0, 1, 2, 3
#: Why :func:`_run_quiet` handed a step back to Python (besides DONE, FLY_FAILED, OWN_FAILED).
MAY_TOUCH, DRAW, RENEW = 4, 5, 6

#: The float workspace: (name, shape in units of n drones, written "n") in order. State first
#: (copied in and out), then scratch, then constants (copied in).
_FIELDS = (
    ("motor", ("n", 4)),  # FlightController.motor_thrust
    ("thrust", ("n", 4)),  # Plant._thrust (lagged)
    ("command", ("n", 4)),  # Plant._command
    ("accel_bias", ("n", 3)),  # OnboardEstimator state
    ("gyro_bias", ("n", 3)),
    ("attitude_error", ("n", 3)),
    ("fix_error", ("n", 3)),
    ("x", ("n", 3, 4)),
    ("P", (4, 4)),
    ("true_position", ("n", 3)),  # the truth after the step
    ("true_velocity", ("n", 3)),
    ("true_angular", ("n", 3)),
    ("true_quaternion", ("n", 4)),
    ("true_rotation", ("n", 3, 3)),
    ("kinematics", (3, "n", 3)),  # the estimate: position, velocity, measured angular velocity
    ("own_rotation", ("n", 3, 3)),
    ("own_quaternion", ("n", 4)),
    ("stats", (7,)),  # the log's running figures (STATS below)
    ("reference", (3, "n", 2)),  # scratch
    ("thrusts", ("n", 4)),
    ("features", ("n", 20)),
    ("force", ("n", 3)),
    ("xy", ("n", 2)),
    ("readings", (2, "n", 3)),
    ("out", (5,)),
    ("excursions", ("n",)),
    ("gains", (12,)),  # constants
    ("thrust_map", (20, 4)),
    ("wrench_map", (20, 4)),
    ("mixer", (4, 4)),
    ("direction", (4,)),
    ("moment_maps", ("n", 4, 3)),
    ("drag", ("n", 3)),
    ("F", (4, 4)),
    ("B", (4,)),
    ("Q", (4, 4)),
    ("scalars", (9,)),
    ("no_fix_noise", (2, "n", 3)),
    ("allowance", ("n",)),
    ("misc", (4,)),  # thrust_max, motor lag factor, rotor drag on (1.0), metrics slack
)
(
    _MOTOR, _THRUST, _COMMAND, _ACCEL_BIAS, _GYRO_BIAS, _ATTITUDE_ERROR, _FIX_ERROR, _X, _P,
    _TRUE_POSITION, _TRUE_VELOCITY, _TRUE_ANGULAR, _TRUE_QUATERNION, _TRUE_ROTATION, _KINEMATICS,
    _OWN_ROTATION, _OWN_QUATERNION, _STATS, _REFERENCE, _THRUSTS, _FEATURES, _FORCE, _XY,
    _READINGS, _OUT, _EXCURSIONS, _GAINS, _THRUST_MAP, _WRENCH_MAP, _MIXER, _DIRECTION,
    _MOMENT_MAPS, _DRAG, _F, _B, _Q, _SCALARS, _NO_FIX_NOISE, _ALLOWANCE, _MISC,
) = range(len(_FIELDS))  # fmt: skip
_STATE_END = _REFERENCE  # fields before it are state, copied back by store
#: The int workspace: the fields' offsets, then these, then the IMU's sensordata indices.
_N, _PENDING, _COUNT, _EVERY, _REALISTIC, _SENSORS = range(len(_FIELDS), len(_FIELDS) + 6)
#: ``stats``: the log's running figures (:class:`oavc.runlog.RunLog`).
LAST_OBSTACLE, LAST_AGENT, MIN_OBSTACLE, MIN_AGENT, MAX_EXCURSION, CELL_EXITS, N_LOGGED = range(7)


def _shape(shape: tuple, n: int) -> tuple:
    return tuple(n if dim == "n" else dim for dim in shape)


class FastPath:
    """The per-step kernels of one :class:`oavc.loop.Simulation` and their workspaces.

    Build with :meth:`build` (None when the run needs the general path). The loop calls
    :meth:`load` before a run of fast steps and :meth:`store` after it (whenever Python objects
    must see the state), :meth:`set_plan` at every controller tick, and per physics step
    ``mj_step1``, :meth:`fly`, ``mj_step2``, :meth:`own`, :meth:`figures`.
    """

    def __init__(self, sim) -> None:
        n = sim.n
        self.n, self.sim = n, sim
        self.plant, self.onboard, self.metrics = sim.plant, sim.onboard, sim.metrics
        self.realistic = not sim.onboard.perfect
        shapes = [_shape(shape, n) for _, shape in _FIELDS]
        sizes = [int(np.prod(shape)) for shape in shapes]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.work = np.zeros(int(offsets[-1]))
        self.views = {
            name: self.work[offsets[k] : offsets[k + 1]].reshape(shapes[k])
            for k, (name, _) in enumerate(_FIELDS)
        }
        plant = sim.plant
        sensors = np.zeros(6 * n, dtype=np.int64)
        if self.realistic:
            sensors[: 3 * n] = plant._gyro_idx.ravel()
            sensors[3 * n :] = plant._accel_idx.ravel()
        self.ints = np.concatenate(
            [offsets[:-1], [n, 0, 0, 1, int(self.realistic)], sensors]
        ).astype(np.int64)
        self._state_end = int(offsets[_STATE_END])
        self.plan_pack = None  # set by set_plan
        self._cells = self._target = self._anchor = None
        self._pending = None
        # the period's draws (steps, 4, n, 3) and the fix's; ints[_PENDING]: the next step's row
        self._imu_noise, self._fix_noise = np.zeros((0, 4, n, 3)), np.zeros((2, n, 3))
        self._calls = addresses()  # MuJoCo's step functions and the clock, for _run_quiet
        self._structs = plant.model._address, plant.data._address  # mjModel*, mjData*
        self._inner = np.zeros(4)  # _run_quiet's stage times (s)
        self._progress = np.zeros(2, dtype=np.int64)  # _run_quiet's last step and checks
        self._stepped = False  # the direct calls once a step went through the bindings
        self._direct = False  # and if direct_calls_safe (load)

    @classmethod
    def build(cls, sim) -> FastPath | None:
        """The fast path of ``sim``, or None when a step must run the general path (module doc)."""
        plant = sim.plant
        force = plant._force_hook
        if not (
            plant._rotor_path
            and plant.uniform
            and plant._thrust_hook is None
            and (force is None or type(force) is RotorDrag)
            and not sim.hooks._own_state
            and type(sim.flight) is FlightController
            and (sim.onboard.perfect or plant._gyro_idx is not None)
        ):
            return None
        fast = cls(sim)
        fast._hooks = (plant._thrust_hook, plant._force_hook)
        return fast

    def current(self) -> bool:
        """Whether the plant's perturbations are still those the fast path was built for (a hook
        attached with ``Plant.perturb`` after the start takes the general path from then on)."""
        plant = self.plant
        return plant._thrust_hook is self._hooks[0] and plant._force_hook is self._hooks[1]

    # ------------------------------------------------------------------ runs of fast steps
    def _pairs(self) -> list[tuple[np.ndarray, object]]:
        """(workspace view, the object's array) of every state field."""
        sim, onboard = self.sim, self.onboard
        v = self.views
        pairs = [
            (v["motor"], sim.flight.motor_thrust),
            (v["thrust"], sim.plant._thrust),
            (v["command"], sim.plant._command),
        ]
        if self.realistic:
            pairs += [
                (v["accel_bias"], onboard.accel_bias),
                (v["gyro_bias"], onboard.gyro_bias),
                (v["attitude_error"], onboard.attitude_error),
                (v["fix_error"], onboard.fix_error),
                (v["x"], onboard.x),
                (v["P"], onboard.filter.P),
            ]
        return pairs

    def load(self) -> None:
        """Copy in the stages' state (their arrays, the estimator's counters and draws, the
        log's running figures, the last truth and estimate): before fast steps."""
        sim, v, plant, onboard, log = self.sim, self.views, self.plant, self.onboard, self.sim.log
        for view, array in self._pairs():
            view[...] = array
        truth, state = sim.truth, sim.state  # what the next step starts from
        v["true_position"][...] = truth.position
        v["true_velocity"][...] = truth.velocity
        v["true_angular"][...] = truth.angular_velocity
        v["true_quaternion"][...] = truth.quaternion
        v["true_rotation"][...] = truth.rotation
        v["gains"][...] = sim.flight._kernel_gains
        v["thrust_map"][...] = sim.flight._thrust_map
        v["wrench_map"][...] = sim.flight._wrench_map
        v["mixer"][...] = sim.flight.mixer
        v["direction"][...] = sim.flight._collective_direction
        v["moment_maps"][...] = plant._moment_maps
        drag = plant._force_hook  # RotorDrag (build): -k v, k per axis
        v["drag"][...] = 0.0 if drag is None else drag.coefficients
        v["allowance"][...] = sim._allowance
        v["misc"][:3] = plant.params.thrust_max, plant._lag_factor, float(drag is not None)
        v["misc"][3] = self.metrics._slack
        if self.realistic:
            v["kinematics"][:] = state.position, state.velocity, state.angular_velocity
            v["own_rotation"][...] = state.rotation
            v["own_quaternion"][...] = state.quaternion
            flt = onboard.filter
            v["F"][...], v["B"][...], v["Q"][...] = flt.F, flt.B, flt.Q
            v["scalars"][...] = onboard._kernel_scalars
            ints = self.ints
            ints[_PENDING], ints[_COUNT], ints[_EVERY] = (
                onboard._pending_next, onboard.step_count, flt.every,
            )  # fmt: skip
            self._pending = onboard._pending
            if self._pending is not None:  # else none left: the next step draws (own)
                self._imu_noise, self._fix_noise = self._pending
            else:
                self._imu_noise = np.zeros((onboard._pending_next, 4, self.n, 3))
        stats = v["stats"]
        stats[LAST_OBSTACLE] = log.last_obstacle_clearance
        stats[LAST_AGENT] = log.last_agent_clearance
        stats[MIN_OBSTACLE] = log.min_obstacle_clearance
        stats[MIN_AGENT] = log.min_agent_clearance
        stats[MAX_EXCURSION] = log.max_excursion
        stats[CELL_EXITS] = log.cell_exits
        stats[N_LOGGED] = log.n_logged
        self._direct = direct_calls_safe(plant.model)  # MuJoCo called from _run_quiet
        self._flags = np.zeros((2, self.n), dtype=np.bool_)  # outside, empty
        self._flags[0] = sim.outside
        self._cells = self._target = self._anchor = None

    def store(self) -> None:
        """Copy the state back into the stages' arrays (in place) and the log's figures: the
        inverse of :meth:`load`."""
        sim, log = self.sim, self.sim.log
        for view, array in self._pairs():
            array[...] = view
        sim.outside[...] = self._flags[0]
        if self.realistic:
            onboard = self.onboard
            onboard._pending_next = int(self.ints[_PENDING])
            onboard.step_count = int(self.ints[_COUNT])
            onboard._pending = self._pending
        stats = self.views["stats"]
        log.last_obstacle_clearance = float(stats[LAST_OBSTACLE])
        log.last_agent_clearance = float(stats[LAST_AGENT])
        log.min_obstacle_clearance = float(stats[MIN_OBSTACLE])
        log.min_agent_clearance = float(stats[MIN_AGENT])
        log.max_excursion = float(stats[MAX_EXCURSION])
        log.cell_exits = int(stats[CELL_EXITS])
        log.n_logged = int(stats[N_LOGGED])

    def set_plan(self, plan) -> bool:
        """Pack the controller's ``plan`` for :meth:`fly` (t0, dt, start times, the position,
        velocity and input tables of :meth:`Plan.reference`); False (nothing packed) when it
        is not a plain :class:`~controllers.base.Plan`, whose reference the kernel evaluates."""
        if type(plan) is not Plan:
            self.plan_pack = None
            return False
        self.plan_pack = np.concatenate(
            [
                [float(plan.t0), float(plan.dt)],
                np.asarray(plan.start_time, dtype=np.float64).ravel(),
                np.asarray(plan.position, dtype=np.float64).ravel(),
                plan._velocity_table.ravel(),
                plan._accel_table.ravel(),
            ]
        )
        return True

    # ------------------------------------------------------------------ steps
    def run(self, first: int, stop: int, dt: float, target, A, b, timers: dict) -> tuple:
        """Physics steps ``first`` to ``stop`` (excluded): per step ``mj_step1``, :meth:`fly`,
        ``mj_step2``, :meth:`own`, :meth:`figures` (renewing the candidate pairs when asked),
        with the cells ``A``, ``b`` and the ``target`` fixed; each stage's time added to
        ``timers`` (flight, physics, estimate, metrics).

        Where the contact gate turns detection off, the steps run in one compiled loop
        (:func:`_run_quiet`: the same kernels, MuJoCo's C functions called directly) when
        :func:`oavc.native.direct_calls_safe` and :func:`~oavc.native.no_callbacks`; it hands
        back the steps it does not fly (one that may touch, one that needs a new period's
        draws) and a step whose candidate pairs must be renewed after its estimate.

        Returns ``(reason, step, status, start)``: DONE (step = stop), CONTACT at ``step`` (its
        metrics written: the caller handles the contacts), FLY_FAILED / OWN_FAILED at ``step``
        with the kernel's status and the step's ``data.time`` before it. :attr:`reached` is
        the first step not completed (also after an exception, a KeyboardInterrupt say).
        """
        plant = self.plant
        model, data = plant.model, plant.data
        step1, step2, clock = mujoco.mj_step1, mujoco.mj_step2, time.perf_counter
        fly, own, figures = self.fly, self.own, self.figures
        flight = physics = estimate = metrics = 0.0
        inner = self._inner  # _run_quiet's flight, physics, estimate, metrics (s)
        reason, step, status, start = DONE, stop, 0, 0.0
        self.reached = first
        gate = plant._contact_gate  # mjDSBL_CONTACT on the steps that cannot touch
        gated = plant.skip_contact_detection and gate.open()
        before = gate.before_step if gated else None
        compiled = (
            gated
            and self._stepped
            and self._direct
            and no_joint_constraints(model)  # writable: a user may set limits after load
            and no_callbacks(self._calls)
        )
        c0 = clock()
        try:
            k = first
            while k < stop:
                start = data.time
                if before is not None:
                    before()
                    if compiled and gate.skipping:  # steps from k in one compiled call
                        c1 = clock()
                        physics += c1 - c0  # the gate's check, the loop
                        if self.realistic and self.ints[_PENDING] == len(self._imu_noise):
                            self._draw()  # the period's draws, as own() takes them
                        c2 = clock()
                        ready = self._pack(target, A, b)  # cells, pairs: False to renew
                        c0 = clock()
                        estimate += c2 - c1
                        metrics += c0 - c2
                        if ready:
                            progress = self._progress
                            progress[0] = -1
                            try:
                                why, k, status, start, checked = _run_quiet(
                                    k, stop, dt, start, plant.timestep, self._calls,
                                    *self._structs, self.work, self.ints, self.plan_pack,
                                    plant._qpos_view, plant._qvel_view, plant._xmat_view,
                                    plant._applied_view, data.sensordata, plant._bad_state,
                                    self._imu_noise, self._fix_noise, self._flags,
                                    self._cell_pack, self._candidates, self._candidate_rows,
                                    self.sim.log.track, *gate._args, inner, progress,
                                )  # fmt: skip
                            except BaseException:
                                # numba checks no signal: an interrupt during the call is
                                # raised as it returns, its result lost; its steps were flown
                                if progress[0] >= 0:
                                    self.reached = int(progress[0])
                                    gate.count(int(progress[1]))
                                    flight += inner[0]
                                    estimate += inner[2]
                                    metrics += inner[3]
                                    physics += inner[1]
                                raise
                            self.reached = k
                            gate.count(checked)
                            c1 = clock()
                            flight += inner[0]
                            physics += c1 - c0 - inner[0] - inner[2] - inner[3]  # with the call
                            estimate += inner[2]
                            metrics += inner[3]
                            c0 = c1
                            if status:  # FLY_FAILED, OWN_FAILED
                                reason, step = why, k
                                break
                            if why == RENEW:  # step k flown and estimated; figures renewed
                                self.renew()
                                figures(k, target, A, b)
                                k += 1
                                self.reached = k
                                c1 = clock()
                                metrics += c1 - c0
                                c0 = c1
                            continue  # DONE at stop; MAY_TOUCH, DRAW: step k from here
                step1(model, data)
                c1 = clock()
                status = fly(k * dt)
                if status:
                    reason, step = FLY_FAILED, k
                    break
                c2 = clock()
                step2(model, data)
                c3 = clock()
                status = own()
                if status:
                    reason, step = OWN_FAILED, k
                    break
                c4 = clock()
                if not figures(k, target, A, b):
                    self.renew()  # a drone left its anchor: the candidate pairs renewed
                    figures(k, target, A, b)
                c5 = clock()
                flight += c2 - c1
                physics += c1 - c0 + c3 - c2
                estimate += c4 - c3
                metrics += c5 - c4
                c0 = c5
                k += 1
                self.reached = k
                self._stepped = True  # a step through the bindings: direct calls from now on
                if data.ncon and plant.in_contact():
                    reason, step = CONTACT, k - 1
                    break
        finally:
            if gated:
                gate.close()
            timers["flight"] += float(flight)
            timers["physics"] += float(physics)
            timers["estimate"] += float(estimate)
            timers["metrics"] += float(metrics)
        return reason, step, status, start

    def fly(self, t: float) -> int:
        """After ``mj_step1``: reference at ``t``, flight controller, command, rotor wrench."""
        plant = self.plant
        return _fly(
            t, self.work, self.ints, self.plan_pack, plant._qvel_view, plant._xmat_view,
            plant._applied_view,
        )  # fmt: skip

    def own(self) -> int:
        """After ``mj_step2``: motor lag, the true state, the on-board estimate, finite check."""
        plant = self.plant
        if self.realistic and self.ints[_PENDING] == len(self._imu_noise):
            self._draw()
        return _own(
            self.work, self.ints, plant._qpos_view, plant._qvel_view, plant.data.sensordata,
            plant._bad_state, self._imu_noise, self._fix_noise,
        )  # fmt: skip

    def _draw(self) -> None:
        """The normal draws of the steps to the next fix, as the estimator's (its own stream:
        drawn before a step's estimate, they are the same values as after its physics)."""
        onboard = self.onboard
        onboard.step_count = int(self.ints[_COUNT])
        onboard._draw_period()
        self._pending = onboard._pending
        self._imu_noise, self._fix_noise = self._pending
        self.ints[_PENDING] = 0

    def figures(self, step: int, target, A, b) -> bool:
        """The step metrics of step ``step`` into the log's arrays; False when the candidate
        pairs must be renewed first (:meth:`renew`)."""
        return self._pack(target, A, b) and _step_figures(
            step, self.work, self.ints, self._flags, self._cell_pack, self._candidates,
            self._candidate_rows, self.sim.log.track,
        )  # fmt: skip

    def _pack(self, target, A, b) -> bool:
        """Pack the cells and the metrics' candidate pairs for :func:`_step_figures` where they
        changed; False when the pairs must be renewed first (:meth:`renew`)."""
        if A is not self._cells or target is not self._target:
            self._cells, self._target = A, target
            self._cell_pack = _pack_cells(
                np.ascontiguousarray(target, dtype=np.float64),
                np.ascontiguousarray(A, dtype=np.float64),
                np.ascontiguousarray(b, dtype=np.float64),
            )
        metrics = self.metrics
        if metrics._anchor is None:
            return False
        if metrics._anchor is not self._anchor:  # renewed: pack the candidate pairs
            self._anchor = metrics._anchor
            agent_of, cx, cy, reach, first, second, pair_reach = metrics._kernel_pairs
            self._candidates = np.concatenate(
                [metrics._anchor_xy.ravel(), cx, cy, reach, pair_reach]
            )
            self._candidate_rows = np.concatenate(
                [[agent_of.size, first.size], agent_of, first, second]
            ).astype(np.int64)
        return True

    def renew(self) -> None:
        """Renew the metrics' candidate pairs at the current true positions."""
        xy = np.ascontiguousarray(self.views["true_position"][:, :2])
        self.metrics._refresh(xy[:, 0] + 1j * xy[:, 1])

    # ------------------------------------------------------------------ what Python sees
    def truth(self) -> DroneState:
        """The true state after the last step (fresh arrays, as ``Plant.state``)."""
        v = self.views
        return DroneState(
            position=v["true_position"].copy(),
            velocity=v["true_velocity"].copy(),
            rotation=v["true_rotation"].copy(),
            quaternion=v["true_quaternion"].copy(),
            angular_velocity=v["true_angular"].copy(),
            thrust=v["thrust"].copy(),
        )

    def state(self, truth: DroneState) -> OwnState | DroneState:
        """The on-board estimate after the last step (fresh arrays, as the estimator's; the
        ``truth`` object itself when the estimate is the truth)."""
        if not self.realistic:
            return truth
        v = self.views
        kinematics = v["kinematics"].copy()
        return OwnState(
            kinematics[0], kinematics[1], v["own_rotation"].copy(), v["own_quaternion"].copy(),
            kinematics[2],
        )  # fmt: skip


@njit(cache=True)
def _v1(work, ints, field, a):  # pragma: no cover - compiled
    at = ints[field]
    return work[at : at + a]


@njit(cache=True)
def _v2(work, ints, field, a, b):  # pragma: no cover - compiled
    at = ints[field]
    return work[at : at + a * b].reshape((a, b))


@njit(cache=True)
def _v3(work, ints, field, a, b, c):  # pragma: no cover - compiled
    at = ints[field]
    return work[at : at + a * b * c].reshape((a, b, c))


@njit(cache=True)
def _fly(
    t, work, ints, plan, qvel, rotations, applied
):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.fly`: ``Plan.reference``, ``FlightController.__call__``,
    ``Plant.command`` and the rotor wrench of ``Plant._step_rotors`` with the rotor drag
    ``-k v``; a status code (0, or the first check that failed, nothing written after it)."""
    n = ints[_N]
    t0, dt = plan[0], plan[1]
    start_time = plan[2 : 2 + n]
    rows = (plan.size - 2 - n) // (6 * n)  # horizon + 1
    size = n * rows * 2
    position = plan[2 + n : 2 + n + size].reshape((n, rows, 2))
    velocity_table = plan[2 + n + size : 2 + n + 2 * size].reshape((n, rows, 2))
    accel_table = plan[2 + n + 2 * size : 2 + n + 3 * size].reshape((n, rows, 2))
    if not t >= t0 - 1e-9:
        return REFERENCE_EARLY
    ref = _v3(work, ints, _REFERENCE, 3, n, 2)
    _reference(t, start_time, dt, position, velocity_table, accel_table, ref)
    if ints[_REALISTIC]:
        kinematics = _v3(work, ints, _KINEMATICS, 3, n, 3)
        own_p, own_v, own_w = kinematics[0], kinematics[1], kinematics[2]
        own_r = _v3(work, ints, _OWN_ROTATION, n, 3, 3)
    else:
        own_p = _v2(work, ints, _TRUE_POSITION, n, 3)
        own_v = _v2(work, ints, _TRUE_VELOCITY, n, 3)
        own_w = _v2(work, ints, _TRUE_ANGULAR, n, 3)
        own_r = _v3(work, ints, _TRUE_ROTATION, n, 3, 3)
    thrusts = _v2(work, ints, _THRUSTS, n, 4)
    if _control(
        own_p, own_v, own_r, own_w, ref[0], ref[1], ref[2], _v1(work, ints, _GAINS, 12),
        _v2(work, ints, _THRUST_MAP, 20, 4), _v2(work, ints, _WRENCH_MAP, 20, 4),
        _v2(work, ints, _MIXER, 4, 4), _v1(work, ints, _DIRECTION, 4),
        _v2(work, ints, _MOTOR, n, 4), _v2(work, ints, _FEATURES, n, 20), thrusts,
    ):  # fmt: skip
        return FLIGHT_NOT_FINITE
    misc = _v1(work, ints, _MISC, 4)
    if not _clip_finite(thrusts, misc[0], _v2(work, ints, _COMMAND, n, 4)):
        return COMMAND_NOT_FINITE
    rows = n if misc[2] != 0.0 else 0  # RotorDrag: -k v, world frame (v: qvel after mj_step1)
    force = _v2(work, ints, _FORCE, rows, 3)
    drag = _v2(work, ints, _DRAG, n, 3)
    for d in range(rows):
        for k in range(3):
            force[d, k] = -drag[d, k] * qvel[6 * d + k]
    _joint_wrench(
        rotations, _v2(work, ints, _THRUST, n, 4), _v3(work, ints, _MOMENT_MAPS, n, 4, 3), force,
        applied,
    )  # fmt: skip
    return 0


@njit(cache=True)
def _own(
    work, ints, qpos, qvel, sensordata, bad, imu_noise, fix_noise
):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.own`: the motor lag, MuJoCo's bad-state counts (``Plant.step``), the
    state read (``Plant.state``), ``OnboardEstimator.step_imu`` (the period's draws
    ``imu_noise`` row ``ints[_PENDING]``, the fix's when the step count reaches a multiple of
    the fix period) and ``finite_estimate``."""
    n = ints[_N]
    misc = _v1(work, ints, _MISC, 4)
    _lag(_v2(work, ints, _THRUST, n, 4), _v2(work, ints, _COMMAND, n, 4), misc[1])
    if bad[0] or bad[1] or bad[2]:
        return DIVERGED
    position = _v2(work, ints, _TRUE_POSITION, n, 3)
    velocity = _v2(work, ints, _TRUE_VELOCITY, n, 3)
    rotation = _v3(work, ints, _TRUE_ROTATION, n, 3, 3)
    _read_state(
        qpos, qvel, position, velocity, _v2(work, ints, _TRUE_QUATERNION, n, 4),
        _v2(work, ints, _TRUE_ANGULAR, n, 3), rotation,
    )  # fmt: skip
    if not ints[_REALISTIC]:
        return 0 if _all_finite(position, velocity) else ESTIMATE_NOT_FINITE
    readings = _v3(work, ints, _READINGS, 2, n, 3)  # Plant.imu: gyro and accelerometer, body
    for d in range(n):
        for k in range(3):
            readings[0, d, k] = sensordata[ints[_SENSORS + 3 * d + k]]
            readings[1, d, k] = sensordata[ints[_SENSORS + 3 * n + 3 * d + k]]
    noise = imu_noise[ints[_PENDING]]
    ints[_PENDING] += 1
    ints[_COUNT] += 1
    due = ints[_COUNT] % ints[_EVERY] == 0
    kinematics = _v3(work, ints, _KINEMATICS, 3, n, 3)
    _imu_step(
        rotation, position, readings[0], readings[1], noise,
        fix_noise if due else _v3(work, ints, _NO_FIX_NOISE, 2, n, 3), due,
        _v2(work, ints, _ACCEL_BIAS, n, 3), _v2(work, ints, _GYRO_BIAS, n, 3),
        _v2(work, ints, _ATTITUDE_ERROR, n, 3), _v2(work, ints, _FIX_ERROR, n, 3),
        _v3(work, ints, _X, n, 3, 4), _v2(work, ints, _P, 4, 4), _v2(work, ints, _F, 4, 4),
        _v1(work, ints, _B, 4), _v2(work, ints, _Q, 4, 4), _v1(work, ints, _SCALARS, 9),
        kinematics, _v3(work, ints, _OWN_ROTATION, n, 3, 3),
        _v2(work, ints, _OWN_QUATERNION, n, 4),
    )  # fmt: skip
    return 0 if _all_finite(kinematics[0], kinematics[1]) else ESTIMATE_NOT_FINITE


@njit(cache=True)
def _run_quiet(
    first, stop, dt, start, timestep, calls, model, data, work, ints, plan, qpos, qvel,
    rotations, applied, sensordata, bad, imu_noise, fix_noise, flags, cells, candidates,
    candidate_rows, track, gate_qpos, gate_qvel, gate_ints, gate_floats, times, progress,
):  # pragma: no cover - compiled; tested against the general path  # fmt: skip
    """:meth:`FastPath.run`'s steps ``first`` (its contact detection already off) to ``stop``
    in one call, each ``mj_step1``, :func:`_fly`, ``mj_step2``, :func:`_own`,
    :func:`_step_figures` (MuJoCo's functions and the clock at ``calls``,
    :func:`oavc.native.addresses`; ``model``, ``data``: the structs' addresses). Before each
    later step, the contact bound on the live ``qpos`` (:func:`oavc.contact_bound._may_touch`):
    a step it cannot skip (MAY_TOUCH) or that needs a new period's draws (DRAW) is handed back
    unflown; RENEW: the step flown and estimated, its
    figures to be written after the candidate pairs are renewed. No contact can arise on these
    steps (detection off: ``ncon`` stays 0). ``start``: ``data.time`` before ``first``,
    advanced as MuJoCo advances it. Writes the stage times (flight, physics, estimate,
    metrics; s) into ``times``; returns ``(reason, step, status, start, checked)``, ``checked``
    the steps after ``first`` the bound let skip detection, and writes ``step`` and ``checked``
    into ``progress`` too (the caller's record if an interrupt is raised as the call returns)."""
    step1, step2, clock, clock_id = calls[STEP1], calls[STEP2], calls[CLOCK], calls[CLOCK_ID]
    flight = physics = estimate = metrics = 0
    reason, status, k = DONE, 0, first
    realistic = ints[_REALISTIC] != 0
    c0 = clock_ns(clock, clock_id)
    while k < stop:
        if k > first:
            if _may_touch_packed(gate_qpos, gate_qvel, gate_ints, gate_floats):
                reason = MAY_TOUCH
                break
            if realistic and ints[_PENDING] == imu_noise.shape[0]:
                reason = DRAW
                break
        call_step(step1, model, data)
        c1 = clock_ns(clock, clock_id)
        status = _fly(k * dt, work, ints, plan, qvel, rotations, applied)
        if status:
            reason = FLY_FAILED
            break
        c2 = clock_ns(clock, clock_id)
        call_step(step2, model, data)
        c3 = clock_ns(clock, clock_id)
        status = _own(work, ints, qpos, qvel, sensordata, bad, imu_noise, fix_noise)
        if status:
            reason = OWN_FAILED
            break
        c4 = clock_ns(clock, clock_id)
        renew = not _step_figures(
            k, work, ints, flags, cells, candidates, candidate_rows, track
        )  # fmt: skip
        c5 = clock_ns(clock, clock_id)
        flight += c2 - c1
        physics += c1 - c0 + c3 - c2
        estimate += c4 - c3
        metrics += c5 - c4
        c0 = c5
        if renew:
            reason = RENEW
            break
        start += timestep
        k += 1
    times[0], times[1], times[2], times[3] = (
        flight * 1e-9,
        physics * 1e-9,
        estimate * 1e-9,
        metrics * 1e-9,
    )
    # step k's bound was counted here if step k ran (RENEW, a failure); else by the caller
    checked = k - first if reason == RENEW or status else k - first - 1
    progress[0], progress[1] = k, checked
    return reason, k, status, start, checked


@njit(cache=True)
def _pack_cells(target, A, b):  # pragma: no cover - compiled; tested against the uncut cells
    """The target and the cells ``A`` (n, K, 2), ``b`` (n, K) for :func:`_step_figures`, cut
    after the last row any cell uses: the padding rows ``0 . p <= b`` behind it (value 0, an
    overflow when ``b < 0``) become one padding row per cell (``b`` -1 if any was an overflow,
    else 1). The figures are the same bits: a padding row adds ``max(worst, 0)`` to the running
    maximum, which is the same after one such row as after many."""
    n, k = b.shape
    used = 0
    for i in range(n):
        for r in range(k):
            if A[i, r, 0] != 0.0 or A[i, r, 1] != 0.0:
                used = max(used, r + 1)
    rows = used + 1 if used < k else k
    pack = np.empty(2 + 3 * n * rows)
    pack[0], pack[1] = target[0], target[1]
    cut_A = pack[2 : 2 + 2 * n * rows].reshape((n, rows, 2))
    cut_b = pack[2 + 2 * n * rows :].reshape((n, rows))
    for i in range(n):
        for r in range(used):
            cut_A[i, r, 0], cut_A[i, r, 1], cut_b[i, r] = A[i, r, 0], A[i, r, 1], b[i, r]
        if rows > used:  # the padding tail as one row, an overflow if any of it is one
            overflow = False
            for r in range(used, k):
                overflow = overflow or b[i, r] < 0.0
            cut_A[i, used, 0], cut_A[i, used, 1] = 0.0, 0.0
            cut_b[i, used] = -1.0 if overflow else 1.0
    return pack


@njit(cache=True)
def _step_figures(
    step, work, ints, flags, cells, candidates, candidate_rows, track
):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.figures`: ``StepMetrics.__call__`` at the true positions and
    ``RunLog.step`` (Python's ``min``/``max`` on the running figures); False when a drone left
    its anchor (nothing written)."""
    n = ints[_N]
    xy = _v2(work, ints, _XY, n, 2)
    position = _v2(work, ints, _TRUE_POSITION, n, 3)
    for d in range(n):
        xy[d, 0] = position[d, 0]
        xy[d, 1] = position[d, 1]
    rows = (cells.size - 2) // (3 * n)
    A = cells[2 : 2 + 2 * n * rows].reshape((n, rows, 2))
    b = cells[2 + 2 * n * rows :].reshape((n, rows))
    k_obstacle, k_agent = candidate_rows[0], candidate_rows[1]
    agent_of = candidate_rows[2 : 2 + k_obstacle]
    first = candidate_rows[2 + k_obstacle : 2 + k_obstacle + k_agent]
    second = candidate_rows[2 + k_obstacle + k_agent : 2 + k_obstacle + 2 * k_agent]
    anchor = candidates[: 2 * n].reshape((n, 2))
    at = 2 * n
    cx = candidates[at : at + k_obstacle]
    cy = candidates[at + k_obstacle : at + 2 * k_obstacle]
    reach = candidates[at + 2 * k_obstacle : at + 3 * k_obstacle]
    pair_reach = candidates[at + 3 * k_obstacle : at + 3 * k_obstacle + k_agent]
    out = _v1(work, ints, _OUT, 5)
    if not _figures(
        xy, cells[0], cells[1], A, b, anchor, _v1(work, ints, _MISC, 4)[3],
        (agent_of, cx, cy, reach, first, second, pair_reach), _v1(work, ints, _ALLOWANCE, n),
        flags[0], out, _v1(work, ints, _EXCURSIONS, n), flags[1],
    ):  # fmt: skip
        return False
    stats = _v1(work, ints, _STATS, 7)
    obstacle, agent = out[0], out[1]
    track[step] = out[2]
    stats[LAST_OBSTACLE] = obstacle
    stats[LAST_AGENT] = agent
    stats[N_LOGGED] = step + 1
    if obstacle < stats[MIN_OBSTACLE]:
        stats[MIN_OBSTACLE] = obstacle
    if agent < stats[MIN_AGENT]:
        stats[MIN_AGENT] = agent
    if out[3] > stats[MAX_EXCURSION]:
        stats[MAX_EXCURSION] = out[3]
    stats[CELL_EXITS] += out[4]
    return True


__all__ = ["FastPath"]
