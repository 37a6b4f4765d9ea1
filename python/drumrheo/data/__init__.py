"""The dataset, the contract between the engine and the analysis (docs/dataset.md):

- `schemas`: the one table of columns and types, the metadata keys;
- `paths`: the one spelling of the path layout (and of a speed, ``f"{rpm:g}"``);
- `dataset`: `open_dataset`, a checked view of a dataset directory; `info`: `dataset_info`;
- `manifest`: run manifests and atomic writes; `frame`: the analysis frame of fields.parquet;
- `writer`: `write_grains` (any code's arrays in, a checked dataset out) and `RunWriter`;
- `synthetic`: writers of datasets that follow the contract (tests, benchmarks).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drumrheo._lazy import lazy_getattr

if TYPE_CHECKING:
    from drumrheo.data.dataset import Dataset, open_dataset
    from drumrheo.data.info import dataset_info, format_info
    from drumrheo.data.writer import RunWriter, write_grains

# Imported on first use (PEP 562), so that importing one module of the package never runs the
# others: the package itself imports nothing (tests/test_imports.py).
_EXPORTS = {
    "Dataset": "drumrheo.data.dataset",
    "open_dataset": "drumrheo.data.dataset",
    "dataset_info": "drumrheo.data.info",
    "format_info": "drumrheo.data.info",
    "RunWriter": "drumrheo.data.writer",
    "write_grains": "drumrheo.data.writer",
}

__all__ = [
    "Dataset",
    "RunWriter",
    "dataset_info",
    "format_info",
    "open_dataset",
    "write_grains",
]


__getattr__ = lazy_getattr(__name__, _EXPORTS)
