"""Lagrangian accumulated deformation and non-affinity (docs/physics.md §4, "Lagrangian
deformation"): the deformation each grain has really undergone along its own path.

Each run's frames are streamed in order (one row group plus the previous frame in memory). For
every grain and every pair of consecutive frames k → k+1:

- neighbours: the grains whose centres are within ``cutoff`` (1.5 mean diameters) of its own at
  frame k (scipy's cKDTree on all grains of the frame at once);
- best-fit local affine map F (Falk & Langer 1998): with X_n, Y_n the neighbours' relative
  positions at k and k+1, F = (Σ Y Xᵀ)(Σ X Xᵀ)⁻¹ — batched 2×2 least squares over every grain
  at once with np.bincount, no per-grain loop;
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
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from scipy.spatial import cKDTree

from drumrheo.data.dataset import Dataset
from drumrheo.data.footers import Footers
from drumrheo.data.paths import run_of_part
from drumrheo.errors import ConfigError, DatasetError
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
                min_neighbours: int = MIN_NEIGHBOURS) -> AffineStep:
    """Best-fit affine maps of every grain's neighbourhood from positions ``p0`` to ``p1``
    ((N, 2) arrays, same grains in the same order; neighbours taken at ``p0``)."""
    n = len(p0)
    # unbalanced, uncompacted: the quickest build for one query on a dense packing
    tree = cKDTree(p0, leafsize=8, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    px0, py0 = np.ascontiguousarray(p0[:, 0]), np.ascontiguousarray(p0[:, 1])
    px1, py1 = np.ascontiguousarray(p1[:, 0]), np.ascontiguousarray(p1[:, 1])
    x0, x1 = px0[b] - px0[a], py0[b] - py0[a]
    y0, y1 = px1[b] - px1[a], py1[b] - py1[a]

    # X Xᵀ, Y Xᵀ and Y·Y are even in the pair's direction, so each pair's products count for
    # both of its grains
    def total(w: np.ndarray) -> np.ndarray:
        return np.bincount(a, weights=w, minlength=n) + np.bincount(b, weights=w, minlength=n)

    cnt = np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    a_xx, a_xy, a_yy = total(x0 * x0), total(x0 * x1), total(x1 * x1)
    b_xx, b_xy, b_yx, b_yy = total(y0 * x0), total(y0 * x1), total(y1 * x0), total(y1 * x1)
    yy = total(y0 * y0 + y1 * y1)
    det = a_xx * a_yy - a_xy * a_xy
    # collinear neighbours make Σ X Xᵀ singular: require it well conditioned
    ok = (cnt >= min_neighbours) & (det > 1e-6 * (0.5 * (a_xx + a_yy)) ** 2)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    f_xx = (b_xx * a_yy - b_xy * a_xy) * inv
    f_xy = (b_xy * a_xx - b_xx * a_xy) * inv
    f_yx = (b_yx * a_yy - b_yy * a_xy) * inv
    f_yy = (b_yy * a_xx - b_yx * a_xy) * inv
    ok &= f_xx * f_yy - f_xy * f_yx > 0  # an inverted neighbourhood is no deformation
    # at the optimum Σ|Y − F X|² = Σ Y·Y − F : (Σ Y Xᵀ), per grain instead of per pair; the
    # cancellation leaves an absolute error of ~1e-15 Σ Y·Y (~1e-14 d² for a contact shell),
    # far below any physical non-affinity
    rss = yy - (f_xx * b_xx + f_xy * b_xy + f_yx * b_yx + f_yy * b_yy)
    d2 = np.maximum(rss, 0.0) / np.maximum(cnt, 1)
    return AffineStep(f_xx, f_xy, f_yx, f_yy, np.where(ok, d2, np.nan), cnt, ok)


def iter_frames(files: Sequence[Path], footers: Footers | None = None
                ) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(frame, grain ids, (N, 2) lab positions, (N, 2) lab velocities) of one run's part files,
    frame by frame, grains in id order (row order where the table has no ``grain`` column). Reads
    one row group at a time; the rows must come in nondecreasing frame order (the recorder
    writes them so). ``footers`` (the dataset's) saves reading each file's footer again."""
    footers = footers if footers is not None else Footers()
    pending: dict[str, np.ndarray] | None = None
    last = -1
    for path in files:
        pf = footers.parquet_file(path)
        has_id = "grain" in pf.schema_arrow.names
        cols = ["frame", "x", "y", "vx", "vy"] + (["grain"] if has_id else [])
        for g in range(pf.num_row_groups):
            t = pf.read_row_group(g, columns=cols)
            chunk = {c: t.column(c).to_numpy() for c in cols}
            if not has_id:
                chunk["grain"] = np.full(t.num_rows, -1, dtype=np.int64)
            if pending is not None:
                chunk = {c: np.concatenate([pending[c], chunk[c]]) for c in chunk}
            fr = chunk["frame"].astype(np.int64)
            if fr.size == 0:
                continue
            if fr[0] < last or np.any(np.diff(fr) < 0):
                raise DatasetError(f"{path}: frames out of order (the Lagrangian pass needs "
                                   "each run's grain rows in nondecreasing frame order)")
            cuts = np.flatnonzero(np.diff(fr)) + 1
            starts = np.concatenate([[0], cuts])
            ends = np.concatenate([cuts, [fr.size]])
            for s, e in zip(starts[:-1], ends[:-1], strict=True):
                yield _frame(chunk, s, e)
            s = int(starts[-1])
            pending = {c: v[s:] for c, v in chunk.items()}
            last = int(fr[-1])
    if pending is not None and pending["frame"].size:
        yield _frame(pending, 0, pending["frame"].size)


def _frame(chunk: dict[str, np.ndarray], s: int, e: int
           ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    ids = chunk["grain"][s:e].astype(np.int64)
    p = np.column_stack([chunk["x"][s:e], chunk["y"][s:e]]).astype(np.float64)
    v = np.column_stack([chunk["vx"][s:e], chunk["vy"][s:e]]).astype(np.float64)
    if ids[0] >= 0 and np.any(np.diff(ids) <= 0):
        order = np.argsort(ids, kind="stable")
        ids, p, v = ids[order], p[order], v[order]
    return int(chunk["frame"][s]), ids, p, v


@dataclass
class CellGrid:
    """Dense per-cell sums of one run (cells of side ``cell`` d, indices −K … K)."""

    half: int
    sums: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        size = (2 * self.half + 1) ** 2
        for k in ("n_l", "s_l", "n_d", "s_d"):
            self.sums[k] = np.zeros(size)

    def keys(self, xa: np.ndarray, za: np.ndarray, cell: float) -> np.ndarray:
        ix = np.floor(xa / cell + 0.5).astype(np.int64)
        iz = np.floor(za / cell + 0.5).astype(np.int64)
        h = self.half
        if np.any(np.abs(ix) > h) or np.any(np.abs(iz) > h):
            raise DatasetError(f"grain centres beyond {h * cell:g} d of the drum centre "
                               "(positions must be centred on the drum)")
        return (ix + h) * (2 * h + 1) + (iz + h)

    def add(self, name: str, key: np.ndarray, values: np.ndarray) -> None:
        size = self.sums["n_" + name].size
        self.sums["n_" + name] += np.bincount(key, minlength=size)
        self.sums["s_" + name] += np.bincount(key, weights=values, minlength=size)

    def table(self, run: int) -> pl.DataFrame:
        keep = np.flatnonzero((self.sums["n_l"] > 0) | (self.sums["n_d"] > 0))
        w = 2 * self.half + 1
        return pl.DataFrame({
            "run": np.full(keep.size, run, dtype=np.int64),
            "ix": (keep // w - self.half).astype(np.int32),
            "iz": (keep % w - self.half).astype(np.int32),
            **{k: v[keep] for k, v in self.sums.items()},
        })


def lookback_frames(n_frames: int) -> int:
    """W: the frame pairs of half a turn (a run records one turn in ``n_frames`` frames); δ_L is
    binned from frame W on."""
    return max(1, round(0.5 * n_frames))


def run_pass(files: Sequence[Path], info: SpeedInfo, run: int, n_frames: int, cell: float,
             convention: str = "study", cutoff: float = CUTOFF_D,
             footers: Footers | None = None) -> tuple[pl.DataFrame, int]:
    """Per-cell sums (n_l, s_l: δ_L; n_d, s_d: D²_min) of one run, and the grain-rows read."""
    d = info.mean_diameter
    e_x, e_z = info.basis()
    grid = CellGrid(half=math.ceil(2.0 * info.drum_radius / (d * cell)) + 2)
    window = lookback_frames(n_frames)
    acc = np.zeros(0)
    seen = np.zeros(0, dtype=bool)
    was_flowing = seen
    prev: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
    pairs_done = 0
    rows = 0
    for frame, ids, lab, vel in iter_frames(files, footers):
        p = lab / d
        rows += len(p)
        key = grid.keys(p @ e_x, p @ e_z, cell)
        flowing = vel @ e_x > 0.0  # moving downhill in the lab frame: above the interface z₀
        if prev is None:
            acc = np.zeros(len(p))
            seen = np.zeros(len(p), dtype=bool)
            was_flowing = np.zeros(len(p), dtype=bool)
        else:
            f0, ids0, p0, key0 = prev
            if len(ids0) != len(ids) or not np.array_equal(ids0, ids):
                raise DatasetError(f"{files[0].parent}: frames {f0} and {frame} hold different "
                                   "grains (the Lagrangian pass follows every grain)")
            step = affine_step(p0, p, cutoff)
            ok = step.ok
            grid.add("d", key0[ok], step.d2min[ok])
            # the step in which a grain leaves the flow is mostly flow: it is not counted
            acc += np.where(was_flowing, 0.0, step.strain_increment(convention))
            pairs_done += 1
        # in the flow δ_L restarts; only grains seen to leave the flow have a known δ_L
        acc[flowing] = 0.0
        seen |= flowing
        was_flowing = flowing
        if prev is not None and pairs_done >= window:
            grid.add("l", key[seen], acc[seen])
        prev = (frame, ids, p, key)
    return grid.table(run), rows


def lagrangian_fields(ds: Dataset, speeds: dict[float, SpeedInfo], cell: float, *,
                      convention: str = "study", cutoff: float = CUTOFF_D, threads: int = 0
                      ) -> tuple[pl.DataFrame, dict[str, Any]]:
    """`deformation_lagrangian` and `d2min` per (rpm, ix, iz) over all runs of every speed, and
    what the pass did (rows, seconds, look-back per run). ``threads`` runs are processed at
    once (0 = all cores); the result does not depend on it."""
    if convention not in _CONVENTION:
        raise ConfigError(f"strain_rate_convention = {convention!r}: allowed 'study' or 'jop'")
    if not (cutoff > 0 and math.isfinite(cutoff)):
        raise ConfigError(f"cutoff = {cutoff!r}: allowed a finite neighbour radius > 0 (d)")
    if not (isinstance(threads, int) and 0 <= threads <= 256):
        raise ConfigError(f"threads = {threads!r}: allowed an integer from 0 (all cores) to 256")
    t0 = time.perf_counter()
    jobs = []
    window: dict[str, int] = {}
    for rpm, info in speeds.items():
        files = ds.files("grains", rpm)
        for run in ds.runs_of(rpm):
            mine = [f for f in files if run_of_part(f) == run]
            n_frames = int(ds.metadata(rpm, run).get("n_frames") or info.frames_per_run[run])
            window[f"{rpm:g}/{run}"] = lookback_frames(n_frames)
            jobs.append((rpm, info, run, mine, n_frames))

    def one(job: tuple[float, SpeedInfo, int, list[Path], int]) -> tuple[pl.DataFrame, int]:
        rpm, info, run, mine, n_frames = job
        part, n = run_pass(mine, info, run, n_frames, cell, convention, cutoff, ds.footers)
        return part.with_columns(pl.lit(rpm, pl.Float64).alias("rpm")), n

    # runs are independent; cKDTree and numpy release the GIL in their loops, so threads use
    # the cores; results are combined in job order, so they do not depend on the thread count
    workers = min(len(jobs), threads or os.cpu_count() or 1)
    if workers > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            done = list(pool.map(one, jobs))
    else:
        done = [one(job) for job in jobs]
    tables = [t for t, _ in done]
    rows = sum(n for _, n in done)
    out = _combine_runs(pl.concat(tables))
    seconds = time.perf_counter() - t0
    meta = {"cutoff_d": cutoff, "min_neighbours": MIN_NEIGHBOURS, "lookback_frames": window,
            "rows": rows, "seconds": seconds,
            "rows_per_s": rows / seconds if seconds > 0 else None}
    return out, meta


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
