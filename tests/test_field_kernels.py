"""The compiled accumulate kernel (rust/fields/src/field_sums.rs, ``kernel="native"``, the
default) against the polars-expression reference (``kernel="polars"``), and its independence of
the thread count; the Parquet layouts it reads, and its errors.

Both kernels evaluate the same per-row formulas; the per-row values can still differ by an ulp
(polars turns a division by a literal into a multiplication by its reciprocal) and the sums by
the round-off of the summation order. Hence the tolerance: raw sums (what the kernels return)
agree to 1e-12 of the column's largest magnitude, cell keys and counts exactly; the surface angle
to 1e-9°. The native result itself does not depend on the number of threads: it is bit-identical
(work items are summed from zero and merged in a fixed order).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo import _core
from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import open_dataset
from drumrheo.data.recode import foreign_codecs, kernel_readable
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.fields import grain_scale_fields, native, reference
from drumrheo.fields.accumulate import accumulate
from drumrheo.fields.grain_scale import FIELDS_PARQUET_COLUMNS
from drumrheo.fields.reference import field_sums_query
from drumrheo.fields.sums import OVERLAP_COLUMNS, RAW_COLUMNS, SUM_COLUMNS
from drumrheo.fields.surface import measure_surface, speed_info

RTOL = 1e-12


def _close(a: np.ndarray, b: np.ndarray, rtol: float = RTOL) -> None:
    scale = float(np.max(np.abs(a))) if a.size else 0.0
    np.testing.assert_allclose(b, a, rtol=rtol, atol=rtol * scale)


def _jittered(root: Path, *, runs: int = 2, n_frames: int = 3, parts: int = 2,
              speeds: tuple[float, ...] = (6.0, -2.5)) -> Path:
    """Polydisperse grains jittered off a lattice, random velocities and moments: no grain sits
    on a cell edge by construction, every overlap primitive is exercised."""
    rng = np.random.default_rng(7)

    def fn(x, z, rpm, run, frame):  # type: ignore[no-untyped-def]
        n = len(x)
        return {"X": x + rng.uniform(-0.3, 0.3, n), "Z": z + rng.uniform(-0.3, 0.3, n),
                "radius_d": rng.uniform(0.4, 0.6, n), "ux": rng.normal(0, 0.01, n),
                "uz": rng.normal(0, 0.01, n),
                "s_ab": {k: rng.normal(0, 1e-3, n) for k in ("xx", "xz", "zx", "zz")}}

    return sy.write_lattice_dataset(root, fn, runs=runs, n_frames=n_frames, parts=parts,
                                    speeds=speeds)


@pytest.fixture(scope="module")
def jittered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _jittered(tmp_path_factory.mktemp("kern") / "ds")


@pytest.fixture(scope="module")
def flowing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sy.write_flowing_drum(tmp_path_factory.mktemp("flow") / "ds", runs=3, n_frames=2)


def test_a_parent_directory_named_like_a_partition_is_not_one(tmp_path: Path) -> None:
    """A dataset under ``.../mu=0.4/tol=1e-05/`` (how a parameter study names its campaigns):
    rpm and run come from each run's own key, not from every ``name=value`` in the path."""
    ds = open_dataset(_jittered(tmp_path / "mu=0.4" / "tol=1e-05" / "ds", n_frames=2))
    g = ds.grains.select("rpm", "run").unique().sort("rpm", "run").collect()
    assert g.rows() == [(-2.5, 0), (-2.5, 1), (6.0, 0), (6.0, 1)]
    assert g.schema == {"rpm": pl.Float64, "run": pl.Int64}
    assert "mu" not in ds.grains.collect_schema().names()
    for rpm in ds.speeds:
        info = measure_surface(ds, speed_info(ds, rpm), kernel="native")
        for exact in (True, False):
            ref = reference.field_sums(ds.files("grains", rpm), info, 1.0, exact)
            nat = native.field_sums(ds.files("grains", rpm), info, 1.0, exact, threads=2)
            assert sorted(ref["n"].to_list()) == sorted(nat["n"].to_list())
            assert ref["sxx"].sum() == pytest.approx(nat["sxx"].sum(), rel=1e-12)


@pytest.mark.parametrize("cell", [1.0, 1.5])
@pytest.mark.parametrize("exact", [True, False])
def test_raw_sums_agree_with_polars(jittered: Path, cell: float, exact: bool) -> None:
    ds = open_dataset(jittered)
    for rpm in ds.speeds:
        info = measure_surface(ds, speed_info(ds, rpm), kernel="polars")
        files = ds.files("grains", rpm)
        ref = field_sums_query(ds.scan("grains", rpm), info, cell, exact=exact)  # type: ignore[arg-type]
        ref = ref.collect()
        if "key" in ref.columns:  # decode the single group key as fields._sums_from_raw does
            half, bits = 1 << 20, 21
            key = pl.col("key")
            ref = ref.with_columns(
                (key // (1 << (2 * bits))).alias("run"),
                ((key // (1 << bits)) % (1 << bits) - half).cast(pl.Int32).alias("ix"),
                (key % (1 << bits) - half).cast(pl.Int32).alias("iz"),
            )
        ref = ref.sort("run", "ix", "iz")
        nat = native.field_sums(files, info, cell, exact, threads=2)
        assert nat.height == ref.height > 100
        for k in ("run", "ix", "iz", "n"):
            assert nat[k].to_list() == ref[k].to_list(), k
        for k in RAW_COLUMNS[1:] + (OVERLAP_COLUMNS if exact else ()):
            _close(ref[k].to_numpy(), nat[k].to_numpy())
        if not exact:
            assert all((nat[k] == 0).all() for k in OVERLAP_COLUMNS)


def test_surface_pass_agrees_with_polars(jittered: Path) -> None:
    ds = open_dataset(jittered)
    for rpm in ds.speeds:
        info = speed_info(ds, rpm)
        f_ref, g_ref = reference.surface_pass(ds, info)
        f_nat, g_nat = native.surface_pass(ds, info, threads=2)
        assert f_nat.sort("run").rows() == f_ref.sort("run").rows()
        g_ref = g_ref.sort("jx", "jy")
        g_nat = g_nat.sort("jx", "jy")
        assert g_nat["jx"].to_list() == g_ref["jx"].to_list()
        assert g_nat["jy"].to_list() == g_ref["jy"].to_list()
        for k in ("area_d2", "ax", "ay", "r_max_d"):
            _close(g_ref[k].to_numpy(), g_nat[k].to_numpy(), rtol=1e-14)
        a = measure_surface(ds, speed_info(ds, rpm), kernel="polars")
        b = measure_surface(ds, speed_info(ds, rpm), kernel="native")
        assert b.surface_angle_deg == pytest.approx(a.surface_angle_deg, abs=1e-9)
        assert b.frames_per_run == a.frames_per_run
        assert b.extent_d == a.extent_d


def test_fields_agree_with_polars(flowing: Path) -> None:
    """End to end (sums, then the shared derived quantities): the same table. Derived columns
    (gradients, ratios) amplify the round-off, hence 1e-9 of each column's magnitude."""
    a = grain_scale_fields(flowing, kernel="polars")
    b = grain_scale_fields(flowing)  # native is the default
    assert b.sums.extras["kernel"] == "native" and a.sums.extras["kernel"] == "polars"
    assert a.sums.sums.select("rpm", "run", "ix", "iz", "n").equals(
        b.sums.sums.select("rpm", "run", "ix", "iz", "n"))
    for k in SUM_COLUMNS[1:]:
        _close(a.sums.sums[k].to_numpy(), b.sums.sums[k].to_numpy(), rtol=1e-11)
    assert a.fields.columns == b.fields.columns == list(FIELDS_PARQUET_COLUMNS)
    for k in FIELDS_PARQUET_COLUMNS:
        x, y = a.fields[k].to_numpy(), b.fields[k].to_numpy()
        assert np.array_equal(np.isnan(x), np.isnan(y)), k
        ok = ~np.isnan(x)
        _close(x[ok], y[ok], rtol=1e-9)


def _many_row_groups(root: Path) -> Path:
    """Two runs of 3 part files each, row groups of 2 frames: 12+ work items."""
    drum = sy.SyntheticDrum()
    x0, z0 = sy.half_drum_lattice(drum.radius_d, kind="hex", spacing_d=1.0)
    n = len(x0)
    rng = np.random.default_rng(3)
    for run in range(2):
        frames = []
        for k in range(12):
            g = sy.grains_from_analysis(
                x0 + rng.normal(0, 0.05, n), z0 + rng.normal(0, 0.05, n), drum=drum,
                surface_angle_deg=22.0, omega=sy.omega_of(6.0),
                radius_d=rng.uniform(0.45, 0.55, n), ux=rng.normal(0, 0.01, n),
                s_ab={"xz": rng.normal(0, 1e-3, n)})
            frames.append((k, g))
        sy.write_run(root, drum, 6.0, run, frames, n_frames=12, parts=3,
                     parquet_options={"row_group_size": 2 * n})
    sy.write_config(root, drum, [6.0], 2, 12)
    return root


def test_native_is_bit_identical_whatever_the_threads(tmp_path: Path) -> None:
    root = _many_row_groups(tmp_path / "ds")
    assert pq.ParquetFile(next((root / "grains").rglob("*.parquet"))).num_row_groups >= 2
    one = accumulate(root, threads=1)
    two = accumulate(root, threads=2)
    three = accumulate(root, threads=3)
    assert one.sums.equals(two.sums) and one.sums.equals(three.sums)
    assert one.speeds[6.0].surface_angle_deg == two.speeds[6.0].surface_angle_deg
    f1 = grain_scale_fields(root, threads=1).fields
    f2 = grain_scale_fields(root, threads=2).fields
    assert f1.equals(f2, null_equal=True)


def test_kernel_and_threads_are_checked(jittered: Path) -> None:
    with pytest.raises(ConfigError, match="kernel"):
        grain_scale_fields(jittered, kernel="numba")
    with pytest.raises(ConfigError, match="threads"):
        accumulate(jittered, threads=-1)


# --- errors: one line, naming the file and the column -----------------------------------------


def _foreign(path: Path, drop: str | None = None, retype: str | None = None) -> Path:
    n = 10
    cols = {c: np.linspace(0.0, 1e-3, n) for c in ("x", "y", "vx", "vy", "sxx", "sxy", "syx",
                                                    "syy")}
    table = pa.table({"frame": pa.array(np.zeros(n, np.uint32)),
                      "radius": pa.array(np.full(n, 1e-3, np.float32)), **cols})
    if drop:
        table = table.drop_columns([drop])
    if retype:
        table = table.set_column(table.schema.get_field_index(retype), retype,
                                 pa.array(np.zeros(n, np.float32)))
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    return path


def _native(path: Path) -> None:
    _core.field_sums([str(path)], [0], 3e-3, 0.6, (1.0, 0.0), (0.0, 1.0), 1.0)


def test_missing_column_names_file_and_column(tmp_path: Path) -> None:
    path = _foreign(tmp_path / "a.parquet", drop="vy")
    with pytest.raises(DatasetError, match=r"a\.parquet: no column 'vy'") as err:
        _native(path)
    assert "\n" not in str(err.value)
    with pytest.raises(DatasetError, match=r"a\.parquet: no column 'vy'"):
        _core.field_sums([str(path)], [0], 3e-3, 0.0, (1.0, 0.0), (0.0, 1.0), 1.0, threads=1)
    # the surface pass needs only frame, radius, x, y: this file is fine for it
    assert _core.surface_sums([str(path)], [0], 3e-3)["frames"].tolist() == [1]


def test_wrong_type_and_corrupt_file(tmp_path: Path) -> None:
    path = _foreign(tmp_path / "b.parquet", retype="x")
    with pytest.raises(DatasetError, match=r"b\.parquet: column 'x' has type Float32, "
                                           r"expected Float64"):
        _native(path)
    bad = tmp_path / "c.parquet"
    bad.write_bytes(_foreign(tmp_path / "d.parquet").read_bytes()[:-40])
    with pytest.raises(DatasetError, match=r"c\.parquet: not a readable Parquet file") as err:
        _native(bad)
    assert "\n" not in str(err.value)
    with pytest.raises(DatasetError, match="cannot open"):
        _native(tmp_path / "missing.parquet")


def test_stray_grain_is_a_clear_error(tmp_path: Path) -> None:
    path = _foreign(tmp_path / "e.parquet")
    t = pq.read_table(path)
    x = t["x"].to_numpy().copy()
    x[3] = math.nan
    pq.write_table(t.set_column(t.schema.get_field_index("x"), "x", pa.array(x)), path)
    with pytest.raises(DatasetError, match=r"e\.parquet: column 'x'/'y': grain centre"):
        _native(path)


def test_not_parquet_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "g.parquet"
    path.write_text("frame,x,y\n0,1,2\n")
    for call in (_native, lambda p: _core.surface_sums([str(p)], [0], 3e-3)):
        with pytest.raises(DatasetError, match=r"g\.parquet: not a readable Parquet file") as err:
            call(path)
        assert "\n" not in str(err.value)


# --- Parquet layouts, read by the parquet crate -------------------------------------------------

_FLOATS = ("x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy")


def _grains_table(n: int, nullable: bool = True, seed: int = 5) -> pa.Table:
    rng = np.random.default_rng(seed)
    cols = {c: rng.normal(0.0, 0.05 if c in "xy" else 1e-3, n) for c in _FLOATS}
    fields = [pa.field("frame", pa.uint32(), nullable), pa.field("radius", pa.float32(), nullable)]
    fields += [pa.field(c, pa.float64(), nullable) for c in _FLOATS]
    return pa.table({"frame": np.repeat(np.arange(n // 500 + 1, dtype=np.uint32), 500)[:n],
                     "radius": rng.uniform(1.5e-3, 1.8e-3, n).astype(np.float32), **cols},
                    schema=pa.schema(fields))


# pyarrow layouts a foreign dataset may use; the first is the engine recorder's (required columns,
# zstd, BYTE_STREAM_SPLIT floats), the next pyarrow's default (snappy, dictionary on)
_BSS = {c: "BYTE_STREAM_SPLIT" for c in (*_FLOATS, "radius")}
LAYOUTS = {
    "recorder": ({"compression": "zstd", "compression_level": 1, "use_dictionary": ["frame"],
                  "column_encoding": _BSS, "row_group_size": 4000}, False),
    "pyarrow-default": ({}, True),
    "plain-v2-pages": ({"compression": "snappy", "use_dictionary": False,
                        "data_page_version": "2.0", "data_page_size": 4096,
                        "row_group_size": 5000}, True),
    "dictionary-small-pages": ({"compression": "lz4", "data_page_size": 2048,
                                "dictionary_pagesize_limit": 16384,
                                "row_group_size": 3000}, True),
    "gzip": ({"compression": "gzip", "row_group_size": 7000}, False),
    "brotli-none-mixed": ({"compression": {"x": "brotli", "y": "none"},
                           "row_group_size": 9000}, True),
    "delta-frames": ({"use_dictionary": False, "column_encoding": {"frame": "DELTA_BINARY_PACKED"},
                      "row_group_size": 6000}, True),
}


#: the layouts whose codecs the kernel decodes itself; the others (lz4, gzip, brotli) are read
#: through a copy (drumrheo.data.recode)
KERNEL_DECODES = {"recorder", "pyarrow-default", "plain-v2-pages", "delta-frames"}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_every_layout_reads_the_same_values(tmp_path: Path, layout: str) -> None:
    """Bit-identical sums from each layout and from the same rows in the simplest one (PLAIN,
    uncompressed, no dictionary, version-1 pages) with the same row groups, so the same work
    items: only the encoding differs. 20 000 rows in row groups that are not multiples of the
    4 Ki-row chunks."""
    opts, nullable = LAYOUTS[layout]
    table = _grains_table(20_000, nullable)
    path, plain = tmp_path / f"{layout}.parquet", tmp_path / "plain.parquet"
    pq.write_table(table, path, **opts)
    pq.write_table(table, plain, compression="none", use_dictionary=False,
                   data_page_version="1.0",
                   row_group_size=opts.get("row_group_size", 1024 * 1024))
    assert pq.ParquetFile(path).num_row_groups == pq.ParquetFile(plain).num_row_groups
    args = (3.3e-3, 0.6, (0.8, -0.6), (0.6, 0.8), 1.0)
    with kernel_readable([path]) as [readable]:
        assert (readable == path) == (layout in KERNEL_DECODES)
        got = _core.field_sums([str(readable)], [3], *args, threads=2)
        s_got = _core.surface_sums([str(readable)], [3], 3.3e-3)
    assert not readable.exists() or readable == path
    ref = _core.field_sums([str(plain)], [3], *args, threads=2)
    assert got["timing"]["items"] == pq.ParquetFile(path).num_row_groups
    assert got["n"].sum() == 20_000
    for k in ("run", "ix", "iz", "n", *RAW_COLUMNS[1:], *OVERLAP_COLUMNS):
        assert np.array_equal(got[k], ref[k]), k
    s_ref = _core.surface_sums([str(plain)], [3], 3.3e-3)
    for k in ("frames_run", "frames", "jx", "jy", "rows", "r2", "ax", "ay", "r_max"):
        assert np.array_equal(s_got[k], s_ref[k]), k
    assert s_got["frames"].tolist() == [40]


@pytest.mark.parametrize("codec", ["lz4", "gzip", "brotli"])
def test_a_codec_the_kernel_lacks_is_one_line_naming_it(tmp_path: Path, codec: str) -> None:
    """Called directly (not through `kernel_readable`), the kernel names the file, the column and
    the codec it was built without."""
    path = tmp_path / f"{codec}.parquet"
    pq.write_table(_grains_table(3000), path, compression=codec)
    with pytest.raises(DatasetError, match=rf"{codec}\.parquet: column '\w+'.*{codec}") as err:
        _core.field_sums([str(path)], [0], 3.3e-3, 0.6, (1.0, 0.0), (0.0, 1.0), 1.0)
    assert "\n" not in str(err.value)


def test_an_unknown_codec_in_the_footer_is_one_line_naming_the_file(tmp_path: Path) -> None:
    """A footer whose column chunk names codec 8 (none such; a flipped bit does it): pyarrow
    reads the footer but its accessor of the codec aborts the process (an uncaught C++
    exception), so the codecs are read by the kernel's parquet crate, which refuses it."""
    path = tmp_path / "codec8.parquet"
    pq.write_table(pa.table({"x": pa.array([1.0, 2.0], pa.float64())}), path,
                   compression="none")
    data = bytearray(path.read_bytes())
    footer = int.from_bytes(data[-8:-4], "little")
    # Thrift compact: path_in_schema ["x"] (list header 0x19, one binary 0x18, 0x01 "x"), then
    # codec, field 4 as i32 (0x15) = UNCOMPRESSED (zigzag 0x00); zigzag 0x10 is codec 8.
    at = data.find(b"\x19\x18\x01x\x15\x00", len(data) - 8 - footer)
    assert at > 0
    data[at + 5] = 0x10
    path.write_bytes(data)
    assert pq.read_metadata(path).num_columns == 1  # pyarrow still reads the footer
    for call in (lambda: foreign_codecs(path), lambda: kernel_readable([path]).__enter__()):
        with pytest.raises(DatasetError, match=r"codec8\.parquet: .*CompressionCodec 8") as err:
            call()
        assert "\n" not in str(err.value)


def test_the_copy_keeps_row_groups_and_metadata(tmp_path: Path) -> None:
    table = _grains_table(20_000).replace_schema_metadata({"drumrheo": '{"run": 4}'})
    path = tmp_path / "brotli.parquet"
    pq.write_table(table, path, compression="brotli", row_group_size=7000)
    before = path.read_bytes()
    with kernel_readable([path]) as [copy]:
        assert foreign_codecs(path) == {"BROTLI"}
        assert not foreign_codecs(copy)
        src, dst = pq.ParquetFile(path), pq.ParquetFile(copy)
        assert [dst.metadata.row_group(g).num_rows for g in range(dst.num_row_groups)] == [
            7000, 7000, 6000]
        assert dst.schema_arrow.metadata == src.schema_arrow.metadata
        assert dst.read().equals(src.read())
    assert not copy.exists()
    assert path.read_bytes() == before


def test_nulls_are_refused(tmp_path: Path) -> None:
    t = _grains_table(3000)
    vy = t["vy"].to_numpy().astype(object)
    vy[1234] = None
    t = t.set_column(t.schema.get_field_index("vy"), "vy", pa.array(vy, pa.float64()))
    for version in ("1.0", "2.0"):
        path = tmp_path / f"nulls-{version}.parquet"
        pq.write_table(t, path, data_page_version=version, use_dictionary=False)
        with pytest.raises(DatasetError, match=r"nulls-.*\.parquet: column 'vy'.* null") as err:
            _core.field_sums([str(path)], [0], 3.3e-3, 0.6, (1.0, 0.0), (0.0, 1.0), 1.0)
        assert "\n" not in str(err.value)


def test_corrupt_pages_give_errors_never_a_crash(tmp_path: Path) -> None:
    """Bytes overwritten at random inside the column chunks (not the footer) of files in three
    layouts: each call either succeeds or raises the one-line DatasetError naming the file."""
    rng = np.random.default_rng(11)
    seen = {"ok": 0, "error": 0}
    for layout in ("recorder", "pyarrow-default", "plain-v2-pages"):
        opts, nullable = LAYOUTS[layout]
        clean = tmp_path / f"clean-{layout}.parquet"
        pq.write_table(_grains_table(12_000, nullable), clean, **opts)
        data = clean.read_bytes()
        body = pq.ParquetFile(clean).metadata.row_group(0).column(0).data_page_offset
        footer = len(data) - 8 - int.from_bytes(data[-8:-4], "little")
        for trial in range(25):
            bad = bytearray(data)
            for pos in rng.integers(body, footer, size=int(rng.integers(1, 12))):
                bad[pos] = int(rng.integers(0, 256))
            path = tmp_path / f"bad-{layout}-{trial}.parquet"
            path.write_bytes(bytes(bad))
            try:
                _core.field_sums([str(path)], [0], 3.3e-3, 0.6, (1.0, 0.0), (0.0, 1.0), 1.0)
                _core.surface_sums([str(path)], [0], 3.3e-3)
                seen["ok"] += 1
            except DatasetError as err:
                assert str(err).startswith(str(path)) and "\n" not in str(err)
                seen["error"] += 1
    assert seen["error"] > 10, seen


# A child process reads a part file (50 row groups) while a thread of it truncates the file as
# soon as the kernel holds it open: while the footer is read or a row group (each work item opens
# the file again). Either way the call must fail with the one-line DatasetError (exit code 3); a
# reader of a memory map would die of SIGBUS (exit code -7) instead.
_TRUNCATE_CHILD = """
import os, sys, threading, time
from drumrheo import _core
from drumrheo.errors import DatasetError
path, keep = sys.argv[1], int(sys.argv[2])
real = os.path.realpath(path)
def cut():
    while True:
        for fd in os.listdir("/proc/self/fd"):
            try:
                if os.readlink(f"/proc/self/fd/{fd}") == real:
                    os.truncate(path, keep)
                    return
            except OSError:
                pass
        time.sleep(1e-4)
threading.Thread(target=cut, daemon=True).start()
try:
    _core.field_sums([path], [0], 3.3e-3, 0.6, (1.0, 0.0), (0.0, 1.0), 1.0, threads=1)
except DatasetError as err:
    print(err)
    sys.exit(3)
"""


@pytest.mark.parametrize("keep", ["half", "empty"])
def test_a_file_truncated_while_read_is_an_error_not_a_crash(tmp_path: Path, keep: str) -> None:
    path = tmp_path / "part.parquet"
    opts, _ = LAYOUTS["recorder"]
    pq.write_table(_grains_table(200_000, False), path, **opts)
    size = path.stat().st_size
    cut = {"half": size // 2, "empty": 0}[keep]
    child = subprocess.run([sys.executable, "-c", _TRUNCATE_CHILD, str(path), str(cut)],
                           capture_output=True, text=True, timeout=300)
    assert child.returncode == 3, (child.returncode, child.stderr[-2000:])
    assert path.stat().st_size == cut
    lines = child.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(str(path)), child.stdout


def test_a_corrupt_file_in_a_dataset_is_one_line_through_the_api(tmp_path: Path) -> None:
    """Through grain_scale_fields: the dataset's footers pass drumrheo.data.dataset's checks, the
    damage is inside a column chunk, so the kernel finds it and names the file."""
    root = _jittered(tmp_path / "ds", runs=1, n_frames=2, parts=1, speeds=(6.0,))
    path = next((root / "grains").rglob("*.parquet"))
    data = bytearray(path.read_bytes())
    meta = pq.ParquetFile(path).metadata
    col = meta.row_group(0).column(meta.schema.names.index("x"))
    start = col.data_page_offset
    data[start + 40 : start + 200] = bytes(160)  # zeros over the page header and values
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=rf"{path.name}") as err:
        grain_scale_fields(root)
    assert "\n" not in str(err.value)
