"""`grain_scale_fields`: the entry point of the analysis' fields (docs/physics.md §4).

Sums (`drumrheo.fields.accumulate`), then the fields on the grid (`drumrheo.fields.tensors`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import rpm_label
from drumrheo.data.schemas import METADATA_KEY
from drumrheo.errors import ConfigError
from drumrheo.fields.accumulate import accumulate
from drumrheo.fields.lagrangian import LAGRANGIAN_COLUMNS, join_fields, lagrangian_fields
from drumrheo.fields.sums import CellSums
from drumrheo.fields.tensors import CONVENTION_FACTOR, FIELD_COLUMNS, fields_table

#: The columns of fields.parquet (docs/dataset.md): the Eulerian fields, then the Lagrangian ones.
FIELDS_PARQUET_COLUMNS = (*FIELD_COLUMNS, *LAGRANGIAN_COLUMNS)


@dataclass
class GrainScaleFields:
    """The fields of every speed (``fields``: one row per speed × cell, docs/dataset.md columns)
    and the per-run sums they were derived from (``sums``)."""

    fields: pl.DataFrame
    sums: CellSums
    convention: str
    nu_min: float
    min_samples: int
    # what the Lagrangian pass did (`drumrheo.fields.lagrangian`); its timing goes to summary.json
    lagrangian: dict[str, Any] | None = None

    def metadata(self) -> dict[str, Any]:
        return {
            "schema": "drumrheo.fields/1",
            "surface_angle_deg": {
                rpm_label(r): s.surface_angle_deg for r, s in self.sums.speeds.items()
            },
            "cell_d": self.sums.cell,
            "nu_binning": self.sums.extras.get("nu_binning", "exact"),
            "strain_rate_convention": self.convention,
            "nu_min": self.nu_min,
            "min_samples": self.min_samples,
            "source": self.sums.source,
            "rows": self.sums.rows,
            "speeds": {rpm_label(r): s.to_json() for r, s in self.sums.speeds.items()},
            "lagrangian": {k: v for k, v in (self.lagrangian or {}).items()
                           if k not in ("seconds", "rows_per_s")} or None,
        }

    def write(self, path: str | Path) -> Path:
        table = self.fields.to_arrow()
        meta = dict(table.schema.metadata or {})
        meta[METADATA_KEY.encode()] = json.dumps(self.metadata()).encode()
        path = Path(path)
        pq.write_table(table.replace_schema_metadata(meta), path)
        return path


def grain_scale_fields(
    dataset: str | Path | Dataset,
    cell: float = 1.0,
    *,
    strain_rate_convention: str = "study",
    nu_min: float = 0.1,
    min_samples: int = 1,
    surface_angle_deg: float | dict[float, float] | None = None,
    nu_binning: str = "exact",
    progress: Callable[[str], None] | None = None,
    kernel: str = "native",
    threads: int = 0,
    lagrangian: bool = True,
    speeds: Sequence[float] | None = None,
) -> GrainScaleFields:
    """Grain-scale Eulerian fields of every speed of a dataset (docs/physics.md §4).

    ``cell`` is the cell side in mean diameters; ``strain_rate_convention`` is ``"study"``
    (γ̇ = ½(∇u + ∇uᵀ), |γ̇ᵈ| = |du_x/dz|/2 in simple shear) or ``"jop"`` (no ½); cells with
    ν < ``nu_min`` or fewer than ``min_samples`` grain centres are masked for gradients.
    ``kernel`` does the row-level work: ``"native"`` (compiled, rust/fields/src/field_sums;
    ``threads``
    threads, 0 = all cores) or ``"polars"`` (the reference expressions); see :func:`accumulate`.
    ``speeds`` restricts the fields to these speeds of the dataset (default: all).
    ``lagrangian`` adds the columns of the Lagrangian pass (`drumrheo.fields.lagrangian`, its
    compiled kernel whatever ``kernel``, on ``threads`` threads); without it they are NaN.
    """
    if strain_rate_convention not in CONVENTION_FACTOR:
        raise ConfigError(
            f"strain_rate_convention = {strain_rate_convention!r}: allowed 'study' or 'jop'"
        )
    dataset = open_dataset(dataset)  # once: both passes reuse its footers
    sums = accumulate(dataset, cell, surface_angle_deg=surface_angle_deg, nu_binning=nu_binning,
                      progress=progress, kernel=kernel, threads=threads, speeds=speeds)
    table = fields_table(sums, convention=strain_rate_convention, nu_min=nu_min,
                         min_samples=min_samples)
    meta = None
    if lagrangian:
        if progress is not None:
            progress("Lagrangian deformation")
        lagr, meta = lagrangian_fields(dataset, sums.speeds, cell,
                                       convention=strain_rate_convention, threads=threads)
        table = join_fields(table, lagr)
    else:
        table = table.with_columns(pl.lit(float("nan")).alias(c) for c in LAGRANGIAN_COLUMNS)
    return GrainScaleFields(table.select(FIELDS_PARQUET_COLUMNS), sums, strain_rate_convention,
                            nu_min, min_samples, meta)
