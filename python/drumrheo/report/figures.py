"""Figures 1–8 of docs/physics.md §5 (matplotlib, Agg).

Every figure function takes the analysis results and returns a Figure (never shows it); speeds
are colour-coded the same way everywhere; the strain-rate convention is written on every axis
that depends on it. `drumrheo.report.render.render_figures` writes them to files.
"""

from __future__ import annotations

import math
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from drumrheo.data.paths import rpm_label
from drumrheo.report.results import Results
from drumrheo.rheology.fits import jop_mu
from drumrheo.rheology.transient import MEASURES, RESPONSES, bed_cells

DPI = 150
CONVENTION_LABEL = {
    "study": "study convention: γ̇ = ½(∇u+∇uᵀ)",
    "jop": "Jop convention: γ̇ = ∇u+∇uᵀ",
}


def _colour(r: Results, rpm: float) -> Any:
    """The colour of a speed, the same in every figure."""
    return plt.get_cmap("viridis")(0.15 + 0.7 * r.speeds.index(rpm) / max(1, len(r.speeds) - 1))


def _i_label(r: Results) -> str:
    return f"I = |γ̇ᵈ| d / √(P/ρ)  ({CONVENTION_LABEL[r.convention]})"


def _legend(ax: Any) -> None:
    """A legend only where something is labelled (a tiny drum may have no creep fit to show)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def _grid(f: pl.DataFrame, column: str) -> tuple[np.ndarray, list[float]]:
    """A 2-D array [iz, ix] of one speed's column and the imshow extent in d."""
    ix, iz = f["ix"].to_numpy(), f["iz"].to_numpy()
    cell = float(f["x_d"][0] / f["ix"][0]) if f["ix"][0] != 0 else None
    if cell is None:
        nz = f.filter(pl.col("ix") != 0)
        cell = float(nz["x_d"][0] / nz["ix"][0]) if nz.height else 1.0
    a = np.full((iz.max() - iz.min() + 1, ix.max() - ix.min() + 1), np.nan)
    a[iz - iz.min(), ix - ix.min()] = f[column].to_numpy()
    ext = [(ix.min() - 0.5) * cell, (ix.max() + 0.5) * cell,
           (iz.min() - 0.5) * cell, (iz.max() + 0.5) * cell]
    return a, ext


def _map(ax: Any, fig: Figure, f: pl.DataFrame, column: str, label: str, **kw: Any) -> Any:
    a, ext = _grid(f, column)
    im = ax.imshow(a, origin="lower", extent=ext, aspect="equal", **kw)
    fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    ax.set_xlabel("x / d (down the slope)")
    ax.set_ylabel("z / d (out of the bed)")
    return im


def _valid(f: pl.DataFrame, *cols: str) -> pl.DataFrame:
    out = f
    for c in cols:
        out = out.filter(pl.col(c).is_not_nan() & pl.col(c).is_not_null())
    return out.filter(pl.col("I") > 0) if "I" in cols else out


def _speed_label(rpm: float) -> str:
    return f"{rpm_label(rpm)} rpm"


def figure_1(r: Results) -> Figure:
    """u_x map; u_x(z) at x = 0, linear and log, with the fits; ν(z) at x = 0."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 9))
    top = r.speeds[-1]
    _map(axes[0, 0], fig, r.fields.filter(pl.col("rpm") == top), "ux",
         "u_x (drum frame), m/s", cmap="RdBu_r")
    axes[0, 0].set_title(f"u_x map, {_speed_label(top)}")
    for rpm in r.speeds:
        p = r.profiles.filter(pl.col("rpm") == rpm)
        c = _colour(r, rpm)
        fit = r.fits.get(rpm_label(rpm), {})
        z, u = p["z_d"].to_numpy(), p["ux"].to_numpy()
        axes[0, 1].plot(u, z, "o", ms=3, color=c, label=_speed_label(rpm))
        axes[1, 0].semilogx(np.where(u > 0, u, np.nan), z, "o", ms=3, color=c)
        axes[1, 1].plot(p["nu"].to_numpy(), z, "-o", ms=3, color=c, label=_speed_label(rpm))
        lin = fit.get("linear_fit")
        if lin:
            zz = np.linspace(lin["z_min_d"], lin["z_max_d"], 20)
            uu = lin["intercept"] + lin["slope_per_d"] * zz
            axes[0, 1].plot(uu, zz, "-", color=c)
            axes[1, 0].semilogx(np.where(uu > 0, uu, np.nan), zz, "-", color=c)
        xi, z0 = fit.get("creep_length_d"), fit.get("interface_z_d")
        amp = None
        if xi and z0 is not None:
            below = p.filter(pl.col("z_d") < z0).drop_nans("ux")
            if below.height:
                zb, ub = below["z_d"].to_numpy(), below["ux"].to_numpy()
                pos = ub > 0
                if pos.any():
                    amp = float(np.exp(np.mean(np.log(ub[pos]) - zb[pos] / xi)))
            if amp:
                zz = np.linspace(float(np.nanmin(z)), z0, 30)
                axes[1, 0].semilogx(amp * np.exp(zz / xi), zz, "--", color=c,
                                    label=f"ξ = {xi:.2f} d")
    axes[0, 1].set_xlabel("u_x at x = 0 (drum frame), m/s")
    axes[0, 1].set_ylabel("z / d")
    axes[0, 1].axvline(0, color="0.7", lw=0.8)
    _legend(axes[0, 1])
    axes[0, 1].set_title("linear fit in the flowing layer")
    axes[1, 0].set_xlabel("u_x at x = 0 (drum frame), m/s (log)")
    axes[1, 0].set_ylabel("z / d")
    axes[1, 0].set_title("exponential creep below the flowing layer")
    _legend(axes[1, 0])
    axes[1, 1].set_xlabel("ν at x = 0 (exact disk–cell overlap)")
    axes[1, 1].set_ylabel("z / d")
    _legend(axes[1, 1])
    fig.suptitle("Figure 1 — velocity and volume fraction (analysis frame, lengths in d)")
    fig.tight_layout()
    return fig


def _friction_panels(r: Results, column: str, ylabel: str, with_fit: bool, number: int,
                     title: str) -> Figure:
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharey=True)
    for row, (data, where) in enumerate(((r.fields, "whole drum"), (r.profiles, "x = 0"))):
        for col, log in enumerate((False, True)):
            ax = axes[row, col]
            for rpm in r.speeds:
                d = _valid(data.filter(pl.col("rpm") == rpm), column, "I")
                ax.plot(d["I"].to_numpy(), d[column].to_numpy(), "o", ms=2.5, alpha=0.6,
                        color=_colour(r, rpm), label=_speed_label(rpm))
                fit = r.fits.get(rpm_label(rpm), {}).get("mu_fit" if row == 0 else "mu_fit_x0")
                if with_fit and fit and all(fit[k]["value"] for k in ("mu_s", "mu_2", "I0")):
                    i_all = d["I"].to_numpy()
                    if i_all.size:
                        ii = np.logspace(math.log10(i_all.min()), math.log10(i_all.max()), 100)
                        ax.plot(ii, jop_mu(ii, fit["mu_s"]["value"], fit["mu_2"]["value"],
                                           fit["I0"]["value"]), "-", color=_colour(r, rpm))
            if log:
                ax.set_xscale("log")
            ax.set_xlabel(_i_label(r) if row == 1 else "I" + (" (log)" if log else ""))
            ax.set_ylabel(ylabel)
            ax.set_title(f"{where}, {'log' if log else 'linear'} I")
    _legend(axes[0, 0])
    fig.suptitle(f"Figure {number} — {title} ({CONVENTION_LABEL[r.convention]})")
    fig.tight_layout()
    return fig


def figure_2(r: Results) -> Figure:
    """Tensorial friction μ_xz = τ_xz |γ̇ᵈ| / (γ̇ᵈ_xz P) vs I."""
    return _friction_panels(r, "mu_xz", "μ_xz = τ_xz |γ̇ᵈ| / (γ̇ᵈ_xz P)", False, 2,
                            "tensorial friction")


def figure_3(r: Results) -> Figure:
    """Invariant friction |τ|/P vs I with the μ(I) fit of Jop et al."""
    return _friction_panels(r, "mu", "μ = |τ| / P", True, 3,
                            "invariant friction and μ(I) = μ_s + (μ_2 − μ_s)/(I₀/I + 1)")


def figure_4(r: Results) -> Figure:
    """ν vs I with the linear fit; δθ vs I over the whole drum."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for rpm in r.speeds:
        d = _valid(r.fields.filter(pl.col("rpm") == rpm), "I", "nu")
        c = _colour(r, rpm)
        axes[0].semilogx(d["I"].to_numpy(), d["nu"].to_numpy(), "o", ms=2.5, alpha=0.6,
                         color=c, label=_speed_label(rpm))
        nf = r.fits.get(rpm_label(rpm), {}).get("nu_fit")
        if nf and nf["nu_max"]["value"] is not None and d.height:
            ii = np.logspace(math.log10(d["I"].min()), math.log10(d["I"].max()), 50)  # type: ignore[arg-type]
            axes[0].semilogx(ii, nf["nu_max"]["value"] - nf["a"]["value"] * ii, "-", color=c)
        t = _valid(r.fields.filter(pl.col("rpm") == rpm), "I", "dtheta")
        axes[1].semilogx(t["I"].to_numpy(), t["dtheta"].to_numpy(), "o", ms=2.5, alpha=0.6,
                         color=c, label=_speed_label(rpm))
    axes[0].set_xlabel(_i_label(r))
    axes[0].set_ylabel("ν")
    axes[0].set_title("ν(I), line: ν_max − a I")
    _legend(axes[0])
    axes[1].axhline(0, color="0.5", lw=0.8)
    axes[1].set_xlabel("I")
    axes[1].set_ylabel("δθ = θ_τ − θ_γ̇ᵈ, degrees (tension positive)")
    axes[1].set_ylim(-90, 90)
    axes[1].set_title("misalignment (μ(I) predicts 0)")
    fig.suptitle("Figure 4 — volume fraction and misalignment vs I")
    fig.tight_layout()
    return fig


def figure_5(r: Results, rpm: float | None = None) -> Figure:
    """Map of |τ|/P − μ(I, x = 0) at one speed; δθ vs I coloured by x."""
    rpm = r.speeds[len(r.speeds) // 2] if rpm is None else rpm
    f = r.fields.filter(pl.col("rpm") == rpm)
    fit = r.fits.get(rpm_label(rpm), {}).get("mu_fit_x0", {})
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    if fit and all(fit.get(k, {}).get("value") for k in ("mu_s", "mu_2", "I0")):
        law = jop_mu(np.maximum(f["I"].to_numpy(), 1e-300), fit["mu_s"]["value"],
                     fit["mu_2"]["value"], fit["I0"]["value"])
        f = f.with_columns(pl.Series("excess", f["mu"].to_numpy() - law))
    else:
        f = f.with_columns(pl.lit(float("nan")).alias("excess"))
    _map(axes[0], fig, f, "excess", "|τ|/P − μ(I) fitted at x = 0", cmap="RdBu_r",
         vmin=-0.3, vmax=0.3)
    axes[0].set_title(f"departure from the x = 0 law, {_speed_label(rpm)}")
    t = _valid(f, "I", "dtheta")
    sc = axes[1].scatter(t["I"].to_numpy(), t["dtheta"].to_numpy(), c=t["x_d"].to_numpy(),
                         s=6, cmap="coolwarm")
    axes[1].set_xscale("log")
    fig.colorbar(sc, ax=axes[1], label="x / d")
    axes[1].set_xlabel(_i_label(r))
    axes[1].set_ylabel("δθ, degrees")
    axes[1].set_ylim(-90, 90)
    fig.suptitle("Figure 5 — where μ(I) holds")
    fig.tight_layout()
    return fig


def figure_6(r: Results, rpm: float | None = None) -> Figure:
    """δθ map; log₁₀ δ map with the δ = 1 contour (δ = |γ̇ᵈ| T/2)."""
    rpm = r.speeds[len(r.speeds) // 2] if rpm is None else rpm
    f = r.fields.filter(pl.col("rpm") == rpm)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    _map(axes[0], fig, f, "dtheta", "δθ, degrees", cmap="RdBu_r", vmin=-45, vmax=45)
    axes[0].set_title(f"misalignment δθ, {_speed_label(rpm)}")
    with np.errstate(divide="ignore", invalid="ignore"):
        f = f.with_columns(pl.Series("log_delta", np.log10(f["deformation"].to_numpy())))
    f = f.with_columns(pl.col("log_delta").fill_nan(None).fill_null(float("nan")))
    _map(axes[1], fig, f, "log_delta", "log₁₀ δ, δ = |γ̇ᵈ| T/2", cmap="magma")
    a, ext = _grid(f, "log_delta")
    if np.isfinite(a).any() and np.nanmin(a) < 0 < np.nanmax(a):
        xs = np.linspace(ext[0], ext[1], a.shape[1])
        zs = np.linspace(ext[2], ext[3], a.shape[0])
        axes[1].contour(xs, zs, np.nan_to_num(a, nan=-9), levels=[0.0], colors="cyan")
    axes[1].set_title(f"accumulated deformation, cyan: δ = 1\n({CONVENTION_LABEL[r.convention]})")
    fig.suptitle("Figure 6 — maps of misalignment and deformation")
    fig.tight_layout()
    return fig


def figure_7(r: Results) -> Figure:
    """The transient test: |δθ| and |μ − μ(I, x = 0)| of the bed cells against the Eulerian δ
    and the Lagrangian δ_L, per speed, with Spearman's ρ of each (fits.json ``transient``)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharey="row")
    xlabels = {"eulerian": "Eulerian δ = |γ̇ᵈ| T/2 (log)",
               "lagrangian": "Lagrangian δ_L, since leaving the flow (log)"}
    for rpm in r.speeds:
        fit = r.fits.get(rpm_label(rpm), {})
        f = r.fields.filter(pl.col("rpm") == rpm)
        if "deformation_lagrangian" not in f.columns:
            f = f.with_columns(pl.lit(float("nan")).alias("deformation_lagrangian"))
        bed = bed_cells(f, fit.get("mu_fit_x0"))
        tr = fit.get("transient", {})
        for col, (name, column) in enumerate(MEASURES.items()):
            x = bed[column].to_numpy()
            for row, resp in enumerate(RESPONSES):
                y = bed[resp].to_numpy()
                ok = np.isfinite(x) & np.isfinite(y) & (x > 0)
                rho = tr.get(name, {}).get(f"spearman_{resp}")
                rho_txt = "–" if rho is None else f"{rho:+.2f}"
                axes[row, col].plot(x[ok], y[ok], "o", ms=2.5, alpha=0.6,
                                    color=_colour(r, rpm),
                                    label=f"{_speed_label(rpm)}: ρ_s = {rho_txt} (n = {ok.sum()})")
    for col, name in enumerate(MEASURES):
        for row, resp in enumerate(RESPONSES):
            ax = axes[row, col]
            if any(ln.get_xydata().size for ln in ax.get_lines()):
                ax.set_xscale("log")
            ax.axvline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_xlabel(xlabels[name])
            ax.set_ylabel(RESPONSES[resp] + (", degrees" if resp == "abs_dtheta" else ""))
            _legend(ax)
    axes[0, 0].set_title("Eulerian measure")
    axes[0, 1].set_title("Lagrangian measure")
    fig.suptitle("Figure 7 — transient test on the bed cells (lab u_x ≤ 0): the conjecture "
                 "predicts ρ_s < 0\n" f"({CONVENTION_LABEL[r.convention]}; dashed: δ = 1)")
    fig.tight_layout()
    return fig


def _r2_text(v: float | None) -> str:
    return "–" if v is None else f"{v:.2f}"


def figure_8(r: Results) -> Figure:
    """The nonlocal test at x = 0 (fits.json ``nonlocal``): per speed, the measured fluidity
    g = |γ̇ᵈ|/μ and velocity u_x against depth with local μ(I) and the nonlocal model."""
    n = len(r.speeds)
    # wide enough for the three-line title even with one speed
    fig, axes = plt.subplots(2, n, figsize=(max(10.0, 4.6 * n + 1.0), 8.5), sharey=True,
                             squeeze=False)
    for col, rpm in enumerate(r.speeds):
        fit = r.fits.get(rpm_label(rpm), {})
        nl = fit.get("nonlocal") or {}
        prof = nl.get("profile")
        ax_g, ax_u = axes[0, col], axes[1, col]
        c = _colour(r, rpm)
        p = r.profiles.filter(pl.col("rpm") == rpm)
        z_all = p["z_d"].to_numpy()
        ux_all = p["ux"].to_numpy()
        with np.errstate(divide="ignore", invalid="ignore"):
            g_all = p["gdot_norm"].to_numpy() / p["mu"].to_numpy()
        ax_g.semilogx(np.where(g_all > 0, g_all, np.nan), z_all, "o", ms=3.5, color=c,
                      label="measured |γ̇ᵈ|/μ")
        ax_u.semilogx(np.where(ux_all > 0, ux_all, np.nan), z_all, "o", ms=3.5, color=c,
                      label="measured u_x")
        a = (nl.get("A") or {}).get("value")
        if prof and a is not None:
            z = np.asarray(prof["z_d"], dtype=float)
            arr = {k: np.asarray([np.nan if v is None else v for v in prof[k]], dtype=float)
                   for k in ("g_local", "g_nonlocal", "ux_local", "ux_nonlocal")}
            r2g, r2u = nl.get("r2_log_g", {}), nl.get("r2_log_u", {})
            rest = arr["g_local"] <= 0
            # markers too: a lone cell above μ_s deep in the bed is a source of its own
            ax_g.semilogx(np.where(rest, np.nan, arr["g_local"]), z, "--x", ms=4, color="0.35",
                          label="local μ(I): g_loc")
            ax_g.semilogx(arr["g_nonlocal"], z, "-", color="C3", lw=1.8,
                          label=f"nonlocal, A = {a:.2f}: R²(ln g) = "
                                f"{_r2_text(r2g.get('nonlocal'))}")
            ax_u.semilogx(arr["ux_local"], z, "--", color="0.35",
                          label=f"local μ(I): R²(ln u) = {_r2_text(r2u.get('local'))}")
            ax_u.semilogx(arr["ux_nonlocal"], z, "-", color="C3", lw=1.8,
                          label=f"nonlocal: R²(ln u) = {_r2_text(r2u.get('nonlocal'))}")
            lo = float(np.nanmin(np.where(g_all > 0, g_all, np.nan)))
            if rest.any():
                ax_g.plot(np.full(int(rest.sum()), lo / 3), z[rest], "<", ms=5, color="0.35",
                          label=f"local μ(I): g = 0 (μ ≤ μ_s), "
                                f"{100 * nl.get('local_rest_fraction', 0):.0f} % of creep")
            z_lo, z_hi = nl["creep_z_d"]
            for ax in (ax_g, ax_u):
                ax.axhspan(z_lo - 0.5, z_hi + 0.5, color="0.92", zorder=0)
        else:
            ax_g.text(0.5, 0.5, f"no nonlocal fit:\n{nl.get('note', 'not in fits.json')}",
                      transform=ax_g.transAxes, ha="center", va="center", fontsize=8, wrap=True,
                      bbox={"fc": "white", "ec": "0.7"})
        for ax, where in ((ax_g, "upper left"), (ax_u, "lower right")):
            for zz, name in ((fit.get("interface_z_d"), "z₀"), (fit.get("surface_z_d"), "z_s")):
                if zz is not None:
                    ax.axhline(zz, color="0.5", lw=0.8, ls=":")
                    ax.annotate(name, (1.0, zz), xycoords=("axes fraction", "data"),
                                xytext=(-3, 2), textcoords="offset points", ha="right",
                                fontsize=8, color="0.4")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7.5, loc=where)
        ci = (nl.get("A") or {}).get("ci") or [None, None]
        ci_txt = f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci[0] is not None else ""
        ax_g.set_title(f"{_speed_label(rpm)}: A = "
                       f"{'–' if a is None else f'{a:.2f}'}{ci_txt}")
        ax_g.set_xlabel("g = |γ̇ᵈ|/μ, 1/s (log)")
        ax_u.set_xlabel("u_x at x = 0 (drum frame), m/s (log)")
    for row in range(2):
        axes[row, 0].set_ylabel("z / d")
    fig.suptitle("Figure 8 — nonlocal test at x = 0 (Kamrin & Koval 2012): ξ_c² g″ = g − g_loc, "
                 "ξ_c = A d/√|μ − μ_s|\n"
                 "μ_s, b = (μ₂ − μ_s)/I₀ of the whole drum's μ(I) fit; g measured at the top "
                 "cell, g′ = 0 at the bottom; grey: the creep cells fitted;\n"
                 "model velocities integrated from the deepest creep cell "
                 f"({CONVENTION_LABEL[r.convention]})", fontsize=10)
    fig.tight_layout()
    return fig


FIGURES = (
    ("fig1_velocity_profiles", figure_1),
    ("fig2_tensorial_friction", figure_2),
    ("fig3_invariant_friction", figure_3),
    ("fig4_nu_and_dtheta", figure_4),
    ("fig5_mu_departure", figure_5),
    ("fig6_dtheta_deformation_maps", figure_6),
    ("fig7_transient_lagrangian", figure_7),
    ("fig8_nonlocal_fluidity", figure_8),
)
