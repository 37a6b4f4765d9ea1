"""Fits on synthetic datasets with a prescribed rheology and a prescribed x = 0 profile."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drumrheo.data import synthetic as sy
from drumrheo.fields import grain_scale_fields
from drumrheo.rheology.fits import fit_mu_of_i, jop_mu, rheology_fits

DRUM = sy.SyntheticDrum()
D = DRUM.mean_diameter
ANGLE = 22.0
MU_S, MU_2, I0 = 0.3, 0.8, 0.05
NU_MAX, A_NU = 0.78, 0.3


def test_fit_mu_of_i_exact_on_noise_free_points() -> None:
    i = np.logspace(-3, 0, 40)
    mu = jop_mu(i, MU_S, MU_2, I0)
    np.testing.assert_allclose(fit_mu_of_i(i, mu, np.ones_like(i)), (MU_S, MU_2, I0), rtol=1e-6)


def test_prescribed_mu_of_i_is_recovered(tmp_path: Path) -> None:
    """Simple shear u_x = s z (exact |γ̇ᵈ| = s/2, study convention) with P(z) chosen so that
    I = (s/2) d / √(P/ρ) runs from 10⁻³ at the bottom to 1 at the top; the moment of each grain
    (one per cell of d²) is S = d²(−P 1 + μ P (e_x e_z + e_z e_x)) with μ = μ(I) of Jop et al.
    times a 5 % per-run, per-cell noise. Grain radii r = √((ν_max − a I)/π) < d/2, so every disk
    lies inside its cell and ν = ν_max − a I exactly. The fit must find (μ_s, μ_2, I₀) inside its
    bootstrap intervals (over 10 runs) and within 5 %; ν(I) exactly."""
    s = 4.0
    rng = np.random.default_rng(11)
    z_bot = -DRUM.radius_d

    def i_of(z: np.ndarray) -> np.ndarray:
        return np.asarray(10 ** (-3 + 3 * (z - z_bot) / (0 - z_bot)))

    noise = {}

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        i = i_of(z)
        p = DRUM.density * (0.5 * s * D / i) ** 2
        if run not in noise:
            noise[run] = 1 + 0.05 * rng.standard_normal(len(z))
        mu = jop_mu(i, MU_S, MU_2, I0) * noise[run]
        return {"ux": s * z * D, "radius_d": np.sqrt((NU_MAX - A_NU * i) / math.pi),
                "s_ab": {"xx": -p * D * D, "zz": -p * D * D, "xz": mu * p * D * D,
                         "zx": mu * p * D * D}}

    sy.write_lattice_dataset(tmp_path / "ds", fn, runs=10, n_frames=1, surface_angle_deg=ANGLE)
    gsf = grain_scale_fields(tmp_path / "ds", surface_angle_deg=ANGLE)
    f = gsf.fields.drop_nans("I")
    # I itself is exact (P, |γ̇ᵈ| are): compare with the prescribed I(z)
    np.testing.assert_allclose(f["I"], i_of(f["z_d"].to_numpy()), rtol=1e-5)
    fits = rheology_fits(gsf, n_boot=100, seed=3)["6"]
    for name, true in (("mu_s", MU_S), ("mu_2", MU_2), ("I0", I0)):
        p = fits["mu_fit"][name]
        lo, hi = p["ci"]
        assert lo <= true <= hi, (name, p)
        assert p["value"] == pytest.approx(true, rel=0.05), name
        assert hi > lo
    assert fits["nu_fit"]["nu_max"]["value"] == pytest.approx(NU_MAX, rel=1e-5)
    assert fits["nu_fit"]["a"]["value"] == pytest.approx(A_NU, rel=1e-4)
    assert fits["strain_rate_convention"] == "study"


def test_profile_fits_at_x0(tmp_path: Path) -> None:
    """Drum-frame u_x(z) linear above z0 = −6 d (slope b per d) and U0 exp((z − z0)/ξ_run) below,
    with U0 = |Ω| |z0| d so that the lab velocity (drum velocity + |Ω| z d on the axis) vanishes
    exactly at z0. The top lattice row is at z = 0, so ν falls to half its bulk value at
    z_s = 0.5 d: flowing layer 6.5 d. Each run's profile is exactly exponential, so the per-run
    fits return each ξ_run and their spread is the prescribed one."""
    rpm, z0, b = 6.0, -6.0, 0.004
    om = sy.omega_of(rpm)
    u0 = om * abs(z0) * D
    xis = [1.4, 1.5, 1.6, 1.55]

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        xi = xis[run]
        ux = np.where(z >= z0, u0 + b * (z - z0), u0 * np.exp((z - z0) / xi))
        return {"ux": ux}

    sy.write_lattice_dataset(tmp_path / "ds", fn, runs=len(xis), n_frames=2,
                             surface_angle_deg=ANGLE)
    gsf = grain_scale_fields(tmp_path / "ds", surface_angle_deg=ANGLE)
    fits = rheology_fits(gsf, n_boot=50)["6"]
    assert fits["surface_z_d"] == pytest.approx(0.5, abs=1e-6)
    assert fits["interface_z_d"] == pytest.approx(z0, abs=1e-6)
    assert fits["flowing_layer_thickness_d"] == pytest.approx(6.5, abs=1e-6)
    assert fits["linear_fit"]["slope_per_d"] == pytest.approx(b, rel=1e-9)
    runs = fits["creep_length_d_runs"]
    assert runs["n"] == 4
    assert runs["mean"] == pytest.approx(np.mean(xis), rel=1e-9)
    assert runs["std"] == pytest.approx(np.std(xis, ddof=1), rel=1e-9)
    # the averaged profile is a mixture of exponentials: its ξ lies within the runs' range
    assert min(xis) <= fits["creep_length_d"] <= max(xis)
    lo, hi = fits["creep_length_d_ci"]
    assert min(xis) - 1e-9 <= lo <= hi <= max(xis) + 1e-9
