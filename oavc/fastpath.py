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

Each kernel calls the very kernels of the general path (:func:`oavc.plant._joint_wrench`,
:func:`controllers.flight._control`, :func:`oavc.onboard._imu_step`, :func:`oavc.metrics._figures`,
...) in the general path's order on the same numbers, so the two paths give bit-identical
trajectories (tests/test_fastpath.py flies both). The flight controller runs after ``mj_step1``
instead of before it: ``mj_step1`` reads nothing it writes (the command acts through the motor
lag after ``mj_step2``; the wrench uses the lagged thrusts).

The arrays a step reads and writes are made once (views into ``MjData`` and the stages' own
state) and handed to the kernels packed in a few tuples; nothing is allocated per step. The truth
and the estimate of the last step live in this object's buffers: :meth:`truth` and :meth:`state`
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

import numpy as np
from numba import njit

from oavc.controllers.base import Plan, _reference
from oavc.controllers.flight import FlightController, _control
from oavc.faults.rotor_drag import RotorDrag
from oavc.metrics import _figures
from oavc.onboard import OwnState, _all_finite, _imu_step
from oavc.plant import DroneState, _clip_finite, _joint_wrench, _lag, _read_state

#: Status codes of the kernels (0: the step went through).
REFERENCE_EARLY, FLIGHT_NOT_FINITE, COMMAND_NOT_FINITE = 1, 2, 3
DIVERGED, ESTIMATE_NOT_FINITE = 1, 2
#: ``stats`` of :func:`_step_figures`: the log's running figures (:class:`oavc.runlog.RunLog`).
LAST_OBSTACLE, LAST_AGENT, MIN_OBSTACLE, MIN_AGENT, MAX_EXCURSION, CELL_EXITS, N_LOGGED = range(7)


class FastPath:
    """The per-step kernels of one :class:`oavc.loop.Simulation` and their packed arrays.

    Build with :meth:`build` (None when the run needs the general path). The loop calls
    :meth:`load` before a run of fast steps and :meth:`store` after it (whenever Python objects
    must see the state), and per physics step ``mj_step1``, :meth:`fly`, ``mj_step2``,
    :meth:`own`, :meth:`figures`.
    """

    def __init__(self, sim) -> None:
        n = sim.n
        self.n, self.sim = n, sim
        self.plant, self.onboard, self.metrics = sim.plant, sim.onboard, sim.metrics
        self.realistic = not sim.onboard.perfect
        # the truth after the last step (the DroneState fields but the thrust)
        self.true_position, self.true_velocity, self.true_angular = np.zeros((3, n, 3))
        self.true_quaternion, self.true_rotation = np.zeros((n, 4)), np.zeros((n, 3, 3))
        if self.realistic:  # the estimate: position, velocity, measured angular velocity
            self.kinematics = np.zeros((3, n, 3))
            self.own_rotation, self.own_quaternion = np.zeros((n, 3, 3)), np.zeros((n, 4))
        self.reference = np.zeros((3, n, 2))
        self.thrusts = np.zeros((n, 4))
        self.xy = np.zeros((n, 2))
        self.stats = np.zeros(7)
        self.counters = np.zeros(3, dtype=np.int64)  # pending row, step count, fix period
        self.plan_pack = None  # set by set_plan
        self._cells = self._target = None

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
        return cls(sim)

    # ------------------------------------------------------------------ runs of fast steps
    def load(self) -> None:
        """Pack the arrays of the stages and take what the general path keeps in Python objects
        (the estimator's counters and draws, the log's running figures): before fast steps."""
        sim, n = self.sim, self.n
        plant, flight, onboard, log = sim.plant, sim.flight, self.onboard, sim.log
        truth, state = sim.truth, sim.state  # what the next step starts from
        for buffer, value in (
            (self.true_position, truth.position), (self.true_velocity, truth.velocity),
            (self.true_angular, truth.angular_velocity), (self.true_quaternion, truth.quaternion),
            (self.true_rotation, truth.rotation),
        ):  # fmt: skip
            buffer[...] = value
        if self.realistic:
            self.kinematics[:] = state.position, state.velocity, state.angular_velocity
            self.own_rotation[...] = state.rotation
            self.own_quaternion[...] = state.quaternion
        true = (
            self.true_position, self.true_velocity, self.true_quaternion, self.true_angular,
            self.true_rotation,
        )  # fmt: skip
        self._own_head = (
            plant._thrust, plant._command, float(plant._lag_factor), plant._bad_state,
            plant._qpos_view, plant._qvel_view, true,
        )  # fmt: skip
        if self.realistic:
            own = (self.kinematics[0], self.kinematics[1], self.own_rotation, self.kinematics[2])
            flt = onboard.filter
            self.counters[:] = onboard._pending_next, onboard.step_count, flt.every
            self._pending = onboard._pending
            self._left = 0 if self._pending is None else len(self._pending[0]) - self.counters[0]
            self._estimator = (
                onboard.accel_bias, onboard.gyro_bias, onboard.attitude_error, onboard.fix_error,
                onboard.x, flt.P, flt.F, flt.B, flt.Q, onboard._kernel_scalars,
                onboard._no_fix_noise,
            )  # fmt: skip
            self._sensors = (
                plant.data.sensordata,
                np.ascontiguousarray(plant._gyro_idx, dtype=np.intp),
                np.ascontiguousarray(plant._accel_idx, dtype=np.intp),
            )
            self._own_outputs = (self.kinematics, self.own_rotation, self.own_quaternion)
            if self._pending is not None:
                self._own_tail = self._tail()
        else:
            own = (self.true_position, self.true_velocity, self.true_rotation, self.true_angular)
        drag = plant._force_hook
        coefficients = np.zeros((0, 3))
        if drag is not None:  # RotorDrag (build): -k v, k per axis
            coefficients = np.ascontiguousarray(
                np.broadcast_to(np.asarray(drag.coefficients, dtype=float), (n, 3))
            )
        self._fly_pack = (
            own,
            (
                flight._kernel_gains, flight._thrust_map, flight._wrench_map, flight.mixer,
                flight._collective_direction, flight.motor_thrust, flight._kernel_features,
                self.thrusts, self.reference,
            ),
            (
                float(plant.params.thrust_max), plant._command, plant._xmat_view, plant._thrust,
                plant._moment_maps, coefficients, plant._qvel_view,
                np.zeros((len(coefficients), 3)), plant._applied_view,
            ),
        )  # fmt: skip
        stats = self.stats
        stats[LAST_OBSTACLE] = log.last_obstacle_clearance
        stats[LAST_AGENT] = log.last_agent_clearance
        stats[MIN_OBSTACLE] = log.min_obstacle_clearance
        stats[MIN_AGENT] = log.min_agent_clearance
        stats[MAX_EXCURSION] = log.max_excursion
        stats[CELL_EXITS] = log.cell_exits
        stats[N_LOGGED] = log.n_logged
        allowance = sim._allowance
        if isinstance(allowance, np.ndarray):  # one per drone (drones of different sizes)
            allowances = np.ascontiguousarray(allowance, dtype=np.float64).reshape(n)
        else:
            allowances = np.full(n, float(allowance))
        self._log_pack = (self.xy, self.true_position, log.track, stats, allowances, sim.outside)
        self._cells = self._target = None

    def _tail(self) -> tuple:
        imu_noise, fix_noise = self._pending
        return (self.counters, *self._own_outputs, *self._sensors, imu_noise, fix_noise,
                *self._estimator)  # fmt: skip

    def store(self) -> None:
        """Give the Python objects what the fast steps changed (the inverse of :meth:`load`)."""
        log = self.sim.log
        if self.realistic:
            onboard = self.onboard
            onboard._pending_next = int(self.counters[0])
            onboard.step_count = int(self.counters[1])
            onboard._pending = self._pending
        stats = self.stats
        log.last_obstacle_clearance = float(stats[LAST_OBSTACLE])
        log.last_agent_clearance = float(stats[LAST_AGENT])
        log.min_obstacle_clearance = float(stats[MIN_OBSTACLE])
        log.min_agent_clearance = float(stats[MIN_AGENT])
        log.max_excursion = float(stats[MAX_EXCURSION])
        log.cell_exits = int(stats[CELL_EXITS])
        log.n_logged = int(stats[N_LOGGED])

    def set_plan(self, plan) -> bool:
        """Pack the controller's ``plan`` for :meth:`fly`; False (nothing packed) when it is not
        a plain :class:`~controllers.base.Plan`, whose reference the kernel evaluates."""
        if type(plan) is not Plan:
            self.plan_pack = None
            return False
        self.plan_pack = (
            float(plan.t0),
            np.ascontiguousarray(plan.start_time, dtype=np.float64),
            float(plan.dt),
            np.ascontiguousarray(plan.position, dtype=np.float64),
            np.ascontiguousarray(plan._velocity_table, dtype=np.float64),
            np.ascontiguousarray(plan._accel_table, dtype=np.float64),
        )
        return True

    # ------------------------------------------------------------------ one step
    def fly(self, t: float) -> int:
        """After ``mj_step1``: reference at ``t``, flight controller, command, rotor wrench."""
        return _fly(t, self.plan_pack, self._fly_pack)

    def own(self) -> int:
        """After ``mj_step2``: motor lag, the true state, the on-board estimate, finite check."""
        if not self.realistic:
            return _own_truth(self._own_head)
        if self._left == 0:  # the draws of the steps to the next fix, as the estimator takes them
            onboard = self.onboard
            onboard.step_count = int(self.counters[1])
            onboard._draw_period()
            self._pending = onboard._pending
            self.counters[0] = 0
            self._left = len(self._pending[0])
            self._own_tail = self._tail()
        self._left -= 1
        return _own(self._own_head, self._own_tail)

    def figures(self, step: int, target, A, b) -> bool:
        """The step metrics of step ``step`` into the log's arrays; False when the candidate
        pairs must be renewed first (:meth:`renew`)."""
        if A is not self._cells or target is not self._target:
            self._cells, self._target = A, target
            self._cell_pack = (
                np.ascontiguousarray(target, dtype=np.float64),
                np.ascontiguousarray(A, dtype=np.float64),
                np.ascontiguousarray(b, dtype=np.float64),
            )
        metrics = self.metrics
        if metrics._anchor is None:
            return False
        return _step_figures(
            step, self._log_pack, self._cell_pack,
            (metrics._anchor_xy, metrics._slack, metrics._kernel_pairs),
        )  # fmt: skip

    def renew(self) -> None:
        """Renew the metrics' candidate pairs at the current true positions."""
        xy = np.ascontiguousarray(self.true_position[:, :2])
        self.metrics._refresh(xy[:, 0] + 1j * xy[:, 1])

    # ------------------------------------------------------------------ what Python sees
    def truth(self) -> DroneState:
        """The true state after the last step (fresh arrays, as ``Plant.state``)."""
        return DroneState(
            position=self.true_position.copy(),
            velocity=self.true_velocity.copy(),
            rotation=self.true_rotation.copy(),
            quaternion=self.true_quaternion.copy(),
            angular_velocity=self.true_angular.copy(),
            thrust=self.plant._thrust.copy(),
        )

    def state(self, truth: DroneState) -> OwnState | DroneState:
        """The on-board estimate after the last step (fresh arrays, as the estimator's; the
        ``truth`` object itself when the estimate is the truth)."""
        if not self.realistic:
            return truth
        kinematics = self.kinematics.copy()
        return OwnState(
            kinematics[0], kinematics[1], self.own_rotation.copy(), self.own_quaternion.copy(),
            kinematics[2],
        )  # fmt: skip


@njit(cache=True)
def _fly(t, plan, pack):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.fly`: ``Plan.reference``, ``FlightController.__call__``,
    ``Plant.command`` and the rotor wrench of ``Plant._step_rotors`` with the rotor drag
    ``-k v``; a status code (0, or the first check that failed, nothing written after it)."""
    t0, start_time, dt, position, velocity_table, accel_table = plan
    own, controller, rotor = pack
    gains, thrust_map, wrench_map, mixer, direction, motor, features, thrusts, ref = controller
    thrust_max, command, rotations, thrust, moment_maps, drag, qvel, force, applied = rotor
    if not t >= t0 - 1e-9:
        return REFERENCE_EARLY
    _reference(t, start_time, dt, position, velocity_table, accel_table, ref)
    if _control(
        own[0], own[1], own[2], own[3], ref[0], ref[1], ref[2], gains, thrust_map, wrench_map,
        mixer, direction, motor, features, thrusts,
    ):  # fmt: skip
        return FLIGHT_NOT_FINITE
    if not _clip_finite(thrusts, thrust_max, command):
        return COMMAND_NOT_FINITE
    for d in range(force.shape[0]):  # RotorDrag: -k v, world frame (v: qvel after mj_step1)
        for k in range(3):
            force[d, k] = -drag[d, k] * qvel[6 * d + k]
    _joint_wrench(rotations, thrust, moment_maps, force, applied)
    return 0


@njit(cache=True)
def _own_truth(head):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.own` without an estimator: the motor lag, MuJoCo's bad-state counts
    (``Plant.step``), the state read (``Plant.state``), ``finite_estimate`` of the truth."""
    thrust, command, lag, bad, qpos, qvel, true = head
    _lag(thrust, command, lag)
    if bad[0] or bad[1] or bad[2]:
        return DIVERGED
    position, velocity, quaternion, angular, rotation = true
    _read_state(qpos, qvel, position, velocity, quaternion, angular, rotation)
    return 0 if _all_finite(position, velocity) else ESTIMATE_NOT_FINITE


@njit(cache=True)
def _own(head, tail):  # pragma: no cover - compiled; tested against the general path
    """:meth:`FastPath.own`: as :func:`_own_truth`, with ``OnboardEstimator.step_imu`` (the
    period's draws ``imu_noise`` row ``counters[0]``, the fix's when the step count reaches a
    multiple of ``counters[2]``) and ``finite_estimate`` of the estimate."""
    thrust, command, lag, bad, qpos, qvel, true = head
    _lag(thrust, command, lag)
    if bad[0] or bad[1] or bad[2]:
        return DIVERGED
    position, velocity, quaternion, angular, rotation = true
    _read_state(qpos, qvel, position, velocity, quaternion, angular, rotation)
    (
        counters, kinematics, own_rotation, own_quaternion, sensordata, gyro_idx, accel_idx,
        imu_noise, fix_noise, accel_bias, gyro_bias, attitude_error, fix_error, x, P, F, B, Q,
        scalars, no_fix_noise,
    ) = tail  # fmt: skip
    n = position.shape[0]
    readings = np.empty((2, n, 3))  # Plant.imu: the gyro and the accelerometer, body frame
    for d in range(n):
        for k in range(3):
            readings[0, d, k] = sensordata[gyro_idx[d, k]]
            readings[1, d, k] = sensordata[accel_idx[d, k]]
    noise = imu_noise[counters[0]]
    counters[0] += 1
    counters[1] += 1
    due = counters[1] % counters[2] == 0
    _imu_step(
        rotation, position, readings[0], readings[1], noise, fix_noise if due else no_fix_noise,
        due, accel_bias, gyro_bias, attitude_error, fix_error, x, P, F, B, Q, scalars,
        kinematics, own_rotation, own_quaternion,
    )  # fmt: skip
    return 0 if _all_finite(kinematics[0], kinematics[1]) else ESTIMATE_NOT_FINITE


@njit(cache=True)
def _step_figures(step, log, cells, candidates):  # pragma: no cover - compiled; tested
    """:meth:`FastPath.figures`: ``StepMetrics.__call__`` at the true positions and
    ``RunLog.step`` (Python's ``min``/``max`` on the running figures); False when a drone left
    its anchor (nothing written)."""
    xy, position, track, stats, allowance, outside = log
    target, A, b = cells
    anchor, slack, pairs = candidates
    for d in range(xy.shape[0]):
        xy[d, 0] = position[d, 0]
        xy[d, 1] = position[d, 1]
    n = xy.shape[0]
    out = np.empty(5)
    excursions, empty = np.empty(n), np.empty(n, dtype=np.bool_)
    if not _figures(
        xy, target[0], target[1], A, b, anchor, slack, pairs, allowance, outside, out,
        excursions, empty,
    ):  # fmt: skip
        return False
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
