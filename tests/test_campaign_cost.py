"""benchmarks/campaign_cost.py (issue 11, item 4): its plan is the engine's, and its projection
adds the measured costs up as it says."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchmark_script import benchmark_script
from drumrheo.config import load_config, run_seed
from drumrheo.sim.runner import run_one
from tiny_drum import tiny_drum


def test_plan_counts_the_steps_a_run_takes(tmp_path: Path) -> None:
    """The steps the script projects for a run are the steps the engine's protocol takes."""
    cc = benchmark_script("campaign_cost")
    # 40 disks at 60 rpm, dt 1 ms: 1000 steps per turn, 0.3 transient turn, 10 frames
    config = tiny_drum([60.0], runs=1, n_frames=10, transient_turns=0.3)
    manifest = run_one(config, tmp_path / "ds", 60.0, 0, seed=run_seed(7, 60.0, 0))
    plan = cc.run_plan(config, 60.0, manifest["settle"]["steps"])
    assert plan["steps_per_frame"] == manifest["steps_per_frame"] == 100
    assert plan["transient"] == manifest["transient_steps"] == 300
    assert plan["recorded"] == 1000
    assert plan["settling"] + plan["transient"] + plan["recorded"] == manifest["steps"]


def test_quick_preset_projection_adds_up() -> None:
    cc = benchmark_script("campaign_cost")
    lines: list[str] = []
    out = cc.campaign_cost("quick", steps=3, spinup_turns=0.005, workers=(2, 16, 60),
                           say=lines.append)
    config = load_config("quick")
    protocol = config["protocol"]
    runs = int(protocol["runs"])
    assert out["runs"] == runs == 2 and set(out["plans"]) == {"12", "20"}
    settle = out["settle"]
    total_s = 0.0
    longest = 0.0
    for rpm, label in ((12.0, "12"), (20.0, "20")):
        # steps from the config alone: dt 0.25 ms, a frame every 1/n_frames of a turn
        per_turn = round(60.0 / rpm / float(config["solver"]["dt"]))
        plan = out["plans"][label]
        assert plan["recorded"] == per_turn == int(protocol["n_frames"]) * plan["steps_per_frame"]
        assert plan["transient"] == round(float(protocol["transient_turns"]) * per_turn)
        assert plan["settling"] == settle["steps"] > 0
        win = out["windows"][label]
        assert win["steps"] == 3 and win["wall_s_per_step"] > 0
        assert win["spinup_steps"] == round(0.005 * per_turn)
        run_s = settle["wall_s"] + (plan["transient"] + plan["recorded"]) * win["wall_s_per_step"]
        assert out["projection"]["run_core_h"][label] == pytest.approx(run_s / 3600.0)
        total_s += runs * run_s
        longest = max(longest, run_s)
    proj = out["projection"]
    assert proj["core_h"] == pytest.approx(total_s / 3600.0)
    cpu = sum(runs * (settle["cpu_s"] + (p["transient"] + p["recorded"])
                      * out["windows"][label]["cpu_s_per_step"])
              for label, p in out["plans"].items())
    assert out["projection_cpu"]["core_h"] == pytest.approx(cpu / 3600.0)
    for w in (2, 16, 60):
        wall = proj["wall_on_workers"][str(w)]
        assert wall["wall_h"] == pytest.approx(max(longest, total_s / w) / 3600.0)
        assert wall["binds"] == ("longest run" if longest >= total_s / w else "total / workers")
    # 4 runs on 2 workers: two runs each, so the total binds; on 16 the longest run does
    assert proj["wall_on_workers"]["2"]["binds"] == "total / workers"
    assert proj["wall_on_workers"]["16"]["binds"] == "longest run"
    assert math.isfinite(out["machine"]["load_1min"])
    assert any("core-h" in line for line in lines)
