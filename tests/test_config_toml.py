"""Partial TOML configs merge onto their preset exactly as partial dicts do (issue 12)."""

from __future__ import annotations

from pathlib import Path

import pytest

from drumrheo.cli import main
from drumrheo.config import config_to_toml, load_config
from drumrheo.errors import ConfigError


def test_partial_toml_merges_onto_the_preset_like_a_dict(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('preset = "paper"\n\n[drum]\nrpm = [2.0]\n\n[protocol]\nruns = 3\n')
    from_toml = load_config(path)
    from_dict = load_config({"preset": "paper", "drum": {"rpm": [2.0]}, "protocol": {"runs": 3}})
    assert from_toml == from_dict
    paper = load_config("paper")
    # the rest is the paper preset's (7183 disks, rust/run/src/presets/paper.toml)
    assert from_toml["grains"] == paper["grains"] and from_toml["grains"]["n"] == 7183
    assert from_toml["drum"]["rpm"] == [2.0] and from_toml["protocol"]["runs"] == 3


def test_full_config_toml_round_trips(tmp_path: Path) -> None:
    """The config.toml drumrheo writes (preset = "quick" followed by every section)."""
    quick = load_config("quick", drum={"rpm": [6.0]})
    path = tmp_path / "config.toml"
    path.write_text(config_to_toml(quick))
    assert load_config(path) == quick


@pytest.mark.parametrize(("text", "message"), [
    ("[drum]\nrpm = [2.0]\n",
     r"grains.n: missing .*names no preset: a partial config needs "
     r"preset = 'paper', 'paper-lite' or 'quick'"),
    ('preset = "big"\n[drum]\nrpm = [2.0]\n',
     r"grains.n: missing .*preset = 'big' is not a shipped preset "
     r"\(allowed 'paper', 'paper-lite' or 'quick'\)"),
    ("[drum\n", r"TOML parse error at line 1"),
])
def test_partial_toml_errors_name_the_preset(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as err:
        load_config(path)
    assert "\n" not in str(err.value)


def test_partial_toml_out_of_range_names_the_field(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "c.toml"
    path.write_text('preset = "quick"\n[solver]\ndt = -1.0\n')
    assert main(["simulate", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "drumrheo: error: solver.dt = -1: allowed > 0" and "\n" not in err


def test_activation_is_a_named_choice(tmp_path: Path) -> None:
    """solver.activation (docs/physics.md §2.4): the default, the alternatives, and one line
    naming the field and the allowed values for anything else."""
    assert load_config("paper")["solver"]["activation"] == "predicted_gap"
    path = tmp_path / "c.toml"
    for name in ["gap_term", "closing_gap"]:
        path.write_text(f'preset = "quick"\n[solver]\nactivation = "{name}"\n')
        assert load_config(path)["solver"]["activation"] == name
    for bad, message in [
        ('"gap"', 'solver.activation = "gap": allowed "predicted_gap", "gap_term" or '
                  '"closing_gap"'),
        ("1.0", "solver.activation = 1.0: allowed a string"),
    ]:
        path.write_text(f'preset = "quick"\n[solver]\nactivation = {bad}\n')
        with pytest.raises(ConfigError) as err:
            load_config(path)
        assert str(err.value) == message
