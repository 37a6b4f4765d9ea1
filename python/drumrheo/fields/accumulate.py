"""`accumulate`: the grains of every complete run streamed into per-(rpm, run, cell) sums.

Two passes per speed, each by one of two kernels (``kernel="native"``, the compiled default, or
``"polars"``, the reference; `drumrheo.fields.native`, `drumrheo.fields.reference`), streaming
over the Parquet files row group by row group, so memory grows with cells × runs, never rows:

1. *surface pass* (`drumrheo.fields.surface`): the free surface that defines the analysis frame;
2. *field pass*: rotation into the analysis frame (e_x down the mean surface, e_z out of the bed,
   lengths in d), drum-frame velocity v − Ω ẑ × x, cell assignment, exact disk–cell overlap areas,
   and sums of mass, momentum, momentum flux and contact moment per (run, cell).

The kernels sum lab-frame components with weight r²; `sums_from_raw` projects them onto e_x, e_z
and applies the factors ρπ and π r²/d² per cell (linear, so the same sums to round-off).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import polars as pl

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import rpm_label
from drumrheo.errors import ConfigError
from drumrheo.fields import native, reference
from drumrheo.fields.reference import KEY_BITS, KEY_HALF
from drumrheo.fields.sums import OVERLAP_COLUMNS, RAW_COLUMNS, SUM_COLUMNS, CellSums, SpeedInfo
from drumrheo.fields.surface import check_kernel, measure_surface, speed_info


def sums_from_raw(raw: pl.DataFrame, info: SpeedInfo, exact: bool) -> pl.DataFrame:
    """SUM_COLUMNS per (run, ix, iz) from the raw sums of either kernel (one row per cell:
    projections on e_x, e_z, the factor ρπ of the mass, π r²/d² of the area)."""
    if "key" in raw.columns:
        half, bits = KEY_HALF, KEY_BITS
        key = pl.col("key")
        raw = raw.with_columns(
            (key // (1 << (2 * bits))).alias("run"),
            ((key // (1 << bits)) % (1 << bits) - half).cast(pl.Int32).alias("ix"),
            (key % (1 << bits) - half).cast(pl.Int32).alias("iz"),
        )
    e_x, e_z = info.basis()
    (ax, ay), (bx, by) = (float(v) for v in e_x), (float(v) for v in e_z)
    rho_pi = info.density * math.pi
    c = {k: pl.col(k) for k in RAW_COLUMNS}

    def vec(u: tuple[float, float], px: str, py: str) -> pl.Expr:
        return rho_pi * (u[0] * c[px] + u[1] * c[py])

    def flux(u: tuple[float, float], v: tuple[float, float]) -> pl.Expr:
        return rho_pi * (u[0] * v[0] * c["r2_wx_wx"] + (u[0] * v[1] + u[1] * v[0]) * c["r2_wx_wy"]
                         + u[1] * v[1] * c["r2_wy_wy"])

    def moment(u: tuple[float, float], v: tuple[float, float]) -> pl.Expr:
        return (u[0] * (c["sxx"] * v[0] + c["sxy"] * v[1])
                + u[1] * (c["syx"] * v[0] + c["syy"] * v[1]))

    ex, ez = (ax, ay), (bx, by)
    d = info.mean_diameter
    out = raw.select(
        "run", "ix", "iz",
        c["n"],
        (rho_pi * c["r2"]).alias("m"),
        vec(ex, "r2_wx", "r2_wy").alias("m_ux"),
        vec(ez, "r2_wx", "r2_wy").alias("m_uz"),
        vec(ex, "r2_vx", "r2_vy").alias("m_ux_lab"),
        vec(ez, "r2_vx", "r2_vy").alias("m_uz_lab"),
        flux(ex, ex).alias("m_ux_ux"),
        flux(ex, ez).alias("m_ux_uz"),
        flux(ez, ez).alias("m_uz_uz"),
        moment(ex, ex).alias("s_xx"),
        moment(ex, ez).alias("s_xz"),
        moment(ez, ex).alias("s_zx"),
        moment(ez, ez).alias("s_zz"),
        (c["r2"] * (math.pi / (d * d))).alias("area"),
        *[pl.col(k) if exact else pl.lit(0.0).alias(k) for k in OVERLAP_COLUMNS],
    )
    return out



def select_speeds(present: Sequence[float], wanted: Sequence[float] | None) -> list[float]:
    """The speeds of ``present`` that ``wanted`` names (all when None), in dataset order;
    ConfigError naming a speed that is not a number or not in the dataset."""
    if wanted is None:
        return list(present)
    if isinstance(wanted, str | bytes) or not isinstance(wanted, Sequence) or not wanted:
        raise ConfigError(f"speeds = {wanted!r}: allowed a non-empty list of the dataset's "
                          f"speeds ({', '.join(rpm_label(r) for r in present)} rpm)")
    labels = {rpm_label(r): r for r in present}
    chosen = set()
    for value in wanted:
        label = None
        if isinstance(value, int | float) and not isinstance(value, bool):
            with contextlib.suppress(OverflowError):
                label = rpm_label(float(value)) if math.isfinite(value) else None
        if label not in labels:
            raise ConfigError(f"speeds: {value!r} rpm: allowed the dataset's speeds "
                              f"({', '.join(labels)} rpm)")
        chosen.add(labels[label])
    return [r for r in present if r in chosen]


def accumulate(
    dataset: str | Path | Dataset,
    cell: float = 1.0,
    *,
    surface_angle_deg: float | dict[float, float] | None = None,
    nu_binning: str = "exact",
    progress: Callable[[str], None] | None = None,
    kernel: str = "native",
    threads: int = 0,
    speeds: Sequence[float] | None = None,
) -> CellSums:
    """Stream the grains of every complete run into per-(rpm, run, cell) sums.

    ``surface_angle_deg`` overrides the measured surface (one angle, or one per speed); by default
    it is measured from the data (see :func:`measure_surface`). ``nu_binning`` is ``"exact"``
    (disk–cell overlap areas) or ``"centre"`` (each grain's area in the cell of its centre).
    ``kernel`` is ``"native"`` (the compiled kernel; ``threads`` threads, 0 = all cores; the
    result does not depend on it) or ``"polars"`` (the reference expressions). ``speeds``
    restricts the analysis to these speeds of the dataset (default: all of them).
    """
    check_kernel(kernel)
    if not (isinstance(threads, int) and 0 <= threads <= 256):
        raise ConfigError(f"threads = {threads!r}: allowed an integer from 0 (all cores) to 256")
    if nu_binning not in ("exact", "centre"):
        raise ConfigError(f"nu_binning = {nu_binning!r}: allowed 'exact' or 'centre'")
    exact = nu_binning == "exact"
    if not (cell > 0 and math.isfinite(cell)):
        raise ConfigError(f"cell = {cell!r}: allowed a finite cell side > 0 (mean diameters)")
    ds = open_dataset(dataset)
    wanted = select_speeds(ds.speeds, speeds)
    tables = []
    infos: dict[float, SpeedInfo] = {}
    rows = 0
    for rpm in wanted:
        if progress is not None:
            progress(f"rpm={rpm_label(rpm)}: surface")
        info = measure_surface(ds, speed_info(ds, rpm), kernel=kernel, threads=threads)
        if surface_angle_deg is not None:
            info.surface_angle_deg = float(
                surface_angle_deg[rpm] if isinstance(surface_angle_deg, dict)
                else surface_angle_deg
            )
        if exact and not info.max_radius_d < cell:
            raise ConfigError(
                f"cell = {cell}: allowed > the largest grain radius ({info.max_radius_d:.3f} d) "
                "for exact overlaps (or nu_binning = 'centre')"
            )
        if progress is not None:
            progress(f"rpm={rpm_label(rpm)}: fields")
        files = ds.files("grains", rpm)
        if kernel == "native":
            raw = native.field_sums(files, info, cell, exact, threads, ds.footers)
        else:
            raw = reference.field_sums(files, info, cell, exact)
        part = sums_from_raw(raw, info, exact)
        rows += int(part["n"].sum())
        tables.append(part.with_columns(pl.lit(rpm, pl.Float64).alias("rpm")))
        infos[rpm] = info
    sums = pl.concat(tables).select("rpm", "run", "ix", "iz", *SUM_COLUMNS).sort(
        "rpm", "run", "ix", "iz"
    )
    return CellSums(sums=sums, speeds=infos, cell=cell, source=str(ds.root), rows=rows,
                    extras={"nu_binning": nu_binning, "kernel": kernel})

