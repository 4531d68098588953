"""Run outputs: written atomically, with normal file modes, into a folder the run owns.

Atomic files. Each file is written to a temporary name in the same folder (``.NAME.XXXX.tmp``),
flushed and fsynced, then renamed over the final name (``os.replace`` is atomic on POSIX), so an
interrupted run leaves either the previous file or the complete new one, never half of one. The
file gets the mode a plain ``open`` would give it (``0o666`` minus the umask, so 0644 under the
usual umask 022), not the 0600 of :func:`tempfile.mkstemp`.

A run owns its folder (:class:`RunFolder`). Reusing a folder (the default ``out/<scenario>``
across seeds and planners) must not mix the files of two runs, nor delete anything a user put
there. So every file ``oavc run`` writes is listed in the folder's manifest ``oavc-run.json``
(with the run's scenario, seed, planner, controller and status), and the manifest lists a file
*before* the file appears. Before flying, a new run removes exactly the files the previous
manifest lists (and oavc's own leftover temporary files); every other file stays. A file with the
name of a run output (``summary.json``, ``recording.rrd``, a figure, ...) that no manifest lists
is not oavc's to delete: the run refuses the folder (bad input, exit 2) before changing anything.
The one exception is a folder written before manifests existed, recognised by its
``summary.json`` being an oavc summary: its run outputs are the previous run's.

What a stopped run leaves: interrupted (SIGINT/SIGTERM) or failed, every output is written and
the manifest's ``status`` is the run's (``interrupted``, ``error``, ...); killed without warning
(SIGKILL, power loss), the manifest says ``running``, ``recording.partial.rrd`` holds the run up
to its last flush (``recording.rrd`` is only ever a complete recording: the recorder renames the
partial file when the run ends) and ``summary.json``/``trajectory.npz`` are absent (never the
previous run's). Interrupted before the flight began (after the folder was claimed), the
manifest says ``interrupted`` and lists what exists. Once
the flight is over, ``trajectory.npz``, ``summary.json`` and the manifest are written with
SIGINT/SIGTERM/SIGHUP held back (:func:`signals_deferred`): an interrupt then waits for them
(milliseconds) instead of leaving a trajectory without its summary.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from oavc.errors import InputError

MANIFEST = "oavc-run.json"
MANIFEST_FORMAT = 1
#: The paper's figures of a run (:func:`oavc.plots.write_run_figures`), in the order written.
RUN_FIGURES = ("fig4_trajectories.png", "fig5_cost.png", "fig3_cells.png")
#: Every name ``oavc run`` may write in its folder.
RUN_OUTPUTS = (
    "summary.json",
    "trajectory.npz",
    "recording.rrd",
    "recording.partial.rrd",  # a recording being written (the name a killed run leaves)
    *RUN_FIGURES,
)
_OAVC_SUMMARY_KEYS = {"scenario", "seed", "planner", "status"}


#: Signals held back while outputs are written (:func:`signals_deferred`).
DEFERRED_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT, SIGTERM and SIGHUP back for the block, then deliver them (once each).

    Only in the main thread (the only one Python runs signal handlers in, so other threads are
    never interrupted anyway); a signal that is ignored or has a handler not set from Python is
    left alone. On leaving, the previous handlers are restored and each signal that arrived is
    raised again, so its handler (KeyboardInterrupt, the CLI's, the default action) runs then.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {}
    try:
        for signum in DEFERRED_SIGNALS:
            handler = signal.getsignal(signum)
            if handler is signal.SIG_IGN or handler is None:
                continue
            previous[signum] = signal.signal(signum, lambda s, _: arrived.append(s))
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(arrived):
            signal.raise_signal(signum)


def umask() -> int:
    """The process's file creation mask, read without changing it (Linux), else set and restored."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic_write(path: Path, write: Callable[[BinaryIO], Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~umask())  # what open() would give; mkstemp makes it 0600
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON (NaN and infinities become null, see :func:`finite_json`)."""
    text = json.dumps(finite_json(data), indent=2, sort_keys=False, allow_nan=False) + "\n"
    write_bytes(path, text.encode())


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as an uncompressed ``.npz`` (NaN stays NaN: it is valid there)."""
    _atomic_write(Path(path), lambda handle: np.savez(handle, **arrays))


def trajectory_digest(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 (hex) of ``arrays`` as :func:`write_npz` stores them: names, dtypes, shapes, bytes.

    Two runs with the same digest wrote byte-identical arrays to ``trajectory.npz``; batches put it
    in every ``results.jsonl`` line (``trajectory_sha256``) so runs can be compared across worker
    counts and backends without keeping their trajectories.
    """
    digest = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    _atomic_write(Path(path), lambda handle: handle.write(data))


def finite_json(value: Any) -> Any:
    """``value`` with numpy scalars and arrays made Python and non-finite floats made None."""
    if isinstance(value, dict):
        return {str(k): finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_json(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class RunFolder:
    """The output folder of one ``oavc run`` (module docstring: ownership and the manifest).

    Use: :meth:`check` before anything else (bad input is found before flying and nothing is
    changed), :meth:`claim` once the run is set up, :meth:`reserve` (or the ``write_*`` methods)
    for every file, :meth:`finish` with the run's status.

    Parameters
    ----------
    path : Path
        The folder (created by :meth:`claim`, with its parents, if missing).
    source : str
        Where the folder was named, for messages (``"--out"``).
    """

    def __init__(self, path: Path, *, source: str = "--out"):
        self.path = Path(path)
        self.source = source
        self.files: list[str] = []  # this run's outputs, in the order they were reserved
        self._identity: dict[str, Any] = {}
        self._status = "running"
        self._claimed = False

    # ------------------------------------------------------------------ before the run
    def check(self) -> list[str]:
        """The previous run's outputs, which :meth:`claim` will remove; changes nothing.

        Raises
        ------
        InputError
            If the path is not a folder, or holds a run output's name that no manifest lists.
        """
        path = self.path
        if not path.exists():
            return []
        if not path.is_dir():
            raise self._error(f"{path} exists and is not a folder")
        previous = self._listed()
        present = [name for name in RUN_OUTPUTS if (path / name).exists()]
        unlisted = [name for name in present if name not in (previous or ())]
        if previous is None and unlisted and self._legacy_run():
            return unlisted
        if unlisted:
            raise self._error(
                f"{path} holds {', '.join(unlisted)}, which no oavc run listed in {MANIFEST} "
                "(so it may not be oavc's to replace): move it away or choose another --out"
            )
        return sorted(previous or [])

    def claim(self, identity: dict[str, Any]) -> None:
        """Make the folder this run's: create it, remove the previous run's outputs, start the
        manifest (status ``running``, no files yet). Idempotent.

        Parameters
        ----------
        identity : dict
            ``scenario``, ``seed``, ``planner``, ``controller`` of the run (into the manifest).

        Raises
        ------
        InputError
            As :meth:`check`, or if the folder cannot be created or written.
        """
        if self._claimed:
            return
        stale = self.check()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            reason = error.strerror or type(error).__name__
            raise self._error(f"cannot create {self.path}: {reason}") from None
        if not os.access(self.path, os.W_OK | os.X_OK):
            raise self._error(f"{self.path} is not writable")
        for name in stale:
            target = self.path / name
            if target.is_file() or target.is_symlink():
                target.unlink(missing_ok=True)
        for name in (*RUN_OUTPUTS, MANIFEST):  # temporary files of an interrupted write
            for leftover in self.path.glob(f".{name}.*.tmp"):
                leftover.unlink(missing_ok=True)
        self._identity = dict(identity)
        self._claimed = True
        self._write_manifest()

    @property
    def claimed(self) -> bool:
        """Whether :meth:`claim` made the folder this run's."""
        return self._claimed

    # ------------------------------------------------------------------ during and after
    def reserve(self, name: str) -> Path:
        """List ``name`` in the manifest (before the file exists) and return its path."""
        if not self._claimed:
            raise RuntimeError("RunFolder.reserve() before claim()")
        if name not in RUN_OUTPUTS:
            raise ValueError(f"{name!r} is not a run output ({', '.join(RUN_OUTPUTS)})")
        if name not in self.files:
            self.files.append(name)
            self._write_manifest()
        return self.path / name

    def write_json(self, name: str, data: dict[str, Any]) -> Path:
        """Reserve ``name`` and write ``data`` there (:func:`write_json`)."""
        write_json(self.reserve(name), data)
        return self.path / name

    def write_npz(self, name: str, arrays: dict[str, np.ndarray]) -> Path:
        """Reserve ``name`` and write ``arrays`` there (:func:`write_npz`)."""
        write_npz(self.reserve(name), arrays)
        return self.path / name

    def finish(self, status: str) -> None:
        """Record how the run ended (its ``summary.json`` status) in the manifest; files
        reserved later (the figures, drawn from the finished run) keep it."""
        self._status = str(status)
        self._write_manifest()

    # ------------------------------------------------------------------ internals
    def _error(self, message: str) -> InputError:
        return InputError(self.source, "out", message)

    def _write_manifest(self) -> None:
        manifest = {"oavc_run": MANIFEST_FORMAT, **self._identity, "status": self._status}
        write_json(self.path / MANIFEST, manifest | {"files": list(self.files)})

    def _listed(self) -> list[str] | None:
        """The files the folder's manifest lists (run outputs only), or None without one."""
        manifest = self.path / MANIFEST
        if not manifest.exists():
            return None
        try:
            data = json.loads(manifest.read_text())
            files = data["files"] if data.get("oavc_run") == MANIFEST_FORMAT else None
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            files = None
        if not isinstance(files, list):
            raise self._error(f"{manifest} is not an oavc run manifest: move it away")
        return [name for name in files if name in RUN_OUTPUTS]

    def _legacy_run(self) -> bool:
        """Whether the folder's ``summary.json`` is an oavc run summary (a pre-manifest run)."""
        try:
            summary = json.loads((self.path / "summary.json").read_text())
        except (OSError, ValueError):
            return False
        return isinstance(summary, dict) and _OAVC_SUMMARY_KEYS <= set(summary)
