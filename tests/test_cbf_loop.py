"""The barrier-certificate filter in the loop: it gets the world and each agent's own view."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import scenario_path

from oavc import loop
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario, vary


@pytest.mark.parametrize("link", ["radio", "ideal"])
def test_the_loop_hands_the_cbf_its_world_and_every_agents_own_view(link):
    scenario = load_scenario(scenario_path("static_target"), duration=1.0, controller="cbf")
    scenario = vary(scenario, {"communication.model": link})
    sim = loop.prepare(scenario)
    controller = sim.controller
    context = controller.context
    np.testing.assert_array_equal(context.obstacles, np.asarray(sim.obstacles).reshape(-1, 3))
    assert context.bounds == sim.bounds
    assert controller.agent_distance == 2 * sim.margins.total
    assert controller.obstacle_distance == sim.margins.obstacle_total
    seen = []
    solve = controller.solve

    def spy(t, position, velocity, A, b, goal, active=None, *, views=None):
        seen.append((position.copy(), views.position.copy(), views.velocity.copy()))
        return solve(t, position, velocity, A, b, goal, active, views=views)

    controller.solve = spy
    result = sim.fly(NullRecorder())
    assert result.summary.status == "ok" and result.summary.mpc_solves > 0
    assert len(seen) == round(scenario.duration * scenario.controller.rate)
    everyone = np.arange(sim.n)
    stale = 0.0
    for own, view_p, view_v in seen:
        assert view_p.shape == view_v.shape == (sim.n, sim.n, 2)
        np.testing.assert_array_equal(view_p[everyone, everyone], own)  # own estimate
        stale = max(stale, float(np.abs(view_p - own[None]).max()))
    if link == "ideal":
        assert stale == 0.0  # everyone sees the current estimates
    else:
        assert stale > 0.0  # over the radio each agent acts on late broadcasts
