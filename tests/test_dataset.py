"""Dataset access: the Parquet contract of docs/dataset.md, checked at the boundary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import open_dataset
from drumrheo.data.info import dataset_info, format_info
from drumrheo.data.manifest import complete_manifest
from drumrheo.data.paths import manifest_path, part_name, run_dir
from drumrheo.data.schemas import CONTACTS_SCHEMA, GRAINS_SCHEMA, STATS_SCHEMA
from drumrheo.errors import DatasetError


def _still(x: np.ndarray, z: np.ndarray, rpm: float, run: int, frame: int) -> dict:
    return {}


@pytest.fixture
def small(tmp_path: Path) -> Path:
    return sy.write_lattice_dataset(tmp_path / "ds", _still, speeds=(2.5, 6.0), runs=2,
                                    n_frames=3, parts=2)


def test_schema_types_are_the_contract() -> None:
    # docs/dataset.md / the records issue: exact types
    assert GRAINS_SCHEMA.field("frame").type == pa.uint32()
    assert GRAINS_SCHEMA.field("radius").type == pa.float32()
    assert GRAINS_SCHEMA.field("n_contacts").type == pa.uint16()
    assert GRAINS_SCHEMA.names == ["frame", "t", "grain", "radius", "x", "y", "vx", "vy",
                                   "omega", "sxx", "sxy", "syx", "syy", "n_contacts"]
    assert CONTACTS_SCHEMA.field("j").type == pa.int32()
    assert CONTACTS_SCHEMA.field("status").type == pa.uint8()
    assert STATS_SCHEMA.field("frame").type == pa.int32()
    assert STATS_SCHEMA.field("step").type == pa.uint64()
    assert STATS_SCHEMA.field("phase").type == pa.utf8()
    assert len(STATS_SCHEMA) == 14


def test_open_lazyframes_with_hive_columns(small: Path) -> None:
    ds = open_dataset(small)
    assert ds.speeds == [2.5, 6.0]
    assert ds.complete_runs == [(2.5, 0), (2.5, 1), (6.0, 0), (6.0, 1)]
    assert ds.contacts is None
    g = ds.grains.group_by("rpm", "run").agg(pl.len(), pl.col("frame").n_unique()).sort(
        "rpm", "run").collect()
    assert g.schema["rpm"] == pl.Float64 and g.schema["run"] == pl.Int64
    n_grains = len(sy.half_drum_lattice(sy.SyntheticDrum().radius_d)[0])
    assert g["len"].to_list() == [3 * n_grains] * 4
    assert g["frame"].to_list() == [3] * 4
    assert ds.stats is not None
    assert ds.stats.select(pl.len()).collect().item() == 4 * (3 + 1)
    meta = ds.metadata(2.5, 1)
    assert meta["run"] == 1 and meta["rpm"] == 2.5 and meta["schema_version"] == 1
    assert len(ds.runs) == 4 and all(r["complete"] for r in ds.runs)


def test_tmp_files_are_ignored(small: Path) -> None:
    junk = run_dir(small, "grains", 6, 0) / "part-9.parquet.tmp"
    junk.write_bytes(b"half written")
    ds = open_dataset(small)
    assert all(not p.name.endswith(".tmp") for p in ds.files("grains"))


def test_incomplete_runs_skipped_with_warning(small: Path) -> None:
    manifest = manifest_path(small, 6, 1)
    body = json.loads(manifest.read_text())
    body["complete"] = False
    manifest.write_text(json.dumps(body))
    manifest_path(small, 2.5, 0).unlink()
    with pytest.warns(UserWarning, match=r"rpm=2\.5/run=0, rpm=6/run=1"):
        ds = open_dataset(small)
    assert ds.complete_runs == [(2.5, 1), (6.0, 0)]
    runs = ds.grains.select(pl.col("rpm"), pl.col("run")).unique().sort("rpm").collect()
    assert runs.rows() == [(2.5, 1), (6.0, 0)]
    info = dataset_info(small)
    assert info["runs_complete"] == 2 and info["runs_total"] == 4 and not info["complete"]
    assert info["speeds"]["6"]["runs_incomplete"] == [1]
    text = format_info(info)
    assert "INCOMPLETE" in text and "rpm 2.5" in text and "incomplete: 1" in text


def test_complete_manifest_only_of_a_complete_run(small: Path) -> None:
    assert complete_manifest(small, 6, 0)["complete"] is True
    incomplete = manifest_path(small, 6, 1)
    incomplete.write_text(json.dumps({**json.loads(incomplete.read_text()), "complete": False}))
    manifest_path(small, 2.5, 0).unlink()
    manifest_path(small, 2.5, 1).write_text("{not json")
    assert [complete_manifest(small, rpm, run) for rpm, run in
            ((6, 1), (2.5, 0), (2.5, 1), (12, 0))] == [None] * 4


def test_info_counts_rows_and_bytes(small: Path) -> None:
    info = dataset_info(small)
    n_grains = len(sy.half_drum_lattice(sy.SyntheticDrum().radius_d)[0])
    s = info["speeds"]["6"]
    assert s["tables"]["grains"]["rows"] == 2 * 3 * n_grains
    assert s["tables"]["grains"]["files"] == 4  # 2 runs × 2 parts
    assert s["tables"]["grains"]["bytes"] == sum(
        p.stat().st_size for p in run_dir(small, "grains", 6, 0).parent.rglob("*.parquet"))
    assert s["frames_per_run"] == [3]
    assert info["complete"]
    assert "grains" in format_info(info)


def _one_line(err: pytest.ExceptionInfo[DatasetError]) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


def test_missing_dir(tmp_path: Path) -> None:
    with pytest.raises(DatasetError) as err:
        open_dataset(tmp_path / "nope")
    assert "no such dataset directory" in _one_line(err)


def test_no_grains(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError) as err:
        open_dataset(tmp_path / "empty")
    assert "no grains files" in _one_line(err)


def test_no_complete_runs(small: Path) -> None:
    for p in (small / "runs").rglob("*.json"):
        p.unlink()
    with pytest.warns(UserWarning, match="skipping incomplete runs"), \
            pytest.raises(DatasetError) as err:
        open_dataset(small)
    assert "no complete runs" in _one_line(err)


def _replace_part(small: Path, table: pa.Table | bytes) -> None:
    path = run_dir(small, "grains", 6, 0) / part_name(0)
    if isinstance(table, bytes):
        path.write_bytes(table)
    else:
        pq.write_table(table, path)


def test_corrupt_file(small: Path) -> None:
    _replace_part(small, b"this is not parquet at all")
    with pytest.raises(DatasetError) as err:
        open_dataset(small)
    assert "not a readable Parquet file" in _one_line(err) and "part-0.parquet" in str(err.value)


def test_foreign_file_without_metadata(small: Path) -> None:
    _replace_part(small, pa.table({"a": [1, 2, 3]}))
    with pytest.raises(DatasetError) as err:
        open_dataset(small)
    assert "foreign Parquet file" in _one_line(err)


def _grains_with(meta: dict, **replace: pa.Array) -> pa.Table:
    t = sy.grains_table([(0, sy.grains_from_analysis(
        np.zeros(2), np.array([-1.0, -2.0]), drum=sy.SyntheticDrum(), surface_angle_deg=20,
        omega=1.0))], dt_frame=0.1)
    for name, arr in replace.items():
        t = t.set_column(t.schema.get_field_index(name), name, arr)
    return t.replace_schema_metadata({"drumrheo": json.dumps(meta)})


def test_wrong_columns_and_types(small: Path) -> None:
    meta = sy.run_metadata(sy.SyntheticDrum(), 6.0, 0, 3)
    _replace_part(small, _grains_with(meta).drop(["syy"]))
    with pytest.raises(DatasetError, match="needs columns syy"):
        open_dataset(small)
    _replace_part(small, _grains_with(meta, radius=pa.array([0.1, 0.1], pa.float64())))
    with pytest.raises(DatasetError, match="'radius' has type double, expected float"):
        open_dataset(small)


def test_wrong_schema_version(small: Path) -> None:
    meta = sy.run_metadata(sy.SyntheticDrum(), 6.0, 0, 3)
    meta["schema_version"] = 2
    _replace_part(small, _grains_with(meta))
    with pytest.raises(DatasetError) as err:
        open_dataset(small)
    assert "schema_version 2 is not supported" in _one_line(err)


def test_path_layout_is_the_one_of_design_md(tmp_path: Path) -> None:
    """drumrheo.data.paths spells docs/dataset.md's layout (the literals are docs/dataset.md's)."""
    from drumrheo.data.paths import checkpoint_path, config_path, run_of_part

    assert config_path(tmp_path) == tmp_path / "config.toml"
    assert run_dir(tmp_path, "grains", 2.5, 3) / part_name(0) == (
        tmp_path / "grains/rpm=2.5/run=3/part-0.parquet")
    assert manifest_path(tmp_path, 6.0, 1) == tmp_path / "runs/rpm=6/run=1.json"
    assert checkpoint_path(tmp_path, 12.0, 0) == tmp_path / "checkpoints/rpm=12/run=0.ckpt"
    assert run_of_part(tmp_path / "stats/rpm=6/run=14/part-2.parquet") == 14
