"""Recordings of real runs read back headless: entities, cell frames, contacts, interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import scenario_path

from oavc.inspect_rrd import inspect, rerun_binary

EXPECTED_ENTITIES = {
    "/world/obstacles", "/world/cells", "/world/drones/0", "/world/target/truth",
    "/world/target/estimate", "/world/target/covariance", "/world/mpc_paths", "/plots/cost",
    "/plots/clearance/obstacle", "/plots/tracking_error",
}  # fmt: skip


def _run(*args, **kwargs):
    env = dict(os.environ, HOME=kwargs.pop("home"))
    return subprocess.run([sys.executable, "-m", "oavc", "run", *args], env=env, **kwargs)


def test_a_recorded_run_holds_the_scene_cells_and_identifiers(tmp_path):
    out = tmp_path / "r"
    proc = _run(
        str(scenario_path("paper_moving_target")), "--duration", "2", "--out", str(out),
        "--quiet", capture_output=True, text=True, home=str(tmp_path), timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    report = inspect(out / "recording.rrd")
    assert EXPECTED_ENTITIES <= set(report["entities"]), set(report["entities"])
    assert report["scenario"] == "paper_moving_target" and report["seed"] == 7
    assert report["planner"] == "oavc" and report["rerun_version"] == "0.41.0"
    assert "paper_moving_target" in report["scenario_text"]
    # cells are recorded once per planner tick: duration x planner rate (2 s x 20 Hz)
    assert report["entities"]["/world/cells"]["frames"] == 40
    verify = subprocess.run(
        [str(rerun_binary()), "rrd", "verify", str(out / "recording.rrd")],
        capture_output=True, text=True, env=dict(os.environ, HOME=str(tmp_path)), timeout=300,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stderr


def test_the_contacts_in_the_recording_equal_those_in_the_summary(tmp_path):
    out = tmp_path / "crash"
    proc = _run(
        str(scenario_path("dense_forest")), "--planner", "voronoi", "--duration", "12",
        "--out", str(out), "--quiet", capture_output=True, text=True, home=str(tmp_path),
        timeout=600,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    recorded = inspect(out / "recording.rrd")["contacts"]
    assert summary["contacts"] > 0
    assert len(recorded) == summary["contacts"]

    def key(event):
        return (round(event["time"], 6), event["kind"], event["geom1"], event["geom2"])

    expected = sorted(key(e) for e in summary["contact_events"])
    got = sorted(key(c) for c in recorded)
    assert got == expected


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_run_interrupted_mid_way_leaves_a_recording_that_reads_back(tmp_path, sig):
    out = tmp_path / "stop"
    proc = subprocess.Popen(
        [sys.executable, "-m", "oavc", "run", str(scenario_path("paper_moving_target")),
         "--out", str(out), "--quiet"],
        env=dict(os.environ, HOME=str(tmp_path)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    # wait until the run has flushed some frames (the recorder flushes every 2 s of sim time)
    while time.monotonic() < deadline:
        rrd = out / "recording.partial.rrd"  # renamed to recording.rrd when the run ends
        if rrd.exists() and rrd.stat().st_size > 200_000:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert 0 < summary["duration"] < 60
    assert not (out / "recording.partial.rrd").exists()
    report = inspect(out / "recording.rrd")
    assert report["complete"] and report["summary"]["status"] == "interrupted"
    first, last = report["time_range"]
    assert last > 1.0


def test_replay_web_serves_the_viewer_on_loopback(tmp_path):
    """`oavc replay --web` needs no display: the page answers on 127.0.0.1 until interrupted."""
    import socket
    import urllib.request

    out = tmp_path / "r"
    proc = _run(
        str(scenario_path("static_target")), "--duration", "0.5", "--out", str(out), "--quiet",
        capture_output=True, text=True, home=str(tmp_path), timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with socket.socket() as probe:  # a free pair of ports
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, HOME=str(tmp_path))
    env.pop("DISPLAY", None)
    server = subprocess.Popen(
        [sys.executable, "-m", "oavc", "replay", "--web", "--port", str(port),
         str(out / "recording.rrd")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline, status = time.monotonic() + 60, None
        while time.monotonic() < deadline and status is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as page:
                    status = page.status
            except OSError:
                time.sleep(0.3)
        assert status == 200
    finally:
        server.send_signal(signal.SIGINT)
        try:
            stdout, _ = server.communicate(timeout=60)
        finally:  # never leave a viewer behind, even if the test failed
            subprocess.run(["pkill", "-f", "--", f"--web-viewer-port {port}"], check=False)
    assert f"http://127.0.0.1:{port}/" in stdout
    still_running = subprocess.run(["pgrep", "-f", "--", f"--web-viewer-port {port}"], check=False)
    assert still_running.returncode == 1, "Ctrl-C did not stop the viewer"


def _frames_per_entity(path) -> dict[str, int]:
    return {e: v["frames"] for e, v in inspect(path)["entities"].items() if v["frames"]}


def test_an_interrupt_during_a_flush_loses_no_entity_s_frames(tmp_path):
    """A real SIGINT in the middle of a flush (after the drones, before the target were sent):
    the flush completes, then the run stops as interrupted with every entity equally long."""
    from oavc.loop import prepare
    from oavc.rerun_recorder import RerunRecorder
    from oavc.scenario import load_scenario

    class InterruptedAtSecondFlush(RerunRecorder):
        flushes = 0

        def _send_target(self, frames, times):
            type(self).flushes += 1
            if self.flushes == 2:
                os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C, now
            super()._send_target(frames, times)

    path = tmp_path / "recording.rrd"
    simulation = prepare(load_scenario(scenario_path("static_target"), duration=3.0))
    recorder = InterruptedAtSecondFlush(path, flush_every=1.0)
    result = simulation.fly(recorder)
    assert recorder.flushes >= 2
    assert result.summary.status == "interrupted"
    frames = _frames_per_entity(path)
    recorded = len(result.trajectory["t"])  # the frames handed to the recorder
    for entity in ("/world/drones", "/world/drones/0", "/top/map/drones", "/world/target/truth",
                   "/world/target/estimate", "/plots/cost", "/plots/tracking_error"):  # fmt: skip
        assert frames[entity] == recorded, (entity, frames[entity], recorded)
    report = inspect(path)
    assert report["complete"] and report["summary"]["status"] == "interrupted"
    assert report["time_range"][1] == pytest.approx(result.trajectory["t"][-1])


def test_coordinates_near_1e6_are_recorded_to_the_micrometre(tmp_path):
    """float32 has 6 cm steps at 1e6 m: the recording is relative to the arena centre (on
    /world itself, the 3D view's frame, so the viewer draws the scene near 0, crisply);
    stored + centre gives the world coordinates back."""
    import numpy as np
    from rerun.chunk import RrdReader

    scenario = tmp_path / "far.toml"
    scenario.write_text(
        'name = "far_away"\nduration = 1.0\nseed = 3\n'
        "[arena]\nbounds = [999992.0, 999992.0, 1000000.0, 1000000.0]\naltitude = 1.0\n"
        "[obstacles]\ncircles = [[999996.0, 999996.0, 0.6]]\n"
        "[agents]\npositions = [[999992.5, 999992.5], [999993.5, 999992.5], [999992.5, 999993.5]]\n"
        '[target]\nposition = [999998.5, 999998.5]\nbehavior = "static"\nspeed = 0.0\n'
    )
    out = tmp_path / "far"
    proc = _run(str(scenario), "--out", str(out), "--quiet", capture_output=True, text=True,
                home=str(tmp_path), timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    truth = np.load(out / "trajectory.npz")["agents"]  # float64, world coordinates

    def chunks(entity: str, static: bool):
        stream = RrdReader(out / "recording.rrd").stream()
        return stream.filter(content=entity, is_static=static).to_chunks()

    (shift,) = [
        row["Transform3D:translation"][0]
        for chunk in chunks("/world", static=True)
        for row in chunk.to_record_batch().to_pylist()
        if row.get("Transform3D:translation")
    ]
    assert shift == [999996.0, 999996.0, 0.0]  # the arena centre
    points = [
        row["Points3D:positions"]
        for chunk in chunks("/world/drones", static=False)
        for row in chunk.to_record_batch().drop_columns(["sim_time"]).to_pylist()
    ]
    stored = np.array(points)
    assert stored.shape == truth.shape and np.abs(stored[..., :2]).max() < 10.0
    np.testing.assert_allclose(stored + shift, truth, atol=2e-6, rtol=0)
