"""Progress on stderr: a tqdm bar on a terminal, a few plain lines anywhere else.

A carriage-return bar redrawn several times a second is right on a terminal and wrong in a log
file, a pipe or CI, where every redraw becomes text (hundreds of updates per run). So
:func:`progress` draws the bar only when the stream is a terminal; otherwise it returns a
:class:`PlainProgress`, which writes one plain line at the first update and one each time
another :data:`PLAIN_STEP` percent is done (at most 11 lines), e.g.
``oavc run: 30% (12.0/40.0 sim s, 9 s elapsed, contacts=0)``.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

PLAIN_STEP = 10  # percent between two plain progress lines


def progress(
    total: float,
    *,
    unit: str,
    desc: str,
    initial: float = 0,
    stream: TextIO | None = None,
    **bar_options: Any,
):
    """A progress reporter: a tqdm bar if ``stream`` is a terminal, else plain lines.

    Parameters
    ----------
    total : float
        Amount at 100 % (runs, simulated seconds, ...).
    unit : str
        Unit of ``total`` shown after the numbers.
    desc : str
        Label at the start of the bar or line.
    initial : float
        Amount already done (a resumed batch).
    stream : file, optional
        Where to write; default ``sys.stderr`` (looked up at call time).
    **bar_options
        More ``tqdm`` options (``leave``, ``bar_format``, ...), used only for the bar.

    Returns
    -------
    tqdm.tqdm or PlainProgress
        Both have ``update(n)``, ``set_postfix(refresh=..., **values)`` and ``close()``.
    """
    stream = sys.stderr if stream is None else stream
    if _is_terminal(stream):
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, unit=unit, desc=desc, file=stream, **bar_options)
    return PlainProgress(total, unit=unit, desc=desc, initial=initial, stream=stream)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False


class PlainProgress:
    """Progress as whole lines: at the first update and at every :data:`PLAIN_STEP` percent.

    Parameters
    ----------
    total : float
        Amount at 100 %.
    unit, desc : str
        As in :func:`progress`.
    initial : float
        Amount already done.
    stream : file
        Where the lines go (flushed after each line).
    """

    def __init__(self, total: float, *, unit: str, desc: str, initial: float, stream: TextIO):
        self.total = float(total)
        self.n = initial
        self.unit, self.desc, self.stream = unit, desc, stream
        self._units = unit if unit.endswith("s") else f"{unit}s"  # "3/10 runs", "2/40 sim s"
        self._postfix = ""
        self._step = -1  # last PLAIN_STEP multiple written; -1: nothing written yet
        self._start = time.monotonic()

    def update(self, n: float = 1) -> None:
        """Add ``n`` done; write a line if another step is reached (or at the first update)."""
        self.n += n
        percent = 100.0 * self.n / self.total if self.total > 0 else 100.0
        percent = 100.0 if percent > 100.0 - 1e-6 else percent  # float sums fall short of 100
        step = int(percent // PLAIN_STEP) * PLAIN_STEP
        if step > self._step:
            self._step = step
            elapsed = time.monotonic() - self._start
            postfix = f", {self._postfix}" if self._postfix else ""
            line = (
                f"{self.desc}: {percent:.0f}% ({_amount(self.n)}/{_amount(self.total)} "
                f"{self._units}, {elapsed:.0f} s elapsed{postfix})\n"
            )
            try:
                self.stream.write(line)
                self.stream.flush()
            except (OSError, ValueError):  # stderr closed or gone: progress is not worth failing
                pass

    def set_postfix(self, refresh: bool = True, **values: Any) -> None:
        """Values shown at the end of the next line, e.g. ``contacts=0``."""
        self._postfix = ", ".join(f"{key}={value}" for key, value in values.items())

    def close(self) -> None:
        """Nothing to clear: lines already written stay."""


def _amount(value: float) -> str:
    """``3``, ``0.05``, ``12.35``, ``86400``: no float noise, no exponent."""
    if isinstance(value, int):
        return str(value)
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.4g}"
