"""`Simulation`: one drum driven step by step from Python (tests, notebooks, custom protocols).

A thin wrapper over the native `World`: arrays come back as numpy, errors as the classes of
``drumrheo.errors``, and `advance` releases the GIL and stops on Ctrl-C within a second.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from drumrheo.config import ConfigSource, load_config


class Simulation:
    """A packed drum at rest, built from a preset, TOML file or dict and a seed."""

    def __init__(self, config: ConfigSource = "quick", *, seed: int = 1, **overrides: Any):
        self.config = load_config(config, **overrides)
        from drumrheo import _core

        self._world = _core.World.from_config(json.dumps(self.config), int(seed))

    @classmethod
    def restore(cls, state: bytes, config: dict[str, Any] | None = None) -> Simulation:
        """A simulation continuing bit-identically from `save()`'s bytes."""
        from drumrheo import _core

        sim = cls.__new__(cls)
        sim.config = config if config is not None else {}
        sim._world = _core.World.restore(state, json.dumps(config) if config else None)
        return sim

    def save(self) -> bytes:
        """Full state: positions, velocities, warm-start impulses, step, time, RNG."""
        return bytes(self._world.save())

    def settle(self) -> dict[str, Any]:
        """Settles under gravity with the drum at rest (docs/physics.md §1, first stage)."""
        steps, time, ke, settled = self._world.settle()
        return {"steps": steps, "time": time, "mean_kinetic_energy": ke, "settled": settled}

    def set_rpm(self, rpm: float) -> None:
        self._world.set_rpm(float(rpm))

    def advance(self, steps: int) -> None:
        self._world.advance(int(steps))

    @property
    def step(self) -> int:
        return int(self._world.step)

    @property
    def time(self) -> float:
        return float(self._world.time)

    @property
    def n_grains(self) -> int:
        return int(self._world.n_grains)

    @property
    def stats(self) -> dict[str, Any]:
        """Statistics of the last step (contacts, sweeps, criteria, energy, wall torque…)."""
        return dict(self._world.stats())

    def surface_angle_deg(self) -> float:
        return float(self._world.surface_angle_deg())

    def grains(self) -> dict[str, np.ndarray]:
        """Per-grain arrays by grain id: radius, x, y, vx, vy, omega, sxx…syy, n_contacts."""
        return dict(self._world.grains())

    def contacts(self) -> dict[str, np.ndarray]:
        """Active contacts of the last step: i, j (-1 drum), cx, cy, nx, ny, gap, rn, rt, status."""
        return dict(self._world.contacts())

    @property
    def positions(self) -> np.ndarray:
        g = self.grains()
        return np.column_stack([g["x"], g["y"]])

    @property
    def velocities(self) -> np.ndarray:
        g = self.grains()
        return np.column_stack([g["vx"], g["vy"], g["omega"]])

    @property
    def radii(self) -> np.ndarray:
        return self.grains()["radius"]
