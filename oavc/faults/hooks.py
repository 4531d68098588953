"""A run's enabled effects, grouped by stage: the one place the loop and the plant call them.

:meth:`Hooks.from_scenario` builds, for every effect whose table is present in the scenario's
``[disturbances]`` or ``[faults]`` section, its hook with its own random stream
(``scenario_rng(seed, section, index=spec.stream)``), in the registry's fixed order (an effect
whose options leave it nothing to do, a zero probability say, builds none). Each stage is
one call (signatures in :mod:`oavc.faults.base`); a stage with no hook returns its input at the
cost of one attribute test, and :meth:`Hooks.attach` gives the plant nothing to call when neither
``command`` nor ``physics`` has a hook (the plant then keeps its fast paths).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from oavc.errors import ScenarioError
from oavc.faults.base import Context, EffectSpec, Stage
from oavc.faults.registry import effects
from oavc.seeding import scenario_rng


class Hooks:
    """The hooks of one run by stage.

    Parameters
    ----------
    hooks : mapping of Stage to list of (name, hook)
        Built hooks in call order (see :meth:`build`).
    """

    def __init__(self, hooks: Mapping[Stage, list[tuple[str, Callable]]] | None = None):
        self._by_stage: dict[Stage, list[tuple[str, Callable]]] = {s: [] for s in Stage}
        for stage, named in (hooks or {}).items():
            self._by_stage[Stage(stage)].extend(named)
        calls = {stage: [hook for _, hook in named] for stage, named in self._by_stage.items()}
        self._measurement = calls[Stage.MEASUREMENT]
        self._own_state = calls[Stage.OWN_STATE]
        self._message = calls[Stage.MESSAGE]
        self._command = calls[Stage.COMMAND]
        self._solve = calls[Stage.SOLVE]
        self._physics = calls[Stage.PHYSICS]

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, configured: Mapping[str, Any], context: Context, seed: int) -> Hooks:
        """Hooks from options by effect name.

        Parameters
        ----------
        configured : mapping of str to options model or None
            An effect's validated options (its table), or None where the table is absent.
        context : Context
            Number of drones and physics step; each effect gets a copy with its own ``rng``.
        seed : int
            The scenario seed (the effects' random streams derive from it).

        Raises
        ------
        KeyError
            For a name no effect has.
        TypeError
            For options that are not the effect's options model.
        ValueError
            If an effect's ``build`` finds its options do not fit the run (the message starts
            with the effect's table, ``faults.NAME``, and its option when the message of ``build``
            starts with ``"OPTION: "``).
        """
        known = effects()
        unknown = sorted(set(configured) - set(known))
        if unknown:
            raise KeyError(f"unknown effect {unknown[0]!r}; known: {', '.join(known)}")
        by_stage: dict[Stage, list[tuple[str, Callable]]] = {}
        for name, spec in known.items():
            options = configured.get(name)
            if options is None:
                continue
            if not isinstance(options, spec.options):
                raise TypeError(
                    f"options of {name!r} must be {spec.options.__name__}, "
                    f"got {type(options).__name__}"
                )
            rng = scenario_rng(seed, spec.section, index=spec.stream)
            try:
                hook = spec.build(options, replace(context, rng=rng))
            except ValueError as exc:
                key, message = f"{spec.section}.{name}", str(exc)
                field, colon, rest = message.partition(": ")
                if colon and field in spec.options.model_fields:  # "agents: agent 7 ..."
                    key, message = f"{key}.{field}", rest
                raise _OptionsError(key, message) from exc
            if hook is not None:
                by_stage.setdefault(spec.stage, []).append((name, hook))
        return cls(by_stage)

    @classmethod
    def from_scenario(cls, scenario: Any, context: Context) -> Hooks:
        """The hooks a scenario's ``[disturbances]`` and ``[faults]`` tables enable.

        Raises
        ------
        ScenarioError
            If an effect's options do not fit the run (an agent index the run does not have,
            say): ``build`` raised ``ValueError``; the message names the effect's table. Also
            for an effect of the ``message`` stage with the ideal link, which has no messages.
        """
        try:
            hooks = cls.build(configured_effects(scenario), context, scenario.seed)
        except _OptionsError as exc:
            raise ScenarioError(scenario.source, exc.key, exc.message) from None
        link = getattr(getattr(scenario, "communication", None), "model", None)
        for name, _ in hooks._by_stage[Stage.MESSAGE] if link == "ideal" else ():
            spec = effects()[name]
            raise ScenarioError(
                scenario.source,
                f"{spec.section}.{name}",
                'acts on messages, but [communication] model = "ideal" sends none (every agent '
                'sees the current estimates): use model = "radio" or "custom"',
            )
        return hooks

    # ------------------------------------------------------------------ what is on
    @property
    def names(self) -> list[str]:
        """Names of the enabled effects, in call order."""
        return [name for named in self._by_stage.values() for name, _ in named]

    def at(self, stage: Stage | str) -> list[Callable]:
        """The hooks of ``stage``, in call order."""
        return [hook for _, hook in self._by_stage[Stage(stage)]]

    def enabled(self, stage: Stage | str) -> bool:
        """Whether ``stage`` has at least one hook."""
        return bool(self._by_stage[Stage(stage)])

    def __bool__(self) -> bool:
        return any(self._by_stage.values())

    def __repr__(self) -> str:
        on = {str(s): [n for n, _ in named] for s, named in self._by_stage.items() if named}
        return f"Hooks({on})"

    def attach(self, plant: Any) -> None:
        """Give the plant the ``command`` and ``physics`` hooks (nothing when they have none)."""
        thrust = _single_or(self._command, self.command)
        plant.perturb(thrust=thrust, force=_single_or(self._physics, self.physics))

    # ------------------------------------------------------------------ one call per stage
    def measurement(self, t: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Target measurements after the hooks, and which arrived (None: no hook, all did)."""
        if not self._measurement:
            return z, None
        valid = np.ones(len(z), dtype=bool)
        for hook in self._measurement:
            z, valid = hook(t, z, valid)
        return z, valid

    def own_state(self, t: float, estimate: Any) -> Any:
        """An agent's own-state estimate after the hooks."""
        for hook in self._own_state:
            estimate = hook(t, estimate)
        return estimate

    def message(self, t: float, messages: Any) -> Any:
        """Neighbour messages after the hooks."""
        for hook in self._message:
            messages = hook(t, messages)
        return messages

    def command(self, t: float, thrust: np.ndarray) -> np.ndarray:
        """Rotor thrusts acting on the bodies, N, shape (n, 4), from the produced ones."""
        for hook in self._command:
            thrust = hook(t, thrust)
        return thrust

    def solve(self, t: float, solve: Callable[[np.ndarray], Any], active: np.ndarray) -> Any:
        """The controller's result for this tick, ``solve(active)`` wrapped by the hooks.

        The first hook is outermost: hook 0 sees what hook 1 returns.
        """
        call = solve
        for hook in reversed(self._solve):
            call = _wrap(hook, t, call)
        return call(active)

    def physics(self, t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Sum of the hooks' extra world forces on the drones, N, shape (n, 3)."""
        total = np.zeros(np.shape(velocity))
        for hook in self._physics:
            total = total + hook(t, position, velocity)
        return total


class _OptionsError(ValueError):
    """An effect's options that do not fit the run (raised by its ``build``), with its table."""

    def __init__(self, key: str, message: str):
        self.key, self.message = key, message
        super().__init__(f"{key}: {message}")


def configured_effects(scenario: Any) -> dict[str, Any]:
    """Each effect's options from ``scenario.disturbances`` / ``scenario.faults`` (None: absent)."""
    return {
        name: getattr(getattr(scenario, spec.section, None), name, None)
        for name, spec in effects().items()
    }


def _single_or(hooks: list[Callable], composite: Callable) -> Callable | None:
    """None for no hook, the hook itself for one (one Python call per step), else the composite."""
    if not hooks:
        return None
    return hooks[0] if len(hooks) == 1 else composite


def _wrap(hook: Callable, t: float, inner: Callable) -> Callable:
    return lambda active: hook(t, inner, active)


__all__ = ["Context", "EffectSpec", "Hooks", "Stage", "configured_effects"]
