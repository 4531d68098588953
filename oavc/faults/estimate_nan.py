"""A NaN in one drone's own-state estimate from a stated time on (stage own_state).

From time ``at`` (s) the on-board estimate of drone ``agent`` (its position and velocity) is NaN,
as after a diverged or corrupted filter. Nothing downstream may fly on it: the loop checks every
estimate for finite values where it enters (:meth:`oavc.loop.Simulation._own_state`) and ends the
run with status ``error`` naming the drone and the time, with every output written as usual.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage, agent_mask
from oavc.options import StrictModel


class EstimateNanOptions(StrictModel):
    """``[faults.estimate_nan]``."""

    agent: int = Field(0, ge=0, description="the drone whose own-state estimate turns NaN")
    at: float = Field(0.0, ge=0.0, description="time from which it is NaN, s")


class EstimateNan:
    """Make one drone's position and velocity estimate NaN from time ``at`` on.

    Parameters
    ----------
    options : EstimateNanOptions
        The drone and the time (s).
    context : Context
        Number of drones (the drone index must be one of them).
    """

    def __init__(self, options: EstimateNanOptions, context: Context):
        agent_mask([options.agent], context.n_drones, "agent")  # the drone must exist
        self.agent, self.at = int(options.agent), float(options.at)

    def __call__(self, t: float, estimate: Any) -> Any:
        """The estimate, with the drone's position and velocity NaN from ``at`` on (a copy)."""
        if t + 1e-12 < self.at:
            return estimate
        position = np.array(estimate.position, dtype=float, copy=True)
        velocity = np.array(estimate.velocity, dtype=float, copy=True)
        position[self.agent] = np.nan
        velocity[self.agent] = np.nan
        return replace(estimate, position=position, velocity=velocity)


def build(options: EstimateNanOptions, context: Context) -> EstimateNan:
    """The corrupted estimate of one run (the table's presence turns it on)."""
    return EstimateNan(options, context)


EFFECT = EffectSpec(
    name="estimate_nan",
    section="faults",
    stage=Stage.OWN_STATE,
    options=EstimateNanOptions,
    build=build,
    summary="one drone's own-state estimate NaN from a stated time on (the run ends in error)",
    stream=6,
)
