"""The cell margin under imperfect knowledge: what an agent cannot know, as distances.

Pure numerics (README "Safety argument under imperfect knowledge" gives the proof). Two shifts:

* arena and obstacles: ``r_o = r + tracking + discretisation + localization``, where
  ``localization`` is the bound on the agent's own horizontal position error ``eps``;
* agent bisectors: ``r_a = r_o + communication``.

``communication`` is 0 when every agent plans from the same simultaneous snapshot (the ideal link
with synchronous planners): the classic two-sided buffered-Voronoi argument then holds on the
estimates. Otherwise (delayed, lossy or staggered information) only the one-sided argument is
available: for ``x`` in agent i's cell, ``||x - q_j|| >= d / 2 + r_a >= 2 r_a`` (q_j: i's view of
j), and j's true position stays within ``eps + v_max (A + T)`` of ``q_j`` for the cell's lifetime
(A: bound on the information's age, T: planner period), so the pair keeps
``2 r_a - (tracking + discretisation + eps) - (eps + v_max (A + T)) >= 2 r`` when

    communication = max(0, (v_max (A + T) - tracking - discretisation) / 2).

Wind adds a third term, to every shift like the tracking share: the extra tracking error of the
flight controller under a horizontal drag force bounded by ``F = k_xy W`` (W: the stated wind
speed bound, :meth:`oavc.faults.wind.WindOptions.speed_bound`; k_xy: the rotor-drag coefficient).
The position loop is ``e'' + (kv + k_xy / m) e' + kp e = F(t) / m`` (per unit mass, kv^2 >= 4 kp:
at least critically damped), whose impulse response is non-negative, so its peak-to-peak gain
is its DC gain 1 / kp: ``|e| <= F / (m kp)`` for ANY force history bounded by F, steady or
gusting. The attitude loop and the motor lag add a little phase lag, so the figure is multiplied
by ``WIND_GAIN_FACTOR``, the worst ratio measured by ``benchmarks/faults.py wind`` (MuJoCo flights
of random references at the MPC's limits with the Lighthouse estimate, true motor tau 0.03 and
0.07 s, steady wind and periodic gusts of 0.5-8 s period, wind bound 1-6 m/s):

    wind = WIND_GAIN_FACTOR k_xy W / (m kp).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["WIND_GAIN_FACTOR", "MarginTerms", "communication_term", "derived_terms", "wind_term"]

#: Worst measured extra tracking error under wind over the bound ``k_xy W / (m kp)`` (module
#: docstring), rounded up.
WIND_GAIN_FACTOR = 1.1


@dataclass(frozen=True)
class MarginTerms:
    """The two imperfect-knowledge terms of the cell margin.

    Attributes
    ----------
    localization : float
        Own-position error bound eps added to every shift, m.
    communication : float
        Extra shift of the agent bisectors for non-simultaneous views, m.
    wind : float
        Extra tracking error under the stated wind bound, added to every shift, m.
    """

    localization: float = 0.0
    communication: float = 0.0
    wind: float = 0.0


def wind_term(
    *, speed_bound: float, drag_coefficient: float, mass: float, position_gain: float
) -> float:
    """Extra tracking error of the flight controller in wind up to ``speed_bound``, m.

    Parameters
    ----------
    speed_bound : float
        W, the horizontal wind speed bound, m/s (0: no wind).
    drag_coefficient : float
        k_xy, the horizontal rotor-drag coefficient, N s/m.
    mass : float
        m, the vehicle mass, kg.
    position_gain : float
        kp, the flight controller's horizontal position gain, 1/s^2.

    Returns
    -------
    float
        ``WIND_GAIN_FACTOR k_xy W / (m kp)`` (module docstring).
    """
    for name, value in (("speed_bound", speed_bound), ("drag_coefficient", drag_coefficient)):
        if not value >= 0.0:
            raise ValueError(f"{name} must be >= 0, got {value}")
    for name, value in (("mass", mass), ("position_gain", position_gain)):
        if not value > 0.0:
            raise ValueError(f"{name} must be > 0, got {value}")
    return WIND_GAIN_FACTOR * drag_coefficient * speed_bound / (mass * position_gain)


def communication_term(
    *,
    tracking: float,
    discretisation: float,
    max_speed: float,
    age_bound: float,
    plan_period: float,
    simultaneous: bool,
) -> float:
    """Extra agent-bisector shift for views that are not one simultaneous snapshot, m.

    Parameters
    ----------
    tracking, discretisation : float
        The nominal allowance of a body centre beyond its plan, m.
    max_speed : float
        v_max, the speed bound the MPC enforces, m/s.
    age_bound : float
        A, the oldest a neighbour's information may be at a planner tick, s.
    plan_period : float
        T, the life of a cell (one planner period), s.
    simultaneous : bool
        True when every agent's cell comes from the same snapshot (ideal link, synchronous
        planners): the term is then 0 exactly.

    Returns
    -------
    float
        ``0`` if simultaneous, else ``max(0, (v_max (A + T) - tracking - discretisation) / 2)``.
    """
    for name, value in (
        ("tracking", tracking),
        ("discretisation", discretisation),
        ("max_speed", max_speed),
        ("age_bound", age_bound),
        ("plan_period", plan_period),
    ):
        if not value >= 0.0:
            raise ValueError(f"{name} must be >= 0, got {value}")
    if simultaneous:
        return 0.0
    return max(0.0, 0.5 * (max_speed * (age_bound + plan_period) - tracking - discretisation))


def derived_terms(
    *,
    position_bound: float,
    tracking: float,
    discretisation: float,
    max_speed: float,
    age_bound: float,
    plan_period: float,
    simultaneous: bool,
    wind: float = 0.0,
) -> MarginTerms:
    """The ``"derived"`` margin's terms (``"nominal"`` is ``MarginTerms()``).

    Parameters
    ----------
    position_bound : float
        eps, the bound on every agent's own horizontal position error, m (0: perfect).
    tracking, discretisation, max_speed, age_bound, plan_period, simultaneous
        As in :func:`communication_term`.
    wind : float
        The wind term, m (:func:`wind_term`; 0: no wind).

    Returns
    -------
    MarginTerms
        ``localization = eps``, the communication term and the wind term.
    """
    if not position_bound >= 0.0:
        raise ValueError(f"position_bound must be >= 0, got {position_bound}")
    if not wind >= 0.0:
        raise ValueError(f"wind must be >= 0, got {wind}")
    return MarginTerms(
        wind=float(wind),
        localization=float(position_bound),
        communication=communication_term(
            tracking=tracking,
            discretisation=discretisation,
            max_speed=max_speed,
            age_bound=age_bound,
            plan_period=plan_period,
            simultaneous=simultaneous,
        ),
    )
