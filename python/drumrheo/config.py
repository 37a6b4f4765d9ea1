"""Configurations: the shipped presets, TOML files and dicts, validated by the engine.

Validation lives in one place, the Rust `DrumConfig` (errors name the field, its value and the
allowed range); this module only gets text in and a resolved dict out.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from drumrheo.errors import ConfigError

ConfigSource = str | Path | Mapping[str, Any] | None


def _core() -> Any:
    from drumrheo import _core

    return _core


def preset_names() -> list[str]:
    """Names of the shipped presets (``paper``, ``quick``)."""
    return list(_core().preset_names())


def _merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _reject_nan(value: Any, path: str) -> None:
    # JSON has no NaN: say which field holds it instead of failing inside the encoder.
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{path} = {value}: allowed a finite number")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _reject_nan(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list | tuple):
        for v in value:
            _reject_nan(v, path)


def load_config(source: ConfigSource = "quick", **overrides: Any) -> dict[str, Any]:
    """The resolved, validated configuration as a dict.

    ``source`` is a preset name, a path to a TOML file, or a dict (possibly partial when
    ``preset`` names its base). ``overrides`` are nested sections merged on top, e.g.
    ``load_config("quick", drum={"rpm": [12.0]})``.
    """
    core = _core()
    if source is None:
        source = "quick"
    if isinstance(source, Path) or (isinstance(source, str) and source.endswith(".toml")):
        path = Path(source)
        try:
            text = path.read_text()
        except OSError as err:
            raise ConfigError(f"config: cannot read {path}: {err.strerror}") from None
        base = json.loads(core.resolve_config_toml(text))
    elif isinstance(source, str):
        base = json.loads(core.preset_json(source))
    elif isinstance(source, Mapping):
        preset = source.get("preset")
        if isinstance(preset, str) and preset in preset_names():
            base = _merge(json.loads(core.preset_json(preset)), source)
        else:
            base = dict(source)
    else:
        raise ConfigError(
            f"config: expected a preset name, a TOML path or a dict, got {type(source).__name__}"
        )
    merged = _merge(base, overrides)
    _reject_nan(merged, "")
    return dict(json.loads(core.resolve_config_json(json.dumps(merged))))


def config_to_toml(config: Mapping[str, Any]) -> str:
    """The config as TOML text (what ``DIR/config.toml`` holds)."""
    _reject_nan(config, "")
    return str(_core().config_to_toml(json.dumps(dict(config))))


def steps_per_frame(config: Mapping[str, Any], rpm: float) -> int:
    """Whole number of steps between frames at ``rpm`` (ConfigError if not whole)."""
    return int(_core().steps_per_frame(json.dumps(dict(config)), float(rpm)))


def run_seed(base_seed: int, rpm: float, run: int) -> int:
    """Seed of one run, a function of (base seed, rpm, run) only."""
    if base_seed < 0:
        raise ConfigError(f"seed = {base_seed}: allowed an integer >= 0")
    return int(_core().run_seed(int(base_seed), float(rpm), int(run)))
