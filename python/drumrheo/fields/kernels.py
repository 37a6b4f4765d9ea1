"""Coarse-graining kernels (docs/physics.md §4, "Kernel coarse-graining"): Gaussian and Lucy,
their point values and their line integrals along a branch vector, in closed form.

Lengths are in mean diameters d and the kernels in 1/d². Both kernels are isotropic and
normalised over the plane (∫ φ dA = 1); ``w`` is the standard deviation of either kernel along
one axis, so that the two shapes compare at the same width:

- Gaussian: φ = exp(−r²/2w²) / (2πw²), evaluated only within 5w of the point along each axis
  (the stencil of `drumrheo.fields.coarse`): the tail left out is < 1.2·10⁻⁶ of the mass, and
  dropping it keeps the kernel separable, φ = g(x) g(z), so that a grain's weights are one outer
  product;
- Lucy (Lucy 1977, the MercuryCG polynomial): φ = 5/(π c²) (1 + 3ρ)(1 − ρ)³, ρ = r/c < 1, with
  the cutoff c = √(56/5) w ≈ 3.347 w (⟨r²⟩ = 5c²/28 = 2w²).

The contact stress of a contact is carried by its branch vector, the segment A → B (the two
centres, or a grain's centre and its wall contact point): its weight at a field point r is the
mean of the kernel along the segment, ∫₀¹ φ(r − A − s(B − A)) ds. With L = |B − A|, the unit
vector t̂ along it, τ = (r − A)·t̂ and p the distance of r from the segment's line, this is
[F(p, τ) − F(p, τ − L)]/L, F(p, t) = ∫₀ᵗ φ(√(p² + u²)) du, in closed form for both kernels
(:meth:`Kernel.line_primitive`). The pass uses it for Lucy; for the Gaussian it uses Gauss–Legendre
nodes along the segment, at which the kernel is separable (`drumrheo.fields.coarse`; error
< 10⁻¹⁰ of the largest weight, tested against the closed form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from drumrheo.errors import ConfigError

#: The Gaussian is evaluated within this many w of the point, along each axis.
GAUSS_CUT = 5.0
#: Lucy's cutoff in units of its standard deviation w: c² = 56 w²/5.
LUCY_CUT = math.sqrt(56.0 / 5.0)
KINDS = ("gauss", "lucy")


@dataclass(frozen=True)
class Kernel:
    """One kernel: ``kind`` (``"gauss"`` or ``"lucy"``) of width ``w`` (d)."""

    kind: str
    w: float

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"coarse-graining kernel {self.kind!r}: allowed 'gauss' or 'lucy'")
        if not (isinstance(self.w, int | float) and math.isfinite(self.w) and 0 < self.w <= 50):
            raise ConfigError(f"coarse-graining width w = {self.w!r}: allowed a number in "
                              "(0, 50] mean diameters")

    @property
    def label(self) -> str:
        return f"{self.kind}:{self.w:g}"

    @property
    def support(self) -> float:
        """Distance (d, along each axis) beyond which φ is not evaluated: 0 for Lucy, a tail of
        < 1.2·10⁻⁶ of the mass for the Gaussian."""
        return (GAUSS_CUT if self.kind == "gauss" else LUCY_CUT) * self.w

    def value(self, r2: np.ndarray) -> np.ndarray:
        """φ at squared distances ``r2`` (d²), in 1/d²."""
        w, c = self.w, self.support
        if self.kind == "gauss":
            return np.asarray(np.exp(-0.5 * r2 / (w * w)) / (2.0 * math.pi * w * w))
        rho = np.sqrt(np.minimum(r2, c * c)) / c
        return np.asarray(5.0 / (math.pi * c * c) * (1.0 + 3.0 * rho) * (1.0 - rho) ** 3)

    def axis_factor(self, dx: np.ndarray) -> np.ndarray:
        """g(dx) with φ = g(x) g(z) (Gaussian only), 1/d."""
        w = self.w
        return np.asarray(np.exp(-0.5 * dx * dx / (w * w)) / (math.sqrt(2.0 * math.pi) * w))

    def line_primitive(self, p: np.ndarray, t: np.ndarray) -> np.ndarray:
        """F(p, t) = ∫₀ᵗ φ(√(p² + u²)) du (1/d), odd in t; ``p`` ≥ 0."""
        if self.kind == "gauss":
            w = self.w
            amp = 1.0 / (2.0 * math.sqrt(2.0 * math.pi) * w)
            return np.asarray(amp * np.exp(-0.5 * p * p / (w * w))
                              * erf(t / (math.sqrt(2.0) * w)))
        c = self.support
        half = np.sqrt(np.maximum(c * c - p * p, 0.0))  # the chord of the support at distance p
        t = np.clip(t, -half, half)
        # 1 − 6ρ² + 8ρ³ − 3ρ⁴ integrated term by term along u, ρ² = (p² + u²)/c²; the ρ³ term is
        # J₃ = ∫₀ᵗ (p² + u²)^{3/2} du = t(2t² + 5p²)√(p² + t²)/8 + (3p⁴/8) asinh(t/p)
        p2, t2 = p * p, t * t
        with np.errstate(divide="ignore", invalid="ignore"):
            ash = np.where(p > 0, np.arcsinh(t / np.where(p > 0, p, 1.0)), 0.0)
        j3 = t * (2.0 * t2 + 5.0 * p2) * np.sqrt(p2 + t2) / 8.0 + 3.0 * p2 * p2 * ash / 8.0
        poly = (t - 6.0 * (p2 * t + t2 * t / 3.0) / c**2 + 8.0 * j3 / c**3
                - 3.0 * (p2 * p2 * t + 2.0 * p2 * t2 * t / 3.0 + t2 * t2 * t / 5.0) / c**4)
        return np.asarray(5.0 / (math.pi * c * c) * poly)

    def line_mean(self, ax: np.ndarray, az: np.ndarray, bx: np.ndarray, bz: np.ndarray,
                  px: np.ndarray, pz: np.ndarray) -> np.ndarray:
        """∫₀¹ φ(P − A − s(B − A)) ds for segments A → B of length > 0 and field points P
        (broadcast), 1/d²."""
        dx, dz = bx - ax, bz - az
        length = np.sqrt(dx * dx + dz * dz)
        if np.any(length <= 0):
            raise ValueError("line_mean: a segment of zero length (use value())")
        tx, tz = dx / length, dz / length
        rx, rz = px - ax, pz - az
        tau = rx * tx
        tau += rz * tz
        perp = rx * tz
        perp -= rz * tx
        if self.kind == "gauss":  # one exp and two erf per point, computed in place
            s = 1.0 / (math.sqrt(2.0) * self.w)
            perp *= perp
            perp *= -0.5 / (self.w * self.w)
            out = np.exp(perp)
            tau *= s
            hi = erf(tau)
            tau -= length * s
            hi -= erf(tau)
            out *= hi
            out *= 1.0 / (2.0 * math.sqrt(2.0 * math.pi) * self.w)
            out /= length
            return out
        perp = np.abs(perp)
        return np.asarray((self.line_primitive(perp, tau)
                           - self.line_primitive(perp, tau - length)) / length)


def parse_kernel(text: str) -> Kernel:
    """``"gauss:1.0"`` or ``"lucy:2"`` → Kernel; ConfigError naming the allowed form."""
    kind, sep, width = str(text).partition(":")
    try:
        w = float(width) if sep else float("nan")
    except ValueError:
        w = float("nan")
    if kind.strip().lower() not in KINDS or not math.isfinite(w):
        raise ConfigError(f"--cg {text!r}: allowed gauss:W or lucy:W, W the kernel width in "
                          "mean diameters (e.g. gauss:1.0)")
    return Kernel(kind.strip().lower(), w)
