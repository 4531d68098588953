"""Local worker processes for batches: one task at a time per worker, each worker watched.

:func:`run_pool` calls a function on every task in ``workers`` processes (spawn start method)
and yields, in completion order, what became of each task: its result, or why there is none.
Unlike ``concurrent.futures.ProcessPoolExecutor``, where one dead worker breaks the whole pool
and fails every task still pending, each worker here has its own pipe and runs one task at a
time, so the parent always knows which task a worker was running:

- A worker that dies (killed for memory, a crash in native code) loses only its own task. That
  task is queued again, first in line, on a fresh worker, up to ``max_losses`` times; one more
  loss ends it with a failure saying so. Results already yielded are never touched.
- With ``timeout``, a task running longer than that wall-clock time is stopped: its worker is
  killed and replaced, and the task ends with the failure ``"wall-clock limit N s exceeded"``.
  The clock starts when a worker takes the task; workers import the ``preload`` modules before
  they take their first task, so the first task of a worker is not charged for them.
- Workers exit with the parent: on Linux through ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, on every
  system through a watchdog thread polling the parent pid every :data:`PARENT_POLL` s. So a
  SIGKILL of the batch leaves no worker behind, and multiprocessing's resource tracker, which
  exits once no process holds its pipe, follows them.
- Workers ignore SIGINT: Ctrl-C in a terminal reaches the whole process group, and the parent
  decides. When the generator is closed or left by an exception (the KeyboardInterrupt of
  Ctrl-C or SIGTERM), every worker is killed at once, without waiting for the tasks in flight.

``PR_SET_PDEATHSIG`` fires when the *thread* that started a worker ends, so consume the
generator in a thread that lives as long as the pool (the main thread, in the command line).
Workers are daemonic processes (multiprocessing then ends them at the parent's exit too), so a
task cannot start multiprocessing children of its own; no oavc run does.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

PARENT_POLL = 1.0  # s, how often a worker checks that its parent is alive
START_FAILURES = 3  # workers dying before they are ready, in a row, before giving up
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


@dataclass(frozen=True)
class Outcome:
    """What became of one task.

    Attributes
    ----------
    task : Any
        The task, as given.
    result : Any
        The function's return value (None if ``failure`` is set).
    failure : str or None
        Why there is no result: the worker died too often, the wall-clock limit, or the
        function raised (then the traceback).
    """

    task: Any
    result: Any = None
    failure: str | None = None


@dataclass
class _Worker:
    process: Any  # multiprocessing's SpawnProcess
    conn: Any  # the parent's end of the worker's pipe
    ready: bool = False  # imports done, waiting for a task
    index: int | None = None  # the task it runs
    started: float = 0.0  # time.monotonic() when it took the task


def run_pool(
    function: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int,
    *,
    timeout: float | None = None,
    max_losses: int = 2,
    preload: Sequence[str] = (),
) -> Generator[Outcome, None, None]:
    """``function(task)`` for every task in worker processes; outcomes in completion order.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled by reference), called with one task.
    tasks : sequence
        Picklable tasks.
    workers : int
        Number of worker processes, >= 1 (never more than there are tasks).
    timeout : float, optional
        Wall-clock limit of one task, s; None for no limit.
    max_losses : int
        How many times a task lost with a dead worker is queued again.
    preload : sequence of str
        Modules each worker imports before taking its first task.

    Yields
    ------
    Outcome
        One per task.
    """
    context = multiprocessing.get_context("spawn")
    queue = _Queue(tasks, max_losses)
    remaining = len(tasks)
    pool: list[_Worker] = []
    try:
        while remaining:
            while len(pool) < min(workers, remaining):
                pool.append(_start(context, function, preload))
            for worker in pool:
                if worker.ready and worker.index is None and queue.pending:
                    worker.index, worker.started = queue.pending.popleft(), time.monotonic()
                    try:
                        worker.conn.send(tasks[worker.index])
                    except OSError:  # it died meanwhile: found dead below, the task re-queued
                        pass
            objects = [w.conn for w in pool] + [w.process.sentinel for w in pool]
            wait(objects, timeout=_time_left(pool, timeout))
            for worker in list(pool):
                outcome, alive = _collect(worker, tasks)
                outcomes = [] if outcome is None else [outcome]
                if alive and _overdue(worker, timeout):
                    worker.process.kill()
                    _drop(worker, pool)
                    failure = f"wall-clock limit {timeout:g} s exceeded"
                    outcomes.append(Outcome(tasks[worker.index], failure=failure))
                elif not alive:
                    _drop(worker, pool)
                    outcomes += queue.lost(worker)
                for outcome in outcomes:
                    remaining -= 1
                    yield outcome
    finally:
        _shut_down(pool, graceful=remaining == 0)


class _Queue:
    """The tasks waiting for a worker, and what to do with the task of a worker that died."""

    def __init__(self, tasks: Sequence[Any], max_losses: int):
        self.tasks, self.max_losses = tasks, max_losses
        self.pending = deque(range(len(tasks)))
        self.losses = [0] * len(tasks)
        self.start_failures = 0  # workers in a row that died before they were ready

    def lost(self, worker: _Worker) -> list[Outcome]:
        """Queue the dead worker's task again (first in line), or give it up; the outcomes."""
        reason = _exit_reason(worker.process.exitcode)
        if worker.index is None:  # it died idle, or before it was ready
            self.start_failures = 0 if worker.ready else self.start_failures + 1
            if self.start_failures < START_FAILURES:
                return []
            failed = [
                Outcome(self.tasks[i], failure=f"workers cannot start: {reason}")
                for i in self.pending
            ]
            self.pending.clear()
            return failed
        self.losses[worker.index] += 1
        if self.losses[worker.index] <= self.max_losses:
            self.pending.appendleft(worker.index)
            return []
        failure = (
            f"the worker process died {self.losses[worker.index]} times while running it "
            f"({reason}); not tried again"
        )
        return [Outcome(self.tasks[worker.index], failure=failure)]


def _start(context, function, preload) -> _Worker:
    parent, child = context.Pipe(duplex=True)
    process = context.Process(
        target=_worker_main,
        args=(child, os.getpid(), function, tuple(preload)),
        name="oavc-worker",
        daemon=True,
    )
    process.start()
    child.close()  # the worker holds its end: EOF here when it dies
    return _Worker(process, parent)


def _collect(worker: _Worker, tasks) -> tuple[Outcome | None, bool]:
    """Read what the worker sent; returns (the outcome of its task if it finished, alive?)."""
    outcome = None
    try:
        while worker.conn.poll():
            kind, value = worker.conn.recv()
            if kind == "ready":
                worker.ready = True
                continue
            task = tasks[worker.index]
            worker.index = None
            outcome = (
                Outcome(task, result=value) if kind == "result" else Outcome(task, failure=value)
            )
            break
    except (EOFError, OSError):  # died, possibly in the middle of a message
        return outcome, False
    return outcome, worker.process.is_alive()


def _overdue(worker: _Worker, timeout: float | None) -> bool:
    return (
        timeout is not None
        and worker.index is not None
        and time.monotonic() - worker.started > timeout
    )


def _time_left(pool: list[_Worker], timeout: float | None) -> float | None:
    """Seconds until the first running task reaches the limit (None: no limit)."""
    if timeout is None:
        return None
    started = [w.started for w in pool if w.index is not None]
    if not started:
        return None
    return max(0.0, min(started) + timeout - time.monotonic()) + 1e-3


def _drop(worker: _Worker, pool: list[_Worker]) -> None:
    worker.process.join()
    worker.conn.close()
    pool.remove(worker)


def _exit_reason(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = ", e.g. for memory" if -code == signal.SIGKILL else ""
        return f"killed by {name}{hint}"
    return f"exit code {code}"


def _shut_down(pool: list[_Worker], *, graceful: bool) -> None:
    """Idle workers are told to exit when every task is done; otherwise every worker is killed."""
    for worker in pool:
        if graceful and worker.index is None:
            try:
                worker.conn.send(None)
            except OSError:
                pass
        else:
            worker.process.kill()
    for worker in pool:
        worker.process.join(timeout=5.0)
        if worker.process.is_alive():
            worker.process.kill()
            worker.process.join()
        worker.conn.close()
    pool.clear()


# ---------------------------------------------------------------------------- in the worker
def _worker_main(conn, parent_pid: int, function, preload: tuple[str, ...]) -> None:
    """A worker's life: exit with the parent, import, then run tasks until told to stop."""
    _exit_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C means
    for name in preload:
        importlib.import_module(name)
    conn.send(("ready", None))
    while True:
        try:
            task = conn.recv()
        except EOFError:  # the parent is gone
            return
        if task is None:
            return
        try:
            result = function(task)
            conn.send(("result", result))
        except Exception:  # the function raised, or its result does not pickle
            conn.send(("failed", traceback.format_exc(limit=8)[-4000:]))


def parent_death_signal(signum: int) -> Callable[[], None] | None:
    """A function that makes the calling process get ``signum`` when its parent dies.

    Linux only (``prctl(PR_SET_PDEATHSIG)``); None elsewhere or without a usable libc. Safe as a
    ``subprocess.Popen(preexec_fn=...)``: everything is looked up before the fork.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0)


def _exit_with_parent(parent_pid: int) -> None:
    setter = parent_death_signal(signal.SIGKILL)
    if setter is not None:
        setter()
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="oavc-parent-watch", daemon=True
    ).start()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_POLL)
        if os.getppid() != parent_pid:  # re-parented: the batch is gone
            os._exit(1)
