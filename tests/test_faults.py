"""Faults and disturbances: the hook interface, the registry, and every effect doing what it says."""

from __future__ import annotations

import ast
import functools
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import oavc.faults
from oavc.controllers.base import ControlStep, SolveStatus
from oavc.controllers.mpc import CellMPC
from oavc.controllers.mpc_model import MPCConfig
from oavc.controllers.mpc_verify import continue_plan
from oavc.errors import ScenarioError
from oavc.estimation import GATE_PATIENCE, GATE_PROBABILITY, TargetEstimator
from oavc.faults import hooks as hooks_module
from oavc.faults import registry
from oavc.faults.base import Context, EffectSpec, Stage
from oavc.faults.hooks import Hooks
from oavc.faults.loss_burst import LossBurstOptions
from oavc.faults.measurement_dropout import MeasurementDropoutOptions
from oavc.faults.measurement_outliers import MeasurementOutliersOptions
from oavc.faults.rotor_drag import (
    HORIZONTAL_COEFFICIENT,
    VERTICAL_COEFFICIENT,
    RotorDragOptions,
    hover_rotor_speed,
)
from oavc.faults.rotor_loss import RotorLossOptions
from oavc.faults.solver_failure import SolverFailureOptions
from oavc.faults.target_dropout import TargetDropoutOptions
from oavc.faults.thrust_noise import ThrustNoiseOptions
from oavc.faults.wind import DRAG_COEFFICIENTS, WindOptions
from oavc.link import Messages
from oavc.loop import prepare
from oavc.margin import wind_term
from oavc.options import StrictModel, validate
from oavc.plant import Plant
from oavc.recording import NullRecorder
from oavc.scenario import parse_scenario
from oavc.world import build_world

MODES = ("xfrc", "actuators")
BUILT_IN = {
    "wind": ("disturbances", Stage.PHYSICS),
    "rotor_drag": ("disturbances", Stage.PHYSICS),
    "thrust_noise": ("disturbances", Stage.COMMAND),
    "solver_failure": ("faults", Stage.SOLVE),
    "measurement_dropout": ("faults", Stage.MEASUREMENT),
    "target_dropout": ("faults", Stage.MEASUREMENT),
    "measurement_outliers": ("faults", Stage.MEASUREMENT),
    "rotor_loss": ("faults", Stage.COMMAND),
    "loss_burst": ("faults", Stage.MESSAGE),
    "estimate_nan": ("faults", Stage.OWN_STATE),
}
SMALL = """
name = "small"
duration = {duration}
seed = 5
[arena]
bounds = [0.0, 0.0, 6.0, 6.0]
[obstacles]
circles = [[3.0, 3.0, 0.5], [1.5, 4.5, 0.3]]
[agents]
positions = [[1.0, 1.0], [2.0, 1.0], [1.0, 2.0], [4.5, 1.0]]
[target]
position = [5.0, 5.0]
behavior = "static"
speed = 0.0
[sensing]
noise_std = 0.1
rate = 10.0
[localization]
model = "perfect"
[communication]
model = "ideal"
[disturbances.rotor_drag]
horizontal = 0.0
vertical = 0.0
"""


def _scenario(tables: str = "", duration: float = 2.0):
    return parse_scenario(SMALL.format(duration=duration) + tables, "small.toml")


def _fly(scenario, recorder=None):
    simulation = prepare(scenario)
    result = simulation.fly(recorder or NullRecorder())
    summary = result.summary
    return simulation, (summary.to_json() if hasattr(summary, "to_json") else summary), result


def _hooks(configured: dict, n: int = 3, dt: float = 0.002, seed: int = 0) -> Hooks:
    return Hooks.build(configured, Context(n_drones=n, timestep=dt), seed)


def _hover_plant(n: int, mode: str = "xfrc") -> Plant:
    starts = np.column_stack([3.0 * np.arange(n), np.zeros(n)])
    half = 3.0 * n + 10.0
    world = build_world((-half, -half, half, half), 1.0, np.zeros((0, 3)), starts, (-half + 1, 0))
    return Plant(world, actuation=mode)


# ----------------------------------------------------------------------------- registry and schema


def _modules_declaring_effect() -> set[str]:
    """Modules of oavc/faults that assign EFFECT at top level (read from the source)."""
    found = set()
    for path in Path(oavc.faults.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            targets = node.targets if isinstance(node, ast.Assign) else []
            if any(isinstance(t, ast.Name) and t.id == "EFFECT" for t in targets):
                found.add(path.stem)
    return found


def test_registry_finds_every_effect_module_with_its_stage_and_stream():
    effects = registry.effects()
    declaring = _modules_declaring_effect()
    assert set(BUILT_IN) <= set(effects)
    assert {sys.modules[f"oavc.faults.{m}"].EFFECT.name for m in declaring} == set(effects)
    for name, (section, stage) in BUILT_IN.items():
        spec = effects[name]
        assert (spec.section, spec.stage) == (section, stage)
        assert issubclass(spec.options, StrictModel) and spec.summary
    streams = [(spec.section, spec.stream) for spec in effects.values()]
    assert len(set(streams)) == len(streams)  # every effect its own random sub-stream


@pytest.mark.parametrize("section", ["disturbances", "faults"])
def test_the_json_schema_lists_every_effect_of_its_section(section):
    schema = registry.section_model(section).model_json_schema()
    wanted = {name for name, (where, _) in BUILT_IN.items() if where == section}
    assert set(schema["properties"]) == {
        name for name, spec in registry.effects().items() if spec.section == section
    }
    assert wanted <= set(schema["properties"])
    for name in wanted:
        assert schema["properties"][name]["description"] == registry.effects()[name].summary
    from oavc.scenario import json_schema

    text = json.dumps(json_schema())
    assert all(f'"{name}"' in text for name in wanted)


@pytest.mark.parametrize(
    ("table", "key", "message"),
    [
        ("[faults.solver_failure]\nprobability = 1.5", "faults.solver_failure.probability", "<= 1"),
        ("[faults.measurement_dropout]\nprobability = -0.1", "probability", ">= 0"),
        ("[disturbances.wind]\ngust_time_constant = 0.0", "wind.gust_time_constant", "> 0"),
        ("[disturbances.wind]\nvelocity = [1.0]", "disturbances.wind.velocity", ""),
        ("[disturbances.thrust_noise]\nsigma = 0.1", "thrust_noise.sigma", "unknown key"),
        ("[faults.rotor_melt]\nprobability = 0.1", "faults.rotor_melt", "unknown key"),
    ],
)
def test_bad_effect_tables_are_rejected_naming_the_key(table, key, message):
    with pytest.raises(ScenarioError, match=key) as error:
        _scenario(table)
    assert message in str(error.value) and str(error.value).startswith("small.toml: ")


EXTRA_EFFECT = '''
"""A test-only effect: more thrust on every rotor (stage command)."""
from pydantic import Field

from oavc.faults.base import EffectSpec, Stage
from oavc.options import StrictModel


class BoostOptions(StrictModel):
    factor: float = Field(1.0, gt=0.0, description="thrust factor, 1")


def build(options, context):
    return lambda t, thrust: thrust * options.factor


EFFECT = EffectSpec(
    name="boost", section="faults", stage=Stage.COMMAND, options=BoostOptions, build=build,
    summary="every rotor's thrust scaled", stream=99,
)
'''


def test_adding_an_effect_is_adding_one_module(tmp_path, monkeypatch):
    (tmp_path / "boost.py").write_text(EXTRA_EFFECT)
    monkeypatch.setattr(oavc.faults, "__path__", [*oavc.faults.__path__, str(tmp_path)])
    fresh = functools.cache(registry.effects.__wrapped__)  # a registry that has not looked yet
    monkeypatch.setattr(registry, "effects", fresh)
    monkeypatch.setattr(hooks_module, "effects", fresh)
    try:
        assert "boost" in fresh()
        faults = registry.section_model.__wrapped__("faults")
        assert "boost" in faults.model_json_schema()["properties"]
        section = validate(faults, {"boost": {"factor": 1.1}}, source="s.toml", prefix="faults")
        with pytest.raises(ScenarioError, match="s.toml: faults.boost.factor: must be > 0"):
            validate(faults, {"boost": {"factor": 0.0}}, source="s.toml", prefix="faults")
        plant = _hover_plant(2)
        hooks = Hooks.from_scenario(
            _Configured(faults=section), Context(n_drones=2, timestep=plant.timestep)
        )
        assert hooks.names == ["boost"] and hooks.enabled(Stage.COMMAND)
        hooks.attach(plant)
        plant.step(100)
        assert np.all(plant.state().position[:, 2] > 1.0 + 0.01)  # 10% more thrust: it climbs
    finally:
        sys.modules.pop("oavc.faults.boost", None)


class _Configured:
    """What Hooks.from_scenario reads of a scenario: its seed and two sections."""

    def __init__(self, disturbances=None, faults=None, seed=0):
        self.disturbances, self.faults, self.seed = disturbances, faults, seed


def test_hooks_reject_unknown_effects_and_foreign_options():
    with pytest.raises(KeyError, match="unknown effect 'gremlins'"):
        _hooks({"gremlins": WindOptions()})
    with pytest.raises(TypeError, match="must be WindOptions"):
        _hooks({"wind": ThrustNoiseOptions(std=0.1)})
    for bad in ({"n_drones": 0, "timestep": 0.002}, {"n_drones": 2, "timestep": 0.0}):
        with pytest.raises(ValueError):
            Context(**bad)
    with pytest.raises(ValueError, match="Generator"):
        Context(n_drones=2, timestep=0.002, rng=42)
    with pytest.raises(ValueError, match="random stream"):
        Context(n_drones=2, timestep=0.002).generator()
    assert isinstance(registry.effects()["wind"], EffectSpec)


# ----------------------------------------------------------------------------- the composite


def test_stage_calls_chain_in_order_and_add_forces():
    calls = []

    def physics(scale):
        return lambda t, p, v: np.full_like(v, scale)

    def measurement(tag, lose):
        def hook(t, z, valid):
            calls.append(tag)
            out = valid.copy()
            out[lose] = False
            return z + 1.0, out

        return hook

    def solve(tag):
        def hook(t, inner, active):
            calls.append(f"{tag} in")
            step = inner(active)
            calls.append(f"{tag} out")
            return step

        return hook

    hooks = Hooks(
        {
            Stage.PHYSICS: [("a", physics(1.0)), ("b", physics(2.0))],
            Stage.MEASUREMENT: [("m0", measurement("m0", 0)), ("m1", measurement("m1", 2))],
            Stage.SOLVE: [("s0", solve("s0")), ("s1", solve("s1"))],
            Stage.OWN_STATE: [("o", lambda t, x: x * 2)],
            Stage.MESSAGE: [("g", lambda t, x: x + 1)],
            Stage.COMMAND: [("c0", lambda t, f: f * 2), ("c1", lambda t, f: f + 1)],
        }
    )
    np.testing.assert_array_equal(hooks.physics(0.0, None, np.zeros((3, 3))), np.full((3, 3), 3.0))
    z, valid = hooks.measurement(0.0, np.zeros((3, 2)))
    np.testing.assert_array_equal(z, np.full((3, 2), 2.0))
    np.testing.assert_array_equal(valid, [False, True, False])
    assert hooks.solve(0.0, lambda active: ("step", active.sum()), np.ones(3, bool)) == ("step", 3)
    assert calls == ["m0", "m1", "s0 in", "s1 in", "s1 out", "s0 out"]
    assert hooks.own_state(0.0, 2) == 4 and hooks.message(0.0, 2) == 3
    np.testing.assert_array_equal(hooks.command(0.0, np.ones((1, 4))), np.full((1, 4), 3.0))


def test_no_hooks_cost_nothing_and_change_nothing():
    hooks = Hooks()
    assert not hooks and hooks.names == []
    z = np.ones((3, 2))
    out, valid = hooks.measurement(0.0, z)
    assert out is z and valid is None
    assert hooks.solve(0.0, lambda active: active, "all") == "all"
    marker = object()
    assert hooks.own_state(0.0, marker) is marker and hooks.message(0.0, marker) is marker
    plant = _hover_plant(2)
    hooks.attach(plant)
    assert not plant.perturbed  # the plant keeps its fast paths


def test_effects_that_have_nothing_to_do_build_no_hook():
    off = {
        "wind": WindOptions(),
        "thrust_noise": ThrustNoiseOptions(std=0.0),
        "solver_failure": SolverFailureOptions(probability=0.0),
        "measurement_dropout": MeasurementDropoutOptions(probability=0.0),
    }
    assert not _hooks(off)


def test_each_effect_draws_from_its_own_stream():
    wind = WindOptions(gust_std=0.5)

    def gusts(configured, seed=0):
        hook = _hooks(configured, seed=seed).at(Stage.PHYSICS)[0]
        zeros = np.zeros((3, 3))
        return np.array([hook(k * 0.002, zeros, zeros) for k in range(50)])

    alone = gusts({"wind": wind})
    with_others = gusts(
        {
            "wind": wind,
            "thrust_noise": ThrustNoiseOptions(std=0.1),
            "measurement_dropout": MeasurementDropoutOptions(probability=0.5),
        }
    )
    np.testing.assert_array_equal(alone, with_others)
    np.testing.assert_array_equal(alone, gusts({"wind": wind}))  # the seed decides
    assert np.abs(alone - gusts({"wind": wind}, seed=1)).max() > 1e-3


# ----------------------------------------------------------------------------- wind


@pytest.mark.parametrize("mode", MODES)
def test_steady_wind_pushes_a_hovering_drone_downwind_by_the_drag(mode):
    """Wind (air-motion part) and rotor drag (own-motion part) together: c (w - v)."""
    plant = _hover_plant(3, mode)
    start = plant.state().position
    on = {"wind": WindOptions(velocity=(3.0, 0.0)), "rotor_drag": RotorDragOptions()}
    _hooks(on, dt=plant.timestep).attach(plant)
    DRAG_COEFFICIENT = HORIZONTAL_COEFFICIENT  # noqa: N806
    steps, dt, mass = 500, plant.timestep, plant.params.mass
    plant.step(steps)
    drift = plant.state().position - start
    # m dv/dt = c (w - v) along x, integrated as MuJoCo does (semi-implicit Euler) ...
    velocity = travelled = 0.0
    for _ in range(steps):
        velocity += dt * DRAG_COEFFICIENT * (3.0 - velocity) / mass
        travelled += dt * velocity
    np.testing.assert_allclose(drift[:, 0], travelled, rtol=1e-6)
    # ... close to the exact x = w (t - tau (1 - e^{-t/tau})), tau = m / c (Euler: ~dt / t off)
    t, tau = steps * dt, mass / DRAG_COEFFICIENT
    assert travelled == pytest.approx(3.0 * (t - tau * (1 - np.exp(-t / tau))), rel=5e-3)
    assert np.abs(drift[:, 1:]).max() < 1e-9  # nothing across the wind, nothing vertical


def test_rotor_drag_is_foersters_coefficient_times_the_hover_rotor_speed():
    # Förster (2015): rotor speed 0.04076521 PWM + 380.8359 rad/s; thrust quadratic in PWM
    speed = hover_rotor_speed()
    pwm = (speed - 380.8359) / 0.04076521
    thrust = 2.130295e-11 * pwm**2 + 1.032633e-6 * pwm + 5.484560e-4
    assert thrust == pytest.approx(0.027 * 9.81 / 4, rel=1e-9)
    assert 1800 < speed < 1950  # rad/s at hover (a 27 g Crazyflie)
    assert HORIZONTAL_COEFFICIENT == pytest.approx(9.1785e-7 * 4 * speed, abs=1e-7)
    assert VERTICAL_COEFFICIENT == pytest.approx(10.311e-7 * 4 * speed, abs=1e-7)
    assert 6.5e-3 < HORIZONTAL_COEFFICIENT < 7.0e-3


def test_rotor_drag_opposes_the_velocity_and_wind_adds_only_the_air_motion():
    n, dt = 4, 0.002
    rng = np.random.default_rng(3)
    position, velocity = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    drag = _hooks({"rotor_drag": RotorDragOptions()}, n=n, dt=dt).at(Stage.PHYSICS)[0]
    k = np.array([HORIZONTAL_COEFFICIENT, HORIZONTAL_COEFFICIENT, VERTICAL_COEFFICIENT])
    np.testing.assert_allclose(drag(0.0, position, velocity), -k * velocity, rtol=1e-15)
    wind = WindOptions(velocity=(2.0, -1.0))
    air = _hooks({"wind": wind}, n=n, dt=dt).at(Stage.PHYSICS)[0]
    np.testing.assert_allclose(air(0.0, position, velocity), k * [2.0, -1.0, 0.0] + 0 * velocity)
    both = _hooks({"wind": wind, "rotor_drag": RotorDragOptions()}, n=n, dt=dt)
    total = both.physics(0.0, position, velocity)  # the whole k (w - v), counted once
    np.testing.assert_allclose(total, k * ([2.0, -1.0, 0.0] - velocity), rtol=1e-12)
    zero = RotorDragOptions(horizontal=0.0, vertical=0.0)
    assert not _hooks({"rotor_drag": zero}, n=n, dt=dt)  # coefficients 0: off


def test_rotor_drag_slows_a_coasting_drone_exponentially():
    plant = _hover_plant(2)
    _hooks({"rotor_drag": RotorDragOptions()}, dt=plant.timestep).attach(plant)
    plant.data.qvel[plant.world.drone_qvel_adr[0]] = (
        1.0  # drone 0 coasts along x at 1 m/s (thrust holds its weight)
    )
    plant.step(250)
    speed = plant.state().velocity[0, 0]
    decay = np.exp(-0.5 * HORIZONTAL_COEFFICIENT / plant.params.mass)  # 0.5 s, tau = m / k
    assert speed == pytest.approx(decay, rel=2e-3)


def test_an_effect_on_by_default_has_its_default_table_when_absent():
    """``EffectSpec.default_on``: the absent table is the default one (schema and hooks)."""
    from dataclasses import replace

    assert registry.effects()["rotor_drag"].default_on is True  # rotor drag is on by default
    assert registry.section_model("disturbances")().rotor_drag == RotorDragOptions()
    off_by_default = replace(registry.effects()["rotor_drag"], default_on=False)
    assert (
        registry.build_section_model("disturbances", {"rotor_drag": off_by_default})().rotor_drag
        is None
    )
    section = registry.section_model("disturbances")
    absent = section()
    assert absent.rotor_drag == RotorDragOptions()
    field = section.model_json_schema()["properties"]["rotor_drag"]
    assert field["default"] == {
        "horizontal": HORIZONTAL_COEFFICIENT,
        "vertical": VERTICAL_COEFFICIENT,
    }
    assert section.model_validate({"rotor_drag": {"horizontal": 0.0}}).rotor_drag.horizontal == 0
    hooks = Hooks.build({"rotor_drag": absent.rotor_drag}, Context(2, 0.002), 0)
    assert hooks.names == ["rotor_drag"]
    off = section.model_validate({"rotor_drag": {"horizontal": 0.0, "vertical": 0.0}})
    assert not Hooks.build({"rotor_drag": off.rotor_drag}, Context(2, 0.002), 0)


def test_gusts_have_the_ornstein_uhlenbeck_statistics():
    std, time_constant, dt, n = 0.5, 0.2, 0.002, 100
    options = WindOptions(velocity=(1.0, -2.0), gust_std=std, gust_time_constant=time_constant)
    hook = _hooks({"wind": options}, n=n, dt=dt).at(Stage.PHYSICS)[0]
    zeros = np.zeros((n, 3))
    steady = np.array([1.0, -2.0, 0.0])
    samples = np.array(
        [hook(k * dt, zeros, zeros) / DRAG_COEFFICIENTS - steady for k in range(20000)]
    )
    settled = samples[int(5 * time_constant / dt) :]  # from g = 0: drop five time constants
    assert settled.std() == pytest.approx(std, rel=0.03)  # the stationary std
    assert np.abs(settled.mean(axis=(0, 1))).max() < 0.03
    lag = int(time_constant / dt)
    a, b = settled[:-lag].ravel(), settled[lag:].ravel()
    assert np.corrcoef(a, b)[0, 1] == pytest.approx(np.exp(-1.0), abs=0.03)  # e^{-lag/T}
    drones = settled[:, :, 0].T
    assert np.abs(np.corrcoef(drones)[np.triu_indices(n, 1)]).mean() < 0.1  # independent drones


# ----------------------------------------------------------------------------- thrust noise


def test_thrust_noise_scales_each_rotor_with_the_stated_std():
    hook = _hooks({"thrust_noise": ThrustNoiseOptions(std=0.05)}, n=50).at(Stage.COMMAND)[0]
    produced = np.full((50, 4), 0.066)
    ratios = np.array([hook(0.0, produced) / produced - 1.0 for _ in range(400)])
    assert ratios.std() == pytest.approx(0.05, rel=0.02)
    assert abs(ratios.mean()) < 0.001
    rotors = ratios.reshape(-1, 4).T
    assert np.abs(np.corrcoef(rotors)[np.triu_indices(4, 1)]).max() < 0.02  # independent rotors
    np.testing.assert_array_equal(produced, 0.066)  # not modified in place
    wild = _hooks({"thrust_noise": ThrustNoiseOptions(std=2.0)}, n=50).at(Stage.COMMAND)[0](
        0.0, produced
    )
    assert wild.min() == 0.0  # clipped: a rotor never pulls


@pytest.mark.parametrize("mode", MODES)
def test_thrust_noise_shakes_the_drones_by_the_stated_amount(mode):
    n, std, steps = 200, 0.05, 100
    plant = _hover_plant(n, mode)
    _hooks({"thrust_noise": ThrustNoiseOptions(std=std)}, n=n, dt=plant.timestep).attach(plant)
    plant.step(steps)
    state, params, dt = plant.state(), plant.params, plant.timestep
    np.testing.assert_allclose(state.thrust, params.hover_thrust)  # the motors are not changed
    # the summed thrust of 4 rotors varies by 2 std f_hover per step: a random walk of the
    # vertical velocity with std sqrt(steps) dt 2 std f_hover / m after ``steps`` steps
    expected = np.sqrt(steps) * dt * 2 * std * params.hover_thrust / params.mass
    assert state.velocity[:, 2].std() == pytest.approx(expected, rel=0.08)  # 200 samples: ~5%


def test_thrust_noise_is_the_same_in_both_actuation_modes():
    plants = [_hover_plant(3, mode) for mode in MODES]
    for plant in plants:
        _hooks({"thrust_noise": ThrustNoiseOptions(std=0.05)}, dt=plant.timestep).attach(plant)
        plant.step(300)
    xfrc, actuators = (plant.state() for plant in plants)
    assert np.abs(xfrc.angular_velocity).max() > 0.01
    np.testing.assert_allclose(xfrc.position, actuators.position, atol=1e-6)
    np.testing.assert_allclose(xfrc.rotation, actuators.rotation, atol=1e-6)


# ----------------------------------------------------------------------------- in the loop


def test_disturbances_from_the_scenario_reach_the_plant():
    tables = """
[disturbances.wind]
velocity = [1.0, 0.5]
gust_std = 0.3
[disturbances.thrust_noise]
std = 0.02
"""
    scenario = _scenario(tables, duration=1.0)
    assert scenario.disturbances.wind == WindOptions(velocity=(1.0, 0.5), gust_std=0.3)
    assert scenario.faults.solver_failure is None
    simulation = prepare(scenario)
    assert simulation.hooks.names == ["thrust_noise", "wind"] and simulation.plant.perturbed
    _, summary, first = _fly(scenario)
    _, _, again = _fly(scenario)
    _, _, calm = _fly(_scenario(duration=1.0))
    assert summary["contacts"] == 0
    np.testing.assert_array_equal(first.trajectory["agents"], again.trajectory["agents"])
    assert np.abs(first.trajectory["agents"] - calm.trajectory["agents"]).max() > 1e-4


def test_disabled_effect_tables_leave_the_run_bit_identical():
    zero = """
[disturbances.wind]
velocity = [0.0, 0.0]
[disturbances.thrust_noise]
std = 0.0
[faults.solver_failure]
probability = 0.0
[faults.measurement_dropout]
probability = 0.0
[faults.target_dropout]
intervals = []
[faults.measurement_outliers]
probability = 0.0
[faults.rotor_loss]
agent = 1
at = 0.5
fraction = 0.0
[faults.loss_burst]
intervals = []
"""
    plain, zeros = _scenario(duration=1.0), _scenario(zero, duration=1.0)
    simulation = prepare(zeros)
    assert not simulation.hooks and not simulation.plant.perturbed
    a, b = _fly(plain)[2].trajectory, _fly(zeros)[2].trajectory
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_solver_failure_at_probability_one_makes_every_solve_a_fallback_and_stays_safe():
    scenario = _scenario("[faults.solver_failure]\nprobability = 1.0\n")
    simulation, summary, result = _fly(scenario)
    assert summary["status"] == "ok" and summary["contacts"] == 0
    assert summary["mpc_solves"] > 0 and summary["mpc_fallbacks"] == summary["mpc_solves"]
    assert summary["cell_exits"] == 0
    assert summary["min_obstacle_clearance"] > 0 and summary["min_agent_clearance"] > 0
    # no plan was ever accepted: from rest, every fallback brakes to rest where the drone is
    agents = result.trajectory["agents"]
    assert np.abs(agents[:, :, :2] - agents[0, :, :2]).max() < 0.02
    _, moving, _ = _fly(_scenario())
    assert moving["mpc_fallbacks"] == 0  # without the fault the same run has none


def test_solver_failure_rejects_about_the_stated_share_and_nothing_touches():
    scenario = _scenario("[faults.solver_failure]\nprobability = 0.3\n", duration=4.0)
    _, summary, result = _fly(scenario)
    assert summary["contacts"] == 0 and summary["cell_exits"] == 0
    assert summary["mpc_fallbacks"] / summary["mpc_solves"] == pytest.approx(0.3, abs=0.04)
    start, end = result.trajectory["agents"][0], result.trajectory["agents"][-1]
    assert np.linalg.norm(end[:, :2] - start[:, :2], axis=1).max() > 0.5  # and still they move


def test_an_injected_failure_is_exactly_a_failed_solve():

    config = MPCConfig(horizon=20, dt=0.1, max_speed=1.0, max_accel=2.0, n_halfplanes=8)
    real, injected = CellMPC(config, 2), CellMPC(config, 2)
    position, velocity = np.array([[0.0, 0.0], [2.0, 0.0]]), np.zeros((2, 2))
    box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    A = np.zeros((2, 8, 2))
    A[:, :4] = box
    b = np.ones((2, 8))
    b[0, :4], b[1, :4] = [1.0, 1.0, 1.0, 1.0], [3.0, -1.0, 1.0, 1.0]
    goal = np.array([[0.8, 0.5], [2.8, -0.5]])
    for controller in (real, injected):
        first = controller.solve(0.0, position, velocity, A, b, goal)
    assert first.ok.all()
    moved, speed = np.array([[0.05, 0.02], [2.05, -0.02]]), np.array([[1.0, 0.4], [1.0, -0.4]])
    # a real failure: the cell shrunk to a sliver ahead of a drone at speed (no plan can stop)
    trap = b.copy()
    trap[:, 0] = moved[:, 0] + 0.001
    failed = real.solve(0.1, moved, speed, A, trap, goal)
    assert [str(s) for s in failed.status] == ["failed", "failed"]
    hooks = _hooks({"solver_failure": SolverFailureOptions(probability=1.0)}, n=2)
    rejected = hooks.solve(
        0.1,
        lambda active: injected.solve(0.1, moved, speed, A, b, goal, active=active),
        np.ones(2, bool),
    )
    assert [str(s) for s in rejected.status] == ["failed", "failed"]
    assert rejected.fallbacks == failed.fallbacks == 2 and not rejected.ok.any()
    expected = continue_plan(first.plan, 0.1)
    for plan in (failed.plan, rejected.plan, real.plan, injected.plan):
        for field in ("accel", "position", "velocity", "start_time"):
            np.testing.assert_array_equal(getattr(plan, field), getattr(expected, field))
    # the controllers remember the same plan in force: the next solves agree exactly
    later = [c.solve(0.2, moved, speed, A, b, goal) for c in (real, injected)]
    np.testing.assert_array_equal(later[0].plan.accel, later[1].plan.accel)


def test_measurement_dropout_at_probability_one_means_no_updates():
    class Frames(NullRecorder):
        def __init__(self):
            self.measurements = []

        def frame(self, frame):
            if frame.measurements is not None:
                self.measurements.append(frame.measurements)

    scenario = _scenario("[faults.measurement_dropout]\nprobability = 1.0\n")
    recorder = Frames()
    simulation, summary, result = _fly(scenario, recorder)
    centre = np.asarray(scenario.arena.centre)
    np.testing.assert_array_equal(
        result.trajectory["estimate"], np.tile(centre, (len(result.trajectory["t"]), 1))
    )
    # only predictions: the covariance grew from its initial value, as the NCV model says
    prior = TargetEstimator.from_scenario(scenario)
    for _ in range(int(scenario.duration * scenario.sensing.rate) - 1):
        prior.predict(1.0 / scenario.sensing.rate)
    np.testing.assert_allclose(simulation.estimator.states()[1], prior.states()[1], rtol=1e-12)
    assert recorder.measurements and all(len(z) == 0 for z in recorder.measurements)
    _, _, heard = _fly(_scenario())
    assert np.abs(heard.trajectory["estimate"] - centre).max() > 0.5  # with measurements it learns


def test_measurement_dropout_skips_exactly_the_lost_agents():
    n = 400
    hooks = _hooks({"measurement_dropout": MeasurementDropoutOptions(probability=0.25)}, n=n)
    z, valid = hooks.measurement(0.0, np.full((n, 2), 3.0))
    assert valid.mean() == pytest.approx(0.75, abs=0.05)
    estimator = TargetEstimator(n, np.zeros(2), 0.1, 0.05, 1.0, mode="per-agent")
    before = estimator.states()[0]
    estimator.update(z, valid)
    after = estimator.states()[0]
    np.testing.assert_array_equal(after[~valid], before[~valid])  # lost: untouched
    assert np.all(after[valid, :2] > 1.0)  # heard: pulled toward the measurement at (3, 3)


# ----------------------------------------------------------------------------- faults in flight
class _Frames(NullRecorder):
    """Keeps each recorded frame's time and target-estimate covariance."""

    def __init__(self):
        self.times, self.covariances = [], []

    def frame(self, frame):
        self.times.append(frame.time)
        self.covariances.append(np.asarray(frame.estimate_cov))


def _over_radio(tables: str = "", duration: float = 2.0):
    """The small scenario with the radio link (latency, jitter, loss) instead of the ideal one."""
    text = SMALL.format(duration=duration).replace(
        '[communication]\nmodel = "ideal"', '[communication]\nmodel = "radio"'
    )
    assert 'model = "radio"' in text
    return parse_scenario(text + tables, "small.toml")


def test_target_dropout_loses_exactly_the_listed_agents_inside_the_intervals():
    options = TargetDropoutOptions(intervals=((1.0, 2.0), (3.0, 3.5)), agents=(0, 2))
    hooks = _hooks({"target_dropout": options}, n=3)
    z = np.ones((3, 2))
    for t, lost in ((0.9, []), (1.0, [0, 2]), (1.95, [0, 2]), (2.0, []), (3.2, [0, 2])):
        got, valid = hooks.measurement(t, z)
        assert got is z
        np.testing.assert_array_equal(~valid, np.isin(np.arange(3), lost))
    everyone = _hooks({"target_dropout": TargetDropoutOptions(intervals=((0.0, 1.0),))}, n=3)
    assert not everyone.measurement(0.5, z)[1].any()


def test_fault_options_naming_a_missing_agent_are_bad_input_naming_the_key():
    for table, key in (
        ("[faults.target_dropout]\nintervals = [[0.5, 1.0]]\nagents = [7]\n", "agents"),
        ("[faults.rotor_loss]\nagent = 4\nfraction = 0.5\n", "agent"),
        ("[faults.estimate_nan]\nagent = 9\n", "agent"),
    ):
        name = table.split("]")[0].split(".")[1]
        with pytest.raises(ScenarioError, match=rf"faults\.{name}\.{key}: agent \d does not"):
            prepare(_scenario(table))
    with pytest.raises(ScenarioError, match="intervals"):
        _scenario("[faults.target_dropout]\nintervals = [[2.0, 1.0]]\n")
    with pytest.raises(ScenarioError, match=r"faults\.loss_burst: acts on messages, but .*ideal"):
        prepare(_scenario("[faults.loss_burst]\nintervals = [[0.5, 1.0]]\n"))


def test_target_dropout_in_flight_the_covariance_grows_through_the_gap_and_nothing_touches():
    scenario = _scenario("[faults.target_dropout]\nintervals = [[0.6, 1.6]]\n", duration=2.4)
    recorder = _Frames()
    _, summary, _ = _fly(scenario, recorder)
    assert summary["status"] == "ok" and summary["contacts"] == 0
    t = np.asarray(recorder.times)
    trace = np.array([np.trace(c) for c in recorder.covariances])
    gap = (t > 0.75) & (t < 1.6)
    grows = np.diff(trace[gap])  # frames at 25 Hz, predictions at the 10 Hz sensing ticks
    assert np.all(grows >= 0) and np.count_nonzero(grows) >= 7  # it grows all through the gap
    before = trace[(t > 0.4) & (t < 0.6)].max()
    assert trace[gap].max() > 5 * before  # ten skipped updates of a 0.1 m sensor
    assert trace[t > 2.0].max() < 0.5 * trace[gap].max()  # measured again: it shrinks
    plain = _Frames()
    _fly(_scenario(duration=2.4), plain)
    np.testing.assert_array_equal(plain.covariances[0], recorder.covariances[0])


def test_outliers_are_displaced_by_the_magnitude_with_the_probability():
    n = 2000
    options = MeasurementOutliersOptions(probability=0.2, magnitude=3.0)
    hooks = _hooks({"measurement_outliers": options}, n=n)
    z, valid = hooks.measurement(0.0, np.zeros((n, 2)))
    assert valid.all()  # an outlier arrives: the estimator must reject it
    moved = np.linalg.norm(z, axis=1)
    assert np.mean(moved > 0) == pytest.approx(0.2, abs=0.03)
    np.testing.assert_allclose(moved[moved > 0], 3.0)


def _filter_error(gate, outliers: float, ticks: int = 200, seed: int = 1) -> tuple[float, int]:
    """Worst estimate error of a per-agent filter on a target at rest with outliers, m."""
    rng = np.random.default_rng(seed)
    n, target = 5, np.array([2.0, 1.0])
    estimator = TargetEstimator(n, target, 0.1, 0.05, 0.3, mode="per-agent", gate=gate)
    hooks = _hooks(
        {"measurement_outliers": MeasurementOutliersOptions(probability=outliers, magnitude=4.0)},
        n=n,
        seed=seed,
    )
    worst = 0.0
    for k in range(ticks):
        estimator.predict(0.1)
        z, valid = hooks.measurement(0.1 * k, target + rng.normal(0.0, 0.1, (n, 2)))
        estimator.update(z, valid)
        if k >= 20:  # after it has converged
            means, _ = estimator.densities()
            worst = max(worst, float(np.linalg.norm(means - target, axis=1).max()))
    return worst, estimator.rejected


def test_the_innovation_gate_keeps_the_estimate_close_with_outliers():
    clean, rejected_clean = _filter_error(GATE_PROBABILITY, 0.0)
    gated, rejected = _filter_error(GATE_PROBABILITY, 0.2)
    ungated, _ = _filter_error(None, 0.2)
    assert rejected_clean == 0  # a measurement that fits is (practically) never rejected
    assert rejected > 100  # ~ 0.2 x 5 agents x 200 ticks
    assert gated < 0.2 and gated < 1.5 * clean + 0.02
    assert ungated > 3 * gated  # without the gate a 4 m outlier drags the estimate away


def test_the_gate_tests_each_measurement_against_its_own_innovation_covariance():
    estimator = TargetEstimator(2, np.zeros(2), 0.1, 0.5, 1.0, mode="shared")
    d2 = estimator.mahalanobis2(np.array([[1.0, 0.0], [0.0, 2.0]]))
    np.testing.assert_allclose(d2, [1.0 / 1.01, 4.0 / 1.01])  # S = P0 + R = 1.01 I
    far = TargetEstimator(2, np.zeros(2), 0.1, 0.5, 0.1, mode="shared")
    far.update(np.zeros((2, 2)))
    far.update(np.array([[0.01, 0.0], [5.0, 0.0]]))  # d^2 = 5^2 / 0.013 ~ 1900: rejected
    assert far.rejected == 1 and abs(far.densities()[0][0, 0]) < 0.01
    # a target far outside the prior: rejected GATE_PATIENCE ticks in a row, then taken
    for mode in ("shared", "per-agent"):
        guess = TargetEstimator(2, np.zeros(2), 0.1, 0.5, 0.5, mode=mode)
        for _ in range(GATE_PATIENCE):
            guess.predict(0.1)
            assert guess.mahalanobis2(np.full((2, 2), 4.0)).min() > guess.gate_threshold
            guess.update(np.full((2, 2), 4.0))
        assert guess.rejected == 2 * GATE_PATIENCE
        guess.predict(0.1)
        guess.update(np.full((2, 2), 4.0))
        assert guess.rejected == 2 * GATE_PATIENCE and np.allclose(
            guess.densities()[0], 4, atol=0.1
        )


def test_outliers_in_flight_are_rejected_and_the_estimate_stays_on_the_target():
    table = "[faults.measurement_outliers]\nprobability = 0.3\nmagnitude = 3.0\n"
    simulation, summary, result = _fly(_scenario(table, duration=3.0))
    assert summary["status"] == "ok" and summary["contacts"] == 0
    assert simulation.estimator.rejected > 10
    estimate = result.trajectory["estimate"]
    target = np.asarray(simulation.layout.target)
    late = result.trajectory["t"] > 1.5
    assert np.linalg.norm(estimate[late] - target, axis=1).max() < 0.15


def test_periodic_gusts_are_bounded_by_the_speed_bound_and_the_bound_can_be_stated():
    options = WindOptions(velocity=(1.0, 1.0), gust_amplitude=0.5, gust_period=2.0)
    hooks = _hooks({"wind": options}, n=4)
    forces = np.array(
        [hooks.physics(t, np.zeros((4, 3)), np.zeros((4, 3))) for t in np.arange(0, 2, 0.01)]
    )
    speed = np.linalg.norm(forces[..., :2], axis=-1) / DRAG_COEFFICIENTS[0]
    assert options.speed_bound() == pytest.approx(np.sqrt(2) + 0.5)
    assert speed.max() <= options.speed_bound() + 1e-9
    assert speed.max() > options.speed_bound() - 0.01  # the bound is reached
    assert speed.min() < np.sqrt(2) - 0.49  # and so is the trough
    assert np.ptp(speed[0]) > 0.1  # each drone its own phase
    assert WindOptions(gust_std=0.5, bound=1.2).speed_bound() == 1.2
    assert WindOptions(gust_std=0.5).speed_bound() == pytest.approx(2.0)  # 4 sigma


@pytest.mark.parametrize("speed", [2.0, 5.0])
def test_the_extra_tracking_error_in_wind_stays_within_the_margins_wind_term(speed):
    from oavc.controllers.flight import FlightController

    plant = _hover_plant(2)
    context = Context(n_drones=2, timestep=plant.timestep)
    wind = WindOptions(velocity=(speed, 0.0))
    Hooks.build({"wind": wind, "rotor_drag": RotorDragOptions()}, context, 0).attach(plant)
    controller = FlightController(plant.params, 2, 1.0, timestep=plant.timestep)
    home, zeros = plant.state().position[:, :2].copy(), np.zeros((2, 2))
    worst = 0.0
    for _ in range(1500):  # 3 s: the steady error is reached
        state = plant.state()
        worst = max(worst, float(np.linalg.norm(state.position[:, :2] - home, axis=1).max()))
        plant.command(controller(state, home, zeros, zeros))
        plant.step()
    term = wind_term(
        speed_bound=speed,
        drag_coefficient=float(DRAG_COEFFICIENTS[0]),
        mass=float(plant.params.mass),
        position_gain=controller.gains.kp_xy,
    )
    assert worst <= term  # the term covers the error of a steady force of the bound
    assert worst > 0.8 * term  # and is not a blanket allowance (1 / WIND_GAIN_FACTOR ~ 0.91)


def test_the_derived_margin_grows_by_the_wind_term_and_the_windy_flight_stays_clear():
    table = (
        '[safety]\nmargin = "derived"\n'
        "[disturbances.wind]\nvelocity = [1.5, 0.0]\ngust_amplitude = 1.0\ngust_period = 2.0\n"
    )
    calm = prepare(_scenario('[safety]\nmargin = "derived"\n'))
    simulation, summary, _ = _fly(_scenario(table, duration=2.0))
    expected = wind_term(
        speed_bound=2.5,
        drag_coefficient=float(DRAG_COEFFICIENTS[0]),
        mass=float(simulation.plant.params.mass),
        position_gain=simulation.flight.gains.kp_xy,
    )
    margin = summary["safety_margin"]
    assert margin["wind"] == pytest.approx(expected) and calm.margins.wind == 0.0
    assert margin["total"] == pytest.approx(calm.margins.total + expected)
    assert summary["status"] == "ok" and summary["contacts"] == 0 and summary["cell_exits"] == 0
    nominal = prepare(_scenario(table.replace('"derived"', '"nominal"')))
    assert nominal.margins.wind == 0.0  # the nominal margin is set by hand: no wind term


def test_rotor_loss_scales_one_rotor_from_its_time_on():
    options = RotorLossOptions(agent=1, rotor=2, at=0.5, fraction=0.4)
    hooks = _hooks({"rotor_loss": options}, n=3)
    thrust = np.full((3, 4), 0.1)
    assert hooks.command(0.49, thrust) is thrust
    after = hooks.command(0.5, thrust)
    expected = thrust.copy()
    expected[1, 2] = 0.06
    np.testing.assert_allclose(after, expected)
    np.testing.assert_array_equal(thrust, 0.1)  # never in place
    assert not _hooks({"rotor_loss": RotorLossOptions(agent=1, at=0.5)}, n=3)  # fraction 0


def test_a_drone_losing_a_third_of_a_rotor_keeps_flying_and_nothing_touches():
    table = "[faults.rotor_loss]\nagent = 1\nrotor = 0\nat = 1.0\nfraction = 0.3\n"
    _, summary, result = _fly(_scenario(table, duration=3.0))
    _, _, plain = _fly(_scenario(duration=3.0))
    assert summary["status"] == "ok" and summary["contacts"] == 0
    t, agents = result.trajectory["t"], result.trajectory["agents"]
    before = t < 1.0
    np.testing.assert_array_equal(agents[before], plain.trajectory["agents"][before])
    assert np.abs(agents[~before, 1] - plain.trajectory["agents"][~before, 1]).max() > 1e-4
    assert np.abs(agents[~before, 1, 2] - 1.0).max() < 0.1  # it holds its altitude


def test_solver_failure_every_k_rejects_every_agent_at_every_kth_call():
    hooks = _hooks({"solver_failure": SolverFailureOptions(every=3)}, n=2)
    seen = []

    def solve(active):
        seen.append(active.copy())
        return ControlStep(None, active.copy(), 0, 0.0, [SolveStatus.OK] * 2)

    steps = []
    for k in range(6):
        steps.append(hooks.solve(0.05 * k, solve, np.array([True, k % 2 == 0])))
    assert [bool(a.any()) for a in seen] == [True, True, False, True, True, False]
    assert [s.fallbacks for s in steps] == [0, 0, 2, 0, 0, 1]  # only the active ones
    assert [str(x) for x in steps[2].status] == ["failed", "failed"]


def test_an_mpc_failure_every_k_ticks_is_counted_and_nothing_touches():
    every = 4
    scenario = _scenario(f"[faults.solver_failure]\nevery = {every}\n", duration=3.0)
    _, summary, result = _fly(scenario)
    assert summary["status"] == "ok" and summary["contacts"] == 0 and summary["cell_exits"] == 0
    calls = summary["mpc_solves"] // scenario.n_agents
    assert summary["mpc_fallbacks"] == (calls // every) * scenario.n_agents
    start, end = result.trajectory["agents"][0], result.trajectory["agents"][-1]
    assert np.linalg.norm(end[:, :2] - start[:, :2], axis=1).max() > 0.5  # and still they move


def _messages(sent, sender):
    k = len(sent)
    return Messages(
        np.asarray(sender), np.zeros(k, np.intp), np.zeros((k, 2)), np.zeros((k, 2)),
        np.asarray(sent, float),
    )  # fmt: skip


def test_loss_burst_drops_the_silenced_senders_copies_sent_inside_a_burst():
    hooks = _hooks({"loss_burst": LossBurstOptions(intervals=((1.0, 1.5),), agents=(2,))}, n=3)
    batch = _messages([0.98, 1.0, 1.2, 1.2, 1.5], [2, 2, 2, 1, 2])
    kept = hooks.message(1.6, batch)
    np.testing.assert_array_equal(kept.sent, [0.98, 1.2, 1.5])
    np.testing.assert_array_equal(kept.sender, [2, 1, 2])
    assert not _hooks({"loss_burst": LossBurstOptions()}, n=3)


def test_a_loss_burst_beyond_max_lost_makes_the_agents_hold_their_plans_and_nothing_touches():
    plain = _over_radio(duration=2.0)
    burst = _over_radio("[faults.loss_burst]\nintervals = [[0.5, 1.0]]\n", duration=2.0)
    simulation, summary, _ = _fly(burst)
    _, quiet, _ = _fly(plain)
    age = simulation.link_model.age_bound  # latency + jitter + (max_lost + 1) / rate
    assert 0.5 > age  # the burst outlasts what the margin was derived for
    assert summary["status"] == "ok" and summary["contacts"] == 0
    # every agent's information ages past the bound in the burst: each holds at every planner
    # tick from about 0.5 + age to 1.0 + latency (rate 20 Hz), instead of planning on it
    ticks = int((0.5 - age) * burst.planner.rate)
    assert summary["stale_holds"] >= quiet["stale_holds"] + burst.n_agents * (ticks - 1)
    assert summary["min_agent_clearance"] > 2 * simulation.margins.radius


def test_a_nan_in_one_estimate_ends_the_run_in_error_naming_the_drone_with_files_intact(tmp_path):
    from conftest import run_oavc

    path = tmp_path / "nan.toml"
    path.write_text(SMALL.format(duration=2.0) + "[faults.estimate_nan]\nagent = 2\nat = 1.0\n")
    out = tmp_path / "out"
    done = run_oavc("run", str(path), "--out", str(out), "--quiet", "--no-record")
    assert done.returncode == 3, done.stderr
    assert "drone 2's own-state estimate is not finite at t = 1.000 s" in done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error"
    assert "drone 2" in summary["error"] and "t = 1.000 s" in summary["error"]
    assert summary["duration"] == pytest.approx(1.0, abs=0.005)  # stopped where it entered
    with np.load(out / "trajectory.npz") as data:
        t, agents = data["t"], data["agents"]
    assert t[-1] <= 1.0 + 1e-9 and len(t) > 10
    assert np.all(np.isfinite(agents))  # nothing flew on the NaN
    at_zero = _scenario("[faults.estimate_nan]\nagent = 0\nat = 0.0\n")
    _, early, _ = _fly(at_zero)
    assert (
        early["status"] == "error" and "drone 0" in early["error"] and "t = 0.000" in early["error"]
    )


def test_every_new_fault_at_once_flies_deterministically_and_safely():
    tables = """
[disturbances.wind]
velocity = [1.0, 0.0]
gust_std = 0.2
gust_amplitude = 0.5
gust_period = 1.0
[faults.target_dropout]
intervals = [[0.4, 0.8]]
agents = [1, 3]
[faults.measurement_outliers]
probability = 0.2
[faults.rotor_loss]
agent = 2
rotor = 1
at = 0.5
fraction = 0.2
[faults.solver_failure]
probability = 0.1
every = 5
[faults.loss_burst]
intervals = [[0.3, 0.6]]
agents = [0]
"""
    scenario = _over_radio(tables, duration=1.5)
    simulation = prepare(scenario)
    assert {"wind", "target_dropout", "measurement_outliers", "rotor_loss", "loss_burst"} <= set(
        simulation.hooks.names
    )
    _, first, a = _fly(scenario)
    _, again, b = _fly(scenario)
    assert first["status"] == "ok" and first["contacts"] == 0
    assert first["mpc_fallbacks"] == again["mpc_fallbacks"] > 0
    for key in a.trajectory:
        np.testing.assert_array_equal(a.trajectory[key], b.trajectory[key])


def _mean_pair_distance(trajectory, when: float) -> float:
    k = np.searchsorted(trajectory["t"], when)
    p = trajectory["agents"][k, :, :2]
    return float(np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(len(p), 1)].mean())


def test_through_a_long_target_dropout_the_pursuers_stay_spread_out():
    # the widening density pulls the centroids apart: measured 2.08 m against 1.42 m at 4.9 s
    _, summary, gap = _fly(_scenario("[faults.target_dropout]\nintervals = [[1.0, 5.0]]\n", 5.0))
    _, _, heard = _fly(_scenario(duration=5.0))
    assert summary["contacts"] == 0
    start = _mean_pair_distance(heard.trajectory, 1.0)
    assert _mean_pair_distance(gap.trajectory, 1.0) == start
    assert _mean_pair_distance(heard.trajectory, 4.9) < start - 0.5  # converging on the target
    assert (
        _mean_pair_distance(gap.trajectory, 4.9) > _mean_pair_distance(heard.trajectory, 4.9) + 0.4
    )


def test_gilbert_elliott_bursts_have_the_stated_share_and_mean_length():
    enter, leave = 0.05, 0.2
    options = LossBurstOptions(burst_enter=enter, burst_leave=leave)
    hooks = _hooks({"loss_burst": options}, n=3)
    kept = []
    for k in range(4000):  # two copies of every sender to receiver 0 per batch, in send order
        batch = _messages([0.02 * k, 0.02 * k + 0.01, 0.02 * k, 0.02 * k + 0.01], [1, 1, 2, 2])
        out = hooks.message(0.02 * k + 0.02, batch)
        kept.append([(s, t) for s, t in zip(out.sender.tolist(), out.sent.tolist(), strict=True)])
    for sender in (1, 2):
        lost = np.array(
            [
                (sender, stamp) not in set(batch)
                for k, batch in enumerate(kept)
                for stamp in (0.02 * k, 0.02 * k + 0.01)
            ]
        )
        assert lost.mean() == pytest.approx(enter / (enter + leave), abs=0.04)
        edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
        lengths = edges[1::2] - edges[::2]
        assert lengths.mean() == pytest.approx(1.0 / leave, rel=0.2)


def test_random_loss_bursts_beyond_max_lost_are_held_through_and_nothing_touches():
    table = "[faults.loss_burst]\nburst_enter = 0.05\nburst_leave = 0.15\n"  # ~7 copies long
    simulation, summary, _ = _fly(_over_radio(table, duration=2.0))
    _, quiet, _ = _fly(_over_radio(duration=2.0))
    assert simulation.hooks.names == ["loss_burst"]
    assert summary["status"] == "ok" and summary["contacts"] == 0
    assert summary["stale_holds"] > quiet["stale_holds"] + 10


def test_estimate_nan_corrupts_only_its_drone_from_its_time_on():
    from oavc.faults.estimate_nan import EstimateNanOptions

    hooks = _hooks({"estimate_nan": EstimateNanOptions(agent=1, at=0.5)}, n=3)
    state = _hover_plant(3).state()
    assert hooks.own_state(0.49, state) is state
    bad = hooks.own_state(0.5, state)
    assert np.isnan(bad.position[1]).all() and np.isnan(bad.velocity[1]).all()
    np.testing.assert_array_equal(np.delete(bad.position, 1, 0), np.delete(state.position, 1, 0))
    assert np.isfinite(state.position).all()  # never in place
