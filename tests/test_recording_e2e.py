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
        rrd = out / "recording.rrd"
        if rrd.exists() and rrd.stat().st_size > 200_000:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert 0 < summary["duration"] < 60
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
