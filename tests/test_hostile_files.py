"""Damaged and hostile Parquet files in a dataset (issue 13, item 4).

A two-run dataset recorded by the engine (the 40-disk drum of tests/test_campaign.py) has one of
its grains part files replaced by a variant: truncated at many lengths, bit-flipped, bytes
overwritten, zero-length, a directory or a dangling link in its place, a valid Parquet file of
the wrong schema or the wrong column types, nulls, no rows, wrong or huge metadata. On each,
`drumrheo info` and `drumrheo analyze` must exit 0 or report the file in one line (exit 2),
never a traceback, never a Rust panic, never a signal. They run in a child process that goes
through the variants one by one (a Python process per variant would cost a second each), so a
SIGSEGV or SIGBUS in any of them shows up as the child's death, and the child's file
descriptors 1 and 2 are redirected per variant so that a message the native code prints
itself is caught too.

A file truncated by another process while the field kernel reads it gives an error, not a
SIGBUS: the kernel reads through `File`, not a memory map (rust/fields/src/row_group_columns.rs).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo.config import run_seed
from drumrheo.data.paths import part_name, run_dir
from drumrheo.data.schemas import METADATA_KEY
from drumrheo.sim.runner import prepare_output, run_one
from tiny_drum import tiny_drum

pytestmark = pytest.mark.timeout(900)

RPM = 120.0

#: One variant at a time: the part file replaced, `info` and `analyze` run in-process with
#: fds 1 and 2 sent to a file, the original put back. Figures are left out (they read only the
#: results this test does not damage, and cost seconds each).
CHILD = r"""
import json, os, shutil, sys, time, traceback
from pathlib import Path

import drumrheo.report.render as render
render.render_figures = lambda *a, **k: None
from drumrheo.cli import main

root, target = Path(sys.argv[1]), Path(sys.argv[2])
jobs = json.loads(Path(sys.argv[3]).read_text())
keep = target.with_name("keep.bin")
shutil.copyfile(target, keep)
report = os.fdopen(os.dup(1), "w")
log = Path(sys.argv[4])

def restore():
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    elif target.exists() or target.is_symlink():
        target.unlink()
    shutil.copyfile(keep, target)

for job in jobs:
    name, source = job["name"], job["source"]
    restore()
    target.unlink()
    if source == "<dir>":
        target.mkdir()
    elif source.startswith("<link>"):
        target.symlink_to(source[len("<link>"):])
    else:
        shutil.copyfile(source, target)
    out = {"name": name}
    t0 = time.perf_counter()
    for command in (["info", str(root)],
                    ["analyze", str(root), "--out", str(root / "results"), "--n-boot", "2"]):
        with log.open("w") as f:
            saved = os.dup(1), os.dup(2)
            os.dup2(f.fileno(), 1)
            os.dup2(f.fileno(), 2)
            try:
                code = main(command)
            except BaseException as err:
                traceback.print_exc()
                code = f"raised {type(err).__name__}"
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                os.close(saved[0])
                os.close(saved[1])
        out[command[0]] = {"code": code, "text": log.read_text(errors="replace")}
    shutil.rmtree(root / "results", ignore_errors=True)
    out["seconds"] = time.perf_counter() - t0
    print(json.dumps(out), file=report, flush=True)
restore()
"""


def tiny_config() -> dict[str, Any]:
    return tiny_drum([RPM], runs=2, n_frames=10, frames_per_part=5, frames_per_row_group=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hostile") / "ds"
    config = tiny_config()
    prepare_output(root, config)
    for run in (0, 1):
        run_one(config, root, RPM, run, seed=run_seed(7, RPM, run))
    return root


def target_of(root: Path) -> Path:
    return run_dir(root, "grains", RPM, 0) / part_name(0)


# --- the variants ---------------------------------------------------------------------------


def good_table(root: Path) -> pa.Table:
    return pq.read_table(target_of(root))


def written(table: pa.Table, **kw: Any) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        pq.write_table(table, path, **kw)
    return write


def with_meta(table: pa.Table, change: Callable[[dict[str, Any]], Any]) -> pa.Table:
    meta = dict(table.schema.metadata)
    body = json.loads(meta[METADATA_KEY.encode()])
    new = change(body)
    meta[METADATA_KEY.encode()] = (new if isinstance(new, bytes)
                                   else json.dumps(body if new is None else new).encode())
    return table.replace_schema_metadata(meta)


def retyped(table: pa.Table, column: str, dtype: pa.DataType) -> pa.Table:
    k = table.schema.get_field_index(column)
    col = table.column(column)
    new = (pa.array([str(v) for v in col.to_pylist()]) if pa.types.is_string(dtype)
           else col.cast(dtype, safe=False))
    return table.set_column(k, pa.field(column, dtype), new).replace_schema_metadata(
        table.schema.metadata)


def variants(root: Path, n_random: int, huge_mib: int, seed: int = 13
             ) -> Iterator[tuple[str, Any]]:
    """(name, bytes | writer | "<dir>" | "<link>target"): ``n_random`` bit flips, half as many
    truncations and overwritten byte runs, a metadata value of ``huge_mib`` MiB, the rest
    fixed."""
    good = target_of(root).read_bytes()
    size = len(good)
    rng = random.Random(seed)
    yield "zero-length", b""
    yield "directory", "<dir>"
    yield "dangling link", f"<link>{root / 'nowhere.parquet'}"
    yield "text", b"this is not a parquet file\n" * 40
    yield "magic only", b"PAR1"
    yield "magic twice", b"PAR1PAR1"
    cuts = sorted({1, 3, 4, 5, 8, 64, size // 3, size // 2, size - 9, size - 8, size - 5,
                   size - 4, size - 1, *(rng.randrange(1, size) for _ in range(n_random // 2))})
    for cut in cuts:
        yield f"truncated to {cut} of {size} B", good[:cut]
    # the footer (length and magic in the last 8 bytes) and the metadata before it are where
    # a flip changes what the reader believes about everything else
    footer = int.from_bytes(good[-8:-4], "little")
    for k in range(n_random):
        buf = bytearray(good)
        pos = (rng.randrange(size - 8 - footer, size) if k % 2 else rng.randrange(size))
        bit = rng.randrange(8)
        buf[pos] ^= 1 << bit
        yield f"bit {bit} of byte {pos} flipped", bytes(buf)
    for k in range(n_random // 2):
        buf = bytearray(good)
        pos = (rng.randrange(size - 8 - footer, size - 8) if k % 2 else rng.randrange(size - 8))
        fill = rng.choice([b"\xff", b"\x00", b"\x7f"]) * rng.choice([4, 8, 16])
        buf[pos:pos + len(fill)] = fill
        yield f"{len(fill)} bytes at {pos} set to {fill[0]:#04x}", bytes(buf[:size])
    for value in (0, 1, footer - 1, footer + 1, size, 2**31 - 1, 2**32 - 1):
        buf = bytearray(good)
        buf[-8:-4] = value.to_bytes(4, "little")
        yield f"footer length {value}", bytes(buf)
    table = good_table(root)
    meta = table.schema.metadata
    yield "no drumrheo metadata", written(table.replace_schema_metadata({}))
    yield "metadata not JSON", written(with_meta(table, lambda m: b"{not json"))
    yield "metadata a list", written(with_meta(table, lambda m: [1, 2]))
    yield "metadata not UTF-8", written(with_meta(table, lambda m: b"\xff\xfe\x00"))
    for key, value in [("schema_version", "1"), ("schema_version", 99), ("rpm", "fast"),
                       ("rpm", -120.0), ("rpm", 1e308), ("run", 5), ("run", -1),
                       ("mean_diameter", -1.0), ("mean_diameter", 0.0), ("mean_diameter", None),
                       ("drum_radius", 0.0), ("density", "heavy"), ("omega", 1e300),
                       ("n_frames", -3), ("n_frames", 2**62), ("gravity", [1, 2])]:
        def change(m: dict[str, Any], key: str = key, value: Any = value) -> None:
            m[key] = value
        yield f"metadata {key} = {value!r}", written(with_meta(table, change))
    for key in ("schema_version", "rpm", "mean_diameter", "n_frames"):
        yield f"metadata without {key}", written(with_meta(table, lambda m, k=key: m.pop(k)))
    yield f"{huge_mib} MiB metadata value", written(with_meta(table, lambda m: m.update(
        blob="x" * (huge_mib << 20))))
    yield f"{huge_mib * 1000} metadata keys", written(table.replace_schema_metadata(
        {**meta, **{f"k{k}": "v" for k in range(huge_mib * 1000)}}))
    yield "no rows", written(table.slice(0, 0))
    yield "one row", written(table.slice(0, 1))
    for column in ("x", "radius", "frame", "vx", "sxx"):
        yield f"without column {column}", written(table.drop_columns([column]))
    for column, dtype in [("x", pa.string()), ("x", pa.int64()), ("x", pa.float32()),
                          ("radius", pa.float64()), ("frame", pa.int64()), ("frame", pa.float64()),
                          ("id", pa.int64()), ("vx", pa.bool_()), ("sxx", pa.float16())]:
        if column in table.column_names:
            yield f"column {column} as {dtype}", written(retyped(table, column, dtype))
    x = table.column("x").to_pylist()
    nulls = pa.array([None if k % 7 == 0 else v for k, v in enumerate(x)], pa.float32()
                     if table.schema.field("x").type == pa.float32() else pa.float64())
    yield "nulls in x", written(table.set_column(
        table.schema.get_field_index("x"), table.schema.field("x").with_nullable(True), nulls))
    nested = pa.StructArray.from_arrays([table.column("x").combine_chunks()], ["v"])
    yield "x a struct column", written(table.set_column(
        table.schema.get_field_index("x"), pa.field("x", nested.type), nested))
    yield "x a list column", written(table.set_column(
        table.schema.get_field_index("x"), pa.field("x", pa.list_(pa.float64())),
        pa.array([[v] for v in x], pa.list_(pa.float64()))))
    yield "duplicate column x", written(table.append_column("x", table.column("x")))
    for codec in ("none", "snappy", "gzip", "brotli", "lz4"):
        yield f"recompressed {codec}", written(table, compression=codec)
    yield "dictionary encoded, one-row pages", written(table, use_dictionary=True,
                                                       data_page_size=1, row_group_size=7)
    yield "data page v2", written(table, data_page_version="2.0")
    yield "a foreign table", written(pa.table({"a": [1, 2, 3]}).replace_schema_metadata(meta))


def materialise(root: Path, items: list[tuple[str, Any]], where: Path) -> list[dict[str, str]]:
    where.mkdir(parents=True, exist_ok=True)
    jobs = []
    for k, (name, spec) in enumerate(items):
        if isinstance(spec, str):
            jobs.append({"name": name, "source": spec})
            continue
        path = where / f"v{k}.parquet"
        if isinstance(spec, bytes):
            path.write_bytes(spec)
        else:
            spec(path)
        jobs.append({"name": name, "source": str(path)})
    return jobs


def run_children(root: Path, jobs: list[dict[str, str]], tmp: Path) -> list[dict[str, Any]]:
    """Runs the jobs in child processes; a child killed by a signal is reported with the
    variant it was on, and the rest go on in a new child."""
    results: list[dict[str, Any]] = []
    todo = list(jobs)
    while todo:
        (tmp / "jobs.json").write_text(json.dumps(todo))
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, str(root), str(target_of(root)), str(tmp / "jobs.json"),
             str(tmp / "log.txt")],
            capture_output=True, text=True, timeout=1800,
        )
        lines = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
        results += lines
        if proc.returncode == 0 and len(lines) == len(todo):
            break
        victim = todo[len(lines)]
        results.append({"name": victim["name"], "died": proc.returncode,
                        "stderr": proc.stderr[-2000:]})
        todo = todo[len(lines) + 1:]
    return results


def problems_of(result: dict[str, Any], path: Path) -> list[str]:
    if "died" in result:
        code = result["died"]
        sig = signal.Signals(-code).name if isinstance(code, int) and code < 0 else code
        return [f"the process died ({sig}): {result['stderr'][-300:]}"]
    found = []
    for command in ("info", "analyze"):
        code, text = result[command]["code"], result[command]["text"].strip()
        if code == 0:
            continue
        if code != 2:
            found.append(f"{command}: exit {code}: {text[-500:]}")
            continue
        for bad in ("Traceback", "panicked", "RUST_BACKTRACE"):
            if bad in text:
                found.append(f"{command}: {bad} in {text[-500:]}")
        if "\n" in text:
            found.append(f"{command}: {len(text.splitlines())} lines: {text[-500:]}")
        elif str(path) not in text and f"{path.parent}:" not in text:
            # the file, or its run's directory for what spans the run's files (the Lagrangian
            # pass follows grains across parts)
            found.append(f"{command}: does not name the file: {text}")
    return found


def check_variants(dataset: Path, tmp: Path, n_random: int, huge_mib: int
                   ) -> tuple[int, dict[str, list[str]]]:
    root = tmp / "ds"
    shutil.copytree(dataset, root)
    items = list(variants(root, n_random, huge_mib))
    jobs = materialise(root, items, tmp / "variants")
    results = run_children(root, jobs, tmp)
    (tmp / "results.json").write_text(json.dumps(results, indent=1))
    assert [r["name"] for r in results] == [j["name"] for j in jobs]
    target = target_of(root)
    bad = {r["name"]: p for r in results if (p := problems_of(r, target))}
    return len(jobs), bad


def test_damaged_and_hostile_part_files(dataset: Path, tmp_path: Path) -> None:
    n, bad = check_variants(dataset, tmp_path, n_random=16, huge_mib=4)
    assert not bad, json.dumps(bad, indent=1)
    assert n >= 100


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_damaged_part_files_many(dataset: Path, tmp_path: Path) -> None:
    n, bad = check_variants(dataset, tmp_path, n_random=300, huge_mib=64)
    assert not bad, json.dumps(bad, indent=1)
    assert n >= 600


READER = r"""
import sys
from drumrheo import _core
from drumrheo.errors import DrumrheoError
path = sys.argv[1]
print("reading", flush=True)
while True:  # until the file, truncated under us, can no longer be read
    try:
        _core.field_sums([path], [0], 0.0033, 12.566, (1.0, 0.0), (0.0, 1.0), 1.0, exact=True,
                         threads=1)
    except DrumrheoError as err:
        print(f"error: {err}", flush=True)
        sys.exit(2)
"""


def test_a_file_truncated_while_it_is_read_is_an_error(dataset: Path, tmp_path: Path) -> None:
    """Another process truncates a grains file while the field kernel is reading it in a loop:
    the kernel reports an error naming the file; no SIGBUS."""
    table = pq.read_table(target_of(dataset))
    big = pa.concat_tables([table] * 400)
    path = tmp_path / "big.parquet"
    pq.write_table(big.replace_schema_metadata(table.schema.metadata), path, row_group_size=500)
    size = path.stat().st_size
    proc = subprocess.Popen([sys.executable, "-c", READER, str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "reading"
        time.sleep(0.5)  # several passes over the file have begun by now
        for keep in (size * 3 // 4, size // 2, size // 4, 0):
            os.truncate(path, keep)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 2, (proc.returncode, err[-1000:])
    line = out.strip().splitlines()[-1]
    assert line.startswith("error: ") and str(path) in line, line
    assert "panicked" not in err, err[-1000:]
