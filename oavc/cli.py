"""The ``oavc`` command line. It parses, validates and calls library functions; nothing else.

Exit codes: 0 the run completed, 1 it completed with a contact, 2 bad input (one line on stderr
naming the file and the field, nothing written), 3 the run failed inside (status ``error`` in
``summary.json``), 130 interrupted (SIGINT/SIGTERM/SIGHUP; the outputs cover the run up to the
stop), 141 stdout closed early (``oavc inspect x | head``; the rest of the output is dropped
quietly, like a command killed by SIGPIPE).

Signals: :func:`main` first makes SIGTERM and SIGHUP raise ``KeyboardInterrupt`` like SIGINT
(unless they were ignored when oavc started, e.g. under ``nohup``), so the three stop a command
the same way at any moment: during the flight the run ends with status ``interrupted`` and its
outputs written; during set-up (imports, checks, preparing the world) the command stops with one
line, ``oavc: interrupted``, and exit code 130, no traceback. A signal before :func:`main` runs
(the interpreter starting) keeps its default action.
"""

from __future__ import annotations

import argparse
import functools
import os
import signal
import sys
from pathlib import Path

from oavc.errors import (
    InputError,
    caused_by_interrupt,
    forget_lost_interrupt,
    note_lost_interrupt,
)
from oavc.summary import RunStatus

EXIT_OK, EXIT_COLLISION, EXIT_BAD_INPUT, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_BROKEN_PIPE = 128 + 13  # 128 + SIGPIPE, what a shell reports for a command cut off by `head`
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)  # handled like SIGINT (Ctrl-C)
EXIT_CODES = {
    RunStatus.OK: EXIT_OK,
    RunStatus.COLLISION: EXIT_COLLISION,
    RunStatus.ERROR: EXIT_ERROR,
    RunStatus.INTERRUPTED: EXIT_INTERRUPTED,
}


class _ArgumentParser(argparse.ArgumentParser):
    """argparse that exits with code 2 and one line, like every other bad input."""

    def error(self, message: str):  # noqa: D401
        self.exit(EXIT_BAD_INPUT, f"oavc: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(prog="oavc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    run = sub.add_parser("run", help="fly one scenario in MuJoCo and write its outputs")
    run.add_argument(
        "scenario", type=Path, help="scenario TOML file, or the name of a bundled scenario"
    )
    run.add_argument("--planner", help="planner name (see `oavc planners`)")
    run.add_argument(
        "--controller", help="controller: mpc, direct, cbf or a plug-in (`oavc controllers`)"
    )
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--duration", type=float, help="override the duration, s")
    run.add_argument("--out", type=Path, help="output folder (default out/<scenario name>)")
    run.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    run.add_argument("--plots", action="store_true", help="also write the paper's figures (PNG)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")

    fig = sub.add_parser("figure", help="draw a figure of the paper")
    fig.add_argument("which", choices=["cells"], help="cells: OAVC vs Voronoi (Fig. 2)")
    fig.add_argument("--out", type=Path, default=Path("out/fig2_cells.png"), help="PNG path")
    fig.add_argument("--seed", type=int, default=0, help="seed of the random layout")

    sub.add_parser("planners", help="list the registered planners")
    schema = sub.add_parser("schema", help="print the JSON Schema of scenario files")
    schema.add_argument("--markdown", action="store_true", help="the README's key tables instead")
    schema.add_argument(
        "--write",
        type=Path,
        nargs="?",
        const=True,
        metavar="DIR",
        help="rewrite DIR/scenario.schema.json and DIR/README.md's key tables (default: scenarios/)",
    )
    sub.add_parser("controllers", help="list the registered controllers and their options")

    replay = sub.add_parser("replay", help="open a recording in the Rerun viewer")
    replay.add_argument("recording", type=Path, help="recording.rrd")
    replay.add_argument(
        "--web", action="store_true", help="serve the web viewer on 127.0.0.1 (no display needed)"
    )
    replay.add_argument("--port", type=int, default=9090, help="web viewer port (data: port + 1)")
    inspect = sub.add_parser("inspect", help="print what a recording holds (headless)")
    inspect.add_argument("recording", type=Path, help="recording.rrd")
    _add_batch_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code (see the module docstring)."""
    previous = _stop_on_signals()  # first thing: set-up can be interrupted cleanly too
    unraisable = sys.unraisablehook
    sys.unraisablehook = functools.partial(_interrupt_from_finalizer, unraisable)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("oavc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ImportError as exc:  # an interrupt during a compiled module's import (errors.py)
        if not caused_by_interrupt(exc):
            raise
        print("oavc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    finally:
        sys.unraisablehook = unraisable
        forget_lost_interrupt()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _interrupt_from_finalizer(previous, unraisable) -> None:
    """``sys.unraisablehook`` while a command runs: an interrupt that lands while a finalizer runs
    (a library's ``__del__``, e.g. llvmlite's when numba loads a kernel mid-flight) cannot leave
    it, and Python would print it and carry on; recorded instead, the flight raises it at its next
    tick and stops as for any interrupt. Anything else goes to the ``previous`` hook."""
    if issubclass(unraisable.exc_type, KeyboardInterrupt):
        note_lost_interrupt()  # the loop raises it at its next tick (errors.py)
        return
    previous(unraisable)


def _stop_on_signals() -> dict:
    """SIGTERM and SIGHUP raise KeyboardInterrupt (unless ignored); returns the old handlers."""
    previous = {}
    for signum in STOP_SIGNALS:
        if signal.getsignal(signum) is not signal.SIG_IGN:  # respect nohup
            previous[signum] = signal.signal(signum, _raise_interrupt)
    return previous


def _drop_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so the flush at exit cannot fail again.

    The recipe of the Python documentation (``signal``, "Note on SIGPIPE").
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no usable stdout descriptor: nothing left to protect
        pass
    finally:
        os.close(devnull)


def _main(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)
    commands = {
        "run": _cmd_run,
        "figure": _cmd_figure,
        "planners": _cmd_planners,
        "schema": _cmd_schema,
        "controllers": _cmd_controllers,
        "replay": _cmd_replay,
        "inspect": _cmd_inspect,
        "batch": _cmd_batch,
        "compare": _cmd_compare,
    }
    try:
        code = commands[args.command](args)
        sys.stdout.flush()  # a closed pipe shows here, inside main, not at exit
        return code
    except InputError as exc:
        print(f"oavc: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _cmd_planners(args) -> int:
    from oavc.planners import registry

    def describe(name: str) -> str:
        return "obstacle-safe" if registry.make(name).obstacle_safe else "not obstacle-safe"

    return _print_registered(registry.names(), describe)


def _cmd_controllers(args) -> int:
    import json

    from oavc.controllers import registry
    from oavc.controllers.base import ControllerContext

    # Built only to be described: limits of a typical small drone, one agent.
    context = ControllerContext(
        n_agents=1, max_speed=1.0, max_accel=2.0, n_halfplanes=16, period=0.05
    )
    registered = registry.available()

    def describe(name: str) -> str:
        controller = registry.make(name, None, context, source="oavc controllers")
        kind = "cell-constrained" if controller.cell_constrained else "not cell-constrained"
        model = registry.options_model(name)
        defaults = [f"{key}={json.dumps(f.default)}" for key, f in model.model_fields.items()]
        options = "options: " + (", ".join(defaults) if defaults else "none")
        return f"{kind:21s} {options} ({registered[name].origin})"

    return _print_registered(sorted(registered), describe)


def _print_registered(names, describe) -> int:
    """One line per plug-in, ``NAME  describe(NAME)``; one that cannot be built is an error line."""
    status = EXIT_OK
    for name in names:
        try:
            line = describe(name)
        except InputError as exc:
            print(f"oavc: error: {exc}", file=sys.stderr)
            status = EXIT_BAD_INPUT
            continue
        print(f"{name:20s} {line}")
    return status


def _cmd_schema(args) -> int:
    from oavc import scenario_docs

    if args.write is not None:
        from oavc.paths import scenarios_dir

        folder = scenarios_dir() if args.write is True else args.write
        for path in scenario_docs.write(folder):
            print(f"wrote {path}")
        return EXIT_OK
    print(scenario_docs.markdown() if args.markdown else scenario_docs.schema_text(), end="")
    return EXIT_OK


def _cmd_replay(args) -> int:
    from oavc.inspect_rrd import replay

    _require_file(args.recording)
    return replay(args.recording, web=args.web, port=args.port)


def _cmd_inspect(args) -> int:
    from oavc.inspect_rrd import format_report, inspect

    _require_file(args.recording)
    print(format_report(inspect(args.recording)))
    return EXIT_OK


def _require_file(path: Path) -> None:
    if not path.is_file():
        raise InputError(str(path), "<file>", "not found")


def _cmd_figure(args) -> int:
    from oavc.figures import cell_comparison_figure

    report = cell_comparison_figure(args.out, seed=args.seed)
    print(f"{'agent':>5} {'area OAVC/Voronoi':>18} {'OAVC meets':>11} {'Voronoi meets':>14}")
    rows = zip(
        report["area_ratio"],
        report["oavc_meets_obstacle"],
        report["voronoi_meets_obstacle"],
        strict=True,
    )
    for i, (ratio, oavc_hit, voronoi_hit) in enumerate(rows):
        print(f"{i:>5} {ratio:>18.3f} {oavc_hit!s:>11} {voronoi_hit!s:>14}")
    print(
        f"cells meeting an obstacle: OAVC {report['oavc_cells_intersecting_obstacles']}, "
        f"Voronoi {report['voronoi_cells_intersecting_obstacles']}"
    )
    print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_run(args) -> int:
    from oavc.planners import registry
    from oavc.scenario import load_scenario
    from oavc.validation import check_name

    if args.planner is not None:
        check_name(
            args.planner, registry.names(), what="planner", source="--planner", key="planner"
        )
    from oavc.paths import resolve_scenario

    scenario = load_scenario(
        resolve_scenario(args.scenario),
        seed=args.seed,
        duration=args.duration,
        planner=args.planner,
        controller=args.controller,
    )
    out = args.out if args.out is not None else Path("out") / scenario.name
    from oavc.loop import prepare
    from oavc.outputs import RUN_FIGURES, RunFolder, signals_deferred
    from oavc.recording import NullRecorder, Recorder

    folder = RunFolder(out)  # the run owns it (see oavc.outputs)
    recorder: Recorder = NullRecorder()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        simulation = prepare(scenario)  # every input check, before any output is opened
        # created, the previous run's outputs removed; not a folder, not writable or holding
        # files oavc may not replace: bad input found before flying, nothing changed
        folder.claim(_identity(scenario))
        if not args.no_record:
            from oavc.rerun_recorder import RerunRecorder, partial_path

            path = folder.reserve("recording.rrd")
            folder.reserve(partial_path(path).name)  # listed before the recorder creates it
            recorder = RerunRecorder(path)
        result = simulation.fly(recorder, progress=not args.quiet)
    except InputError:
        raise
    except KeyboardInterrupt:  # before the flight began: the manifest says so, not "running"
        if folder.claimed:
            with signals_deferred():
                recorder.end(None)  # idempotent; the recording (if any) under its real name
                folder.finish(RunStatus.INTERRUPTED.value)
        raise
    except Exception as exc:  # the world could not be set up: say so in summary.json too
        error = f"{type(exc).__name__}: {exc}"
        folder.claim(_identity(scenario))
        folder.write_json(
            "summary.json", _identity(scenario) | {"status": RunStatus.ERROR.value, "error": error}
        )
        folder.finish(RunStatus.ERROR.value)
        print(f"oavc: run failed: {error}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        signal.signal(signal.SIGTERM, previous)
    summary = result.summary.to_json()
    with signals_deferred():  # a flown run's evidence is written whole; an interrupt then stops
        folder.write_npz("trajectory.npz", result.trajectory)
        folder.write_json("summary.json", summary)
        folder.finish(summary["status"])
    if args.plots and len(result.trajectory["t"]):
        from oavc.plots import write_run_figures

        for name in RUN_FIGURES:
            folder.reserve(name)
        write_run_figures(result, out)
    _print_summary(summary, out, [name for name in folder.files if (out / name).exists()])
    status = result.summary.status
    if status is RunStatus.ERROR:
        print(f"oavc: run failed: {result.summary.error}", file=sys.stderr)
    return EXIT_CODES[RunStatus(status)]


def _identity(scenario) -> dict:
    return {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "planner": scenario.planner.name,
        "controller": scenario.controller.name,
    }


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _print_summary(summary: dict, out: Path, written: list[str]) -> None:
    keys = (
        "status",
        "duration",
        "real_time_factor",
        "contacts",
        "min_obstacle_clearance",
        "min_agent_clearance",
        "cell_exits",
        "mpc_fallbacks",
        "mean_tracking_error",
        "final_cost",
    )
    for key in keys:
        value = summary.get(key)
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:24s} {text}")
    print(f"outputs in {out}/: {', '.join(written)}")


def _add_batch_parsers(sub) -> None:
    """``batch`` and ``compare`` (see :mod:`oavc.batch`)."""
    batch = sub.add_parser("batch", help="run scenarios x planners x controllers x seeds headless")
    batch.add_argument("scenarios", type=Path, nargs="+", help="scenario TOML files")
    batch.add_argument("--planners", help="comma-separated planner names (default: the scenario's)")
    batch.add_argument("--out", type=Path, default=Path("out/batch"), help="output folder")
    compare = sub.add_parser(
        "compare",
        help="run every registered planner on one scenario, or the standard suite (--suite)",
    )
    compare.add_argument("scenario", type=Path, nargs="?", help="scenario TOML file")
    compare.add_argument(
        "--out",
        type=Path,
        help="output folder (default out/compare/<name>; with --suite out/suite/<version>)",
    )
    compare.add_argument(
        "--suite",
        help="fly a fixed, versioned suite instead of one scenario: standard (see oavc.suite; "
        "default 20 seeds)",
    )
    compare.add_argument(
        "--families", help="with --suite: comma-separated families to fly (default: all)"
    )
    for p in (batch, compare):
        p.add_argument("--seeds", type=int, default=1, help="number of seeds (default 1)")
        p.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
        p.add_argument("--controllers", help="comma-separated: mpc,direct (default: scenario.s)")
        p.add_argument("--duration", type=float, help="override every run's duration, s")
        p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
        p.add_argument("--backend", choices=["local", "dask"], default="local", help="executor")
        p.add_argument("--scheduler", help="address of a running Dask scheduler (tcp://HOST:PORT)")
        p.add_argument(
            "--capture-radius",
            type=float,
            help="for time to capture, m (default: each scenario's [target] capture_radius)",
        )
        p.add_argument("--record", action="store_true", help="write each run's recording.rrd")
        p.add_argument("--retry-errors", action="store_true", help="run failed runs again")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY=V1,V2,...",
            help="sweep a dotted scenario key over TOML values (repeatable: the grid of all)",
        )
        p.add_argument(
            "--run-timeout",
            type=float,
            metavar="SECONDS",
            help="wall-clock limit of one run; over it the run is stopped, status error "
            "(default: no limit)",
        )
    compare.set_defaults(seeds=None)  # 1 for a scenario, the suite's 20 with --suite


def _names(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [name.strip() for name in text.split(",") if name.strip()]
    return names or None


def _cmd_batch(args, planners: list[str] | None = None) -> int:
    from oavc.batch import parse_sweep, plan_batch, run_batch
    from oavc.paths import resolve_scenario

    scenarios = [resolve_scenario(s) for s in getattr(args, "scenarios", None) or [args.scenario]]
    if planners is None:
        planners = _names(getattr(args, "planners", None))
    out = args.out
    specs = plan_batch(
        scenarios,
        seeds=args.seeds,
        seed_start=args.seed_start,
        planners=planners,
        controllers=_names(args.controllers),
        duration=args.duration,
        capture_radius=args.capture_radius,
        record_dir=(out / "runs") if args.record else None,
        sweep=parse_sweep(args.set),
    )
    outcome = run_batch(specs, out, **_execution(args))
    records = outcome.records.values()
    bad = [r for r in records if r.get("status") != RunStatus.OK]
    print(
        f"{len(specs)} runs: {outcome.ran} run now, {outcome.skipped} already done, "
        f"{sum(r.get('status') == RunStatus.COLLISION for r in bad)} with contacts, "
        f"{sum(r.get('status') == RunStatus.ERROR for r in bad)} errors"
    )
    for record in bad[:10]:
        print(f"  {record['run_id']}: {record.get('status')} {record.get('error', '')}".rstrip())
    print(f"results in {out}/ (results.jsonl, summary.csv, report.md)")
    if outcome.interrupted:
        print("interrupted: the finished runs are kept; run the same command again to resume")
    return outcome.exit_code


def _execution(args) -> dict:
    """How ``batch`` and ``compare`` fly their runs (the options both share)."""
    return dict(
        workers=args.workers,
        backend=args.backend,
        scheduler=args.scheduler,
        progress=not args.quiet,
        retry_errors=args.retry_errors,
        run_timeout=args.run_timeout,
    )


def _cmd_compare(args) -> int:
    from oavc.paths import resolve_scenario
    from oavc.planners import registry
    from oavc.scenario import load_scenario

    if args.suite is not None:
        return _cmd_suite(args)
    if args.scenario is None:
        raise InputError("compare", "scenario", "give a scenario file or --suite standard")
    if args.families is not None:
        raise InputError("--families", "families", "applies only with --suite")
    if args.seeds is None:
        args.seeds = 1
    args.scenario = resolve_scenario(args.scenario)
    if args.out is None:
        args.out = Path("out") / "compare" / load_scenario(args.scenario).name
    return _cmd_batch(args, planners=registry.names())


def _cmd_suite(args) -> int:
    from oavc.suite import SUITE_VERSION, run_suite, suite_options

    if args.scenario is not None:
        raise InputError("compare", "scenario", "give a scenario file or --suite, not both")
    fixed = {
        "--set": bool(args.set),
        "--seed-start": args.seed_start != 0,
        "--capture-radius": args.capture_radius is not None,
        "--record": args.record,
    }
    for option, given in fixed.items():
        if given:
            raise InputError(
                option, option[2:], "the suite is fixed; it does not apply with --suite"
            )
    options = suite_options(
        args.suite,
        seeds=args.seeds,
        families=_names(args.families),
        controllers=_names(args.controllers),
        duration=args.duration,
    )
    out = args.out or Path("out") / "suite" / SUITE_VERSION
    outcome, leaderboard = run_suite(options, out, **_execution(args))
    records = outcome.records.values()
    print(
        f"suite {SUITE_VERSION}: {outcome.ran} run now, {outcome.skipped} already done, "
        f"{sum(r.get('status') == RunStatus.COLLISION for r in records)} with contacts, "
        f"{sum(r.get('status') == RunStatus.ERROR for r in records)} errors"
    )
    print(f"leaderboard in {leaderboard} and {leaderboard.with_suffix('.csv')}")
    if outcome.interrupted:
        print("interrupted: the finished runs are kept; run the same command again to resume")
        return outcome.exit_code
    return EXIT_OK  # contacts and errors are results of the suite: they are in the table


if __name__ == "__main__":
    sys.exit(main())
