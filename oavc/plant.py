"""The MuJoCo plant: N quadrotors driven by per-rotor thrust commands, with contacts classified.

Two actuation modes produce the same physics:

``"actuators"``
    The robot file's four site actuators per drone (gear ``0 0 1 0 0 +-k``, first-order lag
    ``filterexact``). Costly at many drones: MuJoCo's site transmissions grow with
    actuators x degrees of freedom.
``"xfrc"`` (default, fast)
    The scene compiled without actuators; the same rotor forces and yaw torques are summed into one
    world-frame force and torque per drone at its centre of mass (MuJoCo's ``xfrc_applied``
    convention) every physics step, between ``mj_step1`` and ``mj_step2`` so that they use the
    current attitude. The motor lag is integrated exactly like ``filterexact``:
    ``f <- f + (f_cmd - f) (1 - exp(-dt / tau))`` after each step.

Perturbations (none by default; :mod:`oavc.faults` attaches wind, thrust noise and the like with
:meth:`Plant.perturb`, the plant knows no effect by name), called every physics step after
``mj_step1``:

thrust
    ``thrust(t, produced) -> acting``: the rotor thrusts that act on the bodies (N, shape (n, 4))
    given the ones the motors produce after their lag. In ``"xfrc"`` mode the rotor wrench is built
    from ``acting``; in ``"actuators"`` mode the actuators apply ``produced`` and the difference
    ``acting - produced`` is added through the same rotor wrench map (at the centre of mass). The
    motor state itself is not changed.
force
    ``force(t, position, velocity) -> F``: extra world-frame forces on the drones' centres of mass
    (N, shape (n, 3)), given their positions (m) and velocities (m/s), each shape (n, 3).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import mujoco
import numpy as np
from numba import njit

from oavc.contact_bound import ContactGate
from oavc.controllers.vehicle import VehicleParams
from oavc.world import World, collision_radius  # noqa: F401 (public here too)

ACTUATION_MODES = ("xfrc", "actuators")
ThrustHook = Callable[[float, np.ndarray], np.ndarray]  # (t, produced (n, 4)) -> acting, N
ForceHook = Callable[[float, np.ndarray, np.ndarray], np.ndarray]  # (t, p, v) -> F (n, 3), N
CONTACT_KINDS = ("drone-obstacle", "drone-drone", "drone-floor")
_BAD_STATE_WARNINGS = slice(
    int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQACC) + 1
)


class PhysicsDiverged(RuntimeError):
    """MuJoCo met a non-finite or huge state and reset it (the simulation is unstable).

    Typically a ``physics.timestep`` too coarse for the scene. The run ends with status
    ``error`` and this message (:meth:`Plant.step`).

    Parameters
    ----------
    time : float
        Simulation time of the step that diverged, s.
    counts : np.ndarray
        MuJoCo's warning counts of bad positions, velocities and accelerations.
    """

    def __init__(self, time: float, counts):
        what = [
            name
            for name, c in zip(("position", "velocity", "acceleration"), counts, strict=True)
            if c
        ]
        super().__init__(
            f"physics diverged at t = {time:.4f} s (MuJoCo found a non-finite or huge "
            f"{'/'.join(what)} and reset the state); a smaller physics.timestep may help"
        )
        self.time = time


@dataclass(frozen=True)
class DroneState:
    """State of all drones at one instant.

    Attributes
    ----------
    position : np.ndarray
        Centre of mass, world frame, m, shape (n, 3).
    velocity : np.ndarray
        Linear velocity, world frame, m/s, shape (n, 3).
    rotation : np.ndarray
        Body-to-world rotation matrices, shape (n, 3, 3).
    quaternion : np.ndarray
        Attitude (w, x, y, z), MuJoCo order, shape (n, 4).
    angular_velocity : np.ndarray
        Angular velocity, BODY frame, rad/s, shape (n, 3).
    thrust : np.ndarray
        Current (lagged) rotor thrusts, N, shape (n, 4).
    """

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray
    thrust: np.ndarray


@dataclass(frozen=True)
class Contact:
    """One MuJoCo contact between a drone and something (touching: distance <= 0).

    Attributes
    ----------
    time : float
        Simulation time, s.
    kind : str
        ``"drone-obstacle"``, ``"drone-drone"`` or ``"drone-floor"``.
    position : np.ndarray
        Contact point, world frame, m, shape (3,).
    penetration : float
        Penetration depth, m (>= 0).
    geom1, geom2 : str
        Names of the two geoms (drone geom first unless both are drones).
    drones : tuple of int
        Indices of the drones involved (sorted).
    obstacle : int or None
        Obstacle index for ``"drone-obstacle"``, else None.
    """

    time: float
    kind: str
    position: np.ndarray
    penetration: float
    geom1: str
    geom2: str
    drones: tuple[int, ...]
    obstacle: int | None


class Plant:
    """N quadrotors in a MuJoCo world, commanded by per-rotor thrusts.

    Parameters
    ----------
    world : World
        The scene from :func:`oavc.world.build_world`.
    actuation : {"xfrc", "actuators"}
        How rotor forces reach the bodies (module docstring).
    motor_time_constant : float, optional
        The true motor time constant, s, in place of the robot file's (studies of the vehicle
        range, e.g. 0.015-0.07 s); ``params`` then reports it. The controllers keep their own
        nominal motor model and never read it.

    Perturbations (wind, thrust noise, ...) are attached afterwards with :meth:`perturb`.

    Attributes
    ----------
    skip_contact_detection : bool
        True (default): :meth:`step` skips MuJoCo's contact detection on the physics steps where
        a conservative bound proves that no collision geom can touch (the same step bit for bit,
        :mod:`oavc.contact_bound`). False: every step detects contacts (the reference).
    """

    def __init__(
        self, world: World, *, actuation: str = "xfrc", motor_time_constant: float | None = None
    ):
        if actuation not in ACTUATION_MODES:
            raise ValueError(f"actuation must be one of {ACTUATION_MODES}, got {actuation!r}")
        self.world = world
        self.actuation = actuation
        self.model = world.model if actuation == "actuators" else world.model_xfrc
        self.data = mujoco.MjData(self.model)
        # a view into MjData (mj_resetData zeroes it in place): BADQPOS, BADQVEL, BADQACC counts
        self._bad_state = self.data.warning.number[_BAD_STATE_WARNINGS]
        self.params = vehicle_params(world)
        # drones of different sizes (world.drone_scales): each one's own parameters
        self.fleet = (
            (self.params,) * world.n_drones
            if world.drone_scales is None
            else tuple(vehicle_params(world, i) for i in range(world.n_drones))
        )
        if motor_time_constant is not None:
            tau = float(motor_time_constant)
            if not (np.isfinite(tau) and tau > 0):
                raise ValueError(f"motor_time_constant must be > 0 s, got {motor_time_constant!r}")
            self.params = replace(self.params, motor_time_constant=tau)
            self.fleet = tuple(replace(p, motor_time_constant=tau) for p in self.fleet)
            if actuation == "actuators":  # the model is the world's own: change a copy's motors
                self.model = copy.copy(self.model)
                self.model.actuator_dynprm[world.actuator_ids.ravel(), 0] = tau
        self.n_drones = world.n_drones
        self.timestep = float(self.model.opt.timestep)
        self._thrust_hook: ThrustHook | None = None
        self._force_hook: ForceHook | None = None
        self._setup_indices()
        self._lag_factor = 1.0 - np.exp(-self.timestep / self.params.motor_time_constant)
        self._wrench_map = _rotor_wrench_map(self.params)
        self.uniform = world.drone_scales is None  # every drone the robot file's
        if self.uniform:  # (n, 4, 3) body moments per rotor thrust, the same for every drone
            moments = np.broadcast_to(self._wrench_map[:, 1::2], (self.n_drones, 4, 3))
        else:  # per drone: (n, 4, 6) wrench maps, (n, 1) thrust limits
            self._wrench_maps = np.stack([_rotor_wrench_map(p) for p in self.fleet])
            self._thrust_limits = np.array([[p.thrust_max] for p in self.fleet])
            moments = self._wrench_maps[:, :, 1::2]
        self._moment_maps = np.ascontiguousarray(moments)
        self._contact_gate = ContactGate(self.model, self.data, world.drone_body_ids)
        self.skip_contact_detection = True
        self.reset()

    @property
    def collision_radii(self) -> np.ndarray:
        """Collision radius of each drone, m, shape (n,) (read from the compiled geoms)."""
        return np.array([p.collision_radius for p in self.fleet])

    # ----------------------------------------------------------------------------- set-up
    def _setup_indices(self) -> None:
        world = self.world
        bodies = world.drone_body_ids
        contiguous = np.array_equal(bodies, np.arange(bodies[0], bodies[0] + len(bodies)))
        self._bodies = slice(int(bodies[0]), int(bodies[-1]) + 1) if contiguous else bodies
        qpos, qvel = world.drone_qpos_adr[:, None], world.drone_qvel_adr[:, None]
        self._pos_idx = qpos + np.arange(3)
        self._quat_idx = qpos + np.arange(3, 7)
        self._vel_idx = qvel + np.arange(3)
        self._angvel_idx = qvel + np.arange(3, 6)
        self._act_idx = self.model.actuator_actadr[world.actuator_ids] if self.model.nu else None
        self._ctrl_idx = world.actuator_ids if self.model.nu else None
        n = self.n_drones
        qpos0, qvel0 = int(world.drone_qpos_adr[0]), int(world.drone_qvel_adr[0])
        consecutive = np.array_equal(world.drone_qpos_adr, qpos0 + 7 * np.arange(n)) and (
            np.array_equal(world.drone_qvel_adr, qvel0 + 6 * np.arange(n))
        )
        self._qpos_rows = slice(qpos0, qpos0 + 7 * n) if consecutive else None
        self._qvel_rows = slice(qvel0, qvel0 + 6 * n) if consecutive else None
        model = self.model
        joints_at_com = np.allclose(model.body_ipos[bodies], 0.0) and np.allclose(
            model.jnt_pos[model.body_jntadr[bodies]], 0.0
        )
        self._joint_fast_path = contiguous and consecutive and joints_at_com
        self._rotor_path = self.actuation == "xfrc" and self._joint_fast_path
        # views into MjData, made once (its arrays never move; mj_resetData zeroes in place):
        # the per-step reads and writes then cost no attribute lookups or index copies
        data = self.data
        if consecutive:
            self._qpos_view, self._qvel_view = (
                data.qpos[self._qpos_rows],
                data.qvel[self._qvel_rows],
            )
        if self._joint_fast_path:
            self._xmat_view = data.xmat[self._bodies]  # (n, 9), live
            self._applied_view = data.qfrc_applied[self._qvel_rows].reshape(n, 6)
            self._position_view = self._qpos_view.reshape(n, 7)[:, :3]
            self._velocity_view = self._qvel_view.reshape(n, 6)[:, :3]
        self._gyro_idx = self._sensor_columns(mujoco.mjtSensor.mjSENS_GYRO)
        self._accel_idx = self._sensor_columns(mujoco.mjtSensor.mjSENS_ACCELEROMETER)

    def _sensor_columns(self, kind) -> np.ndarray | None:
        """sensordata indices (n, 3) of each drone's sensor of ``kind`` (None: the model has none)."""
        model = self.model
        body_of = {int(b): i for i, b in enumerate(self.world.drone_body_ids)}
        found = {}
        for s in np.flatnonzero(model.sensor_type == kind):
            body = int(model.site_bodyid[model.sensor_objid[s]])
            if body in body_of:
                found[body_of[body]] = int(model.sensor_adr[s])
        if len(found) != self.n_drones:
            return None
        return np.array([found[i] for i in range(self.n_drones)])[:, None] + np.arange(3)

    # ----------------------------------------------------------------------------- public API
    @property
    def time(self) -> float:
        """Simulation time, s."""
        return float(self.data.time)

    def reset(self) -> None:
        """Put every drone at its start, level, at rest, with all rotors at hover thrust."""
        model, data, world = self.model, self.data, self.world
        mujoco.mj_resetData(model, data)
        start = np.column_stack([world.drone_starts, np.full(self.n_drones, world.altitude)])
        data.qpos[self._pos_idx] = start
        data.qpos[self._quat_idx] = (1.0, 0.0, 0.0, 0.0)
        data.qvel[:] = 0.0
        hover = np.full((self.n_drones, 4), self.params.hover_thrust)
        if not self.uniform:
            hover = np.repeat([[p.hover_thrust] for p in self.fleet], 4, axis=1)
        self._thrust = hover.copy()
        self._command = hover.copy()
        if self._act_idx is not None:
            data.act[self._act_idx] = hover
            data.ctrl[self._ctrl_idx] = hover
        data.mocap_pos[world.target_mocap_id] = (*world.target_xy, world.altitude)
        mujoco.mj_forward(model, data)

    def state(self) -> DroneState:
        """Current state of all drones (fresh arrays)."""
        if self._qpos_rows is not None:  # drones' free joints are consecutive: one compiled copy
            n = self.n_drones
            position, velocity, angular_velocity = np.empty((3, n, 3))
            quaternion, rotation = np.empty((n, 4)), np.empty((n, 3, 3))
            _read_state(
                self._qpos_view, self._qvel_view, position, velocity, quaternion,
                angular_velocity, rotation,
            )  # fmt: skip
            thrust = self._thrust if self.actuation == "xfrc" else self.data.act[self._act_idx]
            return DroneState(
                position=position,
                velocity=velocity,
                rotation=rotation,
                quaternion=quaternion,
                angular_velocity=angular_velocity,
                thrust=thrust.copy(),
            )
        else:
            position, quaternion = self.data.qpos[self._pos_idx], self.data.qpos[self._quat_idx]
            velocity = self.data.qvel[self._vel_idx]
            angular_velocity = self.data.qvel[self._angvel_idx]
        return DroneState(
            position=position,
            velocity=velocity,
            rotation=quaternion_to_rotation(quaternion),
            quaternion=quaternion,
            angular_velocity=angular_velocity,
            thrust=self._produced_thrust().copy(),
        )

    def imu(self) -> tuple[np.ndarray, np.ndarray]:
        """The true IMU readings of the last physics step (the robot file's imu site sensors).

        Returns
        -------
        gyro : np.ndarray
            Angular velocity, BODY frame, rad/s, shape (n, 3).
        accel : np.ndarray
            Specific force (acceleration minus gravity), BODY frame, m/s^2, shape (n, 3): the
            accelerometer reads ``(0, 0, g)`` at hover.

        Raises
        ------
        ValueError
            If the robot file has no gyro and accelerometer at a site of each drone.
        """
        if self._gyro_idx is None or self._accel_idx is None:
            raise ValueError("the robot model needs a gyro and an accelerometer on each drone")
        data = self.data.sensordata
        return data[self._gyro_idx], data[self._accel_idx]

    def perturb(self, *, thrust: ThrustHook | None = None, force: ForceHook | None = None) -> None:
        """Attach (or, with None, detach) the per-step perturbations (module docstring).

        Parameters
        ----------
        thrust : callable, optional
            ``thrust(t, produced) -> acting``: t in s, rotor thrusts in N, shape (n, 4). It must
            not modify ``produced`` in place.
        force : callable, optional
            ``force(t, position, velocity) -> F``: t in s, positions in m and velocities in m/s
            (world frame, shape (n, 3), read-only), extra forces in N (world frame, shape (n, 3)).

        Notes
        -----
        In xfrc mode the hooks' forces enter as joint forces like the rotors' (the fast path of
        ``step``, when the drones' joints are consecutive and at their centres of mass). In
        actuator mode, with neither attached, ``step`` is one ``mj_step`` call for all steps; with
        either, one ``mj_step1``/``mj_step2`` pair per physics step.
        """
        for name, hook in (("thrust", thrust), ("force", force)):
            if hook is not None and not callable(hook):
                raise ValueError(f"{name} must be callable or None, got {type(hook).__name__}")
        self._thrust_hook, self._force_hook = thrust, force
        # the two step paths write different MjData fields every step: clear both, so that a
        # switch between them leaves no wrench of the other path behind
        self.data.xfrc_applied[self._bodies] = 0.0
        self.data.qfrc_applied[self._vel_idx] = 0.0
        self.data.qfrc_applied[self._angvel_idx] = 0.0

    @property
    def perturbed(self) -> bool:
        """Whether a thrust or force perturbation is attached."""
        return self._thrust_hook is not None or self._force_hook is not None

    def command(self, thrusts) -> None:
        """Hold new rotor thrust commands.

        Parameters
        ----------
        thrusts : array_like
            Commanded thrust of every rotor, N, shape (n, 4); clipped to [0, thrust_max].
        """
        array = np.asarray(thrusts, dtype=float)
        if array.shape != (self.n_drones, 4):
            raise ValueError(f"thrusts must have shape ({self.n_drones}, 4), got {array.shape}")
        if not self.uniform:
            if not np.all(np.isfinite(array)):
                raise ValueError("thrusts must be finite")
            np.clip(array, 0.0, self._thrust_limits, out=self._command)
        elif not _clip_finite(array, self.params.thrust_max, self._command):
            raise ValueError("thrusts must be finite")
        if self._ctrl_idx is not None:
            self.data.ctrl[self._ctrl_idx] = self._command

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps with the held command.

        Parameters
        ----------
        nstep : int
            Number of physics steps (>= 1).

        Raises
        ------
        PhysicsDiverged
            If MuJoCo met a NaN, infinite or huge (> 1e10) position, velocity or acceleration. It
            then resets the state to the model's default and goes on (a run would fly on from
            there as if nothing happened, its drones piled up at the origin); the plant stops.
        """
        if type(nstep) is not int and (  # the common call: a plain int
            isinstance(nstep, bool) or not isinstance(nstep, int | np.integer)
        ):
            raise ValueError(f"nstep must be an integer >= 1, got {nstep!r}")
        if nstep < 1:
            raise ValueError(f"nstep must be an integer >= 1, got {nstep!r}")
        model, data = self.model, self.data
        start = data.time
        gate = self._contact_gate  # sets mjDSBL_CONTACT on the steps that cannot touch
        gated = self.skip_contact_detection and gate.open()
        try:
            if self._rotor_path:
                self._step_rotors(int(nstep), gate if gated else None)
            elif self.actuation == "actuators" and not self.perturbed and not gated:
                mujoco.mj_step(model, data, int(nstep))
            elif self.actuation == "actuators" and not self.perturbed:
                for _ in range(int(nstep)):
                    gate.before_step()
                    mujoco.mj_step(model, data)
            else:
                for _ in range(int(nstep)):
                    if gated:
                        gate.before_step()
                    mujoco.mj_step1(model, data)
                    self._apply_forces()
                    mujoco.mj_step2(model, data)
                    if self.actuation == "xfrc":
                        self._thrust += (self._command - self._thrust) * self._lag_factor
        finally:
            if gated:
                gate.close()
        # MuJoCo's counts of bad qpos, qvel, qacc (it reset the state; a bad qpos or qvel never
        # skips detection, a bad qacc's reset computes the reset state with this step's flags)
        bad = self._bad_state
        if bad[0] or bad[1] or bad[2]:
            raise PhysicsDiverged(start + self.timestep, self._bad_state)

    def _step_rotors(self, nstep: int, gate: ContactGate | None = None) -> None:
        """The fast path (xfrc mode, consecutive drones): the same physics as ``step``.

        The rotor wrench is written as generalized forces of each drone's free joint instead of
        ``xfrc_applied``: the joint sits at the centre of mass (checked at set-up), where the
        translational dofs take the world-frame force ``T R e_z`` and the rotational dofs the
        body-frame moment directly. This skips MuJoCo's per-body Jacobian for ``xfrc_applied``,
        whose cost grows with bodies x dofs (measured 25% of the step at 200 drones). The
        perturbations enter the same way: the rotor wrench is built from the thrust hook's acting
        thrusts, and the force hook's world-frame force at the centre of mass is added to the
        translational dofs (what ``xfrc_applied`` gives there, without the Jacobian; equal to the
        ``xfrc_applied`` path to rounding). ``gate`` (opened): contact detection skipped on the
        steps that cannot touch.
        """
        model, data = self.model, self.data
        rotations, applied = self._xmat_view, self._applied_view  # views into MjData, live
        thrust, command, lag = self._thrust, self._command, self._lag_factor
        moment_maps = self._moment_maps
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        thrust_hook, force_hook = self._thrust_hook, self._force_hook
        for _ in range(nstep):
            if gate is not None:
                gate.before_step()
            step1(model, data)
            acting = thrust if thrust_hook is None else thrust_hook(float(data.time), thrust)
            force = _NO_FORCE
            if force_hook is not None:  # fresh copies: a hook may keep what it is given
                position, velocity = self._position_view.copy(), self._velocity_view.copy()
                force = np.asarray(force_hook(float(data.time), position, velocity), dtype=float)
            _joint_wrench(rotations, np.asarray(acting, dtype=float), moment_maps, force, applied)
            step2(model, data)
            _lag(thrust, command, lag)

    def set_target(self, xy) -> None:
        """Move the target marker to ``xy`` (m, shape (2,)) at the flight altitude."""
        point = np.asarray(xy, dtype=float)
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"target xy must be 2 finite numbers, got {xy!r}")
        self.data.mocap_pos[self.world.target_mocap_id, :2] = point

    def contact_count(self) -> int:
        """Number of touching contacts (distance <= 0) right now; cheap when there are none."""
        ncon = self.data.ncon
        if ncon == 0:
            return 0
        return int(np.count_nonzero(self.data.contact.dist[:ncon] <= 0.0))

    def in_contact(self) -> bool:
        """Whether any geoms touch right now."""
        return self.data.ncon > 0 and self.contact_count() > 0

    def new_contacts(self) -> list[Contact]:
        """The contacts present now (distance <= 0), classified by what touches what."""
        ncon = self.data.ncon
        if ncon == 0:
            return []
        contacts = self.data.contact
        touching = np.flatnonzero(contacts.dist[:ncon] <= 0.0)
        if len(touching) == 0:
            return []
        pairs = contacts.geom[:ncon][touching]
        dist = contacts.dist[:ncon][touching]
        pos = contacts.pos[:ncon][touching]
        result = []
        for (g1, g2), distance, point in zip(pairs, dist, pos, strict=True):
            contact = self._classify(int(g1), int(g2), float(distance), point)
            if contact is not None:
                result.append(contact)
        return result

    # ----------------------------------------------------------------------------- internals
    def _produced_thrust(self) -> np.ndarray:
        if self.actuation == "actuators":
            return self.data.act[self._act_idx]
        return self._thrust

    def _apply_forces(self) -> None:
        """Write this step's external wrenches (rotors in xfrc mode, perturbations) per drone."""
        data = self.data
        thrust = self._produced_thrust()
        if self._thrust_hook is not None:
            acting = self._thrust_hook(float(data.time), thrust)
            thrust = acting if self.actuation == "xfrc" else acting - thrust
        elif self.actuation == "actuators":
            thrust = None  # the actuators apply the rotor forces themselves
        if thrust is None:
            wrench = np.zeros((self.n_drones, 6))
        else:
            rotation = data.xmat[self._bodies].reshape(-1, 3, 3)
            if self.uniform:
                body = (thrust @ self._wrench_map).reshape(-1, 3, 2)  # columns: force, torque
            else:
                body = np.einsum("nj,njk->nk", thrust, self._wrench_maps).reshape(-1, 3, 2)
            wrench = np.matmul(rotation, body).transpose(0, 2, 1).reshape(-1, 6)
        if self._force_hook is not None:
            position, velocity = data.qpos[self._pos_idx], data.qvel[self._vel_idx]
            wrench[:, :3] += self._force_hook(float(data.time), position, velocity)
        data.xfrc_applied[self._bodies] = wrench

    def _classify(self, g1: int, g2: int, distance: float, point: np.ndarray) -> Contact | None:
        world = self.world
        d1, d2 = int(world.geom_drone[g1]), int(world.geom_drone[g2])
        if d1 < 0 and d2 < 0:
            return None
        if d1 < 0:  # put the drone geom first
            g1, g2, d1, d2 = g2, g1, d2, d1
        obstacle = None
        if d2 >= 0:
            kind, drones = "drone-drone", tuple(sorted((d1, d2)))
        elif world.geom_obstacle[g2] >= 0:
            kind, drones, obstacle = "drone-obstacle", (d1,), int(world.geom_obstacle[g2])
        elif g2 == world.floor_geom_id:
            kind, drones = "drone-floor", (d1,)
        else:
            return None
        return Contact(
            time=self.time,
            kind=kind,
            position=np.array(point, dtype=float),
            penetration=max(0.0, -distance),
            geom1=world.geom_names[g1],
            geom2=world.geom_names[g2],
            drones=drones,
            obstacle=obstacle,
        )


def quaternion_to_rotation(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Parameters
    ----------
    quaternion : np.ndarray
        Unit quaternions (w, x, y, z), shape (n, 4).

    Returns
    -------
    np.ndarray
        Body-to-world rotation matrices, shape (n, 3, 3).
    """
    q = np.asarray(quaternion, dtype=float)
    products = (q[:, :, None] * q[:, None, :]).reshape(-1, 16)  # q_a q_b at index 4 a + b
    return (products @ _QUATERNION_PRODUCTS_TO_ROTATION).reshape(-1, 3, 3)


def _quaternion_products_to_rotation() -> np.ndarray:
    """(16, 9) map from the products q_a q_b to the row-major rotation matrix of a unit q.

    R = [[ww+xx-yy-zz, 2(xy-wz), 2(xz+wy)], [2(xy+wz), ww-xx+yy-zz, 2(yz-wx)],
         [2(xz-wy), 2(yz+wx), ww-xx-yy+zz]] with (w, x, y, z) = indices (0, 1, 2, 3).
    """
    terms = {
        0: [(0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)],
        1: [(1, 2, 2), (0, 3, -2)],
        2: [(1, 3, 2), (0, 2, 2)],
        3: [(1, 2, 2), (0, 3, 2)],
        4: [(0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)],
        5: [(2, 3, 2), (0, 1, -2)],
        6: [(1, 3, 2), (0, 2, -2)],
        7: [(2, 3, 2), (0, 1, 2)],
        8: [(0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)],
    }
    matrix = np.zeros((16, 9))
    for entry, products in terms.items():
        for a, b, weight in products:
            matrix[4 * a + b, entry] += weight
    return matrix


_QUATERNION_PRODUCTS_TO_ROTATION = _quaternion_products_to_rotation()


_NO_FORCE = np.zeros((0, 3))  # no force hook: the rotor wrench alone (_joint_wrench)


@njit(cache=True)
def _clip_finite(thrusts, thrust_max, out):  # pragma: no cover - compiled
    """``out[:] = clip(thrusts, 0, thrust_max)`` if every thrust is finite (True), else False
    with ``out`` untouched."""
    for value in thrusts.flat:
        if not math.isfinite(value):
            return False
    for d in range(thrusts.shape[0]):
        for j in range(thrusts.shape[1]):
            out[d, j] = min(max(thrusts[d, j], 0.0), thrust_max)
    return True


@njit(cache=True)
def _joint_wrench(rotations, thrust, moment_maps, force, applied):  # pragma: no cover - compiled
    """The free joints' generalized forces (n, 6): ``T R e_z`` (+ ``force`` when given, world
    frame) on the translational dofs, the rotor moments ``thrust[d] @ moment_maps[d]`` (body
    frame, one (4, 3) map per drone: drones of different sizes) on the rotational ones.
    ``rotations`` (n, 9) are MuJoCo's row-major ``xmat``."""
    with_force = force.shape[0] > 0
    for d in range(thrust.shape[0]):
        total = thrust[d, 0] + thrust[d, 1] + thrust[d, 2] + thrust[d, 3]
        for k in range(3):
            value = rotations[d, 3 * k + 2] * total
            if with_force:
                value += force[d, k]
            applied[d, k] = value
            applied[d, 3 + k] = (
                thrust[d, 0] * moment_maps[d, 0, k]
                + thrust[d, 1] * moment_maps[d, 1, k]
                + thrust[d, 2] * moment_maps[d, 2, k]
                + thrust[d, 3] * moment_maps[d, 3, k]
            )


@njit(cache=True)
def _lag(thrust, command, lag):  # pragma: no cover - compiled
    """The motors' first-order lag over one step, in place: ``f += (f_cmd - f) lag``."""
    for d in range(thrust.shape[0]):
        for j in range(thrust.shape[1]):
            thrust[d, j] += (command[d, j] - thrust[d, j]) * lag


@njit(cache=True)
def _read_state(
    qpos, qvel, position, velocity, quaternion, angular_velocity, rotation
):  # pragma: no cover - compiled; tested against quaternion_to_rotation
    """Copy the consecutive free joints' ``qpos`` (7 n) and ``qvel`` (6 n) into the state
    arrays, with the rotation matrices of :func:`quaternion_to_rotation` (equal to rounding)."""
    for d in range(position.shape[0]):
        for k in range(3):
            position[d, k] = qpos[7 * d + k]
            velocity[d, k] = qvel[6 * d + k]
            angular_velocity[d, k] = qvel[6 * d + 3 + k]
        w, x, y, z = qpos[7 * d + 3], qpos[7 * d + 4], qpos[7 * d + 5], qpos[7 * d + 6]
        quaternion[d, 0], quaternion[d, 1], quaternion[d, 2], quaternion[d, 3] = w, x, y, z
        ww, xx, yy, zz = w * w, x * x, y * y, z * z
        xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
        r = rotation[d]
        r[0, 0], r[0, 1], r[0, 2] = ww + xx - yy - zz, 2 * xy - 2 * wz, 2 * xz + 2 * wy
        r[1, 0], r[1, 1], r[1, 2] = 2 * xy + 2 * wz, ww - xx + yy - zz, 2 * yz - 2 * wx
        r[2, 0], r[2, 1], r[2, 2] = 2 * xz - 2 * wy, 2 * yz + 2 * wx, ww - xx - yy + zz


def _rotor_wrench_map(params: VehicleParams) -> np.ndarray:
    """(4, 6) map from rotor thrusts (N) to the body-frame wrench about the centre of mass.

    Columns are interleaved (F_x, tau_x, F_y, tau_y, F_z, tau_z) so that a row reshaped to (3, 2)
    holds the force and torque vectors as columns: thrust sums along body z, rotor i at (x_i, y_i)
    gives the moment (y_i f_i, -x_i f_i) and the yaw reaction ``-spin_i k f_i``.
    """
    x, y = params.rotor_positions[:, 0], params.rotor_positions[:, 1]
    yaw = -params.spin_directions * params.yaw_torque_coeff
    wrench = np.zeros((4, 6))
    wrench[:, 1], wrench[:, 3], wrench[:, 4], wrench[:, 5] = y, -x, 1.0, yaw
    return wrench


def vehicle_params(world: World, drone: int = 0) -> VehicleParams:
    """Read the vehicle parameters of one drone (default 0) from the compiled model.

    All drones are identical unless the world scales them (``world.drone_scales``).

    Parameters
    ----------
    world : World
        A built scene.
    drone : int
        Which drone.

    Returns
    -------
    VehicleParams
        Mass (subtree mass), inertia diagonal in body axes, rotor positions relative to the centre
        of mass, spin directions (from the sign of each gear's yaw term), thrust limit (ctrlrange),
        yaw coefficient (|gear yaw|), motor time constant (dynprm) and collision radius
        (horizontal extent of the collision geoms about the centre of mass).

    Raises
    ------
    ValueError
        If the robot is not a four-rotor site-actuated model of the expected form.
    """
    model = world.model_xfrc  # bodies, sites and geoms as in world.model
    body = int(world.drone_body_ids[drone])
    motors, actuators = world.rotor_actuators(drone)
    gear = motors.actuator_gear[actuators]
    if not np.allclose(gear[:, :5], [0, 0, 1, 0, 0]):
        raise ValueError(f"rotor gears must be [0 0 1 0 0 +-k], got {gear.tolist()}")
    yaw = gear[:, 5]
    if not np.allclose(np.abs(yaw), abs(yaw[0])) or np.any(yaw == 0):
        raise ValueError(f"all rotors need the same non-zero yaw coefficient, got {yaw}")
    ctrlrange = motors.actuator_ctrlrange[actuators]
    if not (np.allclose(ctrlrange[:, 0], 0) and np.allclose(ctrlrange[:, 1], ctrlrange[0, 1])):
        raise ValueError(f"rotor ctrlrange must be [0, f_max] for all rotors, got {ctrlrange}")
    if np.any(motors.actuator_dyntype[actuators] != mujoco.mjtDyn.mjDYN_FILTEREXACT):
        raise ValueError("rotor actuators must use dyntype filterexact")
    sites = world.rotor_site_ids[drone]
    if not np.allclose(model.site_quat[sites], [1, 0, 0, 0]):
        raise ValueError("rotor sites must be aligned with the body axes")
    centre = model.body_ipos[body]
    return VehicleParams(
        mass=float(model.body_subtreemass[body]),
        inertia=_body_inertia_diagonal(model, body),
        rotor_positions=model.site_pos[sites] - centre,
        spin_directions=-np.sign(yaw),
        thrust_max=float(ctrlrange[0, 1]),
        yaw_torque_coeff=float(abs(yaw[0])),
        motor_time_constant=float(motors.actuator_dynprm[actuators[0], 0]),
        collision_radius=collision_radius(model, world.drone_geom_ids[drone], centre),
        gravity=float(-model.opt.gravity[2]),
    )


def _body_inertia_diagonal(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Diagonal of the inertia tensor in body axes (MuJoCo stores it in the principal frame)."""
    principal = quaternion_to_rotation(model.body_iquat[body][None])[0]
    tensor = principal @ np.diag(model.body_inertia[body]) @ principal.T
    return np.diag(tensor).copy()
