"""The MuJoCo scene of one run: floor, cylindrical obstacles, N quadrotors and a target marker.

The scene is built with ``mujoco.MjSpec``: every drone is the robot file
(``models/quadrotor/quadrotor.xml``) attached under the name prefix ``uav{i}/``; nothing is
templated as text. This module and :mod:`oavc.plant` are the only ones importing mujoco.

Collision filtering (MuJoCo tests ``contype_a & conaffinity_b or contype_b & conaffinity_a``):

============  =======  ===========  =========================================
geom          contype  conaffinity  collides with
============  =======  ===========  =========================================
drone parts   1        1            other drones, obstacles, floor
obstacle      0        1            drones only (0 & 1 = 0 with each other)
floor         0        1            drones only
target        0        0            nothing
visual geoms  0        0            nothing
============  =======  ===========  =========================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np

from oavc.paths import quadrotor_xml
from oavc.validation import check_bounds, check_obstacles

DRONE_BODY = "cf2"  # name of the free body in the robot file
ROTOR_COUNT = 4
ENVIRONMENT_CONTYPE = 0
ENVIRONMENT_CONAFFINITY = 1
TARGET_MARKER_RADIUS = 0.04  # m, visual only
FLOOR_MARGIN = 2.0  # m of floor beyond the arena bounds


@dataclass(frozen=True, eq=False)
class World:
    """A compiled scene and the ids needed to read it.

    Attributes
    ----------
    model : mujoco.MjModel
        The scene with the robot's four site actuators per drone (``actuation="actuators"``),
        compiled when first asked for (a property: the loop's ``"xfrc"`` plant never needs it).
    model_xfrc : mujoco.MjModel
        The same scene without actuators (``actuation="xfrc"``: rotor forces are written to
        ``xfrc_applied``). Body, geom, joint and site ids are identical to ``model``'s.
    bounds : tuple of float
        Arena (xmin, ymin, xmax, ymax), m.
    altitude : float
        Flight altitude, m.
    obstacles : np.ndarray
        Cylinders, rows (x, y, R), m, shape (m, 3).
    obstacle_height : float
        Height of every cylinder, m.
    drone_starts : np.ndarray
        Start positions (x, y), m, shape (n, 2); drones start at ``altitude``.
    target_xy : np.ndarray
        Initial target marker position, m, shape (2,).
    drone_names : tuple of str
        Name prefix of each drone without the slash (``"uav0"``, ...).
    drone_body_ids : np.ndarray
        Body id of each drone, shape (n,).
    drone_geom_ids : tuple of np.ndarray
        Collision geom ids of each drone.
    drone_qpos_adr, drone_qvel_adr : np.ndarray
        Address of each drone's free joint in qpos (7 values) and qvel (6 values), shape (n,).
    rotor_site_ids : np.ndarray
        Site ids of ``thrust1..4`` of each drone, shape (n, 4).
    actuator_ids : np.ndarray
        Actuator ids of ``motor1..4`` of each drone in ``model``, shape (n, 4) (a property, as
        ``model``).
    obstacle_geom_ids : np.ndarray
        Geom id of each obstacle, shape (m,).
    floor_geom_id : int
        Geom id of the floor.
    target_body_id, target_mocap_id : int
        Body id and mocap index of the target marker.
    geom_drone : np.ndarray
        For every geom of the model, the index of the drone it belongs to, or -1; shape (ngeom,).
    geom_obstacle : np.ndarray
        For every geom, the obstacle index, or -1; shape (ngeom,).
    geom_names : tuple of str
        Name of every geom.
    drone_scales : np.ndarray or None
        Length scale of each drone (:func:`scale_robot`), shape (n,); None: every drone is the
        robot file's.
    """

    model_xfrc: mujoco.MjModel
    bounds: tuple[float, float, float, float]
    altitude: float
    obstacles: np.ndarray
    obstacle_height: float
    drone_starts: np.ndarray
    target_xy: np.ndarray
    drone_names: tuple[str, ...]
    drone_body_ids: np.ndarray
    drone_geom_ids: tuple[np.ndarray, ...]
    drone_qpos_adr: np.ndarray
    drone_qvel_adr: np.ndarray
    rotor_site_ids: np.ndarray
    obstacle_geom_ids: np.ndarray
    floor_geom_id: int
    target_body_id: int
    target_mocap_id: int
    geom_drone: np.ndarray
    geom_obstacle: np.ndarray
    geom_names: tuple[str, ...]
    drone_scales: np.ndarray | None = None
    actuated: _Actuated | None = field(default=None, repr=False)  # model, actuator_ids

    @property
    def model(self) -> mujoco.MjModel:
        """The scene with actuators, compiled on first use (the same model every time)."""
        return self.actuated.model()

    @property
    def actuator_ids(self) -> np.ndarray:
        """Actuator ids of ``motor1..4`` of each drone in :attr:`model`, shape (n, 4)."""
        return self.actuated.actuator_ids(self.drone_names)

    def rotor_actuators(self, drone: int) -> mujoco.MjModel | tuple[mujoco.MjModel, np.ndarray]:
        """A compiled model holding drone ``drone``'s four rotor actuators and their ids in it:
        :attr:`model` if it is compiled already, else the robot alone at that drone's scale
        (its actuators' gear, ctrlrange, dyntype and dynprm are the scene's, copied from the
        same robot spec), compiled once per scale."""
        if self.actuated.compiled:
            return self.model, self.actuator_ids[drone]
        scale = 1.0 if self.drone_scales is None else float(self.drone_scales[drone])
        return self.actuated.robot_alone(scale)

    @property
    def n_drones(self) -> int:
        """Number of drones."""
        return len(self.drone_names)

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles."""
        return len(self.obstacles)


def build_world(
    bounds,
    altitude: float,
    obstacles,
    drone_starts,
    target_xy,
    obstacle_height: float | None = None,
    *,
    robot_xml: str | Path | None = None,
    timestep: float | None = None,
    drone_radii=None,
) -> World:
    """Build and compile the scene of a run.

    Parameters
    ----------
    bounds : array_like
        Arena (xmin, ymin, xmax, ymax), m, shape (4,).
    altitude : float
        Flight altitude, m (> 0); every drone starts level at (x, y, altitude).
    obstacles : array_like
        Cylinders, rows (x, y, R), m, shape (m, 3); may be empty and may overlap.
    drone_starts : array_like
        Start positions (x, y) inside the bounds, m, shape (n, 2), n >= 1.
    target_xy : array_like
        Target marker position, m, shape (2,).
    obstacle_height : float, optional
        Cylinder height, m; default ``max(3 * altitude, 3.0)``. Must exceed the altitude by at
        least 0.5 m so that flying over an obstacle is impossible.
    robot_xml : str or Path, optional
        Robot file to stamp; default the bundled quadrotor.
    timestep : float, optional
        Physics step, s; default the robot file's (0.002 s).
    drone_radii : array_like, optional
        Collision radius r_i > 0 of each drone, m, shape (n,) (``[agents] radius``): drone i is
        the robot scaled by :func:`scale_robot` with L_i = r_i / r, r the robot file's collision
        radius (:func:`robot_collision_radius`). None, or every L_i exactly 1: the robot file
        as it is (the same compiled model bit for bit).

    Returns
    -------
    World
        The compiled scene with its id tables.

    Raises
    ------
    ValueError
        On malformed or impossible input.
    """
    bounds_arr = np.array(check_bounds(bounds))
    altitude = _check_positive("altitude", altitude)
    obstacles_arr = check_obstacles(obstacles, allow_zero_radius=False)
    starts = _check_starts(drone_starts, bounds_arr)
    target = _check_point("target_xy", target_xy)
    height = _check_height(obstacle_height, altitude)
    robot = mujoco.MjSpec.from_file(str(robot_xml or quadrotor_xml()))
    if timestep is not None:
        robot.option.timestep = _check_positive("timestep", timestep)
    scales = None
    if drone_radii is not None:
        radii = _check_radii(drone_radii, len(starts))
        scales = _check_scales(radii / robot_collision_radius(robot), len(starts))
    args = (robot, bounds_arr, altitude, obstacles_arr, starts, target, height)
    model_xfrc = _compile_scene(*args, with_actuators=False, scales=scales)
    actuated = _Actuated(lambda: _compile_scene(*args, with_actuators=True, scales=scales), robot)
    world = _index_world(
        model_xfrc, actuated, bounds_arr, altitude, obstacles_arr, height, starts, target
    )
    return world if scales is None else replace(world, drone_scales=scales)


def _compile_scene(
    robot: mujoco.MjSpec,
    bounds: np.ndarray,
    altitude: float,
    obstacles: np.ndarray,
    starts: np.ndarray,
    target: np.ndarray,
    height: float,
    *,
    with_actuators: bool,
    scales: np.ndarray | None = None,
) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.modelname = "oavc_world"
    spec.option.timestep = robot.option.timestep
    spec.option.gravity = robot.option.gravity
    spec.option.integrator = robot.option.integrator
    spec.stat.extent = float(max(bounds[2] - bounds[0], bounds[3] - bounds[1]))
    _add_environment(spec, bounds, obstacles, height)
    _attach_drones(spec, _drone_spec(robot, with_actuators), starts, altitude, scales)
    _add_target(spec, target, altitude)
    return spec.compile()


def _add_environment(
    spec: mujoco.MjSpec, bounds: np.ndarray, obstacles: np.ndarray, height: float
) -> None:
    world = spec.worldbody
    centre = [(bounds[0] + bounds[2]) / 2, (bounds[1] + bounds[3]) / 2, 0.0]
    half = [(bounds[2] - bounds[0]) / 2 + FLOOR_MARGIN, (bounds[3] - bounds[1]) / 2 + FLOOR_MARGIN]
    world.add_light(name="sun", pos=[centre[0], centre[1], 3 * height], dir=[0, 0, -1])
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=centre,
        size=[half[0], half[1], 0.1],
        rgba=[0.35, 0.4, 0.45, 1.0],
        contype=ENVIRONMENT_CONTYPE,
        conaffinity=ENVIRONMENT_CONAFFINITY,
    )
    for index, (x, y, radius) in enumerate(obstacles):
        world.add_geom(
            name=f"obstacle{index}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[x, y, height / 2],
            size=[radius, height / 2, 0.0],
            rgba=[0.55, 0.5, 0.45, 1.0],
            contype=ENVIRONMENT_CONTYPE,
            conaffinity=ENVIRONMENT_CONAFFINITY,
        )


def _drone_spec(robot: mujoco.MjSpec, with_actuators: bool) -> mujoco.MjSpec:
    """The robot as it is stamped into a scene: no keyframes, and no actuators if not wanted."""
    child = robot.copy()
    for key in list(child.keys):  # the robot's keyframes describe the robot alone
        child.delete(key)
    if not with_actuators:
        for actuator in list(child.actuators):
            child.delete(actuator)
    return child


def _attach_drones(
    spec: mujoco.MjSpec,
    drone: mujoco.MjSpec,
    starts: np.ndarray,
    altitude: float,
    scales: np.ndarray | None = None,
) -> None:
    """Stamp drone i at ``(starts[i], altitude)``, level, its names prefixed ``uav{i}/``.

    ``MjSpec.attach`` costs time in proportion to the spec attached to, so attaching n drones
    one by one to the scene costs O(n^2): 29 s for 1,000 drones. Instead the drones are attached
    along their decimal digits: drone 735 is attached (prefix ``5/``) to a block of 10, that
    block (prefix ``3``) to a block of 100, that one (prefix ``uav7``) to the scene, so its names
    are ``uav735/...`` as before and the drones (their bodies, joints, actuators) come in the
    same order, 0 to n - 1: the compiled model is the same, in O(n log n). Drone i is scaled by
    ``scales[i]`` (:func:`scale_robot`) unless that is exactly 1.
    """
    n = len(starts)

    def stamped(i: int) -> mujoco.MjSpec:
        child = drone.copy()
        if scales is not None and scales[i] != 1.0:
            scale_robot(child, float(scales[i]))
        body = child.body(DRONE_BODY)
        body.pos = [float(starts[i, 0]), float(starts[i, 1]), altitude]
        body.quat = [1.0, 0.0, 0.0, 0.0]
        return child

    def block(lead: int, digits: int) -> mujoco.MjSpec:
        """Drones ``lead * 10**digits + j`` (j < 10**digits, those < n), names ``{j}/...``
        with j written with ``digits`` digits."""
        part = mujoco.MjSpec()
        for d in range(10):
            first = (lead * 10 + d) * 10 ** (digits - 1)
            if first >= n:
                break
            if digits == 1:
                _attach(part, stamped(first), f"{d}/")
            else:
                _attach(part, block(lead * 10 + d, digits - 1), f"{d}")
        return part

    for i in range(min(n, 10)):
        _attach(spec, stamped(i), f"uav{i}/")
    digits = 1
    while 10**digits < n:  # the drones with digits + 1 decimal digits, by leading digit
        for lead in range(1, 10):
            if lead * 10**digits >= n:
                break
            _attach(spec, block(lead, digits), f"uav{lead}")
        digits += 1


def scale_robot(robot: mujoco.MjSpec, scale: float) -> None:
    """Scale the quadrotor ``robot`` (a spec, in place) to ``scale`` times its length.

    The scaling law (models/quadrotor/SCALING.md gives the sources): geometric similarity with
    the thrust-to-weight ratio kept, as in Mahony, Kumar and Corke, "Multirotor aerial vehicles:
    modeling, estimation, and control of quadrotor", IEEE Robotics & Automation Magazine 19(3),
    2012, and Kumar and Michael, "Opportunities and challenges with autonomous micro aerial
    vehicles", IJRR 31(11), 2012 (length L: mass ~ L^3, inertia ~ L^5):

    * lengths x L: every geom's position and size (collision and visual: the collision radius
      scales by L exactly), every site's position and size, capsule end points;
    * mass x L^3 (constant density), inertia diagonal x L^5;
    * rotor thrust limit (``ctrlrange``) x L^3: the same thrust-to-weight ratio, so the same
      acceleration and tilt limits;
    * yaw reaction torque per thrust (``gear[5]``, a length) x L: yaw moment ~ L^4;
    * motor time constant unchanged (a stated choice: Froude similarity would give ~ L^0.5; the
      flight controller's own motor model then stays the nominal one).

    Parameters
    ----------
    robot : mujoco.MjSpec
        The robot file's spec (or a copy): one free body with geoms, sites and site actuators.
    scale : float
        L > 0.
    """
    length, mass, inertia = scale, scale**3, scale**5
    for body in robot.bodies:
        if body.name == "world":
            continue
        body.mass = body.mass * mass
        body.inertia = np.asarray(body.inertia) * inertia
        body.ipos = np.asarray(body.ipos) * length
    for geom in robot.geoms:
        geom.pos = np.asarray(geom.pos) * length
        geom.size = np.asarray(geom.size) * length
        fromto = np.asarray(geom.fromto, dtype=float)
        if np.all(np.isfinite(fromto)) and np.any(fromto != 0):
            geom.fromto = fromto * length
    for site in robot.sites:
        site.pos = np.asarray(site.pos) * length
        site.size = np.asarray(site.size) * length
    for actuator in robot.actuators:
        actuator.ctrlrange = np.asarray(actuator.ctrlrange) * mass
        gear = np.asarray(actuator.gear, dtype=float).copy()
        gear[5] *= length
        actuator.gear = gear


def robot_collision_radius(robot: mujoco.MjSpec) -> float:
    """Horizontal extent of the robot's collision geoms about its centre of mass, m (the
    Crazyflie's 0.0693 m for the bundled file)."""
    model = robot.copy().compile()
    body = model.body(DRONE_BODY).id
    colliding = (model.geom_bodyid == body) & (
        (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    )
    return collision_radius(model, np.flatnonzero(colliding), model.body_ipos[body])


def collision_radius(model: mujoco.MjModel, geom_ids: np.ndarray, centre: np.ndarray) -> float:
    """Horizontal extent of a set of body geoms about ``centre`` (body frame), m.

    Spheres, z-axis cylinders and capsules and axis-aligned boxes are exact; any other geom
    counts with its bounding sphere (conservative).
    """
    extent = 0.0
    for geom in geom_ids:
        offset = model.geom_pos[geom] - centre
        size = model.geom_size[geom]
        aligned = np.allclose(model.geom_quat[geom], [1, 0, 0, 0])
        kind = model.geom_type[geom]
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            reach = np.hypot(offset[0], offset[1]) + size[0]
        elif aligned and kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            reach = np.hypot(offset[0], offset[1]) + size[0]
        elif aligned and kind == mujoco.mjtGeom.mjGEOM_BOX:
            reach = np.hypot(abs(offset[0]) + size[0], abs(offset[1]) + size[1])
        else:
            reach = np.hypot(offset[0], offset[1]) + model.geom_rbound[geom]
        extent = max(extent, float(reach))
    return extent


def _check_radii(radii, n: int) -> np.ndarray:
    array = np.asarray(radii, dtype=float).reshape(-1)
    if array.shape != (n,) or not np.all(np.isfinite(array)) or not np.all(array > 0):
        raise ValueError(f"drone_radii must be {n} finite numbers > 0, got {radii!r}")
    return array


def _check_scales(scales, n: int) -> np.ndarray | None:
    if scales is None:
        return None
    array = np.asarray(scales, dtype=float).reshape(-1)
    if array.shape != (n,) or not np.all(np.isfinite(array)) or not np.all(array > 0):
        raise ValueError(f"drone_scales must be {n} finite numbers > 0, got {scales!r}")
    return None if np.all(array == 1.0) else array


def _attach(parent: mujoco.MjSpec, child: mujoco.MjSpec, prefix: str) -> None:
    parent.attach(child, frame=parent.worldbody.add_frame(), prefix=prefix)


def _add_target(spec: mujoco.MjSpec, target: np.ndarray, altitude: float) -> None:
    body = spec.worldbody.add_body(name="target", mocap=True, pos=[target[0], target[1], altitude])
    body.add_geom(
        name="target_marker",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[TARGET_MARKER_RADIUS, 0.0, 0.0],
        rgba=[1.0, 0.85, 0.1, 0.9],
        contype=0,
        conaffinity=0,
        group=1,
    )


class _Actuated:
    """The scene with actuators (:attr:`World.model`), compiled on first use, and its ids."""

    def __init__(self, compile_scene: Callable[[], mujoco.MjModel], robot: mujoco.MjSpec):
        self._compile = compile_scene
        self._robot = robot
        self._model: mujoco.MjModel | None = None
        self._ids: np.ndarray | None = None
        self._alone: dict[float, tuple[mujoco.MjModel, np.ndarray]] = {}

    @property
    def compiled(self) -> bool:
        return self._model is not None

    def model(self) -> mujoco.MjModel:
        if self._model is None:
            self._model = self._compile()
        return self._model

    def actuator_ids(self, names: tuple[str, ...]) -> np.ndarray:
        if self._ids is None:
            model = self.model()
            motor = [[f"{name}/motor{k + 1}" for k in range(ROTOR_COUNT)] for name in names]
            self._ids = np.array([[model.actuator(a).id for a in row] for row in motor], int)
        return self._ids

    def robot_alone(self, scale: float) -> tuple[mujoco.MjModel, np.ndarray]:
        if scale not in self._alone:
            robot = _drone_spec(self._robot, with_actuators=True)
            if scale != 1.0:
                scale_robot(robot, scale)
            model = robot.compile()
            ids = np.array([model.actuator(f"motor{k + 1}").id for k in range(ROTOR_COUNT)])
            self._alone[scale] = (model, ids)
        return self._alone[scale]


def _index_world(
    model: mujoco.MjModel,
    actuated: _Actuated,
    bounds: np.ndarray,
    altitude: float,
    obstacles: np.ndarray,
    height: float,
    starts: np.ndarray,
    target: np.ndarray,
) -> World:
    n = len(starts)
    names = tuple(f"uav{i}" for i in range(n))
    body_ids = np.array([model.body(f"{name}/{DRONE_BODY}").id for name in names], dtype=int)
    body_drone = np.full(model.nbody, -1, dtype=int)  # the drone whose free body it is
    body_drone[body_ids] = np.arange(n)
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    geom_drone = np.where(colliding, body_drone[model.geom_bodyid], -1)
    ids = np.flatnonzero(geom_drone >= 0)  # ascending, so each drone's own ascending
    order = np.argsort(geom_drone[ids], kind="stable")
    drone_geoms = np.split(ids[order], np.cumsum(np.bincount(geom_drone[ids], minlength=n))[:-1])
    obstacle_ids = np.array([model.geom(f"obstacle{j}").id for j in range(len(obstacles))], int)
    geom_obstacle = np.full(model.ngeom, -1, dtype=int)
    geom_obstacle[obstacle_ids] = np.arange(len(obstacles))
    joint_ids = model.body_jntadr[body_ids]
    rotor = [[f"{name}/thrust{k + 1}" for k in range(ROTOR_COUNT)] for name in names]
    target_body = model.body("target").id
    return World(
        model_xfrc=model,
        bounds=tuple(float(v) for v in bounds),
        altitude=altitude,
        obstacles=obstacles,
        obstacle_height=height,
        drone_starts=starts,
        target_xy=target,
        drone_names=names,
        drone_body_ids=body_ids,
        drone_geom_ids=tuple(drone_geoms),
        drone_qpos_adr=model.jnt_qposadr[joint_ids].astype(int),
        drone_qvel_adr=model.jnt_dofadr[joint_ids].astype(int),
        rotor_site_ids=np.array([[model.site(s).id for s in row] for row in rotor], dtype=int),
        obstacle_geom_ids=obstacle_ids,
        floor_geom_id=int(model.geom("floor").id),
        target_body_id=int(target_body),
        target_mocap_id=int(model.body_mocapid[target_body]),
        geom_drone=geom_drone,
        geom_obstacle=geom_obstacle,
        geom_names=_names(model, model.name_geomadr),
        actuated=actuated,
    )


def _names(model: mujoco.MjModel, addresses: np.ndarray) -> tuple[str, ...]:
    """The names starting at ``addresses`` in the model's NUL-separated name buffer (as
    ``model.geom(g).name`` and the like)."""
    buffer = bytes(model.names)
    return tuple(buffer[a : buffer.index(b"\0", a)].decode() for a in addresses.tolist())


def _finite_array(name: str, value, shape_tail: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric, got {value!r}") from None
    if array.size == 0 and len(shape_tail) == 1:
        array = array.reshape(0, *shape_tail)
    expected_ndim = len(shape_tail) + 1
    if array.ndim != expected_ndim or array.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (k, {shape_tail[0]}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def _check_positive(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (np.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return number


def _check_starts(starts, bounds: np.ndarray) -> np.ndarray:
    array = _finite_array("drone_starts", starts, (2,))
    if len(array) == 0:
        raise ValueError("drone_starts must hold at least one drone")
    inside = (array >= bounds[:2]) & (array <= bounds[2:])
    if not np.all(inside):
        bad = int(np.flatnonzero(~inside.all(axis=1))[0])
        raise ValueError(f"drone_starts[{bad}] = {array[bad].tolist()} is outside the bounds")
    return array


def _check_point(name: str, point) -> np.ndarray:
    array = np.array(point, dtype=float)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 2 finite numbers (x, y), got {point!r}")
    return array


def _check_height(obstacle_height, altitude: float) -> float:
    if obstacle_height is None:
        return max(3.0 * altitude, 3.0)
    height = _check_positive("obstacle_height", obstacle_height)
    if height < altitude + 0.5:
        raise ValueError(
            f"obstacle_height {height} m must exceed the altitude {altitude} m by >= 0.5 m"
        )
    return height
