"""The learning environment (issue 16): PettingZoo's API, exact reseeding, contacts, rewards, and
the stepping API it is built on (fly() is the same code path)."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from oavc.density import configuration_cost
from oavc.env import parallel_env
from oavc.env.policy import DEFAULT_POLICY, load_policy
from oavc.errors import ScenarioError
from oavc.loop import prepare
from oavc.outputs import trajectory_digest
from oavc.paths import scenarios_dir
from oavc.scenario import load_scenario, vary

SHORT = 1.0  # s per episode: 20 environment steps at the paper's 20 Hz planner


def _actions(env, rng):
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


def _episode(env, seed, action_seed):
    """Observations and rewards of one episode with a seeded random action sequence."""
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    rewards = []
    while env.agents:
        obs, reward, _, _, _ = env.step(_actions(env, rng))
        seen.append(obs)
        rewards.append(reward)
    return seen, rewards


def test_it_passes_pettingzoo_parallel_api_test():
    env = parallel_env(duration=SHORT)
    parallel_api_test(env, num_cycles=1000)
    assert env.possible_agents == [f"pursuer_{i}" for i in range(10)]


def test_observations_are_in_their_spaces_and_episodes_truncate_at_the_duration():
    env = parallel_env(duration=SHORT)
    obs, infos = env.reset(seed=2)
    assert set(obs) == set(infos) == set(env.possible_agents)
    steps, rng = 0, np.random.default_rng(0)
    while env.agents:
        for agent, o in obs.items():
            assert env.observation_space(agent).contains(o), agent
        obs, _, terminations, truncations, infos = env.step(_actions(env, rng))
        steps += 1
    assert steps == 20  # 1 s at 20 Hz
    assert all(truncations.values()) and not any(terminations.values())
    assert infos["pursuer_0"]["time"] == pytest.approx(SHORT)
    assert env.result.summary.duration == pytest.approx(SHORT)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_a_seeded_reset_reproduces_observations_and_rewards_exactly():
    env = parallel_env(duration=SHORT)
    first_obs, first_rewards = _episode(env, seed=5, action_seed=1)
    again_obs, again_rewards = _episode(env, seed=5, action_seed=1)
    assert again_rewards == first_rewards
    for a, b in zip(first_obs, again_obs, strict=True):
        for agent in a:
            for key in a[agent]:
                np.testing.assert_array_equal(a[agent][key], b[agent][key])
    other_obs, _ = _episode(env, seed=6, action_seed=1)
    assert not np.array_equal(
        other_obs[0]["pursuer_0"]["position"], first_obs[0]["pursuer_0"]["position"]
    )


def test_contacts_are_counted_per_agent_and_penalised():
    """A drone with a dead rotor falls: its floor contact counts for it alone, its reward pays."""
    env = parallel_env(
        duration=2.0,
        contact_penalty=10.0,
        **{"faults.rotor_loss": {"agent": 2, "rotor": 0, "at": 0.1, "fraction": 1.0}},
    )
    obs, infos = env.reset(seed=0)
    assert all(info["contacts"] == 0 for info in infos.values())
    penalised = 0
    while env.agents:
        before = {a: i["contacts"] for a, i in infos.items()}
        obs, rewards, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        new = infos["pursuer_2"]["contacts"] - before["pursuer_2"]
        # equal shares: every agent gets the same cost term, so the difference is the penalty
        assert rewards["pursuer_2"] - rewards["pursuer_0"] == pytest.approx(
            -10.0 * (new - (infos["pursuer_0"]["contacts"] - before["pursuer_0"]))
        )
        penalised += new
    summary = env.result.summary
    assert infos["pursuer_2"]["contacts"] >= 1 and penalised == infos["pursuer_2"]["contacts"]
    involved = sum(len(event.drones) for event in summary.contact_events)
    assert sum(info["contacts"] for info in infos.values()) == involved == summary.contacts


def test_own_cell_shares_add_up_to_the_runs_configuration_cost():
    env = parallel_env(duration=0.5, share="own_cell")
    env.reset(seed=1)
    total = 0.0
    rng = np.random.default_rng(3)
    while env.agents:
        _, rewards, _, _, infos = env.step(_actions(env, rng))
        total += sum(rewards.values())
        if env.agents:  # paused at a planner tick: H was just logged by the loop
            shares = sum(info["cost_share"] for info in infos.values())
            assert shares == pytest.approx(env.simulation.log.cost_values[-1], rel=1e-9)
    sim = env.simulation
    xy = sim.truth.position[:, :2]
    mean, cov = sim.estimator.estimate()
    assert sum(info["cost_share"] for info in infos.values()) == pytest.approx(
        configuration_cost(xy, sim.bounds, mean, cov), rel=1e-9
    )


def test_the_environment_flown_with_the_shipped_policy_is_the_learned_planners_run():
    """The observation and action code is one function for both: identical trajectories."""
    policy = load_policy(DEFAULT_POLICY)
    env = parallel_env(duration=SHORT, controller="mpc")
    obs, _ = env.reset(seed=4)
    while env.agents:
        agents = list(obs)
        stacked = {k: np.stack([obs[a][k] for a in agents]) for k in policy.inputs}
        obs, *_ = env.step(dict(zip(agents, policy.act(stacked), strict=True)))
    base = load_scenario(scenarios_dir() / "paper_moving_target.toml")
    scenario = vary(base, {"duration": SHORT, "seed": 4, "planner.name": "learned"})
    planned = prepare(scenario).fly(_null())
    assert trajectory_digest(planned.trajectory) == trajectory_digest(env.result.trajectory)


def test_fly_is_the_stepping_api():
    """fly() and start / advance_to_plan / step_ticks / finish give the same run, bit for bit."""
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=1.5)
    flown = prepare(scenario).fly(_null())
    sim = prepare(scenario)
    sim.start()
    ticks = 0
    while sim.advance_to_plan():
        ticks += 1
        if ticks % 4 == 0:
            sim.step_ticks(13)  # through planner ticks, not stopping
    stepped = sim.finish()
    assert sim.done and stepped.summary.duration == pytest.approx(1.5)
    assert trajectory_digest(stepped.trajectory) == trajectory_digest(flown.trajectory)
    assert stepped.summary.final_cost == flown.summary.final_cost


def test_set_waypoints_needs_a_pending_plan():
    scenario = load_scenario(scenarios_dir() / "static_target.toml", duration=0.2)
    sim = prepare(scenario)
    sim.start()
    with pytest.raises(RuntimeError, match="advance_to_plan"):
        sim.set_waypoints(np.zeros((sim.n, 2)))
    assert sim.advance_to_plan()
    with pytest.raises(ValueError, match="finite"):
        sim.set_waypoints(np.full((sim.n, 2), np.nan))


def test_bad_options_name_the_key():
    with pytest.raises(ScenarioError, match=r"oavc.env.parallel_env: step: must be > 0"):
        parallel_env(step=0.0)
    with pytest.raises(ScenarioError, match=r"unknown key"):
        parallel_env(no_such_option=1)
    with pytest.raises(ScenarioError, match=r"agents.count"):
        parallel_env(**{"agents.count": -1})
    with pytest.raises(ScenarioError, match=r"planner.phase: .*synchronous"):
        parallel_env(**{"planner.phase": "staggered"})


def test_direct_controller_and_overrides():
    env = parallel_env(duration=0.3, controller="direct", **{"agents.count": 4})
    obs, _ = env.reset(seed=0)
    assert len(obs) == 4 and env.scenario.controller.name == "direct"
    while env.agents:
        env.step({a: np.ones(2, np.float32) for a in env.agents})
    assert env.result.summary.controller == "direct"


def _null():
    from oavc.recording import NullRecorder

    return NullRecorder()


def test_a_capture_pays_the_bonus_once_and_can_end_the_episode():
    env = parallel_env(
        duration=2.0,
        capture_bonus=5.0,
        terminate_on_capture=True,
        **{
            "target.behavior": "static",
            "target.position": [4.5, 4.5],
            "target.capture_radius": 2.0,
        },
    )
    env.reset(seed=0)
    start = env.simulation.truth.position[:, :2]
    near = {f"pursuer_{i}" for i in np.flatnonzero(np.hypot(*(start - 4.5).T) < 1.9)}
    _, rewards, terminations, truncations, infos = env.step({})
    captured = [a for a, info in infos.items() if info["captured"]]
    assert near and near <= set(captured), (near, captured)  # within 2 m after one step
    assert all(terminations.values()) and not any(truncations.values()) and not env.agents
    free = [a for a in rewards if a not in captured]
    assert free
    for a in captured:
        for b in free:
            assert rewards[a] - rewards[b] == pytest.approx(5.0)
