"""Batches as a user meets them: results.jsonl, resume after a kill, report, backends, failures."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_oavc as oavc
from conftest import scenario_path
from plugin_pkg.oavc_test_planners import DIE_ONCE_MARKER, pool_task
from plugin_pkg.plugin_site import plugin_env

from oavc.batch import parse_sweep, plan_batch, run_batch
from oavc.errors import InputError
from oavc.pool import run_pool
from oavc.results import RESULTS_NAME, ResultsFile, read_results, without_timing

# static_target with every random fault and disturbance on: the reference batch below is compared
# across worker counts and backends down to the trajectory digest (issue 11: determinism with
# faults and realistic knowledge on)
STATIC = Path(__file__).parent / "data" / "static_with_faults.toml"
DURATION = "1"
PLANNERS = "oavc,bvc"
REFERENCE_SEEDS = 4  # the reference batch: static_target x {oavc, bvc} x seeds 0..3, 1 s each


def batch_args(out: Path, seeds: int, *extra: str) -> list[str]:
    return [
        "batch", str(STATIC), "--planners", PLANNERS, "--duration", DURATION,
        "--seeds", str(seeds), "--out", str(out), "--quiet", *extra,
    ]  # fmt: skip


def comparable(path: Path) -> dict[str, dict]:
    return {r["run_id"]: without_timing(r) for r in read_results(path)}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, dict]:
    """The reference batch, run in this process with one worker (no pool)."""
    out = tmp_path_factory.mktemp("reference")
    specs = plan_batch([STATIC], seeds=REFERENCE_SEEDS, planners=["oavc", "bvc"], duration=1.0)
    outcome = run_batch(specs, out, workers=1, progress=False)
    assert outcome.exit_code == 0 and outcome.ran == 2 * REFERENCE_SEEDS
    return comparable(out / RESULTS_NAME)


def subset(reference: dict[str, dict], seeds: int) -> dict[str, dict]:
    return {k: v for k, v in reference.items() if v["seed"] < seeds}


def test_the_trajectory_digest_is_that_of_the_run_commands_trajectory_npz(tmp_path, reference):
    import numpy as np

    from oavc.outputs import trajectory_digest

    out = tmp_path / "run"
    proc = oavc("run", str(STATIC), "--seed", "1", "--planner", "bvc", "--duration", DURATION,
                "--no-record", "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with np.load(out / "trajectory.npz") as npz:
        written = trajectory_digest({name: npz[name] for name in npz.files})
    assert reference["static_target/bvc/mpc/1"]["trajectory_sha256"] == written
    digests = {r["trajectory_sha256"] for r in reference.values()}
    assert len(digests) == len(
        reference
    )  # every run its own trajectory: the digest tells them apart


def test_a_batch_writes_one_line_per_run_a_report_and_resumes(tmp_path, reference):
    out = tmp_path / "batch"
    proc = oavc(*batch_args(out, 2, "--workers", "2"))
    assert proc.returncode == 0, proc.stderr
    lines = (out / RESULTS_NAME).read_text().splitlines()
    assert len(lines) == 4
    records = [json.loads(line) for line in lines]
    assert {r["run_id"] for r in records} == {
        f"static_target/{p}/mpc/{s}" for p in ("oavc", "bvc") for s in (0, 1)
    }
    for r in records:
        assert r["status"] == "ok" and r["contacts"] == 0 and r["duration"] == 1.0
        assert r["mean_cell_area"] > 0 and r["plan_time_per_tick"] > 0 and r["planner_ticks"] == 20
        assert r["cost_series"]["t"][0] == 0.0 and len(r["cost_series"]["H"]) >= 2
    assert comparable(out / RESULTS_NAME) == subset(reference, 2)  # 2 spawned workers = in-process
    with open(out / "summary.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4 and {"min_clearance", "time_to_capture", "mean_cell_area"} <= set(rows[0])
    report = (out / "report.md").read_text()
    assert "## static_target" in report and "| oavc | mpc | 2 | 0 | 100% | 0 |" in report
    for link in ("plots/static_target_clearance.png", "plots/static_target_cost.png"):
        assert f"({link})" in report and (out / link).stat().st_size > 5_000
    (out / "report.md").unlink()
    again = oavc(*batch_args(out, 2, "--workers", "2"))
    assert again.returncode == 0, again.stderr
    assert "0 run now, 4 already done" in again.stdout
    assert (out / RESULTS_NAME).read_text().splitlines() == lines
    assert (out / "report.md").exists()  # regenerated after a resume


def test_a_batch_killed_halfway_resumes_to_the_uninterrupted_results(tmp_path, reference):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "oavc", *batch_args(out, REFERENCE_SEEDS, "--workers", "2")]
    proc = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    results = out / RESULTS_NAME
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and results.read_text().count("\n") >= 3:
                break
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the batch and its pool workers, at once
        proc.wait()
    text = results.read_text()
    done = text.splitlines()
    assert 3 <= len(done) < 2 * REFERENCE_SEEDS, "the kill must land halfway through"
    assert text.endswith("\n") and all(json.loads(line)["run_id"] for line in done)
    resumed = oavc(*batch_args(out, REFERENCE_SEEDS, "--workers", "2"))
    assert resumed.returncode == 0, resumed.stderr
    assert f"{2 * REFERENCE_SEEDS - len(done)} run now, {len(done)} already done" in resumed.stdout
    lines = results.read_text().splitlines()
    assert len(lines) == 2 * REFERENCE_SEEDS and lines[: len(done)] == done
    assert all(json.loads(line) for line in lines)
    assert comparable(results) == reference


def test_ctrl_c_stops_the_batch_keeps_whole_runs_and_writes_the_report(tmp_path, reference):
    out = tmp_path / "interrupted"
    args = [sys.executable, "-m", "oavc", *batch_args(out, 2, "--workers", "1")]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / RESULTS_NAME
    deadline = time.monotonic() + 300
    while proc.poll() is None and not (results.exists() and results.read_text().count("\n")):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    records = read_results(results)
    assert 1 <= len(records) < 4 and all(r["status"] == "ok" for r in records)
    assert {r["run_id"]: without_timing(r) for r in records} == {
        r["run_id"]: reference[r["run_id"]] for r in records
    }
    assert (out / "report.md").exists()
    resumed = oavc(*batch_args(out, 2, "--workers", "1"))
    assert resumed.returncode == 0 and f"{len(records)} already done" in resumed.stdout


def test_a_torn_last_line_is_ignored_and_cut_before_the_next_append(tmp_path):
    path = tmp_path / RESULTS_NAME
    with ResultsFile(path) as results:
        results.append({"run_id": "a/oavc/mpc/0", "status": "ok", "min": float("inf")})
        results.append({"run_id": "a/oavc/mpc/1", "status": "ok"})
    with open(path, "ab") as handle:
        handle.write(b'{"run_id": "a/oavc/mpc/2", "sta')  # a write cut short
    assert [r["run_id"] for r in read_results(path)] == ["a/oavc/mpc/0", "a/oavc/mpc/1"]
    assert read_results(path)[0]["min"] is None  # strict JSON: non-finite numbers are null
    with ResultsFile(path) as results:
        results.append({"run_id": "a/oavc/mpc/2", "status": "ok"})
    lines = path.read_text().splitlines()
    assert [json.loads(line)["run_id"] for line in lines][-1] == "a/oavc/mpc/2" and len(lines) == 3
    path.write_text('{"run_id": "x"}\nnot json\n{"run_id": "y"}\n')
    with pytest.raises(InputError, match="line 2"):
        read_results(path)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--planners", "oavc,nope"], "unknown planner 'nope'"),
        (["--controllers", "pid"], "controller"),
        (["--seeds", "0"], "--seeds"),
        (["--run-timeout", "0"], "--run-timeout"),
        (["--set", "agents.cnt=3"], "agents.cnt: unknown key"),
        (["--set", "agents.max_speed=1,-1"], "agents.max_speed: must be > 0"),
        (["--set", "seed=1,2"], "--set: seed: cannot be swept"),
        (["--set", "agents.max_speed=1,,2"], "--set: agents.max_speed: empty value"),
        # the effects' options against the run: found before any run, not as a run's error
        (["--set", "faults.rotor_loss.agent=1,6"], "faults.rotor_loss.agent: agent 6 does not"),
    ],
)
def test_bad_input_is_one_line_exit_2_before_any_run(tmp_path, args, message):
    out = tmp_path / "bad"
    proc = oavc("batch", str(STATIC), "--duration", "0.2", "--out", str(out), "--quiet", *args)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr
    assert not out.exists()


def test_a_bad_scenario_file_is_reported_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(STATIC.read_text().replace("[arena]", "[arena]\nwidth = 3"))
    out = tmp_path / "out"
    proc = oavc("batch", str(STATIC), str(bad), "--duration", "0.2", "--out", str(out))
    assert proc.returncode == 2 and "arena.width" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()


def test_bad_plugin_options_are_reported_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(STATIC.read_text() + "\n[controller.options]\nhorizon = 1\n")
    out = tmp_path / "out"
    proc = oavc("batch", str(bad), "--duration", "0.2", "--out", str(out))
    assert proc.returncode == 2 and "controller.options.horizon" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()


def test_resuming_with_another_duration_is_refused(tmp_path):
    out = tmp_path / "b"
    specs = plan_batch([STATIC], planners=["oavc"], duration=0.2)
    assert run_batch(specs, out, progress=False).exit_code == 0
    proc = oavc("batch", str(STATIC), "--planners", "oavc", "--duration", "0.4", "--out", str(out))
    assert proc.returncode == 2 and "requested_duration" in proc.stderr
    assert len(read_results(out / RESULTS_NAME)) == 1


def test_a_run_that_raises_is_recorded_as_error_and_the_batch_goes_on(tmp_path):
    out = tmp_path / "failing"
    env = plugin_env(tmp_path / "site")
    proc = oavc(
        "batch", str(STATIC), "--planners", "failing_planner,oavc", "--seeds", "2",
        "--duration", DURATION, "--workers", "2", "--out", str(out), "--quiet", env=env,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    records = {r["run_id"]: r for r in read_results(out / RESULTS_NAME)}
    assert len(records) == 4
    for seed in (0, 1):
        failed = records[f"static_target/failing_planner/mpc/{seed}"]
        assert failed["status"] == "error"
        assert "RuntimeError: failing_planner fails on purpose" in failed["error"]
        assert records[f"static_target/oavc/mpc/{seed}"]["status"] == "ok"
    report = (out / "report.md").read_text()
    assert "| failing_planner | mpc | 2 | 2 |" in report
    again = oavc(
        "batch", str(STATIC), "--planners", "failing_planner,oavc", "--seeds", "2",
        "--duration", DURATION, "--out", str(out), "--quiet", env=env,
    )  # fmt: skip
    assert again.returncode == 1 and "0 run now, 4 already done" in again.stdout


def test_a_dead_worker_loses_only_its_run_which_runs_again(tmp_path):
    # dies_once SIGKILLs its worker at its first tick (once: a marker file), as the kernel's
    # out-of-memory killer would; that must cost no other run and no finished line
    out, marker = tmp_path / "dead", tmp_path / "died"
    env = plugin_env(tmp_path / "site") | {DIE_ONCE_MARKER: str(marker)}
    proc = oavc(
        "batch", str(STATIC), "--planners", "dies_once,oavc", "--seeds", "2", "--duration",
        DURATION, "--workers", "2", "--out", str(out), "--quiet", env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert marker.exists(), "a dies_once run did kill its worker"
    lines = (out / RESULTS_NAME).read_text().splitlines()
    records = {r["run_id"]: r for r in map(json.loads, lines)}
    assert len(lines) == len(records) == 4  # one line per run: nothing written twice
    ignore = {"run_id", "planner"}  # dies_once plans like oavc once its worker is replaced
    for seed in (0, 1):
        dead, paper = (records[f"static_target/{p}/mpc/{seed}"] for p in ("dies_once", "oavc"))
        assert paper["status"] == "ok" and dead["status"] == "ok", (paper, dead)
        assert {k: v for k, v in without_timing(dead).items() if k not in ignore} == {
            k: v for k, v in without_timing(paper).items() if k not in ignore
        }


def test_a_run_over_the_wall_clock_limit_is_stopped_and_recorded_as_an_error(tmp_path):
    out = tmp_path / "hung"
    proc = oavc(
        "batch", str(STATIC), "--planners", "hangs", "--duration", DURATION, "--run-timeout",
        "3", "--out", str(out), "--quiet", env=plugin_env(tmp_path / "site"),
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    (record,) = read_results(out / RESULTS_NAME)
    assert record["status"] == "error" and record["error"] == "wall-clock limit 3 s exceeded"
    assert "static_target/hangs/mpc/0: error wall-clock limit 3 s exceeded" in proc.stdout
    assert "| hangs | mpc | 1 | 1 |" in (out / "report.md").read_text()


def test_the_pool_runs_a_task_lost_with_its_worker_again_a_bounded_number_of_times(tmp_path):
    marker = str(tmp_path / "died")
    tasks = [("ok", None, 0), ("die", None, 1), ("die_once", marker, 2), ("raise", None, 3)]
    outcomes = {o.task[2]: o for o in run_pool(pool_task, tasks, 2, max_losses=2)}
    assert sorted(outcomes) == [0, 1, 2, 3]
    assert (outcomes[0].result, outcomes[0].failure) == (0, None)
    assert (outcomes[2].result, outcomes[2].failure) == (2, None) and Path(marker).exists()
    assert outcomes[1].result is None and "died 3 times" in outcomes[1].failure
    assert "killed by SIGKILL" in outcomes[1].failure
    assert "ValueError: task 3 raises on purpose" in outcomes[3].failure


def test_the_pool_stops_a_task_over_the_wall_clock_limit_and_goes_on_with_a_fresh_worker():
    tasks = [("hang", None, 0), ("ok", None, 1), ("ok", None, 2)]
    outcomes = [(o.task[2], o.result, o.failure) for o in run_pool(pool_task, tasks, 1, timeout=2)]
    assert outcomes == [(0, None, "wall-clock limit 2 s exceeded"), (1, 1, None), (2, 2, None)]


def test_workers_that_cannot_start_fail_the_tasks_instead_of_being_restarted_forever():
    tasks = [("ok", None, i) for i in range(3)]
    outcomes = list(run_pool(pool_task, tasks, 2, preload=("no_such_module_for_oavc",)))
    assert len(outcomes) == 3
    assert all(o.failure == "workers cannot start: exit code 1" for o in outcomes)


def test_set_values_are_toml_split_at_top_level_commas():
    assert parse_sweep(
        ["localization.model=mocap,lighthouse", "target.position=[5, 5],[3,3]", 'a.b="x,y",true,1']
    ) == {
        "localization.model": ["mocap", "lighthouse"],  # bare words are strings
        "target.position": [[5, 5], [3, 3]],
        "a.b": ["x,y", True, 1],  # 1 and true are two values
    }
    for bad, message in [("a.b=[1,", "not a TOML value"), ("a.b=2,2", "value 2 given twice")]:
        with pytest.raises(InputError, match=message):
            parse_sweep([bad])
    with pytest.raises(InputError, match="given twice"):
        parse_sweep(["a.b=1", "a.b=2"])


def test_set_sweeps_a_grid_of_scenario_keys_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    args = [
        "batch", str(scenario_path("paper_moving_target")), "--duration", "0.2", "--workers", "2",
        "--set", "agents.count=3,4", "--set", "sensing.noise_std=0.05,0.2", "--out", str(out),
    ]  # fmt: skip
    proc = oavc(*args)  # no --quiet: stderr is a pipe, so plain progress lines, no bar
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr and "batch: 100% (4/4 runs" in proc.stderr, proc.stderr
    assert len([line for line in proc.stderr.splitlines() if line.startswith("batch: ")]) <= 11
    records = {r["run_id"]: r for r in read_results(out / RESULTS_NAME)}
    assert len(records) == 4
    for count in (3, 4):
        for noise in (0.05, 0.2):
            record = records[
                f"paper_moving_target[agents.count={count},sensing.noise_std={noise}]/oavc/mpc/0"
            ]
            assert record["set"] == {"agents.count": count, "sensing.noise_std": noise}
            assert record["n_agents"] == count and record["status"] == "ok"  # the worker varied it
    cost = {tuple(r["set"].values()): r["final_cost"] for r in records.values()}
    assert cost[3, 0.05] != cost[3, 0.2] and cost[4, 0.05] != cost[4, 0.2]  # the noise did too
    with open(out / "summary.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0])[5:7] == ["agents.count", "sensing.noise_std"]
    assert sorted((r["agents.count"], r["sensing.noise_std"]) for r in rows) == [
        ("3", "0.05"), ("3", "0.2"), ("4", "0.05"), ("4", "0.2"),
    ]  # fmt: skip
    report = (out / "report.md").read_text()
    assert "| planner | controller | set | runs |" in report
    assert "| oavc | mpc | `agents.count=4 sensing.noise_std=0.2` | 1 | 0 | 100% |" in report
    again = oavc(*args, "--quiet")
    assert again.returncode == 0 and "0 run now, 4 already done" in again.stdout


def test_compare_runs_every_registered_planner_and_records_on_request(tmp_path):
    from oavc.planners import registry

    out = tmp_path / "compare"
    proc = oavc(
        "compare", str(STATIC), "--seeds", "1", "--duration", "0.4", "--workers", "2",
        "--out", str(out), "--quiet", "--record",
    )  # fmt: skip
    assert proc.returncode in (0, 1), proc.stderr
    records = read_results(out / RESULTS_NAME)
    assert sorted(r["planner"] for r in records) == registry.names()
    report = (out / "report.md").read_text()
    for name in registry.names():
        assert f"| {name} | mpc | 1 |" in report
        rrd = out / "runs" / "static_target" / name / "mpc" / "0" / "recording.rrd"
        assert rrd.stat().st_size > 1_000


# ---------------------------------------------------------------------------- Dask
def _dask_command(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("dask")), *args]


@pytest.fixture
def dask_cluster(tmp_path):
    """A real Dask scheduler and two single-threaded workers on 127.0.0.1, always killed."""
    scheduler_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "dask.log", "wb")
    procs = []
    common = {"stdout": log, "stderr": subprocess.STDOUT, "start_new_session": True}
    try:
        procs.append(
            subprocess.Popen(
                _dask_command(
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(scheduler_file),
                ),  # fmt: skip
                **common,
            )
        )
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    _dask_command(
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                    ),  # fmt: skip
                    **common,
                )
            )
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()


def test_dask_cluster_gives_the_local_results(tmp_path, dask_cluster, reference):
    assert dask_cluster.startswith("tcp://127.0.0.1:")
    out = tmp_path / "dask"
    proc = oavc(*batch_args(out, 2, "--scheduler", dask_cluster))
    assert proc.returncode == 0, proc.stderr
    assert comparable(out / RESULTS_NAME) == subset(reference, 2)
    assert (out / "report.md").exists()
