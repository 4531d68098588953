"""A rotor losing part of its thrust from a stated time on (stage command).

From time ``at`` (s) the thrust that rotor ``rotor`` (0-3, MuJoCo's actuator order) of drone
``agent`` produces is scaled by ``1 - fraction`` (a chipped propeller, a weak motor); the motor
state is not changed. The flight controller does not know: it sees the drone tilt and yaw and
compensates through its feedback with the three other rotors, within their saturation. With
``fraction`` 1 the rotor is dead, which a quadrotor without a yaw-free controller cannot hold.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage, agent_mask
from oavc.options import StrictModel


class RotorLossOptions(StrictModel):
    """``[faults.rotor_loss]``."""

    agent: int = Field(0, ge=0, description="the drone that loses thrust (index)")
    rotor: int = Field(0, ge=0, le=3, description="which of its four rotors (actuator order)")
    at: float = Field(0.0, ge=0.0, description="time from which the thrust is lost, s")
    fraction: float = Field(
        0.0, ge=0.0, le=1.0, description="share of that rotor's thrust lost, 1 (1: dead)"
    )


class RotorLoss:
    """Scale one rotor's produced thrust by ``1 - fraction`` from time ``at`` on.

    Parameters
    ----------
    options : RotorLossOptions
        The drone, the rotor, the time (s) and the lost share.
    context : Context
        Number of drones (the drone index must be one of them).
    """

    def __init__(self, options: RotorLossOptions, context: Context):
        agent_mask([options.agent], context.n_drones, "agent")  # the drone must exist
        self.agent, self.rotor = int(options.agent), int(options.rotor)
        self.at = float(options.at)
        self.kept = 1.0 - float(options.fraction)

    def __call__(self, t: float, thrust: np.ndarray) -> np.ndarray:
        """Acting thrusts, N, shape (n, 4): the failed rotor's scaled from ``at`` on."""
        if t + 1e-12 < self.at:
            return thrust
        acting = np.array(thrust, dtype=float, copy=True)
        acting[self.agent, self.rotor] *= self.kept
        return acting


def build(options: RotorLossOptions, context: Context) -> RotorLoss | None:
    """The rotor loss of one run, or None when no thrust is lost."""
    return RotorLoss(options, context) if options.fraction > 0 else None


EFFECT = EffectSpec(
    name="rotor_loss",
    section="faults",
    stage=Stage.COMMAND,
    options=RotorLossOptions,
    build=build,
    summary="one drone's rotor losing a share of its thrust from a stated time on",
    stream=4,
)
