"""Access to a drumrheo dataset: the Parquet contract of DESIGN.md, checked once at the boundary.

A dataset directory holds three hive-partitioned tables (``grains``, ``contacts``, ``stats``) under
``<table>/rpm=<rpm>/run=<run>/part-<k>.parquet`` and one manifest per run under
``runs/rpm=<rpm>/run=<run>.json``. Only runs whose manifest says ``"complete": true`` are
analysed; the others are skipped with a warning that names them. Every file is checked from its
footer only (key-value metadata ``drumrheo``, schema version, column names and types), so opening
a dataset costs a few milliseconds per file and never reads rows.

The analysis needs nothing but this module's view of the data, so any engine that writes the
schema can be analysed.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from drumrheo.errors import DatasetError

SCHEMA_VERSION = 1
METADATA_KEY = "drumrheo"
TABLES = ("grains", "contacts", "stats")

GRAINS_SCHEMA = pa.schema(
    [
        ("frame", pa.uint32()),
        ("t", pa.float64()),
        ("grain", pa.uint32()),
        ("radius", pa.float32()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("vx", pa.float64()),
        ("vy", pa.float64()),
        ("omega", pa.float64()),
        ("sxx", pa.float64()),
        ("sxy", pa.float64()),
        ("syx", pa.float64()),
        ("syy", pa.float64()),
        ("n_contacts", pa.uint16()),
    ]
)

CONTACTS_SCHEMA = pa.schema(
    [
        ("frame", pa.uint32()),
        ("i", pa.int32()),
        ("j", pa.int32()),  # -1 = drum wall
        ("cx", pa.float64()),
        ("cy", pa.float64()),
        ("nx", pa.float64()),
        ("ny", pa.float64()),
        ("gap", pa.float64()),
        ("rn", pa.float64()),
        ("rt", pa.float64()),
        ("status", pa.uint8()),  # 0 open, 1 stick, 2 slip
    ]
)

STATS_SCHEMA = pa.schema(
    [
        ("frame", pa.int32()),  # -1 outside the recorded rotation
        ("step", pa.uint64()),
        ("t", pa.float64()),
        ("phase", pa.utf8()),  # "settling" | "transient" | "recording"
        ("kinetic_energy", pa.float64()),  # J per m
        ("active_contacts", pa.uint32()),
        ("candidate_contacts", pa.uint32()),
        ("sweeps_mean", pa.float64()),  # since the last row
        ("sweeps_max", pa.uint32()),
        ("unconverged_steps", pa.uint32()),  # since the last row
        ("max_overlap_d", pa.float64()),
        ("wall_torque", pa.float64()),  # N·m per m, drum on grains about the centre, CCW positive
        ("wall_power", pa.float64()),  # W per m
        ("surface_angle_deg", pa.float64()),
    ]
)

SCHEMAS: dict[str, pa.Schema] = {
    "grains": GRAINS_SCHEMA,
    "contacts": CONTACTS_SCHEMA,
    "stats": STATS_SCHEMA,
}

# Types accepted besides the canonical one (DESIGN.md allows i64 contact indices).
_ALTERNATIVE_TYPES: dict[tuple[str, str], tuple[pa.DataType, ...]] = {
    ("contacts", "i"): (pa.int64(),),
    ("contacts", "j"): (pa.int64(),),
}

REQUIRED_METADATA = (
    "schema_version",
    "rpm",
    "omega",
    "run",
    "drum_radius",
    "density",
    "mean_diameter",
    "gravity",
    "n_frames",
)

HIVE_SCHEMA = {"rpm": pl.Float64, "run": pl.Int64}

_RPM_DIR = re.compile(r"^rpm=(.+)$")
_RUN_DIR = re.compile(r"^run=(-?\d+)$")
_RUN_JSON = re.compile(r"^run=(-?\d+)\.json$")
_PART = re.compile(r"^part-(\d+)\.parquet$")

RunKey = tuple[float, int]


def rpm_label(rpm: float) -> str:
    """The directory and JSON-key spelling of a speed: ``f"{rpm:g}"`` (``6``, ``2.5``)."""
    return f"{rpm:g}"


def _parse_rpm(text: str, where: Path) -> float:
    try:
        return float(text)
    except ValueError:
        raise DatasetError(f"{where}: partition 'rpm={text}' is not a number") from None


def _read_footer(path: Path, table: str) -> dict[str, Any]:
    """Check one Parquet file's footer against the contract; return its drumrheo metadata."""
    try:
        schema = pq.read_schema(path)
    except (pa.ArrowInvalid, OSError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise DatasetError(f"{path}: not a readable Parquet file ({first})") from None
    raw = (schema.metadata or {}).get(METADATA_KEY.encode())
    if raw is None:
        raise DatasetError(
            f"{path}: foreign Parquet file (no '{METADATA_KEY}' key-value metadata)"
        )
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError:
        raise DatasetError(f"{path}: '{METADATA_KEY}' metadata is not valid JSON") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: '{METADATA_KEY}' metadata is not a JSON object")
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise DatasetError(
            f"{path}: schema_version {version!r} is not supported (this drumrheo reads "
            f"{SCHEMA_VERSION})"
        )
    missing_meta = [k for k in REQUIRED_METADATA if k not in meta]
    if missing_meta:
        raise DatasetError(f"{path}: '{METADATA_KEY}' metadata lacks {', '.join(missing_meta)}")
    expected = SCHEMAS[table]
    names = set(schema.names)
    missing = [f.name for f in expected if f.name not in names]
    if missing:
        raise DatasetError(
            f"{path}: foreign Parquet file (a {table} table needs columns {', '.join(missing)})"
        )
    for f in expected:
        got = schema.field(f.name).type
        allowed = (f.type, *_ALTERNATIVE_TYPES.get((table, f.name), ()))
        if not any(got.equals(t) for t in allowed):
            raise DatasetError(f"{path}: column '{f.name}' has type {got}, expected {f.type}")
    return meta


@dataclass
class _RunFiles:
    rpm: float
    run: int
    files: dict[str, list[Path]] = field(default_factory=dict)
    manifest: dict[str, Any] | None = None

    @property
    def complete(self) -> bool:
        return bool(self.manifest is not None and self.manifest.get("complete") is True)

    @property
    def label(self) -> str:
        return f"rpm={rpm_label(self.rpm)}/run={self.run}"


def _scan_layout(root: Path) -> dict[RunKey, _RunFiles]:
    """Walk DIR/<table>/rpm=*/run=*/part-*.parquet and DIR/runs/rpm=*/run=*.json."""
    runs: dict[RunKey, _RunFiles] = {}

    def entry(rpm: float, run: int) -> _RunFiles:
        key = (rpm, run)
        if key not in runs:
            runs[key] = _RunFiles(rpm, run)
        return runs[key]

    for table in TABLES:
        base = root / table
        if not base.is_dir():
            continue
        for rpm_dir in sorted(base.iterdir()):
            m = _RPM_DIR.match(rpm_dir.name)
            if not (m and rpm_dir.is_dir()):
                continue
            rpm = _parse_rpm(m.group(1), rpm_dir)
            for run_dir in sorted(rpm_dir.iterdir()):
                r = _RUN_DIR.match(run_dir.name)
                if not (r and run_dir.is_dir()):
                    continue
                parts = sorted(
                    (p for p in run_dir.iterdir() if _PART.match(p.name)),
                    key=lambda p: int(_PART.match(p.name).group(1)),  # type: ignore[union-attr]
                )
                if parts:
                    entry(rpm, int(r.group(1))).files[table] = parts
    manifests = root / "runs"
    if manifests.is_dir():
        for rpm_dir in sorted(manifests.iterdir()):
            m = _RPM_DIR.match(rpm_dir.name)
            if not (m and rpm_dir.is_dir()):
                continue
            rpm = _parse_rpm(m.group(1), rpm_dir)
            for path in sorted(rpm_dir.iterdir()):
                r = _RUN_JSON.match(path.name)
                if not r:
                    continue
                try:
                    manifest = json.loads(path.read_text())
                except (OSError, json.JSONDecodeError) as err:
                    raise DatasetError(f"{path}: unreadable run manifest ({err})") from None
                if not isinstance(manifest, dict):
                    raise DatasetError(f"{path}: run manifest is not a JSON object")
                entry(rpm, int(r.group(1))).manifest = manifest
    return runs


class Dataset:
    """A checked view of a dataset directory.

    ``grains``, ``contacts`` and ``stats`` are polars LazyFrames over the *complete* runs only, with
    the hive partition columns ``rpm`` (Float64) and ``run`` (Int64); ``contacts`` and ``stats``
    are None when the dataset has no such table.
    """

    def __init__(self, root: Path, runs: dict[RunKey, _RunFiles], meta: dict[RunKey, dict]):
        self.root = root
        self._runs = runs
        self._meta = meta

    # --- runs -------------------------------------------------------------------------------
    @property
    def runs(self) -> list[dict[str, Any]]:
        """Every run found (complete or not): its manifest, or a stub when it has none."""
        out = []
        for key in sorted(self._runs):
            rf = self._runs[key]
            manifest = dict(rf.manifest or {})
            manifest.setdefault("rpm", rf.rpm)
            manifest.setdefault("run", rf.run)
            manifest["complete"] = rf.complete
            out.append(manifest)
        return out

    @property
    def complete_runs(self) -> list[RunKey]:
        return sorted(self._meta)

    @property
    def speeds(self) -> list[float]:
        return sorted({rpm for rpm, _ in self._meta})

    def runs_of(self, rpm: float) -> list[int]:
        return sorted(run for r, run in self._meta if r == rpm)

    def metadata(self, rpm: float, run: int) -> dict[str, Any]:
        """The ``drumrheo`` metadata of a complete run's grain files."""
        try:
            return self._meta[(float(rpm), int(run))]
        except KeyError:
            raise DatasetError(
                f"{self.root}: no complete run rpm={rpm_label(float(rpm))}/run={run}"
            ) from None

    def files(self, table: str, rpm: float | None = None) -> list[Path]:
        """The Parquet files of ``table`` over the complete runs (of one speed if given)."""
        out: list[Path] = []
        for key in sorted(self._meta):
            if rpm is not None and key[0] != rpm:
                continue
            out.extend(self._runs[key].files.get(table, []))
        return out

    # --- tables -----------------------------------------------------------------------------
    def scan(self, table: str, rpm: float | None = None) -> pl.LazyFrame | None:
        paths = self.files(table, rpm)
        if not paths:
            return None
        return pl.scan_parquet(
            [str(p) for p in paths], hive_partitioning=True, hive_schema=HIVE_SCHEMA
        )

    @property
    def grains(self) -> pl.LazyFrame:
        lf = self.scan("grains")
        assert lf is not None  # open_dataset guarantees grain files
        return lf

    @property
    def contacts(self) -> pl.LazyFrame | None:
        return self.scan("contacts")

    @property
    def stats(self) -> pl.LazyFrame | None:
        return self.scan("stats")

    def __repr__(self) -> str:
        speeds = ", ".join(rpm_label(s) for s in self.speeds)
        return f"Dataset({str(self.root)!r}, speeds=[{speeds}], runs={len(self._meta)})"


def _check_consistent(key: RunKey, label: str, metas: list[dict[str, Any]], where: Path) -> dict:
    first = metas[0]
    for other in metas[1:]:
        for k in ("rpm", "omega", "run", "density", "mean_diameter", "drum_radius", "gravity"):
            if other.get(k) != first.get(k):
                raise DatasetError(f"{where}: files of {label} disagree on metadata '{k}'")
    if float(first["rpm"]) != key[0] or int(first["run"]) != key[1]:
        raise DatasetError(
            f"{where}: metadata says rpm={first['rpm']}, run={first['run']} but the file sits "
            f"under {label}"
        )
    return first


def open_dataset(path: str | Path | Dataset) -> Dataset:
    """Open and check a dataset directory; warn about (and skip) runs that are not complete."""
    if isinstance(path, Dataset):
        return path
    root = Path(path)
    if not root.exists():
        raise DatasetError(f"{root}: no such dataset directory")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a directory")
    runs = _scan_layout(root)
    with_grains = {k: v for k, v in runs.items() if v.files.get("grains")}
    if not with_grains:
        raise DatasetError(f"{root}: no grains files (expected grains/rpm=<rpm>/run=<run>/"
                           "part-<k>.parquet)")
    skipped = [rf.label for k, rf in sorted(runs.items()) if not rf.complete]
    empty = [rf.label for k, rf in sorted(runs.items()) if rf.complete and k not in with_grains]
    if skipped:
        warnings.warn(
            f"{root}: skipping incomplete runs (manifest missing or not complete): "
            + ", ".join(skipped),
            stacklevel=2,
        )
    if empty:
        warnings.warn(
            f"{root}: skipping runs whose manifest says complete but have no grains files: "
            + ", ".join(empty),
            stacklevel=2,
        )
    meta: dict[RunKey, dict] = {}
    for key, rf in sorted(with_grains.items()):
        if not rf.complete:
            continue
        for table, files in rf.files.items():
            metas = [_read_footer(p, table) for p in files]
            first = _check_consistent(key, rf.label, metas, files[0])
            if table == "grains":
                meta[key] = first
    if not meta:
        raise DatasetError(f"{root}: no complete runs (found {len(runs)} run(s), none complete)")
    return Dataset(root, runs, meta)


# --- dataset_info / format_info -------------------------------------------------------------


def dataset_info(path: str | Path) -> dict[str, Any]:
    """Speeds, runs per speed, frames, rows and bytes on disk per table, completeness."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the info lists incomplete runs explicitly
        ds = open_dataset(path)
    speeds: dict[str, Any] = {}
    for rpm in sorted({rf.rpm for rf in ds._runs.values()}):
        runs = [rf for rf in ds._runs.values() if rf.rpm == rpm]
        complete = sorted(rf.run for rf in runs if (rf.rpm, rf.run) in ds._meta)
        incomplete = sorted(rf.run for rf in runs if (rf.rpm, rf.run) not in ds._meta)
        tables: dict[str, dict[str, int]] = {}
        for table in TABLES:
            files = [p for rf in runs if (rf.rpm, rf.run) in ds._meta
                     for p in rf.files.get(table, [])]
            if not files:
                continue
            rows = sum(pq.ParquetFile(p).metadata.num_rows for p in files)
            tables[table] = {"files": len(files), "rows": rows,
                             "bytes": sum(p.stat().st_size for p in files)}
        frames = sorted({int(ds._meta[(rpm, r)]["n_frames"]) for r in complete})
        speeds[rpm_label(rpm)] = {
            "rpm": rpm,
            "runs_complete": complete,
            "runs_incomplete": incomplete,
            "frames_per_run": frames,
            "tables": tables,
        }
    n_complete = sum(len(s["runs_complete"]) for s in speeds.values())
    n_total = n_complete + sum(len(s["runs_incomplete"]) for s in speeds.values())
    first = ds._meta[ds.complete_runs[0]]
    return {
        "path": str(ds.root),
        "speeds": speeds,
        "runs_complete": n_complete,
        "runs_total": n_total,
        "complete": n_complete == n_total,
        "package_version": first.get("package_version"),
        "drum_radius": first["drum_radius"],
        "mean_diameter": first["mean_diameter"],
        "density": first["density"],
    }


def _bytes(n: int) -> str:
    value = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    raise AssertionError


def format_info(info: dict[str, Any]) -> str:
    """A human-readable summary of :func:`dataset_info`."""
    lines = [
        f"dataset {info['path']}",
        f"  drum radius {info['drum_radius']} m, mean diameter {info['mean_diameter']} m, "
        f"density {info['density']} kg/m^3, written by drumrheo {info['package_version']}",
        f"  runs: {info['runs_complete']} complete of {info['runs_total']}"
        + ("" if info["complete"] else " (INCOMPLETE: the others are skipped by analyze)"),
    ]
    for label, s in info["speeds"].items():
        inc = s["runs_incomplete"]
        lines.append(
            f"  rpm {label}: {len(s['runs_complete'])} complete run(s)"
            + (f", incomplete: {', '.join(map(str, inc))}" if inc else "")
            + f"; frames per run {', '.join(map(str, s['frames_per_run'])) or '-'}"
        )
        for table, t in s["tables"].items():
            lines.append(
                f"    {table:8s} {t['rows']:>12,d} rows  {t['files']:>4d} file(s)  "
                f"{_bytes(t['bytes']):>9s}"
            )
    return "\n".join(lines)
