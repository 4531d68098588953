"""The per-step figures against brute-force loops."""

from __future__ import annotations

import numpy as np
import pytest

from oavc.metrics import StepMetrics


@pytest.mark.parametrize("seed", range(5))
def test_step_figures_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, m, k, r = 7, 12, 6, 0.07
    xy = rng.uniform(0, 10, (n, 2))
    obstacles = np.column_stack([rng.uniform(0, 10, (m, 2)), rng.uniform(0.2, 1.0, m)])
    target = rng.uniform(0, 10, 2)
    normals = rng.normal(size=(n, k, 2))
    A = normals / np.linalg.norm(normals, axis=2, keepdims=True)
    b = rng.normal(size=(n, k))
    A[:, -1], b[:, -1] = 0.0, 1.0  # a padded row
    figures = StepMetrics(obstacles, r, n)(xy, target, A, b)
    obstacle = min(
        np.hypot(*(p - o[:2])) - o[2] - r for p in xy for o in obstacles
    )  # fmt: skip
    agent = min(np.hypot(*(xy[i] - xy[j])) - 2 * r for i in range(n) for j in range(i + 1, n))
    tracking = min(np.hypot(*(p - target)) for p in xy)
    excursions = [max(0.0, max(A[i, j] @ xy[i] - b[i, j] for j in range(k))) for i in range(n)]
    assert figures.obstacle_clearance == pytest.approx(obstacle, abs=1e-12)
    assert figures.agent_clearance == pytest.approx(agent, abs=1e-12)
    assert figures.tracking_error == pytest.approx(tracking, abs=1e-12)
    np.testing.assert_allclose(figures.excursions, excursions, atol=1e-12)


def test_no_obstacles_and_one_agent_give_infinite_clearance():
    figures = StepMetrics(np.zeros((0, 3)), 0.07, 1)(
        np.array([[1.0, 1.0]]), np.array([2.0, 1.0]), np.zeros((1, 2, 2)), np.ones((1, 2))
    )
    assert figures.obstacle_clearance == np.inf and figures.agent_clearance == np.inf
    assert figures.tracking_error == pytest.approx(1.0)
    assert figures.excursions[0] == 0.0


def _brute_force(xy, obstacles, r):
    obstacle = min(
        (np.hypot(*(p - o[:2])) - o[2] - r for p in xy for o in obstacles), default=np.inf
    )
    n = len(xy)
    agent = min(
        (np.hypot(*(xy[i] - xy[j])) - 2 * r for i in range(n) for j in range(i + 1, n)),
        default=np.inf,
    )
    return obstacle, agent


@pytest.mark.parametrize("seed", range(4))
def test_candidate_pairs_keep_the_minimum_exact_along_random_walks(seed):
    """Small steps reuse the candidate pairs, big jumps force a refresh: both stay exact."""
    rng = np.random.default_rng(seed)
    n, m, r = 9, 25, 0.07
    obstacles = np.column_stack([rng.uniform(0, 8, (m, 2)), rng.uniform(0.2, 0.9, m)])
    xy = rng.uniform(0, 8, (n, 2))
    metrics = StepMetrics(obstacles, r, n, slack=0.2)
    A, b = np.zeros((n, 1, 2)), np.ones((n, 1))
    for step in range(400):
        scale = 0.5 if step % 97 == 0 else 0.01  # occasional jumps beyond the slack
        xy = xy + rng.normal(scale=scale, size=xy.shape)
        figures = metrics(xy, np.zeros(2), A, b)
        obstacle, agent = _brute_force(xy, obstacles, r)
        assert figures.obstacle_clearance == pytest.approx(obstacle, abs=1e-12)
        assert figures.agent_clearance == pytest.approx(agent, abs=1e-12)


def test_empty_and_overflowing_cells_are_flagged_and_measure_no_excursion():
    """The cells as pad_halfplanes hands them to the controller: empty = all padding."""
    from oavc.validation import pad_halfplanes

    square = (np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.ones(4))
    too_big = (np.tile(square[0], (5, 1)), np.ones(20))  # more rows than the 16 kept
    A, b, too_many = pad_halfplanes(
        [square[0], np.zeros((0, 2)), too_big[0]], [square[1], np.zeros(0), too_big[1]], 16
    )
    assert too_many.tolist() == [False, False, True]
    xy = np.array([[1.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    figures = StepMetrics(np.zeros((0, 3)), 0.07, 3)(xy, np.zeros(2), A, b)
    assert figures.empty.tolist() == [False, True, True]
    np.testing.assert_allclose(figures.excursions, [0.5, 0.0, 0.0])


def test_exit_onsets_count_each_drone_once_until_it_is_back_inside():
    """The loop's exit count: a drone counts when it goes outside (beyond the allowance, or
    given no cell), not again while it stays out, and again after it came back in."""
    from oavc.validation import pad_halfplanes

    square = (np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.ones(4))
    A, b, _ = pad_halfplanes([square[0]] * 2, [square[1]] * 2, 16)
    metrics, outside = StepMetrics(np.zeros((0, 3)), 0.07, 2), np.zeros(2, dtype=bool)
    onsets, largest = [], []
    for x0 in (0.0, 1.05, 1.2, 1.3, 0.5, 1.2):  # drone 0 within, at, out, out, in, out again
        xy = np.array([[x0, 0.0], [0.0, -0.5]])
        figures = metrics(xy, np.zeros(2), A, b, 0.1, outside)
        onsets.append(figures.exit_onsets)
        largest.append(figures.max_excursion)
    assert onsets == [0, 0, 1, 0, 0, 1]
    assert outside.tolist() == [True, False]
    np.testing.assert_allclose(largest, [0.0, 0.05, 0.2, 0.3, 0.0, 0.2])
    A[1] = 0.0  # drone 1 given no cell: outside wherever it is
    assert metrics(xy, np.zeros(2), A, b, 0.1, outside).exit_onsets == 1
    assert metrics(xy, np.zeros(2), A, b).exit_onsets == 0  # without outside: not counted


class _Emptying:
    """A planner plug-in: the bundled planner's cells, but agent 0's is empty at some ticks."""

    def __init__(self, planner, empty_ticks):
        self.inner, self.empty_ticks, self.tick = planner, set(empty_ticks), 0
        self.name, self.obstacle_safe = planner.name, planner.obstacle_safe

    def plan(self, snapshot):
        from dataclasses import replace

        out = self.inner.plan(snapshot)
        if self.tick in self.empty_ticks:
            cells = out.cells
            empty = cells.empty.copy()
            empty[0] = True
            cells = replace(
                cells,
                vertices=[np.zeros((0, 2)), *cells.vertices[1:]],
                halfplanes=[(np.zeros((0, 2)), np.zeros(0)), *cells.halfplanes[1:]],
                sources=[np.zeros(0, dtype=int), *cells.sources[1:]],
                empty=empty,
                flat=None,
            )
            waypoints = out.waypoints.copy()
            waypoints[0] = snapshot.positions[0]
            out = replace(out, cells=cells, centroids=waypoints, waypoints=waypoints)
        self.tick += 1
        return out


@pytest.mark.parametrize(
    ("empty_ticks", "exits"),
    [((), 0), (range(10, 15), 1), ((*range(10, 15), *range(20, 25)), 2), (range(10, 40), 1)],
)
def test_a_flown_agent_given_an_empty_cell_counts_one_exit_per_onset(empty_ticks, exits):
    """Flown in MuJoCo: agent 0 is handed an empty cell for some planner ticks (20 Hz)."""
    from conftest import scenario_path

    from oavc.loop import prepare
    from oavc.recording import NullRecorder
    from oavc.scenario import load_scenario

    sim = prepare(load_scenario(scenario_path("static_target"), duration=2.0))
    sim.planner = _Emptying(sim.planner, empty_ticks)
    s = sim.fly(NullRecorder()).summary.to_json()
    assert s["status"] == "ok"
    assert s["cell_exits"] == exits
    assert s["cell_overlaps"] == 0  # one view: the cells never overlap
