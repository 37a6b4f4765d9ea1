"""The exceptions drumrheo raises, one per kind of failure.

The CLI maps them to exit codes: bad input (``ConfigError``, ``DatasetError``) exits 2 with one
line on stderr; a failed simulation (``SimulationError``) exits 1. The native module raises the
same classes (it imports them from here), so a caller catches one hierarchy whatever layer failed.
"""

from __future__ import annotations


class DrumrheoError(Exception):
    """Base of every error drumrheo raises on purpose."""

    exit_code = 1


class ConfigError(DrumrheoError, ValueError):
    """A configuration field is missing, unknown, or out of its allowed range."""

    exit_code = 2


class DatasetError(DrumrheoError, ValueError):
    """A dataset directory or Parquet file is missing, foreign, corrupt or incomplete."""

    exit_code = 2


class SimulationError(DrumrheoError, RuntimeError):
    """The engine stopped: NaN, a grain escaping, a velocity beyond its bound, solver breakdown."""

    exit_code = 1


class Interrupted(DrumrheoError):
    """The user pressed Ctrl-C; what was complete is kept."""

    exit_code = 130
