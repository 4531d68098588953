"""The quadrotor robot file and its inspection scene."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from oavc.paths import models_dir, quadrotor_xml
from oavc.plant import collision_radius

SCENE_XML = models_dir() / "quadrotor" / "scene.xml"
DOCUMENTED_RADIUS = 0.0693  # m, models/quadrotor/README.md


@pytest.fixture(scope="module")
def scene():
    return mujoco.MjModel.from_xml_path(str(SCENE_XML))


def _hovering(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    mujoco.mj_forward(model, data)
    return data


def _hover_thrust(model: mujoco.MjModel) -> float:
    return model.body_subtreemass[model.body("cf2").id] * -model.opt.gravity[2] / 4


@pytest.mark.parametrize("path", [quadrotor_xml(), SCENE_XML], ids=["robot", "scene"])
def test_model_steps_one_second_under_control_noise_without_warnings(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    data = _hovering(model)
    rng = np.random.default_rng(7)
    low, high = model.actuator_ctrlrange.T
    for _ in range(round(1.0 / model.opt.timestep)):
        noise = rng.normal(0.0, 0.2 * high, model.nu)
        data.ctrl[:] = np.clip(_hover_thrust(model) + noise, low, high)
        mujoco.mj_step(model, data)
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.all(np.isfinite(data.qpos))


def test_hover_keyframe_holds_hover_thrust_and_the_drone_stays_put(scene):
    data = _hovering(scene)
    hover = _hover_thrust(scene)
    assert hover == pytest.approx(0.027 * 9.81 / 4, rel=1e-12)
    np.testing.assert_allclose(data.ctrl, hover, rtol=1e-6)
    np.testing.assert_allclose(data.act, hover, rtol=1e-6)
    start = data.qpos[:3].copy()
    mujoco.mj_step(scene, data, round(1.0 / scene.opt.timestep))
    assert np.linalg.norm(data.qpos[:3] - start) < 1e-3
    assert scene.opt.timestep == 0.002
    np.testing.assert_array_equal(scene.opt.gravity, [0.0, 0.0, -9.81])


def test_accelerometer_reads_gravity_reaction_at_hover(scene):
    data = _hovering(scene)
    mujoco.mj_step(scene, data, 5)
    accelerometer = data.sensor("accelerometer").data
    np.testing.assert_allclose(accelerometer, [0.0, 0.0, 9.81], atol=1e-3)
    np.testing.assert_allclose(data.sensor("gyro").data, 0.0, atol=1e-9)


def test_thrust_to_weight_at_least_two(scene):
    weight = scene.body_subtreemass[scene.body("cf2").id] * 9.81
    assert np.all(scene.actuator_ctrlrange[:, 0] == 0.0)
    assert scene.actuator_ctrlrange[:, 1].sum() / weight >= 2.0


def _rates_after(model: mujoco.MjModel, delta: np.ndarray, duration: float) -> np.ndarray:
    data = _hovering(model)
    data.ctrl[:] = _hover_thrust(model) + delta
    data.act[:] = data.ctrl  # no lag: test the moment map itself
    mujoco.mj_step(model, data, round(duration / model.opt.timestep))
    return data.qvel[3:6].copy()  # body-frame angular velocity


def test_pure_yaw_command_yaws_without_rolling_or_pitching(scene):
    delta = 0.01 * np.array([1.0, -1.0, 1.0, -1.0])  # clockwise rotors up: reaction +z
    rates = _rates_after(scene, delta, 0.2)
    assert rates[2] > 0.1
    assert np.all(np.abs(rates[:2]) < 1e-9 * abs(rates[2]))


def test_roll_and_pitch_commands_do_not_yaw(scene):
    left_up = 0.005 * np.array([-1.0, -1.0, 1.0, 1.0])  # rotors at +y up: roll right-side down
    rates = _rates_after(scene, left_up, 0.05)
    assert rates[0] > 0.1 and abs(rates[2]) < 1e-9 and abs(rates[1]) < 1e-9
    back_up = 0.005 * np.array([-1.0, 1.0, 1.0, -1.0])  # rotors at -x up: pitch nose down (+y)
    rates = _rates_after(scene, back_up, 0.05)
    assert rates[1] > 0.1 and abs(rates[2]) < 1e-9 and abs(rates[0]) < 1e-9


def test_rotor_sites_actuators_and_sensors_are_named_as_documented(scene):
    for k in range(1, 5):
        actuator = scene.actuator(f"motor{k}")
        assert actuator.trntype == mujoco.mjtTrn.mjTRN_SITE
        assert scene.site(actuator.trnid[0]).name == f"thrust{k}"
        assert actuator.dyntype == mujoco.mjtDyn.mjDYN_FILTEREXACT
        assert actuator.dynprm[0] > 0
    assert scene.sensor("gyro").type == mujoco.mjtSensor.mjSENS_GYRO
    assert scene.sensor("accelerometer").type == mujoco.mjtSensor.mjSENS_ACCELEROMETER
    assert scene.site("imu").bodyid == scene.body("cf2").id


def _drone_geoms(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    body = model.geom_bodyid == model.body("cf2").id
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    return np.flatnonzero(body & colliding), np.flatnonzero(body & ~colliding)


def test_collision_radius_is_as_documented_and_covers_the_propellers(scene):
    collision, visual = _drone_geoms(scene)
    body = scene.body("cf2").id
    radius = collision_radius(scene, collision, scene.body_ipos[body])
    assert radius == pytest.approx(DOCUMENTED_RADIUS, abs=1e-4)
    assert 0.06 <= radius <= 0.07
    # every visual geom (propellers included) lies inside the collision footprint
    assert collision_radius(scene, visual, scene.body_ipos[body]) <= radius + 1e-9
    for k in range(1, 5):
        site_xy = scene.site(f"thrust{k}").pos[:2]
        covering = [
            g
            for g in collision
            if scene.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
            and np.linalg.norm(scene.geom_pos[g][:2] - site_xy) < 1e-9
            and scene.geom_size[g][0] >= 0.023
        ]
        assert covering, f"no collision disc covers rotor {k}"


def test_visual_geoms_never_collide_and_carry_no_mass(scene):
    _, visual = _drone_geoms(scene)
    assert len(visual) >= 5
    names = {scene.geom(g).name for g in visual}
    assert all(name.startswith("visual_") for name in names)
    assert scene.body_mass[scene.body("cf2").id] == pytest.approx(0.027)
