"""Run outputs: atomic files with normal modes, NaN as null, and a folder each run owns."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest
from conftest import run_oavc, scenario_path

from oavc.errors import InputError
from oavc.outputs import MANIFEST, RunFolder, signals_deferred, write_json, write_npz

IDENTITY = {"scenario": "s", "seed": 1, "planner": "oavc", "controller": "mpc"}


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_027():
    previous = os.umask(0o027)
    yield
    os.umask(previous)


def test_files_get_the_mode_of_a_plain_open_not_0600(tmp_path):
    previous = os.umask(0o022)
    try:
        write_json(tmp_path / "summary.json", {"a": 1})
        write_npz(tmp_path / "trajectory.npz", {"t": np.arange(3.0)})
    finally:
        os.umask(previous)
    assert _mode(tmp_path / "summary.json") == 0o644
    assert _mode(tmp_path / "trajectory.npz") == 0o644
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_the_umask_is_respected(tmp_path, umask_027):
    write_json(tmp_path / "summary.json", {"a": 1})
    assert _mode(tmp_path / "summary.json") == 0o640


def test_nan_and_infinities_are_written_as_null_in_strict_json(tmp_path):
    data = {
        "x": math.nan,
        "y": [1.0, -math.inf],
        "z": np.array([np.nan, 2.0]),
        "w": np.float32("nan"),
        "nested": {"v": (math.inf,)},
    }
    write_json(tmp_path / "s.json", data)
    text = (tmp_path / "s.json").read_text()
    loaded = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert loaded == {
        "x": None,
        "y": [1.0, None],
        "z": [None, 2.0],
        "w": None,
        "nested": {"v": [None]},
    }
    write_npz(tmp_path / "t.npz", {"agents": np.full((2, 1, 3), np.nan)})
    assert np.isnan(np.load(tmp_path / "t.npz")["agents"]).all()


def test_the_manifest_lists_a_file_before_it_exists(tmp_path):
    folder = RunFolder(tmp_path / "run")
    folder.claim(IDENTITY)
    path = folder.reserve("recording.rrd")
    manifest = json.loads((tmp_path / "run" / MANIFEST).read_text())
    assert manifest["files"] == ["recording.rrd"] and manifest["status"] == "running"
    assert manifest["seed"] == 1 and not path.exists()
    folder.write_json("summary.json", {"status": "ok"})
    folder.finish("ok")
    manifest = json.loads((tmp_path / "run" / MANIFEST).read_text())
    assert manifest["files"] == ["recording.rrd", "summary.json"] and manifest["status"] == "ok"
    with pytest.raises(ValueError, match="not a run output"):
        folder.reserve("notes.txt")


def test_a_new_run_removes_only_what_the_previous_one_listed(tmp_path):
    first = RunFolder(tmp_path)
    first.claim(IDENTITY)
    first.write_json("summary.json", {"status": "ok"})
    first.reserve("recording.rrd").write_bytes(b"rrd")
    first.write_npz("trajectory.npz", {"t": np.zeros(1)})
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / ".summary.json.abc123.tmp").write_text("half")  # a killed write's leftover
    (tmp_path / ".hidden").write_text("mine too")
    second = RunFolder(tmp_path)
    assert second.check() == ["recording.rrd", "summary.json", "trajectory.npz"]
    assert (tmp_path / "recording.rrd").exists()  # check changes nothing
    second.claim(IDENTITY | {"seed": 2})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([".hidden", MANIFEST, "notes.txt"])
    assert json.loads((tmp_path / MANIFEST).read_text())["files"] == []


def test_a_run_output_no_manifest_lists_is_not_replaced(tmp_path):
    (tmp_path / "fig3_cells.png").write_bytes(b"someone's figure")
    folder = RunFolder(tmp_path)
    with pytest.raises(InputError, match="fig3_cells.png, which no oavc run listed"):
        folder.claim(IDENTITY)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig3_cells.png"]
    # a listed run next to it does not make it the run's
    (tmp_path / MANIFEST).write_text(json.dumps({"oavc_run": 1, "files": ["summary.json"]}))
    with pytest.raises(InputError, match="fig3_cells.png"):
        RunFolder(tmp_path).check()


def test_a_manifest_that_is_not_oavc_s_is_bad_input(tmp_path):
    (tmp_path / MANIFEST).write_text("[1, 2]")
    with pytest.raises(InputError, match="not an oavc run manifest"):
        RunFolder(tmp_path).check()


def test_a_folder_of_a_run_from_before_manifests_is_that_run_s(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(IDENTITY | {"status": "ok"}))
    (tmp_path / "recording.rrd").write_bytes(b"old")
    assert RunFolder(tmp_path).check() == ["summary.json", "recording.rrd"]


# ---------------------------------------------------------------------------- oavc run, end to end


def _run(out, *args):
    return run_oavc(
        "run", str(scenario_path("static_target")), "--duration", "0.3", "--out", str(out),
        "--quiet", *args,
    )  # fmt: skip


def test_reusing_an_out_folder_never_mixes_two_runs_and_keeps_user_files(tmp_path):
    out = tmp_path / "out"
    first = _run(out, "--plots")
    assert first.returncode == 0, first.stderr
    assert {"recording.rrd", "fig3_cells.png", "summary.json"} <= {p.name for p in out.iterdir()}
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["status"] == "ok" and "fig5_cost.png" in manifest["files"]
    (out / "notes.txt").write_text("my notes")
    second = _run(out, "--no-record", "--planner", "bvc")
    assert second.returncode == 0, second.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([MANIFEST, "notes.txt", "summary.json", "trajectory.npz"]), names
    assert (out / "notes.txt").read_text() == "my notes"
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["planner"] == "bvc" and manifest["status"] == "ok"
    assert sorted(manifest["files"]) == ["summary.json", "trajectory.npz"]
    assert json.loads((out / "summary.json").read_text())["planner"] == "bvc"
    expected = 0o666 & ~_current_umask()
    for name in ("summary.json", "trajectory.npz", MANIFEST):
        assert _mode(out / name) == expected, (name, oct(_mode(out / name)))


def test_a_folder_with_foreign_run_outputs_is_refused_before_flying(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "recording.rrd").write_bytes(b"a recording oavc did not write")
    proc = _run(out)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "--out" in lines[0] and "recording.rrd" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == ["recording.rrd"]
    assert (out / "recording.rrd").read_bytes() == b"a recording oavc did not write"


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_an_interrupt_waits_for_the_outputs_being_written(tmp_path):
    """A real SIGINT inside the block: the block completes, then KeyboardInterrupt."""
    import signal

    done = []
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            write_json(tmp_path / "summary.json", {"status": "ok"})
            done.append(True)
    assert done and json.loads((tmp_path / "summary.json").read_text()) == {"status": "ok"}
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_files_reserved_after_finish_keep_the_run_s_status(tmp_path):
    folder = RunFolder(tmp_path)
    folder.claim(IDENTITY)
    folder.finish("interrupted")
    folder.reserve("fig3_cells.png")
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["status"] == "interrupted" and manifest["files"] == ["fig3_cells.png"]


def test_an_interrupt_before_the_flight_leaves_the_manifest_interrupted(tmp_path, monkeypatch):
    """A real SIGINT as the recording begins (after the folder was claimed, before any tick)."""
    import signal

    from oavc.cli import EXIT_INTERRUPTED, main
    from oavc.rerun_recorder import RerunRecorder

    begin = RerunRecorder.begin

    def begin_then_interrupt(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # held back by begin, delivered when it returns
        return begin(self, *args, **kwargs)

    monkeypatch.setattr(RerunRecorder, "begin", begin_then_interrupt)
    out = tmp_path / "out"
    code = main(["run", str(scenario_path("static_target")), "--out", str(out), "--quiet"])
    assert code == EXIT_INTERRUPTED
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["status"] == "interrupted"
    names = sorted(p.name for p in out.iterdir())
    assert names == [MANIFEST, "recording.rrd"], names  # ended: under its real name


def test_a_killed_run_leaves_only_a_partial_recording_which_the_next_run_removes(tmp_path):
    import signal
    import subprocess
    import sys
    import tempfile
    import time

    out = tmp_path / "out"
    env = dict(os.environ, HOME=tempfile.mkdtemp(prefix="oavc-home-"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "oavc", "run", str(scenario_path("static_target")),
         "--duration", "60", "--out", str(out), "--quiet"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    partial = out / "recording.partial.rrd"
    deadline = time.monotonic() + 120
    while not (partial.exists() and partial.stat().st_size > 50_000):  # a flush or two
        assert proc.poll() is None and time.monotonic() < deadline, "no flushed recording"
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (out / "recording.rrd").exists() and not (out / "summary.json").exists()
    assert json.loads((out / MANIFEST).read_text())["status"] == "running"
    again = _run(out, "--no-record")
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "summary.json", "trajectory.npz"]
