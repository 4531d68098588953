"""An interrupt that a library wraps into its own exception is still the user's stop.

pybind11 turns a KeyboardInterrupt during a module's initialization into ``ImportError:
initialization failed`` (seen on ``import mujoco`` when Ctrl-C lands during set-up), and numba
wraps one that lands while it loads or compiles a kernel. Both must end the command as an
interrupt (exit 130, status ``interrupted``), and a real failure must stay a failure.
"""

from __future__ import annotations

import json

import pytest
from conftest import scenario_path

from oavc import cli
from oavc.cli import EXIT_ERROR, EXIT_INTERRUPTED, main
from oavc.errors import caused_by_interrupt
from oavc.loop import Simulation


def wrapped(kind: type[Exception], message: str) -> Exception:
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise kind(message) from interrupt
    except kind as exc:
        return exc


def test_the_interrupt_is_found_through_causes_and_contexts():
    assert caused_by_interrupt(KeyboardInterrupt())
    assert caused_by_interrupt(wrapped(ImportError, "initialization failed"))
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ValueError("raised while handling it")  # noqa: B904 - the context is the point
    except ValueError as exc:
        assert caused_by_interrupt(exc)
    assert not caused_by_interrupt(RuntimeError("a real failure"))
    looped = RuntimeError("a cycle of contexts")
    looped.__context__ = RuntimeError("back")
    looped.__context__.__context__ = looped
    assert not caused_by_interrupt(looped)


def fail_on_third_call(monkeypatch, error: Exception) -> None:
    solve, calls = Simulation._solve_mpc, []

    def failing(self, t):
        calls.append(t)
        if len(calls) == 3:
            raise error
        return solve(self, t)

    monkeypatch.setattr(Simulation, "_solve_mpc", failing)


@pytest.mark.parametrize(
    ("error", "code", "status"),
    [
        (
            wrapped(RuntimeError, "Failed in nopython mode pipeline"),
            EXIT_INTERRUPTED,
            "interrupted",
        ),
        (RuntimeError("a stage that fails"), EXIT_ERROR, "error"),
    ],
)
def test_a_wrapped_interrupt_mid_flight_ends_the_run_interrupted(
    tmp_path, monkeypatch, error, code, status
):
    fail_on_third_call(monkeypatch, error)
    out = tmp_path / "out"
    argv = ["run", str(scenario_path("static_target")), "--duration", "1", "--out", str(out)]
    assert main([*argv, "--quiet", "--no-record"]) == code
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == status
    assert 0.0 < summary["duration"] < 1.0


def test_a_wrapped_interrupt_during_set_up_is_one_line_and_exit_130(monkeypatch, capsys):
    def interrupted_import(argv):
        raise wrapped(ImportError, "initialization failed")

    monkeypatch.setattr(cli, "_main", interrupted_import)
    assert main(["run", "static_target"]) == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "oavc: interrupted\n"


def test_an_import_error_of_its_own_is_not_taken_for_an_interrupt(monkeypatch):
    def broken_import(argv):
        raise ImportError("No module named 'missing'")

    monkeypatch.setattr(cli, "_main", broken_import)
    with pytest.raises(ImportError, match="missing"):
        main(["run", "static_target"])


class _Finalized:
    """An object whose finalizer is running when the interrupt comes (llvmlite's ``__del__``
    when numba loads a kernel mid-flight, in the run where this was seen)."""

    def __del__(self):
        raise KeyboardInterrupt


def test_an_interrupt_inside_a_finalizer_still_stops_the_run(tmp_path, monkeypatch, capsys):
    solve, calls = Simulation._solve_mpc, []

    def with_a_finalizer(self, t):
        calls.append(t)
        if len(calls) == 3:
            _Finalized()  # collected at once: its __del__ raises where Python cannot propagate
        return solve(self, t)

    monkeypatch.setattr(Simulation, "_solve_mpc", with_a_finalizer)
    out = tmp_path / "out"
    argv = ["run", str(scenario_path("static_target")), "--duration", "1", "--out", str(out)]
    assert main([*argv, "--quiet", "--no-record"]) == EXIT_INTERRUPTED
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and 0.0 < summary["duration"] < 1.0
    assert "Exception ignored" not in capsys.readouterr().err


def test_a_recorded_interrupt_does_not_outlive_its_command(tmp_path):
    """One that nothing raised (the command ended first) must not stop the next command."""
    from oavc import errors

    errors.note_lost_interrupt()
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    out = tmp_path / "out"
    argv = ["run", str(scenario_path("static_target")), "--duration", "0.2", "--out", str(out)]
    assert main([*argv, "--quiet", "--no-record"]) == 0
