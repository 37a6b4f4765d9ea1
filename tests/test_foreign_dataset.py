"""Datasets written by other codes: optional stats/contacts tables with their own columns, and
`drumrheo.data.write_grains` (docs/dataset.md, "Minimal contract")."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo.analysis import analyze
from drumrheo.cli import main
from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import open_dataset
from drumrheo.data.paths import run_dir
from drumrheo.data.writer import write_grains
from drumrheo.errors import ConfigError, DatasetError

REFERENCE = Path(__file__).resolve().parents[2] / "shared/reference/lmgc90-n1000-4rpm"
DRUM = sy.SyntheticDrum()


def _lmgc_like_stats(n_frames: int) -> pa.Table:
    """A stats table with the columns LMGC90's reference writes (shared/reference/README.md):
    a subset of ours, `frame` as u32 where ours is i32, plus one column we do not know."""
    return pa.table({
        "frame": pa.array(np.arange(n_frames), pa.uint32()),
        "t": np.arange(n_frames) * 0.075,
        "kinetic_energy": np.full(n_frames, 0.026),
        "active_contacts": pa.array(np.full(n_frames, 1583), pa.uint32()),
        "wall_torque": np.full(n_frames, 2.7),
        "surface_angle_deg": np.full(n_frames, 19.4),
        "nlgs_quad_error": np.full(n_frames, 1e-4),
    })


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A flowing drum whose stats files are replaced by LMGC90-like ones (same metadata)."""
    root = sy.write_flowing_drum(tmp_path_factory.mktemp("f") / "ds", speeds=(6.0,), runs=2,
                                 n_frames=2)
    for run in (0, 1):
        part = run_dir(root, "stats", 6.0, run) / "part-0.parquet"
        meta = pq.read_schema(part).metadata
        pq.write_table(_lmgc_like_stats(2).replace_schema_metadata(meta), part)
    return root


def test_foreign_stats_is_read_with_its_columns(foreign: Path) -> None:
    ds = open_dataset(foreign)
    assert ds.columns("stats") == ["frame", "t", "kinetic_energy", "active_contacts",
                                   "wall_torque", "surface_angle_deg", "nlgs_quad_error"]
    stats = ds.stats
    assert stats is not None
    df = stats.collect()
    # the contract's columns come back in the contract's types (frame i32), 2 rows per run
    assert df.schema["frame"] == pl.Int32 and df.height == 4
    assert df["wall_torque"].to_list() == pytest.approx([2.7] * 4)
    with pytest.warns(UserWarning, match=r"stats table lacks sweeps_mean, unconverged_steps: "
                                          r"the solver panel is left out"):
        lacking = ds.missing("stats", ["wall_torque", "sweeps_mean", "unconverged_steps"],
                             "the solver panel is left out")
    assert lacking == ["sweeps_mean", "unconverged_steps"]


def test_foreign_stats_analyses(foreign: Path, tmp_path: Path) -> None:
    out = analyze(foreign, tmp_path / "res", n_boot=10, figures=False)
    fits = json.loads((out / "fits.json").read_text())
    assert fits["6"]["runs"] == 2


def test_foreign_stats_of_the_wrong_kind_is_refused(foreign: Path, tmp_path: Path) -> None:
    root = tmp_path / "ds"
    shutil.copytree(foreign, root)
    part = run_dir(root, "stats", 6.0, 0) / "part-0.parquet"
    t = pq.read_table(part)
    bad = t.set_column(t.schema.get_field_index("wall_torque"), "wall_torque",
                       pa.array(["high"] * t.num_rows))
    pq.write_table(bad.replace_schema_metadata(t.schema.metadata), part)
    with pytest.raises(DatasetError, match=r"column 'wall_torque' has type string, expected a "
                                           r"number column \(double\)"):
        open_dataset(root)


@pytest.mark.skipif(not REFERENCE.is_dir(), reason="shared/reference is not beside the repo")
def test_lmgc90_reference_analyses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The LMGC90 run of shared/reference (its own stats columns) analyses through the CLI."""
    root = tmp_path / "lmgc"
    shutil.copytree(REFERENCE, root, ignore=shutil.ignore_patterns("results"))
    # its stats table has no solver columns: their run-health panels go, with one warning
    with pytest.warns(UserWarning, match="stats table lacks wall_power, sweeps_mean"):
        assert main(["analyze", str(root), "--out", str(tmp_path / "res")]) == 0
    fits = json.loads((tmp_path / "res" / "fits.json").read_text())
    # LMGC90's own surface_angle_deg column is 19-21° over the turn (its stats/ table)
    assert 15.0 < fits["4"]["surface_angle_deg"] < 25.0


def _grains(n_frames: int = 2) -> dict[str, np.ndarray]:
    x, z = sy.half_drum_lattice(DRUM.radius_d)
    g = sy.grains_from_analysis(x, z, drum=DRUM, surface_angle_deg=20.0, omega=0.6)
    n = len(x)
    cols = {k: np.tile(np.asarray(g[k]), n_frames)
            for k in ("radius", "x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy")}
    cols["frame"] = np.repeat(np.arange(n_frames), n)
    return cols


def test_write_grains_round_trip(tmp_path: Path) -> None:
    cols = _grains(3)
    manifest = write_grains(tmp_path / "ds", cols, rpm=5.73, run=2, drum_radius=DRUM.drum_radius,
                            density=2700.0, mean_diameter=DRUM.mean_diameter, frame_dt=0.1,
                            frames_per_part=2, metadata={"engine": "mycode 1.0"},
                            stats={"t": np.array([0.0, 0.1, 0.2]),
                                   "kinetic_energy": np.array([1.0, 2.0, 3.0])})
    assert json.loads(manifest.read_text())["complete"] is True
    ds = open_dataset(tmp_path / "ds")
    assert ds.complete_runs == [(5.73, 2)]
    meta = ds.metadata(5.73, 2)
    # omega = 2π rpm / 60 (docs/dataset.md metadata table)
    assert meta["omega"] == pytest.approx(2 * np.pi * 5.73 / 60, rel=1e-12)
    assert meta["n_frames"] == 3 and meta["engine"] == "mycode 1.0"
    assert len(ds.files("grains")) == 2  # 3 frames, 2 per part
    g = ds.grains.sort("frame", "grain").collect()
    n = len(cols["x"]) // 3
    assert g.height == 3 * n
    assert g["grain"].to_list()[:3] == [0, 1, 2]
    assert g["t"].max() == pytest.approx(0.2)
    assert g["x"].to_numpy() == pytest.approx(cols["x"])
    assert "omega" not in g.columns  # optional, not given
    stats = ds.stats
    assert stats is not None and stats.collect()["kinetic_energy"].sum() == pytest.approx(6.0)


@pytest.mark.parametrize(("change", "message"), [
    ({"radius": -1.0}, r"column 'radius' row 0: -1.0, allowed > 0"),
    ({"vx": np.nan}, r"column 'vx' row 0: nan, allowed a finite number"),
    ({"x": 10.0}, r"row 0: centre \(10, .*allowed <= drum_radius"),
    ({"frame": -1}, r"column 'frame' row 0: -1, allowed an integer in \[0, 4294967295\]"),
])
def test_write_grains_rejects_bad_values(tmp_path: Path, change: dict, message: str) -> None:
    cols = _grains(1)
    for k, v in change.items():
        cols[k] = cols[k].astype(float if k != "frame" else np.int64)
        cols[k][0] = v
    with pytest.raises(DatasetError, match=message):
        write_grains(tmp_path / "ds", cols, rpm=6, drum_radius=DRUM.drum_radius,
                     density=2700.0, mean_diameter=DRUM.mean_diameter)


def test_write_grains_rejects_missing_columns_and_bad_metadata(tmp_path: Path) -> None:
    cols = _grains(1)
    del cols["sxy"]
    with pytest.raises(DatasetError, match=r"grains: missing column\(s\) sxy"):
        write_grains(tmp_path / "ds", cols, rpm=6, drum_radius=DRUM.drum_radius,
                     density=2700.0, mean_diameter=DRUM.mean_diameter)
    with pytest.raises(ConfigError, match=r"density = -1.0: allowed a finite number > 0"):
        write_grains(tmp_path / "ds", _grains(1), rpm=6, drum_radius=DRUM.drum_radius,
                     density=-1.0, mean_diameter=DRUM.mean_diameter)
