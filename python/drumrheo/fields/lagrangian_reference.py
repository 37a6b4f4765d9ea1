"""The reference implementation of the Lagrangian pass (`drumrheo.fields.lagrangian`, whose
docstring has the method): numpy and scipy's cKDTree, frame by frame. The compiled pass
(rust/fields/src/lagrangian) computes the same neighbours, formulas and rules; the two agree to
the round-off of the summation order (tests/test_lagrangian.py) at about four times its CPU
per row (benchmarks/README.md, Lagrangian); `lagrangian_fields(..., kernel="reference")` runs it.

Neighbours are the pairs scipy's `cKDTree.query_pairs(cutoff)` returns: dx² + dy² ≤ cutoff²
(in mean diameters, with dx, dy the f64 differences of the coordinates), a pair exactly at the
cutoff included; the compiled cell-list search applies the same test.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl
from scipy.spatial import cKDTree

from drumrheo.data.footers import Footers
from drumrheo.errors import DatasetError
from drumrheo.fields.lagrangian import (
    CUTOFF_D,
    MIN_NEIGHBOURS,
    AffineStep,
    grid_half,
    lookback_frames,
)
from drumrheo.fields.sums import SpeedInfo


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


def run_pass(files: Sequence[Path], info: SpeedInfo, run: int, n_frames: int, cell: float,
             convention: str = "study", cutoff: float = CUTOFF_D,
             footers: Footers | None = None) -> tuple[pl.DataFrame, int]:
    """Per-cell sums (n_l, s_l: δ_L; n_d, s_d: D²_min) of one run, and the grain-rows read."""
    d = info.mean_diameter
    e_x, e_z = info.basis()
    grid = CellGrid(half=grid_half(info, cell))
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


def run_jobs(jobs: Sequence[tuple[float, SpeedInfo, int, list[Path], int]], cell: float,
             convention: str, cutoff: float, threads: int, footers: Footers | None = None
             ) -> tuple[list[pl.DataFrame], int]:
    """`run_pass` of every (rpm, info, run, files, n_frames) job, ``threads`` at once (0 = all
    cores): the per-run tables (with ``rpm``) in job order, and the grain-rows read."""

    def one(job: tuple[float, SpeedInfo, int, list[Path], int]) -> tuple[pl.DataFrame, int]:
        rpm, info, run, mine, n_frames = job
        part, n = run_pass(mine, info, run, n_frames, cell, convention, cutoff, footers)
        return part.with_columns(pl.lit(rpm, pl.Float64).alias("rpm")), n

    # runs are independent; cKDTree and numpy release the GIL in their loops, so threads use
    # the cores; results are combined in job order, so they do not depend on the thread count
    workers = min(len(jobs), threads or os.cpu_count() or 1)
    if workers > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            done = list(pool.map(one, jobs))
    else:
        done = [one(job) for job in jobs]
    return [t for t, _ in done], sum(n for _, n in done)
