"""From additive cell sums to fields on the grid (numpy): docs/physics.md §4 literally.

Input: the per-(run, cell) sums of :mod:`drumrheo.fields.sums`, stacked as dense arrays
``[run, ix, iz]`` with a one-cell border (the exact overlaps spill into it). Runs are combined by
a weighted sum over the run axis (weights 1 for the plain average, bootstrap multiplicities for
confidence intervals), then everything is derived on the 2-D grid:

- ν from the exact overlaps; u = Σ m v / Σ m (drum frame; lab frame kept too);
- σ = σᶜ + σᵏ, σᶜ = ⟨Σ S⟩/|cell| symmetrised (|antisymmetric part| kept as a diagnostic),
  σᵏ = −⟨Σ m δv ⊗ δv⟩/|cell| = −(Σ m v ⊗ v − M u ⊗ u)/(N_frames |cell|) (tension positive);
- P = −σ_kk/2, τ = σ + P 1, |τ| = √(τ_ij τ_ij / 2);
- γ̇ by centred differences (one-sided next to masked cells), in the "study" convention
  γ̇_ij = ½(∂_i u_j + ∂_j u_i) or the "jop" one (no ½); γ̇ᵈ = γ̇ − ½ tr γ̇ 1, |γ̇ᵈ| likewise;
- I = |γ̇ᵈ| d / √(P/ρ), μ = |τ|/P, μ_xz = τ_xz |γ̇ᵈ| / (γ̇ᵈ_xz P), principal angles, δθ wrapped
  into (−90°, 90°], δ = |γ̇ᵈ| T/2.

The ``gdot_xx, gdot_xz, gdot_zz`` columns hold the strain-rate tensor in the chosen convention;
``gdot_norm`` is |γ̇ᵈ|. Angles are in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from drumrheo.errors import ConfigError
from drumrheo.fields.sums import SUM_COLUMNS, CellSums, SpeedInfo, spread_overlaps

FIELD_COLUMNS = (
    "rpm", "ix", "iz", "x_d", "z_d", "n_samples", "nu", "ux", "uz", "ux_lab", "uz_lab",
    "sigma_xx", "sigma_xz", "sigma_zz", "sigma_asym", "P", "tau_xx", "tau_xz", "tau_norm",
    "gdot_xx", "gdot_xz", "gdot_zz", "gdot_norm", "I", "mu", "mu_xz", "theta_tau",
    "theta_gdot", "dtheta", "deformation",
)  # fmt: skip

CONVENTION_FACTOR = {"study": 1.0, "jop": 2.0}


@dataclass
class RunStack:
    """Dense per-run sums of one speed: ``arrays[name][k, i, j]`` for run ``runs[k]`` and cell
    (ix0 + i, iz0 + j)."""

    runs: list[int]
    ix0: int
    iz0: int
    arrays: dict[str, np.ndarray]
    frames: np.ndarray  # frames of each run

    @property
    def shape(self) -> tuple[int, int]:
        a = self.arrays["n"]
        return int(a.shape[1]), int(a.shape[2])

    def combine(self, weights: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], float]:
        """Sums over runs with the given multiplicities; returns (grid sums, number of frames)."""
        w = np.ones(len(self.runs)) if weights is None else np.asarray(weights, dtype=float)
        grid = {k: np.tensordot(w, v, axes=1) for k, v in self.arrays.items()}
        return grid, float(w @ self.frames)

    def indices(self) -> tuple[np.ndarray, np.ndarray]:
        nx, nz = self.shape
        ix, iz = np.meshgrid(
            np.arange(self.ix0, self.ix0 + nx), np.arange(self.iz0, self.iz0 + nz), indexing="ij"
        )
        return ix, iz


def stack_runs(sums: pl.DataFrame, info: SpeedInfo, pad: int = 1) -> RunStack:
    """Dense arrays of one speed's per-(run, cell) sums, with ``pad`` empty cells around."""
    runs = sorted(info.frames_per_run)
    ix = sums["ix"].to_numpy()
    iz = sums["iz"].to_numpy()
    ix0, iz0 = int(ix.min()) - pad, int(iz.min()) - pad
    nx, nz = int(ix.max()) - ix0 + 1 + pad, int(iz.max()) - iz0 + 1 + pad
    run_index = {r: k for k, r in enumerate(runs)}
    k = np.array([run_index[int(r)] for r in sums["run"].to_list()], dtype=np.int64)
    arrays = {}
    for name in SUM_COLUMNS:
        a = np.zeros((len(runs), nx, nz))
        a[k, ix - ix0, iz - iz0] = sums[name].to_numpy().astype(float)
        arrays[name] = a
    frames = np.array([info.frames_per_run[r] for r in runs], dtype=float)
    return RunStack(runs, ix0, iz0, arrays, frames)


def masked_gradient(f: np.ndarray, valid: np.ndarray, h: float, axis: int) -> np.ndarray:
    """∂f along ``axis`` (spacing h): centred where both neighbours are valid, one-sided where one
    is, NaN where none is or the cell itself is masked."""
    g = np.where(valid, f, np.nan)
    g = np.moveaxis(g, axis, 0)
    fp = np.full_like(g, np.nan)
    fm = np.full_like(g, np.nan)
    fp[:-1] = g[1:]
    fm[1:] = g[:-1]
    vp, vm = np.isfinite(fp), np.isfinite(fm)
    with np.errstate(invalid="ignore"):
        out = np.where(
            vp & vm,
            (fp - fm) / (2 * h),
            np.where(vp, (fp - g) / h, np.where(vm, (g - fm) / h, np.nan)),
        )
    out = np.moveaxis(out, 0, axis)
    return np.where(valid, out, np.nan)


def principal_angle_deg(a_xx: np.ndarray, a_xz: np.ndarray, a_zz: np.ndarray) -> np.ndarray:
    """Direction of the major eigenvector of a symmetric 2×2 tensor: ½ atan2(2A_xz, A_xx − A_zz)."""
    return np.degrees(0.5 * np.arctan2(2.0 * a_xz, a_xx - a_zz))


def wrap_deg(angle: np.ndarray) -> np.ndarray:
    """Wrap an angle difference into (−90°, 90°]."""
    return 90.0 - np.mod(90.0 - angle, 180.0)


def derive(
    grid: dict[str, np.ndarray],
    n_frames: float,
    info: SpeedInfo,
    cell: float,
    *,
    convention: str = "study",
    nu_min: float = 0.1,
    min_samples: float = 1,
    gdot_floor_rel: float = 1e-2,
) -> dict[str, np.ndarray]:
    """Every field of docs/physics.md §4 on the grid, from cell sums summed over ``n_frames``
    frames."""
    if convention not in CONVENTION_FACTOR:
        raise ConfigError(f"strain_rate_convention = {convention!r}: allowed 'study' or 'jop'")
    d = info.mean_diameter
    area_m2 = (cell * d) ** 2
    norm = n_frames * area_m2
    out: dict[str, np.ndarray] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        out["n_samples"] = grid["n"]
        out["nu"] = spread_overlaps(grid) / (n_frames * cell * cell)
        mass = grid["m"]
        has = mass > 0
        for comp in ("ux", "uz", "ux_lab", "uz_lab"):
            out[comp] = np.where(has, grid[f"m_{comp}"] / mass, np.nan)
        ux, uz = out["ux"], out["uz"]
        kin_xx = -(grid["m_ux_ux"] - mass * ux * ux) / norm
        kin_xz = -(grid["m_ux_uz"] - mass * ux * uz) / norm
        kin_zz = -(grid["m_uz_uz"] - mass * uz * uz) / norm
        sxx = grid["s_xx"] / norm + np.where(has, kin_xx, 0.0)
        szz = grid["s_zz"] / norm + np.where(has, kin_zz, 0.0)
        sxz = 0.5 * (grid["s_xz"] + grid["s_zx"]) / norm + np.where(has, kin_xz, 0.0)
        out["sigma_xx"], out["sigma_xz"], out["sigma_zz"] = sxx, sxz, szz
        out["sigma_asym"] = np.abs(0.5 * (grid["s_xz"] - grid["s_zx"]) / norm)
        p = -0.5 * (sxx + szz)
        out["P"] = p
        t_xx, t_zz, t_xz = sxx + p, szz + p, sxz
        out["tau_xx"], out["tau_xz"] = t_xx, t_xz
        out["tau_norm"] = np.sqrt(0.5 * (t_xx**2 + t_zz**2 + 2.0 * t_xz**2))

        valid = (out["nu"] >= nu_min) & (grid["n"] >= min_samples) & has
        h = cell * d
        dux_dx = masked_gradient(ux, valid, h, axis=0)
        dux_dz = masked_gradient(ux, valid, h, axis=1)
        duz_dx = masked_gradient(uz, valid, h, axis=0)
        duz_dz = masked_gradient(uz, valid, h, axis=1)
        f = CONVENTION_FACTOR[convention]
        g_xx, g_zz = f * dux_dx, f * duz_dz
        g_xz = 0.5 * f * (dux_dz + duz_dx)
        out["gdot_xx"], out["gdot_xz"], out["gdot_zz"] = g_xx, g_xz, g_zz
        trace = g_xx + g_zz
        gd_xx, gd_zz = g_xx - 0.5 * trace, g_zz - 0.5 * trace
        gnorm = np.sqrt(0.5 * (gd_xx**2 + gd_zz**2 + 2.0 * g_xz**2))
        out["gdot_norm"] = gnorm
        pos = p > 0
        out["I"] = np.where(pos, gnorm * d / np.sqrt(np.where(pos, p, np.nan) / info.density),
                            np.nan)
        out["mu"] = np.where(pos, out["tau_norm"] / p, np.nan)
        finite = gnorm[np.isfinite(gnorm)]
        floor = gdot_floor_rel * float(np.percentile(finite, 95)) if finite.size else np.inf
        ok_xz = pos & (np.abs(g_xz) >= floor) & (np.abs(g_xz) > 0)
        out["mu_xz"] = np.where(ok_xz, t_xz * gnorm / (g_xz * p), np.nan)
        out["theta_tau"] = principal_angle_deg(t_xx, t_xz, t_zz)
        theta_g = principal_angle_deg(gd_xx, g_xz, gd_zz)
        out["theta_gdot"] = theta_g
        out["dtheta"] = wrap_deg(out["theta_tau"] - theta_g)
        period = 60.0 / abs(info.rpm) if info.rpm != 0 else np.nan
        out["deformation"] = gnorm * period / 2.0
    return out


def fields_of_speed(
    stack: RunStack,
    info: SpeedInfo,
    cell: float,
    *,
    weights: np.ndarray | None = None,
    convention: str = "study",
    nu_min: float = 0.1,
    min_samples: float = 1,
) -> dict[str, np.ndarray]:
    grid, n_frames = stack.combine(weights)
    return derive(grid, n_frames, info, cell, convention=convention, nu_min=nu_min,
                  min_samples=min_samples)


def to_table(f: dict[str, np.ndarray], stack: RunStack, info: SpeedInfo, cell: float
             ) -> pl.DataFrame:
    """One row per cell that holds a grain centre or some overlap, docs/dataset.md columns."""
    ix, iz = stack.indices()
    keep = (f["n_samples"] > 0) | (f["nu"] > 1e-12)
    cols: dict[str, np.ndarray] = {
        "rpm": np.full(int(keep.sum()), info.rpm),
        "ix": ix[keep].astype(np.int32),
        "iz": iz[keep].astype(np.int32),
        "x_d": ix[keep] * cell,
        "z_d": iz[keep] * cell,
        "n_samples": f["n_samples"][keep].astype(np.int64),
    }
    for name in FIELD_COLUMNS[6:]:
        cols[name] = f[name][keep].astype(float)
    return pl.DataFrame(cols).select(FIELD_COLUMNS)


def fields_table(
    sums: CellSums, *, convention: str = "study", nu_min: float = 0.1, min_samples: float = 1
) -> pl.DataFrame:
    """The fields of every speed, averaged over all frames of all runs."""
    tables = []
    for rpm, info in sums.speeds.items():
        stack = stack_runs(sums.of_speed(rpm), info)
        f = fields_of_speed(stack, info, sums.cell, convention=convention, nu_min=nu_min,
                            min_samples=min_samples)
        tables.append(to_table(f, stack, info, sums.cell))
    return pl.concat(tables).sort("rpm", "ix", "iz")


__all__ = [
    "FIELD_COLUMNS",
    "RunStack",
    "derive",
    "fields_table",
    "masked_gradient",
    "principal_angle_deg",
    "stack_runs",
    "wrap_deg",
]
