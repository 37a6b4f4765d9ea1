"""The results directory of `drumrheo analyze` (docs/dataset.md, "Analysis outputs"): its files,
written and loaded back.

```
RESULTS/fields.parquet     one row per speed × cell, `drumrheo` metadata (GrainScaleFields.write)
RESULTS/profiles.parquet   the x = 0 column of cells
RESULTS/fits.json          one entry per speed (keys "6", "2.5", …)
RESULTS/fields_cg.parquet  kernel coarse-grained fields (`drumrheo analyze --cg`), same columns
RESULTS/profiles_cg.parquet  x = 0 profiles of the scale-independence study (with --cg)
RESULTS/summary.json       dataset info, config, fields metadata, timings
RESULTS/figures/*.png      figures 1–8, and the tables behind them (CSV)
RESULTS/report.html        one self-contained file
```
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq

from drumrheo.data.schemas import METADATA_KEY
from drumrheo.errors import DatasetError

FIELDS_FILE = "fields.parquet"
PROFILES_FILE = "profiles.parquet"
FITS_FILE = "fits.json"
FIELDS_CG_FILE = "fields_cg.parquet"
PROFILES_CG_FILE = "profiles_cg.parquet"
SUMMARY_FILE = "summary.json"
FIGURES_DIR = "figures"
REPORT_FILE = "report.html"


def json_safe(obj: Any) -> Any:
    """A JSON-safe copy: NaN/inf → None, keys as strings."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: Path, obj: Any) -> Path:
    """``obj`` as indented JSON (NaN/inf as null)."""
    path.write_text(json.dumps(json_safe(obj), indent=1))
    return path


@dataclass
class Results:
    """What `drumrheo analyze` wrote, loaded back."""

    root: Path
    fields: pl.DataFrame
    profiles: pl.DataFrame
    fits: dict[str, Any]
    meta: dict[str, Any]
    summary: dict[str, Any]

    @property
    def speeds(self) -> list[float]:
        return sorted(set(self.fields["rpm"].to_list()))

    @property
    def convention(self) -> str:
        return str(self.meta.get("strain_rate_convention", "study"))


def load_results(results_dir: str | Path) -> Results:
    root = Path(results_dir)
    needed = [FIELDS_FILE, PROFILES_FILE, FITS_FILE]
    missing = [n for n in needed if not (root / n).exists()]
    if missing:
        raise DatasetError(f"{root}: not an analysis results directory (missing "
                           f"{', '.join(missing)}; run `drumrheo analyze` first)")
    raw = pq.read_schema(root / FIELDS_FILE).metadata or {}
    meta = json.loads(raw.get(METADATA_KEY.encode(), b"{}"))
    summary_path = root / SUMMARY_FILE
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return Results(root, pl.read_parquet(root / FIELDS_FILE),
                   pl.read_parquet(root / PROFILES_FILE),
                   json.loads((root / FITS_FILE).read_text()), meta, summary)


