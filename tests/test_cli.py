"""The command line as a user meets it: outputs, exit codes, one-line errors, nothing lost."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_oavc as oavc
from conftest import scenario_path

TRAJECTORY_KEYS = {"t", "agents", "target", "estimate", "obstacles", "bounds", "agent_radius"}
SUMMARY_KEYS = {
    "scenario", "seed", "planner", "controller", "duration", "wall_time", "real_time_factor",
    "contacts", "min_obstacle_clearance", "min_agent_clearance", "cell_exits", "mpc_fallbacks",
    "mean_tracking_error", "final_cost", "status",
}  # fmt: skip


def test_run_writes_the_contracted_outputs(tmp_path):
    out = tmp_path / "run"
    proc = oavc(
        "run", str(scenario_path("static_target")), "--duration", "2", "--out", str(out),
        "--no-record", "--plots", "--seed", "4",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["status"] == "ok" and summary["seed"] == 4 and summary["duration"] == 2.0
    with np.load(out / "trajectory.npz") as traj:
        assert TRAJECTORY_KEYS <= set(traj.files)
        n = summary["n_agents"]
        assert traj["agents"].shape[1:] == (n, 3)
        assert traj["target"].shape == (len(traj["t"]), 2)
        assert traj["bounds"].shape == (4,)
        # per agent since issue 14 (drones of different sizes): shape (n,), here all the
        # Crazyflie's
        assert traj["agent_radius"].shape == (n,)
        assert np.all((0.05 < traj["agent_radius"]) & (traj["agent_radius"] < 0.1))
    for name in ("fig3_cells.png", "fig4_trajectories.png", "fig5_cost.png"):
        assert (out / name).stat().st_size > 10_000
    assert not (out / "recording.rrd").exists()


def test_run_from_another_working_directory_finds_the_models(tmp_path):
    proc = oavc(
        "run", str(scenario_path("static_target")), "--duration", "0.2", "--out", "here",
        "--no-record", cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "here" / "summary.json").exists()


def test_a_run_that_collides_exits_1(tmp_path):
    out = tmp_path / "crash"
    proc = oavc(
        "run", str(scenario_path("dense_forest")), "--planner", "voronoi", "--duration", "12",
        "--out", str(out), "--no-record", "--quiet",
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "collision" and summary["contacts"] > 0


BAD_SCENARIOS = {
    "unknown key": ("[arena]\nbounds = [0, 0, 10, 10]\nwidth = 3\n", "arena.width"),
    "nan": ("[arena]\nbounds = [0, 0, nan, 10]\n", "arena.bounds"),
    "agent inside obstacle": (
        "[obstacles]\ncircles = [[2.0, 2.0, 1.0]]\n[agents]\npositions = [[2.2, 2.1], [6, 6]]\n",
        "agents.positions[0]",
    ),
    "wrong type": ('duration = "long"\n', "duration"),
    "rate": ("[planner]\nrate = 30.0\n", "planner.rate"),
    "syntax": ("[arena\n", "line"),
    "unknown planner": ('[planner]\nname = "nope"\n', "planner.name"),
    "agent without a free cell": (
        "[obstacles]\ncircles = [[2.0, 2.0, 1.0]]\n[agents]\nclearance = 0.05\n"
        "positions = [[3.1, 2.0], [6, 6]]\n",
        "agents.positions[0]",
    ),
}
BASE = {"name": 'name = "bad"\n', "duration": "duration = 1.0\n", "seed": "seed = 1\n"}
DEFAULT_SECTIONS = {
    "arena": "[arena]\nbounds = [0, 0, 10, 10]\n",
    "agents": "[agents]\ncount = 3\n",
    "target": '[target]\nbehavior = "static"\nposition = [5, 5]\n',
}


def _bad_scenario(text: str) -> str:
    top = "".join(v for k, v in BASE.items() if not text.startswith(f"{k} ="))
    sections = "".join(v for k, v in DEFAULT_SECTIONS.items() if f"[{k}" not in text)
    return top + text + sections


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_bad_scenarios_get_one_line_exit_2_and_nothing_written(tmp_path, case):
    text, field = BAD_SCENARIOS[case]
    path = tmp_path / "bad.toml"
    path.write_text(_bad_scenario(text))
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"previous": true}')
    (out / "recording.rrd").write_bytes(b"previous recording")
    proc = oavc("run", str(path), "--out", str(out))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert str(path) in lines[0] and field in lines[0], lines[0]
    assert (out / "summary.json").read_text() == '{"previous": true}'
    assert (out / "recording.rrd").read_bytes() == b"previous recording"
    assert sorted(p.name for p in out.iterdir()) == ["recording.rrd", "summary.json"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "no/such/file.toml"], "no/such/file.toml"),
        (["run", "{scenario}", "--planner", "nope"], "--planner"),
        (["run", "{scenario}", "--seed", "-3"], "--seed"),
        (["run", "{scenario}", "--duration", "nan"], "--duration"),
        (["run", "{scenario}", "--controller", "pid"], "--controller"),
        (["run", "{scenario}", "--seed", "abc"], "--seed"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_bad_options_get_one_line_exit_2(tmp_path, args, needle):
    scenario = str(scenario_path("static_target"))
    proc = oavc(*[a.format(scenario=scenario) for a in args], "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert needle in proc.stderr
    assert not (tmp_path / "o").exists()


def test_planners_lists_the_builtins():
    proc = oavc("planners")
    assert proc.returncode == 0
    for name in ("oavc", "voronoi", "voronoi_obstacles", "bvc"):
        assert name in proc.stdout


def test_an_out_that_cannot_be_created_is_bad_input_before_the_flight(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    scenario = str(scenario_path("static_target"))
    # 600 s of flight would take minutes: exit 2 at all means it was found before flying
    proc = oavc("run", scenario, "--duration", "600", "--out", str(blocker / "run"), "--quiet")
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "--out" in proc.stderr and "cannot create" in proc.stderr
    assert blocker.read_text() == "not a folder"


def test_progress_is_a_bar_on_a_terminal_and_a_few_plain_lines_anywhere_else(capsys):
    import io
    import os

    from oavc.loop import _progress_bar
    from oavc.progress import PlainProgress, progress

    log = io.StringIO()
    plain = progress(40.0, unit="sim s", desc="oavc run", stream=log)
    for _ in range(800):  # a 40 s run, an update every planner tick
        plain.update(0.05)
        plain.set_postfix(contacts=0, refresh=False)
    plain.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 11
    assert lines[0].startswith("oavc run: 0% (0.05/40 sim s, ")
    assert lines[-1].startswith("oavc run: 100% (40/40 sim s, ") and lines[-1].endswith(
        "contacts=0)"
    )
    assert isinstance(_progress_bar(20_000, 0.002, enabled=True), PlainProgress)  # stderr: no TTY
    master, slave = os.openpty()
    with os.fdopen(slave, "w") as terminal, os.fdopen(master, "rb", buffering=0) as screen:
        bar = progress(40.0, unit="sim s", desc="oavc run", stream=terminal)
        assert not isinstance(bar, PlainProgress)
        bar.update(20.0)
        bar.close()
        terminal.flush()
        assert b"\r" in screen.read(65536)  # the bar redraws in place
