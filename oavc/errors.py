"""Errors that the command line reports as one clear line and exit code 2, and how an interrupt
is told apart from an error."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: a malformed file, an impossible value, an unknown name.

    Parameters
    ----------
    source : str
        The file (or other origin, e.g. ``"--planner"``) the bad value came from.
    field : str
        The key or option that holds the bad value, dotted (``"agents.positions[3]"``).
    message : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, source: str, field: str, message: str):
        self.source = str(source)
        self.field = field
        self.message = message
        super().__init__(f"{self.source}: {field}: {message}")


class ScenarioError(InputError):
    """A scenario file that cannot be loaded or describes an impossible world."""


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is, or was raised while handling or because of, a ``KeyboardInterrupt``.

    An interrupt that lands inside code which wraps what it catches comes back as another
    exception: pybind11 turns one during a module's initialization into ``ImportError:
    initialization failed`` (``import mujoco`` at set-up), numba one while it loads or compiles a
    kernel into its own errors. Such an exception is the user's stop, not a failure.
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


_lost_interrupt = [False]  # set by note_lost_interrupt; cleared by raise_lost_interrupt, forget


def note_lost_interrupt() -> None:
    """Record an interrupt that Python could not raise: it landed while a finalizer ran (a
    library's ``__del__``), where an exception cannot leave (``sys.unraisablehook``)."""
    _lost_interrupt[0] = True


def raise_lost_interrupt() -> None:
    """Raise the interrupt :func:`note_lost_interrupt` recorded, once (the loop asks at every
    Python tick, so such a stop ends the run at the next tick)."""
    if _lost_interrupt[0]:
        _lost_interrupt[0] = False
        raise KeyboardInterrupt


def forget_lost_interrupt() -> None:
    """Drop a recorded interrupt that nothing raised (the command ended first): it must not stop
    the next command run in the same process."""
    _lost_interrupt[0] = False
