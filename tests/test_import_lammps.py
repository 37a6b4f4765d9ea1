"""`drumrheo import lammps` on the dumps of a real LAMMPS drum run (tests/data/lammps/README.md)."""

from __future__ import annotations

import gzip
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from drumrheo.analysis import analyze
from drumrheo.cli import main
from drumrheo.data.dataset import open_dataset
from drumrheo.data.importers.dump import read_frames
from drumrheo.data.importers.lammps import STRESS_COLUMNS, WALL_COLUMNS, import_lammps
from drumrheo.errors import DatasetError

DATA = Path(__file__).parent / "data" / "lammps"
ARGS = {"rpm": 15.0, "drum_radius": 0.06, "density": 2700.0, "dt": 2e-5}  # drum.in


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lmp") / "ds"
    import_lammps(DATA / "grains.dump.gz", root, run=0, pairs=DATA / "pairs.dump.gz",
                  wall=WALL_COLUMNS, **ARGS)  # type: ignore[arg-type]
    import_lammps(DATA / "grains.dump.gz", root, run=1, stress=STRESS_COLUMNS,
                  wall=WALL_COLUMNS, **ARGS)  # type: ignore[arg-type]
    return root


def test_imported_run_follows_the_contract(imported: Path) -> None:
    ds = open_dataset(imported)
    assert ds.complete_runs == [(15.0, 0), (15.0, 1)]
    g = ds.grains.filter(pl.col("run") == 0).collect()
    # drum.in: 366 atoms created, 20 frames dumped 500 steps apart from step 120000
    assert g.height == 366 * 20 and g["frame"].n_unique() == 20
    assert g["t"].min() == pytest.approx(120000 * 2e-5)
    d = ds.metadata(15.0, 0)["mean_diameter"]
    assert 0.0030 < d < 0.0036  # diameters uniform in [3.0, 3.6] mm (drum.in)


def test_pairs_and_stress_atom_agree(imported: Path) -> None:
    """S rebuilt from pair/local forces (contact-point branch vectors) and S from stress/atom
    (half branch vectors) differ per grain but agree on the sum over all grains: 0.4 % measured
    here on the committed dumps; compressive, so the trace is negative."""
    g = open_dataset(imported).grains.group_by("run").agg(
        pl.col("sxx").sum(), pl.col("syy").sum(), pl.col("sxy").sum()).sort("run").collect()
    for c in ("sxx", "syy", "sxy"):
        assert g[c][0] == pytest.approx(g[c][1], rel=0.02)
    assert g["sxx"][0] < 0 and g["syy"][0] < 0


def test_import_cli_resumes_and_analyses(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "ds"
    argv = ["import", "lammps", str(DATA / "grains.dump.gz"), str(root), "--rpm", "15",
            "--drum-radius", "0.06", "--density", "2700", "--dt", "2e-5",
            "--pairs", str(DATA / "pairs.dump.gz"),
            "--wall", "f_wall[2],f_wall[3],f_wall[5],f_wall[6]"]
    assert main([*argv, "--run", "0"]) == 0
    first = (root / "grains/rpm=15/run=0/part-0.parquet").stat().st_mtime_ns
    (root / "runs/rpm=15/run=0.json").unlink()  # as if killed before the manifest
    assert main([*argv, "--run", "0"]) == 0  # resumes: the part in place is kept
    assert (root / "grains/rpm=15/run=0/part-0.parquet").stat().st_mtime_ns == first
    assert "imported into" in capsys.readouterr().out
    # the figures take most of a minute here: the slow test draws them
    analyze(root, tmp_path / "res", n_boot=10, figures=False)
    fits = json.loads((tmp_path / "res" / "fits.json").read_text())
    assert fits["15"]["runs"] == 1 and fits["15"]["frames"] == 20


def _broken(tmp_path: Path, line: int, text: str) -> Path:
    lines = gzip.open(DATA / "grains.dump.gz", "rt").read().splitlines()
    lines[line - 1] = text
    path = tmp_path / "bad.dump"
    path.write_text("\n".join(lines[:2000]) + "\n")
    return path


@pytest.mark.parametrize(("line", "text", "message"), [
    (12, "1 0.0015 abc 0.1 0 0 0 0 0 0 0 0 0 0", r"bad.dump:12: field 'x' = 'abc' is not a num"),
    (13, "2 0.0015", r"bad.dump:13: 2 fields, the ATOMS line names 14"),
    (2, "step", r"bad.dump:2: timestep 'step' is not an integer"),
])
def test_malformed_dump_is_one_line_exit_2(tmp_path: Path, line: int, text: str, message: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = _broken(tmp_path, line, text)
    with pytest.raises(DatasetError, match=message):
        import_lammps(path, tmp_path / "ds", **ARGS)  # type: ignore[arg-type]
    assert main(["import", "lammps", str(path), str(tmp_path / "ds2"), "--rpm", "15",
                 "--drum-radius", "0.06", "--density", "2700", "--stress", "a,b"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drumrheo: error: ") and "\n" not in err


@pytest.mark.slow
def test_rerun_lammps_and_import(tmp_path: Path) -> None:
    """Reruns drum.in with the lammps wheel (pip install "lammps[mpi]" in a venv, its lib on
    LD_LIBRARY_PATH; LMP names the lmp binary) and imports what it wrote."""
    lmp = os.environ.get("LMP") or shutil.which("lmp")
    if lmp is None:
        pytest.skip("no LAMMPS binary (set LMP)")
    subprocess.run([lmp, "-in", str(DATA / "drum.in"), "-var", "out", str(tmp_path),
                    "-var", "here", str(DATA)],
                   cwd=tmp_path, check=True, capture_output=True, timeout=600)
    manifest = import_lammps(tmp_path / "grains.dump.gz", tmp_path / "ds",
                             pairs=tmp_path / "pairs.dump.gz", wall=WALL_COLUMNS,
                             **ARGS)  # type: ignore[arg-type]
    assert json.loads(manifest.read_text())["n_grains"] == 366
    x = open_dataset(tmp_path / "ds").grains.collect()["x"].to_numpy()
    assert np.all(np.abs(x) < 0.06)
    assert main(["analyze", str(tmp_path / "ds"), "--out", str(tmp_path / "res")]) == 0
    assert (tmp_path / "res" / "fits.json").is_file()
    assert len(list((tmp_path / "res" / "figures").glob("fig*.png"))) == 6


def test_the_drum_wall_drives_the_bed() -> None:
    """drum.in's wall turns with the drum (region … rotate v_theta, seen by fix wall/gran/region):
    its friction on the grains points along the wall's motion (counter-clockwise) at most
    contacts (89 % measured), and the bed is carried up on the rising (+x) side, its centroid
    24° from the bottom (a wall at rest leaves a level bed: 0°)."""
    along, angles = [], []
    for frame in read_frames(DATA / "grains.dump.gz"):
        c = frame.columns
        x, y = c["x"], c["y"]
        fx, fy = c["f_wall[2]"], c["f_wall[3]"]
        touching = (fx != 0) | (fy != 0)
        along.append((-y * fx + x * fy)[touching] > 0)
        angles.append(np.degrees(np.arctan2(x.mean(), -y.mean())))
    assert np.mean(np.concatenate(along)) > 0.8
    assert 15.0 < np.mean(angles) < 35.0


def test_rotating_region_gives_the_wall_its_speed() -> None:
    """tests/data/lammps/wall.in: a disc held against the wall of the rotating region gets the
    tangential force m γ_t Ω R of a wall moving at Ω R (to 0.1 %), zero at 0 rpm."""
    lmp = os.environ.get("LMP") or shutil.which("lmp")
    if lmp is None:
        pytest.skip("no LAMMPS binary (set LMP)")
    m, gamma_t, radius = 2700 * np.pi * 0.00165**2, 1900.0 / 2, 0.06
    for rpm in (0.0, 15.0, 30.0):
        out = subprocess.run([lmp, "-in", str(DATA / "wall.in"), "-var", "rpm", str(rpm),
                              "-log", "none"], check=True, capture_output=True, text=True,
                             timeout=60).stdout
        rows = out[out.index("Step"):].splitlines()
        step, fx, fy, _ = (float(v) for v in rows[2].split())
        assert step == 1 and fy == pytest.approx(10.0, rel=1e-6)
        omega = 2 * np.pi * rpm / 60
        assert fx == pytest.approx(m * gamma_t * omega * radius, rel=1e-3, abs=1e-4)
