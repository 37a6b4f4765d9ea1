"""`drumrheo figures RESULTS`: figures 1–6 as PNG (150 dpi), the tables behind them as CSV, and
report.html, from what `drumrheo analyze` wrote."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from drumrheo.report.figures import DPI, FIGURES
from drumrheo.report.html import write_report
from drumrheo.report.results import FIGURES_DIR, load_results


def render_figures(results_dir: str | Path) -> Path:
    """Write figures/*.png (150 dpi), the tables behind them, and report.html; return its path."""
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
    r.profiles.write_csv(out / "profiles_x0.csv")
    r.fields.write_csv(out / "fields.csv")
    return write_report(r, paths)
