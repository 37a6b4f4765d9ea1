"""Where a run in flight is, read from its checkpoint.

A checkpoint (``DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt``) is the engine's own file, so the
engine reads it (`drumrheo._core.checkpoint_progress`, rust/run/src/protocol/checkpoint.rs): only
its position record (a few kB), not the snapshot, and without verifying the checksum (resuming
does). The position is as of the last checkpoint, which is written at every part close, when
recording starts and every ``protocol.checkpoint_s`` wall seconds before: a run's progress since
then is not seen. This module adds what only the file system knows: when it was written.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from drumrheo.errors import DatasetError


def progress_of(path: Path, now: float | None = None) -> dict[str, Any]:
    """What a checkpoint says of its run: phase, steps done and planned (``step``,
    ``steps_total``), simulated time, frames, wall seconds and sessions so far, an ETA at the
    run's own rate (``eta_s``), and when the checkpoint was written. ``readable`` is False (and
    the run's fields absent) when the file is missing or not a checkpoint.
    """
    # The engine's module is needed only here; importing it lazily keeps `drumrheo.data`
    # importable for reading datasets of other codes without touching the native module.
    from drumrheo import _core

    now = time.time() if now is None else now
    out: dict[str, Any] = {"checkpoint": str(path), "readable": False}
    try:
        mtime = path.stat().st_mtime
    except OSError:
        return out
    out["checkpoint_age_s"] = max(0.0, now - mtime)
    out["checkpoint_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(mtime))
    try:
        progress = _core.checkpoint_progress(path)
    except DatasetError:
        return out
    return {**out, **progress, "readable": True}
