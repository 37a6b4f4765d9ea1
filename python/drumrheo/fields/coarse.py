"""Kernel coarse-graining (docs/physics.md §4, "Kernel coarse-graining"): the Goldhirsch (2010) /
Weinhart et al. (2012) fields, beside the exact disk–cell overlap of the Eulerian fields.

Every field is a kernel-weighted sum evaluated at the centres of the cells of the analysis frame
(the grid of `drumrheo.fields.tensors`, side ``cell`` d): density, momentum and momentum flux
from the grain centres, Σ q_i φ(r − x_i); the contact moment of each contact spread along its
branch vector, Σ_c ℓ_c ⊗ f_c ∫₀¹ φ(r − A_c − s ℓ_c) ds (A → B = A + ℓ: centre to centre for two
grains, centre to contact point for a wall; `drumrheo.fields.kernels`). The sums are kept in
the units of the cell sums (each weight is φ c², the kernel times the cell area, so that a
grain's weights add up to ≈ 1 like its one cell), which lets `drumrheo.fields.tensors.derive`
turn them into u, σ = σᶜ + σᵏ, P, |τ|, γ̇, I, μ, δθ exactly as it does for the cells; ν is
Σ π r² φ (areas in d²).

Streaming: every row group of the grains and of the contacts is one task on a thread pool; its
rows are scattered onto its own partial grids (`drumrheo.fields.kernel_grid`), which are added
in row-group order, so the result does not depend on the thread count; memory is the grids plus
one row group per thread, never the rows. Several kernels share one read of the rows (the
scale-independence study).
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.paths import rpm_label, run_of_part
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.fields.accumulate import select_speeds
from drumrheo.fields.kernel_grid import CG_SUMS, CGGrid, add_points, add_segments
from drumrheo.fields.kernels import Kernel
from drumrheo.fields.sums import OVERLAP_COLUMNS, SpeedInfo
from drumrheo.fields.tensors import FIELD_COLUMNS, derive

CONTACT_COLUMNS = ("frame", "i", "j", "cx", "cy", "nx", "ny", "gap", "rn", "rt")


def _read(ds: Dataset, path: Path, group: int, columns: Sequence[str]) -> dict[str, np.ndarray]:
    pf = ds.footers.parquet_file(path)
    missing = [c for c in columns if c not in pf.schema_arrow.names]
    if missing:
        raise DatasetError(f"{path}: lacks column(s) {', '.join(missing)} (kernel "
                           "coarse-graining needs them)")
    t = pf.read_row_group(group, columns=list(columns))
    return {c: t.column(c).to_numpy() for c in columns}


def _radii(files: Sequence[Path], ds: Dataset) -> np.ndarray:
    """Radius (m) by grain id, from a run's first frame (ids: the `grain` column, or the row
    order of a frame)."""
    pf = ds.footers.parquet_file(files[0])
    has_id = "grain" in pf.schema_arrow.names
    t = pf.read_row_group(0, columns=["frame", "radius"] + (["grain"] if has_id else []))
    frame = t.column("frame").to_numpy()
    first = frame == frame[0]
    r = t.column("radius").to_numpy()[first].astype(np.float64)
    ids = t.column("grain").to_numpy()[first].astype(np.int64) if has_id else np.arange(r.size)
    out = np.full(int(ids.max()) + 1, np.nan)
    out[ids] = r
    return out


@dataclass
class CGPass:
    """The grids of one speed, one per kernel, and what the pass read."""

    info: SpeedInfo
    cell: float
    grids: dict[Kernel, CGGrid]
    n_frames: float
    grain_rows: int = 0
    contact_rows: int = 0
    seconds: float = 0.0


@dataclass(frozen=True)
class _Setup:
    """What every row-group task of one speed shares."""

    info: SpeedInfo
    cell: float
    half: int
    kernels: tuple[Kernel, ...]
    cols: dict[Kernel, tuple[int, int] | None]

    def grids(self) -> dict[Kernel, CGGrid]:
        return {k: CGGrid(self.cell, self.half, lazy=True) for k in self.kernels}


def _grain_task(st: _Setup, chunk: dict[str, np.ndarray]
                ) -> tuple[dict[Kernel, CGGrid], np.ndarray, int]:
    """One row group of grains: the kernels' sums, the centre counts per cell, the rows."""
    info, cell = st.info, st.cell
    d, omega = info.mean_diameter, info.omega
    e_x, e_z = info.basis()
    r = chunk["radius"].astype(np.float64)
    x, y = chunk["x"], chunk["y"]
    vx, vy = chunk["vx"], chunk["vy"]
    wx, wy = vx + omega * y, vy - omega * x  # drum frame, docs/physics.md §4
    px = (x * e_x[0] + y * e_x[1]) / d
    pz = (x * e_z[0] + y * e_z[1]) / d
    m = info.density * math.pi * r * r
    ux, uz = wx * e_x[0] + wy * e_x[1], wx * e_z[0] + wy * e_z[1]
    lx, lz = vx * e_x[0] + vy * e_x[1], vx * e_z[0] + vy * e_z[1]
    q = {"m": m, "m_ux": m * ux, "m_uz": m * uz, "m_ux_lab": m * lx, "m_uz_lab": m * lz,
         "m_ux_ux": m * ux * ux, "m_ux_uz": m * ux * uz, "m_uz_uz": m * uz * uz,
         "mv_xx": m * lx * lx, "mv_xz": m * lx * lz, "mv_zz": m * lz * lz,
         "area": math.pi * r * r / (d * d)}
    grids = st.grids()
    counts = CGGrid(cell, st.half, lazy=True)
    own = counts.index(np.floor(px / cell + 0.5).astype(np.int64),
                       np.floor(pz / cell + 0.5).astype(np.int64))
    for k, g in grids.items():
        add_points(g, k, px, pz, q, st.cols[k])
    return grids, np.bincount(own, minlength=counts.size).astype(np.float64), r.size


def _contact_task(st: _Setup, chunk: dict[str, np.ndarray], radius: np.ndarray, where: Path
                  ) -> tuple[dict[Kernel, CGGrid], int]:
    """One row group of contacts: the contact stress along the branch vectors and the walls'
    force density, for every kernel; and the rows."""
    info = st.info
    d = info.mean_diameter
    e_x, e_z = info.basis()
    rn, rt = chunk["rn"].astype(np.float64), chunk["rt"].astype(np.float64)
    keep = (rn != 0) | (rt != 0)
    i, j = chunk["i"].astype(np.int64)[keep], chunk["j"].astype(np.int64)[keep]
    if i.size and (i.min() < 0 or i.max() >= radius.size or j.max() >= radius.size
                   or np.isnan(radius[i]).any()):
        raise DatasetError(f"{where}: a contact names a grain id that is not in the run's "
                           "grains table")
    nx, ny = chunk["nx"][keep].astype(np.float64), chunk["ny"][keep].astype(np.float64)
    cx, cy = chunk["cx"][keep].astype(np.float64), chunk["cy"][keep].astype(np.float64)
    gap = chunk["gap"][keep].astype(np.float64)
    rn, rt = rn[keep], rt[keep]
    # the centres at the predicted configuration, where the contact was solved (§2.2):
    # x̃_i = c + r_i n; x̃_j = c − (r_j + g) n; a wall's end of the segment is c itself
    ri = radius[i]
    rj = np.where(j >= 0, radius[np.maximum(j, 0)] + gap, 0.0)
    a_x, a_y = cx + ri * nx, cy + ri * ny
    b_x, b_y = cx - rj * nx, cy - rj * ny
    f_x, f_y = rn * nx - rt * ny, rn * ny + rt * nx  # on i, t = (−n_y, n_x)
    l_x, l_y = b_x - a_x, b_y - a_y  # ℓ = x̃_j − x̃_i (or c − x̃_i), m
    lxa, lza = l_x * e_x[0] + l_y * e_x[1], l_x * e_z[0] + l_y * e_z[1]
    fxa, fza = f_x * e_x[0] + f_y * e_x[1], f_x * e_z[0] + f_y * e_z[1]
    q = {"s_xx": lxa * fxa, "s_xz": lxa * fza, "s_zx": lza * fxa, "s_zz": lza * fza}
    ax_d = (a_x * e_x[0] + a_y * e_x[1]) / d
    az_d = (a_x * e_z[0] + a_y * e_z[1]) / d
    wall = j < 0
    c_x = (cx[wall] * e_x[0] + cy[wall] * e_x[1]) / d
    c_z = (cx[wall] * e_z[0] + cy[wall] * e_z[1]) / d
    grids = st.grids()
    for k, g in grids.items():
        add_segments(g, k, ax_d, az_d, ax_d + lxa / d, az_d + lza / d, q, st.cols[k])
        add_points(g, k, c_x, c_z, {"b_x": fxa[wall], "b_z": fza[wall]}, st.cols[k])
    return grids, int(chunk["frame"].size)


def speed_pass(ds: Dataset, info: SpeedInfo, kernels: Sequence[Kernel], cell: float,
               progress: Callable[[str], None] | None = None,
               columns: Mapping[Kernel, tuple[int, int] | None] | None = None,
               threads: int = 0) -> CGPass:
    """Stream every run of one speed into the grids of ``kernels`` (one read of the rows);
    ``columns[kernel]`` restricts a kernel's grid to the cells ix ∈ [lo, hi] (default: every
    cell). Row groups are the tasks, ``threads`` at once (0: all cores); each gives its own
    sums, added in row-group order, so the result does not depend on the thread count."""
    if not (isinstance(threads, int) and 0 <= threads <= 256):
        raise ConfigError(f"threads = {threads!r}: allowed an integer from 0 (all cores) to 256")
    t0 = time.perf_counter()
    d = info.mean_diameter
    widest = max(k.support for k in kernels)
    pad = math.ceil((widest + 2.0 * info.max_radius_d) / cell) + 2
    half = math.ceil((info.drum_radius / d + info.max_radius_d) / cell) + pad
    st = _Setup(info, cell, half, tuple(kernels), {k: (columns or {}).get(k) for k in kernels})
    grains_files = ds.files("grains", info.rpm)
    contact_files = ds.files("contacts", info.rpm)
    tasks: list[tuple[str, Path, int, int]] = []
    radii: dict[int, np.ndarray] = {}
    for run in info.runs:
        mine = [f for f in grains_files if run_of_part(f) == run]
        theirs = [f for f in contact_files if run_of_part(f) == run]
        if not theirs:
            raise DatasetError(_no_contacts(ds, info.rpm, run))
        radii[run] = _radii(mine, ds)
        for kind, files in (("grains", mine), ("contacts", theirs)):
            for path in files:
                groups = ds.footers.parquet_file(path).num_row_groups
                tasks.extend((kind, path, g, run) for g in range(groups))
    if progress is not None:
        labels = ", ".join(k.label for k in kernels)
        progress(f"rpm={rpm_label(info.rpm)}: coarse-graining ({labels}; {len(tasks)} row "
                 "groups)")

    def one(task: tuple[str, Path, int, int]) -> tuple[dict[Kernel, CGGrid], np.ndarray | None,
                                                       int]:
        kind, path, group, run = task
        if kind == "grains":
            return _grain_task(st, _read(ds, path, group, ("radius", "x", "y", "vx", "vy")))
        grids, rows = _contact_task(st, _read(ds, path, group, CONTACT_COLUMNS), radii[run],
                                    path.parent)
        return grids, None, rows

    total = st.grids()
    counts = np.zeros(CGGrid(cell, half, lazy=True).size)
    rows = {"grains": 0, "contacts": 0}
    workers = max(1, min(len(tasks), threads or os.cpu_count() or 1))
    # numpy, scipy's sparse products and the Parquet reader release the GIL in their loops.
    # At most 2 × workers tasks are in flight (memory: that many row groups and partial grids),
    # and they are added in task order, so the sums do not depend on the thread count.
    window: deque[tuple[str, Future[tuple[dict[Kernel, CGGrid], np.ndarray | None, int]]]]
    window = deque()

    def consume() -> None:
        kind, fut = window.popleft()
        grids, n, r = fut.result()
        for k, g in grids.items():
            total[k].add(g)
        if n is not None:
            counts[:] += n
        rows[kind] += r

    with ThreadPoolExecutor(max_workers=workers) as pool:
        for task in tasks:
            window.append((task[0], pool.submit(one, task)))
            if len(window) >= 2 * workers:
                consume()
        while window:
            consume()
    for g in total.values():
        g.sums["n"] = counts.copy()
    return CGPass(info, cell, total, float(info.n_frames), rows["grains"], rows["contacts"],
                  time.perf_counter() - t0)


def _derive_grid(p: CGPass, kernel: Kernel, convention: str, nu_min: float,
                 min_samples: float) -> dict[str, np.ndarray]:
    g = p.grids[kernel]
    grid = {k: g.grid2d(k) for k in CG_SUMS}
    for k in OVERLAP_COLUMNS:  # no overlaps to spread: ν is Σ π r² φ already
        grid[k] = np.zeros_like(grid["m"])
    return derive(grid, p.n_frames, p.info, p.cell, convention=convention, nu_min=nu_min,
                  min_samples=min_samples)


def cg_table(p: CGPass, kernel: Kernel, *, convention: str = "study", nu_min: float = 0.1,
             min_samples: float = 1) -> pl.DataFrame:
    """The fields of ``kernel`` on the cells, the columns of fields.parquet's Eulerian part
    (docs/dataset.md), for the cells whose centre is inside the drum (+ half a cell) and that
    hold a grain centre or some volume fraction."""
    f = _derive_grid(p, kernel, convention, nu_min, min_samples)
    g = p.grids[kernel]
    o = np.arange(-g.half, g.half + 1)
    ix, iz = np.meshgrid(o, o, indexing="ij")
    inside = np.hypot(ix, iz) * p.cell <= p.info.drum_radius / p.info.mean_diameter + 0.5 * p.cell
    keep = inside & ((f["n_samples"] > 0) | (f["nu"] > 1e-9))
    cols: dict[str, Any] = {
        "rpm": np.full(int(keep.sum()), p.info.rpm),
        "ix": ix[keep].astype(np.int32), "iz": iz[keep].astype(np.int32),
        "x_d": ix[keep] * p.cell, "z_d": iz[keep] * p.cell,
        "n_samples": f["n_samples"][keep].astype(np.int64),
    }
    for name in FIELD_COLUMNS[6:]:
        cols[name] = f[name][keep].astype(float)
    return pl.DataFrame(cols).select(FIELD_COLUMNS)


def momentum_balance(p: CGPass, kernel: Kernel) -> dict[str, np.ndarray]:
    """The terms of the steady momentum balance ∇·σ + ρg + b = ρ Du/Dt = ∇·(ρ u u) on the grid,
    in the lab frame (the flow is steady there) and analysis-frame components, N/m³ (2D: N/m per
    m²): ``div_sigma_{x,z}`` (σ = σᶜ + σᵏ, the contact stress unsymmetrised, divergence on its
    first (branch) index, σᵏ from lab-frame fluctuations), ``rho_g_{x,z}``, ``wall_{x,z}`` (b,
    the walls' force density, 0 farther than the kernel's reach from the wall), ``rho_dudt_{x,z}``
    (∇·(ρ u u), lab u), by centred differences of spacing ``cell``; ``rho`` and ``nu`` too."""
    g = p.grids[kernel]
    s = {k: g.grid2d(k) for k in CG_SUMS}
    info = p.info
    norm = p.n_frames * (p.cell * info.mean_diameter) ** 2
    h = p.cell * info.mean_diameter
    rho = s["m"] / norm
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = np.where(s["m"] > 0, s["m_ux_lab"] / s["m"], 0.0)
        uz = np.where(s["m"] > 0, s["m_uz_lab"] / s["m"], 0.0)
    conv = {"xx": rho * ux * ux, "xz": rho * ux * uz, "zz": rho * uz * uz}
    kin = {k: -(s["mv_" + k] / norm - conv[k]) for k in conv}
    sig = {"xx": s["s_xx"] / norm + kin["xx"], "xz": s["s_xz"] / norm + kin["xz"],
           "zx": s["s_zx"] / norm + kin["xz"], "zz": s["s_zz"] / norm + kin["zz"]}

    def dx(a: np.ndarray) -> np.ndarray:
        return np.asarray(np.gradient(a, h, axis=0))

    def dz(a: np.ndarray) -> np.ndarray:
        return np.asarray(np.gradient(a, h, axis=1))

    e_x, e_z = info.basis()
    return {
        "rho": rho,
        "nu": s["area"] / (p.n_frames * p.cell**2),
        "div_sigma_x": dx(sig["xx"]) + dz(sig["zx"]),
        "div_sigma_z": dx(sig["xz"]) + dz(sig["zz"]),
        "rho_g_x": rho * (-info.gravity * float(e_x[1])),
        "rho_g_z": rho * (-info.gravity * float(e_z[1])),
        "wall_x": s["b_x"] / norm,
        "wall_z": s["b_z"] / norm,
        "rho_dudt_x": dx(conv["xx"]) + dz(conv["xz"]),
        "rho_dudt_z": dx(conv["xz"]) + dz(conv["zz"]),
    }


def require_contacts(ds: Dataset, speeds: Sequence[float] | None = None) -> None:
    """DatasetError (one line) unless every complete run (of ``speeds``, default all) has a
    contacts table."""
    for rpm in select_speeds(ds.speeds, speeds):
        runs = {run_of_part(f) for f in ds.files("contacts", rpm)}
        for run in ds.runs_of(rpm):
            if run not in runs:
                raise DatasetError(_no_contacts(ds, rpm, run))


def _no_contacts(ds: Dataset, rpm: float, run: int) -> str:
    return (f"{ds.root}: rpm={rpm_label(rpm)} run={run} has no contacts table: kernel "
            "coarse-graining spreads each contact's stress along its branch vector (record "
            "it with `drumrheo simulate --contacts`)")
