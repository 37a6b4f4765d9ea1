"""Access to a drumrheo dataset: the Parquet contract of docs/dataset.md, checked once
at the boundary.

A dataset directory holds three hive-partitioned tables (``grains``, ``contacts``, ``stats``) under
``<table>/rpm=<rpm>/run=<run>/part-<k>.parquet`` and one manifest per run under
``runs/rpm=<rpm>/run=<run>.json``. Only runs whose manifest says ``"complete": true`` are
analysed; the others are skipped with a warning that names them. Every file is checked from its
footer only (`drumrheo.data.footers`: key-value metadata ``drumrheo``, schema version, column
names and types, grain centres against the drum radius from the row-group statistics), so opening
a dataset costs a few milliseconds per file and never reads rows; the footers read are kept in
``Dataset.footers`` for the passes of the analysis.

The analysis needs nothing but this module's view of the data, so any engine that writes the
schema can be analysed.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa

from drumrheo.data.footers import Footers, check_inside, read_footer
from drumrheo.data.paths import (
    RPM_DIR,
    RUN_DIR,
    RUN_JSON,
    RUNS_DIR,
    part_index,
    rpm_label,
    run_label,
)
from drumrheo.data.schemas import EXACT_TYPES, HIVE_SCHEMA, SCHEMAS, TABLES
from drumrheo.errors import DatasetError

RunKey = tuple[float, int]


def _parse_rpm(text: str, where: Path) -> float:
    try:
        return float(text)
    except ValueError:
        raise DatasetError(f"{where}: partition 'rpm={text}' is not a number") from None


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
        return run_label(self.rpm, self.run)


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
            m = RPM_DIR.match(rpm_dir.name)
            if not (m and rpm_dir.is_dir()):
                continue
            rpm = _parse_rpm(m.group(1), rpm_dir)
            for run_dir in sorted(rpm_dir.iterdir()):
                r = RUN_DIR.match(run_dir.name)
                if not (r and run_dir.is_dir()):
                    continue
                indexed = [(part_index(p.name), p) for p in run_dir.iterdir()]
                parts = [p for k, p in sorted((k, p) for k, p in indexed if k is not None)]
                if parts:
                    entry(rpm, int(r.group(1))).files[table] = parts
    manifests = root / RUNS_DIR
    if manifests.is_dir():
        for rpm_dir in sorted(manifests.iterdir()):
            m = RPM_DIR.match(rpm_dir.name)
            if not (m and rpm_dir.is_dir()):
                continue
            rpm = _parse_rpm(m.group(1), rpm_dir)
            for path in sorted(rpm_dir.iterdir()):
                r = RUN_JSON.match(path.name)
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

    def __init__(self, root: Path, runs: dict[RunKey, _RunFiles], meta: dict[RunKey, dict],
                 columns: dict[Path, list[str]] | None = None, footers: Footers | None = None):
        self.root = root
        self._runs = runs
        self._meta = meta
        self._columns = columns or {}
        #: the footers read when the dataset was opened, for every later pass to reuse
        self.footers = footers or Footers()
        self._warned: set[tuple[str, str]] = set()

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
                f"{self.root}: no complete run {run_label(float(rpm), int(run))}"
            ) from None

    def subset(self, keys: Sequence[RunKey]) -> Dataset:
        """The same dataset restricted to the complete runs ``keys`` ((rpm, run) pairs), e.g. to
        analyse one realisation alone."""
        for rpm, run in keys:
            self.metadata(rpm, run)  # DatasetError naming a run that is not there
        wanted = {(float(r), int(k)) for r, k in keys}
        return Dataset(self.root, {k: v for k, v in self._runs.items() if k in wanted},
                       {k: v for k, v in self._meta.items() if k in wanted}, self._columns,
                       self.footers)

    def files(self, table: str, rpm: float | None = None) -> list[Path]:
        """The Parquet files of ``table`` over the complete runs (of one speed if given)."""
        out: list[Path] = []
        for key in sorted(self._meta):
            if rpm is not None and key[0] != rpm:
                continue
            out.extend(self._runs[key].files.get(table, []))
        return out

    # --- tables -----------------------------------------------------------------------------
    def columns(self, table: str) -> list[str]:
        """Columns of ``table`` in the complete runs: those of the contract that every file has,
        in schema order, then the others that every file has (an engine's own)."""
        paths = self.files(table)
        if not paths:
            return []
        common = set.intersection(*(set(self._columns.get(p, [])) for p in paths))
        known = [f.name for f in SCHEMAS[table] if f.name in common]
        first = self._columns.get(paths[0], [])
        return known + [c for c in first if c in common and c not in known]

    def missing(self, table: str, wanted: Sequence[str], purpose: str) -> list[str]:
        """The columns of ``wanted`` that ``table`` lacks (all of them without the table), with
        one warning per (table, purpose) naming them and what goes without them."""
        have = set(self.columns(table))
        lacking = [c for c in wanted if c not in have]
        if lacking and (table, purpose) not in self._warned:
            self._warned.add((table, purpose))
            what = f"no {table} table" if not have else f"the {table} table lacks " + ", ".join(
                lacking)
            warnings.warn(f"{self.root}: {what}: {purpose}", stacklevel=2)
        return lacking

    def scan(self, table: str, rpm: float | None = None) -> pl.LazyFrame | None:
        """A LazyFrame over ``table`` in the complete runs (of one speed if given), with the
        partition columns rpm and run. Grains are read as they are; in the optional tables the
        contract's columns are cast to their types and a column some files lack is null there."""
        paths = self.files(table, rpm)
        if not paths:
            return None
        keys = [k for k in sorted(self._meta) if rpm is None or k[0] == rpm]
        if table in EXACT_TYPES:
            return pl.concat([scan_run(files, *k) for k in keys
                              if (files := self._runs[k].files.get(table))])
        types = dict(pl.DataFrame(pa.table({f.name: pa.array([], f.type)
                                            for f in SCHEMAS[table]})).schema)
        frames = []
        for key in keys:
            for p in self._runs[key].files.get(table, []):
                names = self._columns.get(p, [])
                frames.append(scan_run([p], *key).with_columns(
                    *(pl.col(c).cast(types[c]) for c in names if c in types)))
        return pl.concat(frames, how="diagonal_relaxed")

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


def scan_run(paths: Sequence[Path], rpm: float, run: int) -> pl.LazyFrame:
    """The part files of one run as one LazyFrame with the partition columns ``rpm`` and
    ``run`` (HIVE_SCHEMA's types) set from the run's key, not parsed from the path: polars would
    take every ``name=value`` component of an absolute path for a partition column, the
    dataset's parent directories (say ``/data/mu=0.4/``) included."""
    return pl.scan_parquet([str(p) for p in paths], hive_partitioning=False).with_columns(
        pl.lit(rpm, HIVE_SCHEMA["rpm"]).alias("rpm"), pl.lit(run, HIVE_SCHEMA["run"]).alias("run"))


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


def open_dataset(path: str | Path | Dataset, *, footers: Footers | None = None) -> Dataset:
    """Open and check a dataset directory; warn about (and skip) runs that are not complete.

    ``footers`` (another `Dataset`'s ``footers`` of the same directory) saves reading again the
    footers of the files that have not changed since."""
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
    columns: dict[Path, list[str]] = {}
    footers = footers if footers is not None else Footers()
    for key, rf in sorted(with_grains.items()):
        if not rf.complete:
            continue
        for table, files in rf.files.items():
            read = [read_footer(p, table, footers) for p in files]
            columns.update((p, names) for p, (_, names, _) in zip(files, read, strict=True))
            first = _check_consistent(key, rf.label, [m for m, _, _ in read], files[0])
            if table == "grains":
                for p, (_, _, md) in zip(files, read, strict=True):
                    check_inside(p, md, first)
                meta[key] = first
    if not meta:
        raise DatasetError(f"{root}: no complete runs (found {len(runs)} run(s), none complete)")
    return Dataset(root, runs, meta, columns, footers)
