"""Where a run in flight is, read from its checkpoint without the engine.

A checkpoint (``DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt``) is the engine's file
(rust/run/src/protocol.rs, `encode_checkpoint`): the 16-byte magic ``DRUMRHEO-CKPT-01``, a u64
little-endian length and the run's *position* as JSON (phase, steps per phase, frames closed,
wall seconds per phase, the pending stats rows, the files' metadata), then the engine snapshot and
an FNV-1a checksum. `drumrheo info` reads only the magic and the JSON position (a few kB), not
the snapshot, and does not verify the checksum (resuming does). The position is as of the last
checkpoint, which is written at every part close, when recording starts and every
``protocol.checkpoint_s`` wall seconds before: a run's progress since then is not seen.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

MAGIC = b"DRUMRHEO-CKPT-01"
_PHASES = ("settling", "transient", "recording")


def _number(d: Any, *keys: str) -> float | None:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return float(d) if isinstance(d, int | float) and not isinstance(d, bool) else None


def read_position(path: Path) -> dict[str, Any] | None:
    """The JSON position of a checkpoint, or None when the file is not one (or is truncated)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC) + 8)
            if len(head) < len(MAGIC) + 8 or head[: len(MAGIC)] != MAGIC:
                return None
            (n,) = struct.unpack("<Q", head[len(MAGIC):])
            if n > 1 << 30:
                return None
            body = f.read(n)
    except OSError:
        return None
    try:
        pos = json.loads(body)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return pos if isinstance(pos, dict) else None


def progress_of(path: Path, now: float | None = None) -> dict[str, Any]:
    """What a checkpoint says of its run: phase, steps done and planned, simulated time, frames,
    wall seconds so far, an ETA from the run's own rate, and when the checkpoint was written.

    ``steps_total`` is settling (as it ended, or its cap while it goes on) + transient +
    recording steps; the ETA is the remaining steps at the wall rate of the steps done since
    settling ended (or of all steps while settling). Unknown values are None.
    """
    now = time.time() if now is None else now
    out: dict[str, Any] = {"checkpoint": str(path), "readable": False}
    try:
        mtime = path.stat().st_mtime
    except OSError:
        return out
    out["checkpoint_age_s"] = max(0.0, now - mtime)
    out["checkpoint_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(mtime))
    pos = read_position(path)
    if pos is None:
        return out
    out["readable"] = True
    try:
        meta = json.loads(pos.get("metadata") or "{}")
    except json.JSONDecodeError:
        meta = {}
    meta = meta if isinstance(meta, dict) else {}
    phase = pos.get("phase")
    out["phase"] = phase if isinstance(phase, str) else None
    steps = {p: _number(pos, p, "steps") or 0.0 for p in _PHASES}
    done = sum(steps.values())
    dt = _number(meta, "dt")
    spf, transient = _number(meta, "steps_per_frame"), _number(meta, "transient_steps")
    n_frames = _number(meta, "n_frames")
    settle = _number(pos, "settle", "steps")
    if phase == "settling" or not settle:
        cfg = pos.get("identity", {}).get("config", {}) if isinstance(pos.get("identity"),
                                                                      dict) else {}
        cap = _number(cfg, "protocol", "settle_max_s")
        settle = cap / dt if cap is not None and dt else None
    total = (settle + transient + n_frames * spf
             if settle is not None and transient is not None and n_frames is not None
             and spf is not None else None)
    pending = pos.get("pending_stats")
    last_t = (_number(pending[-1], "t") if isinstance(pending, list) and pending else None)
    timings = pos.get("timings") if isinstance(pos.get("timings"), dict) else {}
    wall = {p: _number(timings, f"{p}_s") or 0.0 for p in _PHASES}
    wall_total = sum(wall.values()) + (_number(timings, "writing_s") or 0.0) + (
        _number(timings, "checkpoint_s") or 0.0)
    moving = steps["transient"] + steps["recording"]
    rate = ((wall["transient"] + wall["recording"]) / moving if moving > 0
            else (wall_total / done if done > 0 else None))
    out.update({
        "step": int(done),
        "steps_total": int(total) if total is not None else None,
        "sim_time_s": done * dt if dt else last_t,  # t = step · h (dataset.md, grains t)
        "frames": int(_number(pos, "frames") or 0),
        "n_frames": int(n_frames) if n_frames is not None else None,
        "wall_s": wall_total,
        "sessions": int(_number(timings, "sessions") or 0),
        "eta_s": (max(0.0, total - done) * rate
                  if total is not None and rate is not None and phase != "done" else None),
    })
    return out
