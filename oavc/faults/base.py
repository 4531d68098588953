"""The hook interface: an effect is one module attached to one stage of the tick.

An effect module defines ``EFFECT = EffectSpec(...)``: its table name and section
(``[disturbances.NAME]`` or ``[faults.NAME]``), its options model, the stage it acts at and
``build(options, context) -> hook | None``, which makes the hook for one run (None: the options
leave the effect with nothing to do, e.g. a zero probability; it then costs nothing).
:class:`oavc.faults.hooks.Hooks` holds a run's hooks grouped by stage and is what the loop calls.

A hook is a callable; its call signature is fixed by its stage (t is the simulation time, s; hooks
never modify their array arguments in place, they return new arrays):

``measurement``: ``hook(t, z, valid) -> (z, valid)``
    Target measurements z (m, shape (n, 2), one per agent) and which of them arrived
    (bool, shape (n,)). Called at the sensing rate, before the Kalman update.
``own_state``: ``hook(t, estimate) -> estimate``
    Every drone's on-board estimate of its own state (:mod:`oavc.onboard`; an ``OwnState``, or
    the plant's true state with perfect localization), every physics step; the loop checks the
    result for finite position and velocity before anything uses it.
``message``: ``hook(t, messages) -> messages``
    Each batch of broadcast copies about to be delivered (:class:`oavc.link.Messages`), at the
    planner ticks; only with a non-ideal ``[communication]`` link (the ideal one has none).
``command``: ``hook(t, thrust) -> thrust``
    Rotor thrusts, N, shape (n, 4): the thrusts the motors produce (after their lag) in, the
    thrusts that act on the bodies out. Called by the plant every physics step.
``solve``: ``hook(t, solve, active) -> step``
    Wraps the controller call of one tick: ``solve(active) -> ControlStep`` runs the controller
    for the agents marked active (bool, shape (n,); an inactive agent follows its fallback plan);
    the hook may change what it passes and what it returns.
``physics``: ``hook(t, position, velocity) -> force``
    Extra world-frame forces on the drones' centres of mass, N, shape (n, 3), from their positions
    (m) and velocities (m/s), each shape (n, 3). Called by the plant every physics step; the
    forces of several hooks add up.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal

import numpy as np

from oavc.options import StrictModel

Section = Literal["disturbances", "faults"]


class Stage(StrEnum):
    """Where in the tick an effect acts (call signatures in the module docstring)."""

    MEASUREMENT = "measurement"
    OWN_STATE = "own_state"
    MESSAGE = "message"
    COMMAND = "command"
    SOLVE = "solve"
    PHYSICS = "physics"


@dataclass(frozen=True)
class Context:
    """What ``build`` may use to make a hook for one run.

    Attributes
    ----------
    n_drones : int
        Number of drones (= agents) n.
    timestep : float
        Physics step, s.
    rng : numpy.random.Generator or None
        The effect's own random stream, ``scenario_rng(seed, section, index=spec.stream)``
        (filled in per effect by :meth:`oavc.faults.hooks.Hooks.build`; None before).
    drone_scales : tuple of float or None
        Length scale L_i of each drone (``[agents] radius``, :func:`oavc.world.scale_robot`);
        None: every drone is the robot file's.
    """

    n_drones: int
    timestep: float
    rng: np.random.Generator | None = None
    drone_scales: tuple[float, ...] | None = None

    def drag_factors(self) -> np.ndarray | None:
        """Per-drone factor of the rotor-drag coefficients, shape (n, 1): ``L_i ** 3``, the
        drone's mass ratio, so that the drag acceleration at a given speed is the Crazyflie's
        (the scaled drones fly the same speeds and accelerations; models/quadrotor/SCALING.md
        gives the reasons and the Froude alternative, L^2.5); None for drones of the robot
        file's size."""
        if self.drone_scales is None:
            return None
        return np.asarray(self.drone_scales, dtype=float)[:, None] ** 3

    def __post_init__(self) -> None:
        if isinstance(self.n_drones, bool) or not isinstance(self.n_drones, int | np.integer):
            raise ValueError(f"n_drones must be an integer, got {self.n_drones!r}")
        if self.n_drones < 1:
            raise ValueError(f"n_drones must be >= 1, got {self.n_drones}")
        if not (np.isfinite(self.timestep) and self.timestep > 0):
            raise ValueError(f"timestep must be finite and > 0 s, got {self.timestep!r}")
        if self.rng is not None and not isinstance(self.rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(self.rng).__name__}")

    def generator(self) -> np.random.Generator:
        """The effect's random stream (raises if the context has none)."""
        if self.rng is None:
            raise ValueError("this effect needs context.rng (its random stream)")
        return self.rng


@dataclass(frozen=True)
class EffectSpec:
    """What an effect module declares as ``EFFECT``.

    Attributes
    ----------
    name : str
        Table name under its section (``[disturbances.wind]``).
    section : "disturbances" or "faults"
        Environmental disturbance or failure.
    stage : Stage
        The stage it is attached to.
    options : type[StrictModel]
        The table's schema.
    build : callable
        ``build(options, context) -> hook | None``: the hook object for one run (None: inert).
    summary : str
        One line for the schema and the docs.
    stream : int
        Its sub-stream of the scenario's random stream named like its section (fixed, never reuse).
    default_on : bool
        False (the default): an absent table means the effect is off. True: an absent table means
        the table with every option at its default (the effect is on unless its options turn it
        off), in the scenario schema and the JSON schema alike
        (:func:`oavc.faults.registry.section_model`).
    """

    name: str
    section: Section
    stage: Stage
    options: type[StrictModel]
    build: Callable[[Any, Context], Any]
    summary: str
    stream: int
    default_on: bool = False


def agent_mask(agents: Sequence[int] | None, n: int, option: str = "agents") -> np.ndarray:
    """Bool mask, shape (n,), of ``agents`` (every agent when None).

    Raises
    ------
    ValueError
        If an index is not an agent of the run; the message starts with ``option`` (the
        effect's option holding the indices, so the scenario error names it).
    """
    if agents is None:
        return np.ones(n, dtype=bool)
    bad = [i for i in agents if not 0 <= i < n]
    if bad:
        raise ValueError(f"{option}: agent {bad[0]} does not exist (the run has {n} agents)")
    mask = np.zeros(n, dtype=bool)
    mask[list(agents)] = True
    return mask


def in_intervals(intervals: np.ndarray, times: np.ndarray | float) -> np.ndarray:
    """Whether each time falls inside one of the ``[start, end)`` intervals (1 ns tolerance).

    Parameters
    ----------
    intervals : numpy.ndarray
        Shape (k, 2), s.
    times : numpy.ndarray or float
        Times, s, any shape.

    Returns
    -------
    numpy.ndarray
        Bool, the shape of ``times``.
    """
    t = np.asarray(times, dtype=float)[..., None] + 1e-9
    return np.any((intervals[:, 0] <= t) & (t < intervals[:, 1]), axis=-1)
