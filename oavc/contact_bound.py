"""Skip MuJoCo's contact detection on the physics steps where no collision geom can touch.

MuJoCo creates a contact only between geoms closer than their margins (0 in the bundled scene).
With no contact there are no constraint rows, so a step with ``mjDSBL_CONTACT`` set is the same
step, bit for bit, whenever detection would have found nothing (``mj_collision`` still clears the
contact and constraint arrays; every other use of the flag is guarded by ``ncon == 0`` too).
Detection costs over half of ``mj_step`` in a scene of drones among pillars, so
:class:`ContactGate` sets the flag on the steps where a conservative test proves that nothing
can touch, and clears it on the others.

The test, on the ``qpos`` the next ``mj_step1`` will use (:func:`_may_touch`):

* each drone is a sphere about its free body's origin (the position in ``qpos``) of radius
  ``max(|geom pos| + geom_rbound + margin + gap)`` over its collision geoms, plus ``epsilon``;
* static geoms of the world body: a plane is a half-space (signed distance along its normal), any
  other geom a vertical column about its centre of its horizontal extent (exact for z-aligned
  cylinders, capsules, boxes and spheres, ``geom_rbound`` otherwise): a horizontal-distance test,
  conservative at any height. The columns sit in a uniform grid built once;
* drone pairs: sorted along x (an insertion sort of the previous order: drones move little per
  step), swept with the largest reach.

Anything the bound does not cover (collision geoms on other bodies, mocap bodies, flexes,
explicit contact pairs, the margin override) turns the gate off: every step then detects contacts
as before. A non-finite or huge ``qpos``/``qvel`` (MuJoCo would reset the state before detecting)
never skips.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import njit

EPSILON = 1e-4  # m added to every reach: far above rounding and the convex solvers' tolerance
CONTACT_FLAG = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
MAX_VALUE = 1e10  # MuJoCo's mjMAXVAL: a larger |qpos| or |qvel| makes it reset the state
_DRONE_TYPES = frozenset(
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_MESH,
    )
)
_STATIC_TYPES = _DRONE_TYPES | {int(mujoco.mjtGeom.mjGEOM_PLANE)}


class ContactGate:
    """Sets ``mjDSBL_CONTACT`` in ``model.opt.disableflags`` for the steps that cannot touch.

    Use per :meth:`oavc.plant.Plant.step` call: :meth:`open` (reads the user's flags),
    :meth:`before_step` before each ``mj_step1``/``mj_step``, :meth:`close` (restores them).

    Parameters
    ----------
    model : mujoco.MjModel
        The compiled scene.
    data : mujoco.MjData
        Its data (``qpos``/``qvel`` are read live).
    drone_bodies : array_like
        Body ids of the drones (free bodies, children of the world).

    Attributes
    ----------
    active : bool
        Whether the bound covers the model (False: the gate never sets the flag).
    skipped, steps : int
        Steps the gate let skip detection, and steps it saw (statistics).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, drone_bodies):
        self._opt = model.opt
        tables = bound_tables(model, np.asarray(drone_bodies, dtype=int))
        self.active = tables is not None
        if tables is not None:  # the kernel's arguments (each one costs its call ~0.1 us)
            self._args = (data.qpos, data.qvel, *tables.packed())
        self._user = self._current = 0
        self.skipped = self.steps = 0

    def open(self) -> bool:
        """Start a step call: remember the user's flags; whether the gate acts in this call."""
        self._user = self._current = flags = self._opt.disableflags
        return self.active and not flags & CONTACT_FLAG

    def before_step(self) -> None:
        """Set or clear the flag for the next step from the current ``qpos`` (after :meth:`open`)."""
        touch = _may_touch_packed(*self._args)
        flags = self._user if touch else self._user | CONTACT_FLAG
        self.steps += 1
        self.skipped += not touch
        if flags != self._current:
            self._opt.disableflags = self._current = flags

    @property
    def skipping(self) -> bool:
        """Whether the next step skips detection (after :meth:`before_step`)."""
        return bool(self._current & CONTACT_FLAG)

    def count(self, skipped: int) -> None:
        """Count ``skipped`` steps that compiled code checked with the same bound (its flag
        left set) in the statistics."""
        self.steps += skipped
        self.skipped += skipped

    def close(self) -> None:
        """End a step call: the user's flags again (always written: an interrupt between
        :meth:`before_step`'s write and its bookkeeping cannot leave detection off)."""
        self._opt.disableflags = self._current = self._user


class BoundTables:
    """The arrays :func:`_may_touch` reads (built once by :func:`bound_tables`).

    Attributes
    ----------
    adr : np.ndarray
        qpos address of each drone's free joint, shape (n,).
    radius : np.ndarray
        Each drone's bounding radius plus ``epsilon``, m, shape (n,).
    planes : np.ndarray
        Rows (normal x, y, z, offset): a drone is clear of the plane if
        ``normal . centre - offset > radius``, shape (k, 4).
    columns : np.ndarray
        Rows (x, y, horizontal radius) of the static non-plane geoms, m, shape (m, 3).
    grid : np.ndarray
        (x0, y0, cell size, cells along x, cells along y), shape (5,).
    cell_start, cell_items : np.ndarray
        The columns that may reach a drone centred in cell ``c`` (row-major, ``iy * nx + ix``):
        ``cell_items[cell_start[c]:cell_start[c + 1]]``.
    order, keys : np.ndarray
        Scratch of the drone sort (its order is kept from step to step).
    """

    def __init__(self, adr, radius, planes, columns, grid, cell_start, cell_items):
        self._floats = np.concatenate(
            [[len(adr), len(planes), len(columns)], grid, radius, planes.ravel(),
             columns.ravel(), np.zeros(len(adr))]
        )  # fmt: skip
        order = np.arange(len(adr), dtype=np.int64)
        self._ints = np.concatenate([adr, order, cell_start, cell_items]).astype(np.int64)
        # views into the packed arrays: the kernel's slicing, run by numpy here
        (
            self.adr, self.radius, self.planes, self.columns, self.grid, self.cell_start,
            self.cell_items, self.order, self.keys,
        ) = _unpack.py_func(self._ints, self._floats)  # fmt: skip

    def packed(self) -> tuple[np.ndarray, np.ndarray]:
        """The tables as two arrays (int64, float64) for :func:`_may_touch_packed`; the
        attributes are views into them."""
        return self._ints, self._floats


def bound_tables(
    model: mujoco.MjModel, drone_bodies: np.ndarray, epsilon: float = EPSILON
) -> BoundTables | None:
    """The bound's tables read from the compiled ``model``; None if it does not cover the model.

    Parameters
    ----------
    model : mujoco.MjModel
        The compiled scene.
    drone_bodies : np.ndarray
        Body ids of the drones, shape (n,).
    epsilon : float
        Safety distance added to every drone's reach, m.
    """
    if (
        model.nflex
        or model.npair
        or model.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_OVERRIDE)
        # RK4 detects contacts again at its intermediate states, which the bound never sees
        or model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        or len(drone_bodies) == 0
    ):
        return None
    colliding = np.flatnonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    reach = model.geom_margin + np.maximum(model.geom_gap, 0.0)  # a contact within margin counts
    body_of = model.geom_bodyid
    drone_index = {int(b): i for i, b in enumerate(drone_bodies)}
    radius = np.zeros(len(drone_bodies))
    planes, columns = [], []
    for g in colliding:
        body, kind = int(body_of[g]), int(model.geom_type[g])
        if body in drone_index:
            if kind not in _DRONE_TYPES or not model.geom_rbound[g] > 0:
                return None
            extent = np.linalg.norm(model.geom_pos[g]) + model.geom_rbound[g] + reach[g]
            i = drone_index[body]
            radius[i] = max(radius[i], float(extent))
        elif body == 0 and kind in _STATIC_TYPES:
            if kind == mujoco.mjtGeom.mjGEOM_PLANE:
                normal = _rotation(model.geom_quat[g])[:, 2]
                offset = float(normal @ model.geom_pos[g]) + reach[g]
                planes.append((*normal, offset))
            else:
                x, y = model.geom_pos[g, :2]
                columns.append((x, y, _horizontal_extent(model, g) + reach[g]))
        else:
            return None
    for body in drone_bodies:  # one free joint, at the world's child (its qpos is its frame)
        joint = model.body_jntadr[body]
        if (
            model.body_jntnum[body] != 1
            or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE
            or model.body_parentid[body] != 0
            or model.body_mocapid[body] != -1
        ):
            return None
    adr = model.jnt_qposadr[model.body_jntadr[drone_bodies]].astype(np.int64)
    radius = radius + epsilon
    columns_arr = np.array(columns, dtype=float).reshape(-1, 3)
    grid, cell_start, cell_items = column_grid(columns_arr, float(radius.max()) + epsilon)
    return BoundTables(
        adr, radius, np.array(planes, dtype=float).reshape(-1, 4), columns_arr,
        grid, cell_start, cell_items,
    )  # fmt: skip


def column_grid(columns: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A uniform grid of the columns (x, y, radius): cell ``c`` lists every column whose disc
    grown by ``reach`` overlaps it (so a centre in cell ``c`` within ``radius + reach`` of a
    column's axis finds it there); a centre outside the grid reaches no column.

    Returns
    -------
    grid : np.ndarray
        (x0, y0, cell size, nx, ny), shape (5,).
    cell_start, cell_items : np.ndarray
        CSR lists of column indices per cell, int64.
    """
    if len(columns) == 0:
        return np.array([0.0, 0.0, 1.0, 0.0, 0.0]), np.zeros(1, np.int64), np.zeros(0, np.int64)
    grown = columns[:, 2] + reach
    low = (columns[:, :2] - grown[:, None]).min(axis=0)
    high = (columns[:, :2] + grown[:, None]).max(axis=0)
    span = np.maximum(high - low, 1e-9)
    # cells about the size of a grown column (each spans <= 2 x 2 cells), not more than ~4 m
    size = max(2.0 * float(grown.max()), math.sqrt(float(span[0] * span[1]) / (4 * len(columns))))
    nx, ny = (int(v) + 1 for v in np.floor(span / size))
    lo_ix = np.floor((columns[:, 0] - grown - low[0]) / size).astype(int)
    hi_ix = np.floor((columns[:, 0] + grown - low[0]) / size).astype(int)
    lo_iy = np.floor((columns[:, 1] - grown - low[1]) / size).astype(int)
    hi_iy = np.floor((columns[:, 1] + grown - low[1]) / size).astype(int)
    lists: list[list[int]] = [[] for _ in range(nx * ny)]
    for j in range(len(columns)):
        for iy in range(max(lo_iy[j], 0), min(hi_iy[j], ny - 1) + 1):
            for ix in range(max(lo_ix[j], 0), min(hi_ix[j], nx - 1) + 1):
                lists[iy * nx + ix].append(j)
    cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
    cell_start[1:] = np.cumsum([len(cell) for cell in lists])
    cell_items = np.array([j for cell in lists for j in cell], dtype=np.int64)
    return np.array([low[0], low[1], size, nx, ny]), cell_start, cell_items


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quaternion, dtype=float))
    return matrix.reshape(3, 3)


def _horizontal_extent(model: mujoco.MjModel, geom: int) -> float:
    """Horizontal reach of a static geom about its centre, m: exact for z-aligned (identity
    quaternion) spheres, cylinders, capsules and boxes, its bounding sphere otherwise."""
    size, kind = model.geom_size[geom], int(model.geom_type[geom])
    aligned = bool(np.all(model.geom_quat[geom] == (1.0, 0.0, 0.0, 0.0)))
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE or (
        aligned and kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE)
    ):
        return float(size[0])
    if aligned and kind == mujoco.mjtGeom.mjGEOM_BOX:
        return float(math.hypot(size[0], size[1]))
    return float(model.geom_rbound[geom])


@njit(cache=True)
def _unpack(ints, floats):  # pragma: no cover - compiled
    """The views of :class:`BoundTables` into its packed arrays: floats hold (n, k, m), the grid
    (5), radius (n), planes (4 k), columns (3 m), keys (n); ints hold adr (n), order (n),
    cell_start (cells + 1), cell_items."""
    n, k, m = int(floats[0]), int(floats[1]), int(floats[2])
    grid = floats[3:8]
    cells = int(grid[3]) * int(grid[4])
    radius = floats[8 : 8 + n]
    planes = floats[8 + n : 8 + n + 4 * k].reshape((k, 4))
    columns = floats[8 + n + 4 * k : 8 + n + 4 * k + 3 * m].reshape((m, 3))
    keys = floats[8 + n + 4 * k + 3 * m :]
    adr, order = ints[:n], ints[n : 2 * n]
    cell_start = ints[2 * n : 2 * n + cells + 1]
    cell_items = ints[2 * n + cells + 1 :]
    return adr, radius, planes, columns, grid, cell_start, cell_items, order, keys


@njit(cache=True)
def _may_touch_packed(qpos, qvel, ints, floats):  # pragma: no cover - compiled
    """:func:`_may_touch` on the packed tables (:meth:`BoundTables.packed`)."""
    adr, radius, planes, columns, grid, cell_start, cell_items, order, keys = _unpack(ints, floats)
    return _may_touch(
        qpos, qvel, adr, radius, planes, columns, grid, cell_start, cell_items, order, keys
    )


@njit(cache=True)
def _may_touch(
    qpos, qvel, adr, radius, planes, columns, grid, cell_start, cell_items, order, keys
):  # pragma: no cover - compiled; tested against mj_collision and a numpy reference
    """False only if no drone's sphere reaches a plane, a column or another drone's sphere
    (and ``qpos``, ``qvel`` are finite and within MuJoCo's bounds); True otherwise."""
    bad = 0  # counted, not returned at the first: a loop without exits runs ~4x faster
    for i in range(qpos.shape[0]):
        bad += not abs(qpos[i]) <= MAX_VALUE  # NaN too
    for i in range(qvel.shape[0]):
        bad += not abs(qvel[i]) <= MAX_VALUE
    if bad:
        return True
    n = adr.shape[0]
    for d in range(n):  # planes
        a = adr[d]
        for k in range(planes.shape[0]):
            height = planes[k, 0] * qpos[a] + planes[k, 1] * qpos[a + 1]
            height += planes[k, 2] * qpos[a + 2]
            if not height - planes[k, 3] > radius[d]:
                return True
    x0, y0, size, nx, ny = grid[0], grid[1], grid[2], int(grid[3]), int(grid[4])
    for d in range(n):  # columns in the drone's cell
        x, y = qpos[adr[d]], qpos[adr[d] + 1]
        fx, fy = (x - x0) / size, (y - y0) / size
        if fx < 0.0 or fy < 0.0 or fx >= nx or fy >= ny:
            continue
        cell = int(fy) * nx + int(fx)
        for c in range(cell_start[cell], cell_start[cell + 1]):
            j = cell_items[c]
            dx, dy = x - columns[j, 0], y - columns[j, 1]
            reach = radius[d] + columns[j, 2]
            if not dx * dx + dy * dy > reach * reach:
                return True
    for d in range(n):  # drone pairs: sort along x (insertion: the order of the last step)
        keys[d] = qpos[adr[d]]
    largest = 0.0
    for d in range(n):
        largest = max(largest, radius[d])
    for a in range(1, n):
        item = order[a]
        key = keys[item]
        b = a - 1
        while b >= 0 and keys[order[b]] > key:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = item
    for a in range(n):
        i = order[a]
        pi = adr[i]
        for b in range(a + 1, n):
            j = order[b]
            pj = adr[j]
            dx = qpos[pj] - qpos[pi]
            if dx > radius[i] + largest:
                break
            dy, dz = qpos[pj + 1] - qpos[pi + 1], qpos[pj + 2] - qpos[pi + 2]
            reach = radius[i] + radius[j]
            if not dx * dx + dy * dy + dz * dz > reach * reach:
                return True
    return False
