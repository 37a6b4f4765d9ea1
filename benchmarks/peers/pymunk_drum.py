"""The drum in pymunk (Chipmunk2D): rigid disks, an impulse solver, the drum a kinematic body.

Chipmunk combines a pair's coefficients by product, so each disk has friction √μ and elasticity
√e_n, and the drum's segments μ_wall/√μ and e_n_wall/√e_n: every pair then sees drumrheo's μ,
μ_wall, e_n and e_n_wall. The drum wall is a ring of segments with a radius (rounded ends), their
inner faces on the circle of radius R to within d²/(32R) (0.12 % d at R = 0.084 m), rotating
with Ω. Chipmunk pushes overlaps
apart by a bias velocity beyond ``collision_slop``; the slop is set to 0.1 % d (its default, 0.1,
is in the units of a pixel game), the other settings are its defaults except ``iterations``.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
from drum import GRAVITY, Drum


class PymunkDrum:
    name = "pymunk"

    def __init__(self, drum: Drum, x: np.ndarray, y: np.ndarray, r: np.ndarray, *,
                 dt: float, iterations: int, v: np.ndarray | None = None):
        """``v``: optional (vx, vy, ω) of each disk, shape (n, 3)."""
        self.dt = dt
        self.iterations = iterations
        space = pymunk.Space(threaded=False)
        space.gravity = (0.0, -GRAVITY)
        space.iterations = iterations
        space.collision_slop = 1.0e-3 * drum.mean_diameter
        f_grain, e_grain = math.sqrt(drum.mu), math.sqrt(drum.e_n)
        self.bodies: list[pymunk.Body] = []
        for k, (xi, yi, ri) in enumerate(zip(x, y, r, strict=True)):
            mass = drum.density * math.pi * ri * ri
            body = pymunk.Body(mass, pymunk.moment_for_circle(mass, 0.0, ri))
            body.position = (float(xi), float(yi))
            if v is not None:
                body.velocity = (float(v[k][0]), float(v[k][1]))
                body.angular_velocity = float(v[k][2])
            shape = pymunk.Circle(body, float(ri))
            shape.friction, shape.elasticity = f_grain, e_grain
            space.add(body, shape)
            self.bodies.append(body)
        self.radii = np.asarray(r, dtype=float)
        wall = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        thick = drum.mean_diameter
        # chords of d/2; each face touches the circle at mid-chord
        m = math.ceil(2.0 * math.pi * drum.radius / (0.5 * drum.mean_diameter))
        rv = (drum.radius + thick) / math.cos(math.pi / m)
        pts = [(rv * math.cos(2 * math.pi * k / m), rv * math.sin(2 * math.pi * k / m))
               for k in range(m)]
        space.add(wall)
        for k in range(m):
            seg = pymunk.Segment(wall, pts[k], pts[(k + 1) % m], thick)
            seg.friction = drum.mu_wall / f_grain
            seg.elasticity = drum.e_n_wall / e_grain
            space.add(seg)
        wall.angular_velocity = drum.omega
        self.space = space
        self.threads = 1

    def advance(self, steps: int) -> None:
        step, dt = self.space.step, self.dt
        for _ in range(steps):
            step(dt)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos = np.array([b.position for b in self.bodies])
        return pos[:, 0].copy(), pos[:, 1].copy(), self.radii

    def settings(self) -> str:
        return (f"dt {self.dt:g} s, {self.iterations} iterations, slop "
                f"{self.space.collision_slop:.2g} m")
