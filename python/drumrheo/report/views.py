"""What the views of a run share (`drumrheo export`, `drumrheo movie`): where they are written
and how their optional libraries are imported.

```
DIR/views/rpm=<rpm>/run=<run>/grains.pvd        ParaView time series (frame-<k>.vtu beside it)
DIR/views/rpm=<rpm>/run=<run>/grains.extxyz     extended XYZ trajectory (OVITO, ASE)
DIR/views/movie-rpm=<rpm>-run=<run>-<color>.mp4 (or .gif without ffmpeg)
```
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from drumrheo.data.paths import rpm_label
from drumrheo.errors import DrumrheoError

VIEWS_DIR = "views"


def views_dir(root: str | Path, out: str | Path | None) -> Path:
    """``out``, or ``DIR/views`` by default; created."""
    path = Path(out) if out is not None else Path(root) / VIEWS_DIR
    path.mkdir(parents=True, exist_ok=True)
    return path


def run_stem(rpm: float, run: int) -> str:
    """``rpm=<rpm>-run=<run>``: a run in a file name (no directory separator)."""
    return f"rpm={rpm_label(rpm)}-run={int(run)}"


def require(module: str, what: str) -> ModuleType:
    """Import an optional library of the views, or fail in one line saying how to get it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise DrumrheoError(f"{what} needs the '{module}' package: pip install "
                            "\"drumrheo[views]\"") from None
