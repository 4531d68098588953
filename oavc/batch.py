"""Headless batches: every (scenario, variant, planner, controller, seed) run, locally or on Dask.

Running batches
---------------
``oavc batch SCENARIO.toml... [options]`` flies every combination of the given scenarios,
planners (``--planners oavc,bvc``; default: each scenario's own), controllers
(``--controllers mpc,direct``; default: each scenario's own), sweeps (``--set KEY=V1,V2,...``,
below) and seeds (``--seeds N`` seeds from ``--seed-start S``, default 0) and writes, in
``--out DIR`` (default ``out/batch``):

- ``results.jsonl``: one JSON line per finished run: the run's ``summary.json`` fields plus
  ``run_id`` (``"scenario/planner/controller/seed"``; with ``--set``
  ``"scenario[key=value,...]/planner/controller/seed"``), ``set`` (``{dotted key: value}``, empty
  without ``--set``), ``scenario_path``, ``requested_duration``,
  ``capture_radius`` (``--capture-radius``, else the scenario's ``[target] capture_radius``) and
  ``time_to_capture`` (s, first time a pursuer is within it of the target; null if never: the
  run summary's, computed with that radius), ``mean_cell_area`` (m^2, over the run's cell snapshots),
  ``cost_series`` (H sampled at 1 Hz and at the last tick), ``planner_ticks``, ``mpc_ticks``,
  ``plan_time_per_tick`` and ``mpc_time_per_tick`` (s), ``trajectory_sha256`` (the digest of the
  arrays ``oavc run`` would write to ``trajectory.npz``, :func:`oavc.outputs.trajectory_digest`:
  equal digests, byte-identical trajectories). A run that raised, lost its worker too
  often or went over ``--run-timeout`` has ``status = "error"`` and ``error`` saying which.
  Lines are appended by the parent process only, whole lines even across a kill (see
  :mod:`oavc.results`, which also reads the file back). Non-finite numbers are ``null``.
- ``summary.csv``, ``report.md`` and ``plots/*.png`` (see :mod:`oavc.report`), regenerated from
  ``results.jsonl`` at the end of every batch, also after a resume or an interrupt.
- with ``--record``, ``runs/<scenario[variant]>/<planner>/<controller>/<seed>/recording.rrd``.

Running the same command again skips the finished runs (``ok``, ``collision``, ``error``; with
``--retry-errors`` errors are run again) and completes the rest. ``--duration S`` shortens every
run; resuming with another duration than the finished runs had is refused (use another ``--out``).
Bad input (a bad scenario file, an unknown planner or controller, a bad ``--set`` key or value)
is reported before any run starts: exit code 2 and one line. Otherwise the exit code is 0 when
every run of the batch is ``ok`` and 1 if any had a contact or an error (130 interrupted).

Sweeps: ``--set KEY=V1,V2,...`` (repeatable) makes each combination of the values of all the
``--set`` keys a variant of every scenario (the grid: ``--set agents.count=5,10 --set
communication.loss=0,0.2`` is 4 variants). Keys are dotted scenario keys; values are TOML
(``5``, ``0.2``, ``true``, ``"text"``, ``[1, 2]``; a bare word is a string; commas inside
brackets or quotes do not split). Every variant is built with :func:`oavc.scenario.vary` and
checked against the schema before any run starts; a run's worker gets the scenario path and the
overrides (:attr:`RunSpec.overrides`) and applies them the same way. ``name``, ``seed``,
``duration``, ``planner.name`` and ``controller.name`` have their own options and cannot be swept.

Interrupts: Ctrl-C, SIGTERM and SIGHUP stop a batch at once. The runs in flight are abandoned
(their workers killed, nothing of them written), every finished line stays, the report is
regenerated and the exit code is 130; the same command resumes. SIGKILL leaves no process
behind either: pool workers exit with their parent (:mod:`oavc.pool`).

Backends: ``--workers K`` processes of a local pool (:mod:`oavc.pool`, spawn start method;
``--workers 1`` runs in the calling process unless ``--run-timeout`` is given). Each worker runs
one run at a time, so a dead worker (killed for memory, a crash in native code) costs only the
run it held: that run is run again on a fresh worker, up to :data:`WORKER_RETRIES` times, then it
is an ``error`` saying the worker died that often; no other run and no finished line is touched.
``--run-timeout SECONDS`` (local backend; default: no limit, since run times range from seconds
to hours) stops a run that takes longer than that wall-clock time (its worker is killed and
replaced): status ``error``, ``"wall-clock limit N s exceeded"``. The clock starts when the worker
takes the run, after the worker's imports. ``--backend dask`` starts a Dask ``LocalCluster`` of K
single-threaded worker processes on 127.0.0.1; ``--scheduler tcp://HOST:PORT`` submits to an
existing cluster started with ``dask scheduler`` and ``dask worker tcp://HOST:PORT --nthreads 1``
(every worker needs this package installed and the scenario files at the same absolute paths);
Dask re-queues the runs of a dead worker itself. Each task is one run and carries only the
scenario path and overrides. Results are identical across backends and worker counts, apart
from the timing fields (:data:`oavc.results.TIMING_FIELDS`).

Progress goes to stderr (``--quiet``: none): a bar on a terminal, one plain line per 10 % of the
runs otherwise (logs, pipes; :mod:`oavc.progress`).

``oavc compare SCENARIO.toml --seeds N`` is a batch of every registered planner (``oavc
planners``, plug-ins included) on one scenario; it takes the same options (default ``--out
out/compare/<scenario name>``).
``oavc compare --suite standard`` flies the fixed, versioned comparison suite through the same
machinery and writes a leaderboard (:mod:`oavc.suite`).

Plug-in planners registered under the ``oavc.planners`` entry-point group (see
:mod:`oavc.planners.registry`) take part in batches like built-in ones.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import time
import traceback
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from oavc.errors import InputError
from oavc.options import validate
from oavc.results import RESULTS_NAME, ResultsFile, finished, finite_json, read_results
from oavc.summary import RunStatus
from oavc.validation import check_name

if TYPE_CHECKING:
    from oavc.runlog import CellSnapshot

DEFAULT_CAPTURE_RADIUS = 0.5  # m
WORKER_RETRIES = 2  # times a run lost with a dead local worker is run again
COST_SERIES_RATE = 1.0  # Hz, sampling of the H series stored in each line
BACKENDS = ("local", "dask")


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: what a worker needs, small and picklable.

    Attributes
    ----------
    scenario : str
        Scenario name (the file's ``name``).
    path : str
        Absolute path of the scenario TOML file.
    planner, controller : str
        Planner and controller names.
    seed : int
        Scenario seed, >= 0.
    duration : float or None
        Duration override, s; None keeps the file's.
    capture_radius : float
        Radius for ``time_to_capture``, m: the run's ``[target] capture_radius`` (set to it
        when the scenario has another).
    record_path : str or None
        Where to write the run's ``recording.rrd``; None for no recording.
    overrides : tuple of (str, value) pairs
        Scenario keys set by ``--set`` (dotted key, value), applied with
        :func:`oavc.scenario.vary` after loading; empty for the file as it is.
    """

    scenario: str
    path: str
    planner: str
    controller: str
    seed: int
    duration: float | None = None
    capture_radius: float = DEFAULT_CAPTURE_RADIUS
    record_path: str | None = None
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def variant(self) -> str:
        """``"[key=value,...]"`` of the overrides (values as compact JSON); ``""`` without any."""
        return variant_label(dict(self.overrides))

    @property
    def run_id(self) -> str:
        """``"scenario/planner/controller/seed"``, with the variant after the scenario name."""
        return f"{self.scenario}{self.variant}/{self.planner}/{self.controller}/{self.seed}"


def variant_label(overrides: dict[str, Any]) -> str:
    """``"[agents.count=5,communication.loss=0.2]"`` (compact JSON values); ``""`` if empty."""
    if not overrides:
        return ""
    items = (
        f"{key}={json.dumps(value, separators=(',', ':'))}" for key, value in overrides.items()
    )
    return "[" + ",".join(items) + "]"


@dataclass
class BatchOutcome:
    """What a batch did.

    Attributes
    ----------
    records : dict[str, dict]
        The result line of every run of the batch finished so far, by run id.
    ran : int
        Runs executed by this call (the others were finished before).
    skipped : int
        Runs found finished in ``results.jsonl`` and not run again.
    interrupted : bool
        True if Ctrl-C stopped the batch before every run finished.
    report : Path or None
        The ``report.md`` written at the end.
    """

    records: dict[str, dict] = field(default_factory=dict)
    ran: int = 0
    skipped: int = 0
    interrupted: bool = False
    report: Path | None = None

    @property
    def exit_code(self) -> int:
        """0 every run ok, 1 any contact or error (or a run missing), 130 interrupted."""
        if self.interrupted:
            return 130
        ok = all(r.get("status") == RunStatus.OK for r in self.records.values())
        return 0 if ok else 1


# ---------------------------------------------------------------------------- planning a batch
def plan_batch(
    scenarios: Sequence[str | Path],
    *,
    seeds: int = 1,
    seed_start: int = 0,
    planners: Sequence[str] | None = None,
    controllers: Sequence[str] | None = None,
    duration: float | None = None,
    capture_radius: float | None = None,
    record_dir: str | Path | None = None,
    sweep: Mapping[str, Sequence[Any]] | None = None,
) -> list[RunSpec]:
    """Validate the inputs and list every run of a batch, before any run starts.

    Parameters
    ----------
    scenarios : sequence of str or Path
        Scenario TOML files; their ``name`` values must differ.
    seeds : int
        Number of seeds, >= 1: ``seed_start, ..., seed_start + seeds - 1``.
    seed_start : int
        First seed, >= 0.
    planners, controllers : sequence of str, optional
        Names to combine; None uses each scenario's own.
    duration : float, optional
        Duration override, s, > 0.
    capture_radius : float, optional
        Capture radius for ``time_to_capture``, m, > 0; None: each scenario's (variant's)
        ``[target] capture_radius``.
    record_dir : str or Path, optional
        Folder under which each run writes ``<run_id>/recording.rrd``; None for no recordings.
    sweep : mapping of str to sequence, optional
        Values per dotted scenario key (from :func:`parse_sweep`): every combination is a run
        (the grid, in the keys' order), each checked with :func:`oavc.scenario.vary` here.

    Returns
    -------
    list of RunSpec
        Ordered by scenario, planner, controller, sweep combination, seed.

    Raises
    ------
    oavc.errors.InputError
        On a bad scenario file or override, an unknown planner, duplicate scenario names, or
        bad counts (the message names the file or option).
    """
    from oavc.planners import registry
    from oavc.scenario import load_scenario

    _check_counts(scenarios, seeds, seed_start, capture_radius)
    combinations = _combinations(sweep or {})
    known = registry.names()
    for name in planners or ():
        check_name(name, known, what="planner", source="--planners", key="planners")
        _check_planner(registry, name, "--planners", "planners")
    specs: list[RunSpec] = []
    names: dict[str, str] = {}
    for path in scenarios:
        base = load_scenario(path, duration=duration, seed=seed_start)
        if base.name in names:
            raise InputError(
                str(path), "name", f"{base.name!r} is also the name of {names[base.name]}"
            )
        names[base.name] = str(path)
        for planner in planners or (base.planner.name,):
            check_name(planner, known, what="planner", source=str(path), key="planner.name")
            _check_planner(registry, planner, str(path), "planner.name")
            for controller in controllers or (base.controller.name,):
                variant = load_scenario(
                    path, duration=duration, planner=planner, controller=controller
                )
                for overrides in combinations:
                    varied = _varied(variant, overrides, str(path))
                    _check_options(varied)
                    radius = float(
                        varied.target.capture_radius if capture_radius is None else capture_radius
                    )
                    for seed in range(seed_start, seed_start + seeds):
                        spec = RunSpec(
                            base.name, str(Path(path).resolve()), planner, controller, seed,
                            duration, radius, None, tuple(overrides.items()),
                        )  # fmt: skip
                        specs.append(_with_record_path(spec, record_dir))
    return specs


#: Keys ``--set`` cannot sweep: other options (or the run id) decide them.
RESERVED_KEYS = {
    "name": "the scenario name identifies the runs",
    "seed": "use --seeds and --seed-start",
    "duration": "use --duration",
    "planner.name": "use --planners",
    "controller.name": "use --controllers",
}
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z_][A-Za-z0-9_-]*)*")


def parse_sweep(texts: Sequence[str]) -> dict[str, list[Any]]:
    """``--set KEY=V1,V2,...`` options as ``{dotted key: [values]}``, in the order given.

    Each value is read as a TOML value (``5``, ``0.2``, ``true``, ``"text"``, ``[1, 2]``); a bare
    word that is not TOML (``mocap``) is a string. Commas inside brackets or quotes do not split.
    Whether a value suits its key is checked later, against the schema (:func:`plan_batch`).

    Raises
    ------
    oavc.errors.InputError
        A malformed option, a key given twice, a reserved key (:data:`RESERVED_KEYS`), an empty
        or repeated value (the message names ``--set`` and the key).
    """
    sweep: dict[str, list[Any]] = {}
    for text in texts:
        key, sep, values = text.partition("=")
        key = key.strip()
        if not sep or not _KEY.fullmatch(key):
            raise InputError("--set", text, "expected KEY=V1,V2,... with a dotted scenario key")
        if key in RESERVED_KEYS:
            raise InputError("--set", key, f"cannot be swept: {RESERVED_KEYS[key]}")
        if key in sweep:
            raise InputError("--set", key, "given twice; list all its values in one --set")
        parsed = [_toml_value(item, key) for item in _split_values(values, key)]
        texts = [json.dumps(value) for value in parsed]  # as in the run id (1 and true differ)
        for i, text in enumerate(texts):
            if text in texts[:i]:
                raise InputError("--set", key, f"value {text} given twice")
        sweep[key] = parsed
    return sweep


def _split_values(text: str, key: str) -> list[str]:
    """Split at the commas outside brackets, braces and quotes."""
    items, depth, quote, start = [], 0, None, 0
    for i, char in enumerate(text):
        if quote:
            quote = None if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
        elif char == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    items = [item.strip() for item in items]
    if any(not item for item in items):
        raise InputError("--set", key, f"empty value in {text!r}")
    return items


def _toml_value(text: str, key: str) -> Any:
    import tomllib

    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z0-9_.+-]+", text):  # a bare word: a string
            return text
        raise InputError("--set", key, f"{text!r} is not a TOML value") from None


def _combinations(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    keys = list(sweep)
    return [dict(zip(keys, values, strict=True)) for values in itertools.product(*sweep.values())]


def _varied(scenario, overrides: dict[str, Any], path: str):
    """The scenario with the overrides set (validated: a bad key or value names it)."""
    if not overrides:
        return scenario
    from oavc.scenario import vary

    return vary(scenario, overrides, source=f"{path} with --set {variant_label(overrides)[1:-1]}")


def _check_planner(registry, name: str, source: str, key: str) -> None:
    """A planner that cannot even be built (a broken plug-in) is bad input, found before any run."""
    try:
        registry.make(name, source=source)
    except InputError:
        raise
    except KeyError as exc:
        raise InputError(source, key, str(exc.args[0])) from None
    except Exception as exc:  # a plug-in factory that raises
        message = f"planner {name!r} cannot be built: {type(exc).__name__}: {exc}"
        raise InputError(source, key, message) from None


def _check_options(scenario) -> None:
    """What only a run's set-up would reject, checked for one variant before any run: the
    planner's and controller's ``[*.options]`` and the effects' options against the run (an agent
    index it does not have, a message fault with the ideal link)."""
    from oavc.controllers import registry as controllers
    from oavc.faults.base import Context
    from oavc.faults.hooks import Hooks
    from oavc.planners import registry as planners

    for kind, registry in (("planner", planners), ("controller", controllers)):
        section = getattr(scenario, kind)
        model = registry.options_model(section.name, source=scenario.source)
        validate(model, section.options, source=scenario.source, prefix=f"{kind}.options")
    Hooks.from_scenario(
        scenario, Context(n_drones=scenario.n_agents, timestep=scenario.physics.timestep)
    )


def _with_record_path(spec: RunSpec, record_dir: str | Path | None) -> RunSpec:
    """``record_dir/<scenario[variant]>/<planner>/<controller>/<seed>/recording.rrd``."""
    if record_dir is None:
        return spec
    parts = [_path_part(spec.scenario + spec.variant), spec.planner, spec.controller]
    folder = Path(record_dir).joinpath(*parts, str(spec.seed))
    return replace(spec, record_path=str(folder / "recording.rrd"))


def _path_part(text: str) -> str:
    """A run id part as one folder name (a ``/`` in a swept string value would nest folders)."""
    return re.sub(r"[^A-Za-z0-9._,=\[\]+-]", "_", text)


def _check_counts(scenarios, seeds: int, seed_start: int, capture_radius: float) -> None:
    if not scenarios:
        raise InputError("<command line>", "scenarios", "give at least one scenario file")
    if not isinstance(seeds, int) or seeds < 1:
        raise InputError("--seeds", "seeds", f"must be an integer >= 1, got {seeds!r}")
    if not isinstance(seed_start, int) or seed_start < 0:
        raise InputError(
            "--seed-start", "seed_start", f"must be an integer >= 0, got {seed_start!r}"
        )
    if capture_radius is not None and not (
        isinstance(capture_radius, int | float)
        and math.isfinite(capture_radius)
        and capture_radius > 0
    ):
        raise InputError(
            "--capture-radius", "capture_radius", f"must be > 0 m, got {capture_radius!r}"
        )


# ---------------------------------------------------------------------------- one run (worker)
def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Fly one run and return its result line; never raises for a failure inside the run.

    This is the task a worker executes (a module-level function, so it pickles by reference).

    Parameters
    ----------
    spec : RunSpec
        The run.

    Returns
    -------
    dict
        JSON-ready result line (see the module docstring); ``status`` is ``"error"`` with an
        ``error`` message if loading or flying the scenario raised.
    """
    try:
        record = _fly(spec)
    except Exception as exc:  # any failure of one run is data, not the end of the batch
        return error_line(
            spec, f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(limit=8)[-4000:]
        )
    return finite_json(_ids(spec) | record)


def _ids(spec: RunSpec) -> dict[str, Any]:
    """The fields of a result line that say which run it is."""
    return {
        "run_id": spec.run_id,
        "scenario_path": spec.path,
        "requested_duration": spec.duration,
        "capture_radius": spec.capture_radius,
        "set": dict(spec.overrides),
    }


def error_line(spec: RunSpec, message: str, **extra: Any) -> dict[str, Any]:
    """The result line of a run that gave no summary: status ``error`` with ``message``."""
    return finite_json(
        _ids(spec)
        | {
            "scenario": spec.scenario,
            "seed": spec.seed,
            "planner": spec.planner,
            "controller": spec.controller,
            "status": RunStatus.ERROR.value,
            "error": message,
        }
        | extra
    )


def _fly(spec: RunSpec) -> dict[str, Any]:
    from oavc.loop import run
    from oavc.outputs import trajectory_digest
    from oavc.scenario import load_scenario, vary

    scenario = load_scenario(
        spec.path,
        seed=spec.seed,
        duration=spec.duration,
        planner=spec.planner,
        controller=spec.controller,
    )
    scenario = _varied(scenario, dict(spec.overrides), spec.path)
    if scenario.target.capture_radius != spec.capture_radius:  # --capture-radius
        scenario = vary(scenario, {"target.capture_radius": spec.capture_radius})
    recorder = None
    if spec.record_path is not None:
        from oavc.rerun_recorder import RerunRecorder

        recorder = RerunRecorder(Path(spec.record_path))
    result = run(scenario, recorder=recorder, progress=False)
    summary = result.summary.to_json()
    traj = result.trajectory
    duration = result.summary.duration
    plan_ticks = max(1, round(duration * scenario.planner.rate))
    mpc_ticks = max(1, round(duration * scenario.controller.rate))
    stages = result.summary.time_per_stage
    summary.update(
        mean_cell_area=mean_cell_area(result.snapshots),
        cost_series=downsample_cost(traj["cost_t"], traj["cost"], COST_SERIES_RATE),
        planner_ticks=plan_ticks,
        mpc_ticks=mpc_ticks,
        plan_time_per_tick=stages.get("plan", 0.0) / plan_ticks,
        mpc_time_per_tick=stages.get("mpc", 0.0) / mpc_ticks,
        trajectory_sha256=trajectory_digest(traj),
    )
    if spec.record_path is not None:
        summary["recording"] = spec.record_path
    return summary


def mean_cell_area(snapshots: Sequence[CellSnapshot]) -> float | None:
    """Mean area of the non-empty cells over a run's cell snapshots, m^2; None if there are none.

    Parameters
    ----------
    snapshots : sequence of oavc.runlog.CellSnapshot
        ``RunResult.snapshots``: each with ``cells``, a list of (k, 2) vertex arrays, m.
    """
    areas = [_polygon_area(v) for snap in snapshots for v in snap.cells if len(v) >= 3]
    return float(np.mean(areas)) if areas else None


def _polygon_area(vertices: np.ndarray) -> float:
    x, y = np.asarray(vertices, dtype=float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def downsample_cost(times: np.ndarray, values: np.ndarray, rate: float) -> dict[str, list[float]]:
    """The configuration cost H at ``rate`` Hz: the first sample at or after each grid time.

    Parameters
    ----------
    times : np.ndarray
        Planner tick times, s, shape (K,), increasing.
    values : np.ndarray
        H at those times, m^2, shape (K,).
    rate : float
        Output rate, Hz, > 0.

    Returns
    -------
    dict
        ``{"t": [...], "H": [...]}`` at grid times 0, 1/rate, ... and the last tick, s and m^2.
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    values = np.asarray(values, dtype=float).reshape(-1)
    if times.size == 0:
        return {"t": [], "H": []}
    grid = np.arange(0.0, times[-1] + 1e-9, 1.0 / rate)
    if times[-1] - grid[-1] > 1e-9:  # keep the last tick, so short runs show where H ended
        grid = np.append(grid, times[-1])
    index = np.minimum(np.searchsorted(times, grid - 1e-9), times.size - 1)
    return {"t": grid.tolist(), "H": values[index].tolist()}


# ---------------------------------------------------------------------------- running a batch
def run_batch(
    specs: Sequence[RunSpec],
    out_dir: str | Path,
    *,
    workers: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    progress: bool = True,
    retry_errors: bool = False,
    run_timeout: float | None = None,
) -> BatchOutcome:
    """Run every spec not finished yet in ``out_dir/results.jsonl``, then write the report.

    Parameters
    ----------
    specs : sequence of RunSpec
        From :func:`plan_batch`.
    out_dir : str or Path
        Output folder (created).
    workers : int
        Worker processes, >= 1 (local: 1 runs in this process; dask: LocalCluster size).
    backend : {"local", "dask"}
        Process pool or Dask; a ``scheduler`` address implies ``"dask"``.
    scheduler : str, optional
        Address of a running Dask scheduler, e.g. ``"tcp://127.0.0.1:8786"``.
    progress : bool
        Show progress on stderr: a tqdm bar (runs done, ETA, contacts and errors so far) on a
        terminal, a line at every 10 % otherwise (:mod:`oavc.progress`).
    retry_errors : bool
        Run again the runs recorded with status ``error``.
    run_timeout : float, optional
        Wall-clock limit of one run, s (local backend; runs then always go to worker
        processes, also with ``workers=1``); None for no limit.

    Returns
    -------
    BatchOutcome

    Raises
    ------
    oavc.errors.InputError
        Before any run starts: bad ``workers``/``backend``/``run_timeout``, an ``out_dir`` that
        is a file, or finished runs in ``results.jsonl`` made with another duration or capture
        radius.
    """
    out = Path(out_dir)
    backend = "dask" if scheduler else backend
    done = check_batch(
        specs, out, workers=workers, backend=backend, scheduler=scheduler,
        retry_errors=retry_errors, run_timeout=run_timeout,
    )  # fmt: skip
    results_path = out / RESULTS_NAME
    outcome = BatchOutcome(records=dict(done), skipped=len(done))
    pending = [spec for spec in specs if spec.run_id not in done]
    bar = _progress(len(specs), len(done), enabled=progress)
    _update_bar(bar, outcome.records.values())
    stream = _execute(pending, workers, backend, scheduler, run_timeout)
    try:
        with ResultsFile(results_path) as results:
            for record in stream:
                if record.get("status") == RunStatus.INTERRUPTED:  # Ctrl-C reached the run first
                    raise KeyboardInterrupt
                results.append(record)
                outcome.records[record["run_id"]] = record
                outcome.ran += 1
                if bar is not None:
                    _update_bar(bar, outcome.records.values())
                    bar.update(1)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        stream.close()  # shut the pool or cluster down now, not at garbage collection
        if bar is not None:
            bar.close()
    from oavc.report import write_report

    outcome.report = write_report(out)
    return outcome


def check_batch(
    specs: Sequence[RunSpec],
    out_dir: str | Path,
    *,
    workers: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    retry_errors: bool = False,
    run_timeout: float | None = None,
    progress: bool = True,
) -> dict[str, dict]:
    """What :func:`run_batch` checks before any run, writing nothing; the finished records
    of ``out_dir/results.jsonl`` it would keep, by run id (``progress`` is ignored).

    Raises
    ------
    oavc.errors.InputError
        As :func:`run_batch`.
    """
    out = Path(out_dir)
    backend = "dask" if scheduler else backend
    _check_run_options(out, workers, backend, scheduler, run_timeout)
    wanted = {
        spec.run_id: {"requested_duration": spec.duration, "capture_radius": spec.capture_radius}
        for spec in specs
    }
    return finished(read_results(out / RESULTS_NAME), wanted, retry_errors)


def _check_run_options(
    out: Path, workers: int, backend: str, scheduler: str | None, run_timeout: float | None
) -> None:
    if run_timeout is not None:
        if not (
            isinstance(run_timeout, int | float) and math.isfinite(run_timeout) and run_timeout > 0
        ):
            raise InputError("--run-timeout", "run_timeout", f"must be > 0 s, got {run_timeout!r}")
        if backend == "dask":
            raise InputError(
                "--run-timeout", "run_timeout", "works with the local backend only, not with dask"
            )
    if not isinstance(workers, int) or workers < 1:
        raise InputError("--workers", "workers", f"must be an integer >= 1, got {workers!r}")
    if backend not in BACKENDS:
        raise InputError(
            "--backend", "backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}"
        )
    if scheduler is not None and "://" not in scheduler:
        raise InputError(
            "--scheduler",
            "scheduler",
            f"expected an address like tcp://HOST:PORT, got {scheduler!r}",
        )
    if out.exists() and not out.is_dir():
        raise InputError("--out", "out", f"{out} exists and is not a folder")


def _execute(
    specs: Sequence[RunSpec],
    workers: int,
    backend: str,
    scheduler: str | None,
    run_timeout: float | None,
) -> Generator[dict, None, None]:
    """Result lines in completion order (a generator: ``close()`` shuts the workers down)."""
    if backend == "dask" and specs:
        return _dask(specs, workers, scheduler)
    if (workers == 1 and run_timeout is None) or not specs:
        return (execute_run(spec) for spec in specs)
    return _local_pool(specs, workers, run_timeout)


def _local_pool(
    specs: Sequence[RunSpec], workers: int, run_timeout: float | None
) -> Generator[dict, None, None]:
    """The local pool (:mod:`oavc.pool`): a run lost with a dead worker is run again."""
    from oavc.pool import run_pool

    outcomes = run_pool(
        execute_run,
        specs,
        workers,
        timeout=run_timeout,
        max_losses=WORKER_RETRIES,
        preload=("oavc.loop", "oavc.scenario"),
    )
    try:
        for outcome in outcomes:
            yield (
                outcome.result
                if outcome.failure is None
                else error_line(outcome.task, outcome.failure)
            )
    finally:
        outcomes.close()  # kills the workers now if the batch stopped early


def _dask(
    specs: Sequence[RunSpec], workers: int, scheduler: str | None
) -> Generator[dict, None, None]:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
        )
        client = Client(cluster)
    else:
        client = _connect(Client, scheduler)
    try:
        futures = {}
        for spec in specs:
            future = client.submit(
                execute_run, spec, pure=False, key=f"oavc-{spec.run_id}-{time.time_ns()}"
            )
            futures[future] = spec
        for future in as_completed(futures):
            yield _result_or_error(futures[future], future.result)
    finally:
        client.cancel(list(futures)) if futures else None
        client.close()
        if cluster is not None:
            cluster.close()


def _connect(client_class, scheduler: str):
    try:
        client = client_class(scheduler, timeout="20s")
    except OSError as exc:
        raise InputError("--scheduler", "scheduler", f"cannot reach {scheduler}: {exc}") from None
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        client.close()
        raise InputError(
            "--scheduler", "scheduler", f"no worker joined {scheduler} within 60 s"
        ) from None
    return client


def _result_or_error(spec: RunSpec, result: Callable[[], dict]) -> dict:
    """The worker's line, or an error line if the worker itself died (the run did not return)."""
    try:
        return result()
    except Exception as exc:
        return error_line(spec, f"worker failed: {type(exc).__name__}: {exc}")


def _progress(total: int, initial: int, *, enabled: bool):
    if not enabled:
        return None
    from oavc.progress import progress

    return progress(total, initial=initial, unit="run", desc="batch", dynamic_ncols=True)


def _update_bar(bar, records) -> None:
    if bar is None:
        return
    records = list(records)
    contacts = sum(int(r.get("contacts") or 0) for r in records)
    errors = sum(r.get("status") == RunStatus.ERROR for r in records)
    bar.set_postfix(contacts=contacts, errors=errors, refresh=True)
