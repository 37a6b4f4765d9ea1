"""The compiled kernel (rust/fields/src/field_sums.rs through `drumrheo._core`): both passes over
the files.

It reads the Parquet files itself (the parquet crate's column readers, projected columns, one work
item per row group, partial sums merged in a fixed order, so its result does not depend on the
number of threads) and returns the same tables as `drumrheo.fields.reference`. This is the only
module of the analysis that touches `drumrheo._core`, and only its field kernel and its
Lagrangian pass (rust/fields/src/lagrangian, for `drumrheo.fields.lagrangian`), never the
engine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.footers import Footers
from drumrheo.data.paths import run_of_part
from drumrheo.data.recode import kernel_readable
from drumrheo.fields.sums import OVERLAP_COLUMNS, RAW_COLUMNS, SpeedInfo


def surface_pass(ds: Dataset, info: SpeedInfo, threads: int
                 ) -> tuple[pl.DataFrame, pl.DataFrame]:
    """`drumrheo.fields.reference.surface_pass` by the compiled kernel, same tables."""
    from drumrheo import _core

    files = ds.files("grains", info.rpm)
    d = info.mean_diameter
    with kernel_readable(files, ds.footers) as readable:
        out = _core.surface_sums([str(f) for f in readable], [run_of_part(f) for f in files],
                                 d, threads=threads)
    info.timing["surface"] = out["timing"]
    frames = pl.DataFrame({"run": out["frames_run"], "frames": out["frames"]},
                          schema={"run": pl.Int64, "frames": pl.UInt32})
    grid = pl.DataFrame({
        "jx": out["jx"],
        "jy": out["jy"],
        "area_d2": out["r2"] * (math.pi / (d * d)),
        "ax": out["ax"],
        "ay": out["ay"],
        "r_max_d": out["r_max"] / d,
    })
    return frames, grid



def field_sums(files: Sequence[Path], info: SpeedInfo, cell: float, exact: bool,
               threads: int, footers: Footers | None = None) -> pl.DataFrame:
    """`drumrheo.fields.reference.field_sums` by the compiled kernel: columns run, ix, iz, then
    the raw sums, sorted by run, ix, iz."""
    from drumrheo import _core

    e_x, e_z = info.basis()
    with kernel_readable(files, footers) as readable:
        out = _core.field_sums(
            [str(f) for f in readable], [run_of_part(f) for f in files], info.mean_diameter,
            info.omega, (float(e_x[0]), float(e_x[1])), (float(e_z[0]), float(e_z[1])), cell,
            exact=exact, threads=threads,
        )
    info.timing["fields"] = out["timing"]
    raw = pl.DataFrame({k: out[k] for k in ("run", "ix", "iz", *RAW_COLUMNS, *OVERLAP_COLUMNS)})
    return raw.with_columns(pl.col("n").cast(pl.UInt32))


def affine_fits(p0: np.ndarray, p1: np.ndarray, cutoff: float, min_neighbours: int,
                threads: int) -> dict[str, np.ndarray]:
    """The compiled per-grain affine fits of one frame pair (`lagrangian.affine_step`)."""
    from drumrheo import _core

    return _core.affine_fits(np.ascontiguousarray(p0, dtype=np.float64),
                             np.ascontiguousarray(p1, dtype=np.float64), float(cutoff),
                             min_neighbours, threads)


def lagrangian_sums(runs: Sequence[int], files: Sequence[Sequence[Path]], windows: Sequence[int],
                    info: SpeedInfo, cell: float, half: int, factor: float, cutoff: float,
                    min_neighbours: int, threads: int, footers: Footers | None = None
                    ) -> dict[str, np.ndarray]:
    """The compiled Lagrangian pass over runs of one speed (`lagrangian.lagrangian_fields`):
    per-cell sums of every run, and the grain-rows read per run."""
    from drumrheo import _core

    e_x, e_z = info.basis()
    flat = [f for fs in files for f in fs]
    with kernel_readable(flat, footers) as readable:
        copies = dict(zip(flat, readable, strict=True))
        return _core.lagrangian_sums(
            list(runs), [[str(copies[f]) for f in fs] for fs in files], list(windows),
            info.mean_diameter, (float(e_x[0]), float(e_x[1])), (float(e_z[0]), float(e_z[1])),
            cell, half, factor, cutoff, min_neighbours, threads)
