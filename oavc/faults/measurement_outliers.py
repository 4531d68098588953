"""Measurement outliers: a wrong target fix, metres off, with a probability (stage measurement).

Every sensing tick, each agent's target measurement is, independently with ``probability``,
displaced by ``magnitude`` metres in a uniformly random horizontal direction (a false detection,
a reflection, a wrong association). The measurement still arrives: it is the estimator's
chi-square innovation gate (:mod:`oavc.estimation`) that has to reject it.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage
from oavc.options import StrictModel


class MeasurementOutliersOptions(StrictModel):
    """``[faults.measurement_outliers]``."""

    probability: float = Field(
        0.0, ge=0.0, le=1.0, description="chance that an agent's target fix is an outlier, 1"
    )
    magnitude: float = Field(3.0, gt=0.0, description="how far an outlier is off the target, m")


class MeasurementOutliers:
    """Displace each agent's measurement by ``magnitude`` with ``probability``, one draw each.

    Parameters
    ----------
    options : MeasurementOutliersOptions
        The probability and the displacement (m).
    context : Context
        Number of agents and the random stream of the outliers.
    """

    def __init__(self, options: MeasurementOutliersOptions, context: Context):
        self.probability = float(options.probability)
        self.magnitude = float(options.magnitude)
        self.n = int(context.n_drones)
        self.rng = context.generator()

    def __call__(self, t: float, z: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measurements with the outliers moved ``magnitude`` off; validity unchanged."""
        hit = self.rng.random(self.n) < self.probability
        angle = self.rng.uniform(0.0, 2.0 * np.pi, self.n)
        offset = self.magnitude * np.column_stack([np.cos(angle), np.sin(angle)])
        return z + offset * hit[:, None], valid


def build(options: MeasurementOutliersOptions, context: Context) -> MeasurementOutliers | None:
    """The outliers of one run, or None at zero probability."""
    return MeasurementOutliers(options, context) if options.probability > 0 else None


EFFECT = EffectSpec(
    name="measurement_outliers",
    section="faults",
    stage=Stage.MEASUREMENT,
    options=MeasurementOutliersOptions,
    build=build,
    summary="each agent's target fix displaced by a magnitude with a probability (an outlier)",
    stream=3,
)
