"""The schema of a dataset (docs/dataset.md): one table of every column of the three tables.

This is the one place that spells the columns and their Arrow types; the pyarrow schemas, the
checks of `drumrheo.data.dataset` and the writers of `drumrheo.data.synthetic` are derived from
it. The Rust recorder (rust/run/src/records/schema.rs) writes the same columns;
tests/test_records.py checks that what it writes matches `SCHEMAS`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import polars as pl
import pyarrow as pa

SCHEMA_VERSION = 1
#: Key of the key-value metadata entry every Parquet file of a dataset carries (a JSON object).
METADATA_KEY = "drumrheo"
TABLES = ("grains", "contacts", "stats")

#: (table, column, Arrow type, meaning). SI units, lab frame (origin at the drum centre, x
#: horizontal, y up), per unit thickness in 2D.
COLUMNS: tuple[tuple[str, str, pa.DataType, str], ...] = (
    ("grains", "frame", pa.uint32(), "snapshot index within the recorded rotation"),
    ("grains", "t", pa.float64(), "simulated time, s"),
    ("grains", "grain", pa.uint32(), "grain id, stable over a run"),
    ("grains", "radius", pa.float32(), "m"),
    ("grains", "x", pa.float64(), "centre position, m"),
    ("grains", "y", pa.float64(), "centre position, m"),
    ("grains", "vx", pa.float64(), "velocity at the end of the step, m/s"),
    ("grains", "vy", pa.float64(), "velocity at the end of the step, m/s"),
    ("grains", "omega", pa.float64(), "angular velocity, rad/s, counter-clockwise positive"),
    ("grains", "sxx", pa.float64(), "Σ over contacts of ℓ_x f_x, N"),
    ("grains", "sxy", pa.float64(), "Σ over contacts of ℓ_x f_y, N"),
    ("grains", "syx", pa.float64(), "Σ over contacts of ℓ_y f_x, N"),
    ("grains", "syy", pa.float64(), "Σ over contacts of ℓ_y f_y, N"),
    ("grains", "n_contacts", pa.uint16(), "contacts carrying a non-zero impulse"),
    ("contacts", "frame", pa.uint32(), "snapshot index"),
    ("contacts", "i", pa.int32(), "grain id"),
    ("contacts", "j", pa.int32(), "grain id, -1 = drum wall"),
    ("contacts", "cx", pa.float64(), "contact point, m"),
    ("contacts", "cy", pa.float64(), "contact point, m"),
    ("contacts", "nx", pa.float64(), "unit normal"),
    ("contacts", "ny", pa.float64(), "unit normal"),
    ("contacts", "gap", pa.float64(), "m"),
    ("contacts", "rn", pa.float64(), "normal force, N"),
    ("contacts", "rt", pa.float64(), "tangential force, N"),
    ("contacts", "status", pa.uint8(), "0 open, 1 stick, 2 slip"),
    ("stats", "frame", pa.int32(), "snapshot index, -1 outside the recorded rotation"),
    ("stats", "step", pa.uint64(), "step index"),
    ("stats", "t", pa.float64(), "simulated time, s"),
    ("stats", "phase", pa.utf8(), '"settling" | "transient" | "recording"'),
    ("stats", "kinetic_energy", pa.float64(), "J per m"),
    ("stats", "active_contacts", pa.uint32(), "contacts carrying an impulse"),
    ("stats", "candidate_contacts", pa.uint32(), "contacts of the broad phase"),
    ("stats", "sweeps_mean", pa.float64(), "solver sweeps, mean since the last row"),
    ("stats", "sweeps_max", pa.uint32(), "solver sweeps, max since the last row"),
    ("stats", "unconverged_steps", pa.uint32(), "since the last row"),
    ("stats", "max_overlap_d", pa.float64(), "largest overlap, in mean diameters"),
    ("stats", "wall_torque", pa.float64(), "N·m per m, drum on grains about the centre, CCW +"),
    ("stats", "wall_power", pa.float64(), "W per m"),
    ("stats", "surface_angle_deg", pa.float64(), "free-surface angle, degrees"),
)

#: Types accepted besides the canonical one (docs/dataset.md allows i64 contact indices).
ALTERNATIVE_TYPES: dict[tuple[str, str], tuple[pa.DataType, ...]] = {
    ("contacts", "i"): (pa.int64(),),
    ("contacts", "j"): (pa.int64(),),
}


def _schema(table: str) -> pa.Schema:
    return pa.schema([(name, dtype) for t, name, dtype, _ in COLUMNS if t == table])


GRAINS_SCHEMA = _schema("grains")
CONTACTS_SCHEMA = _schema("contacts")
STATS_SCHEMA = _schema("stats")
SCHEMAS: dict[str, pa.Schema] = {
    "grains": GRAINS_SCHEMA,
    "contacts": CONTACTS_SCHEMA,
    "stats": STATS_SCHEMA,
}

#: Columns of ``grains`` the analysis reads (docs/dataset.md, "Minimal contract"): a grains file
#: without one of them is refused; the other columns of GRAINS_SCHEMA are optional there, but when
#: present they must have their type. In ``contacts`` and ``stats`` every column is optional.
REQUIRED_COLUMNS: dict[str, tuple[str, ...]] = {
    "grains": ("frame", "radius", "x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy"),
    "contacts": (),
    "stats": (),
}
#: Tables that must hold exactly the types of SCHEMAS (the compiled field kernel reads them
#: as they are); in the other tables a column of another numeric type is cast when scanned.
EXACT_TYPES = ("grains",)

#: Keys every file's ``drumrheo`` metadata must hold (the analysis needs nothing else).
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

#: Types of the hive partition columns as polars reads them back.
HIVE_SCHEMA = {"rpm": pl.Float64, "run": pl.Int64}


#: Grains columns stored PLAIN and uncompressed (the analysis kernel decodes them on every pass,
#: and a copy is the cheapest decode), the rest zstd level 1 (radius repeats every frame).
GRAINS_UNCOMPRESSED = ("x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy")
#: Grains columns dictionary-encoded: few distinct values per row group.
GRAINS_DICTIONARY = ("frame", "t", "n_contacts")


def grains_parquet_options(columns: Iterable[str]) -> dict[str, Any]:
    """pyarrow ``write_table`` options that store a grains table the way the recorder does
    (rust/run/src/records/options.rs, which says why), for the grains files written from Python
    (imports, synthetic datasets); tests/test_records.py checks a recorded file against them."""
    columns = list(columns)
    codec = {c: "none" if c in GRAINS_UNCOMPRESSED else "zstd" for c in columns}
    encoding = {c: "PLAIN" for c in columns if c in (*GRAINS_UNCOMPRESSED, "radius")}
    if "grain" in columns:
        encoding["grain"] = "DELTA_BINARY_PACKED"
    return {
        "compression": codec,
        "compression_level": {c: 1 for c, v in codec.items() if v == "zstd"},
        "use_dictionary": [c for c in columns if c in GRAINS_DICTIONARY],
        "column_encoding": encoding,
        "write_statistics": True,
    }
