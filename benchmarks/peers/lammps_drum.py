"""The drum in LAMMPS: soft discs (Hooke with history), the drum a rotating cylinder region.

The contact law and the drum's motion are tests/data/lammps/drum_physics.in, the file the
importer's test run (drum.in) includes too; this module sets its variables and places the disks.

Stiffness: Kn is chosen so that a disk at the bottom of the bed, under the weight of the column
of disks above it (height R: half filled; solid fraction ν of the fill; width d), is pressed in by
1 % d: Kn · 0.01 d = ρ ν g R d, i.e. Kn = 100 ρ ν g R (1.7·10⁵ N/m for the 1000-disk drum,
4.6·10⁵ N/m for the paper drum); flowing grains overlap less on average, impacts more. Kt = 2/7 Kn.
Damping: γ_n gives the normal restitution e_n of the linear spring–dashpot, for a pair of mean
disks (effective mass m/2) and for a disk on the wall (effective mass m):
β = −ln e · ω₀ / √(π² + ln² e), ω₀ = √(Kn / m_eff), γ_n = 2β; γ_t = γ_n / 2 (LAMMPS' default).
Time step: 1/50 of the pair collision time π / √(ω₀² − β²).
One MPI rank, no OpenMP: one thread.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
from drum import GRAVITY, Drum

PHYSICS = Path(__file__).parents[2] / "tests" / "data" / "lammps" / "drum_physics.in"
#: Steps per pair collision time.
STEPS_PER_COLLISION = 50


def fill_fraction(drum: Drum) -> float:
    """Solid fraction of the bed if it filled half the drum: disk area over half the drum's."""
    e_d2 = (drum.d_min**2 + drum.d_min * drum.d_max + drum.d_max**2) / 3.0
    return drum.n * math.pi * e_d2 / 4.0 / (0.5 * math.pi * drum.radius**2)


def stiffness(drum: Drum, overlap_d: float = 0.01) -> float:
    """Kn (N/m) pressing the bottom disk in by ``overlap_d`` · d under the bed's weight."""
    return drum.density * fill_fraction(drum) * GRAVITY * drum.radius / overlap_d


def damping(kn: float, m_eff: float, e: float) -> tuple[float, float]:
    """γ_n (1/s) giving restitution ``e``, and the collision time (s)."""
    w0 = math.sqrt(kn / m_eff)
    ln_e = math.log(e)
    beta = -ln_e * w0 / math.sqrt(math.pi**2 + ln_e**2)
    return 2.0 * beta, math.pi / math.sqrt(w0**2 - beta**2)


class LammpsDrum:
    name = "LAMMPS"

    def __init__(self, drum: Drum, x: np.ndarray, y: np.ndarray, r: np.ndarray,
                 v: np.ndarray | None = None):
        """``v``: optional (vx, vy, ω) of each disk, shape (n, 3)."""
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        from lammps import lammps

        m = drum.mean_mass
        self.kn = stiffness(drum)
        gn, t_col = damping(self.kn, 0.5 * m, drum.e_n)
        gn_wall, _ = damping(self.kn, m, drum.e_n_wall)
        self.dt = t_col / STEPS_PER_COLLISION
        self.radii = np.asarray(r, dtype=float)
        half = 1.05 * drum.radius
        lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        with tempfile.TemporaryDirectory() as tmp:
            data = Path(tmp) / "drum.data"
            rows = "\n".join(f"{k + 1} 1 {2 * ri:.17g} {drum.density:.17g} {xi:.17g} {yi:.17g} 0"
                             for k, (xi, yi, ri) in enumerate(zip(x, y, r, strict=True)))
            data.write_text(f"peers drum\n\n{len(r)} atoms\n1 atom types\n"
                            f"{-half} {half} xlo xhi\n{-half} {half} ylo yhi\n"
                            f"-0.002 0.002 zlo zhi\n\nAtoms # sphere\n\n{rows}\n"
                            + ("" if v is None else "\nVelocities\n\n" + "\n".join(
                                f"{k + 1} {a:.17g} {b:.17g} 0 0 0 {w:.17g}"
                                for k, (a, b, w) in enumerate(v)) + "\n"))
            for cmd in ("units si", "dimension 2", "atom_style sphere", "boundary f f p",
                        "newton off", "comm_modify vel yes", "atom_modify map array",
                        f"read_data {data}"):
                lmp.command(cmd)
        # read_data's density gives a sphere's mass; the discs' is ρπr² per unit thickness
        lmp.command(f"set group all density/disc {drum.density}")
        variables = {"kn": self.kn, "gn": gn, "gn_wall": gn_wall, "mu": drum.mu,
                     "mu_wall": drum.mu_wall, "R": drum.radius, "rpm": drum.rpm, "tstart": 0.0,
                     "zlo": -0.002, "zhi": 0.002}
        for name, value in variables.items():
            lmp.command(f"variable {name} equal {value:.17g}")
        lmp.command(f"timestep {self.dt:.17g}")
        lmp.command(f"neighbor {0.25 * drum.mean_diameter:.17g} bin")
        lmp.command("neigh_modify delay 0 every 1 check yes")
        lmp.command(f"include {PHYSICS}")
        self.lmp = lmp
        self.gn, self.gn_wall, self.t_col = gn, gn_wall, t_col
        self._ran = False
        self.threads = 1

    def advance(self, steps: int) -> None:
        # setup (neighbour lists, forces) once; later runs continue from where the last stopped
        self.lmp.command(f"run {steps} pre {'no' if self._ran else 'yes'} post no")
        self._ran = True

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.lmp.get_natoms()
        ids = np.asarray(self.lmp.numpy.extract_atom("id"))[:n]
        pos = np.asarray(self.lmp.numpy.extract_atom("x"))[:n]
        order = np.argsort(ids)
        return pos[order, 0].copy(), pos[order, 1].copy(), self.radii

    def settings(self) -> str:
        return (f"Kn {self.kn:.3g} N/m, γn {self.gn:.3g} / wall {self.gn_wall:.3g} 1/s, "
                f"collision time {self.t_col * 1e3:.3g} ms, dt {self.dt:.3g} s")
