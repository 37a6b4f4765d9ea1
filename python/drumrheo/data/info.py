"""`drumrheo info DIR`: a dataset's speeds, runs, frames, rows and bytes, read from footers."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from drumrheo.data.dataset import open_dataset
from drumrheo.data.paths import rpm_label
from drumrheo.data.schemas import TABLES


def dataset_info(path: str | Path) -> dict[str, Any]:
    """Speeds, runs per speed, frames, rows and bytes on disk per table, completeness."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the info lists incomplete runs explicitly
        ds = open_dataset(path)
    speeds: dict[str, Any] = {}
    for rpm in sorted({rf.rpm for rf in ds._runs.values()}):
        runs = [rf for rf in ds._runs.values() if rf.rpm == rpm]
        complete = sorted(rf.run for rf in runs if (rf.rpm, rf.run) in ds._meta)
        incomplete = sorted(rf.run for rf in runs if (rf.rpm, rf.run) not in ds._meta)
        tables: dict[str, dict[str, int]] = {}
        for table in TABLES:
            files = [p for rf in runs if (rf.rpm, rf.run) in ds._meta
                     for p in rf.files.get(table, [])]
            if not files:
                continue
            rows = sum(pq.ParquetFile(p).metadata.num_rows for p in files)
            tables[table] = {"files": len(files), "rows": rows,
                             "bytes": sum(p.stat().st_size for p in files)}
        frames = sorted({int(ds._meta[(rpm, r)]["n_frames"]) for r in complete})
        speeds[rpm_label(rpm)] = {
            "rpm": rpm,
            "runs_complete": complete,
            "runs_incomplete": incomplete,
            "frames_per_run": frames,
            "tables": tables,
        }
    n_complete = sum(len(s["runs_complete"]) for s in speeds.values())
    n_total = n_complete + sum(len(s["runs_incomplete"]) for s in speeds.values())
    first = ds._meta[ds.complete_runs[0]]
    return {
        "path": str(ds.root),
        "speeds": speeds,
        "runs_complete": n_complete,
        "runs_total": n_total,
        "complete": n_complete == n_total,
        "package_version": first.get("package_version"),
        "drum_radius": first["drum_radius"],
        "mean_diameter": first["mean_diameter"],
        "density": first["density"],
    }


def _bytes(n: int) -> str:
    value = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    raise AssertionError


def format_info(info: dict[str, Any]) -> str:
    """A human-readable summary of :func:`dataset_info`."""
    lines = [
        f"dataset {info['path']}",
        f"  drum radius {info['drum_radius']} m, mean diameter {info['mean_diameter']} m, "
        f"density {info['density']} kg/m^3, written by drumrheo {info['package_version']}",
        f"  runs: {info['runs_complete']} complete of {info['runs_total']}"
        + ("" if info["complete"] else " (INCOMPLETE: the others are skipped by analyze)"),
    ]
    for label, s in info["speeds"].items():
        inc = s["runs_incomplete"]
        lines.append(
            f"  rpm {label}: {len(s['runs_complete'])} complete run(s)"
            + (f", incomplete: {', '.join(map(str, inc))}" if inc else "")
            + f"; frames per run {', '.join(map(str, s['frames_per_run'])) or '-'}"
        )
        for table, t in s["tables"].items():
            lines.append(
                f"    {table:8s} {t['rows']:>12,d} rows  {t['files']:>4d} file(s)  "
                f"{_bytes(t['bytes']):>9s}"
            )
    return "\n".join(lines)
