"""`drumrheo analyze`: dataset → fields.parquet, profiles.parquet, fits.json, figures, report."""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drumrheo.dataset import Dataset, dataset_info, open_dataset
from drumrheo.fields import grain_scale_fields
from drumrheo.profiles import x0_slice
from drumrheo.rheology import rheology_fits


def _clean(obj: Any) -> Any:
    """JSON-safe: NaN/inf → None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def _progress_fn(progress: bool | Callable[[str], None]) -> Callable[[str], None] | None:
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(f"drumrheo analyze: {msg}", file=sys.stderr, flush=True)
    return None


def analyze(
    dataset: str | Path | Dataset,
    out: str | Path | None = None,
    *,
    cell: float = 1.0,
    strain_rate_convention: str = "study",
    progress: bool | Callable[[str], None] = False,
    n_boot: int = 100,
    figures: bool = True,
) -> Path:
    """Run the whole analysis; return the results directory (default DATASET/results)."""
    say = _progress_fn(progress)
    ds = open_dataset(dataset)
    results = Path(out) if out is not None else ds.root / "results"
    results.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    gsf = grain_scale_fields(ds, cell, strain_rate_convention=strain_rate_convention,
                             progress=say)
    t_fields = time.perf_counter() - t0
    gsf.write(results / "fields.parquet")
    x0_slice(gsf.fields).write_parquet(results / "profiles.parquet")
    if say:
        say("fits")
    fits = rheology_fits(gsf, n_boot=n_boot)
    (results / "fits.json").write_text(json.dumps(_clean(fits), indent=1))
    info = dataset_info(ds.root)
    config = (ds.root / "config.toml").read_text() if (ds.root / "config.toml").exists() else ""
    summary = {
        "dataset": info,
        "config_toml": config,
        "fields": gsf.metadata(),
        "timing_s": {"fields": t_fields, "total": time.perf_counter() - t0},
    }
    (results / "summary.json").write_text(json.dumps(_clean(summary), indent=1))
    if figures:
        from drumrheo.figures import render_figures

        if say:
            say("figures and report")
        render_figures(results)
    return results
