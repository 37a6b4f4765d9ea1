"""Run manifests (``DIR/runs/rpm=<rpm>/run=<run>.json``) and atomic writes into a dataset.

A manifest is written last, atomically, once every Parquet part of its run is in place; its
``"complete": true`` is what every reader trusts, so a run killed at any moment leaves nothing
that reads as complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
from pathlib import Path
from typing import Any

from drumrheo.data.paths import manifest_path
from drumrheo.errors import DatasetError


def read_manifest(path: Path) -> dict[str, Any] | None:
    """A run manifest, or None when there is none (DatasetError if it is damaged)."""
    try:
        text = path.read_text()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as err:
        raise DatasetError(f"{path}: unreadable run manifest ({err.strerror})") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: run manifest is not valid JSON ({err.msg})") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path}: run manifest is not a JSON object")
    return manifest


def complete_manifest(root: str | Path, rpm: float, run: int) -> dict[str, Any] | None:
    """The manifest of run ``run`` at ``rpm`` in dataset ``root`` if the run is complete, else
    None. A damaged manifest counts as not complete: running the run again says what is wrong."""
    try:
        manifest = read_manifest(manifest_path(root, rpm, run))
    except DatasetError:
        return None
    return manifest if manifest is not None and manifest.get("complete") is True else None


def write_atomic(path: Path, text: str) -> None:
    """Write ``path`` so that readers see the old file or the whole new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of its own per writer: two processes never share a temporary file.
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
