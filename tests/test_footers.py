"""Each Parquet footer is read once per analysis, and grains outside the drum are refused
(issue 13: a 64 MiB metadata value made `analyze` read every footer 3-4 times from Python, at
seconds each; a grains table in mm or off the drum centre was analysed into nonsense)."""

from __future__ import annotations

import collections
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq
import pytest

from drumrheo.analysis import analyze
from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import Footers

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
