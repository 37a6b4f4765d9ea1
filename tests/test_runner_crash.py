"""Crash safety of one run (issue 3): a run killed with SIGKILL leaves nothing that reads as
complete, and a rerun resumes it from its checkpoint to records identical to an uninterrupted
run; Ctrl-C (SIGINT) stops a run within a second, removes the partial part and keeps the
checkpoint.

The run is a ~60-disk drum at 24 rpm with 100 frames (25 steps apart) in parts of 20 frames and
a checkpoint every millisecond of wall time before the recording, so a kill can land in any phase.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq
import pytest

from drumrheo.config import load_config, run_seed
from drumrheo.data.dataset import open_dataset
from drumrheo.data.info import dataset_info
from drumrheo.data.paths import checkpoint_path, manifest_path, part_name, run_dir
from drumrheo.errors import DatasetError
from drumrheo.sim.runner import run_one

RPM = 24.0
SEED = run_seed(1, RPM, 0)

CHILD = """
import json, sys
from pathlib import Path
from drumrheo.sim.runner import run_one

config, out, seed = json.loads(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])

def progress(report):
    # One write per line: print() writes the text and the newline apart, and a SIGINT between
    # the two would glue the next line onto this one.
    sys.stdout.write(json.dumps(report) + "\\n")
    sys.stdout.flush()

try:
    run_one(config, out, 24.0, 0, seed=seed, progress=progress, progress_s=0.0)
except KeyboardInterrupt:
    print(json.dumps({"interrupted": True}), flush=True)
    sys.exit(130)
print(json.dumps({"finished": True}), flush=True)
"""


def crash_config() -> dict[str, Any]:
    return load_config(
        "quick",
        grains={"n": 60},
        drum={"radius": 0.025, "rpm": [RPM]},
        solver={"max_checks": 40, "dt": 1.0e-3},
        protocol={"n_frames": 100, "frames_per_part": 20, "frames_per_row_group": 5,
                  "transient_turns": 1.0, "settle_min_s": 0.05, "settle_max_s": 0.3,
                  "checkpoint_s": 1e-3},
    )


def tables(out: Path) -> dict[str, pl.DataFrame]:
    out_tables = {}
    for name in ("grains", "stats"):
        files = sorted(run_dir(out, name, 24, 0).glob("part-*.parquet"),
                       key=lambda p: int(p.stem.split("-")[1]))
        out_tables[name] = pl.concat([pl.read_parquet(p) for p in files])
    return out_tables


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, pl.DataFrame]:
    out = tmp_path_factory.mktemp("reference")
    run_one(crash_config(), out, RPM, 0, seed=SEED)
    return tables(out)


def start_child(out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, json.dumps(crash_config()), str(out), str(SEED)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def wait_for(child: subprocess.Popen[str], phase: str, frames: int) -> dict[str, Any]:
    """Reads progress reports until one is in `phase` with at least `frames` frames."""
    assert child.stdout is not None
    for line in child.stdout:
        report = json.loads(line)
        if report.get("phase") == phase and report.get("frames", 0) >= frames:
            return dict(report)
        assert "finished" not in report and report.get("phase") != "done", (
            f"the run ended before reaching {phase} with {frames} frames"
        )
    err = child.stderr.read() if child.stderr else ""
    raise AssertionError(f"child ended early: {child.wait()} {err}")


def assert_nothing_complete(out: Path) -> None:
    assert not manifest_path(out, RPM, 0).exists()
    with warnings.catch_warnings(), pytest.raises(
            DatasetError, match=r"no complete runs|no grains files"):
        warnings.simplefilter("ignore")  # the skipped incomplete run is warned about first
        open_dataset(out)
    assert dataset_info(out)["runs_complete"] == 0  # info lists the run as in flight instead
    # Whatever carries a final name is a whole, readable Parquet file (closed parts only).
    for f in out.rglob("*.parquet"):
        assert pq.ParquetFile(f).metadata.num_rows > 0


@pytest.mark.parametrize(("phase", "frames"), [("transient", 0), ("recording", 25)])
def test_sigkill_then_rerun_resumes_to_identical_records(
    tmp_path: Path, reference: dict[str, pl.DataFrame], phase: str, frames: int
) -> None:
    with start_child(tmp_path) as child:
        try:
            report = wait_for(child, phase, frames)
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=60)
    assert child.returncode == -signal.SIGKILL
    assert checkpoint_path(tmp_path, RPM, 0).exists()
    assert_nothing_complete(tmp_path)
    if phase == "recording":
        # Killed after part 0 closed (20 frames): a resume starts at frame >= 20, not 0.
        assert report["frames"] >= 25
        assert (run_dir(tmp_path, "grains", 24, 0) / part_name(0)).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        manifest = run_one(crash_config(), tmp_path, RPM, 0, seed=SEED)
    assert manifest["complete"] is True and manifest["timings"]["sessions"] == 2
    assert not list(tmp_path.rglob("*.tmp"))
    assert not checkpoint_path(tmp_path, RPM, 0).exists()
    got = tables(tmp_path)
    for name, want in reference.items():
        assert got[name].equals(want), name
    assert dataset_info(tmp_path)["complete"] is True


def test_ctrl_c_stops_within_a_second_and_keeps_the_checkpoint(tmp_path: Path) -> None:
    with start_child(tmp_path) as child:
        try:
            wait_for(child, "recording", 25)
            t0 = time.monotonic()
            child.send_signal(signal.SIGINT)
            child.wait(timeout=30)
            elapsed = time.monotonic() - t0
        finally:
            if child.poll() is None:
                child.kill()
        assert child.stdout is not None and child.stderr is not None
        rest, err = child.stdout.read(), child.stderr.read()
    assert child.returncode == 130, err
    assert elapsed < 1.0, elapsed
    assert json.loads(rest.strip().splitlines()[-1]) == {"interrupted": True}
    assert not list(tmp_path.rglob("*.tmp"))  # the open part was removed
    assert checkpoint_path(tmp_path, RPM, 0).exists()
    assert_nothing_complete(tmp_path)
