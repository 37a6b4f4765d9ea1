"""`drumrheo figures RESULTS`: figures 1–8 as PNG (150 dpi), the tables behind them as CSV, the
run-health figure from the dataset's stats table, figure 9 (scale independence) when the results
have the kernel coarse-graining (`drumrheo analyze --cg`), and report.html, from what
`drumrheo analyze` wrote."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from drumrheo.report.figures import DPI, FIGURES
from drumrheo.report.health import write_health
from drumrheo.report.html import write_report
from drumrheo.report.results import FIGURES_DIR, PROFILES_CG_FILE, load_results


def render_figures(results_dir: str | Path, dataset: str | Path | None = None) -> Path:
    """Write figures/*.png (150 dpi), the tables behind them, the run-health figure of
    ``dataset`` (default: the dataset the results were computed from, when it is still there)
    and report.html; return its path."""
    r = load_results(results_dir)
    out = r.root / FIGURES_DIR
    out.mkdir(exist_ok=True)
    paths = []
    for name, fn in FIGURES:
        fig = fn(r)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        paths.append(path)
    scale = None
    if (r.root / PROFILES_CG_FILE).exists():  # `drumrheo analyze --cg`
        import polars as pl

        from drumrheo.report.scale_figure import figure_9

        profiles_cg = pl.read_parquet(r.root / PROFILES_CG_FILE)
        fig = figure_9(r, profiles_cg)
        scale = out / "fig9_scale_independence.png"
        fig.savefig(scale, dpi=DPI)
        plt.close(fig)
        profiles_cg.write_csv(out / "profiles_cg_x0.csv")
    r.profiles.write_csv(out / "profiles_x0.csv")
    r.fields.write_csv(out / "fields.csv")
    source = dataset if dataset is not None else r.meta.get("source")
    if dataset is None and not (source is not None and Path(source).is_dir()) and (
            r.root.parent / "grains").is_dir():
        source = r.root.parent  # DIR/results of a dataset analysed from another directory
    health = None
    if source is not None and Path(source).is_dir():
        health = write_health(source, out, dpi=DPI)
    else:
        warnings.warn(f"{r.root}: dataset {source} not found: report without the run-health "
                      "figure (drumrheo figures RESULTS --dataset DIR)", stacklevel=2)
    return write_report(r, paths, health, scale)
