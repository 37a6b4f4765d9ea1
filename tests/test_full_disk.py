"""A run whose output directory fills up (issue 13, item 2), on a small tmpfs the test mounts
(skipped where mounting is not allowed: it needs root or CAP_SYS_ADMIN).

The run fails with one line naming the path and ENOSPC, leaves no manifest and no Parquet file
under a final name that is not whole, keeps the checkpoint of the last closed part, and once the
filesystem is grown it resumes from there to records identical to a run that never ran short.
The disk fills at several sizes, so that the failure lands on a part, a checkpoint or the
manifest.

The run is the 40-disk drum of tests/test_campaign.py recording 100 frames in parts of 10, a
checkpoint at each part close.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq
import pytest

from drumrheo.config import config_to_toml, run_seed
from drumrheo.data.checkpoint import progress_of
from drumrheo.data.paths import checkpoint_path, manifest_path, run_dir
from tiny_drum import tiny_drum

pytestmark = pytest.mark.timeout(600)

RPM = 120.0
SEED = run_seed(7, RPM, 0)

CHILD = r"""
import json, sys
from pathlib import Path
from drumrheo.sim.runner import prepare_output, run_one
from drumrheo.errors import DrumrheoError
config, out, seed = json.loads(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
try:
    prepare_output(out, config)
    manifest = run_one(config, out, 120.0, 0, seed=seed)
except DrumrheoError as err:
    print(f"error: {err}")
    sys.exit(err.exit_code)
print(json.dumps({"sessions": manifest["timings"]["sessions"]}))
"""


def disk_config() -> dict[str, Any]:
    return tiny_drum([RPM], runs=1, n_frames=100, frames_per_part=10, frames_per_row_group=5)


@contextlib.contextmanager
def small_disk(size_kib: int) -> Iterator[Path]:
    where = Path(tempfile.mkdtemp(prefix="drumrheo-disk-"))
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs",
                            str(where)], capture_output=True, text=True)
    if mount.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs here ({mount.stderr.strip() or 'not permitted'})")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)
        shutil.rmtree(where, ignore_errors=True)


def grow(where: Path, size_kib: int) -> None:
    subprocess.run(["mount", "-o", f"remount,size={size_kib}k", str(where)], check=True)


def child(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(disk_config()), str(out), str(SEED)],
        capture_output=True, text=True, timeout=300,
    )


def tables(out: Path) -> dict[str, pl.DataFrame]:
    got = {}
    for name in ("grains", "stats"):
        files = sorted(run_dir(out, name, RPM, 0).glob("part-*.parquet"),
                       key=lambda p: int(p.stem.split("-")[1]))
        got[name] = pl.concat([pl.read_parquet(p) for p in files])
    return got


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, pl.DataFrame], int]:
    out = tmp_path_factory.mktemp("roomy") / "ds"
    proc = child(out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    used = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return tables(out), used


def fill_and_resume(size_kib: int, reference: tuple[dict[str, pl.DataFrame], int]) -> str:
    want, used = reference
    with small_disk(size_kib) as disk:
        out = disk / "ds"
        proc = child(out)
        if proc.returncode == 0:  # it all fitted
            assert size_kib * 1024 > used
            return "fitted"
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert proc.stderr == "", proc.stderr
        line = proc.stdout.strip()
        assert "\n" not in line, line
        assert "ENOSPC" in line and "free space and rerun" in line, line
        assert f": {out}/" in line, line  # the file that could not be written
        # nothing reads as complete; what carries a final name is whole
        assert not manifest_path(out, RPM, 0).exists()
        assert not list(out.rglob("*.tmp"))
        parts = sorted(run_dir(out, "grains", RPM, 0).glob("part-*.parquet"))
        for f in out.rglob("*.parquet"):
            assert pq.ParquetFile(f).metadata.num_rows > 0, f
        ckpt = checkpoint_path(out, RPM, 0)
        if parts:
            # the checkpoint of the last closed part, or of a later point of the run
            assert ckpt.exists(), "the checkpoint is gone"
            position = progress_of(ckpt)
            assert position["readable"], position
            assert position["frames"] >= 10 * (len(parts) - 1), (position, len(parts))
        grow(disk, 8 * 1024)
        again = child(out)
        assert again.returncode == 0, again.stdout + again.stderr
        sessions = json.loads(again.stdout.strip().splitlines()[-1])["sessions"]
        if parts:
            assert sessions == 2  # resumed, not started again
        got = tables(out)
        for name, table in want.items():
            assert got[name].equals(table), name
        where = "a part" if parts else "before the first part"
        return f"failed {where} with {len(parts)} part(s) kept, resumed"


@pytest.mark.parametrize("size_kib", [48, 224])
def test_a_full_disk_fails_in_one_line_and_resumes(
        size_kib: int, reference: tuple[dict[str, pl.DataFrame], int]) -> None:
    outcome = fill_and_resume(size_kib, reference)
    assert outcome.startswith("failed"), outcome


@pytest.mark.slow
def test_a_full_disk_at_every_size(reference: tuple[dict[str, pl.DataFrame], int]) -> None:
    used = reference[1]
    outcomes = {k: fill_and_resume(k, reference) for k in range(16, used // 1024 + 96, 16)}
    assert sum(o.startswith("failed") for o in outcomes.values()) >= 10, outcomes
    assert "fitted" in outcomes.values(), outcomes


@pytest.mark.slow
def test_cli_simulate_on_a_full_disk(tmp_path: Path) -> None:
    """`drumrheo simulate` on a full disk: exit 1, the run's line names the file and ENOSPC;
    the same command completes the run once there is room."""
    config = tmp_path / "disk.toml"
    config.write_text(config_to_toml(disk_config()))
    with small_disk(160) as disk:
        args = [sys.executable, "-m", "drumrheo", "simulate", "--config", str(config),
                "--out", str(disk / "ds"), "--workers", "1", "--no-progress"]
        proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 1, proc.stdout + proc.stderr
        (line,) = [ln for ln in proc.stdout.splitlines() if "rpm=120/run=0" in ln]
        assert "failed: DatasetError: " in line and "ENOSPC" in line and str(disk) in line, line
        assert "Traceback" not in proc.stderr, proc.stderr
        grow(disk, 8 * 1024)
        proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "1 computed" in proc.stdout
