"""Errors that the command line reports as one clear line and exit code 2."""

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
