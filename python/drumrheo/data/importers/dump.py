"""Streaming reader of LAMMPS / LIGGGHTS text dumps (``dump custom`` and ``dump local``, plain or
gzipped), one frame at a time, so memory is bounded by one frame whatever the file's size.

A frame is ``ITEM: TIMESTEP``, the step, ``ITEM: NUMBER OF ATOMS`` (or ``ENTRIES``), the count,
``ITEM: BOX BOUNDS …`` and its 2–3 lines, ``ITEM: ATOMS <names>`` (or ``ENTRIES``) and one line per
atom. A malformed file is a DatasetError naming the file, the line and the field.
"""

from __future__ import annotations

import gzip
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from drumrheo.errors import DatasetError


@dataclass
class DumpFrame:
    step: int
    columns: dict[str, np.ndarray]
    line: int  # line of its ITEM: TIMESTEP, for messages


def _open(path: Path) -> IO[str]:
    try:
        if path.suffix == ".gz":
            return gzip.open(path, "rt")
        return open(path)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from None


def read_frames(path: str | Path) -> Iterator[DumpFrame]:
    """The frames of a dump file, in file order."""
    path = Path(path)
    with _open(path) as f:
        lineno = 0

        def next_line(what: str) -> str:
            nonlocal lineno
            text = f.readline()
            lineno += 1
            if not text:
                raise DatasetError(f"{path}:{lineno}: file ends where {what} was expected")
            return text.rstrip("\n")

        while True:
            try:
                head = f.readline()
            except (OSError, EOFError, UnicodeDecodeError) as err:
                raise DatasetError(f"{path}:{lineno + 1}: unreadable ({err})") from None
            lineno += 1
            if not head:
                return
            if not head.strip():
                continue
            start = lineno
            if not head.startswith("ITEM: TIMESTEP"):
                raise DatasetError(f"{path}:{lineno}: expected 'ITEM: TIMESTEP', got "
                                   f"{head.strip()[:40]!r}")
            step = _int(next_line("the timestep"), path, lineno, "timestep")
            item = next_line("ITEM: NUMBER OF ATOMS")
            if not item.startswith(("ITEM: NUMBER OF ATOMS", "ITEM: NUMBER OF ENTRIES")):
                raise DatasetError(f"{path}:{lineno}: expected 'ITEM: NUMBER OF ATOMS', got "
                                   f"{item.strip()[:40]!r}")
            n = _int(next_line("the number of atoms"), path, lineno, "number of atoms")
            item = next_line("ITEM: BOX BOUNDS")
            while item.startswith("ITEM: BOX BOUNDS") or not item.startswith("ITEM:"):
                item = next_line("ITEM: ATOMS")
            if not item.startswith(("ITEM: ATOMS", "ITEM: ENTRIES")):
                raise DatasetError(f"{path}:{lineno}: expected 'ITEM: ATOMS <columns>', got "
                                   f"{item.strip()[:40]!r}")
            names = item.split()[2:]
            first = lineno + 1
            rows = [next_line(f"atom line {k + 1} of {n}") for k in range(n)]
            yield DumpFrame(step, _parse(rows, names, path, first), start)


def _int(text: str, path: Path, line: int, field: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise DatasetError(f"{path}:{line}: {field} {text.strip()[:30]!r} is not an integer"
                           ) from None


def _parse(rows: list[str], names: list[str], path: Path, first: int) -> dict[str, np.ndarray]:
    if not rows:
        return {c: np.zeros(0) for c in names}
    try:
        a = np.array([r.split() for r in rows], dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != len(names):
            raise ValueError
    except ValueError:
        for k, r in enumerate(rows):
            parts = r.split()
            if len(parts) != len(names):
                raise DatasetError(f"{path}:{first + k}: {len(parts)} fields, the ATOMS line "
                                   f"names {len(names)} ({' '.join(names)})") from None
            for name, v in zip(names, parts, strict=True):
                try:
                    float(v)
                except ValueError:
                    raise DatasetError(f"{path}:{first + k}: field '{name}' = {v[:30]!r} is "
                                       "not a number") from None
        raise
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        k, c = (int(v) for v in bad[0])
        raise DatasetError(f"{path}:{first + k}: field '{names[c]}' = {a[k, c]}, allowed a "
                           "finite number")
    return {name: a[:, c] for c, name in enumerate(names)}


def count_frames(path: str | Path) -> int:
    """Frames in a dump file (one pass over its lines, nothing kept)."""
    path = Path(path)
    with _open(path) as f:
        return sum(1 for line in f if line.startswith("ITEM: TIMESTEP"))
