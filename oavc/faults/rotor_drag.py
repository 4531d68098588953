"""Rotor drag: the linear drag of spinning rotors moving through still air (stage physics).

A rotor moving edgewise through the air tilts its inflow and feels a force against its motion,
proportional to the rotor speed and the air-relative velocity: for the Crazyflie 2.0, J. Förster,
*System Identification of the Crazyflie 2.0 Nano Quadrocopter*, BSc thesis, ETH Zürich 2015
(wind-tunnel identification), ``F = K (sum_i omega_i) v_air`` with ``K = diag(-9.1785, -9.1785,
-10.311) x 1e-7 kg/rad`` (the values reproduced by gym-pybullet-drones' ``cf2x.urdf`` and
Crazyswarm-derived simulators). At hover the summed rotor speed is fixed by the same thesis'
maps: rotor thrust ``f = a u^2 + b u + c`` (``a = 2.130295e-11``, ``b = 1.032633e-6``,
``c = 5.484560e-4`` N, u the PWM command) and rotor speed ``omega = 0.04076521 u + 380.8359``
rad/s; a rotor producing m g / 4 = 0.0662 N turns at about 1862 rad/s, so ``sum omega`` is about
7450 rad/s and the linear drag coefficients are ``k_xy = 6.84e-3`` and ``k_z = 7.68e-3`` N s/m
(:data:`HORIZONTAL_COEFFICIENT`, :data:`VERTICAL_COEFFICIENT`). The rotor speed is taken at its
hover value (the thrust varies by a few tens of percent in flight, the speed by its square root).

The force on each drone is ``F = -k v`` (world frame, ``k = diag(k_xy, k_xy, k_z)``, air at rest:
the velocity relative to the air is the drone's own). Wind (:mod:`oavc.faults.wind`) adds only
the air-motion part ``k (w + g)``, so that both together give ``k (w + g - v)`` and nothing is
counted twice.

On by default (``EFFECT.default_on``): an absent ``[disturbances.rotor_drag]`` table is the
default one (``oavc.faults.registry.section_model``), with the coefficients above; coefficients
0 (``horizontal = 0.0, vertical = 0.0``) turn it off.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage
from oavc.options import StrictModel

#: Förster (2015) rotor-drag coefficients, kg/rad (times the summed rotor speed: N s/m).
FORSTER_DRAG_XY = 9.1785e-7
FORSTER_DRAG_Z = 10.311e-7
#: Förster (2015) PWM -> rotor thrust (N) quadratic and PWM -> rotor speed (rad/s) line.
FORSTER_THRUST_PWM = (2.130295e-11, 1.032633e-6, 5.484560e-4)
FORSTER_SPEED_PWM = (0.04076521, 380.8359)
HOVER_ROTOR_THRUST = 0.027 * 9.81 / 4  # N, models/quadrotor (27 g)


def hover_rotor_speed(rotor_thrust: float = HOVER_ROTOR_THRUST) -> float:
    """Rotor speed (rad/s) at which one Crazyflie rotor gives ``rotor_thrust`` (N), Förster's maps."""
    a, b, c = FORSTER_THRUST_PWM
    pwm = (-b + math.sqrt(b * b + 4.0 * a * (rotor_thrust - c))) / (2.0 * a)
    slope, offset = FORSTER_SPEED_PWM
    return slope * pwm + offset


_SUMMED_SPEED = 4.0 * hover_rotor_speed()
#: Linear rotor-drag coefficients at hover, N s/m: about 6.84e-3 (horizontal), 7.68e-3 (vertical).
#: (Rounded to 0.1 micro-N s/m: the values the table's defaults and the JSON schema state.)
HORIZONTAL_COEFFICIENT = round(FORSTER_DRAG_XY * _SUMMED_SPEED, 7)
VERTICAL_COEFFICIENT = round(FORSTER_DRAG_Z * _SUMMED_SPEED, 7)


def coefficients() -> np.ndarray:
    """The default drag coefficients ``(k_xy, k_xy, k_z)``, N s/m, shape (3,)."""
    return np.array([HORIZONTAL_COEFFICIENT, HORIZONTAL_COEFFICIENT, VERTICAL_COEFFICIENT])


class RotorDragOptions(StrictModel):
    """``[disturbances.rotor_drag]``."""

    horizontal: float = Field(
        HORIZONTAL_COEFFICIENT,
        ge=0.0,
        description="linear drag coefficient along x and y, N s/m (Förster 2015 at hover)",
    )
    vertical: float = Field(
        VERTICAL_COEFFICIENT,
        ge=0.0,
        description="linear drag coefficient along z, N s/m (Förster 2015 at hover)",
    )


class RotorDrag:
    """The force ``-k v`` of rotor drag on every drone (air at rest), one physics step per call.

    Parameters
    ----------
    options : RotorDragOptions
        Horizontal and vertical coefficients, N s/m.
    context : Context
        Drones of different sizes: each one's coefficients scaled by
        :meth:`Context.drag_factors` (the drag is deterministic).
    """

    def __init__(self, options: RotorDragOptions, context: Context):
        self.coefficients = np.array([options.horizontal, options.horizontal, options.vertical])
        factors = context.drag_factors()
        if factors is not None:  # (n, 3): one row per drone
            self.coefficients = factors * self.coefficients

    def __call__(self, t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Drag forces, N, world frame, shape (n, 3), from the velocities (m/s, (n, 3))."""
        return -self.coefficients * velocity


def build(options: RotorDragOptions, context: Context) -> RotorDrag | None:
    """The rotor drag of one run, or None when both coefficients are 0."""
    if options.horizontal == 0 and options.vertical == 0:
        return None
    return RotorDrag(options, context)


EFFECT = EffectSpec(
    name="rotor_drag",
    section="disturbances",
    stage=Stage.PHYSICS,
    options=RotorDragOptions,
    build=build,
    summary="linear rotor drag -k v against each drone's motion through still air",
    stream=2,
    default_on=True,  # an absent table is on (issue 10 item 5: rotor drag on by default)
)
