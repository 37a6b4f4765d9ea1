"""grain_scale_fields on synthetic datasets whose fields are known analytically.

Grains sit on a square lattice of spacing 1 d aligned with the analysis frame, so with cells of
1 d every cell holds exactly one grain centre: cell sums are then the prescribed per-grain values
and the expected fields follow by hand from docs/physics.md §4. The surface angle is passed
explicitly where a test needs cells exactly on the lattice; measuring it is tested separately.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from scipy import integrate

from drumrheo.data import synthetic as sy
from drumrheo.data.frame import analysis_basis
from drumrheo.data.paths import rpm_label
from drumrheo.errors import ConfigError
from drumrheo.fields import grain_scale_fields
from drumrheo.fields.grain_scale import FIELDS_PARQUET_COLUMNS
from drumrheo.fields.reference import add_overlap_primitives

DRUM = sy.SyntheticDrum()
D = DRUM.mean_diameter
ANGLE = 22.0


def _fields(root: Path, fn, *, angle: float | None = ANGLE, **kw) -> pl.DataFrame:  # type: ignore[no-untyped-def]
    convention = kw.pop("convention", "study")
    sy.write_lattice_dataset(root, fn, surface_angle_deg=ANGLE, **kw)
    # the writer tilts the surface the other way for clockwise drums
    angles = None if angle is None else {
        float(r): (angle if r >= 0 else -angle) for r in kw.get("speeds", (6.0,))}
    res = grain_scale_fields(root, surface_angle_deg=angles, min_samples=1,
                             strain_rate_convention=convention)
    return res.fields


def _interior(f: pl.DataFrame, margin: float = 2.5) -> pl.DataFrame:
    """Cells whose four neighbours are lattice cells (centred differences there)."""
    r = DRUM.radius_d - 0.5 - margin
    return f.filter((pl.col("x_d") ** 2 + pl.col("z_d") ** 2 < r * r) & (pl.col("z_d") <= -1.0))


# --- exact overlaps ---------------------------------------------------------------------------


def _quad_area(cx: float, cz: float, r: float, x0: float, x1: float, z0: float, z1: float
               ) -> float:
    """Area of disk ∩ rectangle by adaptive quadrature of the chord length (reference)."""
    def chord(x: float) -> float:
        dx = x - cx
        if abs(dx) >= r:
            return 0.0
        h = math.sqrt(r * r - dx * dx)
        return max(0.0, min(z1, cz + h) - max(z0, cz - h))
    lo, hi = max(x0, cx - r), min(x1, cx + r)
    if hi <= lo:
        return 0.0
    # break the integral at the kinks: the centre and where the circle crosses z0, z1
    kinks = [cx]
    for zz in (z0, z1):
        if abs(zz - cz) < r:
            w = math.sqrt(r * r - (zz - cz) ** 2)
            kinks += [cx - w, cx + w]
    edges = sorted({lo, hi, *(k for k in kinks if lo < k < hi)})
    return sum(
        integrate.quad(chord, a, b, epsabs=1e-14, epsrel=1e-12, limit=200)[0]
        for a, b in itertools.pairwise(edges)
    )


@pytest.mark.parametrize("cell", [1.0, 1.25])
def test_overlap_areas_match_quadrature(cell: float) -> None:
    rng = np.random.default_rng(4)
    n = 40
    x = rng.uniform(-3, 3, n)
    z = rng.uniform(-3, 3, n)
    r = rng.uniform(0.3, 0.999 * min(cell, 0.9), n)
    # put a few centres exactly on an edge and near a corner
    x[:3] = (np.floor(x[:3] / cell + 0.5) - 0.5) * cell
    z[3:6] = (np.floor(z[3:6] / cell + 0.5) + 0.5) * cell - 1e-9
    df = pl.LazyFrame({"x_d": x, "z_d": z, "r_d": r})
    prim = add_overlap_primitives(df, cell).collect().to_dict(as_series=False)
    for k in range(n):
        p = {name: prim[name][k] for name in prim}
        ix, iz = p["ix"], p["iz"]
        areas = {
            (-1, -1): p["k_ld"], (-1, 1): p["k_lu"], (1, -1): p["k_rd"], (1, 1): p["k_ru"],
            (-1, 0): p["seg_l"] - p["k_ld"] - p["k_lu"],
            (1, 0): p["seg_r"] - p["k_rd"] - p["k_ru"],
            (0, -1): p["seg_d"] - p["k_ld"] - p["k_rd"],
            (0, 1): p["seg_u"] - p["k_lu"] - p["k_ru"],
        }
        areas[(0, 0)] = math.pi * r[k] ** 2 - sum(areas.values())
        for (a, b), value in areas.items():
            x0 = (ix + a - 0.5) * cell
            z0 = (iz + b - 0.5) * cell
            ref = _quad_area(x[k], z[k], r[k], x0, x0 + cell, z0, z0 + cell)
            assert value == pytest.approx(ref, abs=1e-10), (k, a, b)


def test_nu_conserves_grain_area(tmp_path: Path) -> None:
    """Σ ν·|cell| = mean total grain area per frame (docs/physics.md §6), polydisperse, jittered."""
    rng = np.random.default_rng(1)

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        n = len(x)
        return {"X": x + rng.uniform(-0.2, 0.2, n), "Z": z + rng.uniform(-0.2, 0.2, n),
                "radius_d": rng.uniform(0.45, 0.55, n)}

    root = sy.write_lattice_dataset(tmp_path / "ds", fn, runs=2, n_frames=3)
    grains = pl.scan_parquet(str(root / "grains" / "**" / "*.parquet")).select(
        (pl.col("radius").cast(pl.Float64) ** 2).sum() * math.pi / D**2).collect().item()
    per_frame = grains / 6
    for cell in (1.0, 1.5):
        f = grain_scale_fields(root, cell=cell).fields
        total = float((f["nu"] * cell * cell).sum())
        assert total == pytest.approx(per_frame, rel=1e-9)
        assert f.columns == list(FIELDS_PARQUET_COLUMNS)
    # centre binning puts all of a grain in one cell; exact overlap spreads it: interior cells
    # of a lattice of half-diameter disks hold ν near π/4
    f1 = grain_scale_fields(root, cell=1.0).fields
    assert float(_interior(f1, 4)["nu"].mean()) == pytest.approx(math.pi / 4, rel=0.05)


def test_cell_must_exceed_largest_radius(tmp_path: Path) -> None:
    sy.write_lattice_dataset(tmp_path / "ds", lambda *a: {}, runs=1, n_frames=1)
    with pytest.raises(ConfigError, match="largest grain radius"):
        grain_scale_fields(tmp_path / "ds", cell=0.4)


# --- kinematics -------------------------------------------------------------------------------


def test_rigid_rotation_has_zero_strain_rate(tmp_path: Path) -> None:
    # drum-frame velocity zero: the lab velocity is exactly Ω ẑ × x (synthetic writer)
    f = _fields(tmp_path / "ds", lambda *a: {}, speeds=(6.0, -4.0))
    for c in ("ux", "uz", "gdot_xx", "gdot_xz", "gdot_zz", "gdot_norm"):
        assert np.nanmax(np.abs(f[c].to_numpy())) < 1e-12, c
    # lab velocity projected on e_x at x = 0, depth z: |Ω| z d in magnitude, moving uphill (−e_x)
    # below the centre for either sense of rotation
    for rpm in (6.0, -4.0):
        col = f.filter((pl.col("rpm") == rpm) & (pl.col("ix") == 0) & (pl.col("iz") == -10))
        om = abs(sy.omega_of(rpm))
        assert col["ux_lab"].item() == pytest.approx(-om * 10 * D, rel=1e-12)
        assert col["uz_lab"].item() == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize(("convention", "factor"), [("study", 0.5), ("jop", 1.0)])
def test_simple_shear(tmp_path: Path, convention: str, factor: float) -> None:
    """u_x = s z: |γ̇ᵈ| = s/2 (study) or s (jop), docs/physics.md §4; θ_γ̇ = 45° (major axis of
    [[0, s/2], [s/2, 0]] is (1, 1)/√2), and this holds for either sense of rotation."""
    s = 3.0  # 1/s

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        return {"ux": s * z * D}

    root = tmp_path / "ds"
    sy.write_lattice_dataset(root, fn, speeds=(6.0, -3.0), surface_angle_deg=ANGLE)
    res = grain_scale_fields(root, surface_angle_deg={6.0: ANGLE, -3.0: -ANGLE},
                             strain_rate_convention=convention)
    f = res.fields
    # every cell with a valid neighbour gets the exact value: linear u makes one-sided and
    # centred differences equal
    g = f.filter(pl.col("gdot_norm").is_not_nan())
    assert len(g) > 0.9 * len(f.filter(pl.col("n_samples") > 0))
    np.testing.assert_allclose(g["gdot_norm"], factor * s, rtol=1e-9)
    np.testing.assert_allclose(g["gdot_xz"], factor * s, rtol=1e-9)
    np.testing.assert_allclose(g["gdot_xx"], 0.0, atol=1e-9)
    np.testing.assert_allclose(g["theta_gdot"], 45.0, atol=1e-7)
    assert res.metadata()["strain_rate_convention"] == convention
    # deformation over half a turn: δ = |γ̇ᵈ| T/2, T = 60/|rpm|
    g6 = g.filter(pl.col("rpm") == -3.0)
    np.testing.assert_allclose(g6["deformation"], factor * s * 10.0, rtol=1e-9)


@pytest.mark.parametrize("theta0", [30.0, -60.0, 90.0])
def test_pure_shear_at_known_angle(tmp_path: Path, theta0: float) -> None:
    """u = E·x with E = e [[cos 2θ, sin 2θ], [sin 2θ, −cos 2θ]]: traceless, major axis at θ,
    |γ̇ᵈ| = e (study convention)."""
    e = 0.7
    c2, s2 = math.cos(math.radians(2 * theta0)), math.sin(math.radians(2 * theta0))

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        return {"ux": e * (c2 * x + s2 * z) * D, "uz": e * (s2 * x - c2 * z) * D}

    f = _fields(tmp_path / "ds", fn)
    g = f.filter(pl.col("gdot_norm").is_not_nan())
    np.testing.assert_allclose(g["gdot_norm"], e, rtol=1e-9)
    np.testing.assert_allclose(g["gdot_xx"], e * c2, atol=1e-9)
    np.testing.assert_allclose(g["gdot_xz"], e * s2, atol=1e-9)
    expected = 90.0 if theta0 == 90.0 else theta0  # atan2 convention: (−90°, 90°]
    np.testing.assert_allclose(np.abs(g["theta_gdot"]), abs(expected), atol=1e-7)


# --- stresses ---------------------------------------------------------------------------------


def _rotated(l1: float, l2: float, phi_deg: float) -> dict[str, float]:
    """Components of R(φ) diag(l1, l2) R(φ)ᵀ (major axis along φ if l1 > l2)."""
    c, s = math.cos(math.radians(phi_deg)), math.sin(math.radians(phi_deg))
    return {"xx": l1 * c * c + l2 * s * s, "zz": l1 * s * s + l2 * c * c,
            "xz": (l1 - l2) * c * s, "zx": (l1 - l2) * c * s}


@pytest.mark.parametrize(
    ("phi", "theta0", "dtheta"),
    [(20.0, 30.0, -10.0), (80.0, -30.0, -70.0), (-85.0, 10.0, 85.0), (60.5, -30.0, -89.5)],
)
def test_rotated_stress_dtheta_and_invariants(tmp_path: Path, phi: float, theta0: float,
                                              dtheta: float) -> None:
    """S = R diag(λ1, λ2) Rᵀ per grain, one grain per cell of area d²: σ = S/d², so θ_τ = φ,
    P = −(λ1 + λ2)/(2d²), |τ| = (λ1 − λ2)/(2d²); with pure shear at θ0, δθ = wrap(φ − θ0) into
    (−90°, 90°] (φ − θ0 = 110° → −70°, −95° → 85°, 90.5° → −89.5°)."""
    l1, l2 = -1.0, -5.0  # N (compressive)
    c2, s2 = math.cos(math.radians(2 * theta0)), math.sin(math.radians(2 * theta0))

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        return {"ux": 0.5 * (c2 * x + s2 * z) * D, "uz": 0.5 * (s2 * x - c2 * z) * D,
                "s_ab": _rotated(l1, l2, phi)}

    f = _fields(tmp_path / "ds", fn)
    g = f.filter(pl.col("gdot_norm").is_not_nan())
    np.testing.assert_allclose(g["theta_tau"], phi, atol=1e-7)
    np.testing.assert_allclose(g["dtheta"], dtheta, atol=1e-7)
    np.testing.assert_allclose(g["P"], -(l1 + l2) / (2 * D * D), rtol=1e-12)
    np.testing.assert_allclose(g["tau_norm"], (l1 - l2) / (2 * D * D), rtol=1e-9)
    np.testing.assert_allclose(g["mu"], (l1 - l2) / -(l1 + l2), rtol=1e-9)
    np.testing.assert_allclose(g["sigma_asym"], 0.0, atol=1e-6)


def test_kinetic_stress_and_mu_xz(tmp_path: Path) -> None:
    """Frames alternate a drum-frame velocity ±w along e_x on a uniform shear s: per cell the mean
    is the shear flow and δv = ±w, so σᵏ_xx = −m w²/d², P gains m w²/(2d²) (docs/physics.md §4)."""
    w, s = 0.02, 2.0
    tau, p0 = 0.4, 3.0  # N: S = −p0 1 + τ (e_x e_z + e_z e_x)

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        sign = 1.0 if frame % 2 == 0 else -1.0
        return {"ux": s * z * D + sign * w,
                "s_ab": {"xx": -p0, "zz": -p0, "xz": tau, "zx": tau}}

    f = _fields(tmp_path / "ds", fn, n_frames=4)
    g = f.filter(pl.col("gdot_norm").is_not_nan())
    m = DRUM.density * math.pi * (np.float32(0.5 * D)).astype(float) ** 2
    np.testing.assert_allclose(g["sigma_xx"], -p0 / D**2 - m * w * w / D**2, rtol=1e-9)
    np.testing.assert_allclose(g["sigma_zz"], -p0 / D**2, rtol=1e-12)
    p = p0 / D**2 + m * w * w / (2 * D**2)
    np.testing.assert_allclose(g["P"], p, rtol=1e-9)
    # μ_xz = τ_xz |γ̇ᵈ| / (γ̇ᵈ_xz P) = τ/(d² P) since γ̇ᵈ_xz = |γ̇ᵈ| = s/2 in simple shear
    np.testing.assert_allclose(g["mu_xz"], (tau / D**2) / p, rtol=1e-9)
    # I = |γ̇ᵈ| d / √(P/ρ)
    np.testing.assert_allclose(g["I"], 0.5 * s * D / np.sqrt(p / DRUM.density), rtol=1e-9)


# --- the analysis frame ---------------------------------------------------------------------


def test_analysis_basis_orientation() -> None:
    # CCW drum: surface rises toward +x; e_x points down the slope (−x, down), e_z out of the bed
    e_x, e_z = analysis_basis(25.0, 1.0)
    assert e_x[0] < 0 and e_x[1] < 0 and e_z[1] > 0
    assert e_x[0] * e_z[1] - e_x[1] * e_z[0] == pytest.approx(-1.0)  # left-handed for CCW
    e_x, e_z = analysis_basis(-25.0, -1.0)
    assert e_x[0] > 0 and e_x[1] < 0 and e_z[1] > 0
    assert e_x[0] * e_z[1] - e_x[1] * e_z[0] == pytest.approx(1.0)


@pytest.mark.parametrize(("rpm", "alpha"), [(6.0, 27.0), (-2.0, -18.0), (12.0, 8.0)])
def test_tilted_surface_angle_is_measured(tmp_path: Path, rpm: float, alpha: float) -> None:
    """A triangular lattice built in the *lab* frame (not aligned with the surface), filling the
    drum below a line through the centre at α: the measured mean surface angle is within 0.5°."""
    drum = sy.SyntheticDrum(drum_radius=30 * D)
    xs, ys = sy.half_drum_lattice(drum.radius_d, surface_z_d=drum.radius_d, kind="hex")
    a = math.radians(alpha)
    below = -xs * math.sin(a) + ys * math.cos(a) <= 0.0
    xs, ys = xs[below] * D, ys[below] * D
    n = len(xs)
    rec = {"radius": np.full(n, 0.5 * D, dtype=np.float32), "x": xs, "y": ys,
           "vx": np.zeros(n), "vy": np.zeros(n),
           **{k: np.zeros(n) for k in ("sxx", "sxy", "syx", "syy")}}
    sy.write_run(tmp_path / "ds", drum, rpm, 0, [(0, rec), (1, rec)], n_frames=2)
    res = grain_scale_fields(tmp_path / "ds")
    info = res.sums.speeds[rpm]
    assert info.surface_angle_deg == pytest.approx(alpha, abs=0.5)
    assert res.metadata()["surface_angle_deg"][rpm_label(rpm)] == info.surface_angle_deg


def test_memory_is_per_cell_not_per_row(tmp_path: Path) -> None:
    """The accumulated sums hold one row per (run, cell), whatever the number of frames."""
    root = sy.write_lattice_dataset(tmp_path / "a", lambda *a: {}, runs=2, n_frames=1)
    n1 = grain_scale_fields(root).sums.sums.height
    root = sy.write_lattice_dataset(tmp_path / "b", lambda *a: {}, runs=2, n_frames=6)
    res = grain_scale_fields(root)
    assert res.sums.sums.height == n1
    assert res.sums.rows == 6 * n1
