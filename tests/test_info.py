"""`drumrheo info`: complete, in-flight (from checkpoints), incomplete and missing runs."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import pytest

from drumrheo import _core
from drumrheo.cli import main
from drumrheo.config import load_config
from drumrheo.data import synthetic as sy
from drumrheo.data.checkpoint import progress_of
from drumrheo.data.info import dataset_info, format_info
from drumrheo.data.paths import checkpoint_path, manifest_path, run_paths


@pytest.fixture(scope="module")
def stopped(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The checkpoint of a real run stopped 30 steps into its transient, and the last progress
    the engine reported before it stopped (its plan: ``total_steps``)."""
    root = tmp_path_factory.mktemp("stopped")
    config = load_config("quick", grains={"n": 60}, drum={"radius": 0.025, "rpm": [24.0]},
                         solver={"max_checks": 40, "dt": 1e-3},
                         protocol={"n_frames": 20, "transient_turns": 0.1,
                                   "settle_min_s": 0.05, "settle_max_s": 0.3})
    seen: list[dict[str, Any]] = []

    def progress(p: dict[str, Any]) -> str | None:
        seen.append(p)
        starts = [q["step"] for q in seen if q["phase"] == "transient"]
        return "stop" if starts and p["step"] >= starts[0] + 30 else None

    paths = {k: str(v) for k, v in run_paths(root, 24.0, 0).items()}
    result = _core.run_protocol(json.dumps(config), 24.0, 0, 1, label="run", progress=progress,
                                progress_s=0.0, **paths)
    assert result["interrupted"] and result["phase"] == "transient"
    return Path(paths["checkpoint"]), seen[-1]


@pytest.fixture
def campaign(tmp_path: Path, stopped: tuple[Path, dict[str, Any]]) -> Path:
    """rpm 6: run 0 complete, run 1 in flight (a real checkpoint), run 2 killed before its first
    checkpoint (files but no manifest), run 3 not started (config.toml asks for 4 runs)."""
    root = sy.write_flowing_drum(tmp_path / "ds", speeds=(6.0,), runs=3, n_frames=1)
    (root / "config.toml").write_text("[drum]\nrpm = [6.0]\n\n[protocol]\nruns = 4\n")
    manifest_path(root, 6.0, 1).unlink()
    manifest_path(root, 6.0, 2).unlink()
    ckpt = checkpoint_path(root, 6.0, 1)
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(stopped[0], ckpt)
    then = time.time() - 120
    os.utime(ckpt, (then, then))
    return root


def test_progress_of_a_checkpoint(stopped: tuple[Path, dict[str, Any]]) -> None:
    path, last = stopped
    p = progress_of(path)
    # The checkpoint is written where the run stopped, with the plan it reported.
    assert p["readable"] and p["phase"] == "transient" and p["frames"] == 0
    assert p["step"] == last["step"] and p["steps_total"] == last["total_steps"]
    assert p["n_frames"] == 20 and p["sessions"] == 1
    assert p["sim_time_s"] == pytest.approx(p["step"] * 1e-3)  # t = step · h, h = 1 ms
    assert 0 < p["wall_s"] < 60 and p["eta_s"] > 0
    assert p["checkpoint_age_s"] >= 0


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
    step, total = flight["step"], flight["steps_total"]
    assert (f"rpm=6/run=1: in flight, transient, step {step:,}/{total:,} "
            f"({100 * step / total:.0f} %), t = {flight['sim_time_s']:.3g} s") in text


def test_info_without_complete_runs_and_json(campaign: Path, stopped: tuple[Path, dict[str, Any]],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    manifest_path(campaign, 6.0, 0).unlink()
    assert main(["info", str(campaign), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["runs_complete"] == 0 and info["runs_in_flight"] == 1
    assert info["runs"][1]["steps_total"] == stopped[1]["total_steps"]
    assert main(["info", str(campaign)]) == 0
    assert "0 complete of 4, 1 in flight" in capsys.readouterr().out


def test_unreadable_checkpoint_is_reported_not_fatal(campaign: Path) -> None:
    checkpoint_path(campaign, 6.0, 1).write_bytes(b"garbage")
    info = dataset_info(campaign)
    assert info["runs"][1]["status"] == "in_flight" and not info["runs"][1]["readable"]
    assert "checkpoint unreadable" in format_info(info)
