"""Grain-scale Eulerian fields: additive sums per (speed, run, cell), streamed over the rows.

Every step that touches rows runs in one of two kernels (below) that stream over the Parquet files
of one speed, row group by row group, so memory grows with cells × runs, never with rows:

1. *surface pass* (columns x, y, radius): per frame, the bed's mass and first moments; per lab
   cell, the grain area. The bed centroid gives a first estimate of the free surface (for a flat
   surface the centroid of the circular segment lies on the chord's perpendicular through the
   drum centre, whatever the fill); the line where the time-averaged ν falls to half its bulk
   value then corrects it (the definition of PHYSICS.md §4).
2. *field pass*: rotation into the analysis frame (e_x down the mean surface, e_z out of the bed,
   lengths in d), drum-frame velocity v − Ω ẑ × x, cell assignment, exact disk–cell overlap areas,
   and sums of mass, momentum, momentum flux and contact moment per (run, cell).

Derived quantities (velocities, stresses, gradients, μ, I, …) come afterwards, on the grid, in
:mod:`drumrheo.tensors`. Sums are kept per run so that confidence intervals can resample runs.

Exact overlap without exploding rows. Cells are squares of side c (in d) centred on multiples of
c, so the cell of a grain contains its centre, and a disk of radius r < c reaches at most the
eight neighbours. With h_l, h_r, h_d, h_u the distances from the centre to the four edges of its
own cell, the disk's area beyond an edge at distance h is the circular segment
seg(h) = r² acos(h/r) − h √(r² − h²) (0 for h ≥ r), and the area beyond two edges (a corner at
distances a, b ≥ 0 inside the disk, a² + b² < r²) is
K(a, b) = ½[seg(a) + seg(b)] + a b − π r²/4 (the integral ∫ₐ^√(r²−b²) (√(r²−t²) − b) dt in
closed form). The nine overlaps are then corners K, edges seg − K − K and the remainder for the
own cell, so they add up to π r² to round-off. Only these eight primitives are summed per cell;
numpy shifts them onto the neighbours. Each row costs four acos, no explode.

Two kernels do the row-level work of both passes, with the same formulas:
``kernel="native"`` (the default) is the compiled accumulate kernel of rust/field_sums.rs, which
reads the Parquet files itself (projected columns, one work item per row group, partial sums
merged in a fixed order, so its result does not depend on the number of threads);
``kernel="polars"`` is the polars-expression reference below. They agree to the round-off of the
summation order (tests/test_field_kernels.py). What follows the sums is shared. The native kernel
takes ~100 ns of CPU a grain-row for both passes on the recorder's files (~15 M rows/s on this
2-core machine, benchmarks/analysis.py), the polars one ~435 ns.

Where the time goes in the polars kernel (CPU per grain-row on the shared 2-core machine, 50 M rows
of the recorder's zstd-1 + BYTE_STREAM_SPLIT files; benchmarks/analysis.py): decoding the nine
columns ~145 ns (zstd ~95, byte-stream-split ~40; snappy files decode in ~25), the overlap
expressions ~105 ns (four acos are only ~16 of it: polars pays ~1.5 ns per elementwise pass, so the
formulas are written for few passes), the group_by ~3.5 ns per summed column (21 columns), the
surface pass ~65 ns (it decodes x, y, radius once more: the field pass needs its angle). Hence: the
field pass sums lab-frame components with weight r² and projects them onto e_x, e_z per *cell*
afterwards (linear, so the same sums to round-off) instead of per row; cells are grouped on one
Int64 key, which polars hashes ~2× faster than three key columns; one query per run keeps the group
tables small enough for the cache.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from drumrheo.dataset import HIVE_SCHEMA, Dataset, open_dataset, rpm_label
from drumrheo.errors import DatasetError

# Per-(run, cell) sums of the field pass, in this order. Lengths in d, areas in d², masses kg/m,
# velocities m/s, moments N. "ux", "uz": drum frame; "_lab": lab frame, both projected on e_x, e_z.
SUM_COLUMNS = (
    "n",  # grain centres in the cell (samples)
    "m",
    "m_ux",
    "m_uz",
    "m_ux_lab",
    "m_uz_lab",
    "m_ux_ux",
    "m_ux_uz",
    "m_uz_uz",
    "s_xx",
    "s_xz",
    "s_zx",
    "s_zz",
    "area",  # Σ π r² of grains centred in the cell (centre binning)
    "seg_l",
    "seg_r",
    "seg_d",
    "seg_u",
    "k_ld",
    "k_lu",
    "k_rd",
    "k_ru",
)

GRAIN_COLUMNS = ("frame", "radius", "x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy")


def _collect(lf: pl.LazyFrame) -> pl.DataFrame:
    # the streaming engine processes the files in morsels: memory ∝ groups, not rows
    return lf.collect(engine="streaming")


def _collect_all(lfs: Sequence[pl.LazyFrame]) -> list[pl.DataFrame]:
    return pl.collect_all(list(lfs), engine="streaming")


# --- the analysis frame -------------------------------------------------------------------------


def analysis_basis(surface_angle_deg: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (e_x, e_z) of the analysis frame, in lab components.

    ``surface_angle_deg`` is the signed lab angle α of the mean free surface (the line's direction
    measured counter-clockwise from +x, in (−90°, 90°]); it is positive for a counter-clockwise
    drum, whose bed is carried up on the +x side. e_z = (−sin α, cos α) points out of the bed;
    e_x is the line's direction that goes downhill (negative y component). For a level surface the
    sense of rotation decides: the flow goes toward −x when Ω ≥ 0. For Ω > 0 the pair (e_x, e_z)
    is left-handed; components are projections, so this does not matter (DESIGN.md).
    """
    a = math.radians(surface_angle_deg)
    t = np.array([math.cos(a), math.sin(a)])
    e_z = np.array([-math.sin(a), math.cos(a)])
    downhill_is_minus_t = t[1] > 0 or (t[1] == 0 and omega >= 0)
    e_x = -t if downhill_is_minus_t else t
    return e_x, e_z


def _wrap_line_angle(deg: float) -> float:
    """A line's direction angle wrapped into (−90°, 90°]."""
    return 90.0 - ((90.0 - deg) % 180.0)


# --- exact disk–cell overlap (polars expressions) ----------------------------------------------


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


def spread_overlaps(sums: dict[str, np.ndarray]) -> np.ndarray:
    """Σ area per cell from the primitives summed per *centre* cell, on a grid padded by one.

    ``sums[name]`` are 2-D arrays indexed [ix, iz] that already include a one-cell border. Returns
    the total overlap area of every cell (d²).
    """
    kld, klu, krd, kru = sums["k_ld"], sums["k_lu"], sums["k_rd"], sums["k_ru"]
    sl, sr, sd, su = sums["seg_l"], sums["seg_r"], sums["seg_d"], sums["seg_u"]
    own = sums["area"] - sl - sr - sd - su + kld + klu + krd + kru
    out = own.copy()
    # (offset in ix, offset in iz) → the area a centre cell gives to that neighbour
    parts = {
        (-1, -1): kld,
        (-1, 1): klu,
        (1, -1): krd,
        (1, 1): kru,
        (-1, 0): sl - kld - klu,
        (1, 0): sr - krd - kru,
        (0, -1): sd - kld - krd,
        (0, 1): su - klu - kru,
    }
    nx, nz = own.shape
    for (dx, dz), arr in parts.items():
        src = arr[max(0, -dx) : nx - max(0, dx), max(0, -dz) : nz - max(0, dz)]
        out[max(0, dx) : nx - max(0, -dx), max(0, dz) : nz - max(0, -dz)] += src
    return out


# --- per-speed parameters ---------------------------------------------------------------------


@dataclass
class SpeedInfo:
    """What the field pass of one speed needs and what it measured."""

    rpm: float
    omega: float  # rad/s, CCW positive
    density: float  # kg/m³
    mean_diameter: float  # m
    drum_radius: float  # m
    gravity: float
    runs: list[int]
    frames_per_run: dict[int, int]
    surface_angle_deg: float = float("nan")
    surface_angle_centroid_deg: float = float("nan")
    max_radius_d: float = float("nan")
    extent_d: float = float("nan")  # max |x|, |y| of the grain centres (d, lab), from pass 1
    # native kernel only: CPU seconds per pass, {"surface"|"fields": {"decode_s", "kernel_s",
    # "items", "arrow_items"}} (rust/field_sums.rs `PassTiming`)
    timing: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return sum(self.frames_per_run.values())

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        return analysis_basis(self.surface_angle_deg, self.omega)

    def to_json(self) -> dict[str, Any]:
        return {
            "rpm": self.rpm,
            "omega": self.omega,
            "density": self.density,
            "mean_diameter": self.mean_diameter,
            "drum_radius": self.drum_radius,
            "gravity": self.gravity,
            "runs": self.runs,
            "frames_per_run": {str(k): v for k, v in self.frames_per_run.items()},
            "surface_angle_deg": self.surface_angle_deg,
            "surface_angle_centroid_deg": self.surface_angle_centroid_deg,
            "max_radius_d": self.max_radius_d,
        }


def _speed_info(ds: Dataset, rpm: float) -> SpeedInfo:
    runs = ds.runs_of(rpm)
    metas = [ds.metadata(rpm, r) for r in runs]
    first = metas[0]
    for k in ("omega", "density", "mean_diameter", "drum_radius", "gravity"):
        values = {float(m[k]) for m in metas}
        if len(values) > 1:
            raise DatasetError(
                f"{ds.root}: runs of rpm={rpm_label(rpm)} disagree on '{k}' ({sorted(values)})"
            )
    return SpeedInfo(
        rpm=rpm,
        omega=float(first["omega"]),
        density=float(first["density"]),
        mean_diameter=float(first["mean_diameter"]),
        drum_radius=float(first["drum_radius"]),
        gravity=float(first["gravity"]),
        runs=runs,
        frames_per_run={},
    )


# --- pass 1: the free surface -----------------------------------------------------------------


def _surface_pass(ds: Dataset, info: SpeedInfo) -> tuple[pl.DataFrame, pl.DataFrame]:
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
    frames, grid = _collect_all([per_run, lab_grid])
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


def _run_of(path: Path) -> int:
    return int(path.parent.name.split("=", 1)[1])


def _surface_pass_native(ds: Dataset, info: SpeedInfo, threads: int
                         ) -> tuple[pl.DataFrame, pl.DataFrame]:
    """:func:`_surface_pass` by the compiled kernel (rust/field_sums.rs), same tables."""
    from drumrheo import _core

    files = ds.files("grains", info.rpm)
    d = info.mean_diameter
    out = _core.surface_sums([str(f) for f in files], [_run_of(f) for f in files], d,
                             threads=threads)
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


def _half_nu_surface(
    grid: pl.DataFrame, n_frames: int, alpha0_deg: float, omega: float, radius_d: float
) -> float | None:
    """Refine the surface angle: fit the line where the smoothed lab ν falls to half its bulk
    value, sampled along the normals of the first estimate. None if it cannot be found."""
    from scipy import ndimage

    jx = grid["jx"].to_numpy()
    jy = grid["jy"].to_numpy()
    x0, y0 = int(jx.min()) - 3, int(jy.min()) - 3
    nu = np.zeros((int(jx.max()) - x0 + 4, int(jy.max()) - y0 + 4))
    nu[jx - x0, jy - y0] = grid["area_d2"].to_numpy() / n_frames
    nu = ndimage.gaussian_filter(nu, sigma=1.0, mode="constant")
    e_x, e_z = analysis_basis(alpha0_deg, omega)

    def sample(xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        px = xs * e_x[0] + zs * e_z[0]
        py = xs * e_x[1] + zs * e_z[1]
        return np.asarray(
            ndimage.map_coordinates(nu, [px - x0, py - y0], order=1, mode="constant")
        )

    zs = np.arange(radius_d, -radius_d, -0.25)
    deep = sample(np.zeros(1), np.array([-0.5 * radius_d]))[0]
    bulk = float(np.median(sample(np.linspace(-0.3, 0.3, 7) * radius_d,
                                  np.full(7, -0.5 * radius_d))))
    bulk = max(bulk, deep)
    if not bulk > 0:
        return None

    def crossing(xc: float) -> float | None:
        prof = sample(np.full(zs.shape, xc), zs)
        above = np.nonzero(prof >= 0.5 * bulk)[0]
        if len(above) == 0 or above[0] == 0:
            return None
        k = int(above[0])
        f0, f1 = prof[k - 1], prof[k]
        return float(zs[k - 1] + (0.5 * bulk - f0) / (f1 - f0) * (zs[k] - zs[k - 1]))

    z_mid = crossing(0.0)
    if z_mid is None or abs(z_mid) >= radius_d:
        return None
    half_chord = math.sqrt(radius_d**2 - z_mid**2)
    xs_fit, zs_fit = [], []
    for xc in np.arange(-0.6 * half_chord, 0.6 * half_chord + 1e-9, 0.5):
        zc = crossing(float(xc))
        if zc is not None:
            xs_fit.append(float(xc))
            zs_fit.append(zc)
    if len(xs_fit) < 5:
        return None
    slope = float(np.polyfit(xs_fit, zs_fit, 1)[0])
    direction = e_x + slope * e_z
    return _wrap_line_angle(math.degrees(math.atan2(direction[1], direction[0])))


KERNELS = ("native", "polars")


def _check_kernel(kernel: str) -> None:
    if kernel not in KERNELS:
        raise ValueError(f"kernel: expected one of {', '.join(KERNELS)}, got {kernel!r}")


def measure_surface(ds: Dataset, info: SpeedInfo, *, kernel: str = "native", threads: int = 0
                    ) -> SpeedInfo:
    """Fill ``info`` with frames per run, the largest radius and the measured surface angle.

    ``kernel`` does the row-level work: ``"native"`` (compiled, ``threads`` threads, 0 = all
    cores) or ``"polars"`` (the reference expressions)."""
    _check_kernel(kernel)
    if kernel == "native":
        frames, grid = _surface_pass_native(ds, info, threads)
    else:
        frames, grid = _surface_pass(ds, info)
    info.frames_per_run = {
        int(run): int(n) for run, n in frames.sort("run").select("run", "frames").iter_rows()
    }
    info.max_radius_d = float(grid["r_max_d"].max())  # type: ignore[arg-type]
    # lab cells of side d centred on multiples of d: |x|/d < |j| + 1/2
    jmax = max(grid["jx"].abs().max(), grid["jy"].abs().max())  # type: ignore[type-var]
    info.extent_d = float(jmax) + 1.0  # type: ignore[arg-type]
    a, ax, ay = (float(grid[c].sum()) for c in ("area_d2", "ax", "ay"))
    cx, cy = ax / a, ay / a
    if math.hypot(cx, cy) < 1e-12 * info.drum_radius:
        raise DatasetError(
            f"rpm={rpm_label(info.rpm)}: the bed's centroid is at the drum centre; the free "
            "surface cannot be located"
        )
    # e_z = −centroid direction = (−sin α, cos α)
    alpha0 = _wrap_line_angle(math.degrees(math.atan2(cx, -cy)))
    info.surface_angle_centroid_deg = alpha0
    refined = _half_nu_surface(
        grid, info.n_frames, alpha0, info.omega, info.drum_radius / info.mean_diameter
    )
    info.surface_angle_deg = alpha0 if refined is None else refined
    return info


# --- pass 2: the field sums -------------------------------------------------------------------


OVERLAP_COLUMNS = ("seg_l", "seg_r", "seg_d", "seg_u", "k_ld", "k_lu", "k_rd", "k_ru")

# Row-level sums of the field pass (``_RAW_COLUMNS``), lab components, weights r² (m² per unit
# thickness): w = v − Ω ẑ × x is the drum-frame velocity. Everything linear in the basis vectors
# or in ρπ is applied to the *sums* afterwards (:func:`_sums_from_raw`), on one row per cell
# instead of one per grain: the projections onto e_x, e_z, the mass factor ρπ and the grain area
# π r²/d². Mathematically the same sums as SUM_COLUMNS; only round-off differs.
_RAW_COLUMNS = (
    "n", "r2", "r2_wx", "r2_wy", "r2_vx", "r2_vy", "r2_wx_wx", "r2_wx_wy", "r2_wy_wy",
    "sxx", "sxy", "syx", "syy",
)  # fmt: skip

# A single Int64 group key (run, ix, iz) is about twice as fast in the polars group_by as three
# key columns (which it row-encodes); ix, iz must then fit in ±2^20 cells and run in [0, 2^20).
_KEY_HALF = 1 << 20
_KEY_BITS = 21


def _single_key_ok(info: SpeedInfo, cell: float) -> bool:
    if not math.isfinite(info.extent_d) or not info.runs:
        return False
    reach = math.sqrt(2.0) * info.extent_d / cell + 2.0  # |ix|, |iz| after any rotation
    return reach < _KEY_HALF - 1 and min(info.runs) >= 0 and max(info.runs) < _KEY_HALF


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
    :func:`_sums_from_raw` turns its collected result into SUM_COLUMNS.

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
        half = float(_KEY_HALF)
        cell_key = ((ixf + half) * float(1 << _KEY_BITS) + (izf + half)).cast(pl.Int64)
        keys: list[str] = ["key"]
        rows = rows.with_columns(
            (pl.col("run").cast(pl.Int64) * (1 << (2 * _KEY_BITS)) + cell_key).alias("key"))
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


def _field_sums_native(files: Sequence[Path], info: SpeedInfo, cell: float, exact: bool,
                       threads: int) -> pl.DataFrame:
    """The collected result of :func:`field_sums_query` (columns run, ix, iz, then the raw sums),
    by the compiled kernel of rust/field_sums.rs, sorted by run, ix, iz."""
    from drumrheo import _core

    e_x, e_z = info.basis()
    out = _core.field_sums(
        [str(f) for f in files], [_run_of(f) for f in files], info.mean_diameter, info.omega,
        (float(e_x[0]), float(e_x[1])), (float(e_z[0]), float(e_z[1])), cell, exact=exact,
        threads=threads,
    )
    info.timing["fields"] = out["timing"]
    raw = pl.DataFrame({k: out[k] for k in ("run", "ix", "iz", *_RAW_COLUMNS, *OVERLAP_COLUMNS)})
    return raw.with_columns(pl.col("n").cast(pl.UInt32))


def _sums_from_raw(raw: pl.DataFrame, info: SpeedInfo, exact: bool) -> pl.DataFrame:
    """SUM_COLUMNS per (run, ix, iz) from the raw sums of :func:`field_sums_query` (one row per
    cell: projections on e_x, e_z, the factor ρπ of the mass, π r²/d² of the area)."""
    if "key" in raw.columns:
        half, bits = _KEY_HALF, _KEY_BITS
        key = pl.col("key")
        raw = raw.with_columns(
            (key // (1 << (2 * bits))).alias("run"),
            ((key // (1 << bits)) % (1 << bits) - half).cast(pl.Int32).alias("ix"),
            (key % (1 << bits) - half).cast(pl.Int32).alias("iz"),
        )
    e_x, e_z = info.basis()
    (ax, ay), (bx, by) = (float(v) for v in e_x), (float(v) for v in e_z)
    rho_pi = info.density * math.pi
    c = {k: pl.col(k) for k in _RAW_COLUMNS}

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


@dataclass
class CellSums:
    """Additive sums per (rpm, run, ix, iz) and what each speed's pass measured."""

    sums: pl.DataFrame
    speeds: dict[float, SpeedInfo]
    cell: float
    source: str
    rows: int = 0
    extras: dict[str, Any] = field(default_factory=dict)

    def of_speed(self, rpm: float) -> pl.DataFrame:
        return self.sums.filter(pl.col("rpm") == rpm)


def accumulate(
    dataset: str | Path | Dataset,
    cell: float = 1.0,
    *,
    surface_angle_deg: float | dict[float, float] | None = None,
    nu_binning: str = "exact",
    progress: Callable[[str], None] | None = None,
    kernel: str = "native",
    threads: int = 0,
) -> CellSums:
    """Stream the grains of every complete run into per-(rpm, run, cell) sums.

    ``surface_angle_deg`` overrides the measured surface (one angle, or one per speed); by default
    it is measured from the data (see :func:`measure_surface`). ``nu_binning`` is ``"exact"``
    (disk–cell overlap areas) or ``"centre"`` (each grain's area in the cell of its centre).
    ``kernel`` is ``"native"`` (the compiled kernel; ``threads`` threads, 0 = all cores; the
    result does not depend on it) or ``"polars"`` (the reference expressions).
    """
    _check_kernel(kernel)
    if not (isinstance(threads, int) and 0 <= threads <= 256):
        raise ValueError(f"threads: expected 0 (all cores) to 256, got {threads!r}")
    if nu_binning not in ("exact", "centre"):
        raise ValueError(f"nu_binning: expected 'exact' or 'centre', got {nu_binning!r}")
    exact = nu_binning == "exact"
    if not (cell > 0 and math.isfinite(cell)):
        raise ValueError(f"cell: expected a positive cell side in mean diameters, got {cell!r}")
    ds = open_dataset(dataset)
    tables = []
    speeds: dict[float, SpeedInfo] = {}
    rows = 0
    for rpm in ds.speeds:
        if progress is not None:
            progress(f"rpm={rpm_label(rpm)}: surface")
        info = measure_surface(ds, _speed_info(ds, rpm), kernel=kernel, threads=threads)
        if surface_angle_deg is not None:
            info.surface_angle_deg = float(
                surface_angle_deg[rpm] if isinstance(surface_angle_deg, dict)
                else surface_angle_deg
            )
        if exact and not info.max_radius_d < cell:
            raise ValueError(
                f"cell: {cell} d is not larger than the largest grain radius "
                f"({info.max_radius_d:.3f} d); exact overlaps need cell > r_max"
            )
        if progress is not None:
            progress(f"rpm={rpm_label(rpm)}: fields")
        # one streamed query per run: the group_by's tables then hold one run's cells
        # (~1.5k for the paper drum instead of 20 × that), which keeps them in cache (−7 % CPU
        # a row at 15 runs); memory still grows with cells only
        files = ds.files("grains", rpm)
        if kernel == "native":
            raw = _field_sums_native(files, info, cell, exact, threads)
        else:
            raws = []
            for run in info.runs:
                mine = [str(f) for f in files if _run_of(f) == run]
                if not mine:
                    continue
                lf = pl.scan_parquet(mine, hive_partitioning=True, hive_schema=HIVE_SCHEMA)
                raws.append(_collect(field_sums_query(lf, info, cell, exact=exact)))
            raw = pl.concat(raws)
        part = _sums_from_raw(raw, info, exact)
        rows += int(part["n"].sum())
        tables.append(part.with_columns(pl.lit(rpm, pl.Float64).alias("rpm")))
        speeds[rpm] = info
    sums = pl.concat(tables).select("rpm", "run", "ix", "iz", *SUM_COLUMNS).sort(
        "rpm", "run", "ix", "iz"
    )
    return CellSums(sums=sums, speeds=speeds, cell=cell, source=str(ds.root), rows=rows,
                    extras={"nu_binning": nu_binning, "kernel": kernel})


# --- the public entry point -------------------------------------------------------------------


@dataclass
class GrainScaleFields:
    """The fields of every speed (``fields``: one row per speed × cell, DESIGN.md columns) and the
    per-run sums they were derived from (``sums``)."""

    fields: pl.DataFrame
    sums: CellSums
    convention: str
    nu_min: float
    min_samples: int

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
        }

    def write(self, path: str | Path) -> Path:
        import json

        import pyarrow.parquet as pq

        table = self.fields.to_arrow()
        meta = dict(table.schema.metadata or {})
        meta[b"drumrheo"] = json.dumps(self.metadata()).encode()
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
) -> GrainScaleFields:
    """Grain-scale Eulerian fields of every speed of a dataset (PHYSICS.md §4).

    ``cell`` is the cell side in mean diameters; ``strain_rate_convention`` is ``"study"``
    (γ̇ = ½(∇u + ∇uᵀ), |γ̇ᵈ| = |du_x/dz|/2 in simple shear) or ``"jop"`` (no ½); cells with
    ν < ``nu_min`` or fewer than ``min_samples`` grain centres are masked for gradients.
    ``kernel`` does the row-level work: ``"native"`` (compiled, rust/field_sums.rs; ``threads``
    threads, 0 = all cores) or ``"polars"`` (the reference expressions); see :func:`accumulate`.
    """
    from drumrheo.tensors import fields_table

    if strain_rate_convention not in ("study", "jop"):
        raise ValueError(
            f"strain_rate_convention: expected 'study' or 'jop', got {strain_rate_convention!r}"
        )
    sums = accumulate(dataset, cell, surface_angle_deg=surface_angle_deg, nu_binning=nu_binning,
                      progress=progress, kernel=kernel, threads=threads)
    table = fields_table(sums, convention=strain_rate_convention, nu_min=nu_min,
                         min_samples=min_samples)
    return GrainScaleFields(table, sums, strain_rate_convention, nu_min, min_samples)
