"""Grains files whose pages the compiled kernel cannot decompress, copied for it.

The kernel (rust/fields) is built with the parquet crate's zstd and snappy codecs only. The
recorder and drumrheo's own writers use zstd (or no compression), and pyarrow's and polars'
defaults are snappy and zstd, so those cover the files this package and the common tools
write; each further codec (brotli, gzip, lz4) would add its compile time to every install
(benchmarks/README.md, "Build time"). A file another tool compressed with one of them is
copied, one row group at a time, into a temporary directory in the recorder's layout
(`grains_parquet_options`), keeping its row groups and its metadata, so the kernel's work
items, and with them its sums, are the same bits as from the original; the copy is deleted
when the pass ends and the original is never touched.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import pyarrow.parquet as pq

from drumrheo import _core
from drumrheo.data.footers import Footers
from drumrheo.data.schemas import grains_parquet_options

#: the Parquet codecs the compiled kernel decodes (names as pyarrow's metadata spells them)
KERNEL_CODECS = frozenset({"UNCOMPRESSED", "SNAPPY", "ZSTD"})


def foreign_codecs(path: Path) -> set[str]:
    """The codecs of a file's column chunks that the compiled kernel cannot decompress;
    DatasetError naming the file if its footer cannot be read. Read by the kernel's own parquet
    crate: pyarrow's accessor of a chunk's codec aborts the process on a value it does not know
    (a flipped bit in the footer), its C++ exception uncaught."""
    return set(_core.column_codecs(path)) - KERNEL_CODECS


def recode(src: Path, dst: Path, footers: Footers) -> None:
    """Copy ``src`` to ``dst`` in the recorder's layout, row group by row group (memory: one row
    group), with the same row groups and schema metadata."""
    pf = footers.parquet_file(src)
    schema = pf.schema_arrow
    with pq.ParquetWriter(dst, schema, **grains_parquet_options(schema.names)) as out:
        for g in range(pf.num_row_groups):
            group = pf.read_row_group(g)
            out.write_table(group, row_group_size=max(group.num_rows, 1))


@contextmanager
def kernel_readable(paths: Sequence[Path], footers: Footers | None = None
                    ) -> Iterator[list[Path]]:
    """``paths`` with each file the kernel cannot decompress replaced by a copy it can, in a
    temporary directory that lives as long as the context."""
    footers = footers if footers is not None else Footers()
    foreign = [p for p in paths if foreign_codecs(p)]
    if not foreign:
        yield list(paths)
        return
    with tempfile.TemporaryDirectory(prefix="drumrheo-recode-") as tmp:
        copies: dict[Path, Path] = {}
        for k, path in enumerate(foreign):
            copies[path] = Path(tmp) / f"{k}.parquet"
            recode(path, copies[path], footers)
        yield [copies.get(p, p) for p in paths]
