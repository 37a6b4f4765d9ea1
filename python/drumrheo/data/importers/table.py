"""`import_table`: any code's grains as CSV or NumPy files, imported as one run of a dataset.

Sources (docs/dataset.md, "Importing tables"):

- **CSV** (``.csv``, ``.csv.gz``, any other name read as CSV): a header line, then one row per
  grain per frame, the rows of a frame together and frames in increasing order of their
  ``frame`` value (an index or a time step);
- **one .npz** of arrays of shape (frames, grains) (``np.savez``/``np.savez_compressed``):
  x, y, vx, vy and optionally omega, sxx, sxy, syx, syy, id; radius of shape (grains,) or
  (frames, grains); frame and t optionally of shape (frames,);
- **a directory of .npz files**, one per frame in the natural order of their names
  (frame-2 before frame-10), each with arrays of shape (grains,) and optionally scalars frame, t.

Fields (`GRAIN_FIELDS`): ``frame id t radius x y vx vy omega sxx sxy syx syy``, each read from
the column (CSV) or array (npz) of its own name unless ``columns`` maps it to another
(``{"x": "pos_x"}``). Required: radius, x, y, vx, vy, and frame for CSV. Grains are written in the
order of ``id`` (grain = its rank), otherwise in row order.

The contact moment S comes, by preference, from a contact list (``contacts``: a CSV, or an .npz
of 1-D arrays, of rows ``frame i j fx fy [cx cy]``: the grain ids, the force on i, the contact
point; j < 0 a wall contact), rebuilt as the LAMMPS importer does (`importers.moment`); else from
the sxx … syy fields; else S = 0 with a warning. Without contact points a pair's is on the line
of centres and a wall's on the grain's surface away from the drum axis.

Streaming: a CSV is read in blocks by pyarrow (one block and one frame in memory; a first pass
over the frame column counts the frames), an .npz member frame by frame from its zip stream.
Malformed input is a DatasetError naming the file, the line (or array index) and the field.
Resumable as the LAMMPS importer: parts in place are kept, the manifest is written last.
"""

from __future__ import annotations

import hashlib
import itertools
import re
import warnings
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from drumrheo.data.importers.moment import add_moment, add_pair_moment
from drumrheo.data.writer import FRAMES_PER_PART, FrameParts, RunWriter, run_metadata
from drumrheo.errors import ConfigError, DatasetError

GRAIN_FIELDS = ("frame", "id", "t", "radius", "x", "y", "vx", "vy", "omega",
                "sxx", "sxy", "syx", "syy")
MOMENT_FIELDS = ("sxx", "sxy", "syx", "syy")
CONTACT_FIELDS = ("frame", "i", "j", "fx", "fy", "cx", "cy")
INTEGER_FIELDS = frozenset({"frame", "id", "i", "j"})
#: Bytes of CSV parsed at a time, rows of an .npz contact list read at a time.
CSV_BLOCK = 1 << 20
NPZ_ROWS = 1 << 16

Where = Callable[[int, str], str]


@dataclass
class Block:
    """Consecutive rows of a source: numeric columns by field; ``start`` the first's row index."""

    cols: dict[str, np.ndarray]
    start: int


@dataclass
class Frame:
    """One frame's rows: ``label`` its frame value, ``where(row, field)`` names a cell."""

    label: int
    cols: dict[str, np.ndarray]
    where: Where


def _resolve(available: list[str], fields: tuple[str, ...], required: tuple[str, ...],
             names: Mapping[str, str], what: str, flag: str, kind: str = "array"
             ) -> dict[str, str]:
    """field -> column name of the source for the fields it has; a required or explicitly
    mapped one missing is an error."""
    unknown = sorted(set(names) - set(fields))
    if unknown:
        raise ConfigError(f"{flag} {unknown[0]}=…: unknown field, allowed {', '.join(fields)}")
    have = set(available)
    out = {}
    for f in fields:
        col = names.get(f, f)
        if col in have:
            out[f] = col
        elif f in required or f in names:
            listed = ", ".join(available[:16]) + (", …" if len(available) > 16 else "")
            raise DatasetError(f"{what}: no {kind} '{col}' "
                               f"(field {f}) among {listed}; name it with {flag} {f}=NAME")
    return out


# --- CSV --------------------------------------------------------------------------------------


class CsvSource:
    """A CSV file (plain or gzip) read in blocks of `CSV_BLOCK` bytes by pyarrow."""

    def __init__(self, path: Path, fields: tuple[str, ...], required: tuple[str, ...],
                 names: Mapping[str, str], flag: str):
        self.path = path
        try:
            # rows of the wrong length are skipped here: the full read reports them, with lines
            header = pcsv.open_csv(path, read_options=self._read_options(),
                                   parse_options=pcsv.ParseOptions(
                                       invalid_row_handler=lambda row: "skip")).schema.names
        except (pa.ArrowInvalid, OSError, EOFError) as err:
            raise DatasetError(f"{path}:1: cannot read a CSV header ({_arrow_reason(err)})"
                               ) from None
        self.columns = _resolve(header, fields, required, names, f"{path}:1", flag, "column")

    @staticmethod
    def _read_options() -> pcsv.ReadOptions:
        # serial: pyarrow then numbers rows in its errors, and blocks come in file order
        return pcsv.ReadOptions(use_threads=False, block_size=CSV_BLOCK)

    def where(self, row: int, field: str) -> str:
        col = self.columns.get(field, field)
        named = f"'{col}'" if col == field else f"'{col}' ({field})"
        return f"{self.path}:{row + 2}: field {named}"

    def blocks(self, fields: list[str]) -> Iterator[Block]:
        cols = list(dict.fromkeys(self.columns[f] for f in fields))
        # read as text and converted here, so that a bad cell is found with its line
        convert = pcsv.ConvertOptions(include_columns=cols,
                                      column_types=dict.fromkeys(cols, pa.string()),
                                      strings_can_be_null=False,
                                      quoted_strings_can_be_null=False)
        start = 0
        try:
            reader = pcsv.open_csv(self.path, read_options=self._read_options(),
                                   parse_options=pcsv.ParseOptions(ignore_empty_lines=False),
                                   convert_options=convert)
            for batch in reader:
                yield Block({f: self._number(batch.column(self.columns[f]), f, start)
                             for f in fields}, start)
                start += batch.num_rows
        except (pa.ArrowInvalid, OSError, EOFError) as err:
            text = _arrow_reason(err)
            m = re.search(r"Row #(\d+): Expected (\d+) columns, got (\d+)", text)
            if m:
                raise DatasetError(f"{self.path}:{m[1]}: {m[3]} fields, the header names "
                                   f"{m[2]}") from None
            raise DatasetError(f"{self.path}: unreadable after line {start + 1} ({text})"
                               ) from None

    def _number(self, text: pa.Array, field: str, start: int) -> np.ndarray:
        kind = pa.int64() if field in INTEGER_FIELDS else pa.float64()
        text = pc.utf8_trim_whitespace(text)
        try:
            return np.asarray(text.cast(kind).to_numpy(zero_copy_only=False))
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            lo, hi = 0, len(text)
            while hi - lo > 1:  # bisect: the first cell that does not convert
                mid = (lo + hi) // 2
                try:
                    text.slice(lo, mid - lo).cast(kind)
                    lo = mid
                except pa.ArrowInvalid:
                    hi = mid
            value = str(text[lo].as_py())
            what = "an integer" if field in INTEGER_FIELDS else "a number"
            raise DatasetError(f"{self.where(start + lo, field)} "
                               + ("is empty" if not value else f"= {value[:30]!r} is not {what}")
                               + f", allowed {what}") from None


def _arrow_reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text.removeprefix("CSV parse error: ")


# --- NumPy ------------------------------------------------------------------------------------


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


def _numeric(field: str, v: np.ndarray) -> np.ndarray:
    if field in INTEGER_FIELDS:
        return v.astype(np.int64) if v.dtype.kind in "biu" else v.astype(np.float64)
    return v.astype(np.float64)


def _open_zip(path: Path) -> tuple[zipfile.ZipFile, dict[str, str]]:
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as err:
        raise DatasetError(f"{path}: not a readable .npz ({err})") from None
    return zf, {n.removesuffix(".npy"): n for n in zf.namelist() if n.endswith(".npy")}


class NpzStack:
    """One .npz whose arrays are (frames, grains); frames are read one at a time."""

    def __init__(self, path: Path, names: Mapping[str, str]):
        self.path = path
        self.zf, members = _open_zip(path)
        self.columns = _resolve(sorted(members), GRAIN_FIELDS,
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
        self.fixed = {f: _numeric(f, s.read_all()) for f, s in self.streams.items()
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
                    cols[f] = np.full(self.n_grains, _numeric(f, s.read(1))[0])
                elif f not in self.fixed:
                    cols[f] = _numeric(f, s.read(1)[0])
            label = int(cols["frame"][0]) if "frame" in cols else k

            def where(row: int, field: str, k: int = k) -> str:
                if field in ("frame", "t"):
                    return f"{self.path}: array '{self.columns[field]}' [{k}]"
                if field in self.fixed:
                    return f"{self.path}: array '{self.columns[field]}' [{row}]"
                return f"{self.path}: array '{self.columns.get(field, field)}' [{k}, {row}]"

            if previous is not None and label <= previous:
                raise DatasetError(f"{where(0, 'frame')} = {label} after {previous}, allowed "
                                   "increasing frame values")
            previous = label
            yield Frame(label, cols, where)


class NpzFrames:
    """A directory of .npz files, one frame each (arrays of shape (grains,)); the arrays are
    named after the first file's."""

    def __init__(self, path: Path, names: Mapping[str, str]):
        self.path = path
        self.files = sorted(path.glob("*.npz"), key=_natural)
        if not self.files:
            raise DatasetError(f"{path}: no .npz file (one per frame expected)")
        zf, members = _open_zip(self.files[0])
        with zf:
            self.columns = _resolve(sorted(members), GRAIN_FIELDS,
                                    ("radius", "x", "y", "vx", "vy"), names,
                                    str(self.files[0]), "--columns")
        self.n_frames = len(self.files)

    def frames(self) -> Iterator[Frame]:
        previous = None
        for k, path in enumerate(self.files):
            zf, members = _open_zip(path)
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
                    v = _numeric(f, st.read_all())
                    cols[f] = np.full(shape, v) if f in ("frame", "t") else v
            label = int(cols["frame"][0]) if "frame" in cols and shape[0] else k

            def where(row: int, field: str, path: Path = path) -> str:
                col = self.columns.get(field, field)
                return (f"{path}: array '{col}'" if field in ("frame", "t") else
                        f"{path}: array '{col}' [{row}]")

            if previous is not None and label <= previous:
                raise DatasetError(f"{where(0, 'frame')} = {label} after {previous} (the "
                                   "previous file), allowed increasing frame values")
            previous = label
            yield Frame(label, cols, where)


class NpzList:
    """An .npz of 1-D arrays, one row per entry (a contact list), read `NPZ_ROWS` at a time."""

    def __init__(self, path: Path, fields: tuple[str, ...], required: tuple[str, ...],
                 names: Mapping[str, str], flag: str):
        self.path = path
        self.zf, members = _open_zip(path)
        self.columns = _resolve(sorted(members), fields, required, names, str(path), flag)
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
                yield Block({f: _numeric(f, self.streams[f].read(n)) for f in fields}, start)


def _natural(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def _grouped(source: CsvSource | NpzList, fields: list[str]) -> Iterator[Frame]:
    """The frames of a row source: runs of equal ``frame`` values, which must increase."""
    label: int | None = None
    parts: list[dict[str, np.ndarray]] = []
    first = 0

    def frame() -> Frame:
        assert label is not None
        cols = {f: np.concatenate([p[f] for p in parts]) for f in fields}
        at = first

        def where(row: int, field: str) -> str:
            return source.where(at + row, field)

        return Frame(label, cols, where)

    for block in source.blocks(fields):
        values = block.cols["frame"]
        cuts = [0, *(np.flatnonzero(np.diff(values)) + 1).tolist(), len(values)]
        for a, b in itertools.pairwise(cuts):
            if a == b:
                continue
            v = int(values[a])
            if label is not None and v == label:
                parts.append({f: c[a:b] for f, c in block.cols.items()})
                continue
            if label is not None:
                if v < label:
                    raise DatasetError(f"{source.where(block.start + a, 'frame')} = {v} after "
                                       f"{label}, allowed increasing frame values (the rows of "
                                       "a frame together)")
                yield frame()
            label, first = v, block.start + a
            parts = [{f: c[a:b] for f, c in block.cols.items()}]
    if label is not None:
        yield frame()


# --- checks and rows --------------------------------------------------------------------------


def _check(fr: Frame, floats: list[str]) -> None:
    for field in floats:
        v = fr.cols[field]
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{fr.where(k, field)} = {v[k]}, allowed a finite number")
    if "radius" in fr.cols:
        bad = np.flatnonzero(fr.cols["radius"] <= 0)
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{fr.where(k, 'radius')} = {fr.cols['radius'][k]}, allowed > 0 "
                               "(m)")


def _contact_moment(g: dict[str, np.ndarray], ids: np.ndarray, c: Frame,
                    centre: tuple[float, float]) -> np.ndarray:
    n = len(g["x"])
    ranks = {}
    for field in ("i", "j"):
        v = c.cols[field]
        pos = np.minimum(np.searchsorted(ids, v), max(n - 1, 0))
        ok = (ids[pos] == v) if n else np.zeros(len(v), bool)
        if field == "j":
            ok |= v < 0
        bad = np.flatnonzero(~ok)
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{c.where(k, field)} = {v[k]}: no grain of that id in frame "
                               f"{c.label} of the grains")
        ranks[field] = pos
    i, j = ranks["i"], ranks["j"]
    fx, fy = c.cols["fx"], c.cols["fy"]
    pair = c.cols["j"] >= 0
    x, y, r = g["x"], g["y"], g["radius"]
    s = np.zeros((n, 2, 2))
    if "cx" in c.cols and "cy" in c.cols:
        cx, cy = c.cols["cx"] - centre[0], c.cols["cy"] - centre[1]
        add_moment(s, i, cx - x[i], cy - y[i], fx, fy)
        jp = j[pair]
        add_moment(s, jp, cx[pair] - x[jp], cy[pair] - y[jp], -fx[pair], -fy[pair])
        return s
    add_pair_moment(s, x, y, r, i[pair], j[pair], fx[pair], fy[pair])
    wall = i[~pair]
    rho = np.hypot(x[wall], y[wall])
    ux = np.where(rho > 0, x[wall] / np.where(rho > 0, rho, 1), 0.0)
    uy = np.where(rho > 0, y[wall] / np.where(rho > 0, rho, 1), 0.0)
    add_moment(s, wall, r[wall] * ux, r[wall] * uy, fx[~pair], fy[~pair])
    return s


def _rows(fr: Frame, k: int, contacts: Frame | None, centre: tuple[float, float],
          drum_radius: float, dt: float | None) -> dict[str, np.ndarray]:
    c = fr.cols
    n = len(c["x"])
    ids = c["id"] if "id" in c else np.arange(n)
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    dup = np.flatnonzero(np.diff(ids) == 0)
    if dup.size:
        raise DatasetError(f"{fr.where(int(order[dup[0] + 1]), 'id')} = {ids[dup[0]]} appears "
                           f"twice in frame {fr.label}, allowed one row per grain")
    g = {f: v[order] for f, v in c.items()}
    g["x"], g["y"] = g["x"] - centre[0], g["y"] - centre[1]
    far = np.flatnonzero(np.hypot(g["x"], g["y"]) > 1.05 * drum_radius)
    if far.size:
        k0 = int(far[0])
        raise DatasetError(
            f"{fr.where(int(order[k0]), 'x')}: centre ({c['x'][order[k0]]:.6g}, "
            f"{c['y'][order[k0]]:.6g}) is {np.hypot(g['x'][k0], g['y'][k0]):.6g} m from the "
            f"drum axis ({centre[0]:g}, {centre[1]:g}), allowed <= drum_radius "
            f"{drum_radius:.6g} m (SI units)")
    if contacts is not None:
        s = _contact_moment(g, ids, contacts, centre)
    else:
        s = np.zeros((n, 2, 2))
        if "sxx" in g:
            s[:, 0, 0], s[:, 0, 1], s[:, 1, 0], s[:, 1, 1] = (g[f] for f in MOMENT_FIELDS)
    rows = {"frame": np.full(n, k), "grain": np.arange(n), "radius": g["radius"],
            "x": g["x"], "y": g["y"], "vx": g["vx"], "vy": g["vy"],
            "sxx": s[:, 0, 0], "sxy": s[:, 0, 1], "syx": s[:, 1, 0], "syy": s[:, 1, 1]}
    if "omega" in g:
        rows["omega"] = g["omega"]
    if "t" in g:
        rows["t"] = g["t"]
    elif dt is not None:
        rows["t"] = np.full(n, fr.label * dt)
    return rows


# --- the importer -----------------------------------------------------------------------------


def _digest(path: Path) -> str:
    """A content hash of the source, in the metadata: a resume refuses parts of another one."""
    h = hashlib.blake2b(digest_size=16)
    for p in sorted(path.glob("*.npz"), key=_natural) if path.is_dir() else [path]:
        h.update(p.name.encode() + b"\0")
        with open(p, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()


def _is_npz(path: Path) -> bool:
    return path.suffix == ".npz"


def _grain_source(path: Path, columns: Mapping[str, str]
                  ) -> tuple[str, int, Iterator[Frame], dict[str, str]]:
    """(format, frames, the frames, field -> column) of a grains source."""
    if path.is_dir():
        src = NpzFrames(path, columns)
        return "npz-frames", src.n_frames, src.frames(), src.columns
    if not path.is_file():
        raise DatasetError(f"{path}: no such file or directory")
    if _is_npz(path):
        stack = NpzStack(path, columns)
        return "npz", stack.n_frames, stack.frames(), stack.columns
    csv = CsvSource(path, GRAIN_FIELDS, ("frame", "radius", "x", "y", "vx", "vy"), columns,
                    "--columns")
    fields = list(csv.columns)
    n_frames = sum(1 for _ in _grouped(csv, ["frame"]))
    return "csv", n_frames, _grouped(csv, fields), csv.columns


def import_table(
    source: str | Path,
    root: str | Path,
    *,
    rpm: float,
    run: int = 0,
    drum_radius: float,
    density: float,
    columns: Mapping[str, str] | None = None,
    contacts: str | Path | None = None,
    contact_columns: Mapping[str, str] | None = None,
    mean_diameter: float | None = None,
    gravity: float = 9.81,
    dt: float | None = None,
    centre: tuple[float, float] = (0.0, 0.0),
    frames_per_part: int = FRAMES_PER_PART,
) -> Path:
    """Import one run from CSV or NumPy files into the dataset ``root``; return its manifest.

    ``source``: a CSV (or .csv.gz), an .npz of (frames, grains) arrays or a directory of one
    .npz per frame (module docstring); ``columns`` maps fields to the source's names;
    ``contacts``: a CSV or .npz contact list (frame i j fx fy [cx cy], names mapped by
    ``contact_columns``) to rebuild S from. SI units; ``centre`` is the drum axis in the
    source's coordinates; ``dt`` is the time per unit of the frame value (the time step when
    frames are step numbers) and gives ``t`` when the source has none; ``mean_diameter``
    defaults to the first frame's mean diameter. Rerunning after an interruption resumes.
    """
    path = Path(source)
    fmt, n_frames, frames, used = _grain_source(path, dict(columns or {}))
    if n_frames == 0:
        raise DatasetError(f"{path}: no rows")
    moment = [f for f in MOMENT_FIELDS if f in used]
    if moment and len(moment) < 4:
        raise DatasetError(f"{path}: has {', '.join(moment)} but not "
                           f"{', '.join(f for f in MOMENT_FIELDS if f not in used)}: give the "
                           "four moment fields or none")
    cpath = Path(contacts) if contacts is not None else None
    contact_frames: Iterator[Frame] | None = None
    contact_used: dict[str, str] = {}
    if cpath is not None:
        if moment:
            raise ConfigError(f"{path} has the moment fields {', '.join(moment)} and contacts "
                              f"{cpath} are given: use one (drop the contacts or map the moment "
                              "fields away)")
        csource: CsvSource | NpzList
        if _is_npz(cpath):
            csource = NpzList(cpath, CONTACT_FIELDS, CONTACT_FIELDS[:5],
                              dict(contact_columns or {}), "--contact-columns")
        elif cpath.is_file():
            csource = CsvSource(cpath, CONTACT_FIELDS, CONTACT_FIELDS[:5],
                                dict(contact_columns or {}), "--contact-columns")
        else:
            raise DatasetError(f"{cpath}: no such file")
        contact_used = csource.columns
        if ("cx" in contact_used) != ("cy" in contact_used):
            raise DatasetError(f"{cpath}: give both contact point fields cx, cy or neither")
        contact_frames = _grouped(csource, list(contact_used))
    elif not moment:
        warnings.warn(f"{path}: neither contact forces nor the moment fields sxx, sxy, syx, syy:"
                      " S = 0, the stress fields are not measured", stacklevel=2)
    first = next(frames)
    floats = [f for f in first.cols if f not in INTEGER_FIELDS]
    _check(first, floats)
    d = mean_diameter if mean_diameter is not None else float(2 * np.mean(first.cols["radius"]))
    meta = run_metadata(
        rpm=rpm, run=run, drum_radius=drum_radius, density=density, mean_diameter=d,
        n_frames=n_frames, gravity=gravity, dt=dt,
        extra={"source": {"format": fmt, "grains": path.name, "columns": used,
                          "digest": _digest(path),
                          "contacts": cpath.name if cpath else None,
                          "contact_columns": contact_used or None,
                          "contacts_digest": _digest(cpath) if cpath else None,
                          "centre": [float(centre[0]), float(centre[1])]}})
    parts = FrameParts(RunWriter(root, meta), n_frames, frames_per_part, drum_radius)
    pending = next(contact_frames, None) if contact_frames is not None else None

    def all_frames() -> Iterator[Frame]:
        yield first
        yield from frames

    k, before = -1, None
    for k, fr in enumerate(all_frames()):
        mine = None
        if pending is not None and pending.label < fr.label:
            raise DatasetError(f"{pending.where(0, 'frame')} = {pending.label}: no grains frame "
                               "has that value (the grains have "
                               + (f"{before} then {fr.label})" if before is not None else
                                  f"{fr.label} first)"))
        before = fr.label
        if pending is not None and pending.label == fr.label:
            assert contact_frames is not None
            mine, pending = pending, next(contact_frames, None)
        if not parts.wanted(k):
            continue  # written by an earlier, interrupted import
        if k:
            _check(fr, floats)
        if mine is not None:
            _check(mine, [f for f in mine.cols if f not in INTEGER_FIELDS])
        if contact_frames is not None and mine is None:
            mine = Frame(fr.label, {f: np.zeros(0, np.int64 if f in INTEGER_FIELDS else float)
                                    for f in contact_used}, fr.where)
        parts.add(k, _rows(fr, k, mine, centre, drum_radius, dt))
    if k + 1 != n_frames:
        raise DatasetError(f"{path}: {k + 1} frames read, {n_frames} counted: the source "
                           "changed during the import")
    if pending is not None:
        raise DatasetError(f"{pending.where(0, 'frame')} = {pending.label}: after the last "
                           "grains frame")
    return parts.writer.finish({"source": meta["source"], "n_grains": len(first.cols["x"])})
