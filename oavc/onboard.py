"""On-board own-state estimation: what each drone believes about its own state (DESIGN "Imperfect
knowledge").

The flight controller, the MPC and the agent's own cell read the estimate (an :class:`OwnState`,
the fields of :class:`oavc.plant.DroneState` without the plant's motor thrusts); the simulator's
truth is kept for the metrics. ``[localization] model = "perfect"``: the estimate is the truth.

Otherwise, like the Crazyflie's on-board filter, a Kalman filter fuses the IMU at the physics rate
with position fixes at their own rate:

* IMU (:class:`ImuModel`, Bosch BMI088, the Crazyflie 2.x IMU): the model's accelerometer
  (specific force) and gyro, body frame, plus white noise (noise densities of the datasheet) and a
  slowly wandering bias.
* Attitude is NOT estimated here: the estimate is the true attitude times a small rotation error,
  a Gauss-Markov process of std ``attitude_std`` (per axis) and correlation ``attitude_time``, the
  size the Crazyflie's filter reaches with the pose (Lighthouse, mocap) or position fixes; the
  angular velocity is the noisy, biased gyro. The attitude error enters the position filter
  honestly: the measured specific force is rotated to the world with the ESTIMATED attitude, so a
  tilt error of d rad shows as a horizontal acceleration error g d, which the filter covers with
  its bias state (its random walk is sized for it).
* Position fixes (:class:`FixModel`): true position plus white noise plus a first-order
  Gauss-Markov error (std ``correlated_std``, ``correlation_time``): low-frequency errors are the
  realistic case (Lighthouse geometry, UWB multipath).
* Filter: per drone and axis the state ``[p, v, b, e]`` (position, world velocity, acceleration
  bias, the fix's correlated error), predicted every physics step with the IMU, corrected with
  ``z = p + e + w`` at the fix rate. The noise model is shared by all drones and axes, so the
  covariance (4, 4) is propagated once; the states are one (n, 3, 4) array.

``position_bound`` (m) bounds each agent's horizontal own-position error: ``BOUND_SIGMAS`` times
the filter's largest steady-state position std (just before a fix). The horizontal error of an
isotropic 2-D Gaussian exceeds k sigma with probability exp(-k^2 / 2): k = 3.72 gives 1e-3.

Pure numerical code: no mujoco import (the true IMU readings come from
:meth:`oavc.plant.Plant.imu`). One physics step of the estimator is one compiled call
(:func:`_imu_step`, numba, cached on disk), fed with normal draws taken in one numpy call per fix
period (the same values, in the same order, as one call per noise term); the numpy formulation of
the same step (:meth:`OnboardEstimator.step_imu_numpy`) is kept as the reference the tests compare
it with (agreement to rounding, ~1e-15 relative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from oavc.geometry import _fma

GRAVITY = 9.81  # m/s^2
BOUND_SIGMAS = 3.72  # horizontal error > k sigma with probability exp(-k^2/2) = 1e-3
BOUND_EXCEEDANCE = 1e-3  # the stated fraction of steps above position_bound
_STEADY_STD: dict[tuple, float] = {}  # PositionFilter.steady_position_std by filter


@dataclass(frozen=True)
class ImuModel:
    """Noise of a Crazyflie-class IMU (Bosch BMI088 datasheet, BST-BMI088-DS001).

    Attributes
    ----------
    gyro_density : float
        Gyro white-noise density, rad/s/sqrt(Hz): 0.014 deg/s/sqrt(Hz) (datasheet).
    gyro_bias_std : float
        Residual gyro bias after the on-ground calibration, rad/s, per axis (0.1 deg/s, assumed:
        the Crazyflie averages the gyro at rest before take-off).
    accel_density : float
        Accelerometer white-noise density, m/s^2/sqrt(Hz): 175 micro-g/sqrt(Hz) (datasheet).
    accel_bias_std : float
        Residual accelerometer bias, m/s^2, per axis (2 mg, assumed after calibration; the
        datasheet's zero-g offset before calibration is 20 mg).
    accel_bias_walk : float
        Random walk of the accelerometer bias, m/s^2/sqrt(s) (assumed).
    """

    gyro_density: float = math.radians(0.014)
    gyro_bias_std: float = math.radians(0.1)
    accel_density: float = 175e-6 * GRAVITY
    accel_bias_std: float = 2e-3 * GRAVITY
    accel_bias_walk: float = 1e-4


@dataclass(frozen=True)
class FixModel:
    """Position fixes and the attitude accuracy of one localization system.

    Attributes
    ----------
    rate : float
        Fix rate, Hz.
    white_std : float
        White part of the fix error, m, per axis.
    correlated_std : float
        Stationary std of the Gauss-Markov part, m, per axis.
    correlation_time : float
        Its correlation time, s (0: that part is white too).
    attitude_std : float
        Attitude error of the estimate, rad, per axis.
    attitude_time : float
        Correlation time of the attitude error, s.
    """

    rate: float
    white_std: float
    correlated_std: float
    correlation_time: float
    attitude_std: float
    attitude_time: float = 1.0


#: The presets (values and sources in scenarios/README.md, "Localization presets").
PRESETS: dict[str, FixModel] = {
    "mocap": FixModel(100.0, 0.5e-3, 1.0e-3, 1.0, math.radians(0.1)),
    "lighthouse": FixModel(50.0, 2.0e-3, 5.0e-3, 2.0, math.radians(0.5)),
    "uwb": FixModel(100.0, 0.05, 0.08, 2.0, math.radians(1.0)),
}


def fix_model(config: Any) -> FixModel | None:
    """The fix model of a ``[localization]`` table (None for ``"perfect"``).

    ``"custom"``: ``position_noise`` sigma is the total std per axis, split into a white quarter
    and a correlated three quarters of the variance (sigma/2 white, sigma sqrt(3)/2 correlated;
    all white when ``correlation_time`` = 0); the attitude error is the Lighthouse preset's.
    """
    if config.model == "perfect":
        return None
    if config.model != "custom":
        return PRESETS[config.model]
    sigma, tau = float(config.position_noise), float(config.correlation_time)
    if tau == 0:
        return FixModel(float(config.rate), sigma, 0.0, 0.0, PRESETS["lighthouse"].attitude_std)
    return FixModel(
        float(config.rate),
        sigma / 2,
        sigma * math.sqrt(3) / 2,
        tau,
        PRESETS["lighthouse"].attitude_std,
    )


@dataclass(frozen=True)
class OwnState:
    """An on-board estimate of all drones' own states.

    Attributes
    ----------
    position : np.ndarray
        Centre of mass, world frame, m, shape (n, 3).
    velocity : np.ndarray
        Linear velocity, world frame, m/s, shape (n, 3).
    rotation : np.ndarray
        Body-to-world rotation matrices, shape (n, 3, 3).
    quaternion : np.ndarray
        Attitude (w, x, y, z), shape (n, 4).
    angular_velocity : np.ndarray
        Angular velocity, BODY frame, rad/s, shape (n, 3) (the gyro).
    """

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray


class PositionFilter:
    """Kalman filter on ``[p, v, b, e]`` per drone and axis with one shared covariance.

    Parameters
    ----------
    fix : FixModel
        Fix rate and noise.
    imu : ImuModel
        Accelerometer noise and bias.
    timestep : float
        IMU period, s.
    attitude_std, attitude_time : float
        Attitude error (rad) and its correlation time (s): the filter's bias random walk covers
        the horizontal acceleration error ``g * attitude`` it causes.
    """

    def __init__(self, fix: FixModel, imu: ImuModel, timestep: float):
        dt = float(timestep)
        self.dt = dt
        phi = math.exp(-dt / fix.correlation_time) if fix.correlation_time > 0 else 0.0
        self.F = np.array(
            [[1, dt, -0.5 * dt * dt, 0], [0, 1, -dt, 0], [0, 0, 1, 0], [0, 0, 0, phi]], float
        )
        self.B = np.array([0.5 * dt * dt, dt, 0.0, 0.0])  # the measured acceleration's input
        qa = imu.accel_density**2  # m^2/s^3
        tilt = GRAVITY * fix.attitude_std  # m/s^2 of acceleration error per axis
        qb = imu.accel_bias_walk**2 + 2.0 * tilt**2 / fix.attitude_time  # GM-equivalent walk
        q = np.zeros((4, 4))
        q[:2, :2] = qa * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        q[2, 2] = qb * dt
        q[3, 3] = fix.correlated_std**2 * (1.0 - phi**2)
        self.Q = q
        self.R = fix.white_std**2
        self.H = np.array([1.0, 0.0, 0.0, 1.0])
        self.every = max(1, int(round(1.0 / (fix.rate * dt))))
        self.P0 = np.diag([0.0, 0.0, imu.accel_bias_std**2 + tilt**2, fix.correlated_std**2])
        self.P = self.P0.copy()

    def predict(self, x: np.ndarray, accel: np.ndarray) -> None:
        """One IMU step in place: x (n, 3, 4), accel the measured world acceleration (n, 3)."""
        x[...] = x @ self.F.T + accel[..., None] * self.B
        self.P = self.F @ self.P @ self.F.T + self.Q

    def update(self, x: np.ndarray, z: np.ndarray) -> None:
        """One fix in place: z (n, 3), m."""
        ph = self.P @ self.H
        k = ph / (self.H @ ph + self.R)
        innovation = z - (x[..., 0] + x[..., 3])
        x += innovation[..., None] * k
        self.P = self.P - np.outer(k, ph)
        self.P = 0.5 * (self.P + self.P.T)

    def steady_position_std(self, periods: int = 3000) -> float:
        """Largest position std of the periodic steady state (just before a fix), m.

        A function of the filter's matrices only: computed once per distinct filter in a
        process (a run's set-up asks for it; a campaign builds the same filter per seed)."""
        key = (periods, self.every, float(self.R)) + tuple(
            a.tobytes() for a in (self.P0, self.F, self.Q, self.H)
        )
        if key not in _STEADY_STD:
            _STEADY_STD[key] = self._steady_position_std(periods)
        return _STEADY_STD[key]

    def _steady_position_std(self, periods: int) -> float:
        P, worst = self.P0.copy(), 0.0
        F, Q, H = self.F, self.Q, self.H
        Fk, Qk = np.eye(4), np.zeros((4, 4))
        for _ in range(self.every):  # one fix period in one map
            Fk, Qk = F @ Fk, F @ Qk @ F.T + Q
        for _ in range(periods):
            P = Fk @ P @ Fk.T + Qk
            worst_new = math.sqrt(P[0, 0])
            ph = P @ H
            P = P - np.outer(ph / (H @ ph + self.R), ph)
            if abs(worst_new - worst) < 1e-12:
                break
            worst = worst_new
        return max(worst, worst_new)


class OnboardEstimator:
    """Own-state estimates of all drones from their (simulated) IMU and position fixes.

    Parameters
    ----------
    config : LocalizationConfig
        The ``[localization]`` table (``model``; for ``"custom"`` its noise, rate and correlation).
    n_drones : int
        Number of drones n.
    timestep : float
        Physics step = IMU period, s.
    rng : numpy.random.Generator, optional
        The sensor noise's stream (required unless ``"perfect"``).
    imu : ImuModel, optional
        IMU noise (default BMI088).
    fix : FixModel, optional
        Overrides the table's fix model (tests, studies).
    """

    def __init__(
        self,
        config: Any,
        n_drones: int,
        timestep: float,
        rng: np.random.Generator | None = None,
        *,
        imu: ImuModel | None = None,
        fix: FixModel | None = None,
    ):
        self.model = config.model
        self.n = int(n_drones)
        self.dt = float(timestep)
        self.imu = imu or ImuModel()
        self.fix = fix if fix is not None else fix_model(config)
        self.rng = rng
        if self.fix is not None:
            if rng is None:
                raise ValueError("a realistic [localization] model needs a random stream")
            self.filter = PositionFilter(self.fix, self.imu, self.dt)
            self._bound = BOUND_SIGMAS * self.filter.steady_position_std()
        else:
            self.filter, self._bound = None, 0.0

    @property
    def perfect(self) -> bool:
        """Whether the estimate is the truth."""
        return self.fix is None

    @property
    def position_bound(self) -> float:
        """Bound on each agent's horizontal own-position error, m (0 for ``"perfect"``).

        ``BOUND_SIGMAS`` x the filter's steady-state position std just before a fix (which holds
        the fix's correlated error the filter cannot tell from motion): exceeded in about
        ``BOUND_EXCEEDANCE`` of the steps when the filter's model holds.
        """
        return self._bound

    # ------------------------------------------------------------------ the run
    def reset(self, truth: Any) -> Any:
        """Start at the true initial state (on the ground the Crazyflie knows where it is)."""
        if self.perfect:
            self.state = truth
            return truth
        n, rng, imu, fix = self.n, self.rng, self.imu, self.fix
        self.step_count = 0
        self.x = np.zeros((n, 3, 4))
        self.x[..., 0] = truth.position
        self.x[..., 1] = truth.velocity
        self.filter.P = self.filter.P0.copy()
        self.gyro_bias = imu.gyro_bias_std * rng.standard_normal((n, 3))
        self.accel_bias = imu.accel_bias_std * rng.standard_normal((n, 3))
        self.fix_error = fix.correlated_std * rng.standard_normal((n, 3))
        self.attitude_error = fix.attitude_std * rng.standard_normal((n, 3))
        self._phi_fix = math.exp(-self.dt / fix.correlation_time) if fix.correlation_time else 0.0
        self._phi_att = math.exp(-self.dt / fix.attitude_time)
        self._no_fix_noise = np.zeros((2, n, 3))
        self._pending, self._pending_next = None, 0  # draws of the steps to the next fix
        phi = self._phi_fix**self.filter.every  # the fix error's decay over one fix period
        self._kernel_scalars = np.array(
            [
                self.filter.R,
                imu.accel_bias_walk * math.sqrt(self.dt),
                imu.accel_density * (1.0 / math.sqrt(self.dt)),
                imu.gyro_density * (1.0 / math.sqrt(self.dt)),
                self._phi_att,
                math.sqrt(1.0 - self._phi_att**2) * fix.attitude_std,
                phi,
                math.sqrt(1.0 - phi**2) * fix.correlated_std,
                fix.white_std,
            ]
        )
        self.state = self._estimate(truth, truth.angular_velocity)
        return self.state

    def step(self, t: float, truth: Any, plant: Any) -> Any:
        """Advance one physics step (time ``t``, s): IMU predict, a fix when due; the estimate.

        Parameters
        ----------
        t : float
            Time after the step, s.
        truth : DroneState
            The true state after the step (for the simulated sensors only).
        plant : object with ``imu() -> (gyro, accel)``
            True IMU readings of the step (body frame, rad/s and m/s^2, shape (n, 3) each).
        """
        if self.perfect:
            self.state = truth
            return truth
        gyro, accel = plant.imu()
        return self.step_imu(truth, gyro, accel)

    def step_imu(self, truth: Any, gyro: np.ndarray, accel: np.ndarray) -> OwnState:
        """:meth:`step` with the true IMU readings given (body frame, rad/s, m/s^2, (n, 3)).

        One compiled call (:func:`_imu_step`); the normal draws of all steps up to the next fix
        come in one ``standard_normal`` call (:meth:`_draw_period`), which gives the values of
        one call per term, in the same order. (Do not mix with :meth:`step_imu_numpy` on one
        estimator: that draws per step.)
        """
        n, flt = self.n, self.filter
        if self._pending is None or self._pending_next == len(self._pending[0]):
            self._draw_period()
        imu_noise, fix_noise = self._pending
        noise = imu_noise[self._pending_next]
        self._pending_next += 1
        self.step_count += 1
        due = self.step_count % flt.every == 0
        if not due:
            fix_noise = self._no_fix_noise
        kinematics = np.empty((3, n, 3))  # position, velocity, angular velocity (the gyro)
        rotation, quaternion = np.empty((n, 3, 3)), np.empty((n, 4))
        _imu_step(
            np.ascontiguousarray(truth.rotation, dtype=float),
            np.ascontiguousarray(truth.position, dtype=float),
            np.ascontiguousarray(gyro, dtype=float),
            np.ascontiguousarray(accel, dtype=float),
            noise,
            fix_noise,
            due,
            self.accel_bias,
            self.gyro_bias,
            self.attitude_error,
            self.fix_error,
            self.x,
            flt.P,  # C-contiguous: reset copies P0, PositionFilter.update assigns fresh arrays
            flt.F,
            flt.B,
            flt.Q,
            self._kernel_scalars,
            kinematics,
            rotation,
            quaternion,
        )
        position, velocity, w_meas = kinematics
        self.state = OwnState(position, velocity, rotation, quaternion, w_meas)
        return self.state

    def _draw_period(self) -> None:
        """The normal draws of every step up to and including the next fix, in one call.

        Per step 4 (n, 3) IMU terms, at the fix 2 more (n, 3): one ``standard_normal`` call of
        all of them gives the values one call per term gives, in the same order (the stream is
        the estimator's own).
        """
        n, every = self.n, self.filter.every
        steps = every - self.step_count % every
        flat = self.rng.standard_normal(steps * 12 * n + 6 * n)
        imu = flat[: steps * 12 * n].reshape(steps, 4, n, 3)
        self._pending = (imu, flat[steps * 12 * n :].reshape(2, n, 3))
        self._pending_next = 0

    def step_imu_numpy(self, truth: Any, gyro: np.ndarray, accel: np.ndarray) -> OwnState:
        """The numpy formulation of :meth:`step_imu` (the reference its tests compare with)."""
        rng, imu, fix, dt, n = self.rng, self.imu, self.fix, self.dt, self.n
        scale = 1.0 / math.sqrt(dt)
        self.accel_bias += imu.accel_bias_walk * math.sqrt(dt) * rng.standard_normal((n, 3))
        f_meas = accel + self.accel_bias + imu.accel_density * scale * rng.standard_normal((n, 3))
        w_meas = gyro + self.gyro_bias + imu.gyro_density * scale * rng.standard_normal((n, 3))
        kick = math.sqrt(1.0 - self._phi_att**2) * fix.attitude_std
        self.attitude_error = self._phi_att * self.attitude_error + kick * rng.standard_normal(
            (n, 3)
        )
        rotation = self._rotation(truth)  # the estimate's attitude
        world = np.einsum("nij,nj->ni", rotation, f_meas)
        world[:, 2] -= GRAVITY
        self.filter.predict(self.x, world)
        self.step_count += 1
        if self.step_count % self.filter.every == 0:
            phi = self._phi_fix**self.filter.every
            self.fix_error = phi * self.fix_error + math.sqrt(
                1.0 - phi**2
            ) * fix.correlated_std * rng.standard_normal((n, 3))
            z = truth.position + self.fix_error + fix.white_std * rng.standard_normal((n, 3))
            self.filter.update(self.x, z)
        self.state = self._estimate(truth, w_meas, rotation)
        return self.state

    def _rotation(self, truth: Any) -> np.ndarray:
        """Attitude of the estimate: the truth turned by the modelled attitude error (n, 3, 3)."""
        return np.matmul(truth.rotation, _small_rotation(self.attitude_error))

    def _estimate(
        self, truth: Any, angular_velocity: np.ndarray, rotation: np.ndarray | None = None
    ) -> OwnState:
        rotation = self._rotation(truth) if rotation is None else rotation
        return OwnState(
            position=self.x[..., 0].copy(),
            velocity=self.x[..., 1].copy(),
            rotation=rotation,
            quaternion=_rotation_to_quaternion(rotation),
            angular_velocity=np.array(angular_velocity, dtype=float),
        )

    @property
    def covariance(self) -> np.ndarray:
        """The filter's covariance of ``[p, v, b, e]`` (shared by drones and axes), shape (4, 4)."""
        return self.filter.P.copy()


def _small_rotation(angles: np.ndarray) -> np.ndarray:
    """Rotation matrices exp([a]x) of rotation vectors (n, 3), rad (Rodrigues)."""
    theta = np.linalg.norm(angles, axis=1)[:, None, None]
    k = np.zeros((len(angles), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -angles[:, 2], angles[:, 1], -angles[:, 0]
    k -= k.transpose(0, 2, 1)
    safe = np.where(theta > 0, theta, 1.0)
    s = np.where(theta > 0, np.sin(safe) / safe, 1.0)
    c = np.where(theta > 0, (1.0 - np.cos(safe)) / safe**2, 0.5)
    return np.eye(3) + s * k + c * (k @ k)


def _rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of rotation matrices (n, 3, 3) near the identity (w > 0)."""
    w = 0.5 * np.sqrt(np.maximum(1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2], 1e-12))
    q = np.stack(
        [
            w,
            (r[:, 2, 1] - r[:, 1, 2]) / (4 * w),
            (r[:, 0, 2] - r[:, 2, 0]) / (4 * w),
            (r[:, 1, 0] - r[:, 0, 1]) / (4 * w),
        ],
        axis=1,
    )
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@njit(cache=True)
def _imu_step(
    true_rotation,
    true_position,
    gyro,
    accel,
    noise,
    fix_noise,
    due,
    accel_bias,
    gyro_bias,
    attitude_error,
    fix_error,
    x,
    P,
    F,
    B,
    Q,
    scalars,
    kinematics,
    rotation,
    quaternion,
):  # pragma: no cover - compiled; tested against step_imu_numpy
    """One estimator step in place (the formulas of :meth:`OnboardEstimator.step_imu_numpy`).

    Updates the biases, the attitude error, the filter state ``x`` (n, 3, 4) and covariance ``P``
    (4, 4), the fix error when ``due``; writes the estimate into ``kinematics`` (position,
    velocity, measured angular velocity), ``rotation`` and ``quaternion``. ``scalars``: the fix
    noise R, the bias walk, accelerometer and gyro noise scales, the attitude error's decay and
    kick, the fix error's decay and kick over one fix period, the fix's white std.
    """
    R, walk_scale, accel_scale, gyro_scale = scalars[0], scalars[1], scalars[2], scalars[3]
    phi_att, kick, phi_fix, fix_kick, white_std = (
        scalars[4],
        scalars[5],
        scalars[6],
        scalars[7],
        scalars[8],
    )
    position, velocity, w_meas = kinematics[0], kinematics[1], kinematics[2]
    n = x.shape[0]
    small = np.empty((3, 3))
    world = np.empty(3)
    f_meas = np.empty(3)
    row = np.empty(4)
    for a in range(n):
        for k in range(3):
            accel_bias[a, k] += walk_scale * noise[0, a, k]
            f_meas[k] = accel[a, k] + accel_bias[a, k] + accel_scale * noise[1, a, k]
            w_meas[a, k] = gyro[a, k] + gyro_bias[a, k] + gyro_scale * noise[2, a, k]
            attitude_error[a, k] = phi_att * attitude_error[a, k] + kick * noise[3, a, k]
        # Rodrigues: exp([e]x) = I + s K + c K K
        e0, e1, e2 = attitude_error[a, 0], attitude_error[a, 1], attitude_error[a, 2]
        theta = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if theta > 0:
            s = math.sin(theta) / theta
            c = (1.0 - math.cos(theta)) / theta**2
        else:
            s, c = 1.0, 0.5
        k01, k02, k12 = -e2, e1, -e0
        kmat = ((0.0, k01, k02), (-k01, 0.0, k12), (-k02, -k12, 0.0))
        for i in range(3):
            for j in range(3):
                kk = kmat[i][0] * kmat[0][j] + kmat[i][1] * kmat[1][j] + kmat[i][2] * kmat[2][j]
                small[i, j] = (1.0 if i == j else 0.0) + s * kmat[i][j] + c * kk
        for i in range(3):
            for j in range(3):
                rotation[a, i, j] = (
                    true_rotation[a, i, 0] * small[0, j]
                    + true_rotation[a, i, 1] * small[1, j]
                    + true_rotation[a, i, 2] * small[2, j]
                )
            world[i] = (
                rotation[a, i, 0] * f_meas[0]
                + rotation[a, i, 1] * f_meas[1]
                + rotation[a, i, 2] * f_meas[2]
            )
        world[2] -= GRAVITY
        for k in range(3):  # predict: x <- F x + B u
            for i in range(4):
                row[i] = (
                    x[a, k, 0] * F[i, 0]
                    + x[a, k, 1] * F[i, 1]
                    + x[a, k, 2] * F[i, 2]
                    + x[a, k, 3] * F[i, 3]
                    + world[k] * B[i]
                )
            for i in range(4):
                x[a, k, i] = row[i]
    # P <- F P F^T + Q, each product's sums as numba's matmul (BLAS) forms them here:
    # fused multiply-adds from +0 in the order of the inner index (the same bits, tested)
    FP = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            total = 0.0
            for m in range(4):
                total = _fma(F[i, m], P[m, j], total)
            FP[i, j] = total
    for i in range(4):
        for j in range(4):
            total = 0.0
            for m in range(4):
                total = _fma(FP[i, m], F[j, m], total)
            P[i, j] = total + Q[i, j]
    if due:  # a fix: z = p + e + w with H = (1, 0, 0, 1)
        ph = np.empty(4)
        for i in range(4):
            ph[i] = P[i, 0] + P[i, 3]
        gain = ph / (ph[0] + ph[3] + R)
        for a in range(n):
            for k in range(3):
                fix_error[a, k] = phi_fix * fix_error[a, k] + fix_kick * fix_noise[0, a, k]
                z = true_position[a, k] + fix_error[a, k] + white_std * fix_noise[1, a, k]
                innovation = z - (x[a, k, 0] + x[a, k, 3])
                for i in range(4):
                    x[a, k, i] += innovation * gain[i]
        for i in range(4):
            for j in range(4):
                P[i, j] -= gain[i] * ph[j]
        for i in range(4):
            for j in range(i + 1, 4):
                mean = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = mean
                P[j, i] = mean
    for a in range(n):
        for k in range(3):
            position[a, k] = x[a, k, 0]
            velocity[a, k] = x[a, k, 1]
        r = rotation[a]
        w = 0.5 * math.sqrt(max(1.0 + r[0, 0] + r[1, 1] + r[2, 2], 1e-12))
        q1 = (r[2, 1] - r[1, 2]) / (4 * w)
        q2 = (r[0, 2] - r[2, 0]) / (4 * w)
        q3 = (r[1, 0] - r[0, 1]) / (4 * w)
        norm = math.sqrt(w * w + q1 * q1 + q2 * q2 + q3 * q3)
        quaternion[a, 0] = w / norm
        quaternion[a, 1] = q1 / norm
        quaternion[a, 2] = q2 / norm
        quaternion[a, 3] = q3 / norm


def finite_estimate(state: Any) -> bool:
    """Whether every drone's position and velocity estimate is finite (one compiled pass)."""
    return _all_finite(
        np.ascontiguousarray(state.position, dtype=float),
        np.ascontiguousarray(state.velocity, dtype=float),
    )


@njit(cache=True)
def _all_finite(a, b):  # pragma: no cover - compiled
    for value in a.flat:
        if not math.isfinite(value):
            return False
    for value in b.flat:
        if not math.isfinite(value):
            return False
    return True
