"""Signals as a user sends them: Ctrl-C, SIGTERM, SIGHUP, SIGKILL, a pipe closed by ``head``.

Every test runs the real ``oavc`` console script in a subprocess and waits for a marker (a
result line, a progress line, the signal handlers installed, a child process) instead of
sleeping; the deadlines are only there so a broken build fails instead of hanging.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from conftest import scenario_path
from plugin_pkg.plugin_site import plugin_env

from oavc.results import RESULTS_NAME, read_results

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

OAVC = str(Path(sys.executable).with_name("oavc"))
STATIC = str(scenario_path("static_target"))
DEADLINE = 120.0  # s; only reached when something is broken


_STARTED: list[int] = []  # every process a test started or watched, killed if left over


@pytest.fixture(autouse=True)
def _kill_leftovers():
    yield
    while _STARTED:
        pid = _STARTED.pop()
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


def start(*args: str, env: dict | None = None, **options) -> subprocess.Popen:
    env = env or dict(os.environ)
    env.setdefault("HOME", tempfile.mkdtemp(prefix="oavc-home-"))
    options = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True} | options
    proc = subprocess.Popen([OAVC, *args], env=env, **options)
    _STARTED.append(proc.pid)
    return proc


def descendants(pid: int) -> set[int]:
    """Children, grandchildren, ... (watched: killed after the test if still running)."""
    found, todo = set(), [pid]
    while todo:
        for child in children(todo.pop()):
            if child not in found:
                found.add(child)
                todo.append(child)
    _STARTED.extend(found)
    return found


def wait_until(condition, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + DEADLINE
    while not condition():
        assert proc is None or proc.poll() is None, f"oavc exited before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def children(pid: int) -> set[int]:
    found = set()
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            found.update(int(c) for c in (task / "children").read_text().split())
    except FileNotFoundError:  # it exited meanwhile
        pass
    return found


def alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper has exited)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def command_line(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")


def handles(pid: int, *signums: int) -> bool:
    """The process has Python handlers installed for all of ``signums`` (SigCgt)."""
    status = Path(f"/proc/{pid}/status").read_text()
    caught = int(
        next(line for line in status.splitlines() if line.startswith("SigCgt")).split()[1], 16
    )
    return all(caught >> (signum - 1) & 1 for signum in signums)


def first_line_written(path: Path) -> bool:
    return path.exists() and path.read_text().count("\n") >= 1


# ---------------------------------------------------------------------------- a local-pool batch
def hanging_batch(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    """A 2-worker batch: one short run that finishes, one that never does (it hangs)."""
    out = tmp_path / "batch"
    proc = start(
        "batch", STATIC, "--planners", "oavc,hangs", "--duration", "0.2", "--workers", "2",
        "--out", str(out), "--quiet", env=plugin_env(tmp_path / "site"),
    )  # fmt: skip
    wait_until(lambda: first_line_written(out / RESULTS_NAME), "the first result line", proc)
    return proc, out


def pool_processes(pid: int) -> set[int]:
    """The workers and the resource tracker of a batch (after its first result)."""
    found = descendants(pid)
    lines = [command_line(child) for child in found]
    assert sum("spawn_main" in line for line in lines) == 2, lines
    assert any("resource_tracker" in line for line in lines), lines
    return found


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_batch_stops_now_keeps_its_finished_lines_and_writes_the_report(
    tmp_path, signum
):
    proc, out = hanging_batch(tmp_path)
    workers = pool_processes(proc.pid)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=DEADLINE)  # waiting for the hung run never ends
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stdout
    records = read_results(out / RESULTS_NAME)
    assert [(r["run_id"], r["status"]) for r in records] == [("static_target/oavc/mpc/0", "ok")]
    assert "| oavc | mpc | 1 | 0 | 100% |" in (out / "report.md").read_text()
    wait_until(lambda: not any(alive(pid) for pid in workers), "the workers to exit")


def test_sigkill_of_a_batch_takes_its_workers_and_the_resource_tracker_with_it(tmp_path):
    proc, _ = hanging_batch(tmp_path)
    left = pool_processes(proc.pid)
    proc.kill()
    proc.communicate(timeout=DEADLINE)
    wait_until(lambda: not any(alive(pid) for pid in left), "the workers and tracker to exit")


# ---------------------------------------------------------------------------- oavc run
@pytest.mark.parametrize(
    "command, signum",
    [("run", signal.SIGTERM), ("run", signal.SIGHUP), ("batch", signal.SIGINT)],
)
def test_a_signal_during_set_up_is_one_line_and_exit_130(tmp_path, command, signum):
    out = tmp_path / "out"
    proc = start(command, STATIC, "--duration", "60", "--out", str(out), "--quiet")
    # main installs the SIGTERM/SIGHUP handlers first, then imports the simulator (seconds)
    wait_until(lambda: handles(proc.pid, signal.SIGTERM, signal.SIGHUP), "the handlers", proc)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 130, (stdout, stderr)
    assert stderr == "oavc: interrupted\n"


def test_sighup_during_the_flight_ends_the_run_interrupted_with_its_summary(tmp_path):
    out = tmp_path / "run"
    proc = start("run", STATIC, "--duration", "60", "--out", str(out), "--no-record")
    # stderr is a pipe: plain progress lines; the first one is written after the first tick
    assert select.select([proc.stderr], [], [], DEADLINE)[0], "no progress line"
    first = proc.stderr.readline()
    assert first.startswith("oavc run: 0% ("), first
    proc.send_signal(signal.SIGHUP)
    stdout, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 130, stderr
    assert "\r" not in first + stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and 0 <= summary["duration"] < 60


# ---------------------------------------------------------------------------- replay, inspect
@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("recorded")
    proc = start("run", STATIC, "--duration", "0.2", "--out", str(out), "--quiet")
    _, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 0, stderr
    return out / "recording.rrd"


def free_port_pair() -> int:
    import socket

    for _ in range(50):
        with socket.socket() as a, socket.socket() as b:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            try:
                b.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
            return port
    raise AssertionError("no two free neighbouring ports")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_replay_web_shuts_its_viewer_down_on_sigterm_and_sighup(recording, signum):
    proc = start("replay", "--web", str(recording), "--port", str(free_port_pair()))
    assert select.select([proc.stdout], [], [], DEADLINE)[0] and "serving" in proc.stdout.readline()
    wait_until(lambda: children(proc.pid), "the viewer to start", proc)
    viewer = descendants(proc.pid)
    proc.send_signal(signum)
    # communicate() returns at EOF only: once nothing (no viewer) holds oavc's stdout and stderr
    _, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 0, stderr
    assert not any(alive(pid) for pid in viewer)


def test_inspect_into_a_closed_pipe_exits_141_without_a_traceback(recording):
    read, write = os.pipe()
    os.close(read)  # like `| head` that has already exited
    proc = start("inspect", str(recording), stdout=write)
    os.close(write)
    _, stderr = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 141, stderr
    assert stderr == ""
