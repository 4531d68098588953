"""The compiled configuration cost gives the general path's H to the last bit.

The loop logs H every planner tick through :func:`oavc.density._compiled_configuration_cost`
(plain Voronoi rows, moments and cost in compiled passes). The reference is the general path,
:func:`oavc.density._general_configuration_cost` (:func:`oavc.geometry.cells` then
:func:`oavc.density.cell_costs`, the formulation H had before): both are fed the same inputs
and must return the same float, bit for bit. Where the compiled path declines (returns None),
configuration_cost must still give the general path's number or its error message.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oavc import density
from oavc.density import COV_REGULARIZATION, NEGLIGIBLE_SIGMAS, configuration_cost


def near_agents(positions, mean, cov):
    """The agents configuration_cost builds cells for (as it decides them)."""
    sigma = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0) + COV_REGULARIZATION)
    distance = np.hypot(*(positions - mean).T)
    return distance <= distance.min() + 2.0 * NEGLIGIBLE_SIGMAS * sigma


def both(positions, bounds, mean, cov):
    """(compiled, general) H; compiled is None where that path declines."""
    p = np.asarray(positions, dtype=float)
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    near = near_agents(p, mean, cov)
    compiled = density._compiled_configuration_cost(p, bounds, mean, cov, near)
    return compiled, density._general_configuration_cost(p, bounds, mean, cov, near)


def assert_same_bits(compiled, general):
    assert compiled is not None
    assert isinstance(compiled, float)
    assert compiled.hex() == general.hex()


def random_cov(rng, sigma):
    """A random covariance with largest standard deviation about ``sigma`` (m)."""
    angle = rng.uniform(0.0, np.pi)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    scales = sigma * np.array([1.0, rng.uniform(0.05, 1.0)])
    return rotation @ np.diag(scales**2) @ rotation.T


@pytest.mark.parametrize("n", [1, 2, 3, 6, 10, 17, 40])
@pytest.mark.parametrize("sigma", [0.005, 0.03, 0.3, 3.0, 30.0])
def test_random_worlds_give_the_general_paths_bits(n, sigma):
    """Random agents, a mean inside or outside the arena, sharp to wide densities: the near
    (closed-form) and far (scaled) cells, the 40-sigma skip and the batched pass."""
    rng = np.random.default_rng(n * 1000 + int(sigma * 1000))
    bounds = (-1.0, 0.5, 7.0, 6.5)
    paths = set()
    for _ in range(12):
        positions = rng.uniform((-1.0, 0.5), (7.0, 6.5), size=(n, 2))
        mean = rng.uniform((-3.0, -1.5), (9.0, 8.5))
        if rng.uniform() < 0.5:  # often right by an agent, as the loop's target
            mean = positions[rng.integers(n)] + rng.normal(size=2) * sigma
        cov = random_cov(rng, sigma)
        compiled, general = both(positions, bounds, mean, cov)
        assert_same_bits(compiled, general)
        near = near_agents(positions, mean, cov)
        paths.add(2 * near.sum() > n)
    if sigma >= 3.0:
        assert paths == {True}


def test_the_loops_recorded_kind_of_tick_takes_every_branch():
    """A sharp density (tracking) among 10 agents: far cells, some skipped by the 40-sigma rule
    (the listed-agents pass), and the batched pass when most are near."""
    rng = np.random.default_rng(5)
    bounds = (0.0, 0.0, 8.0, 8.0)
    skipped = batched = 0
    for _ in range(60):
        positions = rng.uniform(0.5, 7.5, size=(10, 2))
        mean = rng.uniform(1.0, 7.0, size=2)
        cov = random_cov(rng, rng.choice([0.02, 0.05, 0.5]))
        near = near_agents(positions, mean, cov)
        skipped += 2 * near.sum() <= 10
        batched += 2 * near.sum() > 10
        assert_same_bits(*both(positions, bounds, mean, cov))
    assert skipped and batched


def test_cells_the_first_pass_does_not_certify():
    """A crowded swarm with an agent at its edge: that cell is cut again with more candidates
    (several passes), as geometry does; the n = 100 scale scene's case."""
    rng = np.random.default_rng(11)
    bounds = (0.0, 0.0, 40.0, 40.0)
    for _ in range(5):
        swarm = rng.uniform(10.0, 20.0, size=(99, 2))
        edge = np.array([[35.0, rng.uniform(5.0, 35.0)]])
        positions = np.concatenate([swarm, edge])
        for mean in (edge[0] + 0.01, swarm[0]):
            assert_same_bits(*both(positions, bounds, mean, random_cov(rng, 0.01)))
        assert_same_bits(*both(positions, bounds, swarm.mean(axis=0), random_cov(rng, 30.0)))


@pytest.mark.parametrize("spacing", [1.0, 0.8, 0.7])
def test_grids_and_lines_with_tied_angles_and_cocircular_agents(spacing):
    """Formations: agents on a grid (four agents on one circle, bisectors parallel to the
    arena sides, equal offsets) and on one line."""
    bounds = (0.0, 0.0, 8.0, 8.0)
    xs = np.arange(1.0, 7.5, spacing)
    grid = np.stack(np.meshgrid(xs[:4], xs[:3]), axis=-1).reshape(-1, 2)
    line = np.stack([xs, np.full(len(xs), 4.0)], axis=1)
    compiled_count = 0
    for positions in (grid, line, grid + 0.5 * spacing):
        for mean in ((4.0, 4.0), positions[1], (1.0 + 0.5 * spacing, 1.0), (1.1, 1.3)):
            for cov in (np.eye(2) * 0.01, np.eye(2) * 4.0, [[1.0, 0.5], [0.5, 0.5]]):
                compiled, general = both(positions, bounds, mean, cov)
                if compiled is None:  # the mean on a cell edge: the general path's case
                    assert configuration_cost(positions, bounds, mean, cov).hex() == general.hex()
                else:
                    assert_same_bits(compiled, general)
                    compiled_count += 1
    assert compiled_count >= 18


def test_agents_on_the_arena_boundary():
    bounds = (0.0, 0.0, 4.0, 3.0)
    positions = np.array([[0.0, 1.0], [4.0, 3.0], [2.0, 0.0], [1.5, 1.5]])
    for mean in ((0.3, 1.2), (2.1, 1.4), (9.0, 9.0)):
        for sigma in (0.01, 1.0):
            assert_same_bits(*both(positions, bounds, mean, np.eye(2) * sigma**2))


def test_singular_and_far_densities():
    """A degenerate (regularized) covariance and a mean hundreds of sigma away."""
    rng = np.random.default_rng(2)
    bounds = (0.0, 0.0, 10.0, 10.0)
    positions = rng.uniform(0.0, 10.0, size=(12, 2))
    for cov in ([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 1e-4]], [[1e-6, 0.0], [0.0, 1.0]]):
        for mean in ((5.0, 5.0), (30.0, -20.0), positions[3]):
            assert_same_bits(*both(positions, bounds, mean, cov))


def test_the_mean_on_a_cell_boundary_is_left_to_the_general_path():
    """The mean on a Voronoi edge (a winding fraction) is the general path's case."""
    bounds = (0.0, 0.0, 4.0, 2.0)
    positions = np.array([[1.0, 1.0], [3.0, 1.0]])
    mean, cov = np.array([2.0, 1.0]), np.eye(2) * 0.5
    compiled, general = both(positions, bounds, mean, cov)
    assert compiled is None
    assert configuration_cost(positions, bounds, mean, cov).hex() == general.hex()


def test_configuration_cost_takes_the_compiled_path(monkeypatch):
    """The public function returns the compiled path's H without the general path."""
    rng = np.random.default_rng(4)
    positions = rng.uniform(0.0, 8.0, size=(10, 2))
    mean, cov = positions[2] + 0.1, np.eye(2) * 0.03**2
    expected = both(positions, (0, 0, 8, 8), mean, cov)[1]

    def refuse(*args):
        raise AssertionError("general path taken")

    monkeypatch.setattr(density, "_general_configuration_cost", refuse)
    assert configuration_cost(positions, (0, 0, 8, 8), mean, cov).hex() == expected.hex()


coordinate = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    points=st.lists(st.tuples(coordinate, coordinate), min_size=1, max_size=14),
    mean=st.tuples(st.floats(-80.0, 80.0), st.floats(-80.0, 80.0)),
    log_sigma=st.floats(-5.0, 3.0),
    ratio=st.floats(0.0, 1.0),
    angle=st.floats(0.0, 3.2),
    rounding=st.sampled_from([None, 0, 1]),
)
def test_hypothesis_worlds(points, mean, log_sigma, ratio, angle, rounding):
    """Any agents in a 100 m arena (rounded coordinates make ties and shared lines), any
    density: the compiled H is the general one, or the general path decides."""
    positions = np.array(points)
    if rounding is not None:
        positions = np.round(positions, rounding)
    gaps = np.hypot(*(positions[:, None] - positions[None]).transpose(2, 0, 1))
    assume((gaps + np.eye(len(positions))).min() > 1e-9)  # coincident agents: tested below
    sigma = 10.0**log_sigma
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    cov = rotation @ np.diag([sigma**2, (ratio * sigma) ** 2]) @ rotation.T
    compiled, general = both(positions, (-50.0, -50.0, 50.0, 50.0), mean, cov)
    if compiled is not None:
        assert compiled.hex() == general.hex()
    got = configuration_cost(positions, (-50.0, -50.0, 50.0, 50.0), mean, cov)
    assert got.hex() == general.hex()


BAD_INPUTS = [
    ("positions", np.zeros((3, 3)), (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("no agents", np.zeros((0, 2)), (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("nan position", [[1.0, 1.0], [np.nan, 2.0]], (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("bounds", [[1.0, 1.0], [2.0, 2.0]], (0, 0, -4, 4), (1, 1), np.eye(2)),
    ("short bounds", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4), (1, 1), np.eye(2)),
    ("asymmetric", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[1.0, 0.5], [0.0, 1.0]]),
    ("negative", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[1.0, 2.0], [2.0, 1.0]]),
    ("nan cov", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1), [[np.nan, 0], [0, 1.0]]),
    ("nan mean", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (np.nan, 1), np.eye(2)),
    ("mean shape", [[1.0, 1.0], [2.0, 2.0]], (0, 0, 4, 4), (1, 1, 1), np.eye(2)),
    ("coincident", [[1.0, 1.0], [1.0, 1.0]], (0, 0, 4, 4), (1, 1), np.eye(2)),
    ("bad and bad", [[1.0, 1.0], [2.0, 2.0]], (0, 0, -4, 4), (1, 1), [[1.0, 0.5], [0, 1.0]]),
]


def reference_configuration_cost(positions, bounds, mean, cov):
    """configuration_cost as it was: the checks, the 40-sigma rule, then the general path."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"positions must have shape (n, 2) with n >= 1, got {p.shape}")
    centre, spread = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    if spread.shape == (2, 2) and np.isfinite(spread).all() and centre.shape == (2,):
        near = near_agents(p, centre, spread)
    else:
        near = np.ones(len(p), dtype=bool)
    return density._general_configuration_cost(p, bounds, mean, cov, near)


@pytest.mark.parametrize(("case", "positions", "bounds", "mean", "cov"), BAD_INPUTS)
def test_bad_input_gets_the_same_message(case, positions, bounds, mean, cov):
    with pytest.raises(ValueError) as expected:
        reference_configuration_cost(positions, bounds, mean, cov)
    with pytest.raises(ValueError) as got:
        configuration_cost(positions, bounds, mean, cov)
    assert str(got.value) == str(expected.value)


def test_per_agent_rows_take_the_general_path():
    """(n, 2) means and (n, 2, 2) covariances (the benchmark's rows case) keep the general path."""
    rng = np.random.default_rng(9)
    positions = rng.uniform(0.0, 8.0, size=(6, 2))
    means, covs = np.tile([4.0, 4.0], (6, 1)), np.tile(np.eye(2) * 0.2, (6, 1, 1))
    got = configuration_cost(positions, (0, 0, 8, 8), means, covs)
    assert got.hex() == reference_configuration_cost(positions, (0, 0, 8, 8), means, covs).hex()
