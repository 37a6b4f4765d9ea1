"""Row sources of `import_table` (docs/dataset.md, "Importing other codes' output"): the fields,
CSV files read in blocks by pyarrow's streaming reader, and `grouped`, which cuts any row source
(a CSV, an .npz contact list) into frames, one frame in memory at a time.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from drumrheo.errors import ConfigError, DatasetError

GRAIN_FIELDS = ("frame", "id", "t", "radius", "x", "y", "vx", "vy", "omega",
                "sxx", "sxy", "syx", "syy")
MOMENT_FIELDS = ("sxx", "sxy", "syx", "syy")
CONTACT_FIELDS = ("frame", "i", "j", "fx", "fy", "cx", "cy")
INTEGER_FIELDS = frozenset({"frame", "id", "i", "j"})
#: Bytes of CSV parsed at a time, rows of an .npz contact list read at a time.
CSV_BLOCK = 1 << 20
NPZ_ROWS = 1 << 16

Where = Callable[[int, str], str]


@dataclass
class Block:
    """Consecutive rows of a source: numeric columns by field; ``start`` the first's row index."""

    cols: dict[str, np.ndarray]
    start: int


@dataclass
class Frame:
    """One frame's rows: ``label`` its frame value, ``where(row, field)`` names a cell."""

    label: int
    cols: dict[str, np.ndarray]
    where: Where


def resolve(available: list[str], fields: tuple[str, ...], required: tuple[str, ...],
             names: Mapping[str, str], what: str, flag: str, kind: str = "array"
             ) -> dict[str, str]:
    """field -> column name of the source for the fields it has; a required or explicitly
    mapped one missing is an error."""
    unknown = sorted(set(names) - set(fields))
    if unknown:
        raise ConfigError(f"{flag} {unknown[0]}=…: unknown field, allowed {', '.join(fields)}")
    have = set(available)
    out = {}
    for f in fields:
        col = names.get(f, f)
        if col in have:
            out[f] = col
        elif f in required or f in names:
            listed = ", ".join(available[:16]) + (", …" if len(available) > 16 else "")
            raise DatasetError(f"{what}: no {kind} '{col}' "
                               f"(field {f}) among {listed}; name it with {flag} {f}=NAME")
    return out


# --- CSV --------------------------------------------------------------------------------------


class CsvSource:
    """A CSV file (plain or gzip) read in blocks of `CSV_BLOCK` bytes by pyarrow."""

    def __init__(self, path: Path, fields: tuple[str, ...], required: tuple[str, ...],
                 names: Mapping[str, str], flag: str):
        self.path = path
        try:
            # rows of the wrong length are skipped here: the full read reports them, with lines
            header = pcsv.open_csv(path, read_options=self._read_options(),
                                   parse_options=pcsv.ParseOptions(
                                       invalid_row_handler=lambda row: "skip")).schema.names
        except (pa.ArrowInvalid, OSError, EOFError) as err:
            raise DatasetError(f"{path}:1: cannot read a CSV header ({arrow_reason(err)})"
                               ) from None
        self.columns = resolve(header, fields, required, names, f"{path}:1", flag, "column")

    @staticmethod
    def _read_options() -> pcsv.ReadOptions:
        # serial: pyarrow then numbers rows in its errors, and blocks come in file order
        return pcsv.ReadOptions(use_threads=False, block_size=CSV_BLOCK)

    def where(self, row: int, field: str) -> str:
        col = self.columns.get(field, field)
        named = f"'{col}'" if col == field else f"'{col}' ({field})"
        return f"{self.path}:{row + 2}: field {named}"

    def blocks(self, fields: list[str]) -> Iterator[Block]:
        cols = list(dict.fromkeys(self.columns[f] for f in fields))
        # read as text and converted here, so that a bad cell is found with its line
        convert = pcsv.ConvertOptions(include_columns=cols,
                                      column_types=dict.fromkeys(cols, pa.string()),
                                      strings_can_be_null=False,
                                      quoted_strings_can_be_null=False)
        start = 0
        try:
            reader = pcsv.open_csv(self.path, read_options=self._read_options(),
                                   parse_options=pcsv.ParseOptions(ignore_empty_lines=False),
                                   convert_options=convert)
            for batch in reader:
                yield Block({f: self._number(batch.column(self.columns[f]), f, start)
                             for f in fields}, start)
                start += batch.num_rows
        except (pa.ArrowInvalid, OSError, EOFError) as err:
            text = arrow_reason(err)
            m = re.search(r"Row #(\d+): Expected (\d+) columns, got (\d+)", text)
            if m:
                raise DatasetError(f"{self.path}:{m[1]}: {m[3]} fields, the header names "
                                   f"{m[2]}") from None
            raise DatasetError(f"{self.path}: unreadable after line {start + 1} ({text})"
                               ) from None

    def _number(self, text: pa.Array, field: str, start: int) -> np.ndarray:
        kind = pa.int64() if field in INTEGER_FIELDS else pa.float64()
        text = pc.utf8_trim_whitespace(text)
        try:
            return np.asarray(text.cast(kind).to_numpy(zero_copy_only=False))
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            lo, hi = 0, len(text)
            while hi - lo > 1:  # bisect: the first cell that does not convert
                mid = (lo + hi) // 2
                try:
                    text.slice(lo, mid - lo).cast(kind)
                    lo = mid
                except pa.ArrowInvalid:
                    hi = mid
            value = str(text[lo].as_py())
            what = "an integer" if field in INTEGER_FIELDS else "a number"
            raise DatasetError(f"{self.where(start + lo, field)} "
                               + ("is empty" if not value else f"= {value[:30]!r} is not {what}")
                               + f", allowed {what}") from None


def arrow_reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text.removeprefix("CSV parse error: ")



class RowSource(Protocol):
    """What `grouped` reads: blocks of rows and the name of any cell."""

    def where(self, row: int, field: str) -> str: ...

    def blocks(self, fields: list[str]) -> Iterator[Block]: ...


def grouped(source: RowSource, fields: list[str]) -> Iterator[Frame]:
    """The frames of a row source: runs of equal ``frame`` values, which must increase."""
    label: int | None = None
    parts: list[dict[str, np.ndarray]] = []
    first = 0

    def frame() -> Frame:
        assert label is not None
        cols = {f: np.concatenate([p[f] for p in parts]) for f in fields}
        at = first

        def where(row: int, field: str) -> str:
            return source.where(at + row, field)

        return Frame(label, cols, where)

    for block in source.blocks(fields):
        values = block.cols["frame"]
        cuts = [0, *(np.flatnonzero(np.diff(values)) + 1).tolist(), len(values)]
        for a, b in itertools.pairwise(cuts):
            if a == b:
                continue
            v = int(values[a])
            if label is not None and v == label:
                parts.append({f: c[a:b] for f, c in block.cols.items()})
                continue
            if label is not None:
                if v < label:
                    raise DatasetError(f"{source.where(block.start + a, 'frame')} = {v} after "
                                       f"{label}, allowed increasing frame values (the rows of "
                                       "a frame together)")
                yield frame()
            label, first = v, block.start + a
            parts = [{f: c[a:b] for f, c in block.cols.items()}]
    if label is not None:
        yield frame()


