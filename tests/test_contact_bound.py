"""The contact-detection skip (oavc.contact_bound): exact, conservative, and it leaves no flag set.

- flown runs give the same trajectory, bit for bit, with and without the skip, with contacts
  (the Voronoi planner runs into pillars) and without;
- wherever the bound says "cannot touch", MuJoCo's own detection finds no contact (states
  sampled about near-contact configurations: drone against pillar, floor, drone);
- the compiled test (grid, sorted sweep) gives the brute-force numpy test's answer;
- the user's ``disableflags`` are back after every step call, also when a hook raises;
- a model the bound does not cover never skips.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.contact_bound import (
    CONTACT_FLAG,
    EPSILON,
    ContactGate,
    _may_touch,
    bound_tables,
    column_grid,
)
from oavc.loop import prepare
from oavc.outputs import trajectory_digest
from oavc.paths import scenarios_dir
from oavc.plant import Plant
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario, vary
from oavc.world import build_world

PILLARS = np.array([[2.0, 2.0, 0.3], [3.2, 2.1, 0.15], [2.4, 3.4, 0.5]])
STARTS = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, 3.0], [4.0, 4.0]])


@pytest.fixture(scope="module")
def world():
    return build_world((0, 0, 5, 5), 1.0, PILLARS, STARTS, (4.5, 4.5))


def may_touch_numpy(tables, qpos, qvel) -> bool:
    """The bound by brute force: every drone against every plane, column and other drone."""
    if not (np.all(np.abs(qpos) <= 1e10) and np.all(np.abs(qvel) <= 1e10)):
        return True
    centre = qpos[tables.adr[:, None] + np.arange(3)]
    radius = tables.radius
    height = centre @ tables.planes[:, :3].T - tables.planes[:, 3]
    if np.any(~(height > radius[:, None])):
        return True
    dx = centre[:, None, 0] - tables.columns[None, :, 0]
    dy = centre[:, None, 1] - tables.columns[None, :, 1]
    reach = radius[:, None] + tables.columns[None, :, 2]
    if np.any(~(dx * dx + dy * dy > reach * reach)):
        return True
    diff = centre[:, None] - centre[None]
    apart = np.einsum("ijk,ijk->ij", diff, diff) > (radius[:, None] + radius[None]) ** 2
    return bool(np.any(~apart[np.triu_indices(len(radius), 1)]))


def compiled(tables, qpos, qvel) -> bool:
    t = tables
    return bool(
        _may_touch(
            qpos,
            qvel,
            t.adr,
            t.radius,
            t.planes,
            t.columns,
            t.grid,
            t.cell_start,
            t.cell_items,
            t.order,
            t.keys,
        )  # fmt: skip
    )


def mujoco_contacts(model, data) -> int:
    """Contacts MuJoCo's detection finds on ``data.qpos`` (the user's flags)."""
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    return int(data.ncon)


# ------------------------------------------------------------------------------- flown runs
@pytest.mark.parametrize(
    ("overrides", "with_contacts"),
    [({"planner.name": "voronoi"}, True), ({}, False)],
    ids=["voronoi-into-pillars", "paper"],
)
def test_flown_trajectory_is_bit_identical_with_and_without_the_skip(overrides, with_contacts):
    scenario = vary(
        load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=4.0), overrides
    )
    results = {}
    for skip in (True, False):
        simulation = prepare(scenario)
        simulation.plant.skip_contact_detection = skip
        result = simulation.fly(NullRecorder())
        gate = simulation.plant._contact_gate
        results[skip] = (trajectory_digest(result.trajectory), result.summary.contacts)
        if skip:
            assert gate.skipped > 0  # the skip acted
            assert (gate.skipped < gate.steps) == with_contacts  # and detection ran near contact
        else:
            assert gate.steps == 0
        assert simulation.plant.model.opt.disableflags == 0
    assert results[True] == results[False]
    assert (results[True][1] > 0) == with_contacts


# --------------------------------------------------------------- "cannot touch" is the truth
def near_contact_state(world, rng, case: int, gap: float, tilt: float) -> np.ndarray:
    """qpos with drone 0 placed ``gap`` m beyond its bounding sphere's touch of a pillar
    (case 0), the floor (1) or drone 1 (2), at a random attitude; the others where they are."""
    model = world.model_xfrc
    qpos = model.qpos0.copy()
    adr = world.drone_qpos_adr
    tables = bound_tables(model, world.drone_body_ids)
    r = tables.radius[0] - EPSILON
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    if case == 0:
        x, y, radius = PILLARS[rng.integers(len(PILLARS))]
        centre = [*(np.array([x, y]) + direction * (radius + r + gap)), rng.uniform(0.2, 2.5)]
    elif case == 1:
        centre = [*rng.uniform(0.5, 1.5, 2), r + gap]
    else:
        other = qpos[adr[1] : adr[1] + 3]
        offset = rng.normal(size=3)
        centre = other + offset / np.linalg.norm(offset) * (2 * r + gap)
    axis = rng.normal(size=3)
    quaternion = np.array([1.0, *(axis * tilt)])
    qpos[adr[0] : adr[0] + 3] = centre
    qpos[adr[0] + 3 : adr[0] + 7] = quaternion / np.linalg.norm(quaternion)
    return qpos


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    case=st.integers(0, 2),
    gap=st.floats(-0.03, 0.01),
    tilt=st.floats(0.0, 3.0),
)
def test_cannot_touch_means_mujoco_finds_no_contact(world, seed, case, gap, tilt):
    rng = np.random.default_rng(seed)
    model = world.model_xfrc
    data = mujoco.MjData(model)
    data.qpos[:] = near_contact_state(world, rng, case, gap, tilt)
    tables = bound_tables(model, world.drone_body_ids)
    touch = compiled(tables, data.qpos, data.qvel)
    assert touch == may_touch_numpy(tables, data.qpos, data.qvel)
    if gap <= -EPSILON:  # the spheres overlap: the bound must not claim "cannot touch"
        assert touch
    if not touch:
        assert mujoco_contacts(model, data) == 0


def test_the_bound_is_tight_enough_to_skip_next_to_obstacles(world):
    """A few millimetres beyond the spheres' touch the bound lets the step skip detection, and
    a little inside it detection finds the real contacts in some of the states."""
    rng = np.random.default_rng(5)
    model = world.model_xfrc
    data = mujoco.MjData(model)
    tables = bound_tables(model, world.drone_body_ids)
    found = 0
    for case in range(3):
        for _ in range(20):
            data.qpos[:] = near_contact_state(world, rng, case, 0.002, 0.3)
            assert not compiled(tables, data.qpos, data.qvel)
            data.qpos[:] = near_contact_state(world, rng, case, -0.03, 0.3)
            assert compiled(tables, data.qpos, data.qvel)
            found += mujoco_contacts(model, data) > 0
    assert found > 0


def clear_positions(rng, pillars, count, low, high):
    """``count`` points at least 0.5 m from every pillar's edge and from each other."""
    points = []
    while len(points) < count:
        p = rng.uniform(low, high, 2)
        edge = np.hypot(*(p - pillars[:, :2]).T) - pillars[:, 2]
        if edge.min() > 0.5 and all(np.hypot(*(p - q)) > 0.5 for q in points):
            points.append(p)
    return np.array(points)


@pytest.mark.parametrize("seed", range(3))
def test_compiled_bound_matches_the_brute_force_one_in_crowds(seed):
    """Many drones and pillars (the grid and the sorted sweep in use): states with drones clear
    of everything, some moved next to a pillar, the floor or another drone; non-finite and huge
    values."""
    rng = np.random.default_rng(seed)
    pillars = np.column_stack([rng.uniform(0, 12, (60, 2)), rng.uniform(0.05, 0.4, 60)])
    starts = clear_positions(rng, pillars, 40, 0.0, 12.0)
    world = build_world((0, 0, 12, 12), 1.0, pillars, starts, (6.0, 6.0))
    model = world.model_xfrc
    tables = bound_tables(model, world.drone_body_ids)
    assert tables is not None and tables.grid[3] * tables.grid[4] > 1
    adr = world.drone_qpos_adr
    r = tables.radius[0]
    qvel = np.zeros(model.nv)
    answers = []
    for _ in range(200):
        qpos = model.qpos0.copy()
        xy = clear_positions(rng, pillars, 40, -2.0, 14.0)
        for k in range(40):
            qpos[adr[k] : adr[k] + 3] = (*xy[k], rng.uniform(0.5, 2.0))
        for k in rng.choice(40, rng.integers(0, 3), replace=False):
            gap = rng.uniform(-0.01, 0.01)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            case = rng.integers(3)
            if case == 0:
                x, y, radius = pillars[rng.integers(len(pillars))]
                flat = direction[:2] / np.linalg.norm(direction[:2])
                qpos[adr[k] : adr[k] + 2] = np.array([x, y]) + flat * (radius + r + gap)
            elif case == 1:
                qpos[adr[k] + 2] = r + gap
            else:
                j = (k + 1) % 40
                qpos[adr[k] : adr[k] + 3] = qpos[adr[j] : adr[j] + 3] + direction * (2 * r + gap)
        got = compiled(tables, qpos, qvel)
        assert got == may_touch_numpy(tables, qpos, qvel)
        answers.append(got)
    assert 0 < sum(answers) < len(answers)
    for bad in (np.nan, np.inf, 2e10):
        for array in (qpos, qvel):
            saved = array[3]
            array[3] = bad
            assert compiled(tables, qpos, qvel)
            array[3] = saved


@pytest.mark.parametrize("seed", range(3))
def test_column_grid_lists_every_column_within_reach(seed):
    rng = np.random.default_rng(seed)
    columns = np.column_stack([rng.uniform(-5, 20, (50, 2)), rng.uniform(0.01, 2.0, 50)])
    reach = 0.3
    (x0, y0, size, nx, ny), start, items = column_grid(columns, reach)
    nx, ny = int(nx), int(ny)
    for point in rng.uniform(-8, 23, (3000, 2)):
        near = np.hypot(*(point - columns[:, :2]).T) <= columns[:, 2] + reach
        ix, iy = np.floor((point - (x0, y0)) / size).astype(int)
        if not (0 <= ix < nx and 0 <= iy < ny):
            assert not near.any()
            continue
        cell = iy * nx + ix
        assert set(np.flatnonzero(near)) <= set(items[start[cell] : start[cell + 1]])


# ---------------------------------------------------------------------------- the flags
def test_the_user_flags_are_restored_after_every_step(world):
    plant = Plant(world)
    opt = plant.model.opt
    hover = np.full((plant.n_drones, 4), plant.params.hover_thrust)
    plant.command(hover)
    plant.step(5)
    assert opt.disableflags == 0 and plant._contact_gate.skipped == 5
    gravity = int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    opt.disableflags = gravity
    plant.step(3)
    assert opt.disableflags == gravity and plant._contact_gate.skipped == 8
    opt.disableflags = gravity | CONTACT_FLAG  # the user's own: kept, nothing to gate
    plant.step(3)
    assert opt.disableflags == gravity | CONTACT_FLAG and plant._contact_gate.steps == 8
    opt.disableflags = 0
    plant.reset()
    assert opt.disableflags == 0

    def failing(t, produced):
        raise RuntimeError("hook failed")

    plant.perturb(thrust=failing)
    with pytest.raises(RuntimeError, match="hook failed"):
        plant.step()
    assert opt.disableflags == 0  # set for that step, cleared on the way out
    plant.perturb()


@pytest.mark.parametrize("mode", ["xfrc", "actuators"])
def test_every_step_path_skips_and_detects_contacts_as_before(world, mode):
    """A drone pushed into a pillar in each step path (rotor fast path, one mj_step call,
    step1/step2 with hooks): the same contacts and states as with detection on every step."""
    paths = [None, lambda t, p, v: np.zeros_like(p)]
    for force in paths:
        plants = [Plant(world, actuation=mode) for _ in range(2)]
        plants[1].skip_contact_detection = False
        for plant in plants:
            plant.perturb(force=force)
            thrust = np.full((plant.n_drones, 4), plant.params.hover_thrust)
            thrust[0, [1, 2]] *= 1.04  # pitch towards +x, the pillar at (2, 2) ahead-ish
            thrust[0, [0, 3]] *= 0.96
            plant.command(thrust)
        contacts = [0, 0]
        for _ in range(300):
            for k, plant in enumerate(plants):
                plant.step(5)
                contacts[k] += plant.contact_count()
        np.testing.assert_array_equal(plants[0].data.qpos, plants[1].data.qpos)
        assert contacts[0] == contacts[1]
        gate = plants[0]._contact_gate
        assert 0 < gate.skipped < gate.steps and plants[0].model.opt.disableflags == 0


def test_models_the_bound_does_not_cover_never_skip(world):
    model = copy.copy(world.model_xfrc)
    model.geom_contype[model.body("target").geomadr[0]] = 1  # a colliding mocap marker
    data = mujoco.MjData(model)
    gate = ContactGate(model, data, world.drone_body_ids)
    assert not gate.active and not gate.open()
    model = copy.copy(world.model_xfrc)
    model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_OVERRIDE)  # margins overridden
    assert bound_tables(model, world.drone_body_ids) is None
    model = copy.copy(world.model_xfrc)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4  # detection at intermediate states
    assert bound_tables(model, world.drone_body_ids) is None
    assert bound_tables(world.model_xfrc, world.drone_body_ids) is not None
