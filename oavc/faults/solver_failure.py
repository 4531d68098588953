"""Injected solver failures: fresh plans rejected with a probability or periodically (stage solve).

Every controller call, each active agent's solve is rejected independently with ``probability``;
with ``every = k`` (> 0) every k-th controller call (the k-th, 2k-th, ...) rejects every active
agent's solve as well (a solver that fails on a schedule; both may be on).
A rejected agent is handed to the controller as inactive, so it gets the controller's own fallback
(the MPC: its previous plan continued, which stays in the previous cell and ends at rest, or, with
no plan yet, braking to rest; the direct law: rest at the current position) and the controller
keeps that plan as the one in force, exactly as after a failed solve. The result reports it as a
failed solve: status ``failed``, not ``ok``, counted among the fallbacks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from pydantic import Field

from oavc.controllers.base import ControlStep, SolveStatus
from oavc.faults.base import Context, EffectSpec, Stage
from oavc.options import StrictModel


class SolverFailureOptions(StrictModel):
    """``[faults.solver_failure]``."""

    probability: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="chance that an agent's fresh plan is rejected per solve, 1",
    )
    every: int = Field(
        0,
        ge=0,
        description="every k-th controller call rejects every agent's fresh plan (0: never)",
    )


def as_failed(step: ControlStep, rejected: np.ndarray) -> ControlStep:
    """``step`` with the ``rejected`` agents (solved as inactive) reported as failed solves.

    Parameters
    ----------
    step : ControlStep
        The controller's result for the tick.
    rejected : numpy.ndarray
        Bool, shape (n,): agents that were active but handed to the controller as inactive.

    Returns
    -------
    ControlStep
        The same plans; ``ok`` False, status failed and one more fallback per rejected agent.
    """
    count = int(np.count_nonzero(rejected))
    if count == 0:
        return step
    status = list(step.status)
    for i in np.flatnonzero(rejected):
        status[i] = SolveStatus.FAILED
    ok = np.asarray(step.ok, dtype=bool) & ~rejected
    return replace(step, ok=ok, status=status, fallbacks=int(step.fallbacks) + count)


class SolverFailure:
    """Reject each active agent's solve with a fixed probability (one draw per agent per call,
    none at probability 0) and every agent's at every k-th call.

    Parameters
    ----------
    options : SolverFailureOptions
        The rejection probability and period.
    context : Context
        Number of agents and the random stream of the rejections.
    """

    def __init__(self, options: SolverFailureOptions, context: Context):
        self.probability = float(options.probability)
        self.every = int(options.every)
        self.n = int(context.n_drones)
        self.rng = context.generator()
        self.calls = 0

    def __call__(
        self, t: float, solve: Callable[[np.ndarray], ControlStep], active: np.ndarray
    ) -> ControlStep:
        """Run ``solve`` with the rejected agents inactive; report them as failed."""
        self.calls += 1
        rejected = np.zeros(self.n, dtype=bool)
        if self.probability > 0:
            rejected |= self.rng.random(self.n) < self.probability
        if self.every and self.calls % self.every == 0:
            rejected[:] = True
        rejected &= active
        return as_failed(solve(active & ~rejected), rejected)


def build(options: SolverFailureOptions, context: Context) -> SolverFailure | None:
    """The injected failures of one run, or None at zero probability and no period."""
    return SolverFailure(options, context) if options.probability > 0 or options.every else None


EFFECT = EffectSpec(
    name="solver_failure",
    section="faults",
    stage=Stage.SOLVE,
    options=SolverFailureOptions,
    build=build,
    summary="fresh plans rejected with a probability per solve or every k-th call (fallbacks)",
    stream=1,
)
