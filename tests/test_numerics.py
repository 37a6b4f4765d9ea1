"""benchmarks/numerics.py (issue 10, item 2): how a variant is spelled and refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark_script import benchmark_script
from drumrheo.config import load_config, run_seed, steps_per_frame
from drumrheo.data.info import dataset_info, format_info
from drumrheo.data.paths import checkpoint_path
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.sim.runner import branched_runs, run_one
from test_records import N_FRAMES, RPM, small_config, table


def test_a_variant_is_nested_overrides_with_numbers_parsed() -> None:
    nm = benchmark_script("numerics")
    v = nm.parse_variant("solver.tol=1.666e-4,solver.dt=1.25e-4,protocol.n_frames=50")
    assert v == {"solver": {"tol": 1.666e-4, "dt": 1.25e-4}, "protocol": {"n_frames": 50}}
    assert nm.variant_name(v) == "tol=0.0001666_dt=0.000125_n_frames=50"


@pytest.mark.parametrize("spec", ["tol=1e-5", "solver.tol", "=3", "solver.=1"])
def test_a_malformed_variant_is_refused(spec: str) -> None:
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        benchmark_script("numerics").parse_variant(spec)


def test_a_bad_value_exits_2_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert benchmark_script("numerics").main(["--rpm", "12", "--variant", "solver.tol=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tol" in err


def test_variants_branch_from_the_base_runs_transient(tmp_path: Path) -> None:
    """--branch-turns: the base runs stop once in their transient (and then finish exactly as
    uninterrupted), and a variant run starts from that state under its own tolerance."""
    nm = benchmark_script("numerics")
    base = small_config(runs=1)
    plain = tmp_path / "plain"
    run_one(base, plain, RPM, 0, seed=run_seed(1, RPM, 0))
    points, out = tmp_path / "branch-points", tmp_path / "base"
    said: list[str] = []
    nm.branch_points(base, out, RPM, 0.05, points, 1, said.append)
    assert len(said) == 1 and checkpoint_path(points, RPM, 0).is_file()
    run_one(base, out, RPM, 0, seed=run_seed(1, RPM, 0))
    assert table(out, "grains").equals(table(plain, "grains"))
    # Made once: a second call finds the branch point and does not stop the base again.
    nm.branch_points(base, out, RPM, 0.05, points, 1, said.append)
    assert len(said) == 1

    tight = load_config(base, solver={"tol": base["solver"]["tol"] / 10})
    manifest = branched_runs(points)(tight, tmp_path / "tight", RPM, 0,
                                     seed=run_seed(1, RPM, 0))
    source = manifest["branched_from"]
    spf = steps_per_frame(base, RPM)
    recording_start = manifest["steps"] - N_FRAMES * spf
    assert source["step"] == recording_start - round(0.05 * N_FRAMES * spf)
    assert source["solver"]["tol"] == base["solver"]["tol"]
    assert manifest["config"]["solver"]["tol"] == base["solver"]["tol"] / 10
    assert not table(tmp_path / "tight", "grains").equals(table(plain, "grains"))
    info = format_info(dataset_info(tmp_path / "tight"))
    assert (f"run 0 branched at step {source['step']} from {checkpoint_path(points, RPM, 0)} "
            f"(tol {base['solver']['tol']} -> {base['solver']['tol'] / 10})") in info, info
    png = nm.branch_figure(tmp_path, "tight", RPM, 1, tmp_path / "branch.png")
    assert png.stat().st_size > 20_000


def test_a_branch_point_outside_the_transient_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--branch-turns must be in \(0, 0.1\]"):
        benchmark_script("numerics").branch_points(small_config(runs=1), tmp_path, RPM, 0.2,
                                                    tmp_path / "points", 1, print)


def test_a_branch_from_another_seed_is_refused_naming_the_source(tmp_path: Path) -> None:
    base = small_config(runs=1)
    points = tmp_path / "points"
    benchmark_script("numerics").branch_points(base, tmp_path / "base", RPM, 0.05, points, 1,
                                               print)
    with pytest.raises(DatasetError, match=r"run=0\.ckpt.*cannot branch from it"):
        branched_runs(points)(base, tmp_path / "other", RPM, 0, seed=run_seed(1, RPM, 0) + 1)
