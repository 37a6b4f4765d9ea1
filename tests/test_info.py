"""`drumrheo info`: complete, in-flight (from checkpoints), incomplete and missing runs."""

from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path

import pytest

from drumrheo.cli import main
from drumrheo.data import synthetic as sy
from drumrheo.data.checkpoint import MAGIC, progress_of
from drumrheo.data.info import dataset_info, format_info
from drumrheo.data.paths import checkpoint_path, manifest_path


def _checkpoint(path: Path, position: dict) -> None:
    """A checkpoint in the engine's layout (rust/run/src/protocol.rs encode_checkpoint): magic, u64
    LE length + JSON position, u64 LE length + snapshot (empty here), 8 checksum bytes."""
    body = json.dumps(position).encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(MAGIC + struct.pack("<Q", len(body)) + body + struct.pack("<Q", 0)
                     + b"\0" * 8)


# A position as the engine wrote it for a quick-preset run at 24 rpm stopped in its transient
# (values copied from a real checkpoint; that run's manifest said steps = 3950 in the end).
POSITION = {
    "phase": "transient",
    "settle": {"steps": 200, "time": 0.2, "mean_kinetic_energy": 1.6e-08, "settled": True},
    "frames": 0, "part": 0,
    "settling": {"steps": 200}, "transient": {"steps": 733}, "recording": {"steps": 0},
    "timings": {"settling_s": 0.53, "transient_s": 5.67, "recording_s": 0.0, "writing_s": 0.0,
                "checkpoint_s": 0.0, "sessions": 1},
    "pending_stats": [{"t": 0.925}],
    "metadata": json.dumps({"dt": 0.001, "steps_per_frame": 25, "transient_steps": 1250,
                            "n_frames": 100}),
}


@pytest.fixture
def campaign(tmp_path: Path) -> Path:
    """rpm 6: run 0 complete, run 1 in flight, run 2 killed before its first checkpoint (files
    but no manifest), run 3 not started (config.toml asks for 4 runs)."""
    root = sy.write_flowing_drum(tmp_path / "ds", speeds=(6.0,), runs=3, n_frames=1)
    (root / "config.toml").write_text("[drum]\nrpm = [6.0]\n\n[protocol]\nruns = 4\n")
    manifest_path(root, 6.0, 1).unlink()
    manifest_path(root, 6.0, 2).unlink()
    ckpt = checkpoint_path(root, 6.0, 1)
    _checkpoint(ckpt, POSITION)
    then = time.time() - 120
    os.utime(ckpt, (then, then))
    return root


def test_progress_of_a_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "run=0.ckpt"
    _checkpoint(path, POSITION)
    p = progress_of(path)
    # steps: 200 settling + 1250 transient + 100 frames × 25 = 3950, the run's final count
    assert p["phase"] == "transient" and p["step"] == 933 and p["steps_total"] == 3950
    assert p["sim_time_s"] == pytest.approx(0.933)  # t = step · h
    # ETA: the 3017 steps left at the transient's 5.67 s / 733 steps
    assert p["eta_s"] == pytest.approx(3017 * 5.67 / 733, rel=1e-9)
    assert p["wall_s"] == pytest.approx(6.2)


def test_info_lists_every_status(campaign: Path) -> None:
    info = dataset_info(campaign)
    status = {r["run"]: r["status"] for r in info["runs"]}
    assert status == {0: "complete", 1: "in_flight", 2: "incomplete", 3: "missing"}
    s = info["speeds"]["6"]
    assert s["runs_complete"] == [0] and s["runs_in_flight"] == [1]
    assert s["runs_missing"] == [3]
    flight = info["runs"][1]
    assert flight["checkpoint_age_s"] == pytest.approx(120, abs=30)
    text = format_info(info)
    assert "1 complete of 4, 1 in flight" in text
    assert "in flight: 1, incomplete: 2, missing: 3" in text
    assert "rpm=6/run=1: in flight, transient, step 933/3,950 (24 %), t = 0.933 s" in text


def test_info_without_complete_runs_and_json(campaign: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    manifest_path(campaign, 6.0, 0).unlink()
    assert main(["info", str(campaign), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["runs_complete"] == 0 and info["runs_in_flight"] == 1
    assert info["runs"][1]["steps_total"] == 3950
    assert main(["info", str(campaign)]) == 0
    assert "0 complete of 4, 1 in flight" in capsys.readouterr().out


def test_unreadable_checkpoint_is_reported_not_fatal(campaign: Path) -> None:
    checkpoint_path(campaign, 6.0, 1).write_bytes(b"garbage")
    info = dataset_info(campaign)
    assert info["runs"][1]["status"] == "in_flight" and not info["runs"][1]["readable"]
    assert "checkpoint unreadable" in format_info(info)
