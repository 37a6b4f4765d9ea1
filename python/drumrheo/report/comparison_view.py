"""The comparison of `drumrheo.report.comparison` as Markdown tables and one figure."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    mag = abs(v)
    if mag >= 1000 or mag < 1e-3:
        return f"{v:.{digits - 1}e}"
    return f"{v:.{max(digits - 1 - math.floor(math.log10(mag)), 0)}f}"


def _side(s: dict[str, float]) -> str:
    if s["n"] == 0:
        return "–"
    if s["n"] == 1:
        return _fmt(s["mean"])
    return f"{_fmt(s['mean'])} ± {_fmt(s['sd'], 2)}"


def scalars_table(cmp: dict[str, Any], ref_name: str, other_name: str) -> str:
    n_ref, n_oth = len(cmp["runs"]["reference"]), len(cmp["runs"]["drumrheo"])
    lines = [
        f"| quantity | unit | {ref_name} ({n_ref} run{'s' * (n_ref != 1)}) | "
        f"{other_name} mean ± sd ({n_oth} run{'s' * (n_oth != 1)}) | {other_name} min – max | "
        "difference | difference / sd |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in cmp["scalars"]:
        ref, oth = row["reference"], row["drumrheo"]
        span = f"{_fmt(oth['min'])} – {_fmt(oth['max'])}" if oth["n"] > 1 else "–"
        lines.append(
            f"| {row['label']} | {row['unit']} | {_side(ref)} | {_side(oth)} | {span} | "
            f"{_fmt(row['difference'], 2)} | {_fmt(row['difference_in_sd'], 2)} |"
        )
    return "\n".join(lines)


def _mean_sd(runs: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(runs, dtype=float)
    if a.size == 0:
        return np.zeros(0), np.zeros(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (no cell there)
        mean = np.nanmean(a, axis=0)
        sd = np.nanstd(a, axis=0, ddof=1) if a.shape[0] > 1 else np.full(a.shape[1], np.nan)
    return mean, sd


def _cell(mean: float, sd: float) -> str:
    if not np.isfinite(mean):
        return "–"
    return _fmt(mean) if not np.isfinite(sd) else f"{_fmt(mean)} ± {_fmt(sd, 2)}"


def profile_table(cmp: dict[str, Any], ref_name: str, other_name: str) -> str:
    p = cmp["profiles"]
    rm_u, _ = _mean_sd(p["reference_ux_runs"])
    om_u, os_u = _mean_sd(p["drumrheo_ux_runs"])
    rm_n, _ = _mean_sd(p["reference_nu_runs"])
    om_n, os_n = _mean_sd(p["drumrheo_nu_runs"])
    lines = [f"| z (d) | u_x {ref_name} (mm/s) | u_x {other_name} (mm/s) | ν {ref_name} | "
             f"ν {other_name} |", "|---|---|---|---|---|"]
    for k, z in enumerate(p["z_d"]):
        if not (rm_n[k] > 0.05 or om_n[k] > 0.05):
            continue  # above the bed: ν ≈ 0 on both sides
        lines.append(f"| {z:g} | {_cell(1e3 * rm_u[k], math.nan)} | "
                     f"{_cell(1e3 * om_u[k], 1e3 * os_u[k])} | {_cell(rm_n[k], math.nan)} | "
                     f"{_cell(om_n[k], os_n[k])} |")
    return "\n".join(lines)


def binned_table(cmp: dict[str, Any], ref_name: str, other_name: str) -> str:
    b = cmp["binned"]
    edges = np.asarray(b["I_edges"])
    means = {f"{s}_{n}": _mean_sd(b[f"{s}_{n}_runs"]) for s in ("reference", "drumrheo")
             for n in ("mu", "nu", "dtheta")}
    bar = "\\|"  # a literal | inside a Markdown table cell
    lines = [f"| I bin | {bar}τ{bar}/P {ref_name} | {bar}τ{bar}/P {other_name} | ν {ref_name} | "
             f"ν {other_name} | {bar}δθ{bar} {ref_name} (°) | {bar}δθ{bar} {other_name} (°) |",
             "|---|---|---|---|---|---|---|"]
    for k in range(len(edges) - 1):
        cells = []
        for n in ("mu", "nu", "dtheta"):
            rm = means[f"reference_{n}"][0]
            om, osd = means[f"drumrheo_{n}"]
            cells += [_cell(rm[k] if rm.size else math.nan, math.nan),
                      _cell(om[k] if om.size else math.nan, osd[k] if osd.size else math.nan)]
        if all(c == "–" for c in cells):
            continue
        lines.append(f"| {edges[k]:.2g}–{edges[k + 1]:.2g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison_figure(cmp: dict[str, Any], path: Path, ref_name: str, other_name: str,
                      title: str) -> Path:
    """u_x(z), ν(z) at x = 0 and |τ|/P, ν, |δθ| binned in I: each run of the other dataset
    thin, their mean thick, the reference in black; the overlap statistics in the last panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 8), layout="constrained")
    p, b = cmp["profiles"], cmp["binned"]
    z = np.asarray(p["z_d"])
    # Above the bed (ν ≈ 0 on both sides, as in the table) a cell holds a stray grain or two.
    in_bed = np.zeros(len(z), dtype=bool)
    for side in ("reference", "drumrheo"):
        if p[f"{side}_nu_runs"]:
            nu_mean = _mean_sd(p[f"{side}_nu_runs"])[0]
            in_bed |= np.nan_to_num(nu_mean) > 0.05
    z = np.where(in_bed, z, np.nan)
    colour = "tab:orange"

    def draw(ax: Any, x_of: Any, runs_ref: list, runs_oth: list) -> None:
        for k, run in enumerate(runs_oth):
            ax.plot(*x_of(np.asarray(run, dtype=float)), color=colour, lw=0.6, alpha=0.5,
                    label=f"{other_name}, each run" if k == 0 else None)
        if runs_oth:
            mean, _ = _mean_sd(runs_oth)
            ax.plot(*x_of(mean), color=colour, lw=2.2, label=f"{other_name}, mean")
        for k, run in enumerate(runs_ref):
            ax.plot(*x_of(np.asarray(run, dtype=float)), color="k", lw=1.6, ls="--",
                    label=ref_name if k == 0 else None)

    ax = axes[0, 0]
    draw(ax, lambda v: (1e3 * v, z), p["reference_ux_runs"], p["drumrheo_ux_runs"])
    ax.axvline(0.0, color="0.7", lw=0.8)
    ax.set(xlabel="u_x at x = 0, drum frame (mm/s)", ylabel="z (d)", title="velocity profile")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    draw(ax, lambda v: (v, z), p["reference_nu_runs"], p["drumrheo_nu_runs"])
    ax.set(xlabel="ν at x = 0", ylabel="z (d)", title="packing fraction profile")
    centres = np.sqrt(np.asarray(b["I_edges"][:-1]) * np.asarray(b["I_edges"][1:]))
    for ax, name, label in ((axes[0, 2], "mu", "|τ|/P"), (axes[1, 0], "nu", "ν"),
                            (axes[1, 1], "dtheta", "|δθ| (°)")):
        draw(ax, lambda v: (centres, v), b[f"reference_{name}_runs"],
             b[f"drumrheo_{name}_runs"])
        ax.set(xscale="log", xlabel="I", ylabel=label, title=f"{label} binned in I")
    ax = axes[1, 2]
    rows = {r["key"]: r for r in cmp["scalars"]}
    keys = ["overlap_mean_pct", "overlap_p99_pct", "frame_max_overlap_median_pct",
            "overlap_max_pct", "wall_overlap_max_pct"]
    names = ["mean", "p99", "frame max\n(median)", "max", "wall max"]
    xs = np.arange(len(keys))
    ref = [rows[k]["reference"]["mean"] for k in keys]
    oth = [rows[k]["drumrheo"]["mean"] for k in keys]
    err = [rows[k]["drumrheo"]["sd"] for k in keys]
    ax.bar(xs - 0.2, ref, 0.4, color="k", label=ref_name)
    ax.bar(xs + 0.2, oth, 0.4, color=colour, yerr=np.nan_to_num(err), capsize=3,
           label=f"{other_name} (± sd)")
    ax.set_xticks(xs, names, fontsize=8)
    ax.set(ylabel="overlap (% of mean d)", title="overlaps, end-of-step positions")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(cmp: dict[str, Any], ref_name: str, other_name: str, heading: str,
             figure: str | None = None) -> str:
    n_ref, n_oth = len(cmp["runs"]["reference"]), len(cmp["runs"]["drumrheo"])
    unit = (f"{other_name}'s run-to-run sd" if n_ref < 2
            else f"{ref_name}'s run-to-run sd" if n_oth < 2
            else "the run-to-run sd pooled over both sides")
    parts = [f"## {heading}", "", scalars_table(cmp, ref_name, other_name), "",
             f"Difference: {ref_name} − {other_name}; difference / sd in units of {unit}.", "",
             "### u_x(z) and ν(z) at x = 0 (cells of 1 d; drum frame)", "",
             profile_table(cmp, ref_name, other_name), "",
             "### Binned in I (valid cells, ν ≥ 0.1, weighted by grain-centre samples)", "",
             binned_table(cmp, ref_name, other_name), ""]
    if figure:
        parts += [f"![{heading}]({figure})", ""]
    return "\n".join(parts)
