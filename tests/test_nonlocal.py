"""The nonlocal fluidity test (drumrheo.rheology.fluidity, docs/physics.md §5): the solver against
the analytic decay below μ_s, recovery of a known A, and profiles it cannot fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drumrheo.rheology.fluidity import (
    MIN_CREEP_CELLS,
    local_fluidity,
    nonlocal_fit,
    solve_fluidity,
    solve_fluidity_many,
    velocity_profile,
)

RHO, D = 2700.0, 0.0033
MU_S, MU_2, I0 = 0.25, 0.55, 0.02  # b = (μ₂ − μ_s)/I₀ = 15


@pytest.mark.parametrize("h", [0.25, 1.0])
def test_decay_below_mu_s_is_exponential_with_the_cooperative_length(h: float) -> None:
    # flowing above z = −10 d (μ > μ_s), then μ constant 0.04 below μ_s, where g_loc = 0: the
    # continuum solution there is exp(z/ξ_c), ξ_c = A/√(μ_s − μ) = 2.5 d (the zero-flux
    # bottom 40 d down adds exp(−2·30/2.5) relative at the fitted cells: nothing)
    a = 0.5
    z = np.arange(0.0, -70.0 - h / 2, -h)
    mu = np.where(z > -10, MU_S + 0.1, MU_S - 0.04)
    p = RHO * 9.81 * 0.6 * D * (0.5 - z)
    g_loc = local_fluidity(mu, p, MU_S, (MU_2 - MU_S) / I0, RHO, D)
    assert np.all(g_loc[z <= -10] == 0) and np.all(g_loc[z > -10] > 0)
    g = solve_fluidity(z, mu, g_loc, MU_S, a, float(g_loc[0]))
    sel = (z <= -15) & (z >= -40)
    slope = np.polyfit(z[sel], np.log(g[sel]), 1)[0]
    assert 1.0 / slope == pytest.approx(a / math.sqrt(0.04), rel=0.02)
    # and on the 1 d cells of the analysis the discrete decay is within 0.7 %, not just 2 %
    if h == 1.0:
        assert 1.0 / slope == pytest.approx(2.5, rel=0.007)


def test_zero_flux_bottom_and_infinite_length_at_mu_s() -> None:
    # μ = μ_s everywhere: ξ_c is infinite, the rows read g'' = 0, so g is the top value all the
    # way down (zero flux at the bottom); the solve must not overflow
    z = np.arange(0.0, -10.5, -1.0)
    g = solve_fluidity(z, np.full(z.size, MU_S), np.zeros(z.size), MU_S, 0.5, 3.0)
    np.testing.assert_allclose(g, 3.0, rtol=1e-12)


def test_the_vectorised_solve_is_the_banded_one() -> None:
    rng = np.random.default_rng(4)
    z = np.arange(0.0, -25.5, -1.0)
    mu = MU_S + 0.1 * rng.standard_normal(z.size)
    g_loc = local_fluidity(mu, np.full(z.size, 500.0), MU_S, 15.0, RHO, D)
    a = np.array([0.05, 0.5, 5.0])
    many = solve_fluidity_many(z, mu, g_loc, MU_S, a, 7.0)
    for k, ak in enumerate(a):
        np.testing.assert_allclose(many[k], solve_fluidity(z, mu, g_loc, MU_S, ak, 7.0),
                                   rtol=1e-12, atol=1e-14)


def _synthetic(a: float, noise: float, seed: int) -> dict[str, np.ndarray]:
    """A profile made by the model itself: μ falls through μ_s at z = −10 d, hydrostatic P,
    g solved from the surface with A = ``a``, u integrated from it (study convention),
    multiplicative noise on the strain rate."""
    z = np.arange(0.0, -30.5, -1.0)
    mu = MU_S + 0.006 * (z + 10.0)
    p = RHO * 9.81 * 0.6 * D * (0.5 - z)
    g_loc = local_fluidity(mu, p, MU_S, (MU_2 - MU_S) / I0, RHO, D)
    g = solve_fluidity(z, mu, g_loc, MU_S, a, float(g_loc[0]))
    ux = velocity_profile(z, g, mu, D, 1.0, len(z) - 1, 1e-5)
    rng = np.random.default_rng(seed)
    gdot = g * mu * np.exp(noise * rng.standard_normal(z.size))
    return {"z_d": z, "mu": mu, "p": p, "gdot": gdot, "ux": ux}


def _fit(prof: dict[str, np.ndarray], **kw: float) -> dict[str, object]:
    args = {"mu_law": (MU_S, MU_2, I0), "density": RHO, "d": D, "cell": 1.0, "z_s": 0.3,
            "z0": -8.0, "wall_z_d": -31.0, **kw}
    return nonlocal_fit(prof["z_d"], prof["mu"], prof["p"], prof["gdot"], prof["ux"],
                        **args)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_known_a_is_recovered(seed: int) -> None:
    exact = _fit(_synthetic(0.5, 0.0, seed))
    # fits.json takes Python numbers only (json.dumps refuses numpy's bool)
    assert all(type(exact[k]) is t for k, t in (("A", float), ("A_se", float),
                                               ("A_at_bound", bool), ("b", float)))
    assert exact["A"] == pytest.approx(0.5, rel=1e-5)
    assert exact["r2_log_g"]["nonlocal"] == pytest.approx(1.0, abs=1e-8)  # type: ignore[index]
    noisy = _fit(_synthetic(0.5, 0.03, seed))
    assert noisy["A"] == pytest.approx(0.5, rel=0.05)
    assert noisy["n_creep_cells"] == 22 and noisy["creep_z_d"] == [-30.0, -9.0]
    assert noisy["domain_z_d"] == [-30.0, -8.0]
    # local μ(I) has the creep at rest below z = −10 d: ln g undefined, so no R²
    assert noisy["r2_log_g"]["local"] is None  # type: ignore[index]
    assert noisy["local_rest_fraction"] == pytest.approx(21 / 22)
    r2u = noisy["r2_log_u"]
    assert r2u["nonlocal"] > 0.99 > r2u["local"]  # type: ignore[index, operator]
    prof = noisy["profile"]
    assert len(prof["z_d"]) == 31 and math.isnan(prof["g_nonlocal"][0])  # type: ignore[index]


def test_the_standard_error_is_the_scatter_over_noise_draws() -> None:
    fits = [_fit(_synthetic(0.5, 0.03, seed)) for seed in range(50)]
    a = np.array([f["A"] for f in fits], dtype=float)
    se = np.array([f["A_se"] for f in fits], dtype=float)
    # 50 draws: the sample standard deviation is good to ~10 %
    assert np.std(a, ddof=1) / np.mean(se) == pytest.approx(1.0, abs=0.3)
    assert abs(np.mean(a) - 0.5) < 3 * np.std(a, ddof=1) / math.sqrt(a.size)


def test_profiles_it_cannot_fit_give_none_and_a_reason() -> None:
    prof = _synthetic(0.5, 0.0, 0)
    # no creep: the drum-frame velocity is not positive below the interface
    still = dict(prof, ux=np.where(prof["z_d"] < -8, -1e-4, prof["ux"]))
    out = _fit(still)
    assert out["A"] is None and "too few creep cells" in str(out["note"])
    # the interface two cells above the wall: fewer than MIN_CREEP_CELLS creep cells
    out = _fit(prof, z0=-28.5)
    assert out["A"] is None and f"at least {MIN_CREEP_CELLS} needed" in str(out["note"])
    out = _fit(prof, z0=math.nan)
    assert out["A"] is None and "interface" in str(out["note"])
    out = nonlocal_fit(prof["z_d"], prof["mu"], prof["p"], prof["gdot"], prof["ux"],
                       mu_law=(math.nan, math.nan, math.nan), density=RHO, d=D, cell=1.0,
                       z_s=0.3, z0=-8.0, wall_z_d=-31.0)
    assert out["A"] is None and "mu(I) fit" in str(out["note"])
    empty = {k: v[:1] for k, v in prof.items()}
    out = _fit(empty)
    assert out["A"] is None and "fewer than 2 cells" in str(out["note"])
