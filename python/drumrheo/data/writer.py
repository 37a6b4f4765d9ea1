"""`write_grains`: a dataset in the contract of docs/dataset.md from any code's arrays.

The minimal contract is one ``grains`` table per run (one row per grain per frame: frame, radius,
x, y, vx, vy and the contact moment sxx, sxy, syx, syy, SI units, lab frame with the origin at the
drum centre and y up), the ``drumrheo`` key-value metadata in every file, and a run manifest saying
``"complete": true``. A user of another code writes it in a few lines::

    from drumrheo.data import write_grains
    write_grains("mydrum", {"frame": f, "radius": r, "x": x, "y": y, "vx": vx, "vy": vy,
                            "sxx": sxx, "sxy": sxy, "syx": syx, "syy": syy},
                 rpm=4.0, run=0, drum_radius=0.084, density=2700.0, mean_diameter=0.0033)

`RunWriter` is the streaming form the importers use: parts are written one at a time (each via a
``.tmp`` name and a rename), the manifest last, so a run killed half-way never reads as complete
and an import can resume at the first missing part.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from drumrheo.data.manifest import write_atomic
from drumrheo.data.paths import manifest_path, part_name, rpm_label, run_dir, run_label
from drumrheo.data.schemas import (
    METADATA_KEY,
    REQUIRED_COLUMNS,
    SCHEMA_VERSION,
    SCHEMAS,
    grains_parquet_options,
)
from drumrheo.errors import ConfigError, DatasetError

#: Frames per part file, as the engine writes them (protocol.frames_per_part).
FRAMES_PER_PART = 100

GrainData: TypeAlias = Mapping[str, Any] | pl.DataFrame | pa.Table


def run_metadata(
    *,
    rpm: float,
    run: int,
    drum_radius: float,
    density: float,
    mean_diameter: float,
    n_frames: int,
    gravity: float = 9.81,
    omega: float | None = None,
    dt: float | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``drumrheo`` metadata of a run's files, checked (ConfigError naming the field)."""
    rpm, run = float(rpm), int(run)
    if not math.isfinite(rpm) or float(rpm_label(rpm)) != rpm:
        raise ConfigError(f"rpm = {rpm!r}: allowed a finite number of at most 6 significant "
                          "digits")
    if run < 0:
        raise ConfigError(f"run = {run}: allowed an integer >= 0")
    for name, value in (("drum_radius", drum_radius), ("density", density),
                        ("mean_diameter", mean_diameter), ("gravity", gravity)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{name} = {value!r}: allowed a finite number > 0")
    if int(n_frames) < 1:
        raise ConfigError(f"n_frames = {n_frames}: allowed an integer >= 1")
    om = 2.0 * math.pi * rpm / 60.0 if omega is None else float(omega)
    meta: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "rpm": rpm,
        "omega": om,
        "run": run,
        "drum_radius": float(drum_radius),
        "density": float(density),
        "mean_diameter": float(mean_diameter),
        "gravity": float(gravity),
        "n_frames": int(n_frames),
    }
    if dt is not None:
        meta["dt"] = float(dt)
    from drumrheo import __version__

    meta["package_version"] = f"drumrheo.data.write_grains {__version__}"
    meta.update(dict(extra or {}))
    return meta


def _columns(data: GrainData, table: str) -> dict[str, np.ndarray]:
    if isinstance(data, pa.Table):
        return {c: data.column(c).to_numpy() for c in data.column_names}
    if isinstance(data, pl.DataFrame):
        return {c: data[c].to_numpy() for c in data.columns}
    if isinstance(data, Mapping):
        return {str(k): np.asarray(v) for k, v in data.items()}
    raise DatasetError(f"{table}: expected a dict of arrays, a polars DataFrame or an Arrow "
                       f"table, got {type(data).__name__}")


def to_table(data: GrainData, table: str = "grains", *, frame_dt: float | None = None,
             drum_radius: float | None = None) -> pa.Table:
    """``data`` as an Arrow table of the contract's columns and types, checked.

    Required columns must be there (``grains``: REQUIRED_COLUMNS); the contract's other columns
    are written when given. For ``grains``, ``t`` defaults to frame · ``frame_dt`` when that is
    given and ``grain`` to the row's rank within its frame. Every value must be finite, radii > 0
    and, with ``drum_radius``, centres inside the drum; frames non-decreasing. Columns the
    contract does not know are kept as they are (an engine's own).
    """
    cols = _columns(data, table)
    missing = [c for c in REQUIRED_COLUMNS[table] if c not in cols]
    if missing:
        raise DatasetError(f"{table}: missing column(s) {', '.join(missing)}")
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        sizes = ", ".join(f"{k}={len(v)}" for k, v in cols.items())
        raise DatasetError(f"{table}: columns differ in length ({sizes})")
    if table == "grains":
        frame = cols["frame"]
        if frame.size and np.any(np.diff(frame.astype(np.int64)) < 0):
            k = int(np.argmax(np.diff(frame.astype(np.int64)) < 0)) + 1
            raise DatasetError(f"grains: column 'frame' row {k}: {frame[k]} after "
                               f"{frame[k - 1]}, allowed non-decreasing frames")
        if "t" not in cols and frame_dt is not None:
            cols["t"] = frame.astype(np.float64) * float(frame_dt)
        if "grain" not in cols:
            _, starts, counts = np.unique(frame, return_index=True, return_counts=True)
            cols["grain"] = np.arange(len(frame)) - np.repeat(starts, counts)
    schema = SCHEMAS[table]
    fields, arrays = [], []
    for f in schema:
        if f.name not in cols:
            continue
        v = cols[f.name]
        if pa.types.is_string(f.type):
            arrays.append(pa.array([str(s) for s in v], f.type))
        else:
            _check_values(table, f.name, v, f.type)
            arrays.append(pa.array(v.astype(f.type.to_pandas_dtype()), f.type))
        fields.append(f)
    known = {f.name for f in schema}
    for name, v in cols.items():
        if name not in known:
            arrays.append(pa.array(v))
            fields.append(pa.field(name, arrays[-1].type))
    if table == "grains" and drum_radius is not None:
        r = np.hypot(cols["x"].astype(float), cols["y"].astype(float))
        bad = np.flatnonzero(r > 1.05 * drum_radius)
        if bad.size:
            k = int(bad[0])
            raise DatasetError(
                f"grains: row {k}: centre ({cols['x'][k]:.6g}, {cols['y'][k]:.6g}) m is "
                f"{r[k]:.6g} m from the drum centre, allowed <= drum_radius {drum_radius:.6g} "
                "m (origin at the drum centre, SI units)")
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def _check_values(table: str, name: str, v: np.ndarray, dtype: pa.DataType) -> None:
    if not np.issubdtype(v.dtype, np.number) and v.dtype != np.bool_:
        raise DatasetError(f"{table}: column '{name}' holds {v.dtype}, allowed numbers")
    if pa.types.is_floating(dtype):
        bad = np.flatnonzero(~np.isfinite(v.astype(np.float64)))
        if bad.size:
            raise DatasetError(f"{table}: column '{name}' row {int(bad[0])}: "
                               f"{v[bad[0]]}, allowed a finite number")
    else:
        info = np.iinfo(dtype.to_pandas_dtype())
        if v.size and (np.any(v != np.round(v)) or v.min() < info.min or v.max() > info.max):
            k = int(np.flatnonzero((v != np.round(v)) | (v < info.min) | (v > info.max))[0])
            raise DatasetError(f"{table}: column '{name}' row {k}: {v[k]}, allowed an "
                               f"integer in [{info.min}, {info.max}]")
    if name == "radius" and v.size and np.any(v <= 0):
        k = int(np.flatnonzero(v <= 0)[0])
        raise DatasetError(f"{table}: column 'radius' row {k}: {v[k]}, allowed > 0 (m)")


class RunWriter:
    """The files of one run, written part by part; `finish` writes the manifest (last)."""

    def __init__(self, root: str | Path, meta: Mapping[str, Any]):
        self.root = Path(root)
        self.meta = dict(meta)
        self.rpm, self.run = float(self.meta["rpm"]), int(self.meta["run"])
        self.label = run_label(self.rpm, self.run)
        self.rows: dict[str, int] = {}
        self.parts: dict[str, int] = {}

    def part_path(self, table: str, k: int) -> Path:
        return run_dir(self.root, table, self.rpm, self.run) / part_name(k)

    def has_part(self, table: str, k: int) -> bool:
        """Whether part k of ``table`` is already in place (an import resumes after it). A part
        whose metadata differs from this run's (another source, other units) is refused rather
        than mixed into the run."""
        path = self.part_path(table, k)
        if not path.is_file():
            return False
        try:
            kv = pq.read_schema(path).metadata or {}
            theirs = json.loads(kv.get(METADATA_KEY.encode(), b"null"))
        except (OSError, ValueError, pa.ArrowException):
            theirs = None
        mine = json.loads(json.dumps(self.meta))
        if theirs != mine:
            keys = sorted(k for k in {*(theirs or {}), *mine}
                          if (theirs or {}).get(k) != mine.get(k))
            raise DatasetError(
                f"{path}: left by another import (metadata differ in {', '.join(keys[:4])}); "
                "delete it (or the run's directory) to import this source, or use another run")
        return True

    def write_part(self, table: str, k: int, data: pa.Table) -> Path:
        """Part k of ``table``, with the run's metadata, via a .tmp name and a rename."""
        path = self.part_path(table, k)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        meta = {METADATA_KEY: json.dumps(self.meta, sort_keys=True)}
        # grains as the recorder lays them out, so that an import analyses as fast
        options = (grains_parquet_options(data.column_names) if table == "grains"
                   else {"compression": "zstd"})
        try:
            pq.write_table(data.replace_schema_metadata(meta), tmp,
                           row_group_size=max(1, data.num_rows), **options)
        except OSError as err:
            raise DatasetError(f"{path}: cannot write ({err.strerror or err})") from None
        tmp.replace(path)
        return path

    def finish(self, extra: Mapping[str, Any] | None = None) -> Path:
        """Write the run manifest (``"complete": true`` last): the run now reads as complete."""
        files = {}
        for table in SCHEMAS:
            d = run_dir(self.root, table, self.rpm, self.run)
            parts = sorted(d.glob("part-*.parquet")) if d.is_dir() else []
            if parts:
                files[table] = {"parts": len(parts),
                                "rows": sum(pq.ParquetFile(p).metadata.num_rows for p in parts),
                                "bytes": sum(p.stat().st_size for p in parts)}
        if "grains" not in files:
            raise DatasetError(f"{self.label}: no grains part written, the run is not complete")
        manifest = {"rpm": self.rpm, "run": self.run, "omega": self.meta["omega"],
                    "n_frames": self.meta["n_frames"], "schema_version": SCHEMA_VERSION,
                    "package_version": self.meta.get("package_version"), "files": files,
                    **dict(extra or {}), "complete": True}
        path = manifest_path(self.root, self.rpm, self.run)
        write_atomic(path, json.dumps(manifest, indent=1) + "\n")
        return path


class FrameParts:
    """Frames of an import gathered into the grains parts of ``frames_per_part`` frames each.
    Parts already in place (an interrupted import) are kept and their frames skipped: ask
    `wanted` before building a frame's rows."""

    def __init__(self, writer: RunWriter, n_frames: int, frames_per_part: int,
                 drum_radius: float | None):
        if int(frames_per_part) < 1:
            raise ConfigError(f"frames_per_part = {frames_per_part}: allowed an integer >= 1")
        self.writer, self.n_frames = writer, int(n_frames)
        self.per_part, self.drum_radius = int(frames_per_part), drum_radius
        self.buffer: list[dict[str, np.ndarray]] = []
        self.present: dict[int, bool] = {}

    def wanted(self, k: int) -> bool:
        part = k // self.per_part
        if part not in self.present:
            self.present[part] = self.writer.has_part("grains", part)
        return not self.present[part]

    def add(self, k: int, rows: dict[str, np.ndarray]) -> None:
        """Frame k's rows (frames come in order, k = 0 … n_frames − 1, the unwanted left out)."""
        self.buffer.append(rows)
        if (k + 1) % self.per_part == 0 or k + 1 == self.n_frames:
            data = {c: np.concatenate([b[c] for b in self.buffer]) for c in self.buffer[0]}
            self.writer.write_part("grains", k // self.per_part,
                                   to_table(data, drum_radius=self.drum_radius))
            self.buffer.clear()


def write_grains(
    root: str | Path,
    grains: GrainData,
    *,
    rpm: float,
    run: int = 0,
    drum_radius: float,
    density: float,
    mean_diameter: float,
    gravity: float = 9.81,
    omega: float | None = None,
    dt: float | None = None,
    frame_dt: float | None = None,
    stats: GrainData | None = None,
    contacts: GrainData | None = None,
    frames_per_part: int = FRAMES_PER_PART,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write one complete run of the dataset ``root``; return its manifest's path.

    ``grains``: one row per grain per frame, frames non-decreasing, the columns of docs/dataset.md
    (required: frame, radius, x, y, vx, vy, sxx, sxy, syx, syy; optional: t, grain, omega,
    n_contacts) in SI units, lab frame, origin at the drum centre, y up. ``rpm`` is the signed
    drum speed (``omega`` defaults to 2π rpm/60 rad/s, CCW positive). ``stats`` and ``contacts``
    (optional) hold any subset of their tables' columns. ``metadata`` adds keys (e.g. the code
    and its settings) to the files' metadata. Raises DatasetError / ConfigError naming the column
    and row or the field.
    """
    if int(frames_per_part) < 1:
        raise ConfigError(f"frames_per_part = {frames_per_part}: allowed an integer >= 1")
    table = to_table(grains, "grains", frame_dt=frame_dt, drum_radius=drum_radius)
    frame = table.column("frame").to_numpy()
    n_frames = len(np.unique(frame))
    if n_frames == 0:
        raise DatasetError("grains: no rows")
    meta = run_metadata(rpm=rpm, run=run, drum_radius=drum_radius, density=density,
                        mean_diameter=mean_diameter, n_frames=n_frames, gravity=gravity,
                        omega=omega, dt=dt, extra=metadata)
    writer = RunWriter(root, meta)
    rank = np.searchsorted(np.unique(frame), frame) // int(frames_per_part)
    for k in range(int(rank.max()) + 1):
        rows = np.flatnonzero(rank == k)
        writer.write_part("grains", k, table.slice(int(rows[0]), len(rows)))
    for name, data in (("stats", stats), ("contacts", contacts)):
        if data is not None:
            writer.write_part(name, 0, to_table(data, name))
    return writer.finish()
