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


def _parse_toml(path: Path) -> dict[str, Any]:
    import tomllib

    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"config: cannot read {path}: {err.strerror}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        # The engine's parser words it in one line with the line, column and excerpt.
        _core().resolve_config_toml(text)
        raise ConfigError(f"config: {path} is not valid TOML") from None


def _onto_preset(source: Mapping[str, Any]) -> tuple[dict[str, Any], str | None]:
    """A partial config merged onto the preset it names (``preset = "paper"``), as a dict."""
    preset = source.get("preset")
    if isinstance(preset, str) and preset in preset_names():
        return _merge(json.loads(_core().preset_json(preset)), source), preset
    return dict(source), None


def _missing_hint(source: Mapping[str, Any], used: str | None, where: str) -> str:
    names = " or ".join(repr(n) for n in preset_names())
    if used is not None:
        return f"{where} merged onto preset {used!r}"
    preset = source.get("preset")
    if preset is not None:
        return f"{where}: preset = {preset!r} is not a shipped preset (allowed {names})"
    return f"{where} names no preset: a partial config needs preset = {names}"


def load_config(source: ConfigSource = "quick", **overrides: Any) -> dict[str, Any]:
    """The resolved, validated configuration as a dict.

    ``source`` is a preset name, a path to a TOML file, or a dict; a TOML file or a dict may be
    partial when ``preset`` names its base (``preset = "paper"`` then ``[drum] rpm = [2.0]``,
    the form of the ``config.toml`` drumrheo writes): both are merged onto the preset the same
    way. ``overrides`` are nested sections merged on top, e.g.
    ``load_config("quick", drum={"rpm": [12.0]})``. A field still missing is a ConfigError that
    names the preset used (or says that none was).
    """
    core = _core()
    if source is None:
        source = "quick"
    used: str | None = None
    given: Mapping[str, Any] = {}
    if isinstance(source, Path) or (isinstance(source, str) and source.endswith(".toml")):
        path = Path(source)
        given = _parse_toml(path)
        base, used = _onto_preset(given)
        where = f"config {path}"
    elif isinstance(source, str):
        base = json.loads(core.preset_json(source))
        where = f"preset {source!r}"
    elif isinstance(source, Mapping):
        given = source
        base, used = _onto_preset(source)
        where = "config"
    else:
        raise ConfigError(
            f"config: expected a preset name, a TOML path or a dict, got {type(source).__name__}"
        )
    merged = _merge(base, overrides)
    _reject_nan(merged, "")
    try:
        return dict(json.loads(core.resolve_config_json(json.dumps(merged))))
    except ConfigError as err:
        if "missing" not in str(err):
            raise
        raise ConfigError(f"{err} ({_missing_hint(given, used, where)})") from None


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
