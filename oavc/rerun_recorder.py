"""Rerun recording of a run: the only module in oavc that imports rerun.

:class:`RerunRecorder` implements the :class:`oavc.recording.Recorder` protocol. Frames are
buffered in memory and sent in columns (``send_columns``) every ``flush_every`` seconds of
simulated time and at :meth:`RerunRecorder.end`, so a killed run loses at most that much. The
file is written as ``NAME.partial.rrd`` and renamed to its real name by ``end`` (which also runs
on an interrupt, an error and at interpreter exit): a run killed without warning leaves only the
``.partial.rrd`` file, readable up to its last flush.

Precision. Rerun stores positions as float32, whose steps are 6 cm at 1e6 m (coordinates may
reach 1e6), and its viewer draws each view in float32 in the frame of the view's origin. Drawn
in world coordinates (as a translation by the arena centre on ``world``'s children would have
it), the paper scenario shifted to 1e4 m already has blurred, faded lines in the top-down view
and at 1e6 m lines vanish or jag in 6 cm steps and hovering picks the wrong drone; at 1e3 m it
looks as at 0 (Rerun 0.41 web viewer, whole arena in view). So an arena reaching farther than
``WORLD_FRAME_LIMIT`` (100 m: a margin for zooming onto a 5 cm drone) from 0 is recorded
relative to its **origin**, the arena centre rounded to float32: everything under ``world/``
and ``top/map/`` is stored minus the origin (float32's relative precision over the arena's
extent: 1e-6 m over a 10 m arena, wherever it is), and the views (origins ``/world``, ``/top``)
draw, hover and show these coordinates relative to the arena centre. The first event line says
so and gives the centre; the origin is stored in float64 in the ``oavc`` property
(``origin_x``, ``origin_y``), and a static ``Transform3D`` translation by it on ``world``
itself keeps the shift in the transform hierarchy (the 3D view's own frame: not applied there,
checked in the viewer). A nearer arena has origin 0: stored, hovered and shown
coordinates are world coordinates (float32 steps <= 8e-6 m within 100 m).
:func:`oavc.inspect_rrd.inspect` adds the origin back (absent in older recordings: 0), so a
reader of the raw columns gets world coordinates as ``stored + origin``. Heights are not shifted.

Interrupts. A flush sends one batch of frames entity by entity; a KeyboardInterrupt in the middle
would leave some entities up to 2 s (``flush_every``) shorter than others while the summary
logged by ``end`` says the run ended normally. So the sections that write to the stream
(``begin``, a flush, the per-agent set-up, ``end``) hold SIGINT, SIGTERM and SIGHUP back (main
thread; signals that were ignored stay ignored) and deliver them once the section is complete:
the recording always holds every frame handed over before the interrupt, in every entity.

Entity layout (all temporal data on the ``sim_time`` timeline, a duration in seconds):

- ``world/bounds``, ``world/obstacles`` (static): arena outline and obstacle cylinders.
- ``world/drones`` (points) and ``world/drones/{i}`` (pose, ``Transform3D``) with a static
  child ``world/drones/{i}/body`` (two arms and four rotor circles, so rotation is visible).
- ``world/cells``, ``world/centroids``, ``world/waypoints``, ``world/mpc_paths`` at flight altitude.
- ``world/cell_overlaps``: red outlines of where two agents' cells overlap (the intersection of
  each overlapping pair, :mod:`oavc.overlap`), with every frame that carries cells (none: empty).
- ``world/target/{truth,measurements,estimate,covariance}`` (covariance: 2-sigma ellipse).
- ``world/sight/{visible,occluded}``: with ``[sensing] line_of_sight`` or ``target_range`` on,
  a segment from each drone to the target at every sensing tick, green where the drone could
  measure the target, red where an obstacle hid it or it was out of range (absent otherwise).
- ``world/contacts``: a marker per contact onset, with ``kind``, ``geom1``, ``geom2`` and
  ``penetration`` stored alongside; ``log/events``: the matching warning text log.
- ``top/map/...``: the same scene in 2D for the top-down view (``top/map`` flips y up).
- ``plots/...``: time series of the frame scalars.
- Recording property ``oavc``: scenario, seed, planner, controller, scenario text, rerun version,
  recording id, origin (``origin_x``, ``origin_y``, m); property ``summary``: the run summary as
  JSON (absent if the run died first).
"""

from __future__ import annotations

import atexit
import functools
import json
import math
import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from oavc.outputs import finite_json, signals_deferred
from oavc.overlap import intersection_polygon
from oavc.recording import Frame
from oavc.summary import RunStatus
from oavc.validation import check_bounds, check_obstacles

TIMELINE = "sim_time"
OBSTACLE_HEIGHT = 3.0  # m, drawn height of the obstacle cylinders
ARM_LENGTH = 0.046  # m, centre to rotor (Crazyflie 2.x class, drawn only)
ROTOR_RADIUS = 0.023  # m, drawn rotor circle
ELLIPSE_POINTS = 33  # closed 2-sigma ellipse outline
SIGMA_SCALE = 2.0

#: Frame scalar key -> entity path of its time series.
SCALAR_PATHS = {
    "cost": "plots/cost",
    "min_obstacle_clearance": "plots/clearance/obstacle",
    "min_agent_clearance": "plots/clearance/agent",
    "tracking_error": "plots/tracking_error",
    "mpc_solve_time": "plots/mpc/solve_time_ms",
    "mpc_fallbacks": "plots/mpc/fallbacks",
    "cell_overlaps": "plots/cell_overlaps",
}
_SCALAR_FACTORS = {"mpc_solve_time": 1e3}  # s -> ms

_TARGET_COLOR = (230, 40, 40)
_ESTIMATE_COLOR = (255, 170, 0)
_MEASUREMENT_COLOR = (150, 150, 150)
_CONTACT_COLOR = (255, 0, 255)
_OBSTACLE_COLOR = (110, 110, 120)
_OVERLAP_COLOR = (255, 0, 0)
_VISIBLE_COLOR = (40, 200, 80)  # drone -> target segments: measured
_OCCLUDED_COLOR = (220, 40, 40)  # hidden by an obstacle or out of range
#: Arenas within this distance of 0 (every bound), m, are recorded in world coordinates (origin 0).
WORLD_FRAME_LIMIT = 100.0


def _uninterrupted(method):
    """Run ``method`` inside :func:`oavc.outputs.signals_deferred`."""

    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with signals_deferred():
            return method(*args, **kwargs)

    return wrapper


def recording_origin(bounds: tuple) -> np.ndarray:
    """The origin of a recording's coordinates, m, (2,) (module docstring, "Precision").

    0 if every bound is within ``WORLD_FRAME_LIMIT`` of 0, else the arena centre rounded to
    float32 (exactly representable, so the float32 translation by it is exact).
    """
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    if max(abs(xmin), abs(ymin), abs(xmax), abs(ymax)) <= WORLD_FRAME_LIMIT:
        return np.zeros(2)
    centre = np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])
    return centre.astype(np.float32).astype(float)


def wxyz_to_xyzw(quaternions: np.ndarray) -> np.ndarray:
    """Convert quaternions from MuJoCo order (w, x, y, z) to Rerun order (x, y, z, w).

    The only place in oavc where the quaternion order changes.

    Parameters
    ----------
    quaternions : np.ndarray
        Quaternions, w first, shape (..., 4).

    Returns
    -------
    np.ndarray
        The same quaternions, w last, shape (..., 4).
    """
    quaternions = np.asarray(quaternions)
    if quaternions.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {quaternions.shape}")
    return quaternions[..., [1, 2, 3, 0]]


def agent_colors(n: int) -> np.ndarray:
    """One distinct colour per agent (golden-ratio hues).

    Parameters
    ----------
    n : int
        Number of agents.

    Returns
    -------
    np.ndarray
        RGB colours, uint8, shape (n, 3).
    """
    hue = (np.arange(n) * 0.618033988749895) % 1.0
    # HSV (h, s=0.75, v=0.95) -> RGB, vectorized
    k = (np.array([5.0, 3.0, 1.0]) + hue[:, None] * 6.0) % 6.0
    rgb = 0.95 - 0.95 * 0.75 * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return (rgb * 255).round().astype(np.uint8)


def covariance_ellipses(
    means: np.ndarray, covariances: np.ndarray, sigma: float = SIGMA_SCALE
) -> np.ndarray:
    """Closed outlines of the ``sigma`` ellipses of 2D Gaussians.

    Parameters
    ----------
    means : np.ndarray
        Means, m, shape (T, 2).
    covariances : np.ndarray
        Position covariances, m^2, shape (T, 2, 2); negative eigenvalues are clipped to 0.
    sigma : float
        Number of standard deviations.

    Returns
    -------
    np.ndarray
        Outline points, m, shape (T, ELLIPSE_POINTS, 2), first point repeated last.
    """
    sym = 0.5 * (covariances + np.swapaxes(covariances, -1, -2))
    eigenvalues, eigenvectors = np.linalg.eigh(sym)
    semi_axes = sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))  # (T, 2)
    angle = np.linspace(0.0, 2.0 * np.pi, ELLIPSE_POINTS)
    unit = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (P, 2)
    # point = mean + V diag(semi_axes) unit
    return means[:, None, :] + np.einsum("tij,tj,pj->tpi", eigenvectors, semi_axes, unit)


def _drone_body() -> list[np.ndarray]:
    """Two crossed arms and four rotor circles in the body frame, m (X configuration)."""
    diag = ARM_LENGTH / math.sqrt(2.0)
    rotors = np.array([[diag, diag], [-diag, diag], [-diag, -diag], [diag, -diag]])
    arms = [
        np.array([[rotors[0, 0], rotors[0, 1], 0.0], [rotors[2, 0], rotors[2, 1], 0.0]]),
        np.array([[rotors[1, 0], rotors[1, 1], 0.0], [rotors[3, 0], rotors[3, 1], 0.0]]),
    ]
    angle = np.linspace(0.0, 2.0 * np.pi, 17)
    circle = ROTOR_RADIUS * np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], -1)
    return arms + [circle + np.array([x, y, 0.005]) for x, y in rotors]


def _circle_outline(center: np.ndarray, radius: float, points: int = 33) -> np.ndarray:
    angle = np.linspace(0.0, 2.0 * np.pi, points)
    return center + radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def default_blueprint() -> rrb.Blueprint:
    """The default viewer layout: 3D scene, top-down 2D view, time series, event log."""
    plots = rrb.Grid(
        rrb.TimeSeriesView(origin="/plots/cost", name="cost H (m^2)"),
        rrb.TimeSeriesView(origin="/plots/clearance", name="min clearance (m)"),
        rrb.TimeSeriesView(origin="/plots/tracking_error", name="tracking error (m)"),
        rrb.TimeSeriesView(origin="/plots/mpc", name="MPC: solve time (ms), fallbacks"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="3D"),
                rrb.Tabs(
                    rrb.TextLogView(origin="/log", name="events"),
                    rrb.TextDocumentView(origin="/scenario", name="scenario file"),
                ),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/top", name="top-down (cells)"),
                plots,
                row_shares=[3, 2],
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=False,
    )


def _as_float_array(
    value: Any, shape: tuple, name: str, origin: np.ndarray | None = None
) -> np.ndarray:
    """Copy ``value`` to a float32 array of ``shape`` (-1 = any length), or raise ValueError.

    With ``origin`` (float64, broadcast against the last axis), ``value - origin`` in float64
    first: the precision is kept relative to the origin.
    """
    array = np.array(value, dtype=float)
    if origin is not None and array.ndim and array.shape[-1] == origin.shape[-1]:
        array = array - origin
    array = array.astype(np.float32)
    actual = array.shape
    if actual != shape and (
        len(actual) != len(shape) or any(s not in (-1, a) for s, a in zip(shape, actual))  # noqa: B905
    ):
        raise ValueError(f"{name} must have shape {shape} (-1: any), got {actual}")
    return array


def _as_mask(value: Any, n: int, name: str) -> np.ndarray:
    """A bool array of shape (n,) (a copy)."""
    mask = np.asarray(value)
    if mask.shape != (n,) or mask.dtype != bool:
        raise ValueError(
            f"{name} must be a bool array of shape ({n},), got {mask.dtype} {mask.shape}"
        )
    return mask.copy()


def _as_polygon(value: Any, name: str, origin: np.ndarray) -> np.ndarray:
    """Copy cell vertices to float32 (k, 2) relative to ``origin`` (2,), or raise ValueError."""
    array = np.array(value, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        if array.size == 0:
            return np.zeros((0, 2), dtype=np.float32)
        raise ValueError(f"{name} must have shape (k, 2), got {array.shape}")
    return (array - origin).astype(np.float32)


def _strips_arrow(points: np.ndarray, strip_lengths: np.ndarray, batch_type: type) -> Any:
    """Line strips as one Arrow list array (built in numpy, not one Python call per strip).

    Parameters
    ----------
    points : np.ndarray
        All strips' points back to back, float32, shape (P, d), d = 2 or 3.
    strip_lengths : np.ndarray
        Points per strip, shape (S,), summing to P.
    batch_type : type
        ``rr.components.LineStrip2DBatch`` or ``LineStrip3DBatch`` (gives the Arrow type).
    """
    offsets = np.concatenate([[0], np.cumsum(strip_lengths)]).astype(np.int32)
    flat = pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1))
    data_type = batch_type._ARROW_DATATYPE
    inner = pa.FixedSizeListArray.from_arrays(flat, type=data_type.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), inner, type=data_type)


def partial_path(path: Path) -> Path:
    """Where :class:`RerunRecorder` writes ``path`` until the recording is complete:
    ``recording.rrd`` -> ``recording.partial.rrd`` (still an ``.rrd`` any viewer opens)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial{path.suffix}")


class RerunRecorder:
    """Write a run to a Rerun ``.rrd`` file (implements :class:`oavc.recording.Recorder`).

    Parameters
    ----------
    path : Path
        Output file. Until :meth:`end` the recording is written beside it as
        :func:`partial_path` (``NAME.partial.rrd``, created with its folder at construction) and
        renamed over ``path`` when it is complete, so a run killed without warning (SIGKILL, power
        loss) leaves ``NAME.partial.rrd``, readable up to its last flush, and never a file under
        the final name that is not the whole run; an existing ``path`` stays until then.
    application_id : str
        Rerun application id (viewer layouts are remembered per application id).
    flush_every : float
        Simulated time between flushes of the frame buffer to the file, s (> 0). A run killed
        without warning loses at most this much.

    Notes
    -----
    Uses its own ``rr.RecordingStream`` (never the global one), so several recorders can live in
    one process and batch workers started with the spawn method each write their own file.
    ``end`` is idempotent; it also runs at interpreter exit if the caller never called it.
    """

    def __init__(self, path: Path, *, application_id: str = "oavc", flush_every: float = 2.0):
        path = Path(path)
        if not (isinstance(flush_every, int | float) and math.isfinite(flush_every)):
            raise ValueError(f"flush_every must be a finite number of seconds, got {flush_every!r}")
        if flush_every <= 0:
            raise ValueError(f"flush_every must be > 0 s, got {flush_every}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f"cannot record to {path}: {error}") from None
        if path.is_dir():
            raise ValueError(f"cannot record to {path}: it is a directory")
        self.path = path
        self.partial = partial_path(path)
        self.flush_every = float(flush_every)
        self.recording_id = uuid.uuid4().hex
        self._stream = rr.RecordingStream(application_id, recording_id=self.recording_id)
        self._stream.save(self.partial, default_blueprint=default_blueprint())
        self._frames: list[Frame] = []
        self._contacts: list[dict[str, Any]] = []
        self._n_agents: int | None = None
        self._sight_styled = False  # sight segment colours logged (at the first frame with sight)
        self._overlaps_drawn = False  # overlap regions on screen since the last frame with cells
        self._altitude = 0.0
        self._origin = np.zeros(2)  # set by begin (recording_origin)
        self._origin3 = np.zeros(3)
        self._last_flush_time = -math.inf
        self._last_time = 0.0
        self._begun = False
        self._ended = False
        atexit.register(self._at_exit)

    # ------------------------------------------------------------------ protocol
    @_uninterrupted
    def begin(
        self, info: dict[str, Any], obstacles: np.ndarray, bounds: tuple, altitude: float
    ) -> None:
        """Log the static scene and the run's identity.

        Parameters
        ----------
        info : dict
            Keys ``scenario`` (name), ``seed``, ``planner``, ``controller``, ``scenario_text``.
        obstacles : np.ndarray
            Circular obstacles, rows x, y, R, m, shape (m, 3).
        bounds : tuple
            Arena (xmin, ymin, xmax, ymax), m.
        altitude : float
            Flight altitude, m (cells, waypoints and the target are drawn at it).
        """
        if self._begun:
            raise RuntimeError("RerunRecorder.begin() called twice")
        missing = {"scenario", "seed", "planner"} - set(info)
        if missing:
            raise ValueError(f"info lacks {sorted(missing)}")
        obstacles = check_obstacles(obstacles)
        xmin, ymin, xmax, ymax = check_bounds(bounds)
        if not math.isfinite(altitude):
            raise ValueError(f"altitude must be finite, got {altitude}")
        self._begun = True
        # drones of different sizes (``info["drone_scales"]``, one length scale per drone): each
        # drone's body drawn at its size; absent: every drone the robot file's
        scales = info.get("drone_scales")
        self._drone_scales = None if scales is None else [float(v) for v in scales]
        self._altitude = float(altitude)
        self._origin = recording_origin((xmin, ymin, xmax, ymax))
        self._origin3 = np.array([*self._origin, 0.0])
        self._log_identity(info)
        self._log_scene(obstacles, (xmin, ymin, xmax, ymax))
        self._stream.flush()

    def frame(self, frame: Frame) -> None:
        """Buffer one :class:`~oavc.recording.Frame`; flush when ``flush_every`` has passed.

        Frames after :meth:`end` are ignored. Arrays are copied, so the caller may reuse them.
        """
        if self._ended:
            return
        if not self._begun:
            raise RuntimeError("RerunRecorder.frame() before begin()")
        copied = self._copy_frame(frame)
        if self._n_agents is None:
            self._setup_agents(copied.positions.shape[0])
        self._frames.append(copied)
        self._last_time = copied.time
        if copied.time - self._last_flush_time >= self.flush_every:
            self._flush()

    def contact(self, event: dict[str, Any]) -> None:
        """Buffer a contact onset.

        Parameters
        ----------
        event : dict
            ``time`` (s), ``kind`` (e.g. ``"drone_obstacle"``), ``geom1``, ``geom2`` (names),
            optional ``position`` (m, (3,)) and ``penetration`` (m).
        """
        if self._ended:
            return
        missing = {"time", "kind", "geom1", "geom2"} - set(event)
        if missing:
            raise ValueError(f"contact event lacks {sorted(missing)}: {event}")
        position = event.get("position")
        position = [math.nan] * 3 if position is None else [float(v) for v in position]
        if len(position) != 3:
            raise ValueError(f"contact position must have 3 coordinates, got {position}")
        self._contacts.append(
            {
                "time": float(event["time"]),
                "kind": str(event["kind"]),
                "geom1": str(event["geom1"]),
                "geom2": str(event["geom2"]),
                "position": position,
                "penetration": float(event.get("penetration", math.nan)),
            }
        )

    @_uninterrupted
    def end(self, summary: dict[str, Any] | None) -> None:
        """Flush everything, store ``summary`` (if any) and close the file. Idempotent.

        Safe to call from a ``finally`` block, an atexit hook or a signal handler: the closed
        flag is set first, so a nested call returns at once. An interrupt during it is held
        back until the file is complete (module docstring).
        """
        if self._ended:
            return
        self._ended = True
        atexit.unregister(self._at_exit)
        try:
            self._flush()
            if summary is not None:
                self._log_summary(summary)
            self._stream.flush()
        finally:
            self._stream.disconnect()
            os.replace(self.partial, self.path)  # complete: under its real name

    # ------------------------------------------------------------------ static data
    def _log_identity(self, info: dict[str, Any]) -> None:
        stream = self._stream
        properties = {
            "scenario": str(info["scenario"]),
            "seed": int(info["seed"]),
            "planner": str(info["planner"]),
            "controller": str(info.get("controller", "")),
            "scenario_text": str(info.get("scenario_text", "")),
            "rerun_version": rr.__version__,
            "recording_id": self.recording_id,
            "origin_x": float(self._origin[0]),
            "origin_y": float(self._origin[1]),
        }
        stream.send_property("oavc", rr.AnyValues(**properties))
        stream.send_recording_name(
            f"{properties['scenario']} seed {properties['seed']} ({properties['planner']})"
        )
        text = (
            f"run: scenario {properties['scenario']}, seed {properties['seed']}, planner "
            f"{properties['planner']}, controller {properties['controller']}"
        )
        if self._origin.any():  # the views show coordinates relative to it ("Precision")
            text += (
                f"; positions relative to the arena centre x = {self._origin[0]:.9g} m,"
                f" y = {self._origin[1]:.9g} m (origin_x, origin_y)"
            )
        stream.set_time(TIMELINE, duration=0.0)
        stream.log("log/events", rr.TextLog(text, level=rr.TextLogLevel.INFO))
        stream.log("scenario", rr.TextDocument(properties["scenario_text"]), static=True)

    def _log_scene(self, obstacles: np.ndarray, bounds: tuple) -> None:
        stream, z, (ox, oy) = self._stream, self._altitude, self._origin
        xmin, ymin, xmax, ymax = bounds
        corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax], [xmin, ymin]])
        corners = corners - self._origin
        obstacles = np.column_stack([obstacles[:, :2] - self._origin, obstacles[:, 2]])
        ground = np.column_stack([corners, np.zeros(5)])
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if ox or oy:  # on the 3D view's own frame: the view draws relative to the origin
            stream.log("world", rr.Transform3D(translation=[ox, oy, 0.0]), static=True)
        stream.log("world/bounds", rr.LineStrips3D([ground, ground + [0, 0, z]]), static=True)
        # y up in the 2D view (its default is y down, image style)
        stream.log("top/map", rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
        stream.log(
            "top/map/bounds", rr.LineStrips2D([corners], colors=[(200, 200, 200)]), static=True
        )
        if len(obstacles):
            stream.log(
                "world/obstacles",
                rr.Cylinders3D(
                    lengths=np.full(len(obstacles), OBSTACLE_HEIGHT),
                    radii=obstacles[:, 2],
                    centers=np.column_stack(
                        [obstacles[:, :2], np.full(len(obstacles), OBSTACLE_HEIGHT / 2)]
                    ),
                    colors=_OBSTACLE_COLOR,
                    fill_mode="majorwireframe",  # see-through: drones and cells stay visible
                ),
                static=True,
            )
            outlines = [_circle_outline(o[:2], o[2]) for o in obstacles]
            stream.log(
                "top/map/obstacles", rr.LineStrips2D(outlines, colors=_OBSTACLE_COLOR), static=True
            )
        for entity in SCALAR_PATHS.values():
            stream.log(entity, rr.SeriesLines(names=entity.rsplit("/", 1)[-1]), static=True)
        stream.log(
            "world/contacts",
            rr.Points3D.from_fields(colors=_CONTACT_COLOR, radii=0.08),
            static=True,
        )
        stream.log(
            "top/map/contacts",
            rr.Points2D.from_fields(colors=_CONTACT_COLOR, radii=0.08),
            static=True,
        )
        for prefix in ("world/target", "top/map/target"):
            self._log_target_styles(prefix)

    def _log_target_styles(self, prefix: str) -> None:
        points = rr.Points3D if prefix.startswith("world") else rr.Points2D
        lines = rr.LineStrips3D if prefix.startswith("world") else rr.LineStrips2D
        log = self._stream.log
        log(f"{prefix}/truth", points.from_fields(colors=_TARGET_COLOR, radii=0.06), static=True)
        log(
            f"{prefix}/estimate",
            points.from_fields(colors=_ESTIMATE_COLOR, radii=0.05),
            static=True,
        )
        log(
            f"{prefix}/measurements",
            points.from_fields(colors=_MEASUREMENT_COLOR, radii=0.02),
            static=True,
        )
        log(f"{prefix}/covariance", lines.from_fields(colors=_ESTIMATE_COLOR), static=True)

    @_uninterrupted
    def _setup_agents(self, n: int) -> None:
        """Per-agent static data, once the number of agents is known (first frame)."""
        self._n_agents = n
        colors = agent_colors(n)
        body = _drone_body()
        log = self._stream.log
        scales = getattr(self, "_drone_scales", None)
        for i in range(n):
            shape = body if scales is None else [part * scales[i] for part in body]
            log(f"world/drones/{i}/body", rr.LineStrips3D(shape, colors=colors[i]), static=True)
        for prefix, points, lines in (
            ("world", rr.Points3D, rr.LineStrips3D),
            ("top/map", rr.Points2D, rr.LineStrips2D),
        ):
            log(f"{prefix}/drones", points.from_fields(colors=colors, radii=0.04), static=True)
            log(f"{prefix}/cells", lines.from_fields(colors=colors), static=True)
            log(f"{prefix}/mpc_paths", lines.from_fields(colors=colors), static=True)
            log(f"{prefix}/centroids", points.from_fields(colors=colors, radii=0.03), static=True)
            log(f"{prefix}/waypoints", points.from_fields(colors=colors, radii=0.02), static=True)
            log(
                f"{prefix}/cell_overlaps",
                lines.from_fields(colors=_OVERLAP_COLOR, radii=0.02),
                static=True,
            )

    def _log_summary(self, summary: dict[str, Any]) -> None:
        # strict JSON: a NaN (a run that ended on a non-finite estimate) is null, as in summary.json
        text = json.dumps(finite_json(summary), default=str, sort_keys=True, allow_nan=False)
        self._stream.send_property("summary", rr.AnyValues(json=text))
        status = summary.get("status", "?")
        level = rr.TextLogLevel.INFO if status == RunStatus.OK else rr.TextLogLevel.WARN
        self._stream.set_time(TIMELINE, duration=self._last_time)
        self._stream.log(
            "log/events",
            rr.TextLog(
                f"run ended: status {status}, contacts {summary.get('contacts', '?')}", level=level
            ),
        )

    def _at_exit(self) -> None:
        self.end(None)

    # ------------------------------------------------------------------ buffering
    def _copy_frame(self, frame: Frame) -> Frame:
        """Validate shapes and copy to float32 (what Rerun stores), relative to the origin."""
        if not math.isfinite(frame.time):
            raise ValueError(f"frame time must be finite, got {frame.time}")
        n = -1 if self._n_agents is None else self._n_agents
        positions = _as_float_array(frame.positions, (n, 3), "positions", self._origin3)
        n = positions.shape[0]
        origin = self._origin

        def optional(value: Any, shape: tuple, name: str) -> np.ndarray | None:
            return None if value is None else _as_float_array(value, shape, name, origin)

        cells = None
        if frame.cells is not None:
            if len(frame.cells) != n:
                raise ValueError(f"cells must hold {n} vertex arrays, got {len(frame.cells)}")
            cells = [_as_polygon(c, f"cells[{i}]", origin) for i, c in enumerate(frame.cells)]
        overlaps = None
        if frame.overlaps is not None:
            if cells is None:
                raise ValueError("overlaps need the frame's cells")
            overlaps = np.asarray(frame.overlaps).reshape(-1, 2)
            if overlaps.size and (
                not np.issubdtype(overlaps.dtype, np.integer)
                or overlaps.min() < 0
                or overlaps.max() >= n
                or (overlaps[:, 0] == overlaps[:, 1]).any()
            ):
                raise ValueError(f"overlaps must be pairs of distinct agents in 0..{n - 1}")
            overlaps = overlaps.astype(np.intp)
        return Frame(
            time=float(frame.time),
            positions=positions,
            quaternions=_as_float_array(frame.quaternions, (n, 4), "quaternions"),
            target=_as_float_array(frame.target, (2,), "target", origin),
            estimate_mean=_as_float_array(frame.estimate_mean, (2,), "estimate_mean", origin),
            estimate_cov=_as_float_array(frame.estimate_cov, (2, 2), "estimate_cov"),
            measurements=optional(frame.measurements, (-1, 2), "measurements"),
            cells=cells,
            centroids=optional(frame.centroids, (n, 2), "centroids"),
            waypoints=optional(frame.waypoints, (n, 2), "waypoints"),
            predicted_paths=optional(frame.predicted_paths, (n, -1, 2), "predicted_paths"),
            overlaps=overlaps,
            sight=None if frame.sight is None else _as_mask(frame.sight, n, "sight"),
            scalars={str(k): float(v) for k, v in frame.scalars.items()},
        )

    @_uninterrupted
    def _flush(self) -> None:
        """Send the buffered frames and contacts in columns and push them to the file.

        Never cut short by an interrupt (module docstring): a batch is sent to every entity.
        """
        frames, self._frames = self._frames, []
        contacts, self._contacts = self._contacts, []
        if frames:
            self._send_frames(frames)
            self._last_flush_time = frames[-1].time
        if contacts:
            self._send_contacts(contacts)
        if frames or contacts:
            self._stream.flush(timeout_sec=0.0)  # start writing; do not wait

    def _send(self, entity: str, times: np.ndarray, columns: Any) -> None:
        self._stream.send_columns(
            entity, indexes=[rr.TimeColumn(TIMELINE, duration=times)], columns=columns
        )

    def _send_points(self, name: str, times: np.ndarray, xy: np.ndarray, per_frame: int) -> None:
        """Points (T * per_frame, 2) to ``world/{name}`` (at altitude) and ``top/map/{name}``."""
        lengths = np.full(len(times), per_frame)
        xyz = np.column_stack([xy, np.full(len(xy), self._altitude, dtype=np.float32)])
        self._send(f"world/{name}", times, rr.Points3D.columns(positions=xyz).partition(lengths))
        self._send(f"top/map/{name}", times, rr.Points2D.columns(positions=xy).partition(lengths))

    def _send_strips(
        self, name: str, times: np.ndarray, xy: np.ndarray, strip_lengths: np.ndarray, per_frame
    ) -> None:
        """Line strips to ``world/{name}`` (at altitude) and ``top/map/{name}``.

        ``xy`` holds all strips' points back to back, m, shape (P, 2); ``strip_lengths`` (S,)
        the points per strip; ``per_frame`` (T,) the strips per frame.
        """
        xy = np.ascontiguousarray(xy, dtype=np.float32)
        xyz = np.column_stack([xy, np.full(len(xy), self._altitude, dtype=np.float32)])
        strips3 = _strips_arrow(xyz, strip_lengths, rr.components.LineStrip3DBatch)
        strips2 = _strips_arrow(xy, strip_lengths, rr.components.LineStrip2DBatch)
        self._send(
            f"world/{name}", times, rr.LineStrips3D.columns(strips=strips3).partition(per_frame)
        )
        self._send(
            f"top/map/{name}", times, rr.LineStrips2D.columns(strips=strips2).partition(per_frame)
        )

    def _send_frames(self, frames: list[Frame]) -> None:
        n = self._n_agents
        times = np.array([f.time for f in frames])
        positions = np.stack([f.positions for f in frames])  # (T, n, 3)
        rotations = wxyz_to_xyzw(np.stack([f.quaternions for f in frames]))
        for i in range(n):
            self._send(
                f"world/drones/{i}",
                times,
                rr.Transform3D.columns(translation=positions[:, i], quaternion=rotations[:, i]),
            )
        lengths = np.full(len(frames), n)
        self._send(
            "world/drones",
            times,
            rr.Points3D.columns(positions=positions.reshape(-1, 3)).partition(lengths),
        )
        self._send(
            "top/map/drones",
            times,
            rr.Points2D.columns(positions=positions[..., :2].reshape(-1, 2)).partition(lengths),
        )
        self._send_target(frames, times)
        self._send_sight(frames)
        self._send_plans(frames)
        self._send_scalars(frames)

    def _send_target(self, frames: list[Frame], times: np.ndarray) -> None:
        self._send_points("target/truth", times, np.stack([f.target for f in frames]), 1)
        means = np.stack([f.estimate_mean for f in frames])
        self._send_points("target/estimate", times, means, 1)
        ellipses = covariance_ellipses(
            means.astype(float), np.stack([f.estimate_cov for f in frames]).astype(float)
        )
        self._send_strips(
            "target/covariance",
            times,
            ellipses.reshape(-1, 2),
            np.full(len(frames), ELLIPSE_POINTS),
            np.ones(len(frames), dtype=int),
        )
        measured = [f for f in frames if f.measurements is not None]
        if measured:
            self._send_points_ragged(
                "target/measurements", measured, [f.measurements for f in measured]
            )

    def _send_sight(self, frames: list[Frame]) -> None:
        """Drone -> target segments of the frames with a sight mask, split by visibility."""
        having = [f for f in frames if f.sight is not None]
        if not having:
            return
        if not self._sight_styled:
            for prefix, lines in (("world", rr.LineStrips3D), ("top/map", rr.LineStrips2D)):
                for name, color in (("visible", _VISIBLE_COLOR), ("occluded", _OCCLUDED_COLOR)):
                    self._stream.log(
                        f"{prefix}/sight/{name}", lines.from_fields(colors=color), static=True
                    )
            self._sight_styled = True
        times = np.array([f.time for f in having])
        for name, wanted in (("visible", True), ("occluded", False)):
            pieces = [
                np.stack(
                    [f.positions[f.sight == wanted, :2], np.broadcast_to(f.target, (k, 2))],
                    axis=1,
                )
                for f in having
                for k in [int((f.sight == wanted).sum())]
            ]
            per_frame = np.array([len(p) for p in pieces], dtype=int)
            xy = np.concatenate(pieces).reshape(-1, 2)
            self._send_strips(f"sight/{name}", times, xy, np.full(per_frame.sum(), 2), per_frame)

    def _send_points_ragged(self, name: str, frames: list[Frame], xy: list[np.ndarray]) -> None:
        times = np.array([f.time for f in frames])
        lengths = np.array([len(a) for a in xy])
        flat = np.concatenate(xy).reshape(-1, 2)
        xyz = np.column_stack([flat, np.full(len(flat), self._altitude, dtype=np.float32)])
        self._send(f"world/{name}", times, rr.Points3D.columns(positions=xyz).partition(lengths))
        self._send(f"top/map/{name}", times, rr.Points2D.columns(positions=flat).partition(lengths))

    def _send_plans(self, frames: list[Frame]) -> None:
        n = self._n_agents
        with_cells = [f for f in frames if f.cells is not None]
        if with_cells:
            cells = [c for f in with_cells for c in f.cells]
            sizes = np.array([len(c) for c in cells])
            vertices = np.concatenate(cells).reshape(-1, 2)
            starts = np.cumsum(sizes) - sizes
            nonempty = sizes > 0
            # close each non-empty polygon: repeat its first vertex after its last
            closed = np.insert(vertices, (starts + sizes)[nonempty], vertices[starts[nonempty]], 0)
            times = np.array([f.time for f in with_cells])
            self._send_strips("cells", times, closed, sizes + nonempty, np.full(len(with_cells), n))
            self._send_overlaps(with_cells, times)
        for attribute, name in (("centroids", "centroids"), ("waypoints", "waypoints")):
            having = [f for f in frames if getattr(f, attribute) is not None]
            if having:
                times = np.array([f.time for f in having])
                xy = np.concatenate([getattr(f, attribute) for f in having])
                self._send_points(name, times, xy, n)
        with_paths = [f for f in frames if f.predicted_paths is not None]
        if with_paths:
            times = np.array([f.time for f in with_paths])
            paths = np.stack([f.predicted_paths for f in with_paths])  # (T, n, N + 1, 2)
            lengths = np.full(paths.shape[0] * n, paths.shape[2])
            self._send_strips(
                "mpc_paths", times, paths.reshape(-1, 2), lengths, np.full(len(with_paths), n)
            )

    def _send_overlaps(self, frames: list[Frame], times: np.ndarray) -> None:
        """The overlap regions of frames with cells: closed outlines, 0 strips when none."""
        regions: list[np.ndarray] = []
        per_frame = np.zeros(len(frames), dtype=int)
        for k, f in enumerate(frames):
            for i, j in [] if f.overlaps is None else f.overlaps:
                region = intersection_polygon(f.cells[i], f.cells[j])
                if len(region):
                    regions.append(np.vstack([region, region[:1]]))
                    per_frame[k] += 1
        if not regions and not self._overlaps_drawn:
            return  # nothing to draw or to clear
        self._overlaps_drawn = bool(per_frame[-1])  # the last frame leaves regions on screen
        lengths = np.array([len(r) for r in regions], dtype=int)
        xy = np.concatenate(regions) if regions else np.zeros((0, 2))
        self._send_strips("cell_overlaps", times, xy, lengths, per_frame)

    def _send_scalars(self, frames: list[Frame]) -> None:
        keys = sorted({k for f in frames for k in f.scalars})
        for key in keys:
            having = [f for f in frames if key in f.scalars]
            times = np.array([f.time for f in having])
            values = np.array([f.scalars[key] for f in having]) * _SCALAR_FACTORS.get(key, 1.0)
            entity = SCALAR_PATHS.get(key, f"plots/other/{key}")
            self._send(entity, times, rr.Scalars.columns(scalars=values))

    def _send_contacts(self, contacts: list[dict[str, Any]]) -> None:
        times = np.array([c["time"] for c in contacts])
        world = np.array([c["position"] for c in contacts], dtype=float)
        positions = (world - self._origin3).astype(np.float32)
        details = rr.AnyValues.columns(
            kind=[c["kind"] for c in contacts],
            geom1=[c["geom1"] for c in contacts],
            geom2=[c["geom2"] for c in contacts],
            penetration=[c["penetration"] for c in contacts],
        )
        self._send("world/contacts", times, [*rr.Points3D.columns(positions=positions), *details])
        self._send("top/map/contacts", times, rr.Points2D.columns(positions=positions[:, :2]))
        texts = [
            f"t = {c['time']:.3f} s: contact {c['kind']}: {c['geom1']} - {c['geom2']}"
            f" (penetration {1e3 * c['penetration']:.2f} mm)"
            for c in contacts
        ]
        self._send("log/events", times, rr.TextLog.columns(text=texts, level=["WARN"] * len(texts)))
