"""The exceptions drumrheo raises, one per kind of failure.

The CLI maps them to exit codes: bad input (``ConfigError``, ``DatasetError``) exits 2 with one
line on stderr; a failed simulation (``SimulationError``) exits 1. The native module raises the
same classes (it imports them from here), so a caller catches one hierarchy whatever layer failed.
"""

from __future__ import annotations

import errno
import re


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


#: What a full disk asks of the user: the run keeps its last checkpoint and resumes from it.
DISK_FULL_HINT = "the disk is full: free space and rerun to resume from the last checkpoint"


def os_reason(err: OSError) -> str:
    """An OSError in a few words with its errno's name ("No space left on device, ENOSPC"), so
    that a message says what a script or a search engine can match."""
    name = errno.errorcode.get(err.errno or 0)
    text = err.strerror or type(err).__name__
    return f"{text}, {name}" if name else text


def name_os_errors(message: str) -> str:
    """A native message's "(os error 28)" spelled "(os error 28, ENOSPC)", with the disk-full
    hint when it is one."""
    codes = [int(c) for c in re.findall(r"\(os error (\d+)\)", message)]
    named = re.sub(
        r"\(os error (\d+)\)",
        lambda m: f"(os error {m.group(1)}, {errno.errorcode.get(int(m.group(1)), '?')})",
        message,
    )
    return f"{named}; {DISK_FULL_HINT}" if errno.ENOSPC in codes else named


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler's wall time), raised by the CLI where Ctrl-C would be, so that
    it takes Ctrl-C's clean stop: runs stop at their checkpoints, nothing half-written is left."""
