"""Local sensing gives the global cell once the sensing radius covers 2 (rho + r_s)."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.geometry import KINDS, compute_cells

SIDE = 12.0
BOUNDS = (0.0, 0.0, SIDE, SIDE)


def world_with_large_obstacles(rng, n_agents, n_small, n_large, agent_radius):
    """Small obstacles inside the arena plus huge circles (R = 20 m) whose centres lie far
    outside but whose surfaces cut into the arena; agents placed clear of everything."""
    small = np.column_stack([rng.uniform(0, SIDE, (n_small, 2)), rng.uniform(0.2, 0.7, n_small)])
    angles = rng.uniform(0, 2 * np.pi, n_large)
    centre_distance = 20.0 + rng.uniform(2.0, 5.0, n_large)  # surface 2-5 m from the middle
    large = np.column_stack(
        [
            SIDE / 2 + centre_distance * np.cos(angles),
            SIDE / 2 + centre_distance * np.sin(angles),
            np.full(n_large, 20.0),
        ]
    )
    obstacles = np.concatenate([small, large])
    margin = agent_radius + 0.05
    agents = []
    for _ in range(5000):
        if len(agents) == n_agents:
            break
        q = rng.uniform(margin, SIDE - margin, 2)
        surface = np.hypot(*(obstacles[:, :2] - q).T) - obstacles[:, 2]
        if np.all(surface > margin) and all(np.hypot(*(q - a)) > 2 * margin for a in agents):
            agents.append(q)
    return np.array(agents).reshape(-1, 2), obstacles


worlds = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32 - 1),
        "n_agents": st.integers(2, 25),
        "n_small": st.integers(0, 30),
        "n_large": st.integers(0, 3),
        "agent_radius": st.sampled_from([0.0, 0.1, 0.3]),
        "kind": st.sampled_from(KINDS),
    }
)


def global_and_local(world, sensing_radius_of):
    rng = np.random.default_rng(world["seed"])
    r_s, kind = world["agent_radius"], world["kind"]
    p, obstacles = world_with_large_obstacles(
        rng, world["n_agents"], world["n_small"], world["n_large"], r_s
    )
    full = compute_cells(p, obstacles, BOUNDS, kind=kind, agent_radius=r_s)
    local = []
    for i, vertices in enumerate(full.vertices):
        s = sensing_radius_of(vertices, p[i], r_s)
        local.append(
            compute_cells(
                p, obstacles, BOUNDS, kind=kind, agent_radius=r_s, sensing_radius=s
            ).vertices[i]
        )
    return full.vertices, local


def rho_rule(vertices, p_i, r_s):
    rho = np.max(np.hypot(*(vertices - p_i).T)) if len(vertices) else 1.0
    return 2.0 * (rho + r_s) + 1e-9


@settings(max_examples=40, deadline=None)
@given(world=worlds)
def test_sensing_2_rho_plus_radius_gives_the_global_cell(world):
    full, local = global_and_local(world, rho_rule)
    for a, b in zip(full, local, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(world=worlds, fraction=st.floats(0.05, 0.9))
def test_short_sensing_can_only_enlarge_the_cell(world, fraction):
    """Fewer half-planes: the local cell contains the global one (never a smaller, wrong cell)."""
    full, local = global_and_local(world, lambda v, p, r: fraction * rho_rule(v, p, r))
    for a, b in zip(full, local, strict=True):
        if len(a) == 0:
            continue
        assert len(b) >= 3
        grown = shapely.Polygon(b).buffer(1e-9)
        assert grown.contains(shapely.Polygon(a))


def test_a_large_obstacle_with_a_far_centre_is_sensed_by_its_surface():
    obstacles = np.array([[6.0, -19.0, 20.0]])  # surface at y = 1 below the agent
    p = np.array([[6.0, 3.0], [2.0, 9.0]])
    near = compute_cells(p, obstacles, BOUNDS, sensing_radius=2.5)
    sources = near.sources[0].tolist()
    assert 0 in sources  # the obstacle bounds the cell although its centre is 22 m away
    assert np.min(near.vertices[0][:, 1]) >= 1.0 - 1e-12
    blind = compute_cells(p, obstacles, BOUNDS, sensing_radius=1.5)
    assert 0 not in blind.sources[0].tolist()
