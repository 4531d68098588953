"""The loop's per-step fast path (oavc/fastpath.py) flies the general path's trajectory exactly.

The general path is forced by a Python hook that changes nothing: the rotor drag behind a
wrapper (the same forces, but a callable the kernels cannot see into), or an identity own-state
hook.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from oavc import fastpath, loop
from oavc.controllers.base import Plan
from oavc.outputs import trajectory_digest
from oavc.paths import scenarios_dir
from oavc.recording import NullRecorder
from oavc.scenario import load_scenario, vary

DURATION = 1.5


def scenario(**changes):
    base = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=DURATION)
    return vary(base, changes) if changes else base


def general(sim: loop.Simulation) -> loop.Simulation:
    """``sim`` with the rotor drag behind a Python wrapper (without rotor drag: an identity
    own-state hook): no fast path."""
    drag = sim.plant._force_hook
    if drag is None:
        sim.hooks._own_state.append(lambda t, estimate: estimate)
    else:
        sim.plant.perturb(force=lambda t, p, v: drag(t, p, v))
    return sim


def figures(result) -> dict:
    summary = result.summary.to_json()
    for key in ("wall_time", "real_time_factor", "time_per_stage"):
        summary.pop(key)
    return summary


def test_the_default_scenario_takes_the_fast_path(monkeypatch):
    def general_step(self, t):
        raise AssertionError("the general path ran")

    monkeypatch.setattr(loop.Simulation, "_fly_step", general_step)
    sim = loop.prepare(scenario(duration=0.5))
    result = sim.fly(NullRecorder())
    assert sim._fast is not None
    assert result.summary.status.value == "ok"
    assert result.summary.time_per_stage["flight"] > 0.0


def test_a_python_hook_keeps_the_general_path():
    sim = general(loop.prepare(scenario(duration=0.1)))
    sim.start()
    assert sim._fast is None


@pytest.mark.parametrize(
    "changes",
    [
        {},  # realistic defaults: Lighthouse estimator, radio link, rotor drag
        {"localization": {"model": "perfect"}, "communication": {"model": "ideal"}},
        {"disturbances": {"rotor_drag": {"horizontal": 0.0, "vertical": 0.0}}},
        {"disturbances": {"rotor_drag": {"horizontal": 1e12}}},  # MuJoCo diverges: an error
    ],
    ids=["realistic", "truth", "no-drag", "diverging"],
)
def test_fast_and_general_paths_fly_bit_identical_trajectories(changes, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings (diverging) to MUJOCO_LOG.TXT here
    fast = loop.prepare(scenario(**changes))
    result = fast.fly(NullRecorder())
    assert fast._fast is not None
    slow = general(loop.prepare(scenario(**changes)))
    reference = slow.fly(NullRecorder())
    assert slow._fast is None
    diverging = changes.get("disturbances", {}).get("rotor_drag", {}).get("horizontal", 0) > 1
    if diverging:
        assert "physics diverged at t = " in result.summary.error
        assert result.summary.duration < DURATION
    assert trajectory_digest(result.trajectory) == trajectory_digest(reference.trajectory)
    assert figures(result) == figures(reference)
    if diverging:  # the outputs are the evidence; after the error the paths' objects may differ
        return
    for name in ("position", "velocity", "rotation", "quaternion", "angular_velocity", "thrust"):
        assert np.array_equal(getattr(fast.truth, name), getattr(slow.truth, name)), name
    for name in ("position", "velocity", "rotation", "quaternion", "angular_velocity"):
        assert np.array_equal(getattr(fast.state, name), getattr(slow.state, name)), name
    assert np.array_equal(fast.flight.motor_thrust, slow.flight.motor_thrust)
    assert np.array_equal(fast.plant._command, slow.plant._command)
    if not fast.onboard.perfect:
        assert np.array_equal(fast.onboard.x, slow.onboard.x)
        assert np.array_equal(fast.onboard.filter.P, slow.onboard.filter.P)
        assert fast.onboard.step_count == slow.onboard.step_count


def test_step_by_step_and_a_switch_to_the_general_path_change_nothing(monkeypatch):
    """Stepping one physics step at a time (every step hands the state back to the Python
    objects) and controller ticks whose plan is not a plain Plan (those take the general path,
    the others the fast one) fly the general path's trajectory."""

    class OtherPlan(Plan):  # the same plan, a type the kernels do not evaluate
        pass

    solve = loop.Simulation._solve_mpc
    ticks = []

    def alternating(self, t):
        solve(self, t)
        ticks.append(t)
        if len(ticks) % 2:
            plan = self.reference_plan
            self.reference_plan = OtherPlan(
                plan.t0, plan.accel, plan.position, plan.velocity, plan.dt, plan.start_time
            )
            self._fast.set_plan(self.reference_plan)

    reference = general(loop.prepare(scenario(duration=0.6))).fly(NullRecorder())
    monkeypatch.setattr(loop.Simulation, "_solve_mpc", alternating)
    sim = loop.prepare(scenario(duration=0.6))
    sim.start()
    assert sim._fast is not None
    while not sim.done:
        sim.step_ticks(1)
    result = sim.finish()
    assert len(ticks) > 4
    assert trajectory_digest(result.trajectory) == trajectory_digest(reference.trajectory)
    assert figures(result) == figures(reference)


def test_a_perturbation_attached_after_the_start_acts_from_then_on():
    """A force hook attached with ``Plant.perturb`` mid-run (the stepping API) is not skipped by
    the fast path: the run goes on on the general path with it, and the drones feel it."""
    scenario = load_scenario(scenarios_dir() / "paper_moving_target.toml", duration=1.0)
    sim = loop.prepare(scenario)
    sim.start(NullRecorder())
    sim.step_ticks(50)
    assert sim._fast is not None
    z0 = sim.truth.position[:, 2].copy()
    push = np.array([0.0, 0.0, -3.0])  # N down, about ten times the drones' weight
    sim.plant.perturb(force=lambda t, position, velocity: np.tile(push, (len(position), 1)))
    sim.step_ticks(100)
    assert sim._fast is None
    assert np.all(sim.truth.position[:, 2] < z0 - 0.3)


def test_cut_cells_give_the_figures_of_the_whole_cells():
    """The fast path's cell pack drops the padding rows behind the last used row (one row
    stands for them): the step figures, exit flags and running figures are the same bits as
    with every row, for padding in the middle and at the end, empty and overflowing cells."""
    from oavc.fastpath import _FIELDS, _pack_cells, _shape, _step_figures

    rng = np.random.default_rng(5)
    n, k = 6, 12
    sizes = [int(np.prod(_shape(shape, n))) for _, shape in _FIELDS]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    ints = np.concatenate([offsets[:-1], [n, 0, 0, 1, 0]]).astype(np.int64)
    names = [name for name, _ in _FIELDS]

    def view(work, name):
        at = names.index(name)
        return work[offsets[at] : offsets[at + 1]].reshape(_shape(_FIELDS[at][1], n))

    for trial in range(200):
        used = int(rng.integers(0, k + 1))
        normals = rng.normal(size=(n, k, 2))
        A = normals / np.linalg.norm(normals, axis=2, keepdims=True)
        b = rng.normal(size=(n, k)) * 0.5
        A[:, used:], b[:, used:] = 0.0, 1.0
        holes = rng.random((n, k)) < 0.2  # padding rows among the used ones
        A[holes] = 0.0
        b[holes] = rng.choice([1.0, -1.0], size=int(holes.sum()))
        if trial % 3 == 0 and used < k:  # an overflow in the tail
            b[rng.integers(n), rng.integers(used, k)] = -1.0
        if trial % 5 == 0:
            A[0], b[0] = 0.0, 1.0  # an empty cell
        target = rng.uniform(-1, 1, 2)
        results = []
        for pack in (np.concatenate([target, A.ravel(), b.ravel()]), _pack_cells(target, A, b)):
            work = np.zeros(offsets[-1])
            view(work, "true_position")[:, :2] = target * 0.5 + np.linspace(-0.5, 0.5, n)[:, None]
            view(work, "misc")[3] = 10.0  # slack
            view(work, "allowance")[:] = 0.05
            stats = view(work, "stats")
            stats[:] = 0.0, 0.0, np.inf, np.inf, 0.0, 0.0, 0.0
            flags = np.zeros((2, n), dtype=np.bool_)
            flags[0, ::2] = True
            track = np.zeros(4)
            candidates = view(work, "true_position")[:, :2].ravel().copy()  # anchors, no pairs
            rows = np.array([0, 0], dtype=np.int64)
            assert _step_figures(2, work, ints, flags, pack, candidates, rows, track)
            results.append((work.copy(), flags.copy(), track.copy()))
        (w1, f1, t1), (w2, f2, t2) = results
        for name in ("stats", "out", "excursions"):
            np.testing.assert_array_equal(view(w1, name), view(w2, name), err_msg=name)
        np.testing.assert_array_equal(f1, f2)
        np.testing.assert_array_equal(t1, t2)


@pytest.mark.parametrize(
    ("changes", "handed_back"),
    [
        ({}, set()),
        ({"planner": {"name": "voronoi"}, "duration": 4.0}, {fastpath.MAY_TOUCH, fastpath.RENEW}),
        ({"localization": {"model": "mocap"}}, {fastpath.DRAW}),  # fixes between broadcasts
    ],
    ids=["paper", "contacts", "draws"],
)
def test_the_compiled_run_of_steps_flies_the_step_by_step_fast_path(
    changes, handed_back, monkeypatch
):
    """The quiet steps in one compiled loop calling MuJoCo's C functions (oavc/native.py) fly
    the trajectory, figures and gate statistics of the fast path stepping from Python, also
    with contacts (the steps near them handed back with detection on), renewed pairs and new
    draws within a run of steps."""
    runs = []
    calls = []
    quiet = fastpath._run_quiet
    for direct in (True, False):
        with monkeypatch.context() as patch:
            if direct:

                def counted(*args):
                    outcome = quiet(*args)
                    calls.append(outcome[0])
                    return outcome

                patch.setattr(fastpath, "_run_quiet", counted)
            else:
                patch.setattr(fastpath, "direct_calls_safe", lambda model: False)
            sim = loop.prepare(scenario(**changes))
            result = sim.fly(NullRecorder())
            gate = sim.plant._contact_gate
            runs.append(
                (trajectory_digest(result.trajectory), figures(result), gate.steps, gate.skipped)
            )
    assert runs[0] == runs[1]
    assert len(calls) > 50
    assert handed_back <= set(calls)
    if fastpath.MAY_TOUCH in handed_back:  # contacts, detection on near them
        assert runs[0][1]["contacts"] > 0
        assert runs[0][3] < runs[0][2]


def test_the_compiled_clock_is_perf_counters():
    from numba import njit

    from oavc.native import CLOCK, CLOCK_ID, addresses, clock_ns

    calls = addresses()
    assert calls is not None  # Linux: MuJoCo's library and clock_gettime found

    @njit
    def now(calls):
        return clock_ns(calls[CLOCK], calls[CLOCK_ID])

    now(calls)
    before = time.perf_counter_ns()
    reading = now(calls)
    assert before <= reading <= time.perf_counter_ns()


def test_a_python_callback_keeps_mujoco_behind_its_bindings(monkeypatch):
    """A MuJoCo callback set from Python (the bindings turn its errors into ``mju_error``,
    which only they intercept) keeps every step on the bindings' calls, and it runs."""
    import mujoco

    from oavc.native import no_callbacks

    calls = []
    monkeypatch.setattr(fastpath, "_run_quiet", lambda *args: calls.append(1))
    seen = []
    sim = loop.prepare(scenario(duration=0.1))
    mujoco.set_mjcb_control(lambda model, data: seen.append(1))
    try:
        assert not no_callbacks(fastpath.addresses())
        result = sim.fly(NullRecorder())
    finally:
        mujoco.set_mjcb_control(None)
    assert no_callbacks(fastpath.addresses())
    assert result.summary.status.value == "ok"
    assert not calls and len(seen) >= 50


def test_an_interrupt_as_a_compiled_stretch_returns_keeps_the_steps_it_flew(monkeypatch):
    """numba checks no signal, so Ctrl-C during a compiled run of quiet steps is raised as the
    call returns and its result is lost: the run's bookkeeping still counts the steps flown."""
    compiled, calls = fastpath._run_quiet, []

    def interrupted_on_return(*args):
        result = compiled(*args)
        calls.append(result)
        if len(calls) == 40:
            raise KeyboardInterrupt
        return result

    monkeypatch.setattr(fastpath, "_run_quiet", interrupted_on_return)
    sim = loop.prepare(scenario(duration=1.0))
    result = sim.fly(NullRecorder())
    assert len(calls) == 40 and calls[-1][0] == fastpath.DONE
    flown = round(sim.plant.data.time / sim.plant.timestep)
    assert result.summary.status == "interrupted"
    assert sim.next_step == flown == sim.log.n_logged == calls[-1][1]
    assert result.summary.duration == pytest.approx(flown * sim.plant.timestep)


def test_friction_loss_set_mid_run_keeps_mujoco_behind_the_bindings(monkeypatch):
    """A constraint a user adds after load (writable model arrays) could make MuJoCo raise, so
    from then on the steps go through the bindings' error interceptor, not the compiled loop."""
    compiled, calls = fastpath._run_quiet, []
    sim = loop.prepare(scenario(duration=0.3))

    def counted(*args):
        calls.append(args[0])
        if len(calls) == 3:  # a user's change after load, mid-run
            sim.plant.model.dof_frictionloss[0] = 1e-6  # a friction-loss row from now on
        return compiled(*args)

    monkeypatch.setattr(fastpath, "_run_quiet", counted)
    result = sim.fly(NullRecorder())
    assert result.summary.status == "ok"
    assert len(calls) == 3  # none after the change
