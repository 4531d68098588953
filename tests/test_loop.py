"""End-to-end runs of real scenarios in MuJoCo (short), determinism, interruption."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS, scenario_path

from oavc.loop import run
from oavc.scenario import load_scenario


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_scenario_flies_a_few_seconds_without_contact(path):
    result = run(load_scenario(path, duration=3.0))
    s = result.summary.to_json()
    assert s["status"] == "ok", s["contact_events"]
    assert s["contacts"] == 0
    assert s["min_obstacle_clearance"] > 0 and s["min_agent_clearance"] > 0
    assert s["cell_exits"] == 0
    assert s["cell_overlaps"] == 0  # cells from one common view are disjoint
    traj = result.trajectory
    n = s["n_agents"]
    assert traj["agents"].shape[1:] == (n, 3) and len(traj["t"]) == len(traj["agents"])
    assert np.all(np.isfinite(traj["agents"]))
    # the drones hold the flight altitude
    altitude = load_scenario(path).arena.altitude
    assert np.abs(traj["agents"][:, :, 2] - altitude).max() < 0.05


def test_same_scenario_and_seed_give_the_same_trajectory():
    scenario = load_scenario(scenario_path("paper_moving_target"), duration=1.5)
    a, b = run(scenario).trajectory, run(scenario).trajectory
    for key in ("agents", "target", "estimate", "cost"):
        np.testing.assert_array_equal(a[key], b[key])


def test_another_seed_gives_another_world():
    path = scenario_path("paper_moving_target")
    a = run(load_scenario(path, duration=0.5, seed=1)).trajectory
    b = run(load_scenario(path, duration=0.5, seed=2)).trajectory
    assert not np.array_equal(a["obstacles"], b["obstacles"])


def test_the_voronoi_planner_hits_obstacles_and_the_counter_sees_it():
    """Plain Voronoi cells ignore the obstacles: in clutter the drones fly into them."""
    result = run(load_scenario(scenario_path("dense_forest"), planner="voronoi", duration=20.0))
    s = result.summary.to_json()
    assert s["status"] == "collision"
    assert s["contacts_by_kind"].get("drone-obstacle", 0) > 0
    assert s["min_obstacle_clearance"] < 0
    assert len(s["contact_events"]) == min(s["contacts"], 1000)


def test_the_direct_controller_flies_the_paper_law_toward_the_target():
    """controller = "direct": u = k (C - p) as a velocity setpoint, no MPC."""
    scenario = load_scenario(scenario_path("static_target"), controller="direct", duration=8.0)
    result = run(scenario)
    s, traj = result.summary.to_json(), result.trajectory
    assert s["controller"] == "direct" and s["mpc_fallbacks"] == 0
    assert s["status"] in ("ok", "collision")  # the paper's law promises nothing to a rigid body
    target = traj["target"][-1]
    start = np.linalg.norm(traj["agents"][0, :, :2] - target, axis=1).min()
    end = np.linalg.norm(traj["agents"][-1, :, :2] - target, axis=1).min()
    assert end < 0.5 * start, (start, end)


def test_physics_divergence_ends_the_run_as_an_error_not_a_collision(tmp_path, monkeypatch):
    """MuJoCo resets a diverged state silently (the drones reappear at the origin, piled up):
    the run must stop there with status error and say when, never go on and count contacts."""
    from oavc.loop import prepare

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT here
    from oavc.recording import NullRecorder

    simulation = prepare(load_scenario(scenario_path("paper_moving_target"), duration=1.0))
    # a real force on the drones' bodies, absurd from t = 0.5 s: MuJoCo's acceleration blows up
    simulation.plant.perturb(force=lambda t, p, v: np.full((len(p), 3), 1e14 if t >= 0.5 else 0.0))
    result = simulation.fly(NullRecorder())
    s = result.summary.to_json()
    assert s["status"] == "error", s
    assert "physics diverged at t = 0.50" in s["error"]
    assert s["contacts"] == 0  # nothing counted from the reset state
    assert abs(s["duration"] - 0.5) < 0.01
    traj = result.trajectory
    assert np.all(np.isfinite(traj["agents"])) and traj["t"][-1] <= 0.5 + 1e-9


@pytest.mark.parametrize("localization", ["lighthouse", "perfect"])
def test_a_broadcast_between_syncs_sends_the_synced_estimates(monkeypatch, localization):
    """A broadcast after fast steps reads the own estimates from the fast path's workspace
    without a sync: the same positions and velocities the synced state holds, at every
    broadcast of a run, and the run ends where the syncing one does."""
    from oavc.link import Link
    from oavc.loop import Simulation
    from oavc.scenario import vary

    scenario = vary(
        load_scenario(scenario_path("paper_moving_target")),
        {"duration": 1.0, "localization.model": localization},
    )
    sent, unsynced = [], []
    broadcast, own_xy = Link.broadcast, Simulation._own_xy

    def recording(self, t, positions, velocities=None):
        sent.append((t, np.array(positions), np.array(velocities)))
        return broadcast(self, t, positions, velocities)

    def checked(self):
        dirty = self._fast_dirty
        got = [np.array(a) for a in own_xy(self)]
        state = self.state  # syncs
        want = state.position[:, :2], state.velocity[:, :2]
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        unsynced.append(dirty)
        return got

    monkeypatch.setattr(Link, "broadcast", recording)
    monkeypatch.setattr(Simulation, "_own_xy", checked)
    checked_run = run(scenario)
    checked_sent = list(sent)
    assert sum(unsynced) > len(unsynced) // 2  # most broadcasts come between syncs
    sent.clear()
    monkeypatch.setattr(Simulation, "_own_xy", own_xy)
    plain_run = run(scenario)
    assert len(sent) == len(checked_sent)
    for (t, p, v), (t2, p2, v2) in zip(sent, checked_sent, strict=True):
        assert t == t2
        np.testing.assert_array_equal(p, p2)
        np.testing.assert_array_equal(v, v2)
    np.testing.assert_array_equal(checked_run.trajectory["agents"], plain_run.trajectory["agents"])


def test_an_unrecorded_run_samples_what_a_recorded_one_hands_over():
    """Without a recorder the samples are read without a sync: the same trajectory as a run
    handing every frame to a recorder, whose frames hold the sampled positions."""
    from oavc.scenario import vary

    class Frames:  # a recorder of its own (not a NullRecorder)
        def __init__(self):
            self.frames = []

        def begin(self, *args):
            pass

        def frame(self, frame):
            self.frames.append(frame)

        def contact(self, event):
            pass

        def end(self, summary):
            pass

    scenario = vary(load_scenario(scenario_path("paper_moving_target")), {"duration": 1.0})
    frames = Frames()
    recorded, plain = run(scenario, recorder=frames), run(scenario)
    for key in ("t", "agents", "target", "estimate"):
        np.testing.assert_array_equal(plain.trajectory[key], recorded.trajectory[key])
    assert len(frames.frames) == len(plain.trajectory["t"]) > 10
    np.testing.assert_array_equal(
        np.array([f.positions for f in frames.frames]), plain.trajectory["agents"]
    )
