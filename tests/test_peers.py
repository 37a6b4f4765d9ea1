"""benchmarks/peers (issue 11, item 3): the measures shared by every peer, and the peers' contact
laws giving drumrheo's restitution. The peers themselves need the ``bench`` extra; their tests
are slow and skip without it."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

PEERS = Path(__file__).parents[1] / "benchmarks" / "peers"
sys.path.insert(0, str(PEERS))

import drum  # noqa: E402


def test_overlaps_and_angle_of_known_frames() -> None:
    d = 0.003
    r = np.full(4, 0.5 * d)
    # two pairs: one pressed in by 1 % d, one by 3 % d; the pairs apart by 10 d
    x = np.array([0.0, d * 0.99, 10 * d, 10 * d + d * 0.97])
    y = np.zeros(4)
    stats = drum.overlap_stats([(x, y, r)], d)
    assert stats["overlap_mean_pct"] == pytest.approx(2.0)
    assert stats["overlap_max_pct"] == pytest.approx(3.0)
    assert stats["overlap_p99_pct"] == pytest.approx(1.0 + 0.99 * 2.0)  # numpy's linear rule
    assert stats["overlapping_pairs_per_grain"] == pytest.approx(0.5)
    # a bed lifted to the right of the drum centre (x > 0, y < 0): the angle atan2(cx, −cy)
    bed = drum.surface_stats([(np.array([1.0]), np.array([-1.0]), np.ones(1))])
    assert bed["surface_angle_deg"] == pytest.approx(45.0)


def test_peers_drum_is_the_reference_drum() -> None:
    config, _ = drum.drumrheo_config(1000, 6.0)
    d = drum.drum_of(config)
    assert d.radius == pytest.approx(0.225 * math.sqrt(1000 / 7183), rel=1e-4)
    assert (d.n, d.rpm, d.mu, d.mu_wall, d.e_n, d.d_min, d.d_max) == (
        1000, 6.0, 0.4, 0.95, 0.46, 3.0e-3, 3.6e-3)
    assert drum.drum_of(drum.drumrheo_config(7183, 6.0)[0]).radius == 0.225


def _head_on(peer: str, wall: bool) -> float:
    """Rebound over approach speed of a disk hitting another (or the resting drum) head on."""
    d = drum.drum_of(drum.drumrheo_config(1000, 6.0)[0])
    r = 0.5 * d.mean_diameter
    v = 0.1
    if wall:
        x = np.array([d.radius - r - 1e-4])
    else:
        x = np.array([-r - 1e-4, r + 1e-4])
    y, radii = np.zeros(len(x)), np.full(len(x), r)
    resting = dataclasses.replace(d, rpm=0.0)
    if peer == "lammps":
        from lammps_drum import LammpsDrum

        p = LammpsDrum(resting, x, y, radii)
        p.lmp.command("unfix gravity")
        p.lmp.command(f"velocity all set {v} 0 0 units box")
        if not wall:
            p.lmp.command(f"set atom 2 vx {-v}")
        steps = round(3 * p.t_col / p.dt)
        p.advance(steps)
        vx = np.asarray(p.lmp.numpy.extract_atom("v"))[:len(x), 0]
        ids = np.asarray(p.lmp.numpy.extract_atom("id"))[:len(x)]
        return float(-vx[np.argsort(ids)][0] / v)
    from pymunk_drum import PymunkDrum

    q = PymunkDrum(resting, x, y, radii, dt=resting.dt, iterations=20)
    q.space.gravity = (0.0, 0.0)
    q.bodies[0].velocity = (v, 0.0)
    if not wall:
        q.bodies[1].velocity = (-v, 0.0)
    q.advance(10)
    return float(-q.bodies[0].velocity[0] / v)


@pytest.mark.slow
@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
def test_lammps_restitution_is_drumrheos(wall: bool) -> None:
    """γn from `lammps_drum.damping` gives e_n = 0.46 within 3 % (the linear spring–dashpot's
    e = exp(−βπ/√(ω₀² − β²)); the rest is the step, 1/50 of the collision)."""
    pytest.importorskip("lammps")
    if (Path(sys.prefix) / "lib").as_posix() not in os.environ.get("LD_LIBRARY_PATH", ""):
        pytest.skip("LAMMPS' library needs the venv's lib on LD_LIBRARY_PATH")
    assert _head_on("lammps", wall) == pytest.approx(0.46, rel=0.03)


@pytest.mark.slow
@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
def test_pymunk_restitution_is_drumrheos(wall: bool) -> None:
    """Chipmunk multiplies the two shapes' elasticities: √e·√e for a pair, e_w/√e·√e on the
    wall — both e_n = 0.46 (Newton's law on the approach speed, as drumrheo's)."""
    pytest.importorskip("pymunk")
    assert _head_on("pymunk", wall) == pytest.approx(0.46, rel=0.03)
