"""NumPy sources of `import_table`: an .npz of (frames, grains) arrays, a directory of one .npz
per frame and an .npz contact list, each array read from its zip member a few rows at a time.
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from drumrheo.data.importers.rows import (
    GRAIN_FIELDS,
    INTEGER_FIELDS,
    NPZ_ROWS,
    Block,
    Frame,
    resolve,
)
from drumrheo.errors import DatasetError


class NpyStream:
    """One array of an .npz read from its zip member a few rows at a time."""

    def __init__(self, zf: zipfile.ZipFile, member: str, path: Path, name: str):
        self.path, self.name = path, name
        fmt = np.lib.format
        self.f: IO[bytes] = zf.open(member)
        try:
            version = fmt.read_magic(self.f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(self.f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(self.f)
            else:
                raise ValueError(f"npy format version {version}")
        except (ValueError, OSError, zipfile.BadZipFile) as err:
            raise DatasetError(f"{path}: array '{name}' is not a readable .npy ({err})"
                               ) from None
        if dtype.hasobject or dtype.kind not in "biuf":
            raise DatasetError(f"{path}: array '{name}' holds {dtype}, allowed numbers")
        if fortran and len(shape) > 1 and min(shape) > 1:
            raise DatasetError(f"{path}: array '{name}' is stored in Fortran order, which "
                               "cannot be read a frame at a time; save np.ascontiguousarray(a)")
        self.shape: tuple[int, ...] = tuple(shape)
        self.dtype = dtype
        self.row = int(np.prod(shape[1:])) if len(shape) > 1 else 1

    def read(self, rows: int) -> np.ndarray:
        want = rows * self.row * self.dtype.itemsize
        try:
            data = self.f.read(want)
        except (OSError, EOFError, zipfile.BadZipFile) as err:
            raise DatasetError(f"{self.path}: array '{self.name}' unreadable ({err})") from None
        if len(data) < want:
            raise DatasetError(f"{self.path}: array '{self.name}' is truncated")
        return np.frombuffer(data, self.dtype).reshape((rows, *self.shape[1:]))

    def read_all(self) -> np.ndarray:
        """The whole (small: one frame's) array."""
        rows = self.shape[0] if self.shape else 1
        return self.read(rows).reshape(self.shape)


def numeric(field: str, v: np.ndarray) -> np.ndarray:
    if field in INTEGER_FIELDS:
        return v.astype(np.int64) if v.dtype.kind in "biu" else v.astype(np.float64)
    return v.astype(np.float64)


def open_zip(path: Path) -> tuple[zipfile.ZipFile, dict[str, str]]:
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as err:
        raise DatasetError(f"{path}: not a readable .npz ({err})") from None
    return zf, {n.removesuffix(".npy"): n for n in zf.namelist() if n.endswith(".npy")}


class NpzStack:
    """One .npz whose arrays are (frames, grains); frames are read one at a time."""

    def __init__(self, path: Path, names: Mapping[str, str]):
        self.path = path
        self.zf, members = open_zip(path)
        self.columns = resolve(sorted(members), GRAIN_FIELDS,
                                ("radius", "x", "y", "vx", "vy"), names, str(path),
                                "--columns")
        self.streams = {f: NpyStream(self.zf, members[c], path, c)
                        for f, c in self.columns.items()}
        shape = self.streams["x"].shape
        if len(shape) != 2:
            raise DatasetError(f"{path}: array '{self.columns['x']}' has shape {shape}, "
                               "allowed (frames, grains)")
        self.n_frames, self.n_grains = shape
        for f, s in self.streams.items():
            allowed = ([(self.n_frames,)] if f in ("frame", "t") else
                       [shape, (self.n_grains,)] if f in ("radius", "id") else [shape])
            if s.shape not in allowed:
                raise DatasetError(f"{path}: array '{self.columns[f]}' has shape {s.shape}, "
                                   f"allowed {' or '.join(str(a) for a in allowed)} "
                                   f"(x is {shape})")
        self.fixed = {f: numeric(f, s.read_all()) for f, s in self.streams.items()
                      if s.shape == (self.n_grains,) and f not in ("frame", "t")}

    def frames(self) -> Iterator[Frame]:
        with self.zf:
            yield from self._frames()

    def _frames(self) -> Iterator[Frame]:
        previous = None
        for k in range(self.n_frames):
            cols = dict(self.fixed)
            for f, s in self.streams.items():
                if f in ("frame", "t"):
                    cols[f] = np.full(self.n_grains, numeric(f, s.read(1))[0])
                elif f not in self.fixed:
                    cols[f] = numeric(f, s.read(1)[0])
            label = int(cols["frame"][0]) if "frame" in cols else k

            def where(row: int, field: str, k: int = k) -> str:
                if field in ("frame", "t"):
                    return f"{self.path}: array '{self.columns[field]}' [{k}]"
                if field in self.fixed:
                    return f"{self.path}: array '{self.columns[field]}' [{row}]"
                return f"{self.path}: array '{self.columns.get(field, field)}' [{k}, {row}]"

            _check_increasing(previous, label, where(0, 'frame'), "")
            previous = label
            yield Frame(label, cols, where)


def _check_increasing(previous: int | None, label: int, where: str, of_previous: str) -> None:
    """Frames must come in increasing order of their labels; ``where`` names the frame's cell."""
    if previous is not None and label <= previous:
        raise DatasetError(f"{where} = {label} after {previous}{of_previous}, allowed "
                           "increasing frame values")


class NpzFrames:
    """A directory of .npz files, one frame each (arrays of shape (grains,)); the arrays are
    named after the first file's."""

    def __init__(self, path: Path, names: Mapping[str, str]):
        self.path = path
        self.files = sorted(path.glob("*.npz"), key=natural)
        if not self.files:
            raise DatasetError(f"{path}: no .npz file (one per frame expected)")
        zf, members = open_zip(self.files[0])
        with zf:
            self.columns = resolve(sorted(members), GRAIN_FIELDS,
                                    ("radius", "x", "y", "vx", "vy"), names,
                                    str(self.files[0]), "--columns")
        self.n_frames = len(self.files)

    def frames(self) -> Iterator[Frame]:
        previous = None
        for k, path in enumerate(self.files):
            zf, members = open_zip(path)
            with zf:
                lacking = [c for c in self.columns.values() if c not in members]
                if lacking:
                    raise DatasetError(f"{path}: no array '{lacking[0]}' ({self.files[0].name} "
                                       "has it), allowed the same arrays in every frame file")
                streams = {f: NpyStream(zf, members[c], path, c)
                           for f, c in self.columns.items()}
                shape = streams["x"].shape
                cols = {}
                for f, st in streams.items():
                    allowed = () if f in ("frame", "t") else shape
                    if st.shape != allowed or len(shape) != 1:
                        raise DatasetError(f"{path}: array '{self.columns[f]}' has shape "
                                           f"{st.shape}, allowed {allowed or '()'} "
                                           f"(x is {shape}, allowed (grains,))")
                    v = numeric(f, st.read_all())
                    cols[f] = np.full(shape, v) if f in ("frame", "t") else v
            label = int(cols["frame"][0]) if "frame" in cols and shape[0] else k

            def where(row: int, field: str, path: Path = path) -> str:
                col = self.columns.get(field, field)
                return (f"{path}: array '{col}'" if field in ("frame", "t") else
                        f"{path}: array '{col}' [{row}]")

            _check_increasing(previous, label, where(0, 'frame'), " (the previous file)")
            previous = label
            yield Frame(label, cols, where)


class NpzList:
    """An .npz of 1-D arrays, one row per entry (a contact list), read `NPZ_ROWS` at a time."""

    def __init__(self, path: Path, fields: tuple[str, ...], required: tuple[str, ...],
                 names: Mapping[str, str], flag: str):
        self.path = path
        self.zf, members = open_zip(path)
        self.columns = resolve(sorted(members), fields, required, names, str(path), flag)
        self.streams = {f: NpyStream(self.zf, members[c], path, c)
                        for f, c in self.columns.items()}
        shapes = {s.shape for s in self.streams.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            listed = ", ".join(f"{self.columns[f]} {s.shape}" for f, s in self.streams.items())
            raise DatasetError(f"{path}: arrays {listed}: allowed 1-D arrays of one length")
        self.rows = next(iter(shapes))[0]

    def where(self, row: int, field: str) -> str:
        return f"{self.path}: array '{self.columns.get(field, field)}' [{row}]"

    def blocks(self, fields: list[str]) -> Iterator[Block]:
        with self.zf:
            for start in range(0, self.rows, NPZ_ROWS):
                n = min(NPZ_ROWS, self.rows - start)
                yield Block({f: numeric(f, self.streams[f].read(n)) for f in fields}, start)


def natural(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


