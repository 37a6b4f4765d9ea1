"""Tests of the rheology on the fields: the x = 0 profiles (`profiles`), the μ(I), ν(I) fits
with bootstrap confidence intervals over runs (`fits`), the transient test against the
Eulerian and Lagrangian deformation (`transient`) and the nonlocal test, Kamrin–Koval granular
fluidity in the creep layer (`fluidity`: not `nonlocal`, a Python keyword)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from drumrheo._lazy import lazy_getattr

if TYPE_CHECKING:
    from drumrheo.rheology.fits import N_BOOT, jop_mu, rheology_fits

# Imported on first use (PEP 562), so that importing one module of the package never runs the
# others: the package itself imports nothing (tests/test_imports.py).
_EXPORTS = {
    "N_BOOT": "drumrheo.rheology.fits",
    "jop_mu": "drumrheo.rheology.fits",
    "rheology_fits": "drumrheo.rheology.fits",
}

__all__ = [
    "N_BOOT",
    "jop_mu",
    "rheology_fits",
]


__getattr__ = lazy_getattr(__name__, _EXPORTS)
