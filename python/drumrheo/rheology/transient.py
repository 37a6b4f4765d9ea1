"""The transient test (docs/physics.md §5, "Transient test"): does μ(I) fail where the grains have
not been deformed enough since they entered the bed, and which measure of that deformation says
so better, the Eulerian δ = |γ̇ᵈ| T/2 or the Lagrangian δ_L (`drumrheo.fields.lagrangian`)?

On the bed cells (lab u_x ≤ 0: below the interface z₀ of the x = 0 profile, where the conjecture
applies and where δ_L is defined as the deformation since leaving the flow), with finite δθ, μ and
I > 0: the misalignment |δθ| and the departure |μ − μ(I)| from the law fitted at x = 0, each
against δ and against δ_L. The conjecture predicts both decrease with deformation: a negative
Spearman rank correlation (rank, so the same for δ and log δ), and smaller |δθ| where δ ≥ 1 than
where δ < 1. The measure with the more negative correlation explains the departures better.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl
from scipy import stats

from drumrheo.data.paths import rpm_label
from drumrheo.rheology.fits import jop_mu

MEASURES = {"eulerian": "deformation", "lagrangian": "deformation_lagrangian"}
RESPONSES = {"abs_dtheta": "|δθ|", "mu_departure": "|μ − μ(I, x = 0)|"}


def bed_cells(fields: pl.DataFrame, fit_x0: dict[str, Any] | None) -> pl.DataFrame:
    """The bed cells of one speed with ``abs_dtheta`` (degrees) and ``mu_departure`` (NaN
    without a law fitted at x = 0)."""
    f = fields.filter((pl.col("ux_lab") <= 0) & (pl.col("I") > 0) & pl.col("dtheta").is_not_nan()
                      & pl.col("mu").is_not_nan())
    params = [(fit_x0 or {}).get(k, {}).get("value") for k in ("mu_s", "mu_2", "I0")]
    if all(p is not None and math.isfinite(p) for p in params) and f.height:
        law = jop_mu(f["I"].to_numpy(), *params)
        dep = np.abs(f["mu"].to_numpy() - law)
    else:
        dep = np.full(f.height, np.nan)
    return f.with_columns(pl.col("dtheta").abs().alias("abs_dtheta"),
                          pl.Series("mu_departure", dep, dtype=pl.Float64))


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float | None, int]:
    """Spearman's rank correlation of the finite pairs and their number (None below 3 pairs or
    for a constant series)."""
    ok = np.isfinite(x) & np.isfinite(y)
    n = int(ok.sum())
    if n < 3:
        return None, n
    rx, ry = stats.rankdata(x[ok]), stats.rankdata(y[ok])
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return None, n
    return float(np.corrcoef(rx, ry)[0, 1]), n


def _median(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def transient_of_speed(fields: pl.DataFrame, fit_x0: dict[str, Any] | None) -> dict[str, Any]:
    """The fits.json ``transient`` entry of one speed."""
    bed = bed_cells(fields, fit_x0)
    out: dict[str, Any] = {"cells": "bed: lab u_x <= 0, finite dtheta and mu, I > 0",
                           "n_bed_cells": bed.height}
    for name, column in MEASURES.items():
        m = bed[column].to_numpy() if column in bed.columns else np.full(bed.height, np.nan)
        entry: dict[str, Any] = {"column": column}
        for resp in RESPONSES:
            r = bed[resp].to_numpy()
            rho, n = spearman(m, r)
            entry[f"spearman_{resp}"] = rho
            entry[f"n_{resp}"] = n
        dth = bed["abs_dtheta"].to_numpy()
        entry["median_abs_dtheta_below_1"] = _median(dth[m < 1])
        entry["median_abs_dtheta_above_1"] = _median(dth[m >= 1])
        entry["fraction_below_1"] = (float(np.mean(m[np.isfinite(m)] < 1))
                                     if np.isfinite(m).any() else None)
        out[name] = entry
    for resp in RESPONSES:
        e, lg = out["eulerian"][f"spearman_{resp}"], out["lagrangian"][f"spearman_{resp}"]
        out[f"more_negative_{resp}"] = (None if e is None or lg is None
                                        else "lagrangian" if lg < e else "eulerian")
    return out


def transient_test(fields: pl.DataFrame, fits: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """One ``transient`` entry per speed key of ``fits``."""
    out = {}
    for rpm in sorted(set(fields["rpm"].to_list())):
        key = rpm_label(rpm)
        fit = fits.get(key, {}).get("mu_fit_x0")
        out[key] = transient_of_speed(fields.filter(pl.col("rpm") == rpm), fit)
    return out
