"""Campaign identity (drumrheo.sim.identity): which resolved configs share a dataset directory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drumrheo.config import load_config
from drumrheo.errors import DatasetError
from drumrheo.sim.identity import campaign_identity, grow, identity_difference
from drumrheo.sim.runner import prepare_output, run_one


def test_identity_drops_growable_and_ignored_fields_only() -> None:
    config = load_config("quick")
    ident = campaign_identity(config)
    assert "rpm" not in ident["drum"] and "runs" not in ident["protocol"]
    assert "threads" not in ident["solver"] and "checkpoint_s" not in ident["protocol"]
    assert "preset" not in ident
    assert ident["protocol"]["seed"] == config["protocol"]["seed"]
    assert ident["grains"] == config["grains"]
    assert config["drum"]["rpm"] and "checkpoint_s" in config["protocol"]  # a copy


def test_differences_name_the_first_field() -> None:
    config = load_config("quick")
    assert identity_difference(config, config) is None
    other = load_config("quick", protocol={"seed": config["protocol"]["seed"] + 1})
    assert (identity_difference(config, other) or "").startswith("protocol.seed = ")
    # checkpoint interval and threads do not change the records (rust/run/src/protocol/tests.rs)
    same = load_config("quick", protocol={"checkpoint_s": 7.0}, solver={"threads": 2},
                       drum={"rpm": [3.0]}, preset=None)
    assert identity_difference(config, same) is None


def test_grow_is_the_union_of_speeds_and_the_larger_run_count() -> None:
    a = load_config("quick", drum={"rpm": [12.0, 24.0]}, protocol={"runs": 2})
    b = load_config("quick", drum={"rpm": [6.0, 12.0]}, protocol={"runs": 5})
    g = grow(a, b)
    assert g["drum"]["rpm"] == [12.0, 24.0, 6.0] and g["protocol"]["runs"] == 5
    assert grow(b, a)["protocol"]["runs"] == 5


def test_prepare_output_accepts_another_checkpoint_interval(tmp_path: Path) -> None:
    config = load_config("quick")
    prepare_output(tmp_path, config)
    prepare_output(tmp_path, load_config(config, protocol={"checkpoint_s": 123.0}))
    with pytest.raises(DatasetError, match=r"another campaign.*grains\.n"):
        prepare_output(tmp_path, load_config(config, grains={"n": config["grains"]["n"] + 1}))


def test_the_engine_defines_the_identity() -> None:
    """One definition: drumrheo.sim.identity asks the engine (rust/run/src/config/mod.rs)."""
    from drumrheo import _core

    config = load_config("quick")
    assert campaign_identity(config) == json.loads(_core.campaign_identity(json.dumps(config)))


def test_checkpoints_follow_the_same_identity(tmp_path: Path) -> None:
    """A stopped run resumes in a campaign that grew or changed only ignored fields, and is
    refused by one that changed the identity (the engine's checkpoint check)."""
    config = load_config("quick", grains={"n": 60}, drum={"radius": 0.025, "rpm": [24.0]},
                         solver={"max_checks": 40},
                         protocol={"n_frames": 20, "frames_per_part": 8, "transient_turns": 0.1,
                                   "settle_min_s": 0.05, "settle_max_s": 0.3})
    stopped = run_one(config, tmp_path, 24.0, 0, seed=3, progress=lambda r: "stop")
    assert stopped["interrupted"] is True
    other = load_config(config, contact={"mu": config["contact"]["mu"] / 2})
    assert identity_difference(config, other) is not None
    with pytest.raises(DatasetError, match="belongs to another config or seed"):
        run_one(other, tmp_path, 24.0, 0, seed=3)
    grown = load_config(config, drum={"rpm": [24.0, 12.0]}, protocol={"runs": 3,
                                                                      "checkpoint_s": 9.0},
                        solver={"threads": 2}, preset=None)
    assert identity_difference(config, grown) is None
    assert run_one(grown, tmp_path, 24.0, 0, seed=3)["complete"] is True
