"""The drum every peer runs, its starting packing, and the measures taken alike for all of them.

The drum is drumrheo's: ``n`` = 7183 is the paper preset (R = 0.225 m, its solver), ``n`` = 1000
the LMGC90 reference setup (R = 0.225 · √(1000/7183) = 0.08395 m, dt 1 ms, Quad 10⁻⁴, ≤ 200
sweeps: read from the reference dataset when it is there, docs/validation.md), any other ``n``
the paper preset in a drum scaled the same way. Grains (diameters uniform in [3.0, 3.6] mm,
ρ = 2700 kg/m³, mass ρπr² and I = mr²/2 per unit thickness), restitution 0.46 grain–grain and
grain–wall, friction 0.4 / 0.95, gravity 9.81 m/s² along −y and the counter-clockwise rotation
are the same for all. Every peer starts from the same packing: drumrheo's, settled at rest, so
the disks' sizes and places are identical and the drum is switched on at t = 0 for all.

Measured the same way for all, from end-of-step positions and radii of sampled frames:
overlaps δ = r_i + r_j − |x_i − x_j| of every overlapping pair (`drumrheo.report.comparison.
pair_overlaps`, the function `drumrheo validate` uses for LMGC90), in % of the mean diameter;
and the bed-centroid surface angle atan2(c_x, −c_y) of each frame (`centroid_angle_deg`, the
first estimate of `drumrheo.fields.surface`, the only one that needs no recorded dataset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drumrheo.config import load_config
from drumrheo.report.comparison import centroid_angle_deg, pair_overlaps

PAPER_N = 7183
REFERENCE_N = 1000
GRAVITY = 9.81


@dataclass(frozen=True)
class Drum:
    """What every peer is given: geometry, grains, contact law, rotation and drumrheo's step."""

    n: int
    radius: float
    rpm: float
    density: float
    d_min: float
    d_max: float
    e_n: float
    e_n_wall: float
    mu: float
    mu_wall: float
    dt: float

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self.rpm / 60.0

    @property
    def mean_diameter(self) -> float:
        return 0.5 * (self.d_min + self.d_max)

    @property
    def mean_mass(self) -> float:
        """ρπ E[r²] with diameters uniform in [d_min, d_max] (kg per m of thickness)."""
        e_d2 = (self.d_min**2 + self.d_min * self.d_max + self.d_max**2) / 3.0
        return self.density * math.pi * e_d2 / 4.0


def drumrheo_config(n: int, rpm: float, reference: Path | None = None,
                    base: str | Path = "paper") -> tuple[dict[str, Any], str]:
    """drumrheo's config of the ``n``-disk drum at ``rpm`` and where its settings come from.

    ``base`` (a preset name or a TOML file) replaces the paper preset for any ``n`` but the
    reference's: e.g. the paper drum with another solver setting."""
    if n == REFERENCE_N:
        from drumrheo.validation import DEFAULT_REFERENCE, reference_config

        ref = DEFAULT_REFERENCE if reference is None else reference
        if ref.is_dir():
            from drumrheo.data.dataset import open_dataset

            config, _ = reference_config(open_dataset(ref))
            config = load_config(config, drum={"rpm": [rpm]}, solver={"threads": 1})
            return config, f"the LMGC90 reference's settings ({ref})"
    radius = 0.225 * math.sqrt(n / PAPER_N)
    config = load_config(base, grains={"n": n}, drum={"radius": radius, "rpm": [rpm]},
                         solver={"threads": 1})
    where = "the paper preset" if base == "paper" else f"the paper drum of {base}"
    return config, where + ("" if n == PAPER_N else f", R scaled to {radius:.5f} m")


def drum_of(config: dict[str, Any]) -> Drum:
    g, c, s = config["grains"], config["contact"], config["solver"]
    return Drum(n=int(g["n"]), radius=float(config["drum"]["radius"]),
                rpm=float(config["drum"]["rpm"][0]), density=float(g["density"]),
                d_min=float(g["d_min"]), d_max=float(g["d_max"]), e_n=float(c["e_n"]),
                e_n_wall=float(c["e_n_wall"]), mu=float(c["mu"]), mu_wall=float(c["mu_wall"]),
                dt=float(s["dt"]))


def overlap_stats(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]], d: float
                  ) -> dict[str, float]:
    """Mean / 99th percentile / largest overlap of every overlapping pair of every frame, % d."""
    deltas = [pair_overlaps(x, y, r) for x, y, r in frames]
    all_d = np.concatenate(deltas) if deltas else np.zeros(0)
    if all_d.size == 0:
        return {"overlap_mean_pct": 0.0, "overlap_p99_pct": 0.0, "overlap_max_pct": 0.0,
                "overlapping_pairs_per_grain": 0.0}
    pct = 100.0 / d
    n_rows = sum(len(x) for x, _, _ in frames)
    return {"overlap_mean_pct": float(all_d.mean()) * pct,
            "overlap_p99_pct": float(np.percentile(all_d, 99)) * pct,
            "overlap_max_pct": float(all_d.max()) * pct,
            "overlapping_pairs_per_grain": all_d.size / n_rows}


def surface_stats(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Bed-centroid surface angle: mean and rms over the frames, degrees."""
    angles = np.array([centroid_angle_deg(x, y, r) for x, y, r in frames])
    return {"surface_angle_deg": float(angles.mean()), "surface_angle_rms_deg": float(angles.std())}
