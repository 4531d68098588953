"""Scenario files: a TOML schema validated into frozen, typed configuration objects.

A scenario describes one world (arena, obstacles, agents, target, sensing, planner, controller,
physics, disturbances) and the seed that realizes its random parts. Every key is documented in
``scenarios/README.md``. Unknown keys, wrong types, non-finite numbers, impossible values and
layouts that violate the clearance rules raise :class:`oavc.errors.ScenarioError` naming the
file and the dotted key.

Randomness: :func:`scenario_rng` maps a stream name ("obstacles", "agents", "target_start",
"sensing", "target", "disturbances", ...) to a fixed child of ``SeedSequence(seed)``, so the
streams are independent and adding draws to one never shifts another.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from oavc.errors import ScenarioError

__all__ = [
    "STREAMS",
    "AgentsConfig",
    "ArenaConfig",
    "ControllerConfig",
    "DisturbancesConfig",
    "Layout",
    "ObstaclesConfig",
    "PhysicsConfig",
    "PlannerConfig",
    "RandomObstacles",
    "Scenario",
    "SensingConfig",
    "TargetConfig",
    "load_scenario",
    "parse_scenario",
    "realize",
    "scenario_rng",
]

Box = tuple[float, float, float, float]
Point = tuple[float, float]

#: Fixed spawn keys of the random streams (never renumber: that would change every run).
STREAMS: dict[str, int] = {
    "obstacles": 0,
    "agents": 1,
    "target_start": 2,
    "sensing": 3,
    "target": 4,
    "disturbances": 5,
    "faults": 6,
    "planner": 7,
    "controller": 8,
}

TARGET_BEHAVIORS = ("evade", "static", "waypoints")
SENSING_MODES = ("shared", "per-agent")
CONTROLLER_NAMES = ("mpc", "direct")
MAX_COORDINATE = 1e6  # m: bound on every coordinate, radius and vector component
MAX_AGENTS = 10_000
MAX_RANDOM_OBSTACLES = 100_000
_MAX_START_CANDIDATES = 200_000  # rejection-sampling budget for random agent starts


def scenario_rng(seed: int, stream: str, index: int | None = None) -> np.random.Generator:
    """Independent random generator for one named stream of a scenario.

    Parameters
    ----------
    seed : int
        The scenario seed, >= 0.
    stream : str
        One of :data:`STREAMS`.
    index : int, optional
        Sub-stream (e.g. one per agent or per batch worker), >= 0.

    Returns
    -------
    numpy.random.Generator
        ``default_rng(SeedSequence(seed, spawn_key=(STREAMS[stream], [index])))``: the same
        generator as the matching child of ``SeedSequence(seed).spawn``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if stream not in STREAMS:
        raise ValueError(f"unknown random stream {stream!r}; known: {', '.join(STREAMS)}")
    key: tuple[int, ...] = (STREAMS[stream],)
    if index is not None:
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
            raise ValueError(f"stream index must be an integer >= 0, got {index!r}")
        key += (int(index),)
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


# ----------------------------------------------------------------------------- config types


@dataclass(frozen=True, slots=True)
class ArenaConfig:
    """Rectangular arena: ``bounds`` (xmin, ymin, xmax, ymax) in m; flight ``altitude`` in m."""

    bounds: Box
    altitude: float = 1.0

    @property
    def centre(self) -> Point:
        """Centre of the arena (x, y), m."""
        xmin, ymin, xmax, ymax = self.bounds
        return (0.5 * (xmin + xmax), 0.5 * (ymin + ymax))


@dataclass(frozen=True, slots=True)
class RandomObstacles:
    """``count`` circles, centres uniform in ``region``, radii uniform in ``radius`` (m)."""

    count: int
    radius: tuple[float, float]
    region: Box


@dataclass(frozen=True, slots=True)
class ObstaclesConfig:
    """Explicit ``circles`` (x, y, r) in m, plus optional random ones (drawn after them)."""

    circles: tuple[tuple[float, float, float], ...] = ()
    random: RandomObstacles | None = None


@dataclass(frozen=True, slots=True)
class AgentsConfig:
    """Pursuers: explicit ``positions`` or ``count`` random starts in ``start_region``.

    ``clearance`` (m) is the least surface distance to obstacles and to the arena edge
    (2 * clearance between agents); ``max_speed`` in m/s, ``max_accel`` in m/s^2.
    """

    count: int
    positions: tuple[Point, ...] | None
    start_region: Box
    clearance: float = 0.25
    max_speed: float = 1.0
    max_accel: float = 2.0


@dataclass(frozen=True, slots=True)
class TargetConfig:
    """Target start (``None`` = random), behaviour, speed (m/s) and behaviour parameters."""

    position: Point | None
    behavior: str = "evade"
    speed: float = 0.5
    waypoints: tuple[Point, ...] = ()
    loop: bool = True
    repulsion_range: float = 3.0


@dataclass(frozen=True, slots=True)
class SensingConfig:
    """Target measurements and the Kalman filter's parameters (see ``oavc.estimation``)."""

    noise_std: float = 0.1
    rate: float = 10.0
    mode: str = "shared"
    process_noise: float = 0.5
    initial_std: float = 3.0
    range: float | None = None


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """Planner name (checked against the registry later), rate in Hz, centroid gain k in 1/s."""

    name: str = "oavc"
    rate: float = 20.0
    gain: float = 1.0


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Controller ("mpc" or "direct"), MPC rate in Hz, horizon steps, step dt in s."""

    name: str = "mpc"
    rate: float = 20.0
    horizon: int = 20
    dt: float = 0.1


@dataclass(frozen=True, slots=True)
class PhysicsConfig:
    """Physics step in s, tracking margin in m (None = model default), record rate in Hz."""

    timestep: float = 0.002
    tracking_margin: float | None = None
    record_rate: float = 25.0


@dataclass(frozen=True, slots=True)
class DisturbancesConfig:
    """Constant wind (m/s), gust std (m/s) and relative thrust noise std."""

    wind: Point = (0.0, 0.0)
    gust_std: float = 0.0
    thrust_noise: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Layout:
    """A realized world: obstacles (m, 3) rows x, y, R in m; agents (n, 2) m; target (2,) m."""

    obstacles: np.ndarray
    agents: np.ndarray
    target: np.ndarray


@dataclass(frozen=True, slots=True)
class Scenario:
    """A validated scenario; ``text`` is the raw file text, ``source`` where it came from."""

    name: str
    duration: float
    seed: int
    arena: ArenaConfig
    obstacles: ObstaclesConfig
    agents: AgentsConfig
    target: TargetConfig
    sensing: SensingConfig
    planner: PlannerConfig
    controller: ControllerConfig
    physics: PhysicsConfig
    disturbances: DisturbancesConfig
    text: str = field(default="", repr=False)
    source: str = "<string>"
    _layout: Layout | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def n_agents(self) -> int:
        """Number of pursuers."""
        return self.agents.count

    def layout(self) -> Layout:
        """Realize (once, then cached) the obstacles, agent starts and target start.

        Returns
        -------
        Layout
            Deterministic in ``seed``; see :func:`realize`.
        """
        if self._layout is None:
            object.__setattr__(self, "_layout", realize(self))
        return self._layout


# ----------------------------------------------------------------------------- value readers


class _Table:
    """One TOML table being read: remembers which keys were used, rejects the rest."""

    def __init__(self, source: str, prefix: str, data: Any):
        if not isinstance(data, dict):
            raise ScenarioError(source, prefix or "<root>", "expected a table")
        self.source, self.prefix, self.data, self.used = source, prefix, data, set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, message: str) -> ScenarioError:
        return ScenarioError(self.source, self.key(name), message)

    def get(self, name: str, default: Any = ..., *, required: bool = False) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if required or default is ...:
            raise self.error(name, "required key is missing")
        return default

    def has(self, name: str) -> bool:
        return name in self.data

    def sub(self, name: str, *, required: bool = False) -> _Table:
        value = self.get(name, None if not required else ..., required=required)
        return _Table(self.source, self.key(name), {} if value is None else value)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used)) or "none"
            raise self.error(unknown[0], f"unknown key (known keys here: {known})")


def _number(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(source, key, f"expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(source, key, f"must be finite, got {value!r}")
    return float(value)


def _float(
    t: _Table, name: str, default: Any = ..., *, low: float | None = None, low_open: bool = False
) -> float:
    value = _number(t.source, t.key(name), t.get(name, default))
    if low is not None and (value < low or (low_open and value == low)):
        raise t.error(name, f"must be {'>' if low_open else '>='} {low:g}, got {value:g}")
    return value


def _int(
    t: _Table, name: str, default: Any = ..., *, low: int | None = None, high: int | None = None
) -> int:
    value = t.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise t.error(name, f"expected an integer, got {type(value).__name__} {value!r}")
    if low is not None and value < low:
        raise t.error(name, f"must be >= {low}, got {value}")
    if high is not None and value > high:
        raise t.error(name, f"must be <= {high}, got {value}")
    return value


def _str(t: _Table, name: str, default: Any = ..., *, choices: tuple[str, ...] = ()) -> str:
    value = t.get(name, default)
    return _check_str(t.source, t.key(name), value, choices)


def _check_str(source: str, key: str, value: Any, choices: tuple[str, ...] = ()) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(source, key, f"expected a non-empty string, got {value!r}")
    if choices and value not in choices:
        raise ScenarioError(source, key, f"must be one of {', '.join(choices)}; got {value!r}")
    return value


def _vector(source: str, key: str, value: Any, length: int) -> tuple[float, ...]:
    """A list of ``length`` finite numbers, each within +-MAX_COORDINATE (geometry, m)."""
    if not isinstance(value, list) or len(value) != length:
        raise ScenarioError(source, key, f"expected a list of {length} numbers, got {value!r}")
    numbers = tuple(_number(source, f"{key}[{i}]", v) for i, v in enumerate(value))
    for i, number in enumerate(numbers):
        if abs(number) > MAX_COORDINATE:
            raise ScenarioError(source, f"{key}[{i}]", f"|{number:g}| exceeds {MAX_COORDINATE:g}")
    return numbers


def _vectors(source: str, key: str, value: Any, length: int) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, list):
        raise ScenarioError(source, key, f"expected a list of [{length} numbers] lists")
    return tuple(_vector(source, f"{key}[{i}]", v, length) for i, v in enumerate(value))


def _box(source: str, key: str, value: Any) -> Box:
    xmin, ymin, xmax, ymax = _vector(source, key, value, 4)
    if not (xmax > xmin and ymax > ymin):
        raise ScenarioError(source, key, "need xmax > xmin and ymax > ymin")
    return (xmin, ymin, xmax, ymax)


def _inside(point: tuple[float, ...], bounds: Box) -> bool:
    return bounds[0] <= point[0] <= bounds[2] and bounds[1] <= point[1] <= bounds[3]


# ----------------------------------------------------------------------------- sections


def _arena(t: _Table) -> ArenaConfig:
    bounds = _box(t.source, t.key("bounds"), t.get("bounds", required=True))
    arena = ArenaConfig(bounds=bounds, altitude=_float(t, "altitude", 1.0, low=0.0, low_open=True))
    t.finish()
    return arena


def _obstacles(t: _Table, arena: ArenaConfig) -> ObstaclesConfig:
    circles = _vectors(t.source, t.key("circles"), t.get("circles", []), 3)
    for i, (_, _, r) in enumerate(circles):
        if r <= 0.0:
            raise t.error(f"circles[{i}]", f"radius must be > 0, got {r:g}")
    random = None
    if t.has("random"):
        rt = t.sub("random")
        count = _int(rt, "count", low=0, high=MAX_RANDOM_OBSTACLES)
        lo, hi = _vector(rt.source, rt.key("radius"), rt.get("radius", required=True), 2)
        if not 0.0 < lo <= hi:
            raise rt.error("radius", f"need 0 < lo <= hi, got [{lo:g}, {hi:g}]")
        region = arena.bounds
        if rt.has("region"):
            region = _box(rt.source, rt.key("region"), rt.get("region"))
        rt.finish()
        random = RandomObstacles(count=count, radius=(lo, hi), region=region)
    t.finish()
    return ObstaclesConfig(circles=circles, random=random)  # type: ignore[arg-type]


def _agents(t: _Table, arena: ArenaConfig) -> AgentsConfig:
    if t.has("positions") == t.has("count"):
        raise t.error("positions", "give exactly one of agents.positions and agents.count")
    positions = None
    if t.has("positions"):
        positions = _vectors(t.source, t.key("positions"), t.get("positions"), 2)
        if not positions:
            raise t.error("positions", "need at least one agent")
        if len(positions) > MAX_AGENTS:
            raise t.error("positions", f"more than {MAX_AGENTS} agents")
        count = len(positions)
    else:
        count = _int(t, "count", low=1, high=MAX_AGENTS)
    region = arena.bounds
    if t.has("start_region"):
        region = _box(t.source, t.key("start_region"), t.get("start_region"))
    agents = AgentsConfig(
        count=count,
        positions=positions,  # type: ignore[arg-type]
        start_region=region,
        clearance=_float(t, "clearance", 0.25, low=0.0),
        max_speed=_float(t, "max_speed", 1.0, low=0.0, low_open=True),
        max_accel=_float(t, "max_accel", 2.0, low=0.0, low_open=True),
    )
    t.finish()
    return agents


def _target(t: _Table, arena: ArenaConfig) -> TargetConfig:
    position = None
    if t.has("position"):
        position = _vector(t.source, t.key("position"), t.get("position"), 2)
        if not _inside(position, arena.bounds):
            raise t.error("position", f"{list(position)} is outside the arena {list(arena.bounds)}")
    behavior = _str(t, "behavior", "evade", choices=TARGET_BEHAVIORS)
    waypoints = _vectors(t.source, t.key("waypoints"), t.get("waypoints", []), 2)
    if behavior == "waypoints" and not waypoints:
        raise t.error("waypoints", 'required (at least one point) for behavior = "waypoints"')
    for i, point in enumerate(waypoints):
        if not _inside(point, arena.bounds):
            raise t.error(f"waypoints[{i}]", f"{list(point)} is outside the arena")
    loop = t.get("loop", True)
    if not isinstance(loop, bool):
        raise t.error("loop", f"expected a boolean, got {loop!r}")
    target = TargetConfig(
        position=position,  # type: ignore[arg-type]
        behavior=behavior,
        speed=_float(t, "speed", 0.5, low=0.0),
        waypoints=waypoints,  # type: ignore[arg-type]
        loop=loop,
        repulsion_range=_float(t, "repulsion_range", 3.0, low=0.0, low_open=True),
    )
    t.finish()
    return target


def _sensing(t: _Table) -> SensingConfig:
    sensing_range = None
    if t.has("range"):
        sensing_range = _float(t, "range", low=0.0, low_open=True)
    sensing = SensingConfig(
        noise_std=_float(t, "noise_std", 0.1, low=0.0, low_open=True),
        rate=_float(t, "rate", 10.0, low=0.0, low_open=True),
        mode=_str(t, "mode", "shared", choices=SENSING_MODES),
        process_noise=_float(t, "process_noise", 0.5, low=0.0, low_open=True),
        initial_std=_float(t, "initial_std", 3.0, low=0.0, low_open=True),
        range=sensing_range,
    )
    t.finish()
    return sensing


def _planner(t: _Table) -> PlannerConfig:
    planner = PlannerConfig(
        name=_str(t, "name", "oavc"),
        rate=_float(t, "rate", 20.0, low=0.0, low_open=True),
        gain=_float(t, "gain", 1.0, low=0.0, low_open=True),
    )
    t.finish()
    return planner


def _controller(t: _Table) -> ControllerConfig:
    controller = ControllerConfig(
        name=_str(t, "name", "mpc", choices=CONTROLLER_NAMES),
        rate=_float(t, "rate", 20.0, low=0.0, low_open=True),
        horizon=_int(t, "horizon", 20, low=1),
        dt=_float(t, "dt", 0.1, low=0.0, low_open=True),
    )
    t.finish()
    return controller


def _physics(t: _Table) -> PhysicsConfig:
    margin = None
    if t.has("tracking_margin"):
        margin = _float(t, "tracking_margin", low=0.0)
    physics = PhysicsConfig(
        timestep=_float(t, "timestep", 0.002, low=0.0, low_open=True),
        tracking_margin=margin,
        record_rate=_float(t, "record_rate", 25.0, low=0.0, low_open=True),
    )
    t.finish()
    return physics


def _disturbances(t: _Table) -> DisturbancesConfig:
    disturbances = DisturbancesConfig(
        wind=_vector(t.source, t.key("wind"), t.get("wind", [0.0, 0.0]), 2),  # type: ignore[arg-type]
        gust_std=_float(t, "gust_std", 0.0, low=0.0),
        thrust_noise=_float(t, "thrust_noise", 0.0, low=0.0),
    )
    t.finish()
    return disturbances


def _check_rates(source: str, physics: PhysicsConfig, rates: dict[str, float]) -> None:
    physics_rate = 1.0 / physics.timestep
    for key, rate in rates.items():
        steps = 1.0 / (rate * physics.timestep)
        if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-9:
            raise ScenarioError(
                source,
                key,
                f"{rate:g} Hz is not an integer divisor of the {physics_rate:g} Hz physics rate",
            )


def _check_explicit_agents(
    source: str, agents: AgentsConfig, arena: ArenaConfig, obstacles: np.ndarray
) -> None:
    if agents.positions is None:
        return
    points = np.asarray(agents.positions, dtype=float).reshape(-1, 2)
    clearance = agents.clearance
    xmin, ymin, xmax, ymax = arena.bounds
    edge = np.minimum.reduce(
        [points[:, 0] - xmin, points[:, 1] - ymin, xmax - points[:, 0], ymax - points[:, 1]]
    )
    for i, point in enumerate(points):
        key = f"agents.positions[{i}]"
        if edge[i] < 0.0:
            raise ScenarioError(source, key, f"{point.tolist()} is outside the arena")
        if edge[i] < clearance:
            raise ScenarioError(
                source, key, f"{edge[i]:.3g} m from the arena edge (< clearance {clearance:g} m)"
            )
        if len(obstacles):
            surface = np.hypot(*(obstacles[:, :2] - point).T) - obstacles[:, 2]
            j = int(np.argmin(surface))
            if surface[j] < clearance:
                where = "inside" if surface[j] < 0.0 else "too close to"
                raise ScenarioError(
                    source,
                    key,
                    f"{where} obstacle {j} (clearance {surface[j]:.3g} m < {clearance:g} m)",
                )
        if i:
            gaps = np.hypot(*(points[:i] - point).T)
            k = int(np.argmin(gaps))
            if gaps[k] < 2.0 * clearance or gaps[k] == 0.0:
                what = "coincident with" if gaps[k] == 0.0 else f"{gaps[k]:.3g} m from"
                raise ScenarioError(
                    source, key, f"{what} agent {k} (< 2 * clearance = {2 * clearance:g} m)"
                )


# ----------------------------------------------------------------------------- loading

_SECTIONS = (
    "arena",
    "obstacles",
    "agents",
    "target",
    "sensing",
    "planner",
    "controller",
    "physics",
    "disturbances",
)


def _syntax_error(source: str, error: tomllib.TOMLDecodeError) -> ScenarioError:
    match = re.search(r"line (\d+)", str(error))
    where = f"line {match.group(1)}" if match else "<syntax>"
    return ScenarioError(source, where, f"TOML syntax error: {error}")


_OVERRIDE_KEYS = {
    "seed": "seed",
    "duration": "duration",
    "planner": "planner.name",
    "controller": "controller.name",
}


def _override(value: Any, kind: str) -> Any:
    """Validate one command-line override like a file value; errors name ``--{kind}``."""
    source, key = f"--{kind}", _OVERRIDE_KEYS[kind]
    table = _Table(source, "", {key: value})
    if kind == "seed":
        if isinstance(value, str) and value.strip().isdigit():
            table.data[key] = int(value)
        return _int(table, key, low=0)
    if kind == "duration":
        if isinstance(value, str):
            try:
                table.data[key] = float(value)
            except ValueError:
                raise ScenarioError(source, key, f"expected a number, got {value!r}") from None
        return _float(table, key, low=0.0, low_open=True)
    choices = CONTROLLER_NAMES if kind == "controller" else ()
    return _str(table, key, choices=choices)


def _build(text: str, source: str, overrides: dict[str, Any]) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise _syntax_error(source, error) from None
    root = _Table(source, "", data)
    name = _str(root, "name")
    duration = _float(root, "duration", low=0.0, low_open=True)
    seed = _int(root, "seed", low=0)
    arena = _arena(root.sub("arena", required=True))
    obstacles = _obstacles(root.sub("obstacles"), arena)
    agents = _agents(root.sub("agents", required=True), arena)
    target = _target(root.sub("target", required=True), arena)
    sensing = _sensing(root.sub("sensing"))
    planner = _planner(root.sub("planner"))
    controller = _controller(root.sub("controller"))
    physics = _physics(root.sub("physics"))
    disturbances = _disturbances(root.sub("disturbances"))
    root.finish()
    if "seed" in overrides:
        seed = _override(overrides["seed"], "seed")
    if "duration" in overrides:
        duration = _override(overrides["duration"], "duration")
    if "planner" in overrides:
        planner = PlannerConfig(
            _override(overrides["planner"], "planner"), planner.rate, planner.gain
        )
    if "controller" in overrides:
        name_ = _override(overrides["controller"], "controller")
        controller = ControllerConfig(name_, controller.rate, controller.horizon, controller.dt)
    rates = {
        "sensing.rate": sensing.rate,
        "planner.rate": planner.rate,
        "controller.rate": controller.rate,
        "physics.record_rate": physics.record_rate,
    }
    _check_rates(source, physics, rates)
    circles = np.asarray(obstacles.circles, dtype=float).reshape(-1, 3)
    _check_explicit_agents(source, agents, arena, circles)
    scenario = Scenario(
        name,
        duration,
        seed,
        arena,
        obstacles,
        agents,
        target,
        sensing,
        planner,
        controller,
        physics,
        disturbances,
        text=text,
        source=source,
    )
    scenario.layout()  # realize now: an impossible layout is an error of the file, not of a run
    return scenario


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Validate scenario TOML text.

    Parameters
    ----------
    text : str
        TOML text following the schema of ``scenarios/README.md``.
    source : str
        Name reported in errors (a path, or ``"<string>"``).

    Returns
    -------
    Scenario
        Frozen and validated; its layout is realized once here (and cached).

    Raises
    ------
    oavc.errors.ScenarioError
        On syntax errors, unknown keys, wrong types, non-finite or impossible values, rates that
        do not divide the physics rate, and layouts that violate the clearance rules.
    """
    if not isinstance(text, str):
        raise ScenarioError(source, "<file>", f"expected TOML text, got {type(text).__name__}")
    return _build(text, str(source), {})


def load_scenario(
    path: str | Path,
    *,
    seed: int | None = None,
    duration: float | None = None,
    planner: str | None = None,
    controller: str | None = None,
) -> Scenario:
    """Load and validate a scenario file, applying command-line overrides.

    Parameters
    ----------
    path : str or Path
        The TOML file.
    seed, duration, planner, controller : optional
        Overrides of ``seed`` (int >= 0), ``duration`` (s, > 0), ``planner.name`` and
        ``controller.name``; validated like file values, errors name ``--seed`` etc.

    Returns
    -------
    Scenario
        With ``text`` the raw file text and ``source`` the path as given.

    Raises
    ------
    oavc.errors.ScenarioError
        ``(path, "<file>", "not found")`` for a missing file; otherwise as :func:`parse_scenario`.
    """
    source = str(path)
    file = Path(path)
    if not file.is_file():
        raise ScenarioError(source, "<file>", "not found" if not file.exists() else "not a file")
    try:
        text = file.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(source, "<file>", "not UTF-8 text") from None
    except OSError as error:
        raise ScenarioError(source, "<file>", f"cannot be read ({error.strerror})") from None
    given = {"seed": seed, "duration": duration, "planner": planner, "controller": controller}
    return _build(text, source, {k: v for k, v in given.items() if v is not None})


# ----------------------------------------------------------------------------- realization


def _random_obstacles(scenario: Scenario) -> np.ndarray:
    spec = scenario.obstacles.random
    if spec is None or spec.count == 0:
        return np.zeros((0, 3))
    rng = scenario_rng(scenario.seed, "obstacles")
    xmin, ymin, xmax, ymax = spec.region
    centres = rng.uniform((xmin, ymin), (xmax, ymax), size=(spec.count, 2))
    radii = rng.uniform(spec.radius[0], spec.radius[1], size=spec.count)
    return np.column_stack([centres, radii])


def _clear_of_obstacles(points: np.ndarray, obstacles: np.ndarray, clearance: float) -> np.ndarray:
    """Mask (k,) of points whose surface distance d - R to every obstacle is >= clearance."""
    keep = np.ones(len(points), dtype=bool)
    if len(obstacles) == 0:
        return keep
    chunk = max(1, 1_000_000 // len(obstacles))  # bound the (chunk, m) distance matrix
    for start in range(0, len(points), chunk):
        block = points[start : start + chunk]
        gaps = np.hypot(
            block[:, None, 0] - obstacles[None, :, 0], block[:, None, 1] - obstacles[None, :, 1]
        )
        keep[start : start + chunk] = np.all(gaps - obstacles[:, 2] >= clearance, axis=1)
    return keep


def _sample_starts(scenario: Scenario, obstacles: np.ndarray) -> np.ndarray:
    """Rejection-sample ``agents.count`` starts obeying the clearance rules (greedy, seeded)."""
    agents, (axmin, aymin, axmax, aymax) = scenario.agents, scenario.arena.bounds
    c = agents.clearance
    rxmin, rymin, rxmax, rymax = agents.start_region
    lo = (max(rxmin, axmin + c), max(rymin, aymin + c))
    hi = (min(rxmax, axmax - c), min(rymax, aymax - c))
    if lo[0] > hi[0] or lo[1] > hi[1]:
        raise ScenarioError(
            scenario.source, "agents.start_region", f"no point of it is {c:g} m inside the arena"
        )
    rng = scenario_rng(scenario.seed, "agents")
    accepted = np.empty((agents.count, 2))
    placed, drawn, batch = 0, 0, max(64, 4 * agents.count)
    while placed < agents.count and drawn < _MAX_START_CANDIDATES:
        candidates = rng.uniform(lo, hi, size=(batch, 2))
        drawn += batch
        candidates = candidates[_clear_of_obstacles(candidates, obstacles, c)]
        if placed and len(candidates):
            nearest, _ = cKDTree(accepted[:placed]).query(candidates, distance_upper_bound=2 * c)
            candidates = candidates[nearest >= 2 * c]
        first_new = placed
        for point in candidates:  # greedy among this batch's survivors
            fresh = accepted[first_new:placed]
            if len(fresh) and np.min(np.hypot(*(fresh - point).T)) < 2.0 * c:
                continue
            accepted[placed] = point
            placed += 1
            if placed == agents.count:
                break
    if placed < agents.count:
        raise ScenarioError(
            scenario.source,
            "agents.count",
            f"could place only {placed} of {agents.count} agents {c:g} m clear of obstacles and "
            f"the arena edge and {2 * c:g} m apart in {list(agents.start_region)} after {drawn} "
            "random candidates: use fewer agents, a larger start_region or a smaller clearance",
        )
    return accepted


def realize(scenario: Scenario) -> Layout:
    """Draw the random parts of a scenario deterministically from its seed.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario.

    Returns
    -------
    Layout
        ``obstacles`` (m, 3): explicit circles first, then the random ones (stream
        "obstacles"); ``agents`` (n, 2): explicit positions or rejection-sampled starts (stream
        "agents"); ``target`` (2,): explicit or uniform in the arena (stream "target_start").
        Arrays are read-only. Units m.

    Raises
    ------
    oavc.errors.ScenarioError
        When explicit positions violate the clearance rules against any obstacle (named by its
        row in ``obstacles``), or random starts cannot be placed.
    """
    circles = np.asarray(scenario.obstacles.circles, dtype=float).reshape(-1, 3)
    obstacles = np.vstack([circles, _random_obstacles(scenario)])
    if scenario.agents.positions is not None:
        _check_explicit_agents(scenario.source, scenario.agents, scenario.arena, obstacles)
        agents = np.asarray(scenario.agents.positions, dtype=float).reshape(-1, 2)
    else:
        agents = _sample_starts(scenario, obstacles)
    if scenario.target.position is not None:
        target = np.asarray(scenario.target.position, dtype=float)
    else:
        xmin, ymin, xmax, ymax = scenario.arena.bounds
        target = scenario_rng(scenario.seed, "target_start").uniform((xmin, ymin), (xmax, ymax))
    for array in (obstacles, agents, target):
        array.setflags(write=False)
    return Layout(obstacles=obstacles, agents=agents, target=target)
