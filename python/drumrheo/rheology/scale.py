"""Scale independence (docs/physics.md §5, "Scale independence"): the x = 0 profiles of the
kernel coarse-graining at widths w = 0.5, 1, 2, 4 d and of the cells at sides 0.5, 1, 2 d, and
the plateau of w where the fields stop changing.

The change between two consecutive widths is measured on the x = 0 cells where both profiles
are defined, with ν ≥ ``NU_DENSE`` in both (the bed and the flowing layer, not the dilute top)
and farther than 2 × the larger w from the drum wall (the kernel reaches past the wall there
and the fields are the boundary's): for P, |τ|/P, I and ν the median of |ln(f₂/f₁)| (a relative
change), for δθ the median of |δθ₂ − δθ₁| / 90°. The change of a pair is the largest of the
five; the plateau is the smallest w whose step to the next width changes the profiles by at
most ``TOLERANCE`` (10 %, or 9° of δθ), and it extends over the following steps that stay within
it. No such w: the plateau is null, with a note. ``by_quantity`` gives each field's own plateau.
The same is measured for the cells (sides 0.5, 1, 2 d).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.paths import rpm_label
from drumrheo.fields.coarse import CGPass, cg_table, speed_pass
from drumrheo.fields.grain_scale import GrainScaleFields, grain_scale_fields
from drumrheo.fields.kernels import Kernel
from drumrheo.fields.tensors import wrap_deg

WIDTHS_D = (0.5, 1.0, 2.0, 4.0)
CELLS_D = (0.5, 1.0, 2.0)
TOLERANCE = 0.1
NU_DENSE = 0.3
QUANTITIES = ("P", "mu", "I", "nu", "dtheta")
#: The columns of profiles_cg.parquet besides the fields' own.
PROFILE_KEYS = ("method", "width_d", "nu_binning")


def _change(a: pl.DataFrame, b: pl.DataFrame, reach_d: float, radius_d: float
            ) -> dict[str, Any]:
    """The median changes of QUANTITIES between two x = 0 profiles (module doc)."""
    j = a.join(b, on="z_d", suffix="_2")
    j = j.filter((pl.col("nu") >= NU_DENSE) & (pl.col("nu_2") >= NU_DENSE)
                 & (pl.col("z_d") >= -radius_d + reach_d))
    out: dict[str, Any] = {"n_cells": j.height}
    worst = 0.0
    for q in QUANTITIES:
        x, y = j[q].to_numpy(), j[q + "_2"].to_numpy()
        with np.errstate(divide="ignore", invalid="ignore"):
            if q == "dtheta":
                d = np.abs(wrap_deg(y - x)) / 90.0
            else:
                d = np.abs(np.log(y / x))
        d = d[np.isfinite(d)]
        v = float(np.median(d)) if d.size else math.nan
        out[q] = v
        worst = max(worst, v) if math.isfinite(v) else math.inf
    out["max"] = worst
    return out


def plateau(profiles: pl.DataFrame, widths: Sequence[float], radius_d: float,
            reach: Callable[[float, float], float]) -> dict[str, Any]:
    """Changes between consecutive widths of one speed's x = 0 ``profiles`` (one ``width_d``
    per profile) and the plateau (module doc). ``reach(w1, w2)`` is the wall distance (d) below
    which cells are left out of a pair."""
    steps = []
    for w1, w2 in itertools.pairwise(widths):
        a = profiles.filter(pl.col("width_d") == w1)
        b = profiles.filter(pl.col("width_d") == w2)
        steps.append({"from_d": w1, "to_d": w2, **_change(a, b, reach(w1, w2), radius_d)})
    out: dict[str, Any] = {"steps": steps, **_span(steps, "max")}
    out["by_quantity"] = {q: _span(steps, q) for q in QUANTITIES}
    if out["plateau_d"] is None:
        out["note"] = (f"no step between consecutive widths changes every profile by ≤ "
                       f"{TOLERANCE:g}: no common plateau in {', '.join(f'{w:g}' for w in widths)}"
                       " d (by_quantity: each field's own)")
    return out


def _span(steps: list[dict[str, Any]], key: str) -> dict[str, float | None]:
    """The first run of consecutive steps whose ``key`` change is ≤ TOLERANCE: its first and
    last width."""
    start = next((k for k, s in enumerate(steps) if s[key] <= TOLERANCE), None)
    if start is None:
        return {"plateau_d": None, "plateau_until_d": None}
    end = start
    while end + 1 < len(steps) and steps[end + 1][key] <= TOLERANCE:
        end += 1
    return {"plateau_d": steps[start]["from_d"], "plateau_until_d": steps[end]["to_d"]}


def _x0(table: pl.DataFrame, method: str, width: float, binning: str) -> pl.DataFrame:
    return table.filter(pl.col("ix") == 0).sort("rpm", "iz").with_columns(
        pl.lit(method).alias("method"), pl.lit(width, pl.Float64).alias("width_d"),
        pl.lit(binning).alias("nu_binning"))


def scale_study(ds: Dataset, gsf: GrainScaleFields, kernel: Kernel, *,
                widths: Sequence[float] = WIDTHS_D, cells: Sequence[float] = CELLS_D,
                progress: Callable[[str], None] | None = None
                ) -> tuple[pl.DataFrame, pl.DataFrame, dict[str, Any], dict[str, Any]]:
    """The coarse-grained fields of ``kernel`` on the cells of ``gsf`` (every speed), the x = 0
    profiles of the study (CG at ``widths`` with ``kernel``'s shape, cells of side ``cells``),
    the fits.json entries per speed and what the passes did."""
    cell = gsf.sums.cell
    conv: dict[str, Any] = {"convention": gsf.convention, "nu_min": gsf.nu_min,
                            "min_samples": gsf.min_samples}
    study = [Kernel(kernel.kind, float(w)) for w in widths]
    kernels = list(dict.fromkeys([kernel, *study]))
    # the study needs x = 0 and its two neighbours (∂x at x = 0) only; the requested kernel
    # everywhere
    columns = {k: (None if k == kernel else (-1, 1)) for k in kernels}
    tables, profiles = [], []
    passes: dict[float, CGPass] = {}
    for rpm, info in gsf.sums.speeds.items():
        p = speed_pass(ds, info, kernels, cell, progress, columns)
        passes[rpm] = p
        tables.append(cg_table(p, kernel, **conv))
        for k in study:
            profiles.append(_x0(cg_table(p, k, **conv), k.kind, k.w, "kernel"))
    angles = {rpm: info.surface_angle_deg for rpm, info in gsf.sums.speeds.items()}
    for c in cells:
        if c == cell:
            eul = gsf.fields
            binning = gsf.sums.extras.get("nu_binning", "exact")
        else:
            binning = "exact" if all(i.max_radius_d < c for i in gsf.sums.speeds.values()) \
                else "centre"
            if progress is not None:
                progress(f"cells of {c:g} d ({binning} ν)")
            eul = grain_scale_fields(ds, c, strain_rate_convention=gsf.convention,
                                     nu_min=gsf.nu_min, min_samples=gsf.min_samples,
                                     surface_angle_deg=angles, nu_binning=binning,
                                     lagrangian=False, speeds=list(angles)).fields
        profiles.append(_x0(eul.select(tables[0].columns), "cells", float(c), binning))
    prof = pl.concat(profiles).select(*PROFILE_KEYS, *tables[0].columns)
    fits: dict[str, Any] = {}
    for rpm, info in gsf.sums.speeds.items():
        radius_d = info.drum_radius / info.mean_diameter
        mine = prof.filter(pl.col("rpm") == rpm)
        by_w = plateau(mine.filter(pl.col("method") == kernel.kind), sorted(widths), radius_d,
                       lambda w1, w2: 2.0 * max(w1, w2))
        by_cell = plateau(mine.filter(pl.col("method") == "cells"), sorted(cells), radius_d,
                          lambda c1, c2: 0.5 * max(c1, c2))
        fits[rpm_label(rpm)] = {
            "kernel": kernel.kind, "fields_kernel": kernel.label, "cell_d": cell,
            "widths_d": sorted(widths), "tolerance": TOLERANCE, "nu_dense": NU_DENSE,
            **by_w, "cells": {"sides_d": sorted(cells), **by_cell},
        }
    rows = sum(p.grain_rows + p.contact_rows for p in passes.values())
    seconds = sum(p.seconds for p in passes.values())
    meta = {"kernels": [k.label for k in kernels], "grain_rows": sum(
        p.grain_rows for p in passes.values()), "contact_rows": sum(
        p.contact_rows for p in passes.values()), "seconds": seconds,
        "rows_per_s": rows / seconds if seconds > 0 else None}
    return pl.concat(tables).sort("rpm", "ix", "iz"), prof, fits, meta
