"""Obstacle families: the geometry each one promises, and how scenarios use them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oavc import families
from oavc.errors import ScenarioError
from oavc.families import FamilyError, corridor, forest, ring, wall
from oavc.scenario import parse_scenario

TOL = 1e-9


def _frame(start, end, points):
    """(along, across) coordinates of ``points`` in the frame of the segment start-end."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    u = (b - a) / np.hypot(*(b - a))
    rel = np.asarray(points, float) - a
    return rel @ u, rel @ np.array([-u[1], u[0]])


# ----------------------------------------------------------------------------- walls


@st.composite
def walls(draw):
    radius = draw(st.floats(0.05, 1.0))
    spacing = draw(st.floats(0.05, 1.95)) * radius
    gaps = draw(st.integers(0, 4))
    width = draw(st.floats(0.1, 3.0))
    # room: evenly spaced gaps, L / (k + 1) apart, each taking w + 2 R between cylinder centres
    least = (gaps + 1) * (width + 2 * radius) + 0.01
    length = least * draw(st.floats(1.0, 4.0)) + draw(st.floats(0.0, 5.0))
    angle = draw(st.floats(0.0, 2 * math.pi))
    start = np.array([draw(st.floats(-50, 50)), draw(st.floats(-50, 50))])
    end = start + length * np.array([math.cos(angle), math.sin(angle)])
    return start, end, radius, spacing, gaps, width


@settings(max_examples=200, deadline=None)
@given(walls())
def test_a_walls_gaps_are_w_wide_and_it_is_closed_elsewhere(case):
    start, end, radius, spacing, gaps, width = case
    rows = wall(start, end, radius, spacing, gaps, width if gaps else None)
    length = float(np.hypot(*(end - start)))
    along, across = _frame(start, end, rows[:, :2])
    assert np.all(rows[:, 2] == radius)
    assert np.allclose(across, 0.0, atol=1e-9 * max(1.0, length))  # on the centre line
    assert along[0] == pytest.approx(0.0, abs=1e-9) and along[-1] == pytest.approx(length)
    assert np.all(np.diff(along) > 0)
    step = np.diff(along)
    holes = np.flatnonzero(step >= 2 * radius)  # neighbours that do not overlap
    assert len(holes) == gaps
    assert np.all(np.delete(step, holes) <= spacing + TOL)  # overlapping everywhere else
    centres = (np.arange(1, gaps + 1) / (gaps + 1)) * length
    for hole, g in zip(holes, centres, strict=True):
        # the strip across the wall, w wide at the gap centre, is free of every cylinder ...
        assert np.min(np.abs(along - g) - radius) >= width / 2 - TOL * max(1.0, length)
        # ... and no wider: the flanking surfaces are exactly w apart
        assert step[hole] - 2 * radius == pytest.approx(width, abs=1e-9 * max(1.0, length))
        assert (along[hole] + along[hole + 1]) / 2 == pytest.approx(g)


def test_wall_gaps_at_stated_fractions():
    rows = wall((0, 0), (10, 0), 0.25, 0.2, gaps=2, gap_width=1.0, gap_at=(0.2, 0.7))
    x = rows[:, 0]
    for g in (2.0, 7.0):
        left, right = x[x < g].max(), x[x > g].min()
        assert (left, right) == (pytest.approx(g - 0.75), pytest.approx(g + 0.75))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"gaps": 2, "gap_width": 4.0}, "gap_width"),  # 2 x (4 + 0.5) > 10 - room
        ({"gaps": 1, "gap_width": 1.0, "gap_at": (0.05,)}, "gap_width"),  # past the start
        ({"gaps": 1}, "gap_width"),
        ({"gaps": 2, "gap_width": 1.0, "gap_at": (0.6, 0.3)}, "gap_at"),
        ({"gaps": 1, "gap_width": 1.0, "gap_at": (0.5, 0.6)}, "gap_at"),
        ({"spacing": 0.5}, "spacing"),  # = 2 R: neighbours only touch
        ({"spacing": 1e-7}, "spacing"),  # 1e8 cylinders
    ],
)
def test_walls_that_cannot_be_built_name_the_key(kwargs, key):
    with pytest.raises(FamilyError) as info:
        wall((0, 0), (10, 0), 0.25, **kwargs)
    assert info.value.key == key


def test_a_wall_needs_a_length():
    with pytest.raises(FamilyError) as info:
        wall((1, 1), (1, 1), 0.3)
    assert info.value.key == "end"


# ----------------------------------------------------------------------------- corridors


@settings(max_examples=100, deadline=None)
@given(walls(), st.floats(0.1, 2.0))
def test_a_corridor_is_w_wide_at_its_narrowest_and_walled_along_its_length(case, width):
    start, end, radius, spacing, _, _ = case
    rows = corridor(start, end, width, radius, spacing)
    length = float(np.hypot(*(end - start)))
    along, across = _frame(start, end, rows[:, :2])
    free = np.abs(across) - rows[:, 2]  # each cylinder's inner surface from the centre line
    assert np.all(free >= width / 2 - TOL * max(1.0, length))
    assert np.allclose(free, width / 2, atol=1e-9 * max(1.0, length))  # at the centres: w
    for side in (across > 0, across < 0):
        t = np.sort(along[side])
        assert t[0] == pytest.approx(0, abs=1e-9) and t[-1] == pytest.approx(length)
        assert np.all(np.diff(t) <= spacing + TOL)  # gapless: neighbours overlap
    assert np.count_nonzero(across > 0) == np.count_nonzero(across < 0)


# ----------------------------------------------------------------------------- rings


@settings(max_examples=150, deadline=None)
@given(
    st.floats(0.5, 10.0),
    st.floats(0.05, 0.5),
    st.floats(0.1, 1.9),
    st.integers(0, 5),
    st.floats(0.1, 2.0),
)
def test_a_rings_gaps_are_w_wide_and_it_is_closed_elsewhere(rho, radius, ratio, gaps, width):
    assume(gaps * 2 * math.asin(min(1.0, (width / 2 + radius) / rho)) < 2 * math.pi - 0.1)
    assume(width / 2 + radius < rho)
    centre = np.array([3.0, -2.0])
    rows = ring(centre, rho, radius, ratio * radius, gaps, width if gaps else None)
    offset = rows[:, :2] - centre
    assert np.allclose(np.hypot(*offset.T), rho)
    angles = np.arctan2(offset[:, 1], offset[:, 0]) % (2 * math.pi)
    order = np.argsort(angles)
    points = rows[order, :2]
    chords = np.hypot(*(np.roll(points, -1, axis=0) - points).T)  # neighbour to neighbour
    holes = np.flatnonzero(chords >= 2 * radius)
    assert len(holes) == gaps
    assert np.all(np.delete(chords, holes) <= ratio * radius + TOL)
    for hole in holes:
        a, b = points[hole], points[(hole + 1) % len(points)]
        assert chords[hole] - 2 * radius == pytest.approx(width, abs=1e-9)  # surfaces w apart
        middle = (a + b) / 2  # a disc of diameter w there is free of every cylinder
        assert np.min(np.hypot(*(rows[:, :2] - middle).T) - radius) >= width / 2 - TOL


def test_ring_gaps_that_do_not_fit_name_the_key():
    with pytest.raises(FamilyError) as info:
        ring((0, 0), 1.0, 0.2, gaps=1, gap_width=2.0)
    assert info.value.key == "gap_width"
    with pytest.raises(FamilyError) as info:
        ring((0, 0), 1.0, 0.2, gaps=4, gap_width=1.2)  # four gaps of 90+ degrees
    assert info.value.key == "gap_width"
    with pytest.raises(FamilyError) as info:
        ring((0, 0), 1.0, 0.2, spacing=0.4)
    assert info.value.key == "spacing"


# ----------------------------------------------------------------------------- forests


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32),
    coverage=st.floats(0.02, 0.35),
    lo=st.floats(0.1, 0.5),
    ratio=st.floats(1.0, 3.0),
    gap=st.floats(0.0, 0.2),
)
def test_a_forest_covers_the_stated_share_with_its_gaps(seed, coverage, lo, ratio, gap):
    # well below jamming: the trunks grown by half the gap cover at most 40 % (jam: ~55 %)
    assume(coverage * ((lo + gap / 2) / lo) ** 2 <= 0.4)
    region = (-2.0, 1.0, 10.0, 9.0)
    hi = lo * ratio
    rows = forest(np.random.default_rng(seed), region, coverage, (lo, hi), gap)
    area = 12.0 * 8.0
    covered = np.sum(np.pi * rows[:, 2] ** 2) / area
    assert abs(covered - coverage) <= np.pi * lo**2 / 2 / area + 1e-12
    assert np.all((rows[:, 2] >= lo) & (rows[:, 2] <= hi))
    x, y, r = rows.T
    assert np.all((x - r >= -2.0) & (x + r <= 10.0) & (y - r >= 1.0) & (y + r <= 9.0))
    surface = np.hypot(x[:, None] - x, y[:, None] - y) - r[:, None] - r
    np.fill_diagonal(surface, np.inf)
    assert surface.min() >= gap - 1e-12


def test_a_forest_keeps_its_gap_from_earlier_obstacles_and_is_seeded():
    existing = wall((0, 5), (10, 5), 0.3, gaps=1, gap_width=1.0)
    rows = forest(np.random.default_rng(1), (0, 0, 10, 10), 0.3, (0.2, 0.5), 0.15, existing)
    surface = (
        np.hypot(*(rows[:, None, :2] - existing[None, :, :2]).transpose(2, 0, 1))
        - rows[:, None, 2]
        - existing[None, :, 2]
    )
    assert surface.min() >= 0.15 - 1e-12
    again = forest(np.random.default_rng(1), (0, 0, 10, 10), 0.3, (0.2, 0.5), 0.15, existing)
    np.testing.assert_array_equal(rows, again)
    other = forest(np.random.default_rng(2), (0, 0, 10, 10), 0.3, (0.2, 0.5), 0.15, existing)
    assert not np.array_equal(rows[:5], other[:5])


def test_a_forest_that_jams_is_an_error_on_coverage(monkeypatch):
    monkeypatch.setattr(families, "MAX_FOREST_CANDIDATES", 20_000)
    with pytest.raises(FamilyError) as info:
        forest(np.random.default_rng(0), (0, 0, 6, 6), 0.7, (0.2, 0.4), 0.1)
    assert info.value.key == "coverage" and "reached" in info.value.message
    with pytest.raises(FamilyError) as info:
        forest(np.random.default_rng(0), (0, 0, 1, 6), 0.2, (0.2, 0.6), 0.0)
    assert info.value.key == "radius"  # a 1.2 m trunk in a 1 m wide region


# ----------------------------------------------------------------------------- scenarios

SCENARIO = """
name = "families"
duration = 2.0
seed = {seed}
[arena]
bounds = [0.0, 0.0, 12.0, 12.0]
[[obstacles.walls]]
start = [0.0, 6.0]
end = [12.0, 6.0]
radius = 0.3
gaps = 2
gap_width = 1.0
[[obstacles.corridors]]
start = [9.0, 0.0]
end = [9.0, 5.0]
width = 0.8
radius = 0.2
[[obstacles.rings]]
centre = [3.0, 3.0]
radius = 1.5
cylinder_radius = 0.2
gaps = 2
gap_width = 0.8
[[obstacles.forests]]
coverage = 0.3
radius = [0.2, 0.5]
min_gap = 0.1
region = [0.0, 6.5, 12.0, 12.0]
[obstacles]
random = {{ count = 3, radius = [0.2, 0.3] }}
[agents]
count = {agents}
[target]
behavior = "evade"
"""


def _families_scenario(seed: int = 3, agents: int = 8, **swap: str):
    text = SCENARIO.format(seed=seed, agents=agents)
    for old, new in swap.items():
        assert old in text
        text = text.replace(old, new)
    return text


PLAIN = """
name = "plain"
duration = 2.0
seed = {seed}
[arena]
bounds = [0.0, 0.0, 12.0, 12.0]
[obstacles]
random = {{ count = 3, radius = [0.2, 0.3] }}
[agents]
count = 1
[target]
behavior = "evade"
"""


@pytest.mark.parametrize("seed", range(5))
def test_agents_and_target_start_in_free_space_among_families(seed):
    scenario = parse_scenario(_families_scenario(seed))
    layout = scenario.layout()
    rows = layout.obstacles
    expected = [
        wall((0, 6), (12, 6), 0.3, gaps=2, gap_width=1.0),
        corridor((9, 0), (9, 5), 0.8, 0.2),
        ring((3, 3), 1.5, 0.2, gaps=2, gap_width=0.8),
    ]
    structures = np.vstack(expected)
    np.testing.assert_array_equal(rows[: len(structures)], structures)
    trunks = rows[len(structures) : -3]
    assert abs(np.sum(np.pi * trunks[:, 2] ** 2) / (12 * 5.5) - 0.3) <= np.pi * 0.2**2 / 2 / 66
    surface = (
        np.hypot(*(layout.agents[:, None] - rows[None, :, :2]).transpose(2, 0, 1)) - rows[:, 2]
    )
    assert surface.min() >= scenario.agents.clearance
    target_surface = np.hypot(*(rows[:, :2] - layout.target).T) - rows[:, 2]
    assert target_surface.min() >= 0.0  # a random target start is outside every obstacle
    # the forest draws from its own sub-stream: the random pillars are as without families
    plain = parse_scenario(PLAIN.format(seed=seed)).layout()
    np.testing.assert_array_equal(rows[-3:], plain.obstacles)


@pytest.mark.parametrize(
    ("swap", "key", "part"),
    [
        ({"gap_width = 1.0": "gap_width = 7.0"}, "obstacles.walls[0].gap_width", "no room"),
        ({"gaps = 2\ngap_width = 1.0": "gaps = 2"}, "obstacles.walls[0].gap_width", "required"),
        (
            {"gaps = 2\ngap_width = 1.0": "gaps = 2\ngap_width = 1.0\ngap_at = [0.5]"},
            "obstacles.walls[0].gap_at",
            "needs 2 entries",
        ),
        ({"width = 0.8": "width = -0.8"}, "obstacles.corridors[0].width", "> 0"),
        (
            {"cylinder_radius = 0.2": "cylinder_radius = 1.2"},
            "obstacles.rings[0].gap_width",
            "< radius",
        ),
        ({"coverage = 0.3": "coverage = 1.3"}, "obstacles.forests[0].coverage", "< 1"),
        ({"min_gap = 0.1": "min_gap = 0.1\nsize = 2"}, "obstacles.forests[0].size", "unknown"),
    ],
)
def test_bad_families_name_the_key(swap, key, part):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_families_scenario(**swap), "f.toml")
    assert (info.value.source, info.value.field) == ("f.toml", key)
    assert part in info.value.message


def test_a_family_that_leaves_no_room_is_a_clear_error():
    crowded = _families_scenario(agents=400)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(crowded, "f.toml")
    assert info.value.field == "agents.count" and "could place only" in info.value.message
    cage = """
name = "cage"
duration = 1.0
seed = 0
[arena]
bounds = [0.0, 0.0, 2.0, 2.0]
[[obstacles.rings]]
centre = [1.0, 1.0]
radius = 1.0
cylinder_radius = 0.8
[agents]
count = 1
[target]
behavior = "static"
"""
    with pytest.raises(ScenarioError) as info:
        parse_scenario(cage, "cage.toml")
    assert info.value.field == "agents.count" and "could place only 0 of 1" in info.value.message
    explicit = cage.replace("count = 1", "positions = [[1.0, 1.0]]")
    with pytest.raises(ScenarioError) as info:
        parse_scenario(explicit, "cage.toml")
    assert info.value.field == "agents.positions[0]" and "obstacle" in info.value.message
