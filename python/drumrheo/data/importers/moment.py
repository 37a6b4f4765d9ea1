"""The per-grain contact moment S_ab = Σ_c ℓ_a f_b (docs/dataset.md) rebuilt from contact forces,
shared by the importers (`lammps` pair/local dumps, `table` contact lists).

ℓ goes from the grain's centre to the contact point and f is the force on the grain, as
drumrheo's engine records them. Without a contact point, a pair's is put on each grain's surface
along the line of centres (ℓ = r_i ê on i, −r_j ê on j, ê the unit vector from i to j), which is
where the engine puts it for disks in contact.
"""

from __future__ import annotations

import numpy as np


def add_moment(s: np.ndarray, grain: np.ndarray, lx: np.ndarray, ly: np.ndarray,
               fx: np.ndarray, fy: np.ndarray) -> None:
    """s[g] += ℓ ⊗ f for each contact (grain g, branch vector ℓ, force f on g); s is (n, 2, 2).
    Repeated grains accumulate (np.add.at)."""
    for a, la in enumerate((lx, ly)):
        for b, fb in enumerate((fx, fy)):
            np.add.at(s[:, a, b], grain, la * fb)


def add_pair_moment(s: np.ndarray, x: np.ndarray, y: np.ndarray, r: np.ndarray, i: np.ndarray,
                    j: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> None:
    """Add the grain pairs (i, j) (row indices into x, y, r) with f the force on i (−f on j),
    contact points on the line of centres. Pairs at zero distance or with zero force carry
    nothing (a neighbour-list entry that is not a contact)."""
    dx, dy = x[j] - x[i], y[j] - y[i]
    dist = np.hypot(dx, dy)
    live = (dist > 0) & ((fx != 0) | (fy != 0))
    ex, ey = np.where(live, dx / np.where(dist > 0, dist, 1), 0), np.where(
        live, dy / np.where(dist > 0, dist, 1), 0)
    for grain, sign, rad in ((i, 1.0, r[i]), (j, -1.0, r[j])):
        add_moment(s, grain, sign * rad * ex, sign * rad * ey,
                   np.where(live, sign * fx, 0.0), np.where(live, sign * fy, 0.0))
