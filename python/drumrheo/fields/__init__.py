"""Grain-scale Eulerian fields (docs/physics.md §4), in data-flow order:

- `sums`: the additive per-(speed, run, cell) sums and what each speed's pass measured (the leaf);
- `reference` / `native`: the two kernels that compute them from the Parquet rows (polars
  expressions; the compiled kernel of rust/fields/src/field_sums);
- `surface`: the free surface that defines the analysis frame;
- `accumulate`: both passes over every speed of a dataset;
- `tensors`: from the sums to the fields on the grid (numpy);
- `lagrangian`: the per-grain pass over consecutive frames (δ_L, D²_min), binned on the same grid;
- `kernels` / `coarse`: kernel coarse-graining on the same grid (Gaussian, Lucy; the contact
  stress along the branch vectors, from the contacts table; `drumrheo analyze --cg`);
- `grain_scale`: the entry point `grain_scale_fields`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drumrheo._lazy import lazy_getattr

if TYPE_CHECKING:
    from drumrheo.fields.grain_scale import GrainScaleFields, grain_scale_fields

# Imported on first use (PEP 562), so that importing one module of the package never runs the
# others: the package itself imports nothing (tests/test_imports.py).
_EXPORTS = {
    "GrainScaleFields": "drumrheo.fields.grain_scale",
    "grain_scale_fields": "drumrheo.fields.grain_scale",
}

__all__ = [
    "GrainScaleFields",
    "grain_scale_fields",
]


__getattr__ = lazy_getattr(__name__, _EXPORTS)
