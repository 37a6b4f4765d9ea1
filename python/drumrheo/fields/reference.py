"""The reference kernel: both passes as polars expressions streamed over the Parquet files.

Same sums as the compiled kernel (`drumrheo.fields.native`) to the round-off of the summation
order (tests/test_field_kernels.py); about 4× slower (benchmarks/README.md).

Where the time goes (CPU per grain-row, benchmarks/analysis.py): decoding the nine columns
(zstd and byte-stream-split dominate), the overlap expressions (four acos are a small part of it:
polars pays per elementwise pass, so the formulas are written for few passes), the group_by per
summed column, and the surface pass (it decodes x, y, radius once more: the field pass needs its
angle). Hence: the field pass sums lab-frame components with weight r² and projects them onto e_x,
e_z per *cell* afterwards (linear, so the same sums to round-off) instead of per row; cells are
grouped on one Int64 key, which polars hashes ~2× faster than three key columns; one query per
run keeps the group tables small enough for the cache.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import polars as pl

from drumrheo.data.dataset import Dataset, scan_run
from drumrheo.data.paths import run_of_part
from drumrheo.fields.sums import OVERLAP_COLUMNS, SpeedInfo


def collect(lf: pl.LazyFrame) -> pl.DataFrame:
    # the streaming engine processes the files in morsels: memory ∝ groups, not rows
    return lf.collect(engine="streaming")


def collect_all(lfs: Sequence[pl.LazyFrame]) -> list[pl.DataFrame]:
    return pl.collect_all(list(lfs), engine="streaming")



# --- exact disk–cell overlap -----------------------------------------------------------------


def segment_area(h: pl.Expr, r: pl.Expr) -> pl.Expr:
    """Area of the disk of radius r beyond a line at distance h ≥ 0 from its centre."""
    hc = h.clip(0.0, None)
    u = (hc / r).clip(-1.0, 1.0)
    seg = r * r * u.arccos() - hc * (r * r - hc * hc).clip(0.0, None).sqrt()
    return pl.when(hc < r).then(seg).otherwise(0.0)


def corner_area(a: pl.Expr, b: pl.Expr, seg_a: pl.Expr, seg_b: pl.Expr, r: pl.Expr) -> pl.Expr:
    """Area of the disk beyond two perpendicular edges at distances a, b ≥ 0 (a corner)."""
    k = 0.5 * (seg_a + seg_b) + a * b - (math.pi / 4.0) * r * r
    return pl.when(a * a + b * b < r * r).then(k.clip(0.0, None)).otherwise(0.0)


def add_overlap_primitives(rows: pl.LazyFrame, cell: float) -> pl.LazyFrame:
    """Add ix, iz, the centre-binned area and the eight overlap primitives (segments l, r, d, u;
    corners ld, lu, rd, ru; all in d²) to rows holding x_d, z_d, r_d."""
    xd, zd, rd = pl.col("x_d"), pl.col("z_d"), pl.col("r_d")
    ixf = (xd / cell + 0.5).floor()
    izf = (zd / cell + 0.5).floor()
    rows = rows.with_columns(
        ixf.cast(pl.Int32).alias("ix"),
        izf.cast(pl.Int32).alias("iz"),
        (rd * rd * math.pi).alias("area"),
    )
    return _overlap_columns(rows, cell, ixf, izf)


# --- pass 1: the free surface -----------------------------------------------------------------


def surface_pass(ds: Dataset, info: SpeedInfo) -> tuple[pl.DataFrame, pl.DataFrame]:
    """(frames per run, lab grid of side d: grain area, first moments and largest radius per
    cell). The lab grid is grouped on one Int64 key (jx·2³² + jy + 2³¹, exact for any Int32
    pair), which polars hashes much faster than two key columns, and carries the radius maximum
    so that the radius column is decoded once."""
    d = info.mean_diameter
    lf = ds.scan("grains", info.rpm)
    assert lf is not None
    r = pl.col("radius").cast(pl.Float64)
    per_run = lf.group_by("run").agg(pl.col("frame").n_unique().alias("frames"))
    jx = (pl.col("x") / d + 0.5).floor().cast(pl.Int32).cast(pl.Int64)
    jy = (pl.col("y") / d + 0.5).floor().cast(pl.Int32).cast(pl.Int64)
    lab_grid = (
        lf.select(
            (jx * (1 << 32) + (jy + (1 << 31))).alias("key"),
            (r * r).alias("r2"),
            pl.col("x"),
            pl.col("y"),
            pl.col("radius"),
        )
        .group_by("key")
        .agg(
            pl.col("r2").sum().alias("r2"),
            (pl.col("r2") * pl.col("x")).sum().alias("ax"),
            (pl.col("r2") * pl.col("y")).sum().alias("ay"),
            pl.col("radius").max().cast(pl.Float64).alias("r_max"),
        )
    )
    frames, grid = collect_all([per_run, lab_grid])
    key = pl.col("key")
    grid = grid.select(
        (key // (1 << 32)).cast(pl.Int32).alias("jx"),
        (key % (1 << 32) - (1 << 31)).cast(pl.Int32).alias("jy"),
        (pl.col("r2") * (math.pi / (d * d))).alias("area_d2"),
        "ax",
        "ay",
        (pl.col("r_max") / d).alias("r_max_d"),
    )
    return frames, grid


# --- pass 2: the field sums -------------------------------------------------------------------


# A single Int64 group key (run, ix, iz) is about twice as fast in the polars group_by as three
# key columns (which it row-encodes); ix, iz must then fit in ±2^20 cells and run in [0, 2^20).
KEY_HALF = 1 << 20
KEY_BITS = 21


def _single_key_ok(info: SpeedInfo, cell: float) -> bool:
    if not math.isfinite(info.extent_d) or not info.runs:
        return False
    reach = math.sqrt(2.0) * info.extent_d / cell + 2.0  # |ix|, |iz| after any rotation
    return reach < KEY_HALF - 1 and min(info.runs) >= 0 and max(info.runs) < KEY_HALF


def _overlap_columns(rows: pl.LazyFrame, cell: float, ixf: pl.Expr, izf: pl.Expr
                     ) -> pl.LazyFrame:
    """The eight overlap primitives (d²) of rows holding x_d, z_d, r_d, with ixf, izf the
    (float) cell indices. Written for few elementwise passes (each costs ~3 ns a row): with
    u = clip(h/r, 0, 1), seg = r² g(u), g(u) = acos u − u √(1 − u²), which vanishes by itself for
    h ≥ r (u = 1); the corner is K = r² [½(g_a + g_b) + u_a u_b − π/4] where u_a² + u_b² < 1."""
    xd, zd, rd = pl.col("x_d"), pl.col("z_d"), pl.col("r_d")
    rows = rows.with_columns(
        (xd - (ixf - 0.5) * cell).alias("_h_l"),
        ((ixf + 0.5) * cell - xd).alias("_h_r"),
        (zd - (izf - 0.5) * cell).alias("_h_d"),
        ((izf + 0.5) * cell - zd).alias("_h_u"),
        (rd * rd).alias("_r2d"),
    )
    rows = rows.with_columns((pl.col(f"_h_{s}") / rd).clip(0.0, 1.0).alias(f"_u_{s}")
                             for s in "lrdu")
    rows = rows.with_columns((pl.col(f"_u_{s}") * pl.col(f"_u_{s}")).alias(f"_uu_{s}")
                             for s in "lrdu")
    rows = rows.with_columns(
        (pl.col(f"_u_{s}").arccos() - pl.col(f"_u_{s}") * (1.0 - pl.col(f"_uu_{s}")).sqrt())
        .alias(f"_g_{s}")
        for s in "lrdu"
    )
    r2d = pl.col("_r2d")
    return rows.with_columns(
        *[(r2d * pl.col(f"_g_{s}")).alias(f"seg_{s}") for s in "lrdu"],
        *[
            pl.when(pl.col(f"_uu_{a}") + pl.col(f"_uu_{b}") < 1.0)
            .then(r2d * (0.5 * (pl.col(f"_g_{a}") + pl.col(f"_g_{b}"))
                         + (pl.col(f"_u_{a}") * pl.col(f"_u_{b}") - math.pi / 4.0)))
            .otherwise(0.0)
            .alias(f"k_{a}{b}")
            for a, b in ("ld", "lu", "rd", "ru")
        ],
    )


def field_sums_query(lf: pl.LazyFrame, info: SpeedInfo, cell: float, *, exact: bool = True
                     ) -> pl.LazyFrame:
    """The lazy per-(run, cell) *raw* sums of one speed (all expressions, no Python per row);
    :func:`drumrheo.fields.accumulate.sums_from_raw` turns its collected result into SUM_COLUMNS.

    ``exact=False`` skips the overlap primitives (ν by centre binning), which costs most of the
    row work.
    """
    e_x, e_z = info.basis()
    d = info.mean_diameter
    om = info.omega
    r = pl.col("radius").cast(pl.Float64)
    x, y, vx, vy = pl.col("x"), pl.col("y"), pl.col("vx"), pl.col("vy")
    rows = lf.select(
        pl.col("run"),
        ((x * float(e_x[0]) + y * float(e_x[1])) / d).alias("x_d"),
        ((x * float(e_z[0]) + y * float(e_z[1])) / d).alias("z_d"),
        (r / d).alias("r_d"),
        (r * r).alias("r2"),
        # drum frame: v − Ω ẑ × x = (vx + Ω y, vy − Ω x)
        (vx + om * y).alias("wx"),
        (vy - om * x).alias("wy"),
        vx, vy, pl.col("sxx"), pl.col("sxy"), pl.col("syx"), pl.col("syy"),
    )
    ixf = (pl.col("x_d") / cell + 0.5).floor()
    izf = (pl.col("z_d") / cell + 0.5).floor()
    if _single_key_ok(info, cell):
        half = float(KEY_HALF)
        cell_key = ((ixf + half) * float(1 << KEY_BITS) + (izf + half)).cast(pl.Int64)
        keys: list[str] = ["key"]
        rows = rows.with_columns(
            (pl.col("run").cast(pl.Int64) * (1 << (2 * KEY_BITS)) + cell_key).alias("key"))
    else:
        keys = ["run", "ix", "iz"]
        rows = rows.with_columns(ixf.cast(pl.Int32).alias("ix"), izf.cast(pl.Int32).alias("iz"))
    if exact:
        rows = _overlap_columns(rows, cell, ixf, izf)
    r2, wx, wy = pl.col("r2"), pl.col("wx"), pl.col("wy")
    rows = rows.with_columns((r2 * wx).alias("r2_wx"), (r2 * wy).alias("r2_wy"))
    return rows.group_by(*keys).agg(
        pl.len().alias("n"),
        r2.sum().alias("r2"),
        pl.col("r2_wx").sum(),
        pl.col("r2_wy").sum(),
        (r2 * vx).sum().alias("r2_vx"),
        (r2 * vy).sum().alias("r2_vy"),
        (pl.col("r2_wx") * wx).sum().alias("r2_wx_wx"),
        (pl.col("r2_wx") * wy).sum().alias("r2_wx_wy"),
        (pl.col("r2_wy") * wy).sum().alias("r2_wy_wy"),
        *[pl.col(c).sum() for c in ("sxx", "sxy", "syx", "syy")],
        *[pl.col(c).sum() for c in (OVERLAP_COLUMNS if exact else ())],
    )


def field_sums(files: Sequence[Path], info: SpeedInfo, cell: float, exact: bool) -> pl.DataFrame:
    """The raw sums of :func:`field_sums_query` over the files of one speed, collected.

    One streamed query per run: the group_by's tables then hold one run's cells (~1.5k for the
    paper drum instead of 20 × that), which keeps them in cache; memory still grows with cells
    only."""
    raws = []
    for run in info.runs:
        mine = [f for f in files if run_of_part(f) == run]
        if not mine:
            continue
        lf = scan_run(mine, info.rpm, run)
        raws.append(collect(field_sums_query(lf, info, cell, exact=exact)))
    return pl.concat(raws)
