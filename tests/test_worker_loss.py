"""Cluster faults at campaign scale (issue 13, item 1), on a real `dask scheduler` and two
`dask worker` processes on 127.0.0.1 (tests/test_campaign.py's `real_cluster`).

* A worker (its nanny first, so that nothing restarts it) is SIGKILLed while its run records:
  the campaign completes on the survivor, the killed run resumes from its checkpoint (the step
  it resumed at is the checkpoint's, not 0) and every table is identical to an undisturbed
  campaign's.
* The scheduler is SIGKILLed mid-campaign: `drumrheo simulate` exits 1 with one line saying so,
  and the same command against a new cluster completes the campaign with nothing lost.

Four runs (30 and 60 rpm, two each) of the 40-disk drum recording 100 frames in parts of 10,
a checkpoint at every part close: a few seconds each, so a kill lands mid-recording.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from drumrheo.config import config_to_toml, load_config
from drumrheo.data.checkpoint import progress_of
from drumrheo.data.paths import checkpoint_path, manifest_path, run_dir, run_label
from drumrheo.sim.ensemble import simulate
from test_campaign import real_cluster

# ~2 min on a quiet 2-core machine (three clusters started); in the default suite, which is
# what CI runs, because the issue asks for this fault to be covered there
pytestmark = pytest.mark.timeout(600)

SPEEDS = (30.0, 60.0)
RUNS = (0, 1)


def loss_config() -> dict[str, Any]:
    return load_config(
        "quick",
        grains={"n": 40},
        drum={"radius": 0.02, "rpm": list(SPEEDS)},
        solver={"dt": 1.0e-3},
        protocol={"runs": len(RUNS), "seed": 7, "n_frames": 100, "transient_turns": 0.1,
                  "settle_max_s": 0.5, "frames_per_part": 10, "frames_per_row_group": 5},
    )


def tables(root: Path, table: str, rpm: float, run: int) -> pl.DataFrame:
    files = sorted(run_dir(root, table, rpm, run).glob("part-*.parquet"),
                   key=lambda p: int(p.stem.split("-")[1]))
    return pl.concat([pl.read_parquet(f, hive_partitioning=False) for f in files])


def assert_same_data(a: Path, b: Path) -> None:
    for rpm in SPEEDS:
        for run in RUNS:
            for table in ("grains", "stats"):
                left, right = tables(a, table, rpm, run), tables(b, table, rpm, run)
                assert left.equals(right), f"{table} {run_label(rpm, run)} differ"


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("undisturbed")
    with real_cluster(root) as info:
        summary = simulate(loss_config(), root / "ds", scheduler=info["address"],
                           progress=False)
    assert summary.ok, summary.describe()
    return root / "ds"


def recording_run(marks: Path) -> Any:
    """run_one that notes its pid and the checkpoint it starts from; defined in a function so
    that it is pickled by value and runs unchanged on the workers."""

    def run(config: dict[str, Any], out: Path, rpm: float, run: int, **kw: Any) -> Any:
        import os
        from pathlib import Path

        from drumrheo.data.checkpoint import progress_of
        from drumrheo.data.paths import checkpoint_path
        from drumrheo.sim.runner import run_one

        (Path(marks) / f"{rpm:g}-{run}.pid").write_text(str(os.getpid()))
        ckpt = checkpoint_path(out, rpm, run)
        start = progress_of(ckpt) if ckpt.exists() else None
        manifest = dict(run_one(config, out, rpm, run, **kw))
        manifest["resumed_from"] = (None if start is None else
                                    {"step": start["step"], "frames": start["frames"]})
        manifest["ran_in"] = os.getpid()
        return manifest

    return run


def recording_with_a_checkpoint(out: Path, marks: Path, frames: int) -> tuple[float, int, int]:
    """(rpm, run, pid) of a run that is recording past `frames` frames and not complete."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        for mark in marks.glob("*.pid"):
            rpm_text, run_text = mark.stem.split("-")
            rpm, run = float(rpm_text), int(run_text)
            ckpt = checkpoint_path(out, rpm, run)
            if manifest_path(out, rpm, run).exists() or not ckpt.exists():
                continue
            where = progress_of(ckpt)
            if where.get("phase") == "recording" and where.get("frames", 0) >= frames:
                return rpm, run, int(mark.read_text())
        time.sleep(0.02)
    raise AssertionError("no run reached the recording with a checkpoint in time")


def kill_worker(pid: int) -> None:
    """SIGKILL a worker and, first, its nanny (which would start a new worker otherwise)."""
    import psutil

    worker = psutil.Process(pid)
    nanny = worker.parent()
    if nanny is not None and "worker" in " ".join(nanny.cmdline()):
        nanny.kill()
        nanny.wait(timeout=30)
    worker.kill()
    worker.wait(timeout=30)


def test_a_killed_worker_and_its_run_resumes_on_the_survivor(tmp_path: Path,
                                                             undisturbed: Path) -> None:
    out, marks = tmp_path / "ds", tmp_path / "marks"
    marks.mkdir()
    with real_cluster(tmp_path) as info:
        from distributed import Client

        with Client(info["address"], timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            pids = set(client.run(os.getpid).values())
        result: dict[str, Any] = {}

        def campaign() -> None:
            try:
                result["summary"] = simulate(loss_config(), out, scheduler=info["address"],
                                             progress=False, run_fn=recording_run(marks))
            except BaseException as err:  # reported by the assertions below
                result["error"] = err

        thread = threading.Thread(target=campaign)
        thread.start()
        try:
            rpm, run, victim = recording_with_a_checkpoint(out, marks, frames=20)
            assert victim in pids
            kill_worker(victim)
            killed_at = progress_of(checkpoint_path(out, rpm, run))  # nothing writes it now
        finally:
            thread.join(timeout=300)
        assert not thread.is_alive() and "error" not in result, result
        with Client(info["address"], timeout=30) as client:
            survivors = set(client.run(os.getpid).values())
    summary = result["summary"]
    assert summary.ok, summary.describe()
    assert survivors == pids - {victim}
    by_key = {(r.rpm, r.run): r for r in summary.results}
    killed = by_key[(rpm, run)]
    assert killed.status == "done" and killed.manifest is not None
    assert killed.manifest["ran_in"] in survivors
    assert killed.manifest["timings"]["sessions"] == 2
    # resumed where the checkpoint was, in the recording, not from step 0
    assert killed.manifest["resumed_from"] == {"step": killed_at["step"],
                                               "frames": killed_at["frames"]}
    assert killed_at["frames"] >= 20 and killed_at["step"] > 0
    assert_same_data(undisturbed, out)


def test_a_killed_scheduler_is_one_line_and_a_new_one_resumes(tmp_path: Path,
                                                              undisturbed: Path) -> None:
    import psutil

    config = tmp_path / "loss.toml"
    config.write_text(config_to_toml(loss_config()))
    out = tmp_path / "ds"
    first = tmp_path / "first"
    first.mkdir()
    with real_cluster(first) as info:
        args = [sys.executable, "-m", "drumrheo", "simulate", "--config", str(config),
                "--out", str(out), "--no-progress"]
        proc = subprocess.Popen([*args, "--scheduler", info["address"]],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 120
            while not list(out.glob("checkpoints/*/*.ckpt")):
                assert proc.poll() is None and time.monotonic() < deadline, proc.poll()
                time.sleep(0.02)
            (scheduler,) = [p for p in psutil.Process().children()
                            if p.cmdline()[1:4] == ["-m", "dask", "scheduler"]]
            scheduler.send_signal(signal.SIGKILL)
            stdout, stderr = proc.communicate(timeout=180)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    # the old workers are gone with their cluster: nothing writes into `out` any more
    assert proc.returncode == 1, stdout + stderr
    line = stderr.strip()
    assert "\n" not in line, line
    assert line.startswith(f"drumrheo: error: scheduler {info['address']}: lost during the "
                           "campaign ("), line
    assert line.endswith("rerun against a running scheduler to resume"), line
    second = tmp_path / "second"
    second.mkdir()
    with real_cluster(second) as info2:
        again = subprocess.run([*args, "--scheduler", info2["address"]], capture_output=True,
                               text=True, timeout=300)
    assert again.returncode == 0, again.stdout + again.stderr
    for rpm in SPEEDS:
        for run in RUNS:
            manifest = json.loads(manifest_path(out, rpm, run).read_text())
            assert manifest["complete"] is True
    assert_same_data(undisturbed, out)
