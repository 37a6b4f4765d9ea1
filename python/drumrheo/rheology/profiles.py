"""The x = 0 slice (docs/physics.md §5): surface, flowing layer, linear and exponential fits.

Definitions, all on the x = 0 column of cells (centre |x| < d/2 for cells of 1 d) and lengths in d:

- surface z_s: where ν, scanned from the top, first rises to half its bulk value (the median of ν
  over the deeper half of the bed), interpolated linearly;
- bed/flow interface z_0: the first sign change of the *lab* velocity u_x below the surface
  (downhill flow above, the bed carried uphill by the drum below), interpolated linearly;
- flowing-layer thickness h = z_s − z_0;
- linear fit u_x = a + b z of the drum-frame velocity over z_0 ≤ z ≤ z_s;
- creeping layer: below z_0 the drum-frame u_x decays as exp(z/ξ); ξ by a least-squares line
  through ln u_x over the contiguous cells below z_0 where u_x > 0 and above ``creep_floor``
  times its value at z_0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl


def x0_slice(fields: pl.DataFrame) -> pl.DataFrame:
    """Cells of the column through the drum centre (ix = 0), sorted by speed and height."""
    return fields.filter(pl.col("ix") == 0).sort("rpm", "iz")


def surface_height(z: np.ndarray, nu: np.ndarray) -> float:
    """z where ν scanned downward first reaches half the bulk value (NaN if never)."""
    order = np.argsort(z)[::-1]
    z, nu = z[order], np.nan_to_num(nu[order])
    if len(z) < 3:
        return math.nan
    bulk = float(np.median(nu[len(nu) // 2 :]))
    if not bulk > 0:
        return math.nan
    half = 0.5 * bulk
    hits = np.nonzero(nu >= half)[0]
    if len(hits) == 0:
        return math.nan
    k = int(hits[0])
    if k == 0:
        return float(z[0])
    return float(z[k - 1] + (half - nu[k - 1]) / (nu[k] - nu[k - 1]) * (z[k] - z[k - 1]))


def interface_height(z: np.ndarray, ux_lab: np.ndarray, z_s: float) -> float:
    """The first downward sign change (+ above, − below) of the lab u_x below z_s."""
    order = np.argsort(z)[::-1]
    z, u = z[order], ux_lab[order]
    ok = np.isfinite(u) & (z <= z_s + 0.5)
    z, u = z[ok], u[ok]
    for k in range(1, len(z)):
        if u[k - 1] > 0 and u[k] <= 0:
            return float(z[k - 1] - u[k - 1] / (u[k] - u[k - 1]) * (z[k] - z[k - 1]))
    return math.nan


def creep_length(z: np.ndarray, ux: np.ndarray, z0: float, creep_floor: float = 1e-3,
                 min_points: int = 3) -> tuple[float, float]:
    """(ξ, u at z0) of u_x ∝ exp(z/ξ) below z0 (NaN if too few positive points)."""
    order = np.argsort(z)[::-1]
    z, u = z[order], ux[order]
    below = np.nonzero(z < z0)[0]
    if not np.isfinite(z0) or len(below) == 0:
        return math.nan, math.nan
    start = int(below[0])
    top = u[start]
    if not (np.isfinite(top) and top > 0):
        return math.nan, math.nan
    k = start
    while k < len(z) and np.isfinite(u[k]) and u[k] > creep_floor * top:
        k += 1
    if k - start < min_points:
        return math.nan, math.nan
    slope, intercept = np.polyfit(z[start:k], np.log(u[start:k]), 1)
    if not slope > 0:
        return math.nan, math.nan
    return float(1.0 / slope), float(math.exp(intercept + slope * z0))


def profile_fits(z: np.ndarray, nu: np.ndarray, ux: np.ndarray, ux_lab: np.ndarray,
                 creep_floor: float = 1e-3) -> dict[str, Any]:
    """All fits of one x = 0 profile (z in d, velocities m/s)."""
    z_s = surface_height(z, nu)
    z0 = interface_height(z, ux_lab, z_s) if np.isfinite(z_s) else math.nan
    out: dict[str, Any] = {
        "surface_z_d": z_s,
        "interface_z_d": z0,
        "flowing_layer_thickness_d": z_s - z0,
        "linear_fit": None,
        "creep_length_d": math.nan,
        "creep_amplitude": math.nan,
    }
    if np.isfinite(z0):
        sel = (z >= z0) & (z <= z_s) & np.isfinite(ux)
        if sel.sum() >= 2:
            b, a = np.polyfit(z[sel], ux[sel], 1)
            out["linear_fit"] = {"intercept": float(a), "slope_per_d": float(b),
                                 "z_min_d": z0, "z_max_d": z_s}
        xi, amp = creep_length(z, ux, z0, creep_floor)
        out["creep_length_d"], out["creep_amplitude"] = xi, amp
    return out
