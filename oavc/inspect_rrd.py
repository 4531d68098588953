"""Read a recording headless (``oavc inspect``); open it in the viewer (``oavc replay``).

Imports rerun only lazily (``rerun.chunk.RrdReader`` inside :func:`inspect`): the recorder
stays the one module that needs it at import time.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from oavc.errors import InputError

TIMELINE = "sim_time"
PROPERTIES_ENTITY = "/__properties/oavc"
SUMMARY_ENTITY = "/__properties/summary"
CONTACTS_ENTITY = "/world/contacts"
OVERLAPS_ENTITY = "/plots/cell_overlaps"  # overlapping cell pairs at the latest planner tick
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}  # what stops `oavc replay`


def _first(batch_row: dict[str, Any], key: str, default: Any = None) -> Any:
    """The single value of a one-element list column (AnyValues), or ``default``."""
    value = batch_row.get(key)
    if isinstance(value, list):
        return value[0] if value else default
    return default if value is None else value


def _read_chunks(path: Path) -> tuple[list[Any], bool]:
    """All chunks of the file's first recording, and whether the file had to be salvaged.

    A file whose writer was killed mid-message is cut at its last complete message with
    ``rerun rrd optimize`` (into a temporary file) and read from there.
    """
    if not path.is_file():
        raise InputError(str(path), "<file>", "no such recording file")
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer" warning for runs that were killed
            return RrdReader(path).stream().to_chunks(), False
    except Exception as error:  # the reader raises several types for bad files
        reason = f"{type(error).__name__}: {error}"
    binary = rerun_binary()
    if binary is not None:
        with tempfile.TemporaryDirectory(prefix="oavc-salvage-") as tmp:
            salvaged = Path(tmp) / "salvaged.rrd"
            done = subprocess.run(
                [str(binary), "rrd", "optimize", str(path), "-o", str(salvaged)],
                capture_output=True,
                check=False,
            )
            if done.returncode == 0 and salvaged.is_file():
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        return RrdReader(salvaged).stream().to_chunks(), True
                except Exception:
                    pass
    raise InputError(str(path), "<file>", f"not a readable Rerun recording ({reason})")


def _times(batch: Any) -> np.ndarray:
    """The ``sim_time`` column of a record batch (Arrow duration[ns]) in seconds."""
    return np.asarray(batch.column(TIMELINE).cast(pa.int64()), dtype=float) * 1e-9


def _contact_rows(chunk: Any) -> list[dict[str, Any]]:
    rows = []
    batch = chunk.to_record_batch()
    times = _times(batch)
    for row, time in zip(batch.drop_columns([TIMELINE]).to_pylist(), times, strict=True):
        position = _first(row, "Points3D:positions")
        rows.append(
            {
                "time": float(time),
                "kind": _first(row, "kind"),
                "geom1": _first(row, "geom1"),
                "geom2": _first(row, "geom2"),
                "position": None if position is None else [float(v) for v in position],
                "penetration": _first(row, "penetration"),
            }
        )
    return rows


def inspect(path: str | Path) -> dict[str, Any]:
    """Summarize a recording written by :class:`oavc.rerun_recorder.RerunRecorder`.

    Parameters
    ----------
    path : str or Path
        The ``.rrd`` file.

    Returns
    -------
    dict
        ``path``; ``rerun_version``, ``scenario``, ``seed``, ``planner``, ``controller``,
        ``scenario_text``, ``recording_id`` (as stored; None if absent); ``entities``: entity path
        -> ``{"static": bool, "frames": int}`` (frames = temporal rows on ``sim_time``);
        ``time_range``: (first, last) ``sim_time``, s, or None; ``contacts``: list of dicts
        ``time`` (s), ``kind``, ``geom1``, ``geom2``, ``position`` (m, world coordinates:
        the recording's origin added back), ``penetration`` (m),
        sorted by time; ``cell_overlaps``: ``frames`` (recorded frames with overlapping cells),
        ``max`` (most pairs at once) and ``first`` (time of the first, s, or None), from the
        ``plots/cell_overlaps`` series; ``summary``: the run summary (None if the run died before ending);
        ``complete``: whether a summary was stored; ``salvaged``: whether the file was cut
        mid-message (writer killed) and read up to its last complete message.

    Raises
    ------
    InputError
        If the file is missing or is not a readable recording.
    """
    path = Path(path)
    chunks, salvaged = _read_chunks(path)
    entities: dict[str, dict[str, Any]] = {}
    properties: dict[str, Any] = {}
    summary = None
    contacts: list[dict[str, Any]] = []
    overlaps: list[tuple[float, float]] = []  # (time, pairs) of the cell_overlaps series
    first, last = float("inf"), float("-inf")
    for chunk in chunks:
        entity = chunk.entity_path
        record = entities.setdefault(entity, {"static": False, "frames": 0})
        if chunk.is_static:
            record["static"] = True
            if entity == PROPERTIES_ENTITY:
                properties = {
                    k: _first(v, k) for v in chunk.to_record_batch().to_pylist() for k in v
                }
            elif entity == SUMMARY_ENTITY:
                summary = json.loads(_first(chunk.to_record_batch().to_pylist()[-1], "json"))
            continue
        if TIMELINE not in chunk.timeline_names:
            continue
        record["frames"] += chunk.num_rows
        times = _times(chunk.to_record_batch())
        if len(times):
            first, last = min(first, times.min()), max(last, times.max())
        if entity == CONTACTS_ENTITY:
            contacts.extend(_contact_rows(chunk))
        elif entity == OVERLAPS_ENTITY:
            batch = chunk.to_record_batch()
            rows = batch.drop_columns([TIMELINE]).to_pylist()  # ns durations: not timedelta
            values = [_first(row, "Scalars:scalars", 0.0) for row in rows]
            overlaps.extend(zip(_times(batch).tolist(), values, strict=True))
    if not entities:
        raise InputError(str(path), "<file>", "the recording holds no data")
    # stored relative to the recording's origin (oavc.rerun_recorder, "Precision"); older: 0
    origin = np.array([properties.get("origin_x") or 0.0, properties.get("origin_y") or 0.0, 0.0])
    for contact in contacts:
        if contact["position"] is not None:
            contact["position"] = (np.asarray(contact["position"]) + origin).tolist()
    return {
        "path": str(path),
        "rerun_version": properties.get("rerun_version"),
        "scenario": properties.get("scenario"),
        "seed": properties.get("seed"),
        "planner": properties.get("planner"),
        "controller": properties.get("controller"),
        "scenario_text": properties.get("scenario_text"),
        "recording_id": properties.get("recording_id"),
        "entities": dict(sorted(entities.items())),
        "time_range": None if first > last else (float(first), float(last)),
        "contacts": sorted(contacts, key=lambda c: c["time"]),
        "cell_overlaps": _overlap_report(overlaps),
        "summary": summary,
        "complete": summary is not None,
        "salvaged": salvaged,
    }


def _overlap_report(series: list[tuple[float, float]]) -> dict[str, Any]:
    """Frames with overlapping cells, the most pairs at once and the first time, of a series."""
    hits = sorted((t, v) for t, v in series if v and v > 0)
    return {
        "frames": len(hits),
        "max": int(max((v for _, v in hits), default=0)),
        "first": hits[0][0] if hits else None,
    }


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def format_report(report: dict[str, Any]) -> str:
    """Human-readable text of an :func:`inspect` result.

    Parameters
    ----------
    report : dict
        As returned by :func:`inspect`.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    time_range = report["time_range"]
    span = (
        "no timed data" if time_range is None else f"{time_range[0]:.3f} s to {time_range[1]:.3f} s"
    )
    lines = [
        f"recording  {report['path']}",
        f"rerun      {report['rerun_version']}",
        f"scenario   {report['scenario']}  seed {report['seed']}  planner {report['planner']}"
        f"  controller {report['controller']}",
        f"sim_time   {span}",
        f"complete   {'yes' if report['complete'] else 'no (run stopped before end)'}"
        + (
            "  (file was cut mid-write; read to its last complete message)"
            if report["salvaged"]
            else ""
        ),
    ]
    summary = report["summary"] or {}
    if summary:
        keys = (
            "status",
            "contacts",
            "min_obstacle_clearance",
            "min_agent_clearance",
            "cell_exits",
            "cell_overlaps",
            "mpc_fallbacks",
        )
        shown = [f"{k}={_short(summary[k])}" for k in keys if k in summary]
        lines.append("summary    " + "  ".join(shown))
    lines.append(f"contacts   {len(report['contacts'])}")
    for c in report["contacts"]:
        lines.append(f"  t={c['time']:.3f} s  {c['kind']}  {c['geom1']} - {c['geom2']}")
    overlaps = report.get("cell_overlaps") or {"frames": 0}
    lines.append(
        f"overlaps   {overlaps['frames']} frames with overlapping cells"
        + (
            f" (up to {overlaps['max']} pairs, first at t={overlaps['first']:.3f} s)"
            if overlaps["frames"]
            else ""
        )
    )
    lines.append("entities   (frames on sim_time; static = logged once)")
    width = max((len(e) for e in report["entities"]), default=0)
    for entity, info in report["entities"].items():
        if entity.startswith("/__properties"):
            continue
        kind = "static" if info["static"] and not info["frames"] else f"{info['frames']} frames"
        lines.append(f"  {entity:<{width}}  {kind}")
    return "\n".join(lines)


def rerun_binary() -> Path | None:
    """The ``rerun`` viewer/CLI shipped with the installed rerun-sdk, or None if not found."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("rerun")
    return Path(found) if found else None


def replay(path: str | Path, *, web: bool = False, port: int = 9090) -> int:
    """Open a recording in the Rerun viewer, native or (``web=True``) in a browser.

    The web viewer serves the recording on 127.0.0.1 (``port`` for the page, ``port + 1`` for the
    data) until interrupted: open the printed address in a browser on this machine, or forward
    the two ports from a headless server (``ssh -L``).

    The viewer runs in its own process group, and whatever ends this call (the viewer exiting,
    Ctrl-C, or SIGTERM/SIGHUP, which ``oavc`` turns into KeyboardInterrupt) leaves no part of
    it behind: the group gets SIGTERM, then SIGKILL after 10 s, so its ports and oavc's stdout
    are released. On Linux the viewer also gets SIGTERM if oavc itself is killed (SIGKILL)
    (``PR_SET_PDEATHSIG``).

    Parameters
    ----------
    path : str or Path
        The ``.rrd`` file.
    web : bool
        Serve the web viewer instead of opening a native window (no display needed).
    port : int
        Port of the web viewer page.

    Returns
    -------
    int
        The viewer's exit code (0 when stopped by an interrupt); 2 (without launching) if there
        is no display or no viewer.

    Raises
    ------
    InputError
        If the file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "<file>", "no such recording file")
    binary = rerun_binary()
    if binary is None:
        print("the rerun viewer was not found next to Python or on PATH", file=sys.stderr)
        return 2
    if web:
        data_port = port + 1
        print(
            f"serving {path} at http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
            f"{data_port}%2Fproxy (Ctrl-C to stop)",
            flush=True,
        )
        command = [
            str(binary), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port),
            "--port", str(data_port), str(path),
        ]  # fmt: skip
        return _run_viewer(command)
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(
            f"no display available (DISPLAY and WAYLAND_DISPLAY are unset), so the viewer cannot "
            f"open. Serve it to a browser with:  oavc replay --web {path}   or summarize it with:"
            f"  oavc inspect {path}",
            file=sys.stderr,
        )
        return 2
    return _run_viewer([str(binary), str(path)])


def _run_viewer(command: list[str]) -> int:
    """Run the viewer in its own process group until it exits or we are interrupted."""
    from oavc.pool import parent_death_signal

    death = parent_death_signal(signal.SIGTERM)  # the viewer gets SIGTERM if oavc dies (Linux)
    # a stop signal arriving while the viewer starts is held until `viewer` exists to be
    # stopped (raised inside Popen, it would leave the viewer running)
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)

    def in_viewer() -> None:  # after fork, before exec: the viewer starts with the usual mask
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        if death is not None:
            death()

    try:
        viewer = subprocess.Popen(command, start_new_session=True, preexec_fn=in_viewer)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        raise
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)  # a held signal is raised here
        return viewer.wait()
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM or SIGHUP: the normal way to stop serving
        return 0
    finally:
        if viewer.poll() is None:  # stop the viewer and whatever it started
            _kill_group(viewer, signal.SIGTERM)
            try:
                viewer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                _kill_group(viewer, signal.SIGKILL)
                viewer.wait()


def _kill_group(process: subprocess.Popen, signum: int) -> None:
    try:
        os.killpg(process.pid, signum)
    except ProcessLookupError:  # already gone
        pass
