"""`drumrheo analyze`: the orchestration of the analysis, dataset → fields → rheology → report.

Writes fields.parquet, profiles.parquet, fits.json, summary.json (`drumrheo.report.results`),
then figures and report.html. Reads Parquet only: it never needs the engine.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.info import dataset_info
from drumrheo.data.paths import config_path, results_path
from drumrheo.errors import ConfigError
from drumrheo.fields.grain_scale import GrainScaleFields, grain_scale_fields
from drumrheo.fields.kernels import Kernel, parse_kernel
from drumrheo.report.results import (
    FIELDS_CG_FILE,
    FIELDS_FILE,
    FITS_FILE,
    PROFILES_CG_FILE,
    PROFILES_FILE,
    SUMMARY_FILE,
    write_json,
)
from drumrheo.rheology.fits import N_BOOT, rheology_fits
from drumrheo.rheology.profiles import x0_slice
from drumrheo.rheology.transient import transient_test

#: Bootstrap resamples at most: each refits every speed, so a million is hours already.
MAX_BOOT = 100_000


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
    n_boot: int = N_BOOT,
    figures: bool = True,
    lagrangian: bool = True,
    speeds: Sequence[float] | None = None,
    cg: str | Kernel | None = None,
) -> Path:
    """Run the whole analysis; return the results directory (default DATASET/results).

    ``n_boot`` bootstrap resamples of the runs give the fits' confidence intervals; ``speeds``
    restricts the analysis to these speeds of the dataset (default: all);
    ``lagrangian=False`` skips the Lagrangian pass (its columns are then NaN). ``cg``
    (``"gauss:W"``, ``"lucy:W"`` or a Kernel) adds the kernel coarse-graining: fields_cg.parquet,
    the scale-independence study (profiles_cg.parquet, fits.json ``coarse_graining``); it needs
    the contacts table.
    """
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or not 0 <= n_boot <= MAX_BOOT:
        raise ConfigError(f"n_boot = {n_boot!r}: allowed an integer from 0 to {MAX_BOOT}")
    kernel = cg if isinstance(cg, Kernel) or cg is None else parse_kernel(cg)
    say = _progress_fn(progress)
    ds = open_dataset(dataset)
    if kernel is not None:
        from drumrheo.fields.coarse import require_contacts

        require_contacts(ds, speeds)  # before the long passes
    results = Path(out) if out is not None else results_path(ds.root)
    results.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    gsf = grain_scale_fields(ds, cell, strain_rate_convention=strain_rate_convention,
                             progress=say, lagrangian=lagrangian, speeds=speeds)
    t_fields = time.perf_counter() - t0
    gsf.write(results / FIELDS_FILE)
    x0_slice(gsf.fields).write_parquet(results / PROFILES_FILE)
    if say:
        say("fits")
    fits = rheology_fits(gsf, n_boot=n_boot)
    for key, entry in transient_test(gsf.fields, fits).items():
        fits.setdefault(key, {})["transient"] = entry
    if say:
        for key, entry in fits.items():
            note = (entry.get("nonlocal") or {}).get("note")
            if note:
                say(f"rpm={key}: nonlocal fit: {note}")
    cg_meta = None
    if kernel is not None:
        from drumrheo.rheology.scale import scale_study

        t_cg = time.perf_counter()
        table, prof, scale, cg_meta = scale_study(ds, gsf, kernel, progress=say)
        _write_cg(results / FIELDS_CG_FILE, table, gsf, kernel, cg_meta)
        prof.write_parquet(results / PROFILES_CG_FILE)
        for key, entry in scale.items():
            fits.setdefault(key, {})["coarse_graining"] = entry
        cg_meta["study_seconds"] = time.perf_counter() - t_cg
    write_json(results / FITS_FILE, fits)
    config = config_path(ds.root)
    summary = {
        "dataset": dataset_info(ds.root, footers=ds.footers),
        "config_toml": config.read_text() if config.exists() else "",
        "fields": gsf.metadata(),
        "timing_s": {"fields": t_fields, "total": time.perf_counter() - t0},
        "lagrangian": gsf.lagrangian,
        "coarse_graining": cg_meta,
    }
    write_json(results / SUMMARY_FILE, summary)
    if figures:
        from drumrheo.report.render import render_figures  # matplotlib only when drawing

        if say:
            say("figures and report")
        render_figures(results)
    return results


def _write_cg(path: Path, table: pl.DataFrame, gsf: GrainScaleFields, kernel: Kernel,
              meta: dict[str, Any]) -> None:
    """fields_cg.parquet: the columns of fields.parquet's Eulerian part, with the metadata of
    fields.parquet plus the kernel (docs/dataset.md)."""
    import json

    import pyarrow.parquet as pq

    from drumrheo.data.schemas import METADATA_KEY

    arrow = table.to_arrow()
    md = {**gsf.metadata(), "schema": "drumrheo.fields_cg/1", "kernel": kernel.kind,
          "width_d": kernel.w, "support_d": kernel.support, "nu_binning": "kernel",
          "lagrangian": None, "passes": {k: v for k, v in meta.items() if k != "seconds"}}
    schema_md = dict(arrow.schema.metadata or {})
    schema_md[METADATA_KEY.encode()] = json.dumps(md).encode()
    pq.write_table(arrow.replace_schema_metadata(schema_md), path)
