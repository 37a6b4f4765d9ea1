"""`drumrheo export`: the ParaView (.pvd of .vtu) and extended-XYZ files read back with meshio
and ASE equal the Parquet records (the values of a synthetic dataset, drumrheo.data.synthetic)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from drumrheo.cli import main
from drumrheo.data import open_dataset
from drumrheo.data import snapshots as sn
from drumrheo.data import synthetic as sy
from drumrheo.errors import ConfigError
from drumrheo.report.vtk import export_vtk
from drumrheo.report.xyz import export_xyz

meshio = pytest.importorskip("meshio")
ase_io = pytest.importorskip("ase.io")

N_FRAMES = 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sy.write_flowing_drum(tmp_path_factory.mktemp("views") / "ds", speeds=(6.0,),
                                 runs=2, n_frames=N_FRAMES)


def _grains(root: Path, run: int) -> pl.DataFrame:
    return pl.read_parquet(root / f"grains/rpm=6/run={run}/part-0.parquet").sort("frame", "grain")


def test_snapshots_stream_frames_across_batches(dataset: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sn, "BATCH_ROWS", 97)  # frames split over several batches
    ds = open_dataset(dataset)
    g = _grains(dataset, 1)
    snaps = list(sn.iter_snapshots(ds, 6.0, 1, [*sn.VIEW_COLUMNS, "t"]))
    assert [s.frame for s in snaps] == list(range(N_FRAMES))
    for s in snaps:
        rows = g.filter(pl.col("frame") == s.frame)
        assert len(s) == rows.height
        np.testing.assert_array_equal(s["x"], rows["x"].to_numpy())
        assert s.t == rows["t"][0]


def test_grain_pressure_of_an_isotropic_moment() -> None:
    # S = −F r 1 on a disk of radius r: mean stress −F r/(π r²) 1, so p = F/(π r)
    r, f = 0.002, 3.0
    p = sn.grain_pressure(np.array([-f * r]), np.array([-f * r]), np.array([r]))
    assert p[0] == pytest.approx(f / (math.pi * r))


def test_vtk_time_series_equals_parquet(dataset: Path, tmp_path: Path) -> None:
    [pvd] = export_vtk(dataset, tmp_path, rpm=6, run=1)
    assert pvd == tmp_path / "rpm=6/run=1/grains.pvd"
    entries = ET.parse(pvd).getroot().findall("./Collection/DataSet")
    g = _grains(dataset, 1)
    times = g.group_by("frame").agg(pl.col("t").first()).sort("frame")["t"].to_list()
    assert len(entries) == N_FRAMES
    assert [float(e.get("timestep", "nan")) for e in entries] == pytest.approx(times)
    for k, e in enumerate(entries):
        mesh = meshio.read(pvd.parent / e.get("file", ""))
        rows = g.filter(pl.col("frame") == k)
        assert mesh.cells[0].type == "vertex" and len(mesh.cells[0].data) == rows.height
        np.testing.assert_allclose(mesh.points[:, 0], rows["x"].to_numpy(), rtol=1e-12)
        np.testing.assert_allclose(mesh.points[:, 1], rows["y"].to_numpy(), rtol=1e-12)
        assert not mesh.points[:, 2].any()
        pd = mesh.point_data
        np.testing.assert_array_equal(pd["radius"], rows["radius"].to_numpy())
        np.testing.assert_allclose(pd["velocity"][:, :2], rows.select("vx", "vy").to_numpy())
        np.testing.assert_allclose(pd["omega"], rows["omega"].to_numpy())
        s = rows.select("sxx", "sxy", "syx", "syy").to_numpy()
        np.testing.assert_allclose(pd["S"][:, [0, 1, 3, 4]], s)
        assert not pd["S"][:, [2, 5, 6, 7, 8]].any()
        r = rows["radius"].to_numpy().astype(float)
        np.testing.assert_allclose(pd["pressure"], -(s[:, 0] + s[:, 3]) / (2 * math.pi * r * r))


def test_extxyz_trajectory_equals_parquet(dataset: Path, tmp_path: Path) -> None:
    [path] = export_xyz(dataset, tmp_path, rpm=6, run=0)
    with path.open() as fh:
        frames = ase_io.read(fh, index=":", format="extxyz")
    g = _grains(dataset, 0)
    assert len(frames) == N_FRAMES
    radius = sy.SyntheticDrum().drum_radius
    for k, atoms in enumerate(frames):
        rows = g.filter(pl.col("frame") == k)
        assert atoms.info["frame"] == k
        assert atoms.info["Time"] == pytest.approx(rows["t"][0])
        np.testing.assert_allclose(np.diag(atoms.cell[:])[:2], 2 * radius)
        # ASE writes 8 decimals (%16.8f): positions in m, velocities in m/s
        np.testing.assert_allclose(atoms.positions[:, :2], rows.select("x", "y").to_numpy(),
                                   atol=1e-8)
        np.testing.assert_allclose(atoms.arrays["radius"], rows["radius"].to_numpy(), atol=1e-8)
        np.testing.assert_allclose(atoms.arrays["velo"][:, :2],
                                   rows.select("vx", "vy").to_numpy(), atol=1e-8)
        np.testing.assert_array_equal(atoms.arrays["grain"], rows["grain"].to_numpy())
        r = rows["radius"].to_numpy().astype(float)
        stress = rows.select("sxx", "sxy", "syx", "syy").to_numpy() / (math.pi * r * r)[:, None]
        np.testing.assert_allclose(atoms.arrays["grain_stress"][:, [0, 1, 3, 4]], stress, atol=1e-8)
        np.testing.assert_allclose(atoms.arrays["pressure"],
                                   -(stress[:, 0] + stress[:, 3]) / 2, atol=1e-8)


def test_minimal_table_exports_with_one_warning(tmp_path: Path) -> None:
    """A grains table with only the required columns: frame index as the time, no omega."""
    drum = sy.SyntheticDrum()
    x, z = sy.half_drum_lattice(drum.radius_d)
    frames = [(k, sy.grains_from_analysis(x, z, drum=drum, surface_angle_deg=20, omega=1.0,
                                          ux=0.01 * k)) for k in range(2)]
    table = sy.grains_table(frames, 0.1).drop_columns(["t", "omega", "grain", "n_contacts"])
    sy.write_run(tmp_path / "ds", drum, 6.0, 0, table, n_frames=2)
    with pytest.warns(UserWarning, match="lacks t, grain, omega: VTK"):
        [pvd] = export_vtk(tmp_path / "ds", tmp_path / "out")
    entries = ET.parse(pvd).getroot().findall("./Collection/DataSet")
    assert [float(e.get("timestep", "nan")) for e in entries] == [0.0, 1.0]
    assert "omega" not in meshio.read(pvd.parent / "frame-00000.vtu").point_data


def test_bad_selection_is_one_line_exit_2(dataset: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match=r"rpm = 7: not a speed .* \(allowed: 6\)"):
        export_vtk(dataset, tmp_path, rpm=7)
    assert main(["export", str(dataset), "--xyz", "--rpm", "6", "--run", "5",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "run = 5" in err and "allowed: 0, 1" in err
    assert main(["export", str(dataset)]) == 2
    assert "--vtk, --xyz" in capsys.readouterr().err


def test_cli_export_both(dataset: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", str(dataset), "--vtk", "--xyz", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out.split()
    assert len(printed) == 4  # two runs, two formats
    for run in (0, 1):
        assert (tmp_path / f"rpm=6/run={run}/grains.pvd").exists()
        assert (tmp_path / f"rpm=6/run={run}/grains.extxyz").exists()
    assert pq.read_metadata(dataset / "grains/rpm=6/run=0/part-0.parquet").num_rows > 0
