"""`drumrheo validate` (issue 10): the reference's settings, the measures, a dataset vs itself."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drumrheo.cli import main
from drumrheo.config import load_config, run_seed
from drumrheo.errors import ConfigError
from drumrheo.report.comparison import RunMeasures, centroid_angle_deg, compare, pair_overlaps
from drumrheo.sim.runner import prepare_output, run_one
from drumrheo.validation import config_from_metadata
from tiny_drum import tiny_drum

# The `drumrheo` metadata of the LMGC90 reference (/work/shared/reference), the keys it reads.
LMGC_META: dict[str, Any] = {
    "schema_version": 1, "rpm": 4.0, "omega": 0.41887902047863906, "run": 0,
    "drum_radius": 0.08395171739401089, "density": 2700.0, "mean_diameter": 0.0033,
    "gravity": 9.81, "dt": 0.001, "n_frames": 200,
    "config": {
        "N": 1000, "drum_radius": 0.08395171739401089, "radius_distribution": "uniform",
        "r_min": 0.0015, "r_max": 0.0018, "density": 2700.0, "gravity": 9.81, "rpm": 4.0,
        "dt": 0.001, "theta": 0.5, "restitution_normal": 0.46, "restitution_tangential": 0.0,
        "friction_grain_grain": 0.4, "friction_grain_wall": 0.95,
        "solver": {"stype": "Stored_Delassus_Loops", "norm": "Quad ", "tol": 0.0001,
                   "relax": 1.0, "gs_it1": 50, "gs_it2": 4, "max_sweeps_per_step": 200,
                   "detection_every_step": True, "alert_distance": 0.0003},
        "seed": 2, "tilt_deg": 22.0, "t_settle": 0.15, "t_ramp": 0.2, "turns_transient": 1.0,
        "turns_record": 1.0, "n_frames": 200,
    },
}


def test_lmgc90_metadata_gives_the_reference_settings() -> None:
    partial, notes = config_from_metadata(LMGC_META)
    c = load_config(partial)
    assert c["drum"] == {"radius": 0.08395171739401089, "rpm": [4.0]}
    assert c["grains"]["n"] == 1000
    assert (c["grains"]["d_min"], c["grains"]["d_max"]) == (0.003, 0.0036)
    assert c["contact"] == {"e_n": 0.46, "e_n_wall": 0.46, "e_t": 0.0, "mu": 0.4,
                            "mu_wall": 0.95}
    s = c["solver"]
    assert (s["dt"], s["theta"], s["tol"]) == (1e-3, 0.5, 1e-4)
    assert s["check_every"] * s["max_checks"] == 200 and s["check_every"] == 50
    assert s["alert_d"] == pytest.approx(0.3 / 3.3, rel=1e-12)  # in mean diameters
    p = c["protocol"]
    assert (p["n_frames"], p["transient_turns"], p["settle_min_s"]) == (200, 1.0, 0.15)
    assert len(notes) == 1 and "ramps" in notes[0]


@pytest.mark.parametrize(("path", "value", "match"), [
    (("config", "solver", "max_sweeps_per_step"), 210, "multiple of gs_it1"),
    (("config", "solver", "norm"), "Maxm", "norm = 'Maxm'"),
    (("config", "turns_record"), 2.0, "turns_record = 2.0"),
    (("gravity",), 9.0, "gravity = 9.0"),
])
def test_settings_drumrheo_cannot_match_are_refused(path: tuple[str, ...], value: Any,
                                                    match: str) -> None:
    meta = json.loads(json.dumps(LMGC_META))
    target = meta
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ConfigError, match=match):
        config_from_metadata(meta)
    del target[path[-1]]
    if path[-1] in ("max_sweeps_per_step",):
        with pytest.raises(ConfigError, match="max_sweeps_per_step missing"):
            config_from_metadata(meta)


def test_pair_overlaps_and_centroid_angle() -> None:
    # Three disks of radius 1: A and B overlap by 0.2, B and C are 0.5 apart.
    x = np.array([0.0, 1.8, 4.3])
    y = np.zeros(3)
    r = np.ones(3)
    assert np.allclose(np.sort(pair_overlaps(x, y, r)), [0.2])
    assert pair_overlaps(np.array([0.0, 5.0]), np.zeros(2), np.ones(2)).size == 0
    # A bed whose centroid sits below and to the right of the centre leans by atan(cx/-cy).
    assert centroid_angle_deg(np.array([1.0]), np.array([-1.0]), np.ones(1)) == pytest.approx(45)


def test_difference_in_sd_pools_both_sides_only_when_both_have_runs() -> None:
    def runs(values: list[float]) -> list[RunMeasures]:
        curves: dict[str, list[float]] = {"mu": [], "nu": [], "dtheta": [], "weight": []}
        return [RunMeasures(f"run {k}", {"flowing_layer_thickness_d": v},
                            {"z_d": [], "ux": [], "nu": []}, curves) for k, v in enumerate(values)]

    def row(ref: list[float], other: list[float]) -> dict[str, Any]:
        rows = compare(runs(ref), runs(other))["scalars"]
        return next(r for r in rows if r["key"] == "flowing_layer_thickness_d")

    # One reference realisation against 3 runs: the other side's sd (1.0), as validate reads it.
    assert row([8.0], [5.0, 6.0, 7.0])["difference_in_sd"] == pytest.approx(2.0)
    # Two campaigns of 3 runs, sd 1.0 and 3.0: pooled sqrt((2·1 + 2·9)/4) = sqrt(5).
    assert row([6.0, 9.0, 12.0], [5.0, 6.0, 7.0])["difference_in_sd"] == pytest.approx(
        3.0 / math.sqrt(5.0))
    # Several reference runs against one: the reference's sd.
    assert row([6.0, 9.0, 12.0], [5.0])["difference_in_sd"] == pytest.approx(4.0 / 3.0)


def tiny_reference_config() -> dict[str, Any]:
    return tiny_drum([60.0], runs=1, n_frames=10)


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    """A tiny drumrheo reference, then `drumrheo validate` of it with 2 runs, as a user types
    it (the command's printed output is returned too)."""
    root = tmp_path_factory.mktemp("validate")
    ref = root / "reference"
    config = tiny_reference_config()
    # The reference's one run, written as `simulate` would but without starting a cluster.
    prepare_output(ref, config)
    run_one(config, ref, 60.0, 0, seed=run_seed(config["protocol"]["seed"], 60.0, 0))
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["validate", str(ref), "--runs", "2", "--out", str(root / "out"),
                     "--workers", "1", "--no-progress"])
    assert code == 0
    return ref, root / "out" / "validation.md", printed.getvalue()


def test_a_dataset_against_itself(compared: tuple[Path, Path, str]) -> None:
    """Run 0 of the validation has the reference's config and seed, so it is the reference bit
    for bit: every measure agrees exactly; run 1 (another seed) differs."""
    _, report, _ = compared
    result = json.loads((report.parent / "validation.json").read_text())
    cmp = result["speeds"]["60"]
    finite = 0
    for row in cmp["scalars"]:
        ref, mine = row["reference_runs"], row["drumrheo_runs"]
        assert len(ref) == 1 and len(mine) == 2
        if ref[0] is None:
            assert mine[0] is None, row["key"]
            continue
        finite += 1
        assert ref[0] == mine[0], row["key"]
    assert finite >= 12
    rows = {row["key"]: row for row in cmp["scalars"]}
    overlap = rows["overlap_max_pct"]
    assert overlap["drumrheo_runs"][1] != overlap["reference_runs"][0]
    assert overlap["drumrheo"]["sd"] > 0
    assert 0 < rows["sweeps_mean"]["reference"]["mean"] <= rows["sweeps_max"]["reference"]["mean"]
    p = cmp["profiles"]
    assert p["reference_ux_runs"][0] == p["drumrheo_ux_runs"][0]
    assert p["reference_nu_runs"][0] == p["drumrheo_nu_runs"][0]
    b = cmp["binned"]
    assert b["reference_mu_runs"][0] == b["drumrheo_mu_runs"][0]
    assert any(v is not None and math.isfinite(v) for v in b["reference_mu_runs"][0])


def test_report_table_and_figure(compared: tuple[Path, Path, str]) -> None:
    _, report, printed = compared
    text = report.read_text()
    assert "| overlap, 99th percentile | % d |" in text
    assert "![60 rpm](validation-rpm=60.png)" in text
    assert text in printed and f"report: {report}" in printed
    png = report.parent / "validation-rpm=60.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no such dataset directory" in err and "\n" not in err
