"""The 40-disk drum that the campaign-scale tests run (a few seconds a run): R = 2 cm, dt = 1 ms,
seed 7, a 0.1-turn transient, a settle of at most 0.5 s. At 60 rpm a turn is 1000 steps, whole
steps for 10 frames (docs/physics.md §1 asks for that), and ΩR·dt ≤ 3e-4 m < 0.1 d up to
150 rpm. Tests give the speeds and whatever else of the protocol they need."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from drumrheo.config import load_config


def tiny_drum_sections(rpm: Sequence[float], **protocol: Any) -> dict[str, Any]:
    """The drum as a config dict (what a user writes, before the preset is resolved)."""
    return {
        "preset": "quick",
        "drum": {"radius": 0.02, "rpm": list(rpm)},
        "grains": {"n": 40},
        "solver": {"dt": 1.0e-3},
        "protocol": {"seed": 7, "transient_turns": 0.1, "settle_max_s": 0.5, **protocol},
    }


def tiny_drum(rpm: Sequence[float], **protocol: Any) -> dict[str, Any]:
    """The drum as a resolved config."""
    return load_config(tiny_drum_sections(rpm, **protocol))
