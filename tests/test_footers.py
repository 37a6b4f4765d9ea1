"""Each Parquet footer is read once per analysis, and grains outside the drum are refused
(issue 13: a 64 MiB metadata value made `analyze` read every footer 3-4 times from Python, at
seconds each; a grains table in mm or off the drum centre was analysed into nonsense)."""

from __future__ import annotations

import collections
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq
import pytest

from drumrheo.analysis import analyze
from drumrheo.data import synthetic as sy
from drumrheo.data.footers import Footers

#: The ways the Python side can read a footer (the compiled kernel's reads, one per file and
#: pass, go through Rust and are not seen here).
READERS: tuple[tuple[Any, str], ...] = (
    (pq, "read_metadata"), (pq, "read_schema"), (pq, "ParquetFile"), (pq, "read_table"),
    (pl, "scan_parquet"), (pl, "read_parquet"), (pl, "read_parquet_schema"),
)


def count_footer_reads(monkeypatch: pytest.MonkeyPatch) -> collections.Counter[str]:
    counts: collections.Counter[str] = collections.Counter()

    def counted(name: str, orig: Callable[..., Any]) -> Callable[..., Any]:
        def f(*args: Any, **kw: Any) -> Any:
            # a ParquetFile given the footer already read does not read it again
            if not (name == "ParquetFile" and kw.get("metadata") is not None):
                source = args[0] if args else kw.get("source")
                for s in source if isinstance(source, list) else [source]:
                    counts[str(s)] += 1
            return orig(*args, **kw)
        return f

    for module, name in READERS:
        monkeypatch.setattr(module, name, counted(name, getattr(module, name)))
    return counts


@pytest.fixture(scope="module")
def flowing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("footers") / "ds"
    sy.write_flowing_drum(root, speeds=(6.0,), runs=2, n_frames=4)
    return root


def test_analyze_reads_each_footer_once(flowing: Path, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Python reads each file's footer exactly once in `analyze`: when the dataset is opened
    and checked; the surface pass, the field pass (compiled), the Lagrangian pass and the
    summary's dataset info all reuse it."""
    counts = count_footer_reads(monkeypatch)
    analyze(flowing, tmp_path / "results", n_boot=2, figures=False)
    files = sorted(str(p) for p in flowing.rglob("part-*.parquet"))
    assert len(files) == 4  # grains and stats of two runs
    assert {f: counts[f] for f in files} == {f: 1 for f in files}


def test_a_footer_is_read_again_once_the_file_changes(flowing: Path, tmp_path: Path) -> None:
    path = tmp_path / "part-0.parquet"
    table = pq.read_table(next(flowing.rglob("grains/**/part-0.parquet")))
    pq.write_table(table, path)
    footers = Footers()
    assert footers.num_rows(path) == table.num_rows
    pq.write_table(table.slice(0, 10), path)
    os.utime(path, ns=(1, 1))  # a different mtime even on a coarse clock
    assert footers.num_rows(path) == 10


# --- grain centres against the drum radius (from the footer's row-group statistics) ---------


def rewritten(src: Path, dst: Path, change: Callable[[pl.DataFrame], pl.DataFrame]) -> Path:
    """A copy of dataset ``src`` whose first grains file has its rows changed by ``change``,
    one row group per frame, the metadata kept."""
    import shutil

    shutil.copytree(src, dst)
    path = next(iter(sorted(dst.rglob("grains/**/part-0.parquet"))))
    table = pq.read_table(path)
    new = change(pl.from_arrow(table)).to_arrow().cast(table.schema)  # type: ignore[union-attr]
    per_frame = table.num_rows // len(set(table.column("frame").to_pylist()))
    pq.write_table(new.replace_schema_metadata(table.schema.metadata), path,
                   row_group_size=per_frame)
    return path


def analyze_line(root: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from drumrheo.cli import main

    code = main(["analyze", str(root), "--n-boot", "2"])
    return code, capsys.readouterr().err.strip()


@pytest.mark.parametrize("radii_too", [False, True])
def test_grains_in_mm_are_refused(flowing: Path, tmp_path: Path, radii_too: bool,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A foreign grains table in mm (positions, and radii or not) against metadata in m: one
    line naming the file, the frames and rows, the allowed range."""
    scaled = ["x", "y", "radius"] if radii_too else ["x", "y"]
    path = rewritten(flowing, tmp_path / "mm", lambda df: df.with_columns(
        pl.col(c) * 1000 for c in scaled))
    code, text = analyze_line(tmp_path / "mm", capsys)
    assert code == 2
    assert len(text.splitlines()) == 1, text
    assert text.startswith(f"drumrheo: error: {path}: row group 0 (frames 0-0, rows 0-"), text
    radius = sy.SyntheticDrum().drum_radius
    if radii_too:
        assert f"allowed < drum_radius {radius:.6g} m" in text, text
    else:
        assert re.search(r"a grain centre at [xy] = -?[0-9.]+ m, allowed \|[xy]\| <= 0\.06",
                         text), text


def test_grains_off_the_drum_centre_are_refused(flowing: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Positions taken from the drum's lowest point instead of its centre (y shifted by R): the
    frame and the limit are named."""
    radius = sy.SyntheticDrum().drum_radius
    path = rewritten(flowing, tmp_path / "shifted", lambda df: df.with_columns(
        pl.when(pl.col("frame") == 2).then(pl.col("y") + radius).otherwise(pl.col("y"))))
    code, text = analyze_line(tmp_path / "shifted", capsys)
    assert code == 2
    assert f"{path}: row group 2 (frames 2-2, " in text, text
    r_max = pq.read_table(path).column("radius").to_numpy().max()
    assert f"allowed |y| <= {radius + r_max:.6g} m" in text, text


@pytest.mark.parametrize(("beyond", "ok"), [(0.9, True), (1.1, False)])
def test_a_grain_overlapping_the_wall_passes(flowing: Path, tmp_path: Path, beyond: float,
                                             ok: bool, capsys: pytest.CaptureFixture[str]
                                             ) -> None:
    """One grain's centre moved ``beyond`` largest radii past the wall, straight down: within
    one radius it is an overlap with the wall and passes the check; beyond it, an error."""
    radius = sy.SyntheticDrum().drum_radius
    src = next(iter(sorted(flowing.rglob("grains/**/part-0.parquet"))))
    r_max = float(pq.read_table(src).column("radius").to_numpy().max())
    rewritten(flowing, tmp_path / "wall", lambda df: df.with_columns(
        pl.when(pl.int_range(pl.len()) == 0).then(pl.lit(0.0)).otherwise(pl.col("x"))
        .alias("x"),
        pl.when(pl.int_range(pl.len()) == 0).then(pl.lit(-(radius + beyond * r_max)))
        .otherwise(pl.col("y")).alias("y")))
    from drumrheo.data.dataset import open_dataset

    if ok:
        open_dataset(tmp_path / "wall")
    else:
        from drumrheo.errors import DatasetError

        with pytest.raises(DatasetError, match=r"row group 0 \(frames 0-0, rows 0-\d+\): a "
                           r"grain centre at y = -"):
            open_dataset(tmp_path / "wall")
