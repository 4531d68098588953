"""The ``oavc`` command line. It parses, validates and calls library functions; nothing else.

Exit codes: 0 the run completed, 1 it completed with a contact, 2 bad input (one line on stderr
naming the file and the field, nothing written), 3 the run failed inside (status ``error`` in
``summary.json``), 130 interrupted (SIGINT/SIGTERM; the outputs cover the run up to the stop).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from oavc.errors import InputError

EXIT_OK, EXIT_COLLISION, EXIT_BAD_INPUT, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _ArgumentParser(argparse.ArgumentParser):
    """argparse that exits with code 2 and one line, like every other bad input."""

    def error(self, message: str):  # noqa: D401
        self.exit(EXIT_BAD_INPUT, f"oavc: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(prog="oavc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    run = sub.add_parser("run", help="fly one scenario in MuJoCo and write its outputs")
    run.add_argument("scenario", type=Path, help="scenario TOML file")
    run.add_argument("--planner", help="planner name (see `oavc planners`)")
    run.add_argument("--controller", help="controller: mpc or direct")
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

    replay = sub.add_parser("replay", help="open a recording in the Rerun viewer")
    replay.add_argument("recording", type=Path, help="recording.rrd")
    inspect = sub.add_parser("inspect", help="print what a recording holds (headless)")
    inspect.add_argument("recording", type=Path, help="recording.rrd")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "figure":
            return _cmd_figure(args)
        if args.command == "planners":
            return _cmd_planners()
        if args.command == "replay":
            return _cmd_replay(args)
        if args.command == "inspect":
            return _cmd_inspect(args)
    except InputError as exc:
        print(f"oavc: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_BAD_INPUT


def _cmd_planners() -> int:
    from oavc.planners import registry

    for name in registry.names():
        planner = registry.make(name)
        safe = "obstacle-safe" if planner.obstacle_safe else "not obstacle-safe"
        print(f"{name:20s} {safe}")
    return EXIT_OK


def _cmd_replay(args) -> int:
    from oavc.inspect_rrd import replay

    _require_file(args.recording)
    return replay(args.recording)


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
    print(f"wrote {args.out}")
    for key, value in report.items():
        print(f"{key}: {value}")
    return EXIT_OK


def _cmd_run(args) -> int:
    from oavc.planners import registry
    from oavc.scenario import load_scenario

    if args.planner is not None and args.planner not in registry.names():
        raise InputError(
            "--planner", "planner", f"unknown planner {args.planner!r}; known: "
            + ", ".join(registry.names())
        )
    scenario = load_scenario(
        args.scenario,
        seed=args.seed,
        duration=args.duration,
        planner=args.planner,
        controller=args.controller,
    )
    out = args.out if args.out is not None else Path("out") / scenario.name
    if out.exists() and not out.is_dir():
        raise InputError("--out", "out", f"{out} exists and is not a folder")

    from oavc.loop import run
    from oavc.outputs import write_json, write_npz

    recorder = None
    if not args.no_record:
        from oavc.rerun_recorder import RerunRecorder

        recorder = RerunRecorder(out / "recording.rrd")
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        result = run(scenario, recorder=recorder, progress=not args.quiet)
    except InputError:
        raise
    except Exception as exc:  # a failure inside the run: keep a summary that says so
        write_json(
            out / "summary.json",
            {
                "scenario": scenario.name,
                "seed": scenario.seed,
                "planner": scenario.planner.name,
                "controller": scenario.controller.name,
                "status": "error",
                "error": f"{type(exc).__name__}: {exc}",
            },
        )
        print(f"oavc: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        signal.signal(signal.SIGTERM, previous)
    write_npz(out / "trajectory.npz", result.trajectory)
    write_json(out / "summary.json", result.summary)
    if args.plots:
        from oavc.plots import write_run_figures

        for path in write_run_figures(result, out):
            print(f"wrote {path}")
    _print_summary(result.summary, out)
    status = result.summary["status"]
    if status == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_COLLISION if status == "collision" else EXIT_OK


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _print_summary(summary: dict, out: Path) -> None:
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
    print(f"outputs in {out}/ (summary.json, trajectory.npz)")


if __name__ == "__main__":
    sys.exit(main())
