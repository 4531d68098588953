"""Target sensor dropout for stated intervals: the listed agents measure nothing (stage measurement).

During every interval ``[start, end)`` (s) of ``intervals`` the target measurements of ``agents``
(all agents when absent) are lost; outside them nothing changes. The Kalman filter then only
predicts, so its covariance grows for the length of the gap (the pursuers' densities widen and
they spread), and it corrects again at the first measurement after the gap. Deterministic (no
random draws); its random counterpart, a loss with a probability at every sensing tick, is
:mod:`oavc.faults.measurement_dropout`, and the two may be combined.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator

from oavc.faults.base import Context, EffectSpec, Stage, agent_mask, in_intervals
from oavc.options import StrictModel


class TargetDropoutOptions(StrictModel):
    """``[faults.target_dropout]``."""

    intervals: tuple[tuple[float, float], ...] = Field(
        (),
        description="[start, end) pairs, s, during which the target is not measured",
    )
    agents: tuple[int, ...] | None = Field(
        None, description="agents whose sensor drops out (indices); absent: every agent"
    )

    @field_validator("intervals")
    @classmethod
    def _ordered(
        cls, intervals: tuple[tuple[float, float], ...]
    ) -> tuple[tuple[float, float], ...]:
        for start, end in intervals:
            if not (np.isfinite(start) and np.isfinite(end) and 0.0 <= start < end):
                raise ValueError(
                    f"each interval must be finite with 0 <= start < end, got [{start}, {end}]"
                )
        return intervals

    @field_validator("agents")
    @classmethod
    def _indices(cls, agents: tuple[int, ...] | None) -> tuple[int, ...] | None:
        if agents is not None and any(i < 0 for i in agents):
            raise ValueError(f"agent indices must be >= 0, got {agents}")
        return agents


class TargetDropout:
    """Mark the listed agents' measurements lost inside the stated intervals.

    Parameters
    ----------
    options : TargetDropoutOptions
        The intervals (s) and the agents.
    context : Context
        Number of agents.
    """

    def __init__(self, options: TargetDropoutOptions, context: Context):
        self.intervals = np.asarray(options.intervals, dtype=float).reshape(-1, 2)
        self.affected = agent_mask(options.agents, context.n_drones)

    def active(self, t: float) -> bool:
        """Whether time ``t`` (s) falls inside one of the intervals."""
        return bool(in_intervals(self.intervals, t))

    def __call__(self, t: float, z: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same measurements; inside an interval the affected agents' marked invalid."""
        if not self.active(t):
            return z, valid
        return z, valid & ~self.affected


def build(options: TargetDropoutOptions, context: Context) -> TargetDropout | None:
    """The dropout of one run, or None with no interval."""
    return TargetDropout(options, context) if options.intervals else None


EFFECT = EffectSpec(
    name="target_dropout",
    section="faults",
    stage=Stage.MEASUREMENT,
    options=TargetDropoutOptions,
    build=build,
    summary="the target sensor of all or listed agents silent during stated intervals",
    stream=2,
)
