"""RerunRecorder and inspect_rrd: recordings are read back headless with rerun.chunk.RrdReader."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from oavc.errors import InputError
from oavc.inspect_rrd import PROPERTIES_ENTITY, format_report, inspect, replay
from oavc.recording import Frame
from oavc.rerun_recorder import (
    WORLD_FRAME_LIMIT,
    RerunRecorder,
    covariance_ellipses,
    partial_path,
    recording_origin,
    wxyz_to_xyzw,
)

RERUN_CLI = Path(sys.executable).parent / "rerun"
N_AGENTS = 4
INFO = {
    "scenario": "unit_square",
    "seed": 17,
    "planner": "oavc",
    "controller": "mpc",
    "scenario_text": 'name = "unit_square"\nseed = 17\n',
}
OBSTACLES = np.array([[2.0, 2.0, 0.5], [6.0, 3.0, 0.8], [4.0, 7.0, 0.3]])
BOUNDS = (0.0, 0.0, 10.0, 10.0)
ORIGIN = recording_origin(BOUNDS)  # what stored coordinates are relative to: 0 near 0
ORIGIN3 = np.array([*ORIGIN, 0.0])
CONTACTS = [
    {
        "time": 0.52,
        "kind": "drone_obstacle",
        "geom1": "uav1/arm2",
        "geom2": "obstacle0",
        "position": [2.4, 2.1, 1.0],
        "penetration": 0.002,
    },
    {
        "time": 1.28,
        "kind": "drone_drone",
        "geom1": "uav0/rotor1",
        "geom2": "uav3/rotor0",
        "position": [5.0, 5.0, 1.0],
        "penetration": 0.001,
    },
]


def synthetic_frames(rng: np.random.Generator, count: int, n: int = N_AGENTS, dt: float = 0.04):
    """Frames of realistic shapes; cells, plans and measurements on every other frame."""
    positions = np.column_stack([rng.uniform(1, 9, (n, 2)), np.ones(n)])
    for k in range(count):
        positions[:, :2] += rng.normal(0, 0.01, (n, 2))
        quaternions = rng.normal(size=(n, 4))
        quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
        planned = k % 2 == 0
        cells = None
        if planned:
            cells = [
                positions[i, :2] + np.array([[-0.4, -0.4], [0.4, -0.4], [0.5, 0.3], [-0.4, 0.4]])
                for i in range(n)
            ]
            if k % 6 == 0:
                cells[1] = np.zeros((0, 2))  # an agent without a free cell
        yield Frame(
            time=k * dt,
            positions=positions,  # the same array every frame: the recorder must copy
            quaternions=quaternions,
            target=np.array([5.0, 5.0]) + 0.01 * k,
            estimate_mean=np.array([5.1, 4.9]),
            estimate_cov=np.array([[0.04, 0.01], [0.01, 0.09]]),
            measurements=rng.normal(5, 0.2, (n, 2)) if k % 3 == 0 else None,
            cells=cells,
            centroids=positions[:, :2] + 0.1 if planned else None,
            waypoints=positions[:, :2] + 0.05 if planned else None,
            predicted_paths=rng.uniform(0, 10, (n, 11, 2)) if planned else None,
            scalars={
                "cost": 1.0 / (k + 1),
                "min_obstacle_clearance": 0.3,
                "min_agent_clearance": 0.25,
                "tracking_error": 1.2,
                "mpc_solve_time": 3e-4,
                "mpc_fallbacks": 0.0,
            },
        )


@pytest.fixture(autouse=True)
def private_home(tmp_path, monkeypatch):
    """The rerun CLI (verify, and inspect's salvage) writes analytics files under HOME."""
    monkeypatch.setenv("HOME", str(tmp_path))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, list[Frame]]:
    """A finished recording of 100 frames with two contacts (flushes every 0.5 s)."""
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    handed_over = []  # the frames as they were at hand-over (the generator reuses arrays)
    pending = list(CONTACTS)
    recorder = RerunRecorder(path, flush_every=0.5)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    for frame in synthetic_frames(np.random.default_rng(3), 100):
        handed_over.append(Frame(**{**frame.__dict__, "positions": frame.positions.copy()}))
        recorder.frame(frame)
        while pending and pending[0]["time"] <= frame.time:
            recorder.contact(pending.pop(0))
    recorder.end({"status": "collision", "contacts": len(CONTACTS)})
    return path, handed_over


def chunks_of(path: Path, entity: str, *, static: bool = False):
    return RrdReader(path).stream().filter(content=entity, is_static=static).to_chunks()


def rows_of(path: Path, entity: str) -> list[dict]:
    """Data rows of an entity's temporal chunks (index columns dropped: Arrow ns timestamps
    do not convert to Python datetimes)."""
    rows = []
    for chunk in chunks_of(path, entity):
        batch = chunk.to_record_batch()
        index = [
            name for name in batch.schema.names if name in ("sim_time", "log_time", "log_tick")
        ]
        rows.extend(batch.drop_columns(index).to_pylist())
    return rows


def cli_env(tmp_path: Path) -> dict[str, str]:
    """Environment for the rerun CLI: a private HOME so analytics files stay out of the real one."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    return {**os.environ, "HOME": str(home)}


def test_expected_entities_exist(recorded):
    path, _ = recorded
    entities = set(inspect(path)["entities"])
    expected = {
        "/world/bounds",
        "/world/obstacles",
        "/world/drones",
        *(f"/world/drones/{i}" for i in range(N_AGENTS)),
        *(f"/world/drones/{i}/body" for i in range(N_AGENTS)),
        "/world/cells",
        "/world/centroids",
        "/world/waypoints",
        "/world/mpc_paths",
        "/world/target/truth",
        "/world/target/measurements",
        "/world/target/estimate",
        "/world/target/covariance",
        "/world/contacts",
        "/top/map/cells",
        "/top/map/drones",
        "/top/map/obstacles",
        "/log/events",
        "/plots/cost",
        "/plots/clearance/obstacle",
        "/plots/clearance/agent",
        "/plots/tracking_error",
        "/plots/mpc/solve_time_ms",
        "/plots/mpc/fallbacks",
    }
    assert expected <= entities, sorted(expected - entities)


def test_cell_frames_match_frames_with_cells(recorded):
    path, frames = recorded
    with_cells = [f for f in frames if f.cells is not None]
    rows = rows_of(path, "/world/cells")
    assert len(rows) == len(with_cells)
    for row, frame in zip(rows, with_cells, strict=True):
        strips = row["LineStrips3D:strips"]
        assert len(strips) == N_AGENTS
        for strip, cell in zip(strips, frame.cells, strict=True):
            if len(cell) == 0:
                assert strip == []
            else:  # closed outline at flight altitude
                assert len(strip) == len(cell) + 1
                np.testing.assert_allclose(np.array(strip)[:-1, :2] + ORIGIN, cell, atol=1e-5)
                np.testing.assert_allclose(strip[-1], strip[0])
                assert all(abs(p[2] - 1.0) < 1e-6 for p in strip)
    assert len(rows_of(path, "/top/map/cells")) == len(with_cells)
    assert len(rows_of(path, "/world/mpc_paths")) == len(with_cells)


def test_every_frame_is_recorded_with_its_time(recorded):
    path, frames = recorded
    report = inspect(path)
    assert report["entities"]["/world/drones"]["frames"] == len(frames)
    assert report["entities"]["/plots/cost"]["frames"] == len(frames)
    measured = sum(f.measurements is not None for f in frames)
    assert report["entities"]["/world/target/measurements"]["frames"] == measured
    assert report["time_range"] == pytest.approx((frames[0].time, frames[-1].time))
    points = [row["Points3D:positions"] for row in rows_of(path, "/world/drones")]
    for recorded_points, frame in zip(points, frames, strict=True):
        np.testing.assert_allclose(np.array(recorded_points) + ORIGIN3, frame.positions, atol=1e-5)


def test_drone_pose_quaternion_is_stored_xyzw(recorded):
    path, _ = recorded
    frames = list(synthetic_frames(np.random.default_rng(3), 100))  # same stream of attitudes
    rows = rows_of(path, "/world/drones/2")
    assert len(rows) == len(frames)
    stored = np.array([row["Transform3D:quaternion"][0] for row in rows])
    expected = np.array([f.quaternions[2][[1, 2, 3, 0]] for f in frames])
    np.testing.assert_allclose(stored, expected, atol=1e-6)


def test_contacts_logged_equal_contacts_passed(recorded):
    path, _ = recorded
    report = inspect(path)
    logged = [(round(c["time"], 6), c["kind"], c["geom1"], c["geom2"]) for c in report["contacts"]]
    passed = [(round(c["time"], 6), c["kind"], c["geom1"], c["geom2"]) for c in CONTACTS]
    assert logged == passed
    np.testing.assert_allclose(report["contacts"][0]["position"], CONTACTS[0]["position"])
    warnings = [r for r in rows_of(path, "/log/events") if r["TextLog:level"] == ["WARN"]]
    texts = " ".join(r["TextLog:text"][0] for r in warnings)
    for event in CONTACTS:
        assert event["geom1"] in texts and event["geom2"] in texts and event["kind"] in texts


def test_identity_and_summary_are_stored(recorded):
    import rerun

    path, _ = recorded
    report = inspect(path)
    assert report["rerun_version"] == rerun.__version__
    assert (report["scenario"], report["seed"], report["planner"]) == ("unit_square", 17, "oavc")
    assert report["scenario_text"] == INFO["scenario_text"]
    assert report["complete"] and report["summary"]["status"] == "collision"
    text = format_report(report)
    assert "unit_square" in text and "uav1/arm2" in text and "/world/cells" in text


def test_rerun_cli_verifies_the_recording(recorded, tmp_path):
    path, _ = recorded
    done = subprocess.run(
        [str(RERUN_CLI), "rrd", "verify", str(path)],
        env=cli_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr


def test_obstacles_are_cylinders_of_the_given_radii(recorded):
    path, _ = recorded
    (row,) = [
        r
        for c in chunks_of(path, "/world/obstacles", static=True)
        for r in c.to_record_batch().to_pylist()
        if "Cylinders3D:radii" in r  # the origin's Transform3D is its own static chunk
    ]
    np.testing.assert_allclose(row["Cylinders3D:radii"], OBSTACLES[:, 2])
    centers = np.array(row["Cylinders3D:centers"])[:, :2] + ORIGIN
    np.testing.assert_allclose(centers, OBSTACLES[:, :2])


CHILD = textwrap.dedent(
    """
    import signal, sys, time
    from pathlib import Path
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_recording import INFO, OBSTACLES, BOUNDS, synthetic_frames
    from oavc.rerun_recorder import RerunRecorder

    if {sigterm_raises!r}:  # what the CLI does: SIGTERM unwinds like Ctrl-C
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    recorder = RerunRecorder(Path({path!r}), flush_every=0.2)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    try:
        for k, frame in enumerate(synthetic_frames(np.random.default_rng(0), 10**6)):
            recorder.frame(frame)
            if k == 60:
                print("ready", flush=True)
            if k >= 60:
                time.sleep(0.002)
    finally:
        recorder.end(None)
    """
)


def run_child_until_ready(
    tmp_path: Path, path: Path, *, sigterm_raises: bool = False
) -> subprocess.Popen:
    script = tmp_path / "child.py"
    tests = str(Path(__file__).parent)
    script.write_text(CHILD.format(tests=tests, path=str(path), sigterm_raises=sigterm_raises))
    child = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(tmp_path),
    )
    assert child.stdout.readline().strip() == "ready"
    time.sleep(0.3)  # let it record (and flush) a little more
    return child


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recording_survives_interruption(tmp_path, stop):
    path = tmp_path / "interrupted.rrd"
    child = run_child_until_ready(tmp_path, path, sigterm_raises=True)
    child.send_signal(stop)
    _, err = child.communicate(timeout=30)
    assert "KeyboardInterrupt" in err  # it really was interrupted mid-run
    report = inspect(path)
    assert not report["complete"] and not report["salvaged"]
    assert report["entities"]["/world/drones"]["frames"] > 61  # everything up to the stop
    done = subprocess.run(
        [str(RERUN_CLI), "rrd", "verify", str(path)], env=cli_env(tmp_path), capture_output=True
    )
    assert done.returncode == 0


def test_killed_run_keeps_frames_up_to_last_flush(tmp_path):
    """SIGKILL: no cleanup at all; the periodic flushes still left readable data."""
    path = tmp_path / "killed.rrd"
    child = run_child_until_ready(tmp_path, path)
    child.kill()
    child.communicate(timeout=30)
    assert not path.exists()  # the real name is only ever a complete recording
    report = inspect(partial_path(path))
    assert not report["complete"]
    assert report["entities"]["/world/drones"]["frames"] >= 50  # flushes every 0.2 s = 5 frames
    assert report["scenario"] == "unit_square"


def test_end_is_idempotent_and_later_frames_are_ignored(tmp_path):
    path = tmp_path / "twice.rrd"
    frames = list(synthetic_frames(np.random.default_rng(1), 5))
    recorder = RerunRecorder(path)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    for frame in frames[:3]:
        recorder.frame(frame)
    recorder.end({"status": "ok"})
    recorder.end(None)
    recorder.frame(frames[3])
    report = inspect(path)
    assert report["entities"]["/world/drones"]["frames"] == 3
    assert report["summary"] == {"status": "ok"}


def test_bad_input_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="flush_every"):
        RerunRecorder(tmp_path / "a.rrd", flush_every=0.0)
    (tmp_path / "a_file").write_text("")
    with pytest.raises(ValueError, match="cannot record"):
        RerunRecorder(tmp_path / "a_file" / "a.rrd")
    with pytest.raises(ValueError, match="directory"):
        RerunRecorder(tmp_path)
    recorder = RerunRecorder(tmp_path / "b.rrd")
    with pytest.raises(ValueError, match="bounds"):
        recorder.begin(INFO, OBSTACLES, (0.0, 0.0, -1.0, 5.0), 1.0)
    with pytest.raises(ValueError, match="obstacles"):
        recorder.begin(INFO, OBSTACLES[:, :2], BOUNDS, 1.0)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    frame = next(synthetic_frames(np.random.default_rng(0), 1))
    with pytest.raises(ValueError, match="quaternions"):
        recorder.frame(Frame(**{**frame.__dict__, "quaternions": np.zeros((N_AGENTS, 3))}))
    with pytest.raises(ValueError, match="contact event lacks"):
        recorder.contact({"time": 1.0, "kind": "drone_drone"})
    recorder.frame(frame)
    with pytest.raises(ValueError, match="positions"):  # the agent count is fixed
        recorder.frame(Frame(**{**frame.__dict__, "positions": np.zeros((N_AGENTS + 1, 3))}))
    recorder.end(None)


def test_two_recorders_in_one_process_write_separate_files(tmp_path):
    """Each recorder has its own stream (what batch workers rely on)."""
    paths = [tmp_path / "one.rrd", tmp_path / "two.rrd"]
    recorders = [RerunRecorder(p) for p in paths]
    for seed, recorder in enumerate(recorders):
        recorder.begin({**INFO, "seed": seed}, OBSTACLES, BOUNDS, 1.0)
    frames = list(synthetic_frames(np.random.default_rng(2), 6))
    for frame in frames[:2]:
        recorders[0].frame(frame)
    for frame in frames:
        recorders[1].frame(frame)
    for recorder in recorders:
        recorder.end(None)
    one, two = (inspect(p) for p in paths)
    assert (one["seed"], two["seed"]) == (0, 1)
    assert one["recording_id"] != two["recording_id"]
    assert one["entities"]["/world/drones"]["frames"] == 2
    assert two["entities"]["/world/drones"]["frames"] == 6


def test_inspect_rejects_missing_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="no such"):
        inspect(tmp_path / "nope.rrd")
    corrupt = tmp_path / "corrupt.rrd"
    corrupt.write_bytes(b"this is not a rerun recording" * 10)
    with pytest.raises(InputError, match="not a readable Rerun recording"):
        inspect(corrupt)


def test_inspect_salvages_a_file_cut_mid_write(recorded, tmp_path):
    path, _ = recorded
    cut = tmp_path / "cut.rrd"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    report = inspect(cut)
    assert report["salvaged"] and not report["complete"]
    assert report["scenario"] == "unit_square"
    assert 0 < report["entities"]["/world/drones"]["frames"] < 100


def test_replay_without_display_explains_and_returns_2(recorded, monkeypatch, capsys):
    path, _ = recorded
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert replay(path) == 2
    assert "oavc inspect" in capsys.readouterr().err
    with pytest.raises(InputError):
        replay(path.with_name("absent.rrd"))


def test_covariance_ellipse_is_the_two_sigma_contour():
    means = np.array([[1.0, 2.0], [0.0, 0.0]])
    covs = np.array([[[0.5, 0.2], [0.2, 0.3]], [[4.0, 0.0], [0.0, 0.01]]])
    outlines = covariance_ellipses(means, covs)
    for mean, cov, outline in zip(means, covs, outlines, strict=True):
        d = outline - mean
        mahalanobis_sq = np.einsum("pi,ij,pj->p", d, np.linalg.inv(cov), d)
        np.testing.assert_allclose(mahalanobis_sq, 4.0, rtol=1e-9)
        np.testing.assert_allclose(outline[0], outline[-1], atol=1e-12)


def test_quaternion_order_conversion():
    wxyz = np.array([[1.0, 0.0, 0.0, 0.0], [0.5, 0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(wxyz_to_xyzw(wxyz), [[0, 0, 0, 1.0], [0.1, 0.2, 0.3, 0.5]])
    with pytest.raises(ValueError):
        wxyz_to_xyzw(np.zeros(3))


def test_overlapping_cells_are_drawn_counted_and_inspected(tmp_path):
    """Overlap regions as red outlines at the frames with cells, cleared when they go away."""
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    path = tmp_path / "overlaps.rrd"
    recorder = RerunRecorder(path, flush_every=0.1)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    pairs_per_frame = [1, 1, 0, 2, 0, 0]
    for k, count in enumerate(pairs_per_frame):
        cells = [square + 1.0, square + 1.5, square + [2.25, 1.25], square + 6.0]
        pairs = np.array([[0, 1], [1, 2]][:count], dtype=int).reshape(-1, 2)
        recorder.frame(
            Frame(
                time=k * 0.04,
                positions=np.ones((4, 3)),
                quaternions=np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)),
                target=np.zeros(2),
                estimate_mean=np.zeros(2),
                estimate_cov=np.eye(2),
                cells=cells,
                overlaps=pairs,
                scalars={"cell_overlaps": float(count)},
            )
        )
    recorder.end({"status": "ok", "cell_exits": 0, "cell_overlaps": 3})
    strips = [row["LineStrips2D:strips"] for row in rows_of(path, "top/map/cell_overlaps")]
    assert [len(s) for s in strips] == pairs_per_frame
    np.testing.assert_allclose(
        np.array(strips[0][0]) + ORIGIN,
        [[1.5, 1.5], [2.0, 1.5], [2.0, 2.0], [1.5, 2.0], [1.5, 1.5]],
    )
    report = inspect(path)
    assert report["cell_overlaps"] == {"frames": 3, "max": 2, "first": 0.0}
    text = format_report(report)
    assert "cell_overlaps=3" in text and "3 frames with overlapping cells" in text


def test_overlaps_without_cells_or_out_of_range_are_rejected(tmp_path):
    recorder = RerunRecorder(tmp_path / "bad.rrd")
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    base = dict(
        time=0.0, positions=np.ones((2, 3)), quaternions=np.tile([1.0, 0, 0, 0], (2, 1)),
        target=np.zeros(2), estimate_mean=np.zeros(2), estimate_cov=np.eye(2),
    )  # fmt: skip
    cells = [np.zeros((0, 2)), np.zeros((0, 2))]
    with pytest.raises(ValueError, match="overlaps need"):
        recorder.frame(Frame(**base, overlaps=np.array([[0, 1]])))
    for bad in ([[0, 2]], [[1, 1]], [[0.0, 1.0]]):
        with pytest.raises(ValueError, match="distinct agents"):
            recorder.frame(Frame(**base, cells=cells, overlaps=np.array(bad)))
    recorder.end(None)


def test_contacts_far_from_the_origin_are_inspected_in_world_coordinates(tmp_path):
    bounds = (999_990.0, 999_990.0, 1_000_000.0, 1_000_000.0)
    where = [999_991.2345678, 999_998.7654321, 1.0]  # float32 alone: 6 cm steps here
    path = tmp_path / "far.rrd"
    recorder = RerunRecorder(path)
    recorder.begin(INFO, np.zeros((0, 3)), bounds, 1.0)
    recorder.contact({**CONTACTS[0], "position": where})
    recorder.end({"status": "collision"})
    (contact,) = inspect(path)["contacts"]
    np.testing.assert_allclose(contact["position"], where, atol=1e-6, rtol=0)


def drawn_coordinates(path: Path, root: str) -> np.ndarray:
    """Every coordinate a view rooted at ``root`` draws (positions, centres, strips and
    translations of the entities below it, x, y and z alike, static and temporal), flattened.

    ``root``'s own transform is left out: the view draws in ``root``'s frame.
    """
    values = []
    for static in (True, False):
        for chunk in chunks_of(path, f"{root}/**", static=static):
            if chunk.entity_path == root:
                continue
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith((":positions", ":centers", ":strips", ":translation")):
                    column = batch.column(name)
                    while pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
                        column = column.flatten()
                    values.append(column.to_numpy(zero_copy_only=False))
    return np.concatenate(values)


def stored_origin(path: Path) -> list[float]:
    """(origin_x, origin_y) of the recording's ``oavc`` property."""
    (row,) = [r for c in chunks_of(path, PROPERTIES_ENTITY, static=True)
              for r in c.to_record_batch().to_pylist()]  # fmt: skip
    return [row["origin_x"][0], row["origin_y"][0]]


def translations_of(path: Path, entity: str) -> list:
    """The static Transform3D translations logged on ``entity`` itself."""
    return [
        row["Transform3D:translation"]
        for chunk in chunks_of(path, entity, static=True)
        for row in chunk.to_record_batch().to_pylist()
        if row.get("Transform3D:translation")
    ]


def test_an_arena_near_0_is_recorded_and_shown_in_world_coordinates(recorded):
    """No shift at all: what the viewer shows, hovers and draws are the world coordinates."""
    path, frames = recorded
    assert max(map(abs, BOUNDS)) <= WORLD_FRAME_LIMIT and not ORIGIN.any()
    assert stored_origin(path) == [0.0, 0.0]
    assert translations_of(path, "/world") == translations_of(path, "/top/map") == []
    stored = np.array([row["Points3D:positions"] for row in rows_of(path, "/world/drones")])
    np.testing.assert_allclose(stored, [f.positions for f in frames], atol=1e-5)


def test_a_far_arena_is_drawn_relative_to_its_centre(tmp_path):
    """The viewer draws in float32 in the frame of the view's origin (/world, /top): in world
    coordinates an arena at 1e6 m renders broken (lines gone or jagged in 6 cm steps, wrong
    picks; seen in the web viewer). Every coordinate below the views' origins stays within the
    arena's extent, the centre is on /world itself (not applied by a view rooted there), in
    the properties and in the first event line, and stored + centre gives world coordinates."""
    shift = np.array([999_990.0, 999_990.0])
    bounds = (999_990.0, 999_990.0, 1_000_000.0, 1_000_000.0)
    path = tmp_path / "far.rrd"
    handed_over = []
    recorder = RerunRecorder(path, flush_every=0.5)
    obstacles = np.column_stack([OBSTACLES[:, :2] + shift, OBSTACLES[:, 2]])
    recorder.begin(INFO, obstacles, bounds, 1.0)
    for frame in synthetic_frames(np.random.default_rng(5), 30):
        far = {
            "positions": frame.positions + [*shift, 0.0],
            "target": frame.target + shift,
            "estimate_mean": frame.estimate_mean + shift,
        }
        for key in ("measurements", "centroids", "waypoints", "predicted_paths"):
            if getattr(frame, key) is not None:
                far[key] = getattr(frame, key) + shift
        if frame.cells is not None:
            far["cells"] = [c + shift if len(c) else c for c in frame.cells]
        handed_over.append(Frame(**{**frame.__dict__, **far}))
        recorder.frame(handed_over[-1])
    recorder.contact({**CONTACTS[0], "position": [999_991.2345678, 999_998.7654321, 1.0]})
    recorder.end({"status": "collision"})

    centre = [999_995.0, 999_995.0]
    assert stored_origin(path) == centre
    assert translations_of(path, "/world") == [[[*centre, 0.0]]]
    assert translations_of(path, "/top/map") == []
    for root in ("/world", "/top"):
        drawn = drawn_coordinates(path, root)
        assert drawn.size > 1000 and np.abs(drawn).max() < 10.0, root
    first_event = rows_of(path, "/log/events")[0]["TextLog:text"][0]
    assert "relative to the arena centre x = 999995 m, y = 999995 m" in first_event
    stored = np.array([row["Points3D:positions"] for row in rows_of(path, "/world/drones")])
    truth = np.array([f.positions for f in handed_over])
    np.testing.assert_allclose(stored + [*centre, 0.0], truth, atol=2e-6, rtol=0)


def test_non_finite_values_never_stop_the_recording(tmp_path):
    """A run ending on a NaN estimate: frames full of NaN are recorded, the recording ends
    complete and its summary is strict JSON (NaN as null, like summary.json)."""
    nan = float("nan")
    path = tmp_path / "nan.rrd"
    recorder = RerunRecorder(path, flush_every=0.05)
    recorder.begin(INFO, OBSTACLES, BOUNDS, 1.0)
    for k in range(4):
        recorder.frame(
            Frame(
                time=k * 0.04, positions=np.full((2, 3), nan), quaternions=np.full((2, 4), nan),
                target=np.array([nan, 1.0]), estimate_mean=np.full(2, nan),
                estimate_cov=np.full((2, 2), nan), measurements=np.full((2, 2), nan),
                cells=[np.full((3, 2), nan), np.zeros((0, 2))], centroids=np.full((2, 2), nan),
                waypoints=np.full((2, 2), nan), predicted_paths=np.full((2, 4, 2), nan),
                overlaps=np.array([[0, 1]]), scalars={"cost": nan, "tracking_error": np.inf},
            )
        )  # fmt: skip
    recorder.contact({**CONTACTS[0], "position": [nan, nan, nan], "penetration": nan})
    recorder.end({"status": "error", "min_agent_clearance": nan, "error": "estimate is NaN"})
    report = inspect(path)
    assert report["complete"] and report["entities"]["/world/drones"]["frames"] == 4
    assert report["summary"] == {
        "status": "error", "min_agent_clearance": None, "error": "estimate is NaN"
    }  # fmt: skip
    assert len(report["contacts"]) == 1
