"""Scenario schema: bundled files, layouts, determinism, and clean rejection of bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.errors import ScenarioError
from oavc.paths import scenarios_dir
from oavc.scenario import load_scenario, parse_scenario, vary
from oavc.seeding import STREAMS, scenario_rng

BASE = """
name = "t"
duration = 10.0
seed = 1
[arena]
bounds = [0.0, 0.0, 10.0, 10.0]
[obstacles]
circles = [[5.0, 5.0, 1.0]]
random = { count = 5, radius = [0.2, 0.4] }
[agents]
count = 4
[target]
behavior = "static"
"""

EXPLICIT = """
name = "t"
duration = 10.0
seed = 1
[arena]
bounds = [0.0, 0.0, 10.0, 10.0]
[obstacles]
circles = [[5.0, 5.0, 1.0], [8.0, 8.0, 0.5]]
[agents]
positions = [[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]
[target]
position = [9.0, 1.0]
"""

BUNDLED = sorted(scenarios_dir().glob("*.toml"))


def surface_clearances(layout):
    """Least (d - R) of every agent to every obstacle, shape (n,)."""
    obstacles = layout.obstacles
    if len(obstacles) == 0:
        return np.full(len(layout.agents), np.inf)
    gaps = np.linalg.norm(layout.agents[:, None] - obstacles[None, :, :2], axis=2)
    return (gaps - obstacles[:, 2]).min(axis=1)


def assert_layout_clear(scenario):
    layout = scenario.layout()
    c = scenario.agents.clearance
    xmin, ymin, xmax, ymax = scenario.arena.bounds
    agents = layout.agents
    assert agents.shape == (scenario.n_agents, 2)
    assert np.all(surface_clearances(layout) >= c - 1e-12)
    assert np.all(agents >= np.array([xmin, ymin]) + c - 1e-12)
    assert np.all(agents <= np.array([xmax, ymax]) - c + 1e-12)
    pair = np.linalg.norm(agents[:, None] - agents[None], axis=2) + np.eye(len(agents)) * 1e9
    assert pair.min() >= 2 * c - 1e-12
    assert xmin <= layout.target[0] <= xmax and ymin <= layout.target[1] <= ymax


def test_bundled_scenarios_exist():
    names = {path.stem for path in BUNDLED}
    assert {"paper_moving_target", "paper_barricade", "static_target", "dense_forest"} <= names


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_scenario_loads_and_realizes_clear(path):
    scenario = load_scenario(path)
    assert scenario.text == path.read_text()
    assert scenario.source == str(path)
    assert_layout_clear(scenario)


def test_paper_counts():
    moving = load_scenario(scenarios_dir() / "paper_moving_target.toml")
    assert moving.layout().agents.shape == (10, 2)
    assert moving.layout().obstacles.shape == (30, 3)
    assert moving.target.behavior == "evade"
    barricade = load_scenario(scenarios_dir() / "paper_barricade.toml")
    assert barricade.layout().agents.shape == (7, 2)
    assert barricade.layout().obstacles.shape == (43, 3)


def test_barricade_wall_has_no_gap_a_drone_fits_through():
    scenario = load_scenario(scenarios_dir() / "paper_barricade.toml")
    obstacles = scenario.layout().obstacles
    wall = obstacles[np.isclose(obstacles[:, 1], 5.0)]
    wall = wall[np.argsort(wall[:, 0])]
    xmin, _, xmax, _ = scenario.arena.bounds
    assert wall[0, 0] - wall[0, 2] <= xmin and wall[-1, 0] + wall[-1, 2] >= xmax
    spacing = np.diff(wall[:, 0])
    radius = np.minimum(wall[:-1, 2], wall[1:, 2])
    # half-height of the overlap lens of equal neighbours: the wall's thinnest part
    lens_half_height = np.sqrt(np.maximum(radius**2 - (spacing / 2) ** 2, 0.0))
    assert np.all(lens_half_height > 0.07)
    agents_y = scenario.layout().agents[:, 1]
    assert np.all(agents_y < 5.0) and scenario.layout().target[1] > 5.0


def test_layout_is_deterministic_and_seeded():
    a, b = parse_scenario(BASE).layout(), parse_scenario(BASE).layout()
    for x, y in [(a.obstacles, b.obstacles), (a.agents, b.agents), (a.target, b.target)]:
        np.testing.assert_array_equal(x, y)
    other = parse_scenario(BASE.replace("seed = 1", "seed = 2")).layout()
    assert not np.allclose(a.obstacles, other.obstacles)
    assert not np.allclose(a.agents, other.agents)


def test_streams_are_independent():
    base = parse_scenario(BASE).layout()
    more_agents = parse_scenario(BASE.replace("count = 4", "count = 6")).layout()
    np.testing.assert_array_equal(base.obstacles, more_agents.obstacles)
    np.testing.assert_array_equal(base.target, more_agents.target)
    np.testing.assert_array_equal(base.agents, more_agents.agents[:4])


def test_scenario_rng_matches_seedsequence_spawn():
    children = np.random.SeedSequence(42).spawn(len(STREAMS))
    for name, index in STREAMS.items():
        expected = np.random.default_rng(children[index]).random(3)
        np.testing.assert_array_equal(scenario_rng(42, name).random(3), expected)
    assert scenario_rng(42, "sensing", 0).random() != scenario_rng(42, "sensing", 1).random()
    with pytest.raises(ValueError, match="unknown random stream"):
        scenario_rng(1, "sensnig")
    with pytest.raises(ValueError):
        scenario_rng(-1, "sensing")


def test_layout_arrays_read_only_and_random_target_in_arena():
    layout = parse_scenario(BASE).layout()
    with pytest.raises(ValueError):
        layout.agents[0, 0] = 0.0
    assert layout.obstacles.shape == (6, 3)
    np.testing.assert_array_equal(layout.obstacles[0], [5.0, 5.0, 1.0])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32), count=st.integers(1, 25))
def test_random_starts_obey_clearance(seed, count):
    text = BASE.replace("seed = 1", f"seed = {seed}").replace("count = 4", f"count = {count}")
    text = text.replace("count = 5,", "count = 25,")
    assert_layout_clear(parse_scenario(text))


def test_defaults():
    scenario = parse_scenario(BASE)
    assert scenario.sensing.mode == "shared" and scenario.sensing.range is None
    assert scenario.physics.timestep == 0.002 and scenario.physics.tracking_margin is None
    assert scenario.controller.name == "mpc" and scenario.controller.options == {}
    assert scenario.planner.name == "oavc" and scenario.planner.options == {}
    assert scenario.agents.clearance == 0.25 and scenario.agents.start_region == (0, 0, 10, 10)
    assert scenario.disturbances.wind is None and scenario.disturbances.thrust_noise is None
    assert scenario.obstacles.random.region == (0, 0, 10, 10)
    assert scenario.arena.altitude == 1.0 and scenario.arena.centre == (5.0, 5.0)


def test_no_obstacles_is_valid():
    text = BASE.replace("circles = [[5.0, 5.0, 1.0]]\n", "").replace(
        "random = { count = 5, radius = [0.2, 0.4] }\n", ""
    )
    assert parse_scenario(text).layout().obstacles.shape == (0, 3)


def test_explicit_positions_kept():
    layout = parse_scenario(EXPLICIT).layout()
    np.testing.assert_array_equal(layout.agents, [[1, 1], [2, 1], [3, 1]])
    np.testing.assert_array_equal(layout.target, [9.0, 1.0])


def replace_line(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BAD_CASES = [
    # (base, old, new, expected key, expected message part)
    (BASE, 'name = "t"', 'name = "t"\ncolour = 3', "colour", "unknown key"),
    (BASE, "[agents]", "[agents]\nspeed = 1.0", "agents.speed", "unknown key"),
    (BASE, "radius = [0.2, 0.4]", "radius = [0.2, 0.4], size = 1", "obstacles.random.size", ""),
    (BASE, 'behavior = "static"', 'behavior = "static"\n[wind]\nx = 1', "wind", "unknown"),
    (BASE, "duration = 10.0", 'duration = "10"', "duration", "expected a number"),
    (BASE, "duration = 10.0", "duration = nan", "duration", "finite"),
    (BASE, "duration = 10.0", "duration = inf", "duration", "finite"),
    (BASE, "duration = 10.0", "duration = -1.0", "duration", "> 0"),
    (BASE, "seed = 1", "seed = true", "seed", "expected an integer"),
    (BASE, "seed = 1", "seed = 1.0", "seed", "expected an integer"),
    (BASE, "seed = 1", "seed = -3", "seed", ">= 0"),
    (BASE, "seed = 1\n", "", "seed", "required"),
    (BASE, "count = 4", "count = true", "agents.count", "expected an integer"),
    (BASE, "count = 4", "count = 0", "agents.count", ">= 1"),
    (BASE, "bounds = [0.0, 0.0, 10.0, 10.0]", "bounds = [0, 0, -1, 10]", "arena.bounds", "xmax"),
    (BASE, "bounds = [0.0, 0.0, 10.0, 10.0]", "bounds = [0, 0, 10]", "arena.bounds", "4 numbers"),
    (BASE, "[0.2, 0.4]", "[0.4, 0.2]", "obstacles.random.radius", "lo <= hi"),
    (BASE, "[[5.0, 5.0, 1.0]]", "[[5.0, 5.0, -1.0]]", "obstacles.circles[0]", "radius"),
    (BASE, "[[5.0, 5.0, 1.0]]", "[[5.0, 5.0, inf]]", "obstacles.circles[0][2]", "finite"),
    (BASE, '"static"', '"flee"', "target.behavior", "must be one of"),
    (BASE, '"static"', '"waypoints"', "target.waypoints", "required"),
    (BASE, "[target]", "[target]\nposition = [11.0, 1.0]", "target.position", "outside"),
    (BASE, "[target]", "[target]\nloop = 1", "target.loop", "boolean"),
    (BASE, "[target]", "[sensing]\nrate = 30.0\n[target]", "sensing.rate", "integer divisor"),
    (BASE, "[target]", "[planner]\nrate = 0.3\n[target]", "planner.rate", "500 Hz"),
    (BASE, "[target]", "[physics]\nrecord_rate = 7.0\n[target]", "physics.record_rate", ""),
    (BASE, "[target]", "[controller]\nrate = 1000.0\n[target]", "controller.rate", ""),
    (BASE, "[target]", '[controller]\nname = "pid"\n[target]', "controller.name", "mpc"),
    (BASE, "[target]", '[sensing]\nmode = "gossip"\n[target]', "sensing.mode", "shared"),
    (BASE, "[target]", "[sensing]\nrange = 0.0\n[target]", "sensing.range", "> 0"),
    # strict types: no string or boolean stands in for a number, no scalar for a list
    (BASE, "count = 4", 'count = "4"', "agents.count", "expected an integer, got str '4'"),
    (BASE, "count = 4", "count = 4.0", "agents.count", "expected an integer"),
    (BASE, "[arena]", "[arena]\naltitude = true", "arena.altitude", "expected a number, got bool"),
    (BASE, "[0.0, 0.0, 10.0, 10.0]", '[0.0, 0.0, "10", 10.0]', "arena.bounds[2]", "a number"),
    (BASE, 'name = "t"', 'name = ""', "name", "non-empty string"),
    (BASE, 'name = "t"', "name = 3", "name", "non-empty string"),
    (BASE, "[[5.0, 5.0, 1.0]]", "3", "obstacles.circles", "expected a list of [x, y, r] lists"),
    (BASE, "[0.2, 0.4] }", "[0.2, 0.4], region = [0, 0, 1] }", "obstacles.random.region", "4"),
    (
        BASE,
        "[target]",
        "[target]\nwaypoints = [[1.0, 1.0], [1.0, 11.0]]",
        "target.waypoints[1]",
        "outside",
    ),
    (BASE, "[target]", "arena = 1\n[target]", "agents.arena", "unknown key"),
    (BASE, "count = 4", "count = 4\npositions = [[1.0, 1.0]]", "agents.positions", "exactly one"),
    (BASE, "count = 4", "count = 1500", "agents.count", "could place only"),
    (BASE, "count = 4", "count = 5000", "agents.count", "5000: at most 2000 agents (set-up"),
    (BASE, "count = 4", "count = 2\nstart_region = [-5, -5, 0.1, 0.1]", "agents.start_region", ""),
    (EXPLICIT, "[3.0, 1.0]]", "[5.2, 5.3]]", "agents.positions[2]", "inside obstacle 0"),
    (EXPLICIT, "[3.0, 1.0]]", "[6.1, 5.0]]", "agents.positions[2]", "too close to obstacle 0"),
    (EXPLICIT, "[3.0, 1.0]]", "[8.0, 7.3]]", "agents.positions[2]", "obstacle 1"),
    (EXPLICIT, "[3.0, 1.0]]", "[2.0, 1.0]]", "agents.positions[2]", "coincident with agent 1"),
    (EXPLICIT, "[3.0, 1.0]]", "[2.3, 1.0]]", "agents.positions[2]", "from agent 1"),
    (EXPLICIT, "[3.0, 1.0]]", "[12.0, 1.0]]", "agents.positions[2]", "outside the arena"),
    (EXPLICIT, "[3.0, 1.0]]", "[3.0, 0.1]]", "agents.positions[2]", "arena edge"),
    (EXPLICIT, "[3.0, 1.0]]", "[3.0]]", "agents.positions[2]", "2 numbers"),
    (EXPLICIT, "[[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]", "[]", "agents.positions", "at least one"),
]


# Tables added before [target]: (TOML, expected key, expected message part).
SECTION_CASES = [
    ("[disturbances]\nwind = [1.0]", "disturbances.wind", "table"),
    ("[disturbances]\nwind = 1", "disturbances.wind", "table"),
    ("[disturbances]\ngust_std = 0.5", "disturbances.gust_std", "unknown"),
    ("[disturbances.wind]\nvelocity = [1.0]", "disturbances.wind.velocity", "too few"),
    ("[disturbances.thrust_noise]\nstd = -0.1", "disturbances.thrust_noise.std", ">= 0"),
    ("[faults.nope]", "faults.nope", "unknown key"),
    # keys that moved into the plug-ins' own [*.options] (issue 9)
    ("[controller]\nhorizon = 20", "controller.horizon", "unknown key"),
    ("[controller]\ndt = 0.1", "controller.dt", "known keys here: name, options, rate"),
    ("[planner]\ngain = 1.0", "planner.gain", "unknown key"),
    ("[planner]\noptions = 1", "planner.options", "table"),
    ("[sensing]\nrate = 1e400", "sensing.rate", "finite"),
    ("[physics]\ntimestep = 0.0", "physics.timestep", ">= 1e-05"),
]
BAD_CASES += [
    (BASE, "[target]", f"{toml}\n[target]", key, part) for toml, key, part in SECTION_CASES
]


@pytest.mark.parametrize(("base", "old", "new", "key", "part"), BAD_CASES)
def test_bad_values_rejected_with_key(base, old, new, key, part):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(replace_line(base, old, new), "bad.toml")
    assert info.value.source == "bad.toml"
    assert info.value.field == key
    assert part in info.value.message


def test_explicit_position_inside_random_obstacle_rejected():
    text = replace_line(
        EXPLICIT, "[obstacles]", "[obstacles]\nrandom = { count = 400, radius = [0.4, 0.5] }"
    )
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text)
    assert info.value.field.startswith("agents.positions[")
    assert "obstacle" in info.value.message


def test_syntax_error_names_line():
    with pytest.raises(ScenarioError) as info:
        parse_scenario(BASE.replace("seed = 1", "seed = = 1"), "x.toml")
    assert info.value.field == "line 4"
    assert "syntax" in info.value.message


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert (info.value.source, info.value.field, info.value.message) == (
        str(missing),
        "<file>",
        "not found",
    )


def test_non_utf8_file(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(b'name = "\xff\xfe"\n')
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(path)


def test_overrides_apply_and_validate(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE)
    scenario = load_scenario(path, seed=9, duration=3.5, planner="bvc", controller="direct")
    assert (scenario.seed, scenario.duration) == (9, 3.5)
    assert (scenario.planner.name, scenario.controller.name) == ("bvc", "direct")
    np.testing.assert_array_equal(
        scenario.layout().agents,
        parse_scenario(BASE.replace("seed = 1", "seed = 9")).layout().agents,
    )
    for kwargs, source in [
        ({"seed": -1}, "--seed"),
        ({"seed": True}, "--seed"),
        ({"duration": 0.0}, "--duration"),
        ({"duration": math.nan}, "--duration"),
        ({"controller": "pid"}, "--controller"),
        ({"planner": ""}, "--planner"),
    ]:
        with pytest.raises(ScenarioError) as info:
            load_scenario(path, **kwargs)
        assert info.value.source == source
        assert info.value.field == {"--seed": "seed", "--duration": "duration"}.get(
            source, source[2:] + ".name"
        )


TOML_VALUES = st.one_of(
    st.integers(-(2**63), 2**63 - 1).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda v: (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    ),
    st.sampled_from(["true", "false", '"x"', '""', "[]", "[1, 2]", "[[1, 2, 3]]", "{}", "{a = 1}"]),
    st.sampled_from(["[0, 0, 1, 1]", "[[0.5, 0.5]]", "[-1e308, 0, 1e308, 1]", "0", "1e-300"]),
)
KEYS = [
    ("name = ", 'name = "t"'),
    ("duration = ", "duration = 10.0"),
    ("seed = ", "seed = 1"),
    ("bounds = ", "bounds = [0.0, 0.0, 10.0, 10.0]"),
    ("circles = ", "circles = [[5.0, 5.0, 1.0]]"),
    ("count = ", "count = 4"),
    ("behavior = ", 'behavior = "static"'),
    ("random = ", "random = { count = 5, radius = [0.2, 0.4] }"),
]


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(KEYS), value=TOML_VALUES)
def test_hostile_values_fail_cleanly(key, value):
    prefix, line = key
    text = BASE.replace(line, prefix + value)
    try:
        scenario = parse_scenario(text)
    except ScenarioError:
        return
    assert_layout_clear(scenario)


def test_explicit_starts_exactly_at_the_clearance_are_accepted():
    # edge, neighbour (2 c), obstacle 0's surface: 0.25 m, but hypot - R rounds to 0.2499999999999998
    exact = "[[0.25, 1.0], [0.75, 1.0], [3.752249325080995, 4.925044991900695]]"
    text = EXPLICIT.replace("[[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]", exact)
    assert parse_scenario(text).layout().agents.shape == (3, 2)
    short = text.replace("[0.25, 1.0]", "[0.249, 1.0]")
    with pytest.raises(ScenarioError) as error:
        parse_scenario(short)
    assert "0.249 m from the arena edge (< clearance 0.25 m)" in str(error.value)
    near = text.replace("[0.75, 1.0]", "[0.7495, 1.0]")
    with pytest.raises(
        ScenarioError, match=r"0\.4995 m from agent 0 \(< 2 \* clearance = 0\.5 m\)"
    ):
        parse_scenario(near)


def test_a_variant_keeps_what_the_scenario_was_loaded_with():
    base = load_scenario(scenarios_dir() / "paper_moving_target.toml", seed=3, duration=5.0)
    direct = load_scenario(scenarios_dir() / "paper_moving_target.toml", controller="direct")
    variant = vary(base, {"planner.rate": 10.0})
    assert (variant.seed, variant.duration, variant.planner.rate) == (3, 5.0, 10.0)
    assert variant.controller.options == base.controller.options
    assert vary(direct, {}).controller.name == "direct" and not vary(direct, {}).controller.options
    with pytest.raises(ScenarioError, match="planner.rate"):
        vary(base, {"planner.rate": 7.0})


TIMING_CASES = [
    # (old, new, key, message part): degenerate timing is bad input, never a crash
    ("duration = 10.0", "duration = 0.001", "duration", "shorter than one physics step"),
    ("duration = 10.0", "duration = 1e300", "duration", "<= 86400"),
    ("[target]", "[sensing]\nrate = 1e-310\n[target]", "sensing.rate", "slower than one tick"),
    ("[target]", "[sensing]\nrate = 5e-324\n[target]", "sensing.rate", "slower than one tick"),
    ("[target]", "[planner]\nrate = 1e-300\n[target]", "planner.rate", "slower than one tick"),
    ("[target]", "[physics]\ntimestep = 1e-9\n[target]", "physics.timestep", ">= 1e-05"),
    ("[target]", "[physics]\ntimestep = 0.05\n[target]", "physics.timestep", "<= 0.01"),
]


@pytest.mark.parametrize(("old", "new", "key", "part"), TIMING_CASES)
def test_degenerate_timing_is_bad_input(old, new, key, part):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(replace_line(BASE, old, new), "bad.toml")
    assert (info.value.source, info.value.field) == ("bad.toml", key)
    assert part in info.value.message


def test_duration_override_shorter_than_a_step_names_the_option(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE)
    assert load_scenario(path, duration=0.002).duration == 0.002  # one step is a run
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, duration=0.001)
    assert (info.value.source, info.value.field) == ("--duration", "duration")
    assert "shorter than one physics step" in info.value.message
    with pytest.raises(ScenarioError, match="86400"):
        load_scenario(path, duration=1e300)
    path.write_text(replace_line(BASE, "[target]", "[physics]\ntimestep = 1e-5\n[target]"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, duration=3600.0)  # 3.6e8 steps of 10 us
    assert (info.value.source, info.value.field) == ("--duration", "duration")
    assert "3.6e+08 physics steps (at most 5e+07)" in info.value.message


CROWDED = """
name = "crowded"
duration = 1.0
seed = {seed}
[arena]
bounds = [0.0, 0.0, 6.0, 6.0]
[obstacles]
random = {{ count = 12, radius = [0.2, 0.5] }}
[agents]
count = 12
clearance = 0.05
[target]
behavior = "static"
"""


@pytest.mark.parametrize("seed", range(4))
def test_random_starts_keep_the_safety_margin_whatever_the_clearance(seed):
    """A start clearance below r_s: the run draws its starts at r_s, so every seed starts.

    At clearance 0.05 m every one of these seeds put some agent within r_s (0.19 m by default)
    of an obstacle or a neighbour, so whether the run started depended on the seed.
    """
    from oavc.loop import prepare

    scenario = parse_scenario(CROWDED.format(seed=seed))
    simulation = prepare(scenario)  # raises ScenarioError if an agent has no free cell
    r_s = simulation.margins.total
    assert r_s > scenario.agents.clearance
    layout = simulation.layout
    assert np.all(surface_clearances(layout) >= r_s)
    pair = np.linalg.norm(layout.agents[:, None] - layout.agents[None], axis=2)
    assert (pair + np.eye(len(pair)) * 1e9).min() >= 2 * r_s
    # the obstacles and the target are the file's; only the starts moved
    np.testing.assert_array_equal(layout.obstacles, scenario.layout().obstacles)
    np.testing.assert_array_equal(layout.target, scenario.layout().target)
    assert scenario.layout(clearance=r_s) is scenario.layout(clearance=r_s)  # cached


def test_a_clearance_above_the_margin_leaves_the_file_layout():
    scenario = parse_scenario(BASE)
    assert scenario.layout(clearance=0.1) is scenario.layout()
    explicit = parse_scenario(EXPLICIT)
    assert explicit.layout(clearance=0.4) is explicit.layout()  # explicit starts: _check_starts


def test_starts_impossible_at_the_safety_margin_are_bad_input_naming_it():
    from oavc.loop import prepare

    scenario = parse_scenario(CROWDED.format(seed=0).replace("count = 12\n", "count = 150\n"))
    assert scenario.layout().agents.shape == (150, 2)  # fine at the file's 0.05 m
    with pytest.raises(ScenarioError) as info:
        prepare(scenario)
    assert info.value.field == "agents.count"
    assert "could place only" in info.value.message
    assert "the run's safety margin r_s, above agents.clearance = 0.05 m" in info.value.message
