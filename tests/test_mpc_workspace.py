"""daqp's workspace driven from the compiled pass (`oavc.controllers.mpc_workspace`) against
``daqp.Model`` updated in full for every agent (the former path, kept here as the reference):
the same answers, multipliers and iterations bit for bit, and the same normalized matrix as
daqp's own update forms."""

from __future__ import annotations

import importlib.metadata

import daqp
import numpy as np
import pytest

from oavc.controllers import mpc_workspace
from oavc.controllers.mpc import MPCConfig
from oavc.controllers.mpc_daqp import DAQP_SETTINGS, LeastDistanceQP, _active_set
from oavc.controllers.mpc_verify import normalize_cells

CONFIG = MPCConfig()
SQUARE_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


class ModelQP(LeastDistanceQP):
    """The former solve: one ``daqp.Model`` per row count, ``update(f, A, bupper, blower,
    sense)`` and ``solve()`` per agent in the Python loop."""

    def solve(self, state, unit_a, unit_b, goal, a_prev, agents):
        linear, n_used = self.data(state, unit_a, unit_b, goal, a_prev)
        agents = np.asarray(agents, dtype=np.intp)
        sizes = self._cell_start + self.config.horizon * self.used[agents]
        solutions = np.empty((len(agents), 2 * self.config.horizon))
        multipliers = np.zeros((len(agents), n_used))
        for j, (i, size) in enumerate(zip(agents.tolist(), sizes.tolist(), strict=True)):
            solutions[j], multipliers[j, :size] = self._solve_one(i, unit_a[i], linear[i], size)
        if self.warm_start:
            _active_set(multipliers, agents, self._warm)
        return (solutions @ self.to_inputs).reshape(len(agents), self.config.horizon, 2)

    def _solve_one(self, i, cell_a, linear, size):
        upper, lower, warm = self.upper[i, :size], self.lower[i, :size], self._warm[i, :size]
        models = self.__dict__.setdefault("models", {})
        if size not in models:
            model, rows = daqp.Model(), np.zeros((size, 2 * self.config.horizon))
            rows[: self._cell_start] = self._constant_rows
            cell = rows[self._cell_start :].reshape(-1, self._cell_basis.shape[1])
            np.matmul(cell_a[: len(cell)], self._cell_basis, out=cell)
            model.settings = DAQP_SETTINGS
            model.setup(np.eye(rows.shape[1]), linear, rows, upper, lower, warm)
            models[size] = model, rows, cell
        else:
            model, rows, cell = models[size]
            np.matmul(cell_a[: len(cell)], self._cell_basis, out=cell)
            model.update(f=linear, A=rows, bupper=upper, blower=lower, sense=warm)
        w, _, flag, info = model.solve()
        if flag < 1 and warm.any():
            model.update(f=linear, A=rows, bupper=upper, blower=lower, sense=np.zeros_like(warm))
            w, _, flag, info = model.solve()
        self.iterations += info["iterations"]
        if flag < 1:
            return np.full_like(w, np.nan), 0.0
        return w, info["lam"]


def random_cells(rng, position, n_agents):
    """Cells of 4 to 12 rows (a box and random rows) around each agent, rows in any scale."""
    cell_a = np.zeros((n_agents, 12, 2))
    cell_b = np.ones((n_agents, 12))
    for i in range(n_agents):
        n_rows = int(rng.integers(4, 13))
        angles = rng.uniform(0, 2 * np.pi, n_rows - 4)
        normals = np.vstack([SQUARE_A, np.column_stack([np.cos(angles), np.sin(angles)])])
        scale = rng.uniform(0.5, 3.0, n_rows)[:, None]
        cell_a[i, :n_rows] = normals * scale
        cell_b[i, :n_rows] = (normals @ position[i] + rng.uniform(0.05, 1.5, n_rows)) * scale[:, 0]
    return cell_a, cell_b


def test_workspace_path_gives_the_model_path_answers_bit_for_bit_in_closed_loop():
    rng = np.random.default_rng(3)
    n_agents = 9
    ours, theirs = LeastDistanceQP(CONFIG, n_agents), ModelQP(CONFIG, n_agents)
    state = np.hstack([rng.uniform(-2, 2, (n_agents, 2)), rng.uniform(-0.8, 0.8, (n_agents, 2))])
    a_prev = np.zeros((n_agents, 2))
    warm_rows = 0
    for tick in range(40):
        cell_a, cell_b = random_cells(rng, state[:, :2], n_agents)
        unit_a, unit_b, valid = normalize_cells(cell_a, cell_b, CONFIG.n_halfplanes)
        assert valid.all()
        goal = state[:, :2] + rng.uniform(-3, 3, (n_agents, 2))
        agents = np.flatnonzero(rng.random(n_agents) < 0.8) if tick % 3 else np.arange(n_agents)
        args = (state, unit_a, unit_b, goal, a_prev, agents)
        warm_rows += np.count_nonzero(ours._warm[agents])
        accel, expected = ours.solve(*args), theirs.solve(*args)
        assert accel.tobytes() == expected.tobytes()
        assert ours._warm.tobytes() == theirs._warm.tobytes()
        assert ours.iterations == theirs.iterations
        ok = np.isfinite(accel).all(axis=(1, 2))
        a_prev[agents[ok]] = accel[ok, 0]
        dt = CONFIG.dt
        state[agents[ok], :2] += dt * state[agents[ok], 2:] + 0.5 * dt**2 * accel[ok, 0]
        state[agents[ok], 2:] += dt * accel[ok, 0]
    assert len(ours._workspaces) >= 5  # several row counts, each its own workspace
    assert warm_rows > 100  # solves started from earlier active sets


def test_a_cell_row_of_zero_norm_takes_daqps_full_update():
    """A row too short for daqp (sum of squares below zero_tol) is marked by daqp itself."""
    rng = np.random.default_rng(5)
    n_agents = 3
    ours, theirs = LeastDistanceQP(CONFIG, n_agents), ModelQP(CONFIG, n_agents)
    state = np.hstack([rng.uniform(-1, 1, (n_agents, 2)), np.zeros((n_agents, 2))])
    cell_a, cell_b = random_cells(rng, state[:, :2], n_agents)
    unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, CONFIG.n_halfplanes)
    unit_a[:, 1:] = unit_a[:, :1]  # same row count for all: one workspace
    unit_b[:, 1:] = unit_b[:, :1]
    args = [state, unit_a, unit_b, state[:, :2] + 1.0, np.zeros((n_agents, 2)), np.arange(3)]
    for tiny in (False, True, False):
        unit_a[1, 2] = (1e-9, 0.0) if tiny else unit_a[1, 0]
        assert ours.solve(*args).tobytes() == theirs.solve(*args).tobytes()
        assert ours._warm.tobytes() == theirs._warm.tobytes()


def test_renewed_cell_rows_are_daqps_normalized_rows():
    """M, its scaling, v and d after the compiled update equal those daqp's setup forms."""
    rng = np.random.default_rng(7)
    qp = LeastDistanceQP(CONFIG, 2)
    state = np.hstack([rng.uniform(-1, 1, (2, 2)), rng.uniform(-0.5, 0.5, (2, 2))])
    cell_a, cell_b = random_cells(rng, state[:, :2], 2)
    cell_a[1, 4:], cell_b[1, 4:] = cell_a[0, 4:], cell_b[0, 4:]  # same row count
    cell_a[1, 4:] *= -1.0
    unit_a, unit_b, _ = normalize_cells(cell_a, cell_b, CONFIG.n_halfplanes)
    linear, _ = qp.data(state, unit_a, unit_b, state[:, :2], np.zeros((2, 2)))
    size = qp._cell_start + CONFIG.horizon * int(qp.used[0])
    renewed = qp._workspace(0, unit_a, linear, size)
    solutions, multipliers = np.empty((2, 2 * CONFIG.horizon)), np.zeros((2, size))
    members, agents = np.array([1]), np.arange(2)
    args = (unit_a, qp._cell_basis, linear, qp.upper, qp.lower, qp._warm, False)
    renewed.solve(members, agents, *args, solutions, multipliers)
    fresh = qp._workspace(1, unit_a, linear, size)
    assert renewed.rows.tobytes() == fresh.rows.tobytes()
    assert renewed.M.tobytes() == fresh.M.tobytes()
    assert renewed.scaling.tobytes() == fresh.scaling.tobytes()
    for name in ("v", "dupper", "dlower"):  # daqp_update_v and daqp_update_d as compiled
        assert getattr(renewed, name).tobytes() == getattr(fresh, name).tobytes()
    again = np.empty_like(solutions)
    fresh.solve(members, agents, *args[:-1], True, again, np.zeros_like(multipliers))
    assert again[1].tobytes() == solutions[1].tobytes()


def test_another_daqp_release_is_refused_before_its_structs_are_touched(monkeypatch):
    """The workspace mirrors daqp 0.11.0's structs: any other release stops with a message."""
    real = importlib.metadata.version
    monkeypatch.setattr(
        importlib.metadata, "version", lambda name: "0.12.0" if name == "daqp" else real(name)
    )
    mpc_workspace._library.cache_clear()
    try:
        with pytest.raises(RuntimeError, match=r"daqp 0\.12\.0 is installed.*daqp==0\.11\.0"):
            mpc_workspace._library()
    finally:
        monkeypatch.undo()
        mpc_workspace._library.cache_clear()
    assert mpc_workspace._library() is not None
