"""Figure 9, scale independence (docs/physics.md §5): P, |τ|/P, I, ν and δθ along x = 0 for the
kernel coarse-graining at w = 0.5, 1, 2, 4 d (lines) and the cells of 0.5, 1, 2 d (markers),
from profiles_cg.parquet and fits.json ``coarse_graining`` (`drumrheo analyze --cg`)."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from drumrheo.data.paths import rpm_label
from drumrheo.report.figures import CONVENTION_LABEL
from drumrheo.report.results import Results

PANELS = (
    ("P", "P, Pa·m (N/m, 2D)", False),
    ("mu", "μ = |τ| / P", False),
    ("I", "I = |γ̇ᵈ| d / √(P/ρ) (log)", True),
    ("nu", "ν", False),
    ("dtheta", "δθ = θ_τ − θ_γ̇ᵈ, degrees", False),
)
_MARKERS = ("s", "o", "^", "D")
#: Cells more dilute than this are left out: above the surface every ratio is noise.
NU_SHOWN = 0.05
_XLIM = {"mu": (0.0, 1.0), "nu": (0.0, 1.0), "dtheta": (-90.0, 90.0)}
KERNEL_NAME = {"gauss": "Gaussian", "lucy": "Lucy"}


def _plateau_text(cg: dict[str, Any]) -> str:
    lo, hi = cg.get("plateau_d"), cg.get("plateau_until_d")
    common = f"all fields: w = {lo:g}–{hi:g} d" if lo is not None else "all fields: none"
    each = []
    for q, span in (cg.get("by_quantity") or {}).items():
        a, b = span.get("plateau_d"), span.get("plateau_until_d")
        each.append(f"{q} {a:g}–{b:g}" if a is not None else f"{q} –")
    return f"plateau ({100 * cg.get('tolerance', 0.1):.0f} %): {common}; " + ", ".join(each)


def figure_9(r: Results, profiles: pl.DataFrame) -> Figure:
    """One row per speed, one panel per field, depth z on the vertical axis."""
    speeds = r.speeds
    fig, axes = plt.subplots(len(speeds), len(PANELS), figsize=(17, 3.9 * len(speeds) + 0.8),
                             sharey=True, squeeze=False)
    cg_rows = profiles.filter(pl.col("method") != "cells")
    kind = str(cg_rows["method"][0]) if cg_rows.height else "gauss"
    widths = sorted(set(cg_rows["width_d"].to_list()))
    cells = sorted(set(profiles.filter(pl.col("method") == "cells")["width_d"].to_list()))
    cmap = plt.get_cmap("plasma")
    for row, rpm in enumerate(speeds):
        mine = profiles.filter((pl.col("rpm") == rpm) & (pl.col("nu") >= NU_SHOWN))
        z_top = float(mine["z_d"].max() or 0.0)  # type: ignore[arg-type]
        z_bottom = float(mine["z_d"].min() or 0.0)  # type: ignore[arg-type]
        cg = r.fits.get(rpm_label(rpm), {}).get("coarse_graining") or {}
        for col, (q, label, log) in enumerate(PANELS):
            ax = axes[row, col]
            for k, w in enumerate(widths):
                p = mine.filter((pl.col("method") == kind) & (pl.col("width_d") == w))
                y = p[q].to_numpy()
                ax.plot(np.where(y > 0, y, np.nan) if log else y, p["z_d"].to_numpy(), "-",
                        lw=1.6, color=cmap(0.1 + 0.75 * k / max(1, len(widths) - 1)),
                        label=f"{KERNEL_NAME.get(kind, kind)} w = {w:g} d")
            for k, c in enumerate(cells):
                p = mine.filter((pl.col("method") == "cells") & (pl.col("width_d") == c))
                y = p[q].to_numpy()
                binning = str(p["nu_binning"][0]) if p.height else ""
                ax.plot(np.where(y > 0, y, np.nan) if log else y, p["z_d"].to_numpy(),
                        _MARKERS[k % len(_MARKERS)], ms=3.5, mfc="none",
                        color=str(0.55 - 0.25 * k / max(1, len(cells) - 1)),
                        label=f"cells {c:g} d ({binning} ν)")
            if log:
                ax.set_xscale("log")
            if q == "dtheta":
                ax.axvline(0, color="0.7", lw=0.8)
            if q in _XLIM:
                ax.set_xlim(*_XLIM[q])
            ax.set_ylim(z_bottom - 1.0, z_top + 1.0)
            ax.set_xlabel(label)
            if col == 0:
                ax.set_ylabel(f"{rpm_label(rpm)} rpm — z / d at x = 0")
        axes[row, 0].set_title(_plateau_text(cg) if cg else "(no coarse_graining in fits.json)",
                               loc="left", fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8.5)
    fig.suptitle("Figure 9 — scale independence at x = 0: kernel coarse-graining (lines; "
                 "contact stress along the branch vectors) against cell binning (markers); "
                 f"cells with ν ≥ {NU_SHOWN:g}\n{CONVENTION_LABEL[r.convention]}", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
    return fig
