"""The footer of each Parquet file of a dataset, read once and checked against the contract of
docs/dataset.md: key-value metadata ``drumrheo``, schema version, column names and types, and the
grain centres against the drum radius from the row-group statistics (no row is read).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from drumrheo.data.schemas import (
    ALTERNATIVE_TYPES,
    EXACT_TYPES,
    METADATA_KEY,
    REQUIRED_COLUMNS,
    REQUIRED_METADATA,
    SCHEMA_VERSION,
    SCHEMAS,
)
from drumrheo.errors import DatasetError


def _kind(dtype: pa.DataType) -> str:
    if pa.types.is_integer(dtype) or pa.types.is_floating(dtype):
        return "number"
    if pa.types.is_string(dtype) or pa.types.is_large_string(dtype):
        return "text"
    return str(dtype)


def _check_columns(path: Path, table: str, schema: pa.Schema) -> None:
    """The columns of one file against docs/dataset.md: the required ones present; every known
    column of the exact type (grains) or of the same kind, number or text (stats, contacts: cast
    when scanned); columns the contract does not know are allowed and left alone."""
    names = set(schema.names)
    twice = sorted({n for n in schema.names if schema.names.count(n) > 1})
    if twice:
        raise DatasetError(f"{path}: column '{twice[0]}' appears more than once")
    missing = [c for c in REQUIRED_COLUMNS[table] if c not in names]
    if missing:
        raise DatasetError(
            f"{path}: foreign Parquet file (a {table} table needs columns {', '.join(missing)})"
        )
    for f in SCHEMAS[table]:
        if f.name not in names:
            continue
        got = schema.field(f.name).type
        if table in EXACT_TYPES:
            allowed = (f.type, *ALTERNATIVE_TYPES.get((table, f.name), ()))
            if not any(got.equals(t) for t in allowed):
                raise DatasetError(
                    f"{path}: column '{f.name}' has type {got}, expected {f.type}"
                )
        elif _kind(got) != _kind(f.type):
            raise DatasetError(
                f"{path}: column '{f.name}' has type {got}, expected a {_kind(f.type)} "
                f"column ({f.type})"
            )


class Footers:
    """The parsed Parquet footers of one dataset's files, each read once.

    A footer is what every check and pass of an analysis needs first (schema, key-value metadata,
    row counts, row-group statistics), and with a large metadata value it costs seconds to read
    and parse; so a `Dataset` keeps the ones it has read, keyed by path, and hands them on
    (`pyarrow.parquet.ParquetFile(path, metadata=...)`). An entry is trusted only while the
    file's size and modification time are those it was read at, so a file rewritten meanwhile
    is read again; the cache lives as long as the `Dataset`, never across commands.
    """

    def __init__(self) -> None:
        self._entries: dict[Path, tuple[tuple[int, int], pq.FileMetaData]] = {}

    def metadata(self, path: Path) -> pq.FileMetaData:
        """The footer of ``path``; DatasetError in one line if it is not a readable Parquet
        file."""
        try:
            st = path.stat()
            stamp = (st.st_size, st.st_mtime_ns)
            hit = self._entries.get(path)
            if hit is not None and hit[0] == stamp:
                return hit[1]
            md = pq.read_metadata(path)
        except (pa.ArrowInvalid, OSError) as err:
            first = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise DatasetError(f"{path}: not a readable Parquet file ({first})") from None
        self._entries[path] = (stamp, md)
        return md

    def num_rows(self, path: Path) -> int:
        return int(self.metadata(path).num_rows)

    def parquet_file(self, path: Path) -> pq.ParquetFile:
        """``path`` opened for reading row groups, on the footer already read."""
        return pq.ParquetFile(path, metadata=self.metadata(path))


def read_footer(path: Path, table: str, footers: Footers
                 ) -> tuple[dict[str, Any], list[str], pq.FileMetaData]:
    """Check one Parquet file's footer against the contract; return its drumrheo metadata, its
    column names and the footer."""
    md = footers.metadata(path)
    try:
        schema = md.schema.to_arrow_schema()
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise DatasetError(f"{path}: not a readable Parquet file ({first})") from None
    raw = (schema.metadata or {}).get(METADATA_KEY.encode())
    if raw is None:
        raise DatasetError(
            f"{path}: foreign Parquet file (no '{METADATA_KEY}' key-value metadata)"
        )
    try:
        meta = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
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
    _check_columns(path, table, schema)
    return meta, list(schema.names), md


def _column_extremes(md: pq.FileMetaData, g: int, index: dict[str, int], name: str
                     ) -> tuple[float, float] | None:
    """(min, max) of column ``name`` in row group ``g`` from the footer's statistics; None when
    the writer left them out."""
    k = index.get(name)
    if k is None:
        return None
    stats = md.row_group(g).column(k).statistics
    if stats is None or not stats.has_min_max:
        return None
    try:
        return float(stats.min), float(stats.max)
    except (TypeError, ValueError):
        return None


def check_inside(path: Path, md: pq.FileMetaData, meta: dict[str, Any]) -> None:
    """Grain centres inside the drum, from the row groups' min/max of x and y in the footer
    (free: no row is read). A centre may lie beyond the wall by up to the largest grain radius
    (a grain overlapping the wall, a bed pressed into it) before it is an error: further out,
    the positions are in other units than the metadata's (mm against m) or not centred on the
    drum, and every field would be wrong. Only |x| and |y| separately are checked (what the
    statistics hold), so a centre out along a diagonal passes up to √2 times the limit from the
    centre; a row group without statistics is not checked here. A grain radius of the drum's
    or more is an error too (radii in mm), and would otherwise widen the tolerance."""
    try:
        radius = float(meta["drum_radius"])
    except (KeyError, TypeError, ValueError):
        return
    if not math.isfinite(radius) or radius < 0:
        return  # not a drum radius: reported where the metadata are validated
    index = {name: k for k, name in enumerate(md.schema.names)}
    groups = range(md.num_row_groups)
    radii = [e[1] for g in groups if (e := _column_extremes(md, g, index, "radius"))]
    try:
        d = float(meta.get("mean_diameter") or 0.0)
    except (TypeError, ValueError):
        d = 0.0
    tol = max(radii) if radii else 0.5 * d if math.isfinite(d) and d > 0 else 0.0
    limit = radius + tol
    first_row = 0
    for g in groups:
        rows = md.row_group(g).num_rows
        frames = _column_extremes(md, g, index, "frame")
        where = (f"{path}: row group {g} ("
                 + (f"frames {frames[0]:.0f}-{frames[1]:.0f}, " if frames else "")
                 + f"rows {first_row}-{first_row + rows - 1})")
        big = _column_extremes(md, g, index, "radius")
        if big is not None and not big[1] < radius:
            raise DatasetError(
                f"{where}: a grain of radius {big[1]:.6g} m, allowed < drum_radius "
                f"{radius:.6g} m (radii in m, as the metadata's lengths)")
        for name in ("x", "y"):
            ext = _column_extremes(md, g, index, name)
            if ext is None:
                continue
            far = ext[0] if abs(ext[0]) >= abs(ext[1]) else ext[1]
            if not abs(far) <= limit:
                raise DatasetError(
                    f"{where}: a grain centre at {name} = {far:.6g} m, allowed |{name}| <= "
                    f"{limit:.6g} m "
                    f"(drum_radius {radius:.6g} m + the largest grain radius {tol:.6g} m; "
                    "positions in m from the drum centre)")
        first_row += rows
