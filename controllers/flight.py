"""Low-level flight controller: geometric SE(3) position/attitude control and motor mixing.

One :class:`FlightController` serves all drones of a run at once (every array carries the drone
index first), so the simulation loop makes one Python call per control step, not one per drone.

The control law is the geometric tracking controller of Lee, Leok and McClamroch, "Geometric
tracking control of a quadrotor UAV on SE(3)", CDC 2010, restricted to what the testbed needs
(a horizontal reference at a fixed altitude, yaw held at zero):

* position stage: desired force ``F = m (a_ref + kp e_p + kv e_v + g e3)`` with
  ``e_p = p_ref - p``, ``e_v = v_ref - v`` (vertical reference: the fixed altitude, zero vertical
  velocity and acceleration), its vertical part kept at or above ``0.1 m g`` (so the desired
  attitude is never upside down), its tilt from the vertical limited to ``tilt_max`` by shrinking
  the horizontal part; desired body z
  axis ``b3d = F / |F|``, desired yaw 0 (``b1c = e1``), ``b2d = b3d x e1 / |b3d x e1|``,
  ``b1d = b2d x b3d``, ``R_d = [b1d b2d b3d]``;
* attitude stage: collective thrust ``T = F . R e3``, attitude error
  ``e_R = 0.5 vee(R_d^T R - R^T R_d)``, rate error ``e_Omega = Omega`` (the reference angular
  velocity is taken as zero: the references change slowly compared with the attitude loop, and
  the MPC's piecewise-constant accelerations have no finite jerk to differentiate), moments
  ``M = J (-kR e_R - kOmega e_Omega) + Omega x J Omega`` (gains per unit inertia, so they are
  angular-acceleration gains that do not depend on the vehicle);
* mixer: ``[T, Mx, My, Mz] = B f`` with ``B`` built from the rotor positions and spin directions
  (:func:`allocation_matrix`), inverted once; then saturation to ``[0, thrust_max]`` with roll/pitch
  priority (:func:`saturate_thrusts`);
* motor-lag compensation: the command leads the rotor thrusts that the controller's OWN first-order
  motor model (nominal time constant ``FlightGains.motor_time_constant``, 30 ms, fed with the
  commands it issued) predicts, so that they reach the demand with ``thrust_time_constant``
  instead of the motor's lag, clipped to ``[0, thrust_max]``. The plant's produced thrust is never
  read: the true motor time constant may differ (the published Crazyflie range, 0.015-0.07 s).

No mujoco import: the vehicle comes in as :class:`~controllers.vehicle.VehicleParams`.

Speed: a call (:meth:`FlightController.__call__`) is one compiled kernel (:func:`_control`, numba,
cached on disk) over all drones; the numpy stages (:meth:`~FlightController.position_loop`,
:meth:`~FlightController.attitude_loop`, :func:`saturate_thrusts`) are the same formulas, kept as
the reference the tests compare the kernel with (agreement to rounding) and for callers that run
the two stages at different rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Protocol

import numpy as np
from numba import njit

from oavc.controllers.vehicle import VehicleParams

#: Cell-margin share for tracking, m: the worst horizontal tracking error of this controller with
#: its default gains on the full loop WITH on-board estimation (Lighthouse preset) across the
#: published motor range (true tau 0.015-0.07 s, nominal model 0.03 s), rounded up to the
#: centimetre; nothing is subtracted for the estimate's own error (the margin's separate
#: localization term). Measured by ``benchmarks/tracking.py --seeds 3 --drones 4 --duration 10
#: --range-only`` (double-integrator references at the MPC's limits, |v| <= 1 m/s, |a| <= 2 m/s^2,
#: a new random acceleration every 0.1 s, fed at 500 Hz): worst 4.54, 4.53, 4.58, 4.66, 4.74 cm
#: at tau 0.015, 0.03, 0.05, 0.06, 0.07 s (p99 3.7-3.9 cm; worst vertical 3.0 cm). Was 0.04 m
#: (true state, nominal tau: worst 2.53 cm x 1.5). The old rule (worst x 1.5) would give 0.08 m:
#: the integrator's call (it enters every cell margin). With wind the error grows (no integral
#: action): add a wind term to the margin then.
TRACKING_MARGIN = 0.05


class DroneStateLike(Protocol):
    """What the controller reads from a plant state (see ``oavc.plant.DroneState``).

    Attributes
    ----------
    position : np.ndarray
        World position of each body centre, m, shape (n, 3).
    velocity : np.ndarray
        World linear velocity, m/s, shape (n, 3).
    rotation : np.ndarray
        Body-to-world rotation matrices, shape (n, 3, 3).
    angular_velocity : np.ndarray
        Angular velocity in the BODY frame, rad/s, shape (n, 3).
    """

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class FlightGains:
    """Gains of the geometric controller (all per unit mass or inertia).

    Attributes
    ----------
    kp_xy, kv_xy : float
        Horizontal position (1/s^2) and velocity (1/s) gains. ``kv_xy^2 = 4 kp_xy`` is critical
        damping of the ideal double integrator; the defaults are a little above it because the
        attitude loop and motor lag add phase lag.
    kp_z, kv_z : float
        Vertical position (1/s^2) and velocity (1/s) gains.
    kR_roll_pitch, kR_yaw : float
        Attitude gains, 1/s^2 (moment = inertia x gain x error). Roll/pitch 600 (was 1000) with
        45 (was 60) rate damping and a stronger thrust lead (10 ms, a lead factor of 3 on the
        nominal 30 ms model): robust to the true motor time constant anywhere in 0.015-0.07 s
        with the nominal 0.03 s model. Linearised attitude loop (lead-lag ``(1 + 0.03 s) / (1 +
        0.01 s)``, true lag ``1 / (1 + tau s)``, a 2 ms hold): least damping ratio 0.55, 0.65,
        0.39, 0.30, 0.24 at tau = 0.015, 0.03, 0.05, 0.06, 0.07 s (with a 20 ms lead: 0.51, 0.34,
        0.18, 0.13, 0.09, which left the 0.07 s vehicle ringing through rotor saturation into
        44 cm vertical errors with the Lighthouse estimate); see models/quadrotor/README.md.
    kOmega_roll_pitch, kOmega_yaw : float
        Body-rate damping gains, 1/s.
    tilt_max : float
        Largest tilt of the demanded thrust from the vertical, rad, in (0, pi/2).
    motor_time_constant : float
        Time constant of the controller's own first-order motor model, s (nominal Crazyflie
        value; the plant's true one is not known to the controller).
    thrust_time_constant : float
        Time constant, s, with which the rotor thrusts approach the mixer's demand when the
        motor lag is compensated (``f_cmd = f + (tau_motor / tau) (f_demand - f)``, ``f`` the
        rotor thrusts of the controller's own motor model). At or above ``motor_time_constant``:
        no lead.
        Without it the 30 ms motor lag leaves the fast attitude loop lightly damped (linear
        damping ratio 0.17 with the default attitude gains).
    """

    kp_xy: float = 16.0
    kv_xy: float = 8.0
    kp_z: float = 25.0
    kv_z: float = 10.0
    kR_roll_pitch: float = 600.0
    kR_yaw: float = 200.0
    kOmega_roll_pitch: float = 45.0
    kOmega_yaw: float = 25.0
    tilt_max: float = math.radians(35.0)
    thrust_time_constant: float = 0.01
    motor_time_constant: float = 0.03

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"FlightGains.{field.name} must be a positive finite number")
        if self.tilt_max >= math.pi / 2:
            raise ValueError("FlightGains.tilt_max must be below pi/2 rad")


def allocation_matrix(params: VehicleParams) -> np.ndarray:
    """Map the four rotor thrusts to the body wrench.

    Parameters
    ----------
    params : VehicleParams
        Rotor positions (m, body frame), spin directions and yaw torque coefficient (m).

    Returns
    -------
    np.ndarray
        ``B``, shape (4, 4), with ``[T, Mx, My, Mz] = B @ f``: total thrust (N) and body moments
        (N m) from rotor thrusts ``f`` (N). Rotor ``i`` at ``(x_i, y_i)`` pushing along body z gives
        ``Mx = y_i f_i``, ``My = -x_i f_i``, ``Mz = -spin_i c f_i``.
    """
    positions = np.asarray(params.rotor_positions, dtype=float)
    spins = np.asarray(params.spin_directions, dtype=float)
    if positions.shape != (4, 3) or spins.shape != (4,):
        raise ValueError("VehicleParams: rotor_positions must be (4, 3) and spin_directions (4,)")
    return np.stack(
        [
            np.ones(4),
            positions[:, 1],
            -positions[:, 0],
            -spins * float(params.yaw_torque_coeff),
        ]
    )


def _pairwise_spread(values: np.ndarray) -> np.ndarray:
    """``out[k, j, i] = values[k, j] - values[k, i]`` for values of shape (n, 4)."""
    return values[:, :, None] - values[:, None, :]


def saturate_thrusts(
    collective: np.ndarray,
    roll_pitch: np.ndarray,
    yaw: np.ndarray,
    collective_direction: np.ndarray,
    thrust_max: float,
) -> np.ndarray:
    """Combine the three parts of a rotor allocation within ``[0, thrust_max]`` by priority.

    The rotor thrusts are ``f = collective_direction * (T + g_rp + s g_yaw)`` in "collective units"
    (``g = f / collective_direction``; a change of total thrust shifts every rotor by the same
    amount in these units). Priority: the roll/pitch part is kept whole when any collective
    makes it fit (otherwise it alone is scaled down until it fits); then the yaw part is scaled by
    the largest ``s`` in [0, 1] that still fits; finally the total thrust ``T`` is clipped to the
    interval that keeps every rotor in range (raised if needed: moments win over the collective).

    Parameters
    ----------
    collective : np.ndarray
        Demanded total thrust, N, shape (n,).
    roll_pitch, yaw : np.ndarray
        Rotor thrusts (N) that produce the demanded roll/pitch moments and the demanded yaw moment
        at zero total thrust, shape (n, 4).
    collective_direction : np.ndarray
        Rotor thrusts per newton of total thrust (all positive), shape (4,).
    thrust_max : float
        Largest thrust of one rotor, N.

    Returns
    -------
    np.ndarray
        Rotor thrusts, N, shape (n, 4), each in ``[0, thrust_max]``.
    """
    upper = thrust_max / collective_direction  # (4,) rotor ceilings in collective units
    g_rp = roll_pitch / collective_direction
    g_yaw = yaw / collective_direction
    # A shift T fits iff g_j - g_i <= upper_j for every pair (j, i).
    spread_rp = _pairwise_spread(g_rp)
    ceiling = upper[None, :, None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rp_room = np.where(spread_rp > 0, ceiling / spread_rp, np.inf).min(axis=(1, 2))
        rp_scale = np.minimum(rp_room, 1.0)
        g_rp = g_rp * rp_scale[:, None]
        spread_rp = spread_rp * rp_scale[:, None, None]
        spread_yaw = _pairwise_spread(g_yaw)
        yaw_room = np.where(
            spread_yaw > 0, np.maximum(ceiling - spread_rp, 0.0) / spread_yaw, np.inf
        ).min(axis=(1, 2))
    yaw_scale = np.minimum(yaw_room, 1.0)
    moments = g_rp + g_yaw * yaw_scale[:, None]
    lowest = (-moments).max(axis=1)
    highest = (upper[None, :] - moments).min(axis=1)
    total = np.clip(collective, lowest, np.maximum(lowest, highest))
    thrusts = collective_direction * (moments + total[:, None])
    return np.clip(thrusts, 0.0, thrust_max)


_N_FEATURES = 20
_BODY = np.arange(12).reshape(3, 4)  # feature index of (R^T [R_d | F])[i, j]


class FlightController:
    """Geometric SE(3) controller and mixer for ``n_drones`` identical quadrotors, vectorized.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (mass, inertia, rotor layout, thrust limit).
    n_drones : int
        Number of drones every call handles.
    altitude : float
        Fixed flight altitude, m (the vertical reference).
    gains : FlightGains, optional
        Defaults to ``FlightGains()``, tuned for a Crazyflie-class vehicle.
    timestep : float
        Period of the calls, s (each command is held this long): the step of the motor model.

    Notes
    -----
    ``controller(state, p_ref, v_ref, a_ref)`` runs both stages. For different rates call
    :meth:`position_loop` at the slower rate and :meth:`attitude_loop` every step with its result.
    """

    def __init__(
        self,
        params: VehicleParams,
        n_drones: int,
        altitude: float,
        gains: FlightGains | None = None,
        *,
        timestep: float = 0.002,
    ):
        if not (math.isfinite(timestep) and timestep > 0):
            raise ValueError(f"timestep must be > 0 s, got {timestep!r}")
        if int(n_drones) != n_drones or n_drones < 1:
            raise ValueError(f"n_drones must be a positive integer, got {n_drones!r}")
        if not math.isfinite(altitude):
            raise ValueError(f"altitude must be finite, got {altitude!r}")
        inertia = np.asarray(params.inertia, dtype=float)
        if inertia.shape != (3,) or not np.all(inertia > 0) or not params.mass > 0:
            raise ValueError("VehicleParams: mass and the inertia diagonal (3,) must be positive")
        if not params.thrust_max > 0:
            raise ValueError("VehicleParams: thrust_max must be positive")
        self.params = params
        self.gains = gains if gains is not None else FlightGains()
        self.n_drones = int(n_drones)
        self.altitude = float(altitude)
        self.timestep = float(timestep)
        allocation = allocation_matrix(params)
        if abs(np.linalg.det(allocation)) < 1e-12:
            raise ValueError("VehicleParams: the rotor layout cannot produce every body wrench")
        self.mixer = np.linalg.inv(allocation)  # f = mixer @ [T, Mx, My, Mz]
        self._collective_direction = self.mixer[:, 0].copy()
        if not np.all(self._collective_direction > 0):
            raise ValueError("VehicleParams: the rotor layout needs every rotor for total thrust")
        self._setup_constants(inertia)
        self._setup_buffers()
        self._setup_wrench_map()

    def _setup_constants(self, inertia: np.ndarray) -> None:
        gains, mass, n = self.gains, float(self.params.mass), self.n_drones
        # Constants as full (3, n) / (n,) arrays: numpy ufuncs are fastest without broadcasting.
        self._kp = np.tile([[gains.kp_xy], [gains.kp_xy], [gains.kp_z]], (1, n))
        self._kv = np.tile([[gains.kv_xy], [gains.kv_xy], [gains.kv_z]], (1, n))
        self._mass = np.full((3, n), mass)
        self._tan_tilt = np.full(n, math.tan(gains.tilt_max))
        self._min_vertical_accel = np.full(n, 0.1 * float(self.params.gravity))
        self._minus_one = np.full(n, -1.0)
        # Moment per unit error: -J kR e_R - J kOmega Omega.
        self._attitude_gain = -inertia * np.array(
            [gains.kR_roll_pitch, gains.kR_roll_pitch, gains.kR_yaw]
        )
        self._rate_gain = -inertia * np.array(
            [gains.kOmega_roll_pitch, gains.kOmega_roll_pitch, gains.kOmega_yaw]
        )
        # Omega x J Omega = ((Jz - Jy) q r, (Jx - Jz) r p, (Jy - Jx) p q).
        jx, jy, jz = inertia
        self._gyro = np.array([jz - jy, jx - jz, jy - jx])
        self._thrust_max = float(self.params.thrust_max)
        self._thrust_lead = max(1.0, gains.motor_time_constant / gains.thrust_time_constant)
        self._motor_lag = 1.0 - np.exp(-self.timestep / gains.motor_time_constant)
        self.reset()

    def reset(self) -> None:
        """Put the motor model at hover thrust (the plant's reset state)."""
        self.motor_thrust = np.full((self.n_drones, 4), float(self.params.hover_thrust))

    def _setup_buffers(self) -> None:
        n = self.n_drones
        # Position stage, component-major (3, n): rows x, y, z.
        self._reference = np.zeros((3, n))  # horizontal reference + altitude
        self._reference[2] = self.altitude
        self._reference_velocity = np.zeros((3, n))
        self._feedforward = np.zeros((3, n))
        self._feedforward[2] = self.params.gravity
        # Desired frame, column-major (4, 3, n): columns b1d, b2d, b3d, F; viewed as (n, 3, 4).
        self._columns = np.zeros((4, 3, n))
        self._targets = self._columns.transpose(2, 1, 0)
        # Attitude-stage features, one row per drone: R^T [R_d | F] (12), Omega twice in part
        # (p, q, r, p, q) so that one product gives the gyroscopic terms (q r, r p, p q).
        # The wrench is linear in them: wrench = features @ G.
        self._features = np.zeros((n, _N_FEATURES))
        self._body_targets = self._features[:, :12].reshape(n, 3, 4)
        if not np.shares_memory(self._body_targets, self._features):
            raise RuntimeError("numpy could not view the feature buffer as (n, 3, 4)")
        self._feature_rates = self._features[:, 12:15]
        self._feature_rates_again = self._features[:, 15:17]
        self._feature_products = self._features[:, 17:20]
        self._rates_shifted_1 = self._features[:, 13:16]  # q, r, p
        self._rates_shifted_2 = self._features[:, 14:17]  # r, p, q

    def _setup_wrench_map(self) -> None:
        """``G`` (features -> [T, Mx, My, Mz]) and ``G mixer^T`` (features -> rotor thrusts)."""
        ka, kw, gyro = self._attitude_gain, self._rate_gain, self._gyro
        g = np.zeros((_N_FEATURES, 4))
        g[_BODY[2, 3], 0] = 1.0  # T = F . R e3 = (R^T F)_z
        # e_R = 0.5 vee(E - E^T) with E = R_d^T R = (R^T R_d)^T, so E_ij = body_ji.
        for axis, (plus, minus) in enumerate(
            (((1, 2), (2, 1)), ((2, 0), (0, 2)), ((0, 1), (1, 0)))
        ):
            g[_BODY[plus], axis + 1] = 0.5 * ka[axis]
            g[_BODY[minus], axis + 1] = -0.5 * ka[axis]
            g[12 + axis, axis + 1] = kw[axis]
            g[17 + axis, axis + 1] = gyro[axis]
        self._wrench_map = g
        self._thrust_map = g @ self.mixer.T
        gains, params = self.gains, self.params
        self._kernel_gains = np.array(
            [
                gains.kp_xy,
                gains.kp_z,
                gains.kv_xy,
                gains.kv_z,
                self.altitude,
                float(params.gravity),
                float(params.mass),
                math.tan(gains.tilt_max),
                0.1 * float(params.gravity),
                self._thrust_max,
                self._thrust_lead,
                self._motor_lag,
            ]
        )
        self._kernel_features = np.zeros((self.n_drones, _N_FEATURES))

    def _check_inputs(self, state: DroneStateLike, *references: np.ndarray) -> None:
        n = self.n_drones
        if state.position.shape != (n, 3) or state.velocity.shape != (n, 3):
            raise ValueError(f"state must describe {n} drones (position and velocity (n, 3))")
        shape = (n, 2)
        for name, ref in zip(("p_ref", "v_ref", "a_ref"), references, strict=True):
            # an array's own shape first (np.shape costs a dispatch per call, every step)
            if getattr(ref, "shape", None) != shape and np.shape(ref) != shape:
                raise ValueError(f"{name} must have shape ({n}, 2), got {np.shape(ref)}")

    def position_loop(
        self,
        state: DroneStateLike,
        p_ref: np.ndarray,
        v_ref: np.ndarray,
        a_ref: np.ndarray,
    ) -> np.ndarray:
        """Desired attitude and force from the horizontal reference (position stage).

        Parameters
        ----------
        state : DroneStateLike
            Plant state of all drones (position, velocity, rotation, angular velocity).
        p_ref, v_ref, a_ref : np.ndarray
            Horizontal reference position (m), velocity (m/s) and acceleration (m/s^2),
            shape (n, 2) each.

        Returns
        -------
        np.ndarray
            Shape (n, 3, 4): columns 0-2 the desired rotation ``R_d = [b1d b2d b3d]`` (body to
            world), column 3 the desired force ``F`` in the world frame, N. A view of an internal
            buffer, overwritten by the next call: pass it to :meth:`attitude_loop` (or copy it).
        """
        self._check_inputs(state, p_ref, v_ref, a_ref)
        self._reference[:2] = np.transpose(p_ref)
        self._reference_velocity[:2] = np.transpose(v_ref)
        self._feedforward[:2] = np.transpose(a_ref)
        # F / m = a_ref + g e3 + kp (p_ref - p) + kv (v_ref - v), shape (3, n)
        accel = (
            self._feedforward
            + self._kp * (self._reference - state.position.T)
            + self._kv * (self._reference_velocity - state.velocity.T)
        )
        az = accel[2]
        np.maximum(az, self._min_vertical_accel, out=az)
        # Tilt limit: |F_xy| <= F_z tan(tilt_max), shrinking the horizontal part only:
        # shrink = min(1, limit / |F_xy|) = limit / max(limit, |F_xy|).
        limit = az * self._tan_tilt
        horizontal = np.hypot(accel[0], accel[1])
        accel[:2] *= limit / np.maximum(horizontal, limit)
        self._desired_frame(accel)
        return self._targets

    def _desired_frame(self, accel: np.ndarray) -> None:
        """Fill the desired frame ``R_d`` (yaw 0) and force ``F = m a`` from ``a``, shape (3, n).

        With ``S = |(a_y, a_z)|`` and ``N = |a|``: ``b3 = a / N``, ``b2 = b3 x e1 / |b3 x e1| =
        (0, a_z, -a_y) / S`` and ``b1 = b2 x b3 = (S / N, -a_x b3_y / S, -a_x b3_z / S)``.
        """
        columns = self._columns
        ax, ay, az = accel[0], accel[1], accel[2]
        side = np.hypot(ay, az)
        inv_norm = np.divide(1.0, np.hypot(ax, side))
        minus_inv_side = np.divide(self._minus_one, side)
        b1, b2, b3 = columns[0], columns[1], columns[2]
        np.multiply(accel, inv_norm, out=b3)
        np.multiply(accel, self._mass, out=columns[3])
        np.multiply(b3, ax * minus_inv_side, out=b1)
        np.multiply(side, inv_norm, out=b1[0])
        np.multiply(az, minus_inv_side, out=b2[1])
        np.negative(b2[1], out=b2[1])
        np.multiply(ay, minus_inv_side, out=b2[2])

    def _fill_features(self, state: DroneStateLike, targets: np.ndarray) -> None:
        n = self.n_drones
        if np.shape(targets) != (n, 3, 4) or state.rotation.shape != (n, 3, 3):
            raise ValueError(f"targets must be ({n}, 3, 4) and state.rotation ({n}, 3, 3)")
        np.matmul(state.rotation.transpose(0, 2, 1), targets, out=self._body_targets)
        omega = state.angular_velocity
        self._feature_rates[...] = omega
        self._feature_rates_again[...] = omega[:, :2]
        np.multiply(self._rates_shifted_1, self._rates_shifted_2, out=self._feature_products)

    def wrench(self, state: DroneStateLike, targets: np.ndarray) -> np.ndarray:
        """Demanded total thrust and body moments before mixing and saturation.

        Parameters
        ----------
        state : DroneStateLike
            Plant state of all drones.
        targets : np.ndarray
            Output of :meth:`position_loop`, shape (n, 3, 4).

        Returns
        -------
        np.ndarray
            ``[T, Mx, My, Mz]`` per drone: N and N m (body frame), shape (n, 4), with
            ``T = F . R e3`` and ``M = -J kR e_R - J kOmega Omega + Omega x J Omega``.
        """
        self._fill_features(state, targets)
        return self._features @ self._wrench_map

    def attitude_loop(self, state: DroneStateLike, targets: np.ndarray) -> np.ndarray:
        """Rotor thrusts that track the desired attitude and force (attitude stage and mixer).

        Parameters
        ----------
        state : DroneStateLike
            Plant state of all drones.
        targets : np.ndarray
            Output of :meth:`position_loop`, shape (n, 3, 4).

        Returns
        -------
        np.ndarray
            Rotor thrust commands, N, shape (n, 4), each in ``[0, thrust_max]``: the mixer's
            demand (saturated by priority), then led to compensate the motor lag
            (``FlightGains.thrust_time_constant``) and clipped.
        """
        self._fill_features(state, targets)
        thrusts = self._features @ self._thrust_map  # = mixer @ wrench, per drone
        lowest, highest = thrusts.min(), thrusts.max()
        if not (math.isfinite(lowest) and math.isfinite(highest)):
            raise ValueError("non-finite rotor thrusts: check the state and the references")
        if lowest < 0.0 or highest > self._thrust_max:
            thrusts = self._saturate(self._features @ self._wrench_map)
        model = self.motor_thrust  # the own motor model's thrusts, N (n, 4)
        if self._thrust_lead > 1.0:  # motor-lag compensation, then back into [0, thrust_max]
            thrusts -= model
            thrusts *= self._thrust_lead
            thrusts += model
            np.maximum(thrusts, 0.0, out=thrusts)
            np.minimum(thrusts, self._thrust_max, out=thrusts)
        model += (thrusts - model) * self._motor_lag  # held for one timestep
        return thrusts

    def _saturate(self, wrench: np.ndarray) -> np.ndarray:
        mixer = self.mixer
        roll_pitch = wrench[:, 1:3] @ mixer[:, 1:3].T
        yaw = wrench[:, 3:4] * mixer[:, 3]
        return saturate_thrusts(
            wrench[:, 0], roll_pitch, yaw, self._collective_direction, self._thrust_max
        )

    def __call__(
        self,
        state: DroneStateLike,
        p_ref: np.ndarray,
        v_ref: np.ndarray,
        a_ref: np.ndarray,
    ) -> np.ndarray:
        """Rotor thrust commands for all drones (position stage, attitude stage, mixer).

        Parameters
        ----------
        state : DroneStateLike
            Plant state of all drones.
        p_ref, v_ref, a_ref : np.ndarray
            Horizontal reference position (m), velocity (m/s), acceleration (m/s^2), (n, 2) each.

        Returns
        -------
        np.ndarray
            Rotor thrust commands, N, shape (n, 4), each in ``[0, thrust_max]``.
        """
        self._check_inputs(state, p_ref, v_ref, a_ref)
        thrusts = np.empty((self.n_drones, 4))
        status = _control(
            _f64(state.position),
            _f64(state.velocity),
            _f64(state.rotation),
            _f64(state.angular_velocity),
            _f64(p_ref),
            _f64(v_ref),
            _f64(a_ref),
            self._kernel_gains,
            self._thrust_map,
            self._wrench_map,
            self.mixer,
            self._collective_direction,
            self.motor_thrust,
            self._kernel_features,
            thrusts,
        )
        if status:
            raise ValueError("non-finite rotor thrusts: check the state and the references")
        return thrusts


def _f64(array) -> np.ndarray:
    """``array`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(array, dtype=np.float64)


@njit(cache=True)
def _control(
    position,
    velocity,
    rotation,
    omega,
    p_ref,
    v_ref,
    a_ref,
    k,
    thrust_map,
    wrench_map,
    mixer,
    direction,
    motor,
    features,
    out,
):  # pragma: no cover - compiled; tested against the numpy stages
    """Both stages, the mixer and the lead for all drones (:meth:`FlightController.__call__`).

    ``k`` holds kp_xy, kp_z, kv_xy, kv_z, altitude, g, mass, tan(tilt_max), the least vertical
    acceleration, thrust_max, the thrust lead and the motor model's lag factor. Writes the
    commands into ``out`` (n, 4) and advances ``motor``; returns 1 for non-finite thrusts (then
    nothing is advanced), else 0. As in :meth:`FlightController.attitude_loop`, the saturating
    mixer is used for every drone when any rotor demand leaves ``[0, thrust_max]``.
    """
    kp_xy, kp_z, kv_xy, kv_z, altitude, gravity, mass = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    tan_tilt, min_az, thrust_max, lead, motor_lag = k[7], k[8], k[9], k[10], k[11]
    n = position.shape[0]
    target = np.empty((3, 4))
    lowest, highest, finite = np.inf, -np.inf, True
    for d in range(n):
        # position stage: F / m = a_ref + g e3 + kp e_p + kv e_v, vertical floor, tilt limit
        ax = (
            a_ref[d, 0]
            + kp_xy * (p_ref[d, 0] - position[d, 0])
            + kv_xy * (v_ref[d, 0] - velocity[d, 0])
        )
        ay = (
            a_ref[d, 1]
            + kp_xy * (p_ref[d, 1] - position[d, 1])
            + kv_xy * (v_ref[d, 1] - velocity[d, 1])
        )
        az = gravity + kp_z * (altitude - position[d, 2]) + kv_z * (0.0 - velocity[d, 2])
        finite = finite and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)
        az = max(az, min_az)
        limit = az * tan_tilt
        horizontal = math.hypot(ax, ay)
        shrink = limit / max(horizontal, limit)
        ax *= shrink
        ay *= shrink
        # desired frame (yaw 0): columns b1, b2, b3 and F = m a
        side = math.hypot(ay, az)
        inv_norm = 1.0 / math.hypot(ax, side)
        minus_inv_side = -1.0 / side
        b3x, b3y, b3z = ax * inv_norm, ay * inv_norm, az * inv_norm
        along = ax * minus_inv_side
        target[0, 0], target[1, 0], target[2, 0] = side * inv_norm, b3y * along, b3z * along
        target[0, 1], target[1, 1], target[2, 1] = 0.0, -(az * minus_inv_side), ay * minus_inv_side
        target[0, 2], target[1, 2], target[2, 2] = b3x, b3y, b3z
        target[0, 3], target[1, 3], target[2, 3] = ax * mass, ay * mass, az * mass
        # attitude-stage features: R^T [R_d | F], Omega, (p, q), (q r, r p, p q)
        f = features[d]
        for i in range(3):
            for j in range(4):
                f[4 * i + j] = (
                    rotation[d, 0, i] * target[0, j]
                    + rotation[d, 1, i] * target[1, j]
                    + rotation[d, 2, i] * target[2, j]
                )
        p, q, r = omega[d, 0], omega[d, 1], omega[d, 2]
        f[12], f[13], f[14], f[15], f[16] = p, q, r, p, q
        f[17], f[18], f[19] = q * r, r * p, p * q
        # the four sums side by side (each in the order of i, from 0.0): independent chains
        t0 = t1 = t2 = t3 = 0.0
        for i in range(20):
            t0 += f[i] * thrust_map[i, 0]
            t1 += f[i] * thrust_map[i, 1]
            t2 += f[i] * thrust_map[i, 2]
            t3 += f[i] * thrust_map[i, 3]
        out[d, 0], out[d, 1], out[d, 2], out[d, 3] = t0, t1, t2, t3
        for total in (t0, t1, t2, t3):
            finite = finite and math.isfinite(total)
            lowest = min(lowest, total)
            highest = max(highest, total)
    if not finite:
        return 1
    if lowest < 0.0 or highest > thrust_max:
        _saturate_all(features, wrench_map, mixer, direction, thrust_max, out)
    for d in range(n):
        for j in range(4):
            command = out[d, j]
            if lead > 1.0:  # motor-lag compensation, then back into [0, thrust_max]
                command = (command - motor[d, j]) * lead + motor[d, j]
                command = min(max(command, 0.0), thrust_max)
                out[d, j] = command
            motor[d, j] += (command - motor[d, j]) * motor_lag
    return 0


@njit(cache=True)
def _saturate_all(
    features, wrench_map, mixer, direction, thrust_max, out
):  # pragma: no cover - compiled; tested against saturate_thrusts
    """:func:`saturate_thrusts` of every drone's wrench ``features @ wrench_map``, into ``out``."""
    n = features.shape[0]
    wrench = np.empty(4)
    upper = np.empty(4)
    g_rp = np.empty(4)
    g_yaw = np.empty(4)
    moments = np.empty(4)
    spread_rp = np.empty((4, 4))
    for j in range(4):
        upper[j] = thrust_max / direction[j]
    for d in range(n):
        for c in range(4):
            total = 0.0
            for i in range(20):
                total += features[d, i] * wrench_map[i, c]
            wrench[c] = total
        for j in range(4):
            g_rp[j] = (wrench[1] * mixer[j, 1] + wrench[2] * mixer[j, 2]) / direction[j]
            g_yaw[j] = (wrench[3] * mixer[j, 3]) / direction[j]
        rp_room = np.inf
        for j in range(4):
            for i in range(4):
                spread_rp[j, i] = g_rp[j] - g_rp[i]
                if spread_rp[j, i] > 0:
                    rp_room = min(rp_room, upper[j] / spread_rp[j, i])
        rp_scale = min(rp_room, 1.0)
        yaw_room = np.inf
        for j in range(4):
            g_rp[j] *= rp_scale
            for i in range(4):
                spread_rp[j, i] *= rp_scale
        for j in range(4):
            for i in range(4):
                spread_yaw = g_yaw[j] - g_yaw[i]
                if spread_yaw > 0:
                    yaw_room = min(yaw_room, max(upper[j] - spread_rp[j, i], 0.0) / spread_yaw)
        yaw_scale = min(yaw_room, 1.0)
        lowest, highest = -np.inf, np.inf
        for j in range(4):
            moments[j] = g_rp[j] + g_yaw[j] * yaw_scale
            lowest = max(lowest, -moments[j])
            highest = min(highest, upper[j] - moments[j])
        collective = min(max(wrench[0], lowest), max(lowest, highest))
        for j in range(4):
            out[d, j] = min(max(direction[j] * (moments[j] + collective), 0.0), thrust_max)


def random_reference(
    rng: np.random.Generator,
    n_drones: int,
    duration: float,
    control_dt: float,
    max_speed: float = 1.0,
    max_accel: float = 2.0,
    segment: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random double-integrator references at the MPC's limits (for measuring tracking error).

    Every ``segment`` seconds each drone draws a direction uniformly at random and accelerates
    along it at ``max_accel``, or at the largest magnitude that keeps the speed at the end of the
    segment within ``max_speed`` (speed along a constant-acceleration arc is convex in time, so the
    whole segment then respects it). Positions and velocities are exact double-integrator
    samples, starting at rest at the origin.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the directions.
    n_drones : int
        Number of independent references.
    duration : float
        Length, s.
    control_dt : float
        Sample period, s; ``segment`` must be an integer multiple of it.
    max_speed, max_accel : float
        Speed (m/s) and acceleration (m/s^2) limits.
    segment : float
        Hold time of each acceleration, s (the MPC step).

    Returns
    -------
    position, velocity, acceleration : np.ndarray
        Horizontal reference relative to the start, m, m/s, m/s^2, each shape (T, n, 2) with
        ``T = round(duration / control_dt)``; sample k is at time ``k * control_dt``.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if min(duration, control_dt, max_speed, max_accel, segment) <= 0 or n_drones < 1:
        raise ValueError("duration, control_dt, limits and segment must be > 0, n_drones >= 1")
    per_segment = round(segment / control_dt)
    if per_segment < 1 or abs(per_segment * control_dt - segment) > 1e-9 * segment:
        raise ValueError("segment must be an integer multiple of control_dt")
    n_segments = math.ceil(duration / segment)
    accel = np.zeros((n_segments, n_drones, 2))
    velocity = np.zeros((n_drones, 2))
    for index in range(n_segments):
        angle = rng.uniform(0.0, 2.0 * math.pi, n_drones)
        direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        along = np.sum(velocity * direction, axis=1)
        room = max_speed**2 - np.sum(velocity**2, axis=1)
        # largest s with |v + s T d| <= max_speed
        reach = (-along + np.sqrt(along**2 + np.maximum(room, 0.0))) / segment
        accel[index] = direction * np.minimum(max_accel, reach)[:, None]
        velocity = velocity + accel[index] * segment
    samples = round(duration / control_dt)
    a = np.repeat(accel, per_segment, axis=0)[:samples]
    # exact integration of piecewise-constant acceleration, sample by sample
    v = np.concatenate([np.zeros((1, n_drones, 2)), np.cumsum(a * control_dt, axis=0)[:-1]])
    p = np.concatenate(
        [
            np.zeros((1, n_drones, 2)),
            np.cumsum(v * control_dt + 0.5 * a * control_dt**2, axis=0)[:-1],
        ]
    )
    return p, v, a


def scaled_gains(gains: FlightGains, scale: float) -> FlightGains:
    """The gains for the quadrotor scaled by L = ``scale`` (models/quadrotor/SCALING.md).

    Larger drones (L > 1) lose attitude authority: the largest body moment grows as thrust x arm
    ~ L^4 and the inertia as L^5, so the largest angular acceleration falls as 1 / L; with the
    Crazyflie's attitude gains (angular accelerations per radian) a drone of L = 4 saturated its
    rotors and fell (``benchmarks/tracking.py --scales``). So the attitude loop is slowed as
    Froude similarity slows time (t ~ L^0.5): kR / L and kOmega / L^0.5 (the same damping
    ratio). The position gains stay (the same acceleration and speed limits). Drones of
    L <= 1 keep every gain: they have more authority, and faster attitude gains would fight the
    unchanged 30 ms motor lag.
    """
    factor = max(1.0, float(scale))
    if factor == 1.0:
        return gains
    root = math.sqrt(factor)
    return replace(
        gains,
        kR_roll_pitch=gains.kR_roll_pitch / factor,
        kR_yaw=gains.kR_yaw / factor,
        kOmega_roll_pitch=gains.kOmega_roll_pitch / root,
        kOmega_yaw=gains.kOmega_yaw / root,
    )


def scaled_tracking_margin(margin: float, scale: float) -> float:
    """The tracking share of the cell margin for the quadrotor scaled by L = ``scale``, m:
    ``margin x max(1, L)`` (Froude similarity: the errors of similar manoeuvres scale with L).
    Measured with :func:`scaled_gains` (``benchmarks/tracking.py --seeds 3 --drones 4
    --duration 10 --scales 0.433 2 4.33``: Lighthouse estimate, rotor drag, true motor tau
    0.015, 0.03 and 0.07 s, the ends of ``[agents] radius``): worst 4.62 cm at L = 0.433
    (against 5 cm), 6.03 cm at L = 2 (10 cm), 9.78 cm at L = 4.33 (21.7 cm)."""
    return margin * max(1.0, float(scale))


class _Subset:
    """The rows ``index`` of a drone state (what :class:`FlightController` reads)."""

    __slots__ = ("position", "velocity", "rotation", "angular_velocity")

    def __init__(self, state: DroneStateLike, index: np.ndarray):
        self.position = state.position[index]
        self.velocity = state.velocity[index]
        self.rotation = state.rotation[index]
        self.angular_velocity = state.angular_velocity[index]


class FleetFlightController:
    """The flight controller for drones of different sizes: each drone flown with its own
    vehicle parameters (mass, inertia, thrust limit, mixer from its rotor positions).

    Drones with equal parameters share one :class:`FlightController`'s constants; a call runs
    each group's rows through its compiled kernel, all groups in one compiled call. The gains are the same for every
    drone: they are per unit mass and inertia (accelerations), so with the thrust-to-weight
    ratio kept by the scaling (models/quadrotor/SCALING.md) each drone's ideal closed loop has the
    same bandwidth; what the larger ones lose is attitude authority (largest angular
    acceleration ~ 1/L), measured by ``benchmarks/tracking.py --scales``.

    Parameters
    ----------
    fleet : sequence of VehicleParams
        One per drone, length n.
    scales : sequence of float
        Each drone's length scale L_i (its gains are :func:`scaled_gains` of ``gains``).
    altitude, gains, timestep
        As in :class:`FlightController`.
    """

    def __init__(
        self,
        fleet,
        scales,
        altitude: float,
        gains: FlightGains | None = None,
        *,
        timestep: float = 0.002,
    ):
        fleet = tuple(fleet)
        scales = [float(v) for v in scales]
        if not fleet or len(scales) != len(fleet):
            raise ValueError("fleet and scales must hold one entry per drone (at least one)")
        self.n_drones = len(fleet)
        self.gains = gains if gains is not None else FlightGains()
        groups: dict[int, list[int]] = {}
        first: dict[int, int] = {}
        for i, params in enumerate(fleet):
            key = next(
                (
                    k
                    for k, j in first.items()
                    if _same_vehicle(fleet[j], params) and scales[j] == scales[i]
                ),
                len(first),
            )
            first.setdefault(key, i)
            groups.setdefault(key, []).append(i)
        self.groups = [np.array(rows) for rows in groups.values()]
        self.controllers = [
            FlightController(
                fleet[first[key]],
                len(rows),
                altitude,
                scaled_gains(self.gains, scales[first[key]]),
                timestep=timestep,
            )
            for key, rows in groups.items()
        ]
        self._group_of = np.empty(self.n_drones, dtype=int)
        for g, rows in enumerate(self.groups):
            self._group_of[rows] = g
        # one compiled call for all groups (:func:`_control_groups`): each group's kernel inputs
        # stacked, its drones listed in ``_order[_bounds[g]:_bounds[g + 1]]``
        self._order = np.concatenate(self.groups).astype(np.intp)
        self._bounds = np.cumsum([0] + [len(rows) for rows in self.groups]).astype(np.intp)
        stack = lambda name: np.ascontiguousarray(  # noqa: E731
            np.stack([getattr(c, name) for c in self.controllers])
        )
        self._kernel = tuple(
            stack(name)
            for name in (
                "_kernel_gains", "_thrust_map", "_wrench_map", "mixer", "_collective_direction"
            )
        )  # fmt: skip
        self.reset()

    def gains_of(self, drone: int) -> FlightGains:
        """The gains drone ``drone`` is flown with."""
        return self.controllers[self._group_of[drone]].gains

    def reset(self) -> None:
        """Every drone's motor model at its hover thrust."""
        self.motor_thrust = np.empty((self.n_drones, 4))
        for rows, controller in zip(self.groups, self.controllers, strict=True):
            controller.reset()
            self.motor_thrust[rows] = controller.motor_thrust

    def __call__(self, state, p_ref, v_ref, a_ref) -> np.ndarray:
        """Rotor thrust commands for all drones, N, shape (n, 4) (see
        :meth:`FlightController.__call__`): each group's rows through the same kernel as its
        :class:`FlightController` (:meth:`call_groups` is that, one Python call per group)."""
        n = self.n_drones
        if state.position.shape != (n, 3) or state.rotation.shape != (n, 3, 3):
            raise ValueError(f"state must describe {n} drones")
        for name, ref in (("p_ref", p_ref), ("v_ref", v_ref), ("a_ref", a_ref)):
            if np.shape(ref) != (n, 2):
                raise ValueError(f"{name} must have shape ({n}, 2), got {np.shape(ref)}")
        thrusts = np.empty((n, 4))
        status = _control_groups(
            _f64(state.position), _f64(state.velocity), _f64(state.rotation),
            _f64(state.angular_velocity), _f64(p_ref), _f64(v_ref), _f64(a_ref),
            self._order, self._bounds, *self._kernel, self.motor_thrust, thrusts,
        )  # fmt: skip
        if status:
            raise ValueError("non-finite rotor thrusts: check the state and the references")
        return thrusts

    def call_groups(self, state, p_ref, v_ref, a_ref) -> np.ndarray:
        """:meth:`__call__` as one :class:`FlightController` call per group (the reference the
        tests compare the compiled path with; it advances the groups' own motor models)."""
        p_ref, v_ref, a_ref = (np.asarray(ref, dtype=float) for ref in (p_ref, v_ref, a_ref))
        thrusts = np.empty((self.n_drones, 4))
        for rows, controller in zip(self.groups, self.controllers, strict=True):
            thrusts[rows] = controller(_Subset(state, rows), p_ref[rows], v_ref[rows], a_ref[rows])
        return thrusts


@njit(cache=True)
def _control_groups(
    position,
    velocity,
    rotation,
    omega,
    p_ref,
    v_ref,
    a_ref,
    order,
    bounds,
    gains,
    thrust_maps,
    wrench_maps,
    mixers,
    directions,
    motor,
    out,
):  # pragma: no cover - compiled; tested against FleetFlightController.call_groups
    """:func:`_control` for each group of equal drones (rows ``order[bounds[g]:bounds[g + 1]]``
    with the group's stacked kernel inputs), gathered and scattered back; 1 for non-finite."""
    for g in range(bounds.size - 1):
        rows = order[bounds[g] : bounds[g + 1]]
        k = rows.size
        mine = np.empty((k, 4))
        model = np.empty((k, 4))
        for r in range(k):
            model[r] = motor[rows[r]]
        status = _control(
            position[rows], velocity[rows], rotation[rows], omega[rows], p_ref[rows],
            v_ref[rows], a_ref[rows], gains[g], thrust_maps[g], wrench_maps[g], mixers[g],
            directions[g], model, np.zeros((k, _N_FEATURES)), mine,
        )  # fmt: skip
        if status:
            return 1
        for r in range(k):
            out[rows[r]] = mine[r]
            motor[rows[r]] = model[r]
    return 0


def _same_vehicle(a: VehicleParams, b: VehicleParams) -> bool:
    """Every parameter equal (arrays elementwise): the two drones can share one controller."""
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
