"""Lagrangian accumulated deformation and non-affinity (docs/physics.md §4, "Lagrangian
deformation"): the deformation each grain has really undergone along its own path.

Each run's frames are streamed in order (one row group plus the previous frame in memory). For
every grain and every pair of consecutive frames k → k+1:

- neighbours: the grains whose centres are within ``cutoff`` (1.5 mean diameters) of its own at
  frame k: with dx, dy the f64 differences of the centres in mean diameters, dx² + dy² ≤
  cutoff² (scipy's `cKDTree.query_pairs` rule; a pair exactly at the cutoff is a neighbour);
- best-fit local affine map F (Falk & Langer 1998): with X_n, Y_n the neighbours' relative
  positions at k and k+1, F = (Σ Y Xᵀ)(Σ X Xᵀ)⁻¹ (closed-form 2×2 least squares);
- non-affine residual D²_min = Σ |Y_n − F X_n|², reported per neighbour and in d²;
- strain increment: the norm of the symmetric deviatoric part of F,
  ½ √((F_xx − F_yy)² + (F_xy + F_yx)²) (× 2 in the "jop" convention), which equals half the
  difference of F's singular values, i.e. the deviatoric norm of the Biot stretch U − 1 of
  F = R U: a rigid rotation gives exactly 0 whatever its angle (the drum turns; positions are in
  the lab frame) and a simple shear of amount γ exactly γ/2, the |γ̇ᵈ| convention of the fields.

δ_L of a grain at frame k is the sum of its increments since it last left the flowing layer: it
restarts from 0 at every frame where the grain moves downhill in the lab frame (v·e_x > 0: above
the interface z₀ of §5, where the lab u_x changes sign, or in flight above the surface), and the
increment of the frame pair in which it leaves the flow is not counted (at the flow's strain rate
that one pair would weigh as much as the whole stay in the bed, and change with the frame rate:
with it the LMGC90 reference's bed mean δ_L went 0.42 → 0.60 → 0.86 for every 1st, 2nd, 4th
frame; without it 0.28 → 0.31 → 0.34, medians 0.22 → 0.21 → 0.19). It is
binned for the grains seen in the flow at least once since the recording began, from frame
W = round(n_frames/2) on (the second half of the recorded turn: in a half-filled drum a bed grain
returns to the surface within about half a turn, so few grains are left out for having left the
flow before the recording began). A grain with fewer than 3 neighbours or a degenerate
neighbourhood (free flight above the surface) has no measurable deformation: increment 0, no
D²_min.

Both are binned like the Eulerian fields, by grain centre in the cells of the analysis frame:
`deformation_lagrangian` (mean δ_L over the grain-frames of a cell) and `d2min` (mean D²_min of
the pairs k → k+1, at the grain's frame-k position).

Two implementations (``kernel``): ``"native"``, the default, compiled (rust/fields/src/lagrangian
through `drumrheo.fields.native`: a cell-list neighbour search and each grain's fit in one loop,
rayon-parallel, the Parquet files read there), and ``"reference"``, numpy and cKDTree
(`drumrheo.fields.lagrangian_reference`: batched fits over every grain with np.bincount). Same
neighbours, formulas and rules; they agree to the round-off of the summation order (~1e-15
relative; D²_min ~1e-15 of Σ Y·Y absolute, its closed form's cancellation); the compiled pass
takes about a quarter of the reference's CPU per row (benchmarks/README.md, Lagrangian).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.footers import Footers
from drumrheo.data.paths import run_of_part
from drumrheo.errors import ConfigError
from drumrheo.fields import native
from drumrheo.fields.sums import SpeedInfo

LAGRANGIAN_COLUMNS = ("deformation_lagrangian", "d2min")

#: Neighbourhood radius of the affine fit, in mean diameters: the first shell of a dense packing.
CUTOFF_D = 1.5
#: Fewest neighbours for a fit: with 2 the map is exact (4 equations, 4 unknowns) and D²_min is 0.
MIN_NEIGHBOURS = 3
_CONVENTION = {"study": 1.0, "jop": 2.0}


@dataclass
class AffineStep:
    """The local affine fit of every grain between two frames (arrays of length N)."""

    f_xx: np.ndarray
    f_xy: np.ndarray
    f_yx: np.ndarray
    f_yy: np.ndarray
    d2min: np.ndarray  # per neighbour, in the length unit squared; NaN where not ok
    neighbours: np.ndarray
    ok: np.ndarray

    def strain_increment(self, convention: str = "study") -> np.ndarray:
        """|dev sym F| (= ½ (s₁ − s₂), s the singular values), 0 where the fit is not ok."""
        a = self.f_xx - self.f_yy
        b = self.f_xy + self.f_yx
        inc = 0.5 * _CONVENTION[convention] * np.sqrt(a * a + b * b)
        return np.where(self.ok, inc, 0.0)


def affine_step(p0: np.ndarray, p1: np.ndarray, cutoff: float = CUTOFF_D,
                min_neighbours: int = MIN_NEIGHBOURS, threads: int = 0) -> AffineStep:
    """Best-fit affine maps of every grain's neighbourhood from positions ``p0`` to ``p1``
    ((N, 2) arrays, same grains in the same order; neighbours taken at ``p0``), by the compiled
    kernel (rust/fields/src/lagrangian; ``threads`` threads, 0 = all cores);
    `lagrangian_reference.affine_step` is the same in numpy."""
    out = native.affine_fits(p0, p1, cutoff, min_neighbours, threads)
    return AffineStep(out["f_xx"], out["f_xy"], out["f_yx"], out["f_yy"], out["d2min"],
                      out["neighbours"], out["ok"])


def lookback_frames(n_frames: int) -> int:
    """W: the frame pairs of half a turn (a run records one turn in ``n_frames`` frames); δ_L is
    binned from frame W on."""
    return max(1, round(0.5 * n_frames))


KERNELS = ("native", "reference")


def lagrangian_fields(ds: Dataset, speeds: dict[float, SpeedInfo], cell: float, *,
                      convention: str = "study", cutoff: float = CUTOFF_D, threads: int = 0,
                      kernel: str = "native") -> tuple[pl.DataFrame, dict[str, Any]]:
    """`deformation_lagrangian` and `d2min` per (rpm, ix, iz) over all runs of every speed, and
    what the pass did (rows, seconds, look-back per run). ``kernel`` is ``"native"`` (compiled,
    rust/fields/src/lagrangian: the files read there, runs in parallel on ``threads`` threads)
    or ``"reference"`` (numpy and cKDTree, `lagrangian_reference`, ``threads`` runs at once);
    0 threads = all cores. The result does not depend on the thread count."""
    if convention not in _CONVENTION:
        raise ConfigError(f"strain_rate_convention = {convention!r}: allowed 'study' or 'jop'")
    if not (cutoff > 0 and math.isfinite(cutoff)):
        raise ConfigError(f"cutoff = {cutoff!r}: allowed a finite neighbour radius > 0 (d)")
    if not (isinstance(threads, int) and 0 <= threads <= 256):
        raise ConfigError(f"threads = {threads!r}: allowed an integer from 0 (all cores) to 256")
    if kernel not in KERNELS:
        raise ConfigError(f"kernel = {kernel!r}: allowed one of {', '.join(map(repr, KERNELS))}")
    t0 = time.perf_counter()
    jobs: list[tuple[float, SpeedInfo, int, list[Path], int]] = []
    window: dict[str, int] = {}
    for rpm, info in speeds.items():
        files = ds.files("grains", rpm)
        for run in ds.runs_of(rpm):
            mine = [f for f in files if run_of_part(f) == run]
            n_frames = int(ds.metadata(rpm, run).get("n_frames") or info.frames_per_run[run])
            window[f"{rpm:g}/{run}"] = lookback_frames(n_frames)
            jobs.append((rpm, info, run, mine, n_frames))
    if kernel == "native":
        tables, rows = _native(jobs, cell, convention, cutoff, threads, ds.footers)
    else:
        from drumrheo.fields.lagrangian_reference import run_jobs

        tables, rows = run_jobs(jobs, cell, convention, cutoff, threads, ds.footers)
    out = _combine_runs(pl.concat(tables))
    seconds = time.perf_counter() - t0
    meta = {"cutoff_d": cutoff, "min_neighbours": MIN_NEIGHBOURS, "lookback_frames": window,
            "kernel": kernel, "rows": rows, "seconds": seconds,
            "rows_per_s": rows / seconds if seconds > 0 else None}
    return out, meta


def grid_half(info: SpeedInfo, cell: float) -> int:
    """K: the cells −K … K along each axis of the analysis frame that hold the drum."""
    return math.ceil(2.0 * info.drum_radius / (info.mean_diameter * cell)) + 2


def _native(jobs: Sequence[tuple[float, SpeedInfo, int, list[Path], int]], cell: float,
            convention: str, cutoff: float, threads: int, footers: Footers
            ) -> tuple[list[pl.DataFrame], int]:
    """Per-run cell sums (run, ix, iz, n_l, s_l, n_d, s_d, rpm) by the compiled pass, one call
    per speed (its runs in parallel), and the grain-rows read."""
    tables = []
    rows = 0
    for rpm in dict.fromkeys(job[0] for job in jobs):
        mine = [job for job in jobs if job[0] == rpm]
        info = mine[0][1]
        out = native.lagrangian_sums(
            [run for _, _, run, _, _ in mine], [files for *_, files, _ in mine],
            [lookback_frames(n) for *_, n in mine], info, cell, grid_half(info, cell),
            _CONVENTION[convention], cutoff, MIN_NEIGHBOURS, threads, footers)
        rows += int(out["rows"].sum())
        tables.append(pl.DataFrame({
            "run": out["run"], "ix": out["ix"], "iz": out["iz"],
            **{k: out[k] for k in ("n_l", "s_l", "n_d", "s_d")},
        }).with_columns(pl.lit(rpm, pl.Float64).alias("rpm")))
    return tables, rows


def _combine_runs(parts: pl.DataFrame) -> pl.DataFrame:
    """Means per (rpm, ix, iz) of the per-run sums, summed in (run) order by numpy so that the
    result is bit-identical whatever the thread count."""
    parts = parts.sort("rpm", "ix", "iz", "run")
    keys = parts.select("rpm", "ix", "iz")
    new = np.ones(parts.height, dtype=bool)
    if parts.height:
        new[1:] = np.any(np.diff(keys.to_numpy().astype(np.float64), axis=0) != 0, axis=1)
    starts = np.flatnonzero(new)
    tot = {k: np.add.reduceat(parts[k].to_numpy(), starts) if starts.size else np.zeros(0)
           for k in ("n_l", "s_l", "n_d", "s_d")}
    with np.errstate(divide="ignore", invalid="ignore"):
        return pl.DataFrame({
            "rpm": parts["rpm"].to_numpy()[starts],
            "ix": parts["ix"].to_numpy()[starts],
            "iz": parts["iz"].to_numpy()[starts],
            "deformation_lagrangian": np.where(tot["n_l"] > 0, tot["s_l"] / tot["n_l"], np.nan),
            "d2min": np.where(tot["n_d"] > 0, tot["s_d"] / tot["n_d"], np.nan),
        })


def join_fields(fields: pl.DataFrame, lagr: pl.DataFrame) -> pl.DataFrame:
    """``fields`` with the Lagrangian columns (NaN in the cells they do not reach)."""
    out = fields.join(lagr, on=["rpm", "ix", "iz"], how="left")
    return out.with_columns(pl.col(c).fill_null(float("nan")) for c in LAGRANGIAN_COLUMNS)
