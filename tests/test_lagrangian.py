"""The Lagrangian pass (`drumrheo.fields.lagrangian`): affine fits, D²_min and δ_L against
prescribed motions of a grain lattice, with analytic values."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import open_dataset
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.fields import grain_scale_fields
from drumrheo.fields import lagrangian_reference as ref
from drumrheo.fields.lagrangian import (
    AffineStep,
    affine_step,
    lagrangian_fields,
    lookback_frames,
)
from drumrheo.fields.surface import measure_surface, speed_info
from drumrheo.rheology.transient import transient_test


def hex_lattice(radius: float = 30.0) -> np.ndarray:
    x, z = sy.half_drum_lattice(radius, surface_z_d=radius, kind="hex")
    return np.column_stack([x, z])


def rotation(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


SHEAR = np.array([[1.0, 0.03], [0.0, 1.0]])


# the compiled kernel and the numpy reference pass the same analytic tests
FITS = pytest.mark.parametrize("fit", [affine_step, ref.affine_step], ids=["native", "reference"])


@FITS
@pytest.mark.parametrize("convention, factor", [("study", 0.5), ("jop", 1.0)])
def test_simple_shear_and_rigid_rotation_are_exact(fit: Any, convention: str,
                                                   factor: float) -> None:
    p0 = hex_lattice()
    # a shear of 0.03 followed by a rotation of 40° and a translation: the map is affine, so
    # every grain with a 2-D neighbourhood recovers it (boundary grains too) to round-off; the
    # closed-form D²_min leaves ~1e-15 of Σ|Y|², hence the 1e-12 d² bounds (a jiggle of 1e-5 d
    # already gives 3e-10)
    move = rotation(math.radians(40.0)) @ SHEAR
    step = fit(p0, p0 @ move.T + [3.0, -2.0])
    assert step.ok.all()
    inc = step.strain_increment(convention)
    np.testing.assert_allclose(inc, factor * 0.03, rtol=1e-10)
    assert np.nanmax(step.d2min) < 1e-12
    rigid = fit(p0, p0 @ rotation(1.3).T + [0.5, 7.0])
    assert np.abs(rigid.strain_increment(convention)).max() < 1e-12
    assert np.nanmax(rigid.d2min) < 1e-12


@FITS
def test_jiggle_shows_in_d2min_only(fit: Any) -> None:
    """Each grain displaced by iid N(0, σ²) per component on top of a simple shear γ. For an
    interior grain of a hex lattice of spacing 1 (six neighbours within 1.5, Σ X = 0,
    Σ X Xᵀ = 3·1): per component E[RSS] = σ² tr((1 − H)(1 + 11ᵀ)) = σ²(2n − 2), so the D²_min
    per neighbour has mean 4σ²(n − 1)/n = 10σ²/3 whatever the shear; the fitted F − F_shear =
    (1/3) Σ u_n X_nᵀ has deviatoric components a = (F_xx − F_zz)/2, b − γ/2 = (F_xz + F_zx)/2 − γ/2
    independent N(0, σ²/6): mean 0, and with γ = 0 the increment √(a² + b²) is Rayleigh of mean
    σ √(π/12)."""
    rng = np.random.default_rng(7)
    p0 = hex_lattice()
    sigma = 0.01
    for gamma in (0.0, 0.05):
        shear = np.array([[1.0, gamma], [0.0, 1.0]])
        p1 = p0 @ shear.T + sigma * rng.standard_normal(p0.shape)
        step = fit(p0, p1)
        inner = step.neighbours == 6
        assert inner.sum() > 2500
        d2 = step.d2min[inner]
        # the mean of ~3000 correlated estimates: 4 % covers 3 standard errors
        assert d2.mean() == pytest.approx(10.0 * sigma**2 / 3.0, rel=0.04)
        a = 0.5 * (step.f_xx - step.f_yy)[inner]
        b = 0.5 * (step.f_xy + step.f_yx)[inner] - 0.5 * gamma
        se = sigma / math.sqrt(6.0 * inner.sum())
        assert abs(a.mean()) < 4 * se and abs(b.mean()) < 4 * se
        assert a.std() == pytest.approx(sigma / math.sqrt(6.0), rel=0.05)
        if gamma == 0.0:
            inc = step.strain_increment()[inner]
            assert inc.mean() == pytest.approx(sigma * math.sqrt(math.pi / 12.0), rel=0.04)
    # the same shear without jiggle has no residual at all
    clean = fit(p0, p0 @ np.array([[1.0, 0.05], [0.0, 1.0]]).T)
    assert np.nanmax(clean.d2min) < 1e-12


def assert_same_fits(a: AffineStep, b: AffineStep) -> None:
    """Same neighbours and fits, values to the round-off of the summation order: 1e-12 of the
    scale of F (1); D²_min to 1e-14 d² absolute, the cancellation of its closed form
    Σ Y·Y − F : Σ Y Xᵀ (~1e-15 Σ Y·Y, whatever the order)."""
    assert np.array_equal(a.neighbours, b.neighbours)
    assert np.array_equal(a.ok, b.ok)
    for name in ("f_xx", "f_xy", "f_yx", "f_yy"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(a.d2min, b.d2min, rtol=1e-12, atol=1e-14)
    for convention in ("study", "jop"):
        np.testing.assert_allclose(a.strain_increment(convention), b.strain_increment(convention),
                                   rtol=1e-12, atol=1e-13)


def test_compiled_fits_match_the_reference_on_a_random_scene() -> None:
    """Random grains at a packing's density, with sparse ones (no or collinear neighbours, no
    fit), moved by a random affine map plus a jiggle: the compiled fits are the reference's."""
    rng = np.random.default_rng(3)
    dense = rng.uniform(-30.0, 30.0, size=(4000, 2))
    sparse = rng.uniform([100.0, -300.0], [700.0, 300.0], size=(200, 2))
    row = np.column_stack([np.arange(5.0) * 1.2 - 500.0, np.full(5, 50.0)])  # collinear
    p0 = np.concatenate([dense, sparse, row])
    move = np.eye(2) + 0.05 * rng.standard_normal((2, 2))
    p1 = p0 @ move.T + 0.02 * rng.standard_normal(p0.shape) + [1.0, 2.0]
    native, reference = affine_step(p0, p1), ref.affine_step(p0, p1)
    assert 0.5 * p0.shape[0] < native.ok.sum() < p0.shape[0] - 100
    assert not native.ok[-5:].any() and native.neighbours[-3] == 2
    assert_same_fits(native, reference)
    assert_same_fits(affine_step(p0, p1, cutoff=2.5, threads=1),
                     ref.affine_step(p0, p1, cutoff=2.5))


def test_a_pair_exactly_at_the_cutoff_is_a_neighbour() -> None:
    """Square lattice of spacing 0.75: the neighbours at 1.5 (exact in binary) count, as in
    cKDTree.query_pairs (dx² + dy² ≤ cutoff²): 4 at 0.75, 4 at 1.06, 4 at 1.5 for an inner
    grain; at 1.677 none."""
    g = np.arange(20) * 0.75
    p0 = np.column_stack([np.repeat(g, 20), np.tile(g, 20)])
    p1 = p0 @ np.array([[1.0, 0.02], [0.0, 1.0]]).T
    native, reference = affine_step(p0, p1), ref.affine_step(p0, p1)
    assert native.neighbours.max() == 12
    assert_same_fits(native, reference)


def test_native_affine_step_refuses_bad_input() -> None:
    p = hex_lattice(5.0)
    with pytest.raises(DatasetError, match="same grains"):
        affine_step(p, p[:-1])
    bad = p.copy()
    bad[3, 1] = np.nan
    with pytest.raises(DatasetError, match=r"p1\[3\].*finite"):
        affine_step(p, bad)


N_FRAMES = 8
STEP_GAMMA = 0.02  # shear per frame
DRUM = sy.SyntheticDrum()


def _sheared_drum(root: Path, step_gamma: float, rpm: float = 6.0) -> Path:
    """A hex lattice under simple shear X += γ_k Z, γ_k = k·step_gamma, turned rigidly with the
    drum (angle Ω t_k about its centre); every grain moves downhill (in the flow) at frame 0 and
    uphill (in the bed) afterwards, so δ_L(k) = (k − 1)·step_gamma/2 (study convention: the
    pair 0 → 1 in which the grains leave the flow does not count)."""
    dt = 60.0 / rpm / N_FRAMES
    om = sy.omega_of(rpm)

    def fn(x: np.ndarray, z: np.ndarray, rpm: float, run: int, k: int) -> dict[str, Any]:
        xs = x + k * step_gamma * z
        c, s = math.cos(om * k * dt), math.sin(om * k * dt)
        return {"X": c * xs - s * z, "Z": s * xs + c * z, "ux": 1.0 if k == 0 else -1.0}

    return sy.write_lattice_dataset(root, fn, drum=DRUM, speeds=(rpm,), runs=2,
                                    n_frames=N_FRAMES, kind="hex", surface_z_d=-2.0)


@pytest.mark.parametrize("step_gamma", [STEP_GAMMA, 0.0])
def test_lagrangian_deformation_of_a_sheared_turning_lattice(tmp_path: Path,
                                                            step_gamma: float) -> None:
    root = _sheared_drum(tmp_path / "ds", step_gamma)
    ds = open_dataset(root)
    # the lattice's own frame (a whole turn of a rigid bed has its centroid at the drum centre,
    # so the surface is not measured)
    info = speed_info(ds, 6.0)
    info.surface_angle_deg = 22.0
    info.frames_per_run = {0: N_FRAMES, 1: N_FRAMES}
    lagr, meta = lagrangian_fields(ds, {6.0: info}, 1.0, threads=1)
    w = lookback_frames(N_FRAMES)
    assert meta["lookback_frames"] == {"6/0": w, "6/1": w} and meta["rows"] > 0
    # every grain is binned at frames W … N − 1 with δ_L(k) = (k − 1) γ/2: each cell's mean is
    # the mean of (k − 1) γ/2 over the frames its grains visited
    d_l = lagr["deformation_lagrangian"].to_numpy()
    d_l = d_l[np.isfinite(d_l)]
    assert d_l.size > 500
    if step_gamma == 0.0:
        assert np.abs(d_l).max() < 1e-12
        return
    lo, hi = (w - 1) * step_gamma / 2, (N_FRAMES - 2) * step_gamma / 2
    assert d_l.min() >= lo - 1e-12 and d_l.max() <= hi + 1e-12
    # the grain-weighted mean over all cells is exactly the mean over frames
    raw = lagrangian_fields(ds, {6.0: info}, 50.0, threads=2)[0]  # one cell holds everything
    assert raw.height == 1
    want = np.mean(np.arange(w, N_FRAMES) - 1) * step_gamma / 2
    assert raw["deformation_lagrangian"][0] == pytest.approx(want, rel=1e-12)
    assert raw["d2min"][0] < 1e-12


def test_in_the_analysis_and_independent_of_threads(tmp_path: Path) -> None:
    root = _sheared_drum(tmp_path / "ds", STEP_GAMMA)
    a = grain_scale_fields(root, threads=1, surface_angle_deg=22.0).fields
    b = grain_scale_fields(root, threads=2, surface_angle_deg=22.0).fields
    for c in ("deformation_lagrangian", "d2min"):
        assert np.array_equal(a[c].to_numpy(), b[c].to_numpy(), equal_nan=True), c
    assert a.filter(pl.col("deformation_lagrangian").is_not_nan()).height > 100
    off = grain_scale_fields(root, lagrangian=False, surface_angle_deg=22.0).fields
    assert off.columns == a.columns and off["d2min"].is_nan().all()


def _jiggled_drum(root: Path) -> Path:
    """A hex lattice sheared a little more each frame with a random jiggle, each grain in the
    flow (drum-frame u_x > 0) at random frames: resets, skipped pairs and D²_min all occur; two
    parts per run, so frames are read across files."""

    def fn(x: np.ndarray, z: np.ndarray, rpm: float, run: int, k: int) -> dict[str, Any]:
        rng = np.random.default_rng(100 * run + k)
        xs = x + 0.01 * k * z + 0.03 * rng.standard_normal(x.size)
        zs = z + 0.03 * rng.standard_normal(x.size)
        return {"X": xs, "Z": zs, "ux": np.where(rng.random(x.size) < 0.2, 1.0, -1.0)}

    return sy.write_lattice_dataset(root, fn, drum=DRUM, runs=2, n_frames=N_FRAMES, kind="hex",
                                    surface_z_d=-2.0, parts=2)


@pytest.mark.parametrize("convention", ["study", "jop"])
def test_compiled_pass_matches_the_reference(tmp_path: Path, convention: str) -> None:
    ds = open_dataset(_jiggled_drum(tmp_path / "ds"))
    info = speed_info(ds, 6.0)
    info.surface_angle_deg = 22.0
    info.frames_per_run = {0: N_FRAMES, 1: N_FRAMES}
    native, meta = lagrangian_fields(ds, {6.0: info}, 1.0, convention=convention, threads=2)
    reference, rmeta = lagrangian_fields(ds, {6.0: info}, 1.0, convention=convention,
                                         kernel="reference")
    assert meta["kernel"] == "native" and rmeta["kernel"] == "reference"
    assert meta["rows"] == rmeta["rows"] > 0
    assert native.select("rpm", "ix", "iz").equals(reference.select("rpm", "ix", "iz"))
    for c in ("deformation_lagrangian", "d2min"):
        a, b = native[c].to_numpy(), reference[c].to_numpy()
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        assert np.isfinite(a).sum() > 300 and np.nanmax(a) > 1e-4, c
        # D²_min: the absolute round-off of its closed form (assert_same_fits)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14 if c == "d2min" else 0.0,
                                   err_msg=c)


def _rewrite(path: Path, order: np.ndarray) -> None:
    """The grains file ``path`` with its rows in ``order`` (same schema and metadata)."""
    t = pq.read_table(path)
    pq.write_table(t.take(pa.array(order)), path)


def test_rows_out_of_id_order_and_frames_out_of_order(tmp_path: Path) -> None:
    root = _jiggled_drum(tmp_path / "ds")
    ds = open_dataset(root)
    info = speed_info(ds, 6.0)
    info.surface_angle_deg = 22.0
    info.frames_per_run = {0: N_FRAMES, 1: N_FRAMES}
    want = lagrangian_fields(ds, {6.0: info}, 1.0)[0]
    # the rows of every frame shuffled: both kernels put them back in grain order
    path = ds.files("grains", 6.0)[0]
    frame = pq.read_table(path, columns=["frame"])["frame"].to_numpy()
    rng = np.random.default_rng(5)
    shuffled = np.lexsort((rng.random(frame.size), frame))
    _rewrite(path, shuffled)
    ds = open_dataset(root)
    for kernel in ("native", "reference"):
        got = lagrangian_fields(ds, {6.0: info}, 1.0, kernel=kernel)[0]
        for c in ("deformation_lagrangian", "d2min"):
            np.testing.assert_allclose(got[c].to_numpy(), want[c].to_numpy(), rtol=1e-12,
                                       atol=1e-14, err_msg=f"{kernel} {c}")
    # frames in decreasing order: refused, naming the file
    _rewrite(path, np.argsort(-frame.astype(np.int64), kind="stable"))
    ds = open_dataset(root)
    for kernel in ("native", "reference"):
        with pytest.raises(DatasetError, match=f"{path.name}: frames out of order"):
            lagrangian_fields(ds, {6.0: info}, 1.0, kernel=kernel)


def test_bad_input(tmp_path: Path) -> None:
    def fn(x: np.ndarray, z: np.ndarray, rpm: float, run: int, k: int) -> dict[str, Any]:
        keep = np.arange(len(x)) < len(x) - k  # a grain vanishes each frame
        return {"X": x[keep], "Z": z[keep]}

    root = sy.write_lattice_dataset(tmp_path / "ds", fn, runs=1, n_frames=3)
    ds = open_dataset(root)
    info = measure_surface(ds, speed_info(ds, 6.0))
    with pytest.raises(DatasetError, match="hold different grains"):
        lagrangian_fields(ds, {6.0: info}, 1.0)
    with pytest.raises(ConfigError, match="cutoff"):
        lagrangian_fields(ds, {6.0: info}, 1.0, cutoff=-1.0)
    with pytest.raises(ConfigError, match="strain_rate_convention"):
        lagrangian_fields(ds, {6.0: info}, 1.0, convention="x")
    with pytest.raises(ConfigError, match="kernel"):
        lagrangian_fields(ds, {6.0: info}, 1.0, kernel="numpy")
    with pytest.raises(DatasetError, match="hold different grains"):
        lagrangian_fields(ds, {6.0: info}, 1.0, kernel="reference")


def test_transient_correlations() -> None:
    """|δθ| falls monotonically with δ_L and rises with δ on the bed cells: Spearman −1 and +1,
    the Lagrangian measure named; flowing cells (lab u_x > 0) are left out."""
    n = 20
    d_l = np.logspace(-2, 1, n)
    table = pl.DataFrame({
        "rpm": np.full(n + 1, 6.0), "ux_lab": np.r_[np.full(n, -0.01), 0.1],
        "I": np.full(n + 1, 1e-3), "mu": np.full(n + 1, 0.4),
        "dtheta": np.r_[-40.0 / (1.0 + d_l), 0.0],
        "deformation": np.r_[d_l, 5.0], "deformation_lagrangian": np.r_[d_l[::-1], 5.0],
    })
    fit = {"mu_s": {"value": 0.3}, "mu_2": {"value": 0.8}, "I0": {"value": 0.1}}
    out = transient_test(table, {"6": {"mu_fit_x0": fit}})["6"]
    assert out["n_bed_cells"] == n
    assert out["eulerian"]["spearman_abs_dtheta"] == pytest.approx(-1.0)
    assert out["lagrangian"]["spearman_abs_dtheta"] == pytest.approx(1.0)
    assert out["more_negative_abs_dtheta"] == "eulerian"
    # μ − μ(I) is the same in every cell: no correlation can be computed
    assert out["eulerian"]["spearman_mu_departure"] is None
    assert out["eulerian"]["median_abs_dtheta_below_1"] > out["eulerian"][
        "median_abs_dtheta_above_1"]
