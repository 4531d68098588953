"""Wind: a steady velocity plus per-drone Ornstein-Uhlenbeck gusts, as drag forces (stage physics).

A steady wind velocity ``w`` (m/s, world, horizontal) plus per-drone gusts ``g`` (three components,
Ornstein-Uhlenbeck with stationary std ``gust_std`` and time constant ``gust_time_constant`` T,
integrated exactly every physics step dt: ``g <- g e^{-dt/T} + gust_std sqrt(1 - e^{-2 dt/T})
N(0, 1)``, from g = 0). Rotor drag is linear in the air-relative velocity, ``F = k (w + g - v)``
with ``k = diag(k_xy, k_xy, k_z)`` (Förster 2015, N s/m: :mod:`oavc.faults.rotor_drag`). It is
split so that nothing is counted twice: this effect adds only the air-motion part ``k (w + g)``;
the part ``-k v`` of the drone's own motion is :mod:`oavc.faults.rotor_drag`
(``[disturbances.rotor_drag]``), which a run with wind should have on (both together: the whole
``k (w + g - v)``; wind alone pushes without damping). The coefficients are rotor_drag's
defaults, :func:`oavc.faults.rotor_drag.coefficients`. With no wind and no gusts the effect is
off.

A periodic gust can be added too: ``gust_amplitude * sin(2 pi t / gust_period + phi_i)`` along
the steady wind's direction (x with no steady wind), each drone with its own phase phi_i drawn
once from the wind's stream (the gust front reaches the drones at different times). It is bounded,
unlike the Ornstein-Uhlenbeck gusts.

The derived margin (``[safety] margin = "derived"``) covers the wind through its horizontal speed
bound :meth:`WindOptions.speed_bound` (``bound`` when stated; else ``|velocity| + gust_amplitude
+ GUST_SIGMAS gust_std``, the random part at 4 sigma, not a hard bound) turned into the extra
tracking error by :func:`oavc.margin.wind_term`.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from oavc.faults.base import Context, EffectSpec, Stage
from oavc.faults.rotor_drag import coefficients
from oavc.options import StrictModel

#: Linear drag coefficients (k_xy, k_xy, k_z), N s/m, on the air's velocity (module docstring).
DRAG_COEFFICIENTS = coefficients()
#: How many stationary stds of the random gusts the default speed bound allows.
GUST_SIGMAS = 4.0


class WindOptions(StrictModel):
    """``[disturbances.wind]``."""

    velocity: tuple[float, float] = Field((0.0, 0.0), description="steady wind (x, y), m/s")
    gust_std: float = Field(0.0, ge=0.0, description="stationary std of each gust component, m/s")
    gust_time_constant: float = Field(1.0, gt=0.0, description="correlation time of the gusts, s")
    gust_amplitude: float = Field(
        0.0, ge=0.0, description="amplitude of the periodic gust along the wind, m/s"
    )
    gust_period: float = Field(4.0, gt=0.0, description="period of the periodic gust, s")
    bound: float | None = Field(
        None,
        ge=0.0,
        description="horizontal wind speed the derived margin covers, m/s; absent: "
        "|velocity| + gust_amplitude + 4 gust_std",
    )

    def speed_bound(self) -> float:
        """The horizontal wind speed the derived margin covers, m/s (module docstring)."""
        if self.bound is not None:
            return float(self.bound)
        steady = float(np.hypot(*self.velocity))
        return steady + self.gust_amplitude + GUST_SIGMAS * self.gust_std


class Wind:
    """The drag force of steady wind and gusts on every drone, one physics step per call.

    Parameters
    ----------
    options : WindOptions
        Steady velocity (m/s), random gusts (std m/s, time constant s), periodic gust
        (amplitude m/s, period s).
    context : Context
        Number of drones, physics step (s) and the random stream of the gusts and phases.
    """

    def __init__(self, options: WindOptions, context: Context):
        self.velocity = np.array([*options.velocity, 0.0])  # world frame, m/s
        self.gust_std = float(options.gust_std)
        self.decay = float(np.exp(-context.timestep / options.gust_time_constant))
        self.kick = self.gust_std * np.sqrt(1.0 - self.decay**2)
        random_gusts = self.gust_std > 0 or options.gust_amplitude > 0
        rng = context.generator() if random_gusts else None
        self.amplitude = float(options.gust_amplitude)
        self.omega = 2.0 * np.pi / float(options.gust_period)
        self.phases = None
        if self.amplitude > 0:
            steady = float(np.hypot(*options.velocity))
            along = self.velocity / steady if steady > 0 else np.array([1.0, 0.0, 0.0])
            self.direction = along
            self.phases = rng.uniform(0.0, 2.0 * np.pi, context.n_drones)
        self.rng = rng if self.gust_std > 0 else None
        self.gusts = np.zeros((context.n_drones, 3))  # m/s, world frame
        factors = context.drag_factors()  # drones of different sizes: (n, 3) coefficients
        self.coefficients = DRAG_COEFFICIENTS if factors is None else factors * DRAG_COEFFICIENTS

    def __call__(self, t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Advance the gusts by one physics step; the forces ``k (w + g)``, N, shape (n, 3).

        The drone's own velocity is not used: its part ``-k v`` is :mod:`oavc.faults.rotor_drag`.
        """
        if self.rng is not None:
            kick = self.rng.standard_normal(self.gusts.shape) * self.kick
            self.gusts = self.gusts * self.decay + kick
        air = self.velocity + self.gusts
        if self.phases is not None:
            wave = self.amplitude * np.sin(self.omega * t + self.phases)
            air = air + wave[:, None] * self.direction
        return self.coefficients * air


def build(options: WindOptions, context: Context) -> Wind | None:
    """The wind of one run, or None when there is neither steady wind nor gusts."""
    if not any(options.velocity) and options.gust_std == 0 and options.gust_amplitude == 0:
        return None
    return Wind(options, context)


EFFECT = EffectSpec(
    name="wind",
    section="disturbances",
    stage=Stage.PHYSICS,
    options=WindOptions,
    build=build,
    summary="steady wind and gusts pushing every drone (the air-motion part k (w + g) of drag)",
    stream=0,
)
