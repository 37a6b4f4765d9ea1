"""Fits of the rheology (docs/physics.md §5), with bootstrap confidence intervals over runs.

- μ(I) of Jop, Forterre & Pouliquen: μ = μ_s + (μ_2 − μ_s)/(I₀/I + 1), fitted to the invariant
  friction |τ|/P of the valid cells by weighted least squares (weights: grain-centre samples),
  with μ_2 ≥ μ_s and I₀ > 0 (parametrised as μ_s, μ_2 − μ_s ≥ 0, ln I₀);
- ν(I) = ν_max − a I over the dense range (ν ≥ ``nu_dense``);
- the x = 0 profile fits of :mod:`drumrheo.rheology.profiles`;
- the nonlocal fluidity fit of :mod:`drumrheo.rheology.fluidity` on the x = 0 profile, with the
  μ(I) law of the same resample.

Confidence intervals: the runs are independent realisations, so the bootstrap resamples *runs*
with replacement (multinomial multiplicities), recomputes the fields from the summed cell sums
and refits; the interval is the 2.5–97.5 percentile range. The spread of the creep length across
runs is also given from per-run profiles.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy import optimize

from drumrheo.data.paths import rpm_label
from drumrheo.fields.grain_scale import GrainScaleFields
from drumrheo.fields.sums import SpeedInfo
from drumrheo.fields.tensors import RunStack, fields_of_speed, stack_runs
from drumrheo.rheology.fluidity import nonlocal_fit
from drumrheo.rheology.profiles import profile_fits

#: Bootstrap resamples of the confidence intervals: the default of `drumrheo analyze` (and of
#: every function here), which the README's figures and timings were made with.
N_BOOT = 100


def jop_mu(i: np.ndarray | float, mu_s: float, mu_2: float, i0: float) -> np.ndarray:
    """μ(I) = μ_s + (μ_2 − μ_s)/(I₀/I + 1)."""
    i = np.asarray(i, dtype=float)
    return mu_s + (mu_2 - mu_s) / (i0 / i + 1.0)


def fit_mu_of_i(i: np.ndarray, mu: np.ndarray, w: np.ndarray | None = None,
                start: tuple[float, float, float] | None = None) -> tuple[float, float, float]:
    """Weighted least-squares (μ_s, μ_2, I₀); NaNs if fewer than 4 usable points.

    ``start`` (e.g. the fit of the full data, for bootstrap refits) replaces the data-driven
    starting point. Evaluations are capped: where the data do not constrain I₀ (I range too
    narrow) the optimum is flat and the bootstrap interval shows it."""
    ok = np.isfinite(i) & np.isfinite(mu) & (i > 0)
    if w is not None:
        ok &= np.isfinite(w) & (w > 0)
    if ok.sum() < 4:
        return math.nan, math.nan, math.nan
    i, mu = i[ok], mu[ok]
    sw = np.sqrt(w[ok] / np.mean(w[ok])) if w is not None else np.ones_like(i)

    def residual(p: np.ndarray) -> np.ndarray:
        return sw * (jop_mu(i, p[0], p[0] + p[1], math.exp(p[2])) - mu)

    lo, hi = float(np.percentile(mu, 5)), float(np.percentile(mu, 95))
    x0 = np.array([max(lo, 0.0), max(hi - lo, 1e-3), math.log(float(np.median(i)))])
    if start is not None and all(np.isfinite(start)) and start[2] > 0:
        x0 = np.array([start[0], max(start[1] - start[0], 1e-6),
                       min(max(math.log(start[2]), -29.0), 9.0)])

    def jac(p: np.ndarray) -> np.ndarray:
        i0 = math.exp(p[2])
        q = 1.0 / (i0 / i + 1.0)  # ∂μ/∂Δ
        return sw[:, None] * np.stack(
            [np.ones_like(i), q, -p[1] * q * q * (i0 / i)], axis=1)

    res = optimize.least_squares(
        residual, x0, jac=jac, bounds=([-np.inf, 0.0, -30.0], [np.inf, np.inf, 10.0]),
        x_scale="jac", max_nfev=300,
    )
    mu_s, dmu, log_i0 = res.x
    return float(mu_s), float(mu_s + dmu), float(math.exp(log_i0))


def fit_nu_of_i(i: np.ndarray, nu: np.ndarray, w: np.ndarray | None = None,
                nu_dense: float = 0.5) -> tuple[float, float]:
    """(ν_max, a) of ν = ν_max − a I over cells with ν ≥ nu_dense (weighted)."""
    ok = np.isfinite(i) & np.isfinite(nu) & (i > 0) & (nu >= nu_dense)
    if ok.sum() < 2:
        return math.nan, math.nan
    wt = None if w is None else np.sqrt(w[ok])
    slope, intercept = np.polyfit(i[ok], nu[ok], 1, w=wt)
    return float(intercept), float(-slope)


def _x0_profile(f: dict[str, np.ndarray], stack: RunStack) -> dict[str, Any]:
    col = -stack.ix0  # index of ix = 0
    nx, nz = stack.shape
    if not 0 <= col < nx:
        return {}
    # the whole column, padding included, so that ν falls to 0 above the surface
    z = np.arange(stack.iz0, stack.iz0 + nz, dtype=float)
    return {"z": z, "nu": f["nu"][col], "ux": f["ux"][col], "ux_lab": f["ux_lab"][col],
            "P": f["P"][col], "mu": f["mu"][col], "gdot_norm": f["gdot_norm"][col]}


def _one_fit(f: dict[str, np.ndarray], stack: RunStack, info: SpeedInfo, cell: float,
             nu_min: float, nu_dense: float, convention: str,
             start: dict[str, Any] | None = None) -> dict[str, Any]:
    valid = (f["nu"] >= nu_min) & np.isfinite(f["mu"]) & np.isfinite(f["I"]) & (f["I"] > 0)
    w = f["n_samples"].astype(float)
    s_all = start["mu"] if start else None
    s_x0 = start["mu_x0"] if start else None
    mu_all = fit_mu_of_i(f["I"][valid], f["mu"][valid], w[valid], s_all)
    nu_ok = np.isfinite(f["I"]) & (f["I"] > 0)
    nu_fit = fit_nu_of_i(f["I"][nu_ok], f["nu"][nu_ok], w[nu_ok], nu_dense)
    col = -stack.ix0
    mu_x0: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    if 0 <= col < stack.shape[0]:
        v0 = valid[col]
        mu_x0 = fit_mu_of_i(f["I"][col][v0], f["mu"][col][v0], w[col][v0], s_x0)
    prof = _x0_profile(f, stack)
    pf: dict[str, Any] = {}
    nl: dict[str, Any] = {"A": None, "A_se": None, "note": "no x = 0 column"}
    if prof:
        pf = profile_fits(prof["z"] * cell, prof["nu"], prof["ux"], prof["ux_lab"])
        d = info.mean_diameter
        # the whole drum's law: the x = 0 column alone (~20 cells) can leave it degenerate
        nl = nonlocal_fit(prof["z"] * cell, prof["mu"], prof["P"], prof["gdot_norm"], prof["ux"],
                          mu_law=mu_all, density=info.density, d=d, cell=cell,
                          z_s=pf["surface_z_d"], z0=pf["interface_z_d"],
                          wall_z_d=-info.drum_radius / d, convention=convention,
                          curves=start is None)
    return {"mu": mu_all, "mu_x0": mu_x0, "nu": nu_fit, "profile": pf, "nonlocal": nl}


def _ci(values: list[float]) -> list[float | None]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return [None, None]
    return [float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))]


def _num(x: float) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def speed_fits(
    stack: RunStack,
    info: SpeedInfo,
    cell: float,
    *,
    convention: str = "study",
    nu_min: float = 0.1,
    min_samples: float = 1,
    nu_dense: float = 0.5,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> dict[str, Any]:
    """The fits.json entry of one speed."""
    kw: dict[str, Any] = {"convention": convention, "nu_min": nu_min, "min_samples": min_samples}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=np.exceptions.RankWarning)
        best = _one_fit(fields_of_speed(stack, info, cell, **kw), stack, info, cell, nu_min,
                        nu_dense, convention)
        n_runs = len(stack.runs)
        rng = np.random.default_rng(seed)
        boots = []
        if n_runs >= 2:
            for _ in range(n_boot):
                wts = rng.multinomial(n_runs, np.full(n_runs, 1.0 / n_runs)).astype(float)
                fb = fields_of_speed(stack, info, cell, weights=wts, **kw)
                boots.append(_one_fit(fb, stack, info, cell, nu_min, nu_dense, convention,
                                      start=best))
        per_run = []
        for k in range(n_runs):
            wts = np.zeros(n_runs)
            wts[k] = 1.0
            fr = fields_of_speed(stack, info, cell, weights=wts, **kw)
            prof = _x0_profile(fr, stack)
            if prof:
                pf = profile_fits(prof["z"] * cell, prof["nu"], prof["ux"], prof["ux_lab"])
                per_run.append(pf["creep_length_d"])

    def boot(path: tuple[str, ...], idx: int | None = None) -> list[float]:
        out = []
        for b in boots:
            v: Any = b
            for p in path:
                v = v.get(p) if isinstance(v, dict) else None
                if v is None:
                    break
            if v is not None and idx is not None:
                v = v[idx]
            out.append(math.nan if v is None else float(v))
        return out

    def param(path: tuple[str, ...], idx: int | None, value: float) -> dict[str, Any]:
        return {"value": _num(value), "ci": _ci(boot(path, idx))}

    prof = best["profile"]
    nonlocal_entry = dict(best["nonlocal"])
    nonlocal_entry["A"] = {"value": nonlocal_entry["A"], "ci": _ci(boot(("nonlocal", "A"))),
                           "se": nonlocal_entry.pop("A_se")}
    runs_xi = np.asarray(per_run, dtype=float)
    fin = runs_xi[np.isfinite(runs_xi)]
    return {
        "rpm": info.rpm,
        "surface_angle_deg": info.surface_angle_deg,
        "surface_angle_centroid_deg": info.surface_angle_centroid_deg,
        "runs": n_runs,
        "frames": info.n_frames,
        "strain_rate_convention": convention,
        "flowing_layer_thickness_d": _num(prof.get("flowing_layer_thickness_d", math.nan)),
        "flowing_layer_thickness_d_ci": _ci(boot(("profile", "flowing_layer_thickness_d"))),
        "surface_z_d": _num(prof.get("surface_z_d", math.nan)),
        "interface_z_d": _num(prof.get("interface_z_d", math.nan)),
        "linear_fit": prof.get("linear_fit"),
        "creep_length_d": _num(prof.get("creep_length_d", math.nan)),
        "creep_length_d_ci": _ci(boot(("profile", "creep_length_d"))),
        "creep_length_d_runs": {
            "mean": _num(float(fin.mean())) if fin.size else None,
            "std": _num(float(fin.std(ddof=1))) if fin.size > 1 else None,
            "n": int(fin.size),
        },
        "mu_fit": {
            name: param(("mu",), k, best["mu"][k]) for k, name in enumerate(("mu_s", "mu_2", "I0"))
        },
        "mu_fit_x0": {
            name: param(("mu_x0",), k, best["mu_x0"][k])
            for k, name in enumerate(("mu_s", "mu_2", "I0"))
        },
        "nu_fit": {
            name: param(("nu",), k, best["nu"][k]) for k, name in enumerate(("nu_max", "a"))
        },
        "nonlocal": nonlocal_entry,
        "n_boot": len(boots),
    }


def rheology_fits(gsf: GrainScaleFields, *, n_boot: int = N_BOOT, seed: int = 0,
                  nu_dense: float = 0.5) -> dict[str, Any]:
    """fits.json: one entry per speed (keys ``"6"``, ``"2.5"``, …)."""
    out: dict[str, Any] = {}
    for rpm, info in gsf.sums.speeds.items():
        stack = stack_runs(gsf.sums.of_speed(rpm), info)
        out[rpm_label(rpm)] = speed_fits(
            stack, info, gsf.sums.cell, convention=gsf.convention, nu_min=gsf.nu_min,
            min_samples=gsf.min_samples, nu_dense=nu_dense, n_boot=n_boot, seed=seed,
        )
    return out
