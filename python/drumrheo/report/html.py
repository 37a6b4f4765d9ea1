"""report.html: figures (embedded, so it reads offline), the fit table, the dataset, the config."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

from drumrheo.data.info import format_info
from drumrheo.report.results import REPORT_FILE, Results


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return html.escape(str(v))


def _param(p: dict[str, Any] | None) -> str:
    if not p:
        return "–"
    lo, hi = p.get("ci", [None, None])
    ci = f" [{_fmt(lo, 3)}, {_fmt(hi, 3)}]" if lo is not None else ""
    return f"{_fmt(p.get('value'))}{ci}"


def fit_table(fits: dict[str, Any]) -> str:
    head = ("<tr><th>rpm</th><th>runs</th><th>surface angle (°)</th><th>flowing layer (d)</th>"
            "<th>ξ (d) [95% CI]</th><th>ξ across runs (d)</th><th>μ_s</th><th>μ_2</th>"
            "<th>I₀</th><th>ν_max</th><th>a</th></tr>")
    rows = []
    for key, f in fits.items():
        runs = f.get("creep_length_d_runs", {})
        xi_ci = {"value": f.get("creep_length_d"), "ci": f.get("creep_length_d_ci")}
        h_ci = {"value": f.get("flowing_layer_thickness_d"),
                "ci": f.get("flowing_layer_thickness_d_ci")}
        rows.append(
            "<tr>" + "".join(f"<td>{c}</td>" for c in (
                html.escape(key), f.get("runs"), _fmt(f.get("surface_angle_deg")),
                _param(h_ci), _param(xi_ci),
                f"{_fmt(runs.get('mean'))} ± {_fmt(runs.get('std'))} (n={runs.get('n')})",
                _param(f["mu_fit"]["mu_s"]), _param(f["mu_fit"]["mu_2"]),
                _param(f["mu_fit"]["I0"]), _param(f["nu_fit"]["nu_max"]),
                _param(f["nu_fit"]["a"]),
            )) + "</tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def transient_section(fits: dict[str, Any]) -> str:
    """The transient test (fits.json ``transient``): a table and what it answers."""
    head = ("<tr><th>rpm</th><th>bed cells</th><th>measure</th><th>ρ_s(|δθ|)</th>"
            "<th>ρ_s(|μ − μ(I)|)</th><th>median |δθ| below 1 / at or above 1 (°)</th>"
            "<th>cells below 1</th></tr>")
    rows = []
    for key, f in fits.items():
        t = f.get("transient")
        if not t:
            continue
        for name in ("eulerian", "lagrangian"):
            e = t.get(name, {})
            frac = e.get("fraction_below_1")
            rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in (
                html.escape(key), t.get("n_bed_cells"),
                "δ = |γ̇ᵈ| T/2" if name == "eulerian" else "δ_L (Lagrangian)",
                _fmt(e.get("spearman_abs_dtheta"), 2), _fmt(e.get("spearman_mu_departure"), 2),
                f"{_fmt(e.get('median_abs_dtheta_below_1'), 3)} / "
                f"{_fmt(e.get('median_abs_dtheta_above_1'), 3)}",
                "–" if frac is None else f"{100 * frac:.0f} %",
            )) + "</tr>")
    if not rows:
        return "<p>(no transient test in fits.json)</p>"
    return ("<p>The study's conjecture: below the flowing layer, where the grains have been "
            "deformed by less than about 1 since they entered the bed, stress and strain rate "
            "are not aligned and μ(I) fails — a transient, not another rheology. The study "
            "could only estimate that deformation from the local rate, δ = |γ̇ᵈ| T/2. Here "
            "every grain carries δ_L, the deviatoric strain of its own neighbourhood (best-fit "
            "affine map between frames, rotation-free) summed since it last left the flowing "
            "layer, binned into the same cells (figure 7). On the bed cells (lab u_x ≤ 0) the "
            "conjecture predicts a negative rank correlation ρ_s between the misalignment |δθ| "
            "(or the departure from μ(I) fitted at x = 0) and the deformation; the more "
            "negative ρ_s, the better that measure explains where μ(I) fails.</p>"
            f"<table>{head}{''.join(rows)}</table>")


def _r2(v: Any) -> str:
    return "–" if v is None else f"{v:.2f}"


def nonlocal_section(fits: dict[str, Any]) -> str:
    """The nonlocal test (fits.json ``nonlocal``): what it asks, a table per speed."""
    head = ("<tr><th>rpm</th><th>A [95% CI] ± s.e.</th><th>creep cells (z/d)</th>"
            "<th>local μ(I) at rest</th><th>R²(ln g) nonlocal / local</th>"
            "<th>R²(ln u) nonlocal / local / measured rate</th><th>A, solve from the surface"
            "</th><th>note</th></tr>")
    rows = []
    for key, f in fits.items():
        nl = f.get("nonlocal")
        if not nl:
            continue
        a = nl.get("A") or {}
        se = a.get("se")
        cz = nl.get("creep_z_d")
        g, u = nl.get("r2_log_g") or {}, nl.get("r2_log_u") or {}
        rest = nl.get("local_rest_fraction")
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in (
            html.escape(key),
            _param(a) + ("" if se is None else f" ± {_fmt(se, 2)}"),
            "–" if not cz else f"{cz[0]:g} … {cz[1]:g} ({nl.get('n_creep_cells')})",
            "–" if rest is None else f"{100 * rest:.0f} %",
            f"{_r2(g.get('nonlocal'))} / {_r2(g.get('local'))}",
            f"{_r2(u.get('nonlocal'))} / {_r2(u.get('local'))} / {_r2(u.get('measured_rate'))}",
            _fmt((nl.get("surface_top") or {}).get("A"), 3),
            html.escape(nl.get("note") or ""),
        )) + "</tr>")
    if not rows:
        return "<p>(no nonlocal test in fits.json)</p>"
    return ("<p>Below the flowing layer the velocity decays exponentially (ξ in the fit table), "
            "and there |τ|/P falls below μ_s: local μ(I) has those grains at rest. The nonlocal "
            "granular fluidity model of Kamrin &amp; Koval (PRL 108, 178301, 2012) lets the "
            "fluidity g = |γ̇ᵈ|/μ spread from the flowing layer into the bed, "
            "ξ_c² g″ = g − g_loc with the cooperative length ξ_c = A d/√|μ − μ_s| and g_loc "
            "the local law (μ_s and its small-I slope b = (μ₂ − μ_s)/I₀ from the μ(I) fit of the "
            "whole drum). Along x = 0 it is solved on the measured μ(z), P(z) from the interface "
            "z₀ (measured g there) down to the wall (no flux), and its single parameter A is "
            "fitted to ln g over the creep cells (figure 8; Kamrin &amp; Koval found A ≈ 0.48 "
            "for glass beads). R² is the fraction of the variance of ln g or ln u over the "
            "creep cells that a model explains (negative: worse than the mean); local μ(I) "
            "predicts g = 0, ln g undefined, wherever μ ≤ μ_s. The velocities are integrated "
            "from the deepest creep cell assuming simple shear; the “measured rate” column "
            "integrates the measured |γ̇ᵈ| the same way and shows how far that assumption "
            "goes.</p>"
            f"<table>{head}{''.join(rows)}</table>")


def _span(entry: dict[str, Any]) -> str:
    lo, hi = entry.get("plateau_d"), entry.get("plateau_until_d")
    return "none" if lo is None else f"{lo:g}–{hi:g} d"


def scale_section(fits: dict[str, Any], figure: Path | None) -> str:
    """Kernel coarse-graining and scale independence (fits.json ``coarse_graining``)."""
    head = ("<tr><th>rpm</th><th>kernel</th><th>step (d)</th><th>cells</th><th>P</th>"
            "<th>|τ|/P</th><th>I</th><th>ν</th><th>δθ</th><th>largest</th></tr>")
    rows, notes = [], []
    for key, f in fits.items():
        cg = f.get("coarse_graining")
        if not cg:
            continue
        for what, entry in ((cg["kernel"], cg), ("cells", cg.get("cells") or {})):
            for st in entry.get("steps", []):
                rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in (
                    html.escape(key), html.escape(what), f"{st['from_d']:g} → {st['to_d']:g}",
                    st.get("n_cells"), *(_fmt(st.get(q), 2) for q in
                                         ("P", "mu", "I", "nu", "dtheta", "max")))) + "</tr>")
            each = ", ".join(f"{q}: {_span(s)}"
                             for q, s in (entry.get("by_quantity") or {}).items())
            notes.append(f"<li>{html.escape(key)} rpm, {html.escape(what)}: plateau of every "
                         f"field {_span(entry)}; of each: {html.escape(each)}</li>")
    if not rows:
        return ("<p>(no kernel coarse-graining: <code>drumrheo analyze --cg gauss:1.0</code> "
                "on a dataset recorded with <code>--contacts</code>)</p>")
    return ("<p>The fields above are averages over cells. The kernel coarse-graining of "
            "Goldhirsch (2010) and Weinhart et al. (2012) replaces the cell by a smooth kernel "
            "of width w (standard deviation, in d) and spreads each contact's stress along the "
            "line between the two centres instead of lumping it on the grains, so that "
            "∇·σ balances the contact forces exactly (docs/physics.md §4). If the fields "
            "describe a continuum, they do not depend on w over a range of widths — the "
            "plateau; outside it, w is too small (grain-scale noise) or too large (it smooths "
            "the gradients of the flow itself). Each row is the median change of a field at "
            "x = 0 from one width to the next, |ln ratio| for P, |τ|/P, I, ν and "
            "|Δδθ|/90°; the plateau is where every field changes by at most the tolerance "
            "(figure 9).</p>"
            f"<table>{head}{''.join(rows)}</table><ul>{''.join(notes)}</ul>"
            + (_embed(figure) if figure is not None else ""))


def _embed(p: Path) -> str:
    data = base64.b64encode(p.read_bytes()).decode()
    return (f'<figure><img alt="{html.escape(p.stem)}" src="data:image/png;base64,{data}">'
            f'<figcaption>{html.escape(p.name)}</figcaption></figure>')


def health_section(health: Path | None) -> str:
    """The "Run health" section: the stats figure, or why there is none."""
    if health is None:
        return "<p>(no stats table in the dataset: no run-health figure)</p>"
    return ("<p>From the dataset's stats table, one line per run: kinetic energy, surface "
            "angle, the drum's torque and power on the grains, NLGS sweeps and unconverged "
            "steps, largest overlap.</p>" + _embed(health))


def write_report(r: Results, figures: list[Path], health: Path | None = None,
                 scale: Path | None = None) -> Path:
    summary = r.summary
    info = summary.get("dataset")
    dataset_text = format_info(info) if info else "(no summary.json)"
    meta = dict(r.meta)
    meta.pop("speeds", None)
    imgs = [_embed(p) for p in figures]
    body = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>drumrheo report</title>
<style>
body {{ font-family: sans-serif; max-width: 1200px; margin: auto; padding: 1em; }}
table {{ border-collapse: collapse; font-size: 0.9em; }}
td, th {{ border: 1px solid #bbb; padding: 0.25em 0.5em; text-align: right; }}
img {{ max-width: 100%; }} pre {{ background: #f4f4f4; padding: 0.5em; overflow-x: auto; }}
</style></head><body>
<h1>drumrheo — grain-scale rheology report</h1>
<p>Analysis frame of docs/physics.md §4: x along the mean free surface pointing downhill, z out of
the bed, lengths in mean diameters d, velocities in the drum frame; cells of
{_fmt(meta.get('cell_d'))} d; ν from {html.escape(str(meta.get('nu_binning', 'exact')))} binning;
strain-rate convention <b>{html.escape(str(meta.get('strain_rate_convention')))}</b>.
Intervals are 95 % bootstrap intervals over runs.</p>
<h2>Fits</h2>
{fit_table(r.fits)}
<h2>Transient test: Eulerian and Lagrangian deformation</h2>
{transient_section(r.fits)}
<h2>Nonlocal test: granular fluidity in the creep layer</h2>
{nonlocal_section(r.fits)}
<h2>Scale independence: kernel coarse-graining</h2>
{scale_section(r.fits, scale)}
<h2>Figures</h2>
{''.join(imgs)}
<h2>Run health</h2>
{health_section(health)}
<h2>Dataset</h2>
<pre>{html.escape(dataset_text)}</pre>
<h2>Analysis metadata</h2>
<pre>{html.escape(json.dumps(meta, indent=1))}</pre>
<h2>Configuration</h2>
<pre>{html.escape(summary.get('config_toml') or '(no config.toml)')}</pre>
</body></html>
"""
    path = r.root / REPORT_FILE
    path.write_text(body, encoding="utf-8")
    return path
