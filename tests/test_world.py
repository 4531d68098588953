"""Scenes built with MjSpec: drones attached under prefixes, obstacles, floor and target marker."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from oavc.world import build_world

BOUNDS = (0.0, 0.0, 6.0, 6.0)
ALTITUDE = 1.0
OVERLAPPING = np.array([[3.0, 3.0, 0.4], [3.5, 3.0, 0.4], [3.2, 3.4, 0.3], [1.0, 5.0, 0.25]])
STARTS = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [0.5, 1.5], [5.0, 5.0]])


@pytest.fixture(scope="module")
def world():
    return build_world(BOUNDS, ALTITUDE, OVERLAPPING, STARTS, (4.0, 4.0))


def _hover_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.ctrl[:] = 0.027 * 9.81 / 4
    data.act[:] = data.ctrl
    return data


def _environment_pair(world, geom1: np.ndarray, geom2: np.ndarray) -> np.ndarray:
    return (world.geom_drone[geom1] < 0) & (world.geom_drone[geom2] < 0)


def _step_with_noise(world, data, seconds: float, rng) -> list[np.ndarray]:
    """Step under hover + noise; return the contact geom pairs of every step."""
    model = world.model
    pairs = []
    for _ in range(round(seconds / model.opt.timestep)):
        data.ctrl[:] = np.clip(0.0662 + rng.normal(0, 0.03, model.nu), 0.0, 0.15)
        mujoco.mj_step(model, data)
        pairs.append(data.contact.geom[: data.ncon].copy())
    return pairs


def test_drones_are_attached_under_prefixes_at_their_starts(world):
    model = world.model
    assert world.n_drones == 5 and world.n_obstacles == 4
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for i, (x, y) in enumerate(STARTS):
        body = model.body(f"uav{i}/cf2")
        assert body.id == world.drone_body_ids[i]
        np.testing.assert_allclose(data.xpos[body.id], [x, y, ALTITUDE])
        assert model.site(f"uav{i}/thrust1").bodyid == body.id
        assert model.sensor(f"uav{i}/gyro") is not None
        assert len(world.drone_geom_ids[i]) == 5
        assert np.all(world.geom_drone[world.drone_geom_ids[i]] == i)
    assert model.nu == 4 * world.n_drones and world.model_xfrc.nu == 0
    assert model.nkey == 0


def test_ids_agree_between_the_actuated_and_the_xfrc_models(world):
    a, b = world.model, world.model_xfrc
    assert (a.nbody, a.ngeom, a.nq, a.nv, a.nsite) == (b.nbody, b.ngeom, b.nq, b.nv, b.nsite)
    for g in range(a.ngeom):
        assert a.geom(g).name == b.geom(g).name
    assert a.opt.timestep == b.opt.timestep == 0.002


@pytest.mark.parametrize("radii", [None, np.linspace(0.06, 0.2, len(STARTS))])
def test_the_actuated_model_is_compiled_on_first_use_with_the_rotor_actuators_read_before(radii):
    """Before ``world.model`` is compiled, a drone's rotor actuators are read from the robot
    alone at its scale: the same gear, ctrlrange, dyntype and dynprm as in the scene; then the
    scene is compiled once and its ids are the ones named ``uav{i}/motor{k}``."""
    from oavc.plant import vehicle_params

    world = build_world(BOUNDS, ALTITUDE, OVERLAPPING, STARTS, (4.0, 4.0), drone_radii=radii)
    assert not world.actuated.compiled
    before = [vehicle_params(world, i) for i in range(world.n_drones)]
    alone = [world.rotor_actuators(i) for i in range(world.n_drones)]
    assert not world.actuated.compiled
    model = world.model
    assert world.actuated.compiled and world.model is model
    for i, (motors, ids) in enumerate(alone):
        scene = world.actuator_ids[i]
        assert [model.actuator(a).name for a in scene] == [f"uav{i}/motor{k}" for k in (1, 2, 3, 4)]
        for name in ("actuator_gear", "actuator_ctrlrange", "actuator_dyntype", "actuator_dynprm"):
            assert np.array_equal(getattr(motors, name)[ids], getattr(model, name)[scene]), name
        after = vehicle_params(world, i)  # now read from the scene itself
        for name in before[i].__dataclass_fields__:
            assert np.array_equal(getattr(before[i], name), getattr(after, name)), name


def test_obstacles_are_tall_cylinders_indexed_in_order(world):
    model = world.model
    for j, (x, y, radius) in enumerate(OVERLAPPING):
        geom = world.obstacle_geom_ids[j]
        assert model.geom(geom).name == f"obstacle{j}" and world.geom_obstacle[geom] == j
        assert model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CYLINDER
        np.testing.assert_allclose(model.geom_size[geom][0], radius)
        top = model.geom_pos[geom][2] + model.geom_size[geom][1]
        np.testing.assert_allclose(model.geom_pos[geom][:2], [x, y])
        assert top >= 3 * ALTITUDE and model.geom_pos[geom][2] - model.geom_size[geom][1] == 0


def test_scene_steps_one_second_under_noise_without_warnings_or_environment_contacts(world):
    data = _hover_data(world.model)
    pairs = _step_with_noise(world, data, 1.0, np.random.default_rng(3))
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.all(np.isfinite(data.qpos))
    for step_pairs in pairs:
        assert not np.any(_environment_pair(world, step_pairs[:, 0], step_pairs[:, 1]))


def test_overlapping_obstacles_and_floor_never_form_contact_pairs():
    # many overlapping cylinders, all standing on the floor, no drone near them
    rng = np.random.default_rng(11)
    obstacles = np.column_stack([rng.uniform(2, 4, (40, 2)), rng.uniform(0.2, 0.8, 40)])
    world = build_world((0, 0, 6, 6), 1.0, obstacles, [[0.3, 0.3]], (5.0, 5.0))
    data = _hover_data(world.model)
    for _ in range(50):
        mujoco.mj_step(world.model, data)
        pairs = data.contact.geom[: data.ncon]
        assert not np.any(_environment_pair(world, pairs[:, 0], pairs[:, 1]))
    assert data.ncon == 0


def test_drones_do_collide_with_obstacles_floor_and_each_other(world):
    model = world.model
    drone = world.drone_geom_ids[0][0]
    for other in (world.obstacle_geom_ids[0], world.floor_geom_id, world.drone_geom_ids[1][0]):
        collides = (model.geom_contype[drone] & model.geom_conaffinity[other]) or (
            model.geom_contype[other] & model.geom_conaffinity[drone]
        )
        assert collides


@pytest.mark.parametrize("where", ["inside_drone", "inside_obstacle"])
def test_target_marker_never_produces_a_contact(where):
    target = (0.5, 0.5) if where == "inside_drone" else (3.0, 3.0)
    world = build_world(BOUNDS, ALTITUDE, OVERLAPPING, STARTS, target)
    marker = world.model.geom("target_marker").id
    assert world.model.body_mocapid[world.target_body_id] == world.target_mocap_id >= 0
    data = _hover_data(world.model)
    pairs = _step_with_noise(world, data, 0.2, np.random.default_rng(5))
    for step_pairs in pairs:
        assert marker not in step_pairs


def test_zero_obstacles_are_allowed():
    world = build_world(BOUNDS, ALTITUDE, np.zeros((0, 3)), [[1.0, 1.0]], (2.0, 2.0))
    assert world.n_obstacles == 0 and len(world.obstacle_geom_ids) == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bounds": (0, 0, -1, 5)}, "bounds"),
        ({"bounds": (0, 0, 5)}, "bounds"),
        ({"altitude": 0.0}, "altitude"),
        ({"altitude": float("nan")}, "altitude"),
        ({"obstacles": [[1, 1, -0.2]]}, "radii"),
        ({"obstacles": [[1, 1]]}, "obstacles"),
        ({"drone_starts": [[7.0, 1.0]]}, "outside"),
        ({"drone_starts": np.zeros((0, 2))}, "at least one"),
        ({"target_xy": (1.0, np.inf)}, "target_xy"),
        ({"obstacle_height": 1.2}, "obstacle_height"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    args = {
        "bounds": BOUNDS,
        "altitude": ALTITUDE,
        "obstacles": OVERLAPPING,
        "drone_starts": STARTS,
        "target_xy": (4.0, 4.0),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        build_world(**args)


def test_many_drones_keep_their_names_order_and_starts():
    """Drones are attached along their decimal digits (oavc.world._attach_drones: O(n log n)
    instead of O(n^2)); drone i must still be uav{i}, body i in order, at its start, with its
    own rotors, sensors and motors, for every digit count (1, 2 and 3 digits here)."""
    n = 123
    starts = np.column_stack([0.5 + (np.arange(n) % 12), 0.5 + (np.arange(n) // 12)])
    world = build_world((0.0, 0.0, 12.0, 11.0), ALTITUDE, np.zeros((0, 3)), starts, (6.0, 6.0))
    model = world.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = np.array([model.body(f"uav{i}/cf2").id for i in range(n)])
    np.testing.assert_array_equal(ids, world.drone_body_ids)
    np.testing.assert_array_equal(ids, ids[0] + np.arange(n))  # in order, contiguous
    np.testing.assert_allclose(data.xpos[ids], np.column_stack([starts, np.full(n, ALTITUDE)]))
    assert model.nu == 4 * n and model.nsensor == 3 * n and world.model_xfrc.nbody == model.nbody
    for i in (0, 9, 10, 99, 100, 122):
        assert model.site(f"uav{i}/thrust4").bodyid == ids[i]
        assert model.actuator(f"uav{i}/motor1").trnid[0] == model.site(f"uav{i}/thrust1").id
        imu = model.sensor(f"uav{i}/gyro").objid
        assert (
            model.sensor(f"uav{i}/accelerometer").objid == imu and model.site_bodyid[imu] == ids[i]
        )


def test_the_geom_tables_match_a_geom_by_geom_reading(world):
    """``geom_names``, ``geom_drone`` and ``drone_geom_ids`` (built from whole-model arrays)
    against MuJoCo's named access and a drone-by-drone scan of the colliding geoms."""
    model = world.model_xfrc
    assert world.geom_names == tuple(model.geom(g).name for g in range(model.ngeom))
    expected = np.full(model.ngeom, -1)
    for i, body in enumerate(world.drone_body_ids):
        ids = np.flatnonzero(
            (model.geom_bodyid == body)
            & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
        )
        assert world.drone_geom_ids[i].dtype == ids.dtype and np.array_equal(
            world.drone_geom_ids[i], ids
        )
        expected[ids] = i
    assert np.array_equal(world.geom_drone, expected)
