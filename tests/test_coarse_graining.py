"""Kernel coarse-graining (docs/physics.md §4, "Kernel coarse-graining"): the kernels' normalisation
and closed-form line integrals, a uniform stress recovered by every kernel, and the momentum
balance ∇·σ + ρg + b = ρ Du/Dt on a steady flow recorded with its contacts.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
from scipy import integrate

from drumrheo.analysis import analyze
from drumrheo.cli import main
from drumrheo.config import load_config
from drumrheo.data.dataset import open_dataset
from drumrheo.errors import ConfigError
from drumrheo.fields.accumulate import accumulate
from drumrheo.fields.coarse import momentum_balance, speed_pass
from drumrheo.fields.kernel_grid import CGGrid, _gauss_line, add_points, add_segments
from drumrheo.fields.kernels import Kernel, parse_kernel
from drumrheo.fields.tensors import FIELD_COLUMNS
from drumrheo.report.html import scale_section
from drumrheo.report.results import load_results
from drumrheo.report.scale_figure import figure_9
from drumrheo.sim.runner import prepare_output, run_one

KERNELS = [Kernel("gauss", 1.0), Kernel("lucy", 1.0)]


@pytest.mark.parametrize("kind", ["gauss", "lucy"])
@pytest.mark.parametrize("w", [0.5, 1.7])
def test_kernels_are_normalised_with_standard_deviation_w(kind: str, w: float) -> None:
    k = Kernel(kind, w)
    top = 12.0 * w if kind == "gauss" else k.support

    def radial(f: Any) -> float:
        return float(integrate.quad(f, 0.0, top, epsabs=1e-14, epsrel=1e-13, limit=200)[0])

    # ∫ φ dA = 1 and ⟨x²⟩ = ½⟨r²⟩ = w², by quadrature of the radial forms (1e-10)
    assert radial(lambda r: 2 * math.pi * r * float(k.value(np.array(r * r)))) == pytest.approx(
        1.0, abs=1e-10)
    assert radial(lambda r: math.pi * r**3 * float(k.value(np.array(r * r)))) == pytest.approx(
        w * w, rel=1e-10)


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.label)
def test_line_integral_closed_form_against_quadrature(kernel: Kernel) -> None:
    rng = np.random.default_rng(4)
    a = rng.uniform(-1, 1, (50, 2))
    b = a + rng.uniform(-1.2, 1.2, (50, 2))
    p = a + rng.uniform(-4, 4, (50, 2))
    got = kernel.line_mean(a[:, 0], a[:, 1], b[:, 0], b[:, 1], p[:, 0], p[:, 1])
    # Gauss–Legendre along s; 400 nodes resolve Lucy's C² joints to < 1e-9
    s, ws = np.polynomial.legendre.leggauss(400)
    s, ws = 0.5 * (s + 1.0), 0.5 * ws
    qx = a[:, None, 0] + s * (b[:, None, 0] - a[:, None, 0])
    qz = a[:, None, 1] + s * (b[:, None, 1] - a[:, None, 1])
    ref = (kernel.value((p[:, None, 0] - qx) ** 2 + (p[:, None, 1] - qz) ** 2) * ws).sum(axis=1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * float(np.max(ref)))


@pytest.mark.parametrize("w", [0.3, 0.5, 1.0, 4.0])
def test_gaussian_branch_quadrature_matches_the_closed_form(w: float) -> None:
    """The pass evaluates the Gaussian's mean along a branch with Gauss–Legendre nodes
    (`gauss_nodes`): against the closed form (exp · erf) to 1e-10 of the largest weight, for
    branches up to 1.2 d, i.e. up to 4 w at w = 0.3 d (measured ≤ 1e-11)."""
    k = Kernel("gauss", w)
    rng = np.random.default_rng(7)
    n = 40
    ax, az = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    angle, length = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.4, 1.2, n)
    bx, bz = ax + length * np.cos(angle), az + length * np.sin(angle)
    gx = np.rint(ax)[:, None] + np.arange(-8, 9) * max(0.5, w)
    gz = np.rint(az)[:, None] + np.arange(-8, 9) * max(0.5, w)
    got = _gauss_line(k, ax, az, bx, bz, gx, gz)
    px = np.broadcast_to(gx[:, :, None], (n, 17, 17)).reshape(n, -1)
    pz = np.broadcast_to(gz[:, None, :], (n, 17, 17)).reshape(n, -1)
    ref = k.line_mean(ax[:, None], az[:, None], bx[:, None], bz[:, None], px, pz)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * float(ref.max()))


@pytest.mark.parametrize(("kernel", "cell", "tol"), [
    (KERNELS[0], 0.5, 1e-6), (KERNELS[0], 1.0, 1e-6), (KERNELS[1], 0.5, 2e-5),
    (KERNELS[1], 1.0, 1e-3)], ids=lambda v: getattr(v, "label", str(v)))
def test_weights_of_a_grain_and_a_branch_add_up_to_one(kernel: Kernel, cell: float,
                                                        tol: float) -> None:
    """The grid sum of one grain's (or one branch's) weights φ c² is the Riemann sum of ∫ φ = 1
    on the cells. Measured worst over 20 random grains and branches: Gaussian w = 1 d 3.4e-7
    (cells of 0.5 d) and 1.5e-7 (1 d), its 5w tail and the sum's spectrally small error;
    Lucy, C² only, 8.3e-6 at 0.5 d and 5.9e-4 at 1 d (its support, 3.35 w, then spans only
    ~35 cells). Tolerances: 1e-6, 2e-5 and 1e-3."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, z = rng.uniform(-3, 3, 1), rng.uniform(-3, 3, 1)
        angle, length = rng.uniform(0, 2 * np.pi), rng.uniform(0.4, 1.2)
        grid = CGGrid(cell, half=int(14 / cell))
        add_points(grid, kernel, x, z, {"m": np.ones(1)})
        add_segments(grid, kernel, x, z, x + length * np.cos(angle), z + length * np.sin(angle),
                     {"s_xx": np.ones(1)})
        assert abs(grid.sums["m"].sum() - 1.0) <= tol
        assert abs(grid.sums["s_xx"].sum() - 1.0) <= tol


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.label)
def test_uniform_stress_recovered_by_every_kernel(kernel: Kernel) -> None:
    """A square lattice (spacing a = 1 d, 625 grains) whose every horizontal and vertical bond
    carries the same force (normal and tangential parts), velocities U ± δ in a checkerboard,
    shown at 4 × 4 offsets of a/2 over the checkerboard's period 2a (16 frames). Away from the
    lattice's edges the exact fields are uniform: σᶜ = (ℓ_h ⊗ f_h + ℓ_v ⊗ f_v)/a², ρ = m/a²,
    ν = π r²/a², u = U, σᵏ = −(m/a²) δ ⊗ δ. The kernel fields are lattice sums of the kernel
    (Poisson summation): they differ from the uniform value by the kernel's Fourier transform at
    the sub-lattice's wave numbers 2πk/(a/2): e^{−2π²(2w/a)²} ≈ 10⁻³⁴ for the Gaussian (left: its
    5w tail, 1.2e-6), algebraic for Lucy (measured 1.5e-5); tolerance 5e-5 of the largest
    component. Lumping each contact's moment on the grain centres would give the same uniform
    σᶜ here; the spreading along the branches is what the single-contact test checks."""
    a, n, m, radius = 1.0, 12, 1.0, 0.5
    f_h, f_v = np.array([-3.0, 0.7]), np.array([0.4, -2.0])
    u0, du = np.array([0.3, -0.1]), np.array([0.05, 0.02])
    grid = CGGrid(1.0, half=n + 12)
    frames = 0
    ii, jj = (v.ravel() for v in np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1),
                                             indexing="ij"))
    sign = np.where((ii + jj) % 2 == 0, 1.0, -1.0)
    for ox in (0.0, 0.5, 1.0, 1.5):
        for oz in (0.0, 0.5, 1.0, 1.5):
            x, z = ii * a + ox, jj * a + oz
            vx, vz = u0[0] + sign * du[0], u0[1] + sign * du[1]
            mm = np.full(x.size, m)
            add_points(grid, kernel, x, z, {
                "m": mm, "m_ux": mm * vx, "m_uz": mm * vz, "m_ux_ux": mm * vx * vx,
                "m_ux_uz": mm * vx * vz, "m_uz_uz": mm * vz * vz,
                "area": np.full(x.size, math.pi * radius**2)})
            for (lx, lz), f in (((a, 0.0), f_h), ((0.0, a), f_v)):
                add_segments(grid, kernel, x, z, x + lx, z + lz, {
                    "s_xx": np.full(x.size, lx * f[0]), "s_xz": np.full(x.size, lx * f[1]),
                    "s_zx": np.full(x.size, lz * f[0]), "s_zz": np.full(x.size, lz * f[1])})
            frames += 1
    o = np.arange(-grid.half, grid.half + 1) * grid.cell
    gx, gz = np.meshgrid(o, o, indexing="ij")
    inner = ((np.abs(gx) <= n - kernel.support - 1.5) & (np.abs(gz) <= n - kernel.support - 1.5))
    assert inner.sum() >= 9
    s = {k: grid.grid2d(k)[inner] / frames for k in grid.sums}  # cell area 1 d²
    expected = {"s_xx": a * f_h[0], "s_xz": a * f_h[1], "s_zx": a * f_v[0], "s_zz": a * f_v[1]}
    for k, v in expected.items():
        np.testing.assert_allclose(s[k], v / a**2, rtol=0, atol=5e-5 * 3.0, err_msg=k)
    np.testing.assert_allclose(s["m"], m / a**2, rtol=5e-5)
    np.testing.assert_allclose(s["area"], math.pi * radius**2 / a**2, rtol=5e-5)
    ux, uz = s["m_ux"] / s["m"], s["m_uz"] / s["m"]
    np.testing.assert_allclose(ux, u0[0], atol=1e-12)
    np.testing.assert_allclose(uz, u0[1], atol=1e-12)
    kin = {"xx": du[0] * du[0], "xz": du[0] * du[1], "zz": du[1] * du[1]}
    for comp, (qa, qb) in {"xx": (ux, ux), "xz": (ux, uz), "zz": (uz, uz)}.items():
        got = -(s[f"m_u{comp[0]}_u{comp[1]}"] - s["m"] * qa * qb)
        np.testing.assert_allclose(got, -m * kin[comp] / a**2, rtol=5e-5, err_msg=comp)


@pytest.mark.parametrize("kernel", [Kernel("gauss", 0.5), Kernel("lucy", 0.5), *KERNELS],
                         ids=lambda k: k.label)
def test_branch_stress_divergence_is_the_force_density(kernel: Kernel) -> None:
    """One contact: f on grain i at A, −f on grain j at B (branch 1.0 d, forces with normal and
    tangential parts). Spread along A → B, ∇·σᶜ (first index) is the force density
    f [φ(r − A) − φ(r − B)] exactly; the centred differences on cells of 0.05 d leave
    O(c²/w²): measured 3.4e-3 of max |f φ| at w = 0.5 d, 1.0e-3 at 1 d (both kernels);
    tolerance 1e-2. The same moments lumped on the two centres ((c − A) ⊗ f at A,
    (c − B) ⊗ (−f) at B, as a cell does) miss it by 70 % (0.5 d) and 17–19 % (1 d)."""
    c = 0.05
    a, b, f = np.array([0.0, 0.0]), np.array([0.9, 0.45]), np.array([2.0, -1.0])
    mid = 0.5 * (a + b)  # the contact point, on the line of centres

    def moment(lv: np.ndarray, fv: np.ndarray) -> dict[str, np.ndarray]:
        return {"s_xx": np.array([lv[0] * fv[0]]), "s_xz": np.array([lv[0] * fv[1]]),
                "s_zx": np.array([lv[1] * fv[0]]), "s_zz": np.array([lv[1] * fv[1]])}

    half = int((kernel.support + 2.0) / c)
    branch, lumped = CGGrid(c, half), CGGrid(c, half)
    add_segments(branch, kernel, a[:1], a[1:], b[:1], b[1:], moment(b - a, f))
    add_points(lumped, kernel, a[:1], a[1:], moment(mid - a, f))
    add_points(lumped, kernel, b[:1], b[1:], moment(mid - b, -f))
    o = np.arange(-half, half + 1) * c
    gx, gz = np.meshgrid(o, o, indexing="ij")
    density = [f[i] * (kernel.value((gx - a[0]) ** 2 + (gz - a[1]) ** 2)
                       - kernel.value((gx - b[0]) ** 2 + (gz - b[1]) ** 2)) for i in (0, 1)]
    scale = max(float(np.abs(v).max()) for v in density)

    def error(grid: CGGrid) -> float:
        s = {k: grid.grid2d(k) / c**2 for k in ("s_xx", "s_xz", "s_zx", "s_zz")}
        div = (np.gradient(s["s_xx"], c, axis=0) + np.gradient(s["s_zx"], c, axis=1),
               np.gradient(s["s_xz"], c, axis=0) + np.gradient(s["s_zz"], c, axis=1))
        return max(float(np.abs(div[i] - density[i])[2:-2, 2:-2].max()) for i in (0, 1)) / scale

    assert error(branch) <= 1e-2
    assert error(lumped) >= 0.1


def test_parse_kernel() -> None:
    assert parse_kernel("gauss:1.0") == Kernel("gauss", 1.0)
    assert parse_kernel("Lucy:2") == Kernel("lucy", 2.0)
    for bad in ("box:1", "gauss", "gauss:x", "gauss:-1", "lucy:0", "gauss:nan"):
        with pytest.raises(ConfigError, match=r"allowed"):
            parse_kernel(bad)


# --- a steady flow recorded with its contacts ----------------------------------------------

def _drum(out: Path, n: int, radius: float, rpm: float, frames: int, dt: float) -> Path:
    cfg = load_config("quick", grains={"n": n}, drum={"radius": radius, "rpm": [rpm]},
                      solver={"dt": dt},
                      protocol={"runs": 1, "seed": 3, "n_frames": frames,
                                "transient_turns": 0.5, "settle_max_s": 0.5})
    prepare_output(out, cfg)
    manifest = run_one(cfg, out, rpm, 0, seed=11, contacts=True)
    assert manifest["complete"]
    return out


@pytest.fixture(scope="module")
def tiny_drum(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 120 disks in R = 8.3 d at 30 rpm (Fr = 0.028, the quick preset's 20 rpm), 20 frames over
    # a turn after half a turn of transient, dt = 1 ms: ≈ 3 s of engine time
    return _drum(tmp_path_factory.mktemp("cg") / "ds", 120, 0.0275, 30.0, 20, 1e-3)


def _balance(root: Path, kernel: Kernel, cell: float) -> dict[str, Any]:
    ds = open_dataset(root)
    info = accumulate(ds, 1.0).speeds[ds.speeds[0]]
    p = speed_pass(ds, info, [kernel], cell)
    b = momentum_balance(p, kernel)
    rho_g = np.hypot(b["rho_g_x"], b["rho_g_z"])
    dense = b["nu"] >= 0.5  # the bed and the flowing layer, walls included (b is there)
    out: dict[str, Any] = {"cells": int(dense.sum())}
    for c in ("x", "z"):
        res = b["div_sigma_" + c] + b["rho_g_" + c] + b["wall_" + c] - b["rho_dudt_" + c]
        rel = np.abs(res[dense]) / rho_g[dense]
        out[c] = (float(np.median(rel)), float(np.percentile(rel, 90)))
        out["div_" + c] = float(np.median(np.abs(b["div_sigma_" + c][dense]) / rho_g[dense]))
    return out


def test_contact_moments_match_the_grains(tiny_drum: Path) -> None:
    """Σ over a frame's contacts of ℓ ⊗ f (ℓ = x̃_j − x̃_i, or c − x̃_i at a wall, rebuilt from
    c, n, g and the radii as the CG pass does) equals Σ of the grains' recorded S (physics.md
    §3): the branch vectors carry exactly the moment the cells sum, to the float32 rounding
    of the recorded radii (relative 6e-8; tolerance 2e-7)."""
    ds = open_dataset(tiny_drum)
    g = ds.grains.filter(pl.col("frame") == 7).collect()
    c = ds.contacts.filter(pl.col("frame") == 7).collect()  # type: ignore[union-attr]
    radius = g.sort("grain")["radius"].to_numpy().astype(float)
    i, j = c["i"].to_numpy(), c["j"].to_numpy()
    nx, ny, gap = c["nx"].to_numpy(), c["ny"].to_numpy(), c["gap"].to_numpy()
    rn, rt = c["rn"].to_numpy(), c["rt"].to_numpy()
    span = radius[i] + np.where(j >= 0, radius[np.maximum(j, 0)] + gap, 0.0)
    lx, ly = -span * nx, -span * ny
    fx, fy = rn * nx - rt * ny, rn * ny + rt * nx
    for name, got in {"sxx": lx * fx, "sxy": lx * fy, "syx": ly * fx, "syy": ly * fy}.items():
        want = float(g[name].sum())
        assert float(got.sum()) == pytest.approx(want, rel=2e-7, abs=1e-12), name


def test_pass_does_not_depend_on_the_thread_count(tiny_drum: Path) -> None:
    ds = open_dataset(tiny_drum)
    info = accumulate(ds, 1.0).speeds[ds.speeds[0]]
    one, two = (speed_pass(ds, info, KERNELS, 1.0, threads=t) for t in (1, 2))
    for k in KERNELS:
        assert set(one.grids[k].sums) == set(two.grids[k].sums)
        for name, v in one.grids[k].sums.items():
            assert np.array_equal(v, two.grids[k].sums[name]), (k.label, name)


def test_momentum_balance_on_a_steady_flow(tiny_drum: Path) -> None:
    """Time-averaged over the recorded turn, the coarse-grained fields satisfy the steady
    momentum balance ∇·σ + ρg + b = ∇·(ρ u u) (lab frame) with σ = σᶜ + σᵏ, σᶜ spread along the
    branch vectors and b the walls' force density. Per step the impulses balance exactly; what
    is left is the sampling of 20 frames (∂(ρu)/∂t averages to 0 only over many) and the
    centred differences at 0.5 d (error ~ (c/w)²/6 of the stress curvature). Measured (cells
    with ν ≥ 0.5, walls included): median |residual| 4.5–5 % of ρg, 90th percentile 11–15 %;
    tolerance 8 % and 25 %. ∇·σ itself is ≈ ρg there (median > 0.5 ρg in z): the check is not
    empty. Its resolution is the sampling noise: σᶜ scaled by 0.9 gives a median of 8–10 %
    (fails), by 1.1 6–7 % (90th percentile 25 % in x): errors below ~10 % are not seen here;
    the single-contact test above checks the spreading itself."""
    for kernel in KERNELS:
        got = _balance(tiny_drum, kernel, 0.5)
        assert got["cells"] >= 100, got
        for c in ("x", "z"):
            med, p90 = got[c]
            assert med <= 0.08 and p90 <= 0.25, (kernel.label, c, got)
        assert got["div_z"] >= 0.5, got


def test_analyze_cg_writes_fields_profiles_and_plateau(tiny_drum: Path, tmp_path: Path) -> None:
    out = analyze(tiny_drum, tmp_path / "res", cg="lucy:1", n_boot=0, lagrangian=False,
                  figures=False)
    cg = pl.read_parquet(out / "fields_cg.parquet")
    assert tuple(cg.columns) == FIELD_COLUMNS
    eul = pl.read_parquet(out / "fields.parquet")
    both = eul.join(cg, on=["rpm", "ix", "iz"], suffix="_cg").filter(
        (pl.col("nu") > 0.6) & (pl.col("nu_cg") > 0.6) & (pl.col("z_d") < -2))
    assert both.height >= 20
    # the bed's pressure of a kernel of w = 1 d is that of cells of 1 d, within 15 %
    ratio = (both["P_cg"] / both["P"]).median()
    assert 0.85 <= ratio <= 1.15, ratio  # type: ignore[operator]
    fits = json.loads((out / "fits.json").read_text())
    entry = fits["30"]["coarse_graining"]
    assert entry["kernel"] == "lucy" and entry["widths_d"] == [0.5, 1.0, 2.0, 4.0]
    assert [s["from_d"] for s in entry["steps"]] == [0.5, 1.0, 2.0]
    assert set(entry["by_quantity"]) == {"P", "mu", "I", "nu", "dtheta"}
    assert "plateau_d" in entry and "cells" in entry
    prof = pl.read_parquet(out / "profiles_cg.parquet")
    assert set(prof["method"].unique()) == {"lucy", "cells"}
    fig = figure_9(load_results(out), prof)
    assert len(fig.axes) == 5
    png = tmp_path / "fig9.png"
    fig.savefig(png, dpi=60)
    assert "plateau of every field" in scale_section(fits, png)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["coarse_graining"]["contact_rows"] > 0


def test_cli_cg_without_contacts_is_one_line(tiny_drum: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(tiny_drum, ds, ignore=shutil.ignore_patterns("contacts", "results"))
    assert main(["analyze", str(ds), "--cg", "gauss:1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no contacts table" in err and "--contacts" in err, err
    assert not (ds / "results" / "fields.parquet").exists()  # refused before any pass
    assert main(["analyze", str(ds), "--cg", "box:1"]) == 2
    assert "allowed gauss:W or lucy:W" in capsys.readouterr().err


@pytest.mark.slow
def test_momentum_balance_on_a_larger_drum(tmp_path: Path) -> None:
    """The same balance on the quick preset's grains and time step: 300 disks in R = 13.5 d at
    20 rpm, 50 frames over a turn; w = 1 and 2 d at cells of 0.5 d. Tolerance as above."""
    root = _drum(tmp_path / "ds", 300, 0.0445, 20.0, 50, 2.5e-4)
    for kernel in (Kernel("gauss", 1.0), Kernel("gauss", 2.0)):
        got = _balance(root, kernel, 0.5)
        for c in ("x", "z"):
            med, p90 = got[c]
            assert med <= 0.08 and p90 <= 0.25, (kernel.label, c, got)
