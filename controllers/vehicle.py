"""Vehicle parameters as plain values: what the controllers know about the quadrotor.

The MuJoCo plant reads them from the compiled model once (``oavc.plant``); the controllers never
import mujoco.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81  # m/s^2, matches the scene's <option gravity>


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body and rotor parameters of one quadrotor (all drones of a run are identical).

    Attributes
    ----------
    mass : float
        Total mass, kg.
    inertia : np.ndarray
        Diagonal of the body inertia about the centre of mass, kg m^2, shape (3,) (x, y, z body axes).
    rotor_positions : np.ndarray
        Rotor centres in the body frame relative to the centre of mass, m, shape (4, 3).
    spin_directions : np.ndarray
        +1 for a rotor spinning counter-clockwise seen from above (its drag torque on the body is
        clockwise, i.e. -z), -1 for clockwise; shape (4,). The yaw reaction torque of rotor i is
        ``-spin_directions[i] * yaw_torque_coeff * thrust_i`` about body z.
    thrust_max : float
        Maximum thrust of one rotor, N. Commands are clipped to [0, thrust_max].
    yaw_torque_coeff : float
        Ratio of rotor drag torque to thrust, m (N m per N).
    motor_time_constant : float
        First-order motor lag from commanded to produced thrust, s.
    collision_radius : float
        Horizontal extent of the collision geoms from the body centre (propellers included), m.
        This is the agent radius r of the cells.
    gravity : float
        Gravitational acceleration, m/s^2.
    """

    mass: float
    inertia: np.ndarray
    rotor_positions: np.ndarray
    spin_directions: np.ndarray
    thrust_max: float
    yaw_torque_coeff: float
    motor_time_constant: float
    collision_radius: float
    gravity: float = GRAVITY

    @property
    def hover_thrust(self) -> float:
        """Thrust per rotor at hover, N."""
        return self.mass * self.gravity / 4.0

    @property
    def thrust_to_weight(self) -> float:
        """Total maximum thrust over weight (dimensionless)."""
        return 4.0 * self.thrust_max / (self.mass * self.gravity)
