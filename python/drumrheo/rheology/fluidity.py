"""The nonlocal test (docs/physics.md §5, "Nonlocal fluidity"): does the granular fluidity model
of Kamrin & Koval (PRL 108, 178301, 2012) produce the creep below the flowing layer that local
μ(I) cannot?

Along the x = 0 column, with lengths in d and the fields of one speed:

- measured fluidity g = |γ̇ᵈ| / μ (1/s, the analysis' strain-rate convention);
- local fluidity g_loc = √(P/(ρ d²)) (μ − μ_s)/(b μ) where μ > μ_s, else 0, with μ_s and
  b = (μ₂ − μ_s)/I₀ (the small-I slope) from the whole drum's μ(I) fit: local μ(I) predicts g =
  g_loc, no flow at all where μ ≤ μ_s;
- nonlocal: ξ_c² g'' = g − g_loc with ξ_c = A/√|μ − μ_s| (d), solved on the measured μ(z), P(z)
  by finite differences (a tridiagonal solve), g measured at the top cell, zero flux g' = 0 at
  the bottom cell above the drum wall;
- A by least squares on ln g over the creep cells (the cells of the creep-length fit of
  `drumrheo.rheology.profiles`, inside the domain), and the velocity of each model integrated
  from the deepest creep cell, du/dz = (2/f) g μ with f the convention's factor (simple shear).

The equation is linear and homogeneous in (g, g_loc), and g_loc scales with the convention as g
does (I, hence 1/b, carries the same factor), so A does not depend on the convention.

`nonlocal_fit` returns the fits.json ``nonlocal`` entry of one profile; a profile it cannot fit
(no μ(I) law, no interface, fewer than ``MIN_CREEP_CELLS`` creep cells) gives ``A = None`` with
the reason in ``note``, never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from drumrheo.fields.tensors import CONVENTION_FACTOR

#: Fewer creep cells than this and A is not fitted (the creep-length fit needs as many).
MIN_CREEP_CELLS = 3
#: The search range of A. Published values are 0.4–0.9 (Kamrin & Koval 2012; Henann & Kamrin,
#: PNAS 110, 6730, 2013); a fit at either end is flagged (``A_at_bound``).
A_RANGE = (1e-2, 20.0)
#: Grid of ln A scanned before the zoom: the cost is not convex in A far from the optimum
#: (g → 0 as A → 0 below μ_s), so a scan finds the basin first.
N_SCAN = 61


@dataclass
class Column:
    """One x = 0 profile: the cells of the column ordered from the top down, lengths in d."""

    z: np.ndarray  # cell centres, d, decreasing, uniform spacing
    mu: np.ndarray
    p: np.ndarray  # Pa
    g: np.ndarray  # measured fluidity |γ̇ᵈ|/μ, 1/s
    g_loc: np.ndarray  # 1/s
    ux: np.ndarray  # drum frame, m/s


def local_fluidity(mu: np.ndarray, p: np.ndarray, mu_s: float, b: float, density: float,
                   d: float) -> np.ndarray:
    """g_loc = √(P/(ρ d²)) (μ − μ_s)/(b μ) for μ > μ_s, else 0 (1/s)."""
    mu, p = np.asarray(mu, dtype=float), np.asarray(p, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.sqrt(np.maximum(p, 0.0) / density) / d * (mu - mu_s) / (b * mu)
    return np.where(mu > mu_s, g, 0.0)


def solve_fluidity(z: np.ndarray, mu: np.ndarray, g_loc: np.ndarray, mu_s: float, a: float,
                   g_top: float) -> np.ndarray:
    """g of ξ_c² g'' = g − g_loc, ξ_c = a/√|μ − μ_s|, on cells ``z`` (top first, uniform
    spacing, d): g = ``g_top`` at the first cell, g' = 0 at the last.

    Each row is divided by ξ_c², so a cell at μ = μ_s (ξ_c infinite) reads g'' = 0 instead of
    overflowing; the matrix is then diagonally dominant with off-diagonals of one sign, so g ≥ 0
    whenever g_top, g_loc ≥ 0."""
    n = len(z)
    h = abs(float(z[0] - z[1]))
    s = np.abs(np.asarray(mu, dtype=float) - mu_s) / (a * a)  # 1/ξ_c², 1/d²
    ab = np.zeros((3, n))  # banded: upper, diagonal, lower
    rhs = -s * np.asarray(g_loc, dtype=float)
    ab[1] = -2.0 / h**2 - s
    ab[0, 1:] = 1.0 / h**2
    ab[2, :-1] = 1.0 / h**2
    # zero flux at the bottom: ghost cell g_n = g_{n-2}
    ab[2, n - 2] = 2.0 / h**2
    # Dirichlet at the top
    ab[1, 0], ab[0, 1], rhs[0] = 1.0, 0.0, g_top
    return np.asarray(linalg.solve_banded((1, 1), ab, rhs))


def solve_fluidity_many(z: np.ndarray, mu: np.ndarray, g_loc: np.ndarray, mu_s: float,
                        a: np.ndarray, g_top: float) -> np.ndarray:
    """`solve_fluidity` for every value of ``a`` at once, ``[len(a), len(z)]``: the Thomas
    algorithm vectorised over ``a`` (the scan of `fit_a`; no pivoting is needed, the matrix is
    diagonally dominant)."""
    a = np.asarray(a, dtype=float)[:, None]
    n = len(z)
    h2 = float(z[0] - z[1]) ** 2
    s = np.abs(np.asarray(mu, dtype=float) - mu_s)[None, :] / (a * a)
    diag = -2.0 / h2 - s
    rhs = -s * np.asarray(g_loc, dtype=float)[None, :]
    diag[:, 0], rhs[:, 0] = 1.0, g_top
    up = np.full(n, 1.0 / h2)
    up[0] = 0.0  # Dirichlet row
    lo = np.full(n, 1.0 / h2)
    lo[n - 1] = 2.0 / h2  # zero flux: ghost cell g_n = g_{n-2}
    cp = np.empty_like(diag)
    dp = np.empty_like(diag)
    cp[:, 0], dp[:, 0] = up[0] / diag[:, 0], rhs[:, 0] / diag[:, 0]
    for k in range(1, n):
        m = diag[:, k] - lo[k] * cp[:, k - 1]
        cp[:, k] = up[k] / m if k < n - 1 else 0.0
        dp[:, k] = (rhs[:, k] - lo[k] * dp[:, k - 1]) / m
    g = np.empty_like(diag)
    g[:, -1] = dp[:, -1]
    for k in range(n - 2, -1, -1):
        g[:, k] = dp[:, k] - cp[:, k] * g[:, k + 1]
    return g


def velocity_profile(z: np.ndarray, g: np.ndarray, mu: np.ndarray, d: float, factor: float,
                     anchor: int, u_anchor: float) -> np.ndarray:
    """u(z) with du/dz = (2/factor) g μ (simple shear: |γ̇ᵈ| = factor |du/dz| / 2), z in d
    (top first), u = ``u_anchor`` at cell ``anchor`` (m/s)."""
    rate = 2.0 / factor * g * mu  # du/dz, 1/s
    # trapezoid from the bottom up: z decreases with the index
    steps = 0.5 * (rate[:-1] + rate[1:]) * (z[:-1] - z[1:]) * d
    u = np.zeros(len(z))
    u[:-1] = np.cumsum(steps[::-1])[::-1]
    return u - u[anchor] + u_anchor


def _r2(y: np.ndarray, model: np.ndarray) -> float | None:
    """1 − Σ(y − model)²/Σ(y − ȳ)²: the fraction of the variance of y the model explains
    (negative when it does worse than the mean)."""
    if not np.all(np.isfinite(model)):
        return None
    tot = float(np.sum((y - y.mean()) ** 2))
    return None if tot == 0 else 1.0 - float(np.sum((y - model) ** 2)) / tot


def _log(v: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(np.maximum(v, 0.0))


def column(z_d: np.ndarray, mu: np.ndarray, p: np.ndarray, gdot: np.ndarray, ux: np.ndarray,
           *, mu_s: float, b: float, density: float, d: float, cell: float, z_s: float,
           wall_z_d: float) -> Column | None:
    """The model's domain: from the top, the contiguous cells at or below the surface z_s, wholly
    inside the drum (lower edge above the wall at ``wall_z_d``: a cell cut by the wall holds the
    wall's contacts in a fraction of its area) with finite μ, P > 0 and a finite |γ̇ᵈ|."""
    order = np.argsort(z_d)[::-1]
    z, mu, p, gdot, ux = (np.asarray(a, dtype=float)[order] for a in (z_d, mu, p, gdot, ux))
    ok = ((z <= z_s) & (z - cell / 2 >= wall_z_d) & np.isfinite(mu) & (mu > 0)
          & np.isfinite(p) & (p > 0) & np.isfinite(gdot))
    idx = np.nonzero(ok)[0]
    if len(idx) < 2:
        return None
    # contiguous: next index and one cell lower (a table of cells may skip empty ones)
    k = 1
    while (k < len(idx) and idx[k] == idx[k - 1] + 1
           and abs(z[idx[k - 1]] - z[idx[k]] - cell) < 1e-6):
        k += 1
    sel = idx[:k]
    if len(sel) < 2:
        return None
    z, mu, p, gdot, ux = z[sel], mu[sel], p[sel], gdot[sel], ux[sel]
    return Column(z, mu, p, gdot / mu, local_fluidity(mu, p, mu_s, b, density, d), ux)


def creep_cells(col: Column, z0: float, creep_floor: float = 1e-3) -> np.ndarray:
    """Indices of the creep cells in ``col``: from the first cell below z0, contiguous while the
    drum-frame u_x > creep_floor × its value there (the range of the creep-length fit) and g > 0."""
    below = np.nonzero(col.z < z0)[0]
    if len(below) == 0:
        return np.zeros(0, dtype=np.int64)
    start = int(below[0])
    top = col.ux[start]
    if not (np.isfinite(top) and top > 0):
        return np.zeros(0, dtype=np.int64)
    k = start
    while (k < len(col.z) and np.isfinite(col.ux[k]) and col.ux[k] > creep_floor * top
           and col.g[k] > 0):
        k += 1
    return np.arange(start, k)


def fit_a(col: Column, creep: np.ndarray, mu_s: float) -> tuple[float, float, bool]:
    """(A, its standard error, whether A is at an end of ``A_RANGE``) minimising
    Σ (ln g_model − ln g)² over the creep cells.

    The standard error is linearised: the scatter of ln g about the model, s² = Σ r²/(n − 1),
    through the fit (s²/JᵀJ, J = ∂r/∂ln A) and through the measured top value the solve starts
    from (one more cell with the same scatter, moving the optimum by −JᵀK/JᵀJ per unit of its
    ln g, K = ∂r/∂ln g_top). Holding the top value fixed would make the error 3× too small on
    the synthetic profile of tests/test_nonlocal.py; with it, it matches A's scatter."""
    target = np.log(col.g[creep])

    def resid(log_a: float, log_top: float = 0.0) -> np.ndarray:
        g = solve_fluidity(col.z, col.mu, col.g_loc, mu_s, math.exp(log_a),
                           float(col.g[0]) * math.exp(log_top))
        # g ≥ 0 (M-matrix); a model at rest in a cell is an enormous, finite miss
        return np.log(np.maximum(g[creep], 1e-300)) - target

    def cost(log_a: float) -> float:
        return float(np.sum(resid(log_a) ** 2))

    def costs(log_a: np.ndarray) -> np.ndarray:
        g = solve_fluidity_many(col.z, col.mu, col.g_loc, mu_s, np.exp(log_a), float(col.g[0]))
        return np.sum((np.log(np.maximum(g[:, creep], 1e-300)) - target) ** 2, axis=1)

    lo, hi = math.log(A_RANGE[0]), math.log(A_RANGE[1])
    grid = np.linspace(lo, hi, N_SCAN)
    c = costs(grid)
    k = int(np.argmin(c))
    # zoom on the best scan point: three grids of 21 points, each spanning its neighbours (the
    # spacing falls 10× a round, to 10⁻⁴ in ln A), then the vertex of the parabola through the
    # last three points
    for _ in range(3):
        grid = np.linspace(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)], 21)
        c = costs(grid)
        k = int(np.argmin(c))
    log_a = float(grid[k])
    if 0 < k < len(grid) - 1:
        curv = c[k - 1] - 2 * c[k] + c[k + 1]
        if curv > 0:
            log_a += 0.5 * float(grid[1] - grid[0]) * float(c[k - 1] - c[k + 1]) / float(curv)
    step = 1e-4
    jac = (resid(log_a + step) - resid(log_a - step)) / (2 * step)
    top = (resid(log_a, step) - resid(log_a, -step)) / (2 * step)
    dof = len(creep) - 1
    jj = float(jac @ jac)
    se_log = math.nan
    if dof > 0 and jj > 0:
        s2 = cost(log_a) / dof
        se_log = math.sqrt(s2 / jj + s2 * (float(jac @ top) / jj) ** 2)
    a = math.exp(log_a)
    at_bound = bool(log_a - lo < 0.05 or hi - log_a < 0.05)
    return a, a * se_log, at_bound


def _empty(note: str) -> dict[str, Any]:
    return {"A": None, "A_se": None, "note": note}


def _sub(col: Column, start: int) -> Column:
    return Column(col.z[start:], col.mu[start:], col.p[start:], col.g[start:],
                  col.g_loc[start:], col.ux[start:])


def nonlocal_fit(z_d: np.ndarray, mu: np.ndarray, p: np.ndarray, gdot: np.ndarray,
                 ux: np.ndarray, *, mu_law: tuple[float, float, float], density: float, d: float,
                 cell: float, z_s: float, z0: float, wall_z_d: float, convention: str = "study",
                 creep_floor: float = 1e-3, curves: bool = True) -> dict[str, Any]:
    """The fits.json ``nonlocal`` entry of one x = 0 profile (z in d; P in Pa; |γ̇ᵈ| in 1/s;
    u_x in m/s, drum frame); ``mu_law`` = (μ_s, μ₂, I₀) of the μ(I) fit; ``z_s``, ``z0``: the
    surface and the interface of the profile fits. ``curves=False`` (bootstrap refits) leaves
    out the sensitivity refit and the measured and modelled profiles (``profile``) of figure 8.

    The solve starts at the interface: its top cell is the lowest cell at or above z0, where g
    is the measured one (docs/physics.md §5 says why not at the surface; ``surface_top`` is
    that variant, for comparison)."""
    mu_s, mu_2, i0 = mu_law
    if not all(math.isfinite(v) for v in mu_law) or not (mu_2 > mu_s and i0 > 0):
        return _empty(f"no usable mu(I) fit (mu_s, mu_2, I0 = {mu_s:.4g}, {mu_2:.4g}, {i0:.4g})")
    if not (math.isfinite(z_s) and math.isfinite(z0)):
        return _empty("no surface or interface z0 in the x = 0 profile")
    b = (mu_2 - mu_s) / i0
    full = column(z_d, mu, p, gdot, ux, mu_s=mu_s, b=b, density=density, d=d, cell=cell,
                  z_s=z_s, wall_z_d=wall_z_d)
    if full is None:
        return _empty("fewer than 2 cells with finite mu, P > 0 and strain rate below the surface")
    above = np.nonzero(full.z >= z0)[0]
    top = int(above[-1]) if len(above) else 0
    col = _sub(full, top)
    creep = creep_cells(col, z0, creep_floor)
    if len(creep) < MIN_CREEP_CELLS:
        return _empty(f"too few creep cells at x = 0: {len(creep)} below z0 = {z0:.2f} d "
                      f"(at least {MIN_CREEP_CELLS} needed)")
    a, a_se, at_bound = fit_a(col, creep, mu_s)
    g_nl = solve_fluidity(col.z, col.mu, col.g_loc, mu_s, a, float(col.g[0]))
    factor = CONVENTION_FACTOR[convention]
    anchor = int(creep[-1])
    u0 = float(col.ux[anchor])
    u_nl = velocity_profile(col.z, g_nl, col.mu, d, factor, anchor, u0)
    u_loc = velocity_profile(col.z, col.g_loc, col.mu, d, factor, anchor, u0)
    u_rate = velocity_profile(col.z, col.g, col.mu, d, factor, anchor, u0)
    lg, lu = np.log(col.g[creep]), np.log(col.ux[creep])
    rest = col.g_loc[creep] <= 0
    out: dict[str, Any] = {
        "A": a,
        "A_se": a_se,
        "A_at_bound": at_bound,
        "mu_s": mu_s,
        "b": b,
        "domain_z_d": [float(col.z[-1]), float(col.z[0])],
        "creep_z_d": [float(col.z[creep[-1]]), float(col.z[creep[0]])],
        "n_creep_cells": len(creep),
        "local_rest_fraction": float(rest.mean()),
        "r2_log_g": {"nonlocal": _r2(lg, _log(g_nl[creep])),
                     "local": None if rest.any() else _r2(lg, _log(col.g_loc[creep]))},
        "r2_log_u": {"nonlocal": _r2(lu, _log(u_nl[creep])),
                     "local": _r2(lu, _log(u_loc[creep])),
                     "measured_rate": _r2(lu, _log(u_rate[creep]))},
        "note": f"A at an end of its search range {list(A_RANGE)}" if at_bound else None,
    }
    if curves:
        creep_full = creep + top
        a_s, _, _ = fit_a(full, creep_full, mu_s)
        g_s = solve_fluidity(full.z, full.mu, full.g_loc, mu_s, a_s, float(full.g[0]))
        out["surface_top"] = {"A": a_s, "r2_log_g": _r2(lg, _log(g_s[creep_full]))}
        pad = np.full(top, np.nan)
        arrays = {
            "z_d": full.z, "mu": full.mu, "g": full.g, "g_local": full.g_loc,
            "g_nonlocal": np.concatenate([pad, g_nl]), "ux": full.ux,
            "ux_local": np.concatenate([pad, u_loc]),
            "ux_nonlocal": np.concatenate([pad, u_nl]),
        }
        out["profile"] = {k: [float(x) for x in v] for k, v in arrays.items()}
    return out
