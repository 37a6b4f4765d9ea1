"""The additive sums of the analysis, per (speed, run, cell): the leaf of `drumrheo.fields`.

Only additive quantities are accumulated over rows (mass, momentum, momentum flux, contact moment,
the exact overlap primitives); everything derived comes afterwards on the grid, in
`drumrheo.fields.tensors`. Sums are kept per run so that confidence intervals can resample runs.
Both kernels (`drumrheo.fields.native`, `drumrheo.fields.reference`) produce the raw sums
``RAW_COLUMNS`` + ``OVERLAP_COLUMNS`` per (run, ix, iz); `drumrheo.fields.accumulate` turns them
into ``SUM_COLUMNS``.

Exact overlap without exploding rows. Cells are squares of side c (in d) centred on multiples of
c, so the cell of a grain contains its centre, and a disk of radius r < c reaches at most the
eight neighbours. With h_l, h_r, h_d, h_u the distances from the centre to the four edges of its
own cell, the disk's area beyond an edge at distance h is the circular segment
seg(h) = r² acos(h/r) − h √(r² − h²) (0 for h ≥ r), and the area beyond two edges (a corner at
distances a, b ≥ 0 inside the disk, a² + b² < r²) is
K(a, b) = ½[seg(a) + seg(b)] + a b − π r²/4 (the integral ∫ₐ^√(r²−b²) (√(r²−t²) − b) dt in
closed form). The nine overlaps are then corners K, edges seg − K − K and the remainder for the
own cell, so they add up to π r² to round-off. Only these eight primitives are summed per cell;
`spread_overlaps` shifts them onto the neighbours. Each row costs four acos, no explode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

from drumrheo.data.frame import analysis_basis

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

OVERLAP_COLUMNS = ("seg_l", "seg_r", "seg_d", "seg_u", "k_ld", "k_lu", "k_rd", "k_ru")

# Row-level sums of the field pass (``RAW_COLUMNS``), lab components, weights r² (m² per unit
# thickness): w = v − Ω ẑ × x is the drum-frame velocity. Everything linear in the basis vectors
# or in ρπ is applied to the *sums* afterwards (`drumrheo.fields.accumulate.sums_from_raw`), on
# one row per cell instead of one per grain: the projections onto e_x, e_z, the mass factor ρπ
# and the grain area π r²/d². Mathematically the same sums as SUM_COLUMNS; only round-off
# differs.
RAW_COLUMNS = (
    "n", "r2", "r2_wx", "r2_wy", "r2_vx", "r2_vy", "r2_wx_wx", "r2_wx_wy", "r2_wy_wy",
    "sxx", "sxy", "syx", "syy",
)  # fmt: skip


#: The kernels that compute the raw sums: the compiled one (rust/fields/src/field_sums) and the
#: polars reference expressions. They agree to the round-off of the summation order.
KERNELS = ("native", "polars")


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
    # "items"}} (rust/fields/src/field_sums `PassTiming`)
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

