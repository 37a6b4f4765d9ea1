"""Run health: one figure per campaign of the stats table against time, one line per run.

Panels: kinetic energy, engine surface angle, wall torque, wall power, NLGS sweeps per step
(mean and maximum since the previous row), unconverged steps since the previous row, largest
overlap in % of d (docs/dataset.md, ``stats``). A foreign stats table may hold any subset of
these columns: the panels of the missing ones are left out, with one warning naming them
(`Dataset.missing`). A dataset without a stats table has no health figure (and no warning: the
table is optional). Lines are coloured by speed, one per run; dotted and dashed verticals mark
where each run's transient and recording start when the table has a ``phase`` column.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import rpm_label

HEALTH_FILE = "run_health.png"

#: (columns, axis label, factor, log scale): one panel each, in this order.
PANELS: tuple[tuple[tuple[str, ...], str, float, bool], ...] = (
    (("kinetic_energy",), "kinetic energy, J/m", 1.0, True),
    (("surface_angle_deg",), "surface angle (engine), °", 1.0, False),
    (("wall_torque",), "wall torque, N·m/m (CCW +)", 1.0, False),
    (("wall_power",), "wall power Ω × torque, W/m", 1.0, False),
    (("sweeps_mean", "sweeps_max"), "NLGS sweeps per step (— mean, ·· max)", 1.0, False),
    (("unconverged_steps",), "unconverged steps since the last row", 1.0, False),
    (("max_overlap_d",), "largest overlap, % of d", 100.0, False),
)
PHASE_STYLE = {"transient": ":", "recording": "--"}


def _time_axis(have: set[str]) -> tuple[str | None, str]:
    if "t" in have:
        return "t", "simulated time t, s"
    if "step" in have:
        return "step", "step"
    return None, "row of the stats table"


def health_figure(dataset: str | Path | Dataset) -> Figure | None:
    """The run-health figure of a dataset's complete runs, or None without a stats table."""
    ds = open_dataset(dataset)
    have = set(ds.columns("stats"))
    if not have:
        return None
    wanted = [c for cols, *_ in PANELS for c in cols]
    lacking = ds.missing("stats", wanted, "their run-health panels are left out")
    panels = [p for p in PANELS if any(c in have for c in p[0])]
    time_col, time_label = _time_axis(have)
    read = [c for c in (time_col, "phase") if c is not None and c in have]
    lf = ds.stats
    assert lf is not None
    stats = lf.select("rpm", "run", *read, *(c for c in wanted if c in have)).collect()
    speeds = sorted(set(stats["rpm"].to_list()))
    cmap = plt.get_cmap("viridis")

    def colour(rpm: float) -> Any:
        return cmap(0.15 + 0.7 * speeds.index(rpm) / max(1, len(speeds) - 1))

    rows = max(1, math.ceil(len(panels) / 2))
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.6 * rows + 0.8), sharex=True,
                             squeeze=False)
    flat = list(axes.ravel())
    for (rpm, _), g in stats.group_by(["rpm", "run"], maintain_order=True):
        if time_col:
            g = g.sort(time_col, maintain_order=True)
        x = g[time_col].to_numpy() if time_col else np.arange(g.height)
        c = colour(float(rpm))
        for ax, (cols, _, factor, _) in zip(flat, panels, strict=False):
            for col, style in zip(cols, ("-", ":"), strict=False):
                if col in have:
                    ax.plot(x, g[col].cast(pl.Float64).to_numpy() * factor, style, lw=0.9,
                            color=c, alpha=0.8)
            if "phase" in g.columns:
                phases = g["phase"].to_list()
                for k in range(1, len(phases)):
                    if phases[k] != phases[k - 1] and phases[k] in PHASE_STYLE:
                        ax.axvline(x[k], color=c, lw=0.7, alpha=0.5,
                                   ls=PHASE_STYLE[phases[k]])
    for ax, (cols, label, factor, log) in zip(flat, panels, strict=False):
        ax.set_ylabel(label, fontsize=8)
        values = stats.select(pl.col(c) for c in cols if c in have).to_numpy() * factor
        if log and (values > 0).any():
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    for ax in flat[len(panels):]:
        ax.set_visible(False)
    for j in range(2):  # the lowest panel of each column carries the time axis
        shown = [ax for ax in axes[:, j] if ax.get_visible()]
        if shown:
            shown[-1].set_xlabel(time_label)
            shown[-1].xaxis.set_tick_params(labelbottom=True)
    runs = stats.group_by("rpm").agg(pl.col("run").n_unique()).sort("rpm")
    handles = [plt.Line2D([], [], color=colour(r),
                          label=f"{rpm_label(r)} rpm ({n} run{'s' if n != 1 else ''})")
               for r, n in runs.iter_rows()]
    fig.legend(handles=handles, loc="upper right", fontsize=8, ncol=min(4, len(handles)))
    phase_note = ("; verticals: start of transient (dotted), of recording (dashed)"
                  if "phase" in have else "")
    n_runs = len(stats.unique(["rpm", "run"]))
    left_out = f"\nnot in the stats table: {', '.join(lacking)}" if lacking else ""
    fig.suptitle(f"Run health — stats of {n_runs} complete run{'s' if n_runs != 1 else ''}, "
                 f"one line per run{phase_note}{left_out}", fontsize=10, x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def write_health(dataset: str | Path | Dataset, out_dir: str | Path, dpi: int = 150
                 ) -> Path | None:
    """``OUT/run_health.png``, or None when the dataset has no stats table."""
    fig = health_figure(dataset)
    if fig is None:
        return None
    path = Path(out_dir) / HEALTH_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
