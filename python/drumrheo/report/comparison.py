"""Two datasets side by side, realisation by realisation (`drumrheo validate`, issue 10).

Each run of each dataset is analysed alone by `drumrheo.analysis.analyze` (the caller does that)
and reduced here to the same numbers, whatever engine wrote it:

- from the analysis results: the surface angle, the flowing-layer thickness, the creep length,
  the μ(I) and ν(I) fits, the x = 0 profiles u_x(z) and ν(z) (drum frame), and |τ|/P, ν and |δθ|
  of the valid cells averaged in bins of I (weights: grain-centre samples, as the fits);
- from the grains table (end-of-step positions and radii of every frame, both codes read the same
  way): the overlap δ = r_i + r_j − |x_i − x_j| of every overlapping pair of every frame, in % of
  the mean diameter (mean, 99th percentile, largest; the median over frames of each frame's
  largest; the largest grain–wall overlap), and the bed-centroid surface angle of each frame
  (atan2(c_x, −c_y) of the area-weighted centroid, the estimate both engines log), whose rms over
  the frames tells steady rolling from avalanching;
- sweeps per step over the recorded turn: the stats table's sweeps_mean/sweeps_max/
  unconverged_steps when the engine wrote them, else its run manifest's mean_sweeps_per_step,
  max_sweeps_per_step and frac_steps_at_cap.

A reference of one realisation is compared with the spread of the other dataset's runs, not
point by point: the table gives each side's mean, the run-to-run standard deviation and the
difference in units of it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.paths import rpm_label
from drumrheo.report.results import FIELDS_FILE, FITS_FILE, PROFILES_FILE

#: Edges of the I bins (log-spaced, 4 per decade from 1e-4 to 1): fixed, so that both datasets
#: are binned alike whatever range each covers.
I_EDGES = np.logspace(-4.0, 0.0, 17)
#: Cells below this packing fraction are left out of the binned curves (the fits' ν_min).
NU_MIN = 0.1

#: The scalars of the table: key, label, unit.
SCALARS: tuple[tuple[str, str, str], ...] = (
    ("surface_angle_deg", "surface angle (analysis)", "°"),
    ("frame_angle_mean_deg", "bed-centroid angle, mean over frames", "°"),
    ("frame_angle_rms_deg", "bed-centroid angle, rms over frames", "°"),
    ("flowing_layer_thickness_d", "flowing-layer thickness h", "d"),
    ("creep_length_d", "creep length ξ", "d"),
    ("mu_s", "μ(I) fit μ_s", ""),
    ("mu_2", "μ(I) fit μ_2", ""),
    ("I0", "μ(I) fit I₀", ""),
    ("nu_max", "ν(I) fit ν_max", ""),
    ("nu_a", "ν(I) fit a", ""),
    ("overlap_mean_pct", "overlap, mean over overlapping pairs", "% d"),
    ("overlap_p99_pct", "overlap, 99th percentile", "% d"),
    ("overlap_max_pct", "overlap, largest", "% d"),
    ("frame_max_overlap_median_pct", "largest overlap of a frame, median over frames", "% d"),
    ("wall_overlap_max_pct", "grain–wall overlap, largest", "% d"),
    ("overlapping_pairs_per_grain", "overlapping pairs per grain", ""),
    ("sweeps_mean", "NLGS sweeps per step, mean", ""),
    ("sweeps_max", "NLGS sweeps per step, max", ""),
    ("frac_unconverged", "steps at the sweep cap (not converged)", "fraction"),
)


def pair_overlaps(x: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """δ = r_i + r_j − |x_i − x_j| of every pair of disks with δ > 0 (one frame)."""
    from scipy.spatial import cKDTree

    pts = np.column_stack([x, y])
    pairs = cKDTree(pts).query_pairs(2.0 * float(r.max()), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    delta = r[i] + r[j] - np.hypot(x[i] - x[j], y[i] - y[j])
    return delta[delta > 0]


def centroid_angle_deg(x: np.ndarray, y: np.ndarray, r: np.ndarray) -> float:
    """atan2(c_x, −c_y) of the area-weighted centroid, in degrees."""
    w = r * r
    return math.degrees(math.atan2(float(np.sum(w * x)), -float(np.sum(w * y))))


def grain_measures(ds: Dataset, rpm: float, run: int) -> dict[str, float]:
    """Overlap statistics and bed-centroid angles of one run, from its grains table."""
    meta = ds.metadata(rpm, run)
    d = float(meta["mean_diameter"])
    big_r = float(meta["drum_radius"])
    lf = ds.grains.filter((pl.col("rpm") == rpm) & (pl.col("run") == run))
    g = lf.select("frame", "x", "y", "radius").collect().sort("frame", maintain_order=True)
    frame = g["frame"].to_numpy()
    x, y = g["x"].to_numpy(), g["y"].to_numpy()
    r = g["radius"].to_numpy().astype(float)
    starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1]])
    ends = np.r_[starts[1:], len(frame)]
    deltas, frame_max, angles, wall_max = [], [], [], 0.0
    for a, b in zip(starts, ends, strict=True):
        dl = pair_overlaps(x[a:b], y[a:b], r[a:b])
        deltas.append(dl)
        frame_max.append(float(dl.max()) if dl.size else 0.0)
        angles.append(centroid_angle_deg(x[a:b], y[a:b], r[a:b]))
        wall = np.hypot(x[a:b], y[a:b]) + r[a:b] - big_r
        wall_max = max(wall_max, float(wall.max()))
    all_d = np.concatenate(deltas) if deltas else np.zeros(0)
    ang = np.asarray(angles)
    pct = 100.0 / d
    n_frames = len(starts)
    return {
        "overlap_mean_pct": float(all_d.mean()) * pct if all_d.size else 0.0,
        "overlap_p99_pct": float(np.percentile(all_d, 99)) * pct if all_d.size else 0.0,
        "overlap_max_pct": float(all_d.max()) * pct if all_d.size else 0.0,
        "frame_max_overlap_median_pct": float(np.median(frame_max)) * pct,
        "wall_overlap_max_pct": max(wall_max, 0.0) * pct,
        "overlapping_pairs_per_grain": all_d.size / max(len(frame), 1),
        "frame_angle_mean_deg": float(ang.mean()),
        "frame_angle_rms_deg": float(ang.std()),
        "frames": float(n_frames),
    }


def solver_measures(ds: Dataset, rpm: float, run: int) -> dict[str, float]:
    """Sweeps per step over the recorded turn (stats table, else the run manifest)."""
    nan = math.nan
    out = {"sweeps_mean": nan, "sweeps_max": nan, "frac_unconverged": nan}
    stats = ds.stats
    if stats is not None and {"sweeps_mean", "sweeps_max"} <= set(ds.columns("stats")):
        cols = ["frame", "sweeps_mean", "sweeps_max"]
        unconverged = "unconverged_steps" in ds.columns("stats")
        if unconverged:
            cols.append("unconverged_steps")
        s = stats.filter((pl.col("rpm") == rpm) & (pl.col("run") == run)
                         & (pl.col("frame") >= 0)).select(cols).collect()
        # One row per frame, each over the same number of steps: the mean of the rows' means is
        # the mean over the steps.
        if s.height and s["sweeps_mean"].null_count() < s.height:
            out["sweeps_mean"] = float(s["sweeps_mean"].mean())  # type: ignore[arg-type]
            out["sweeps_max"] = float(s["sweeps_max"].max())  # type: ignore[arg-type]
            if unconverged:
                spf = _steps_per_frame(ds, rpm, run)
                if spf:
                    total = float(s["unconverged_steps"].sum())
                    out["frac_unconverged"] = total / (spf * s.height)
            return out
    manifest = next((m for m in ds.runs if m.get("rpm") == rpm and m.get("run") == run), {})
    for key, name in (("sweeps_mean", "mean_sweeps_per_step"),
                      ("sweeps_max", "max_sweeps_per_step"),
                      ("frac_unconverged", "frac_steps_at_cap")):
        if isinstance(manifest.get(name), int | float):
            out[key] = float(manifest[name])
    return out


def _steps_per_frame(ds: Dataset, rpm: float, run: int) -> int | None:
    meta = ds.metadata(rpm, run)
    for key in ("steps_per_frame",):
        if isinstance(meta.get(key), int):
            return int(meta[key])
    cfg = meta.get("config")
    if isinstance(cfg, dict) and isinstance(cfg.get("steps_per_frame"), int):
        return int(cfg["steps_per_frame"])
    omega, dt, n = meta.get("omega"), meta.get("dt"), meta.get("n_frames")
    if all(isinstance(v, int | float) and v for v in (omega, dt, n)):
        return round(2.0 * math.pi / abs(float(omega)) / float(dt) / float(n))  # type: ignore[arg-type]
    return None


def _binned(f: pl.DataFrame) -> dict[str, list[float]]:
    valid = f.filter((pl.col("nu") >= NU_MIN) & pl.col("mu").is_finite() & pl.col("I").is_finite()
                     & (pl.col("I") > 0) & (pl.col("n_samples") > 0))
    i = valid["I"].to_numpy()
    w = valid["n_samples"].to_numpy().astype(float)
    k = np.digitize(i, I_EDGES) - 1
    out: dict[str, list[float]] = {"mu": [], "nu": [], "dtheta": [], "weight": []}
    cols = {"mu": valid["mu"].to_numpy(), "nu": valid["nu"].to_numpy(),
            "dtheta": np.abs(valid["dtheta"].to_numpy())}
    for b in range(len(I_EDGES) - 1):
        sel = k == b
        wb = w[sel]
        out["weight"].append(float(wb.sum()))
        for name, v in cols.items():
            ok = np.isfinite(v[sel])
            out[name].append(float(np.average(v[sel][ok], weights=wb[ok]))
                             if ok.any() and wb[ok].sum() > 0 else math.nan)
    return out


def analysis_measures(results: Path, rpm: float) -> dict[str, Any]:
    """Scalars, x = 0 profiles and binned curves of one speed from an analysis results dir."""
    fits = json.loads((results / FITS_FILE).read_text())[rpm_label(rpm)]

    def val(entry: dict[str, Any] | None) -> float:
        v = None if entry is None else entry.get("value")
        return math.nan if v is None else float(v)

    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    scalars = {
        "surface_angle_deg": num(fits.get("surface_angle_deg")),
        "flowing_layer_thickness_d": num(fits.get("flowing_layer_thickness_d")),
        "creep_length_d": num(fits.get("creep_length_d")),
        "mu_s": val(fits["mu_fit"].get("mu_s")),
        "mu_2": val(fits["mu_fit"].get("mu_2")),
        "I0": val(fits["mu_fit"].get("I0")),
        "nu_max": val(fits["nu_fit"].get("nu_max")),
        "nu_a": val(fits["nu_fit"].get("a")),
    }
    prof = pl.read_parquet(results / PROFILES_FILE).filter(pl.col("rpm") == rpm).sort("z_d")
    fields = pl.read_parquet(results / FIELDS_FILE).filter(pl.col("rpm") == rpm)
    return {
        "scalars": scalars,
        "profile": {"z_d": prof["z_d"].to_list(), "ux": prof["ux"].to_list(),
                    "nu": prof["nu"].to_list()},
        "binned": _binned(fields),
    }


@dataclass
class RunMeasures:
    """Everything the comparison takes from one run."""

    label: str
    scalars: dict[str, float]
    profile: dict[str, list[float]]
    binned: dict[str, list[float]]
    extra: dict[str, Any] = field(default_factory=dict)


def measure_run(ds: Dataset, rpm: float, run: int, results: Path, label: str) -> RunMeasures:
    """The measures of one run (``results``: its own analysis, the run analysed alone)."""
    a = analysis_measures(results, rpm)
    scalars = dict(a["scalars"])
    grains = grain_measures(ds, rpm, run)
    frames = grains.pop("frames")
    scalars.update(grains)
    scalars.update(solver_measures(ds, rpm, run))
    return RunMeasures(label, scalars, a["profile"], a["binned"], {"frames": frames})


def _stats(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    nan = math.nan
    if v.size == 0:
        return {"mean": nan, "sd": nan, "min": nan, "max": nan, "n": 0}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else nan,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def _on_grid(runs: Sequence[RunMeasures], z: Sequence[float], name: str) -> np.ndarray:
    out = np.full((len(runs), len(z)), np.nan)
    index = {round(v, 6): k for k, v in enumerate(z)}
    for i, m in enumerate(runs):
        for zz, v in zip(m.profile["z_d"], m.profile[name], strict=True):
            k = index.get(round(zz, 6))
            if k is not None and v is not None:
                out[i, k] = v
    return out


def run_to_run_sd(reference: dict[str, float], other: dict[str, float]) -> float:
    """The run-to-run standard deviation a difference of means is read against: the other
    side's when the reference is one realisation (`drumrheo validate`: does it lie within the
    other code's scatter?), pooled over both sides when each has several runs (two campaigns of
    one code, `benchmarks/numerics.py`), so that two runs that happen to agree closely on one
    side do not make an ordinary difference look like tens of sd."""
    if reference["n"] < 2 or not np.isfinite(reference["sd"]):
        return other["sd"]
    if other["n"] < 2 or not np.isfinite(other["sd"]):
        return reference["sd"]
    dof = reference["n"] + other["n"] - 2
    return math.sqrt(((reference["n"] - 1) * reference["sd"] ** 2
                      + (other["n"] - 1) * other["sd"] ** 2) / dof)


def compare(reference: Sequence[RunMeasures], other: Sequence[RunMeasures]) -> dict[str, Any]:
    """The comparison of one speed: each scalar's per-side statistics and the difference in
    units of the run-to-run standard deviation (`run_to_run_sd`); profiles on a common z grid;
    binned curves (mean and sd over runs per bin)."""
    rows = []
    for key, label, unit in SCALARS:
        ref_runs = [m.scalars.get(key, math.nan) for m in reference]
        oth_runs = [m.scalars.get(key, math.nan) for m in other]
        ref, oth = _stats(ref_runs), _stats(oth_runs)
        diff = ref["mean"] - oth["mean"]
        sd = run_to_run_sd(ref, oth)
        rows.append({"key": key, "label": label, "unit": unit, "reference": ref, "drumrheo": oth,
                     "reference_runs": ref_runs, "drumrheo_runs": oth_runs, "difference": diff,
                     "sd": sd,
                     "difference_in_sd": diff / sd if np.isfinite(sd) and sd > 0 else math.nan})
    z = sorted({round(v, 6) for m in (*reference, *other) for v in m.profile["z_d"]})
    profiles: dict[str, Any] = {"z_d": z}
    for name in ("ux", "nu"):
        for side, runs in (("reference", reference), ("drumrheo", other)):
            grid = _on_grid(runs, z, name)
            profiles[f"{side}_{name}_runs"] = grid.tolist()
    binned: dict[str, Any] = {"I_edges": I_EDGES.tolist()}
    for name in ("mu", "nu", "dtheta", "weight"):
        for side, runs in (("reference", reference), ("drumrheo", other)):
            binned[f"{side}_{name}_runs"] = [m.binned[name] for m in runs]
    return {"scalars": rows, "profiles": profiles, "binned": binned,
            "runs": {"reference": [m.label for m in reference],
                     "drumrheo": [m.label for m in other]}}
