"""`drumrheo info DIR`: a dataset's runs — complete, in flight, missing — and its tables' sizes.

Complete runs (manifest ``"complete": true``) are checked as `open_dataset` checks them and
counted from their Parquet footers. A run with a checkpoint is *in flight* (running now, or
stopped and resumable): its phase, simulated time, frames, wall time and an ETA at the run's own
rate come from the checkpoint's position record (`drumrheo.data.checkpoint`, as of the last
checkpoint). A run that config.toml asks for (``drum.rpm`` × ``protocol.runs``) but that has
neither a manifest nor a checkpoint is *missing*; one with files but neither is *incomplete*
(killed before its first checkpoint; rerunning starts it again).
"""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path
from typing import Any

from drumrheo.data.checkpoint import progress_of
from drumrheo.data.dataset import _scan_layout, open_dataset
from drumrheo.data.footers import Footers
from drumrheo.data.paths import (
    CHECKPOINTS_DIR,
    RPM_DIR,
    checkpoint_path,
    config_path,
    rpm_label,
    run_label,
)
from drumrheo.data.schemas import TABLES
from drumrheo.errors import DatasetError


def _planned(root: Path) -> set[tuple[float, int]]:
    """The runs config.toml asks for (none without a readable config.toml)."""
    try:
        cfg = tomllib.loads(config_path(root).read_text())
        speeds = [float(r) for r in cfg["drum"]["rpm"]]
        runs = int(cfg["protocol"]["runs"])
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
        return set()
    return {(rpm, k) for rpm in speeds for k in range(runs)}


def _checkpointed(root: Path) -> set[tuple[float, int]]:
    base = root / CHECKPOINTS_DIR
    out: set[tuple[float, int]] = set()
    if not base.is_dir():
        return out
    for rpm_dir in base.iterdir():
        m = RPM_DIR.match(rpm_dir.name)
        if not (m and rpm_dir.is_dir()):
            continue
        try:
            rpm = float(m.group(1))
        except ValueError:
            continue
        for p in rpm_dir.glob("run=*.ckpt"):
            stem = p.name[len("run="):-len(".ckpt")]
            if stem.lstrip("-").isdigit():
                out.add((rpm, int(stem)))
    return out


def dataset_info(path: str | Path, *, footers: Footers | None = None) -> dict[str, Any]:
    """Speeds, runs per speed and per status, frames, rows and bytes on disk per table.

    ``runs`` lists every run with its ``status`` (complete, in_flight, incomplete, missing); in
    flight ones carry the checkpoint's ``phase, step, steps_total, sim_time_s, frames, n_frames,
    wall_s, eta_s, checkpoint_at, checkpoint_age_s``. ``footers`` (an open `Dataset`'s) saves
    reading again the footers it has read.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset directory")
    layout = _scan_layout(root)
    ckpts = _checkpointed(root)
    keys = sorted(set(layout) | ckpts | _planned(root))
    if not keys:
        raise DatasetError(f"{root}: no runs (no grains, runs or checkpoints directory, and no "
                           "config.toml naming any)")
    meta: dict[tuple[float, int], dict[str, Any]] = {}
    footers = footers if footers is not None else Footers()
    if any(rf.complete and rf.files.get("grains") for rf in layout.values()):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the info lists the other runs explicitly
            ds = open_dataset(root, footers=footers)
        meta = ds._meta
    runs: list[dict[str, Any]] = []
    for key in keys:
        rec: dict[str, Any] = {"rpm": key[0], "run": key[1], "label": run_label(*key)}
        if key in meta:
            rec["status"] = "complete"
            rec["n_frames"] = int(meta[key]["n_frames"])
            branch = _branched_from(layout[key].manifest or {})
            if branch is not None:
                rec["branched_from"] = branch
        elif key in ckpts:
            rec["status"] = "in_flight"
            rec.update(progress_of(checkpoint_path(root, *key)))
        elif key in layout:
            rec["status"] = "incomplete"
        else:
            rec["status"] = "missing"
        runs.append(rec)
    speeds: dict[str, Any] = {}
    for rpm in sorted({k[0] for k in keys}):
        mine = [r for r in runs if r["rpm"] == rpm]
        tables: dict[str, dict[str, int]] = {}
        for table in TABLES:
            files = [p for r in mine if r["status"] == "complete"
                     for p in layout[(rpm, r["run"])].files.get(table, [])]
            if files:
                tables[table] = {"files": len(files),
                                 "rows": sum(footers.num_rows(p) for p in files),
                                 "bytes": sum(p.stat().st_size for p in files)}
        by = {s: [r["run"] for r in mine if r["status"] == s]
              for s in ("complete", "in_flight", "incomplete", "missing")}
        speeds[rpm_label(rpm)] = {
            "rpm": rpm,
            "runs_complete": by["complete"],
            "runs_in_flight": by["in_flight"],
            "runs_incomplete": by["incomplete"] + by["in_flight"],
            "runs_missing": by["missing"],
            "frames_per_run": sorted({r["n_frames"] for r in mine if r["status"] == "complete"}),
            "tables": tables,
        }
    n_complete = sum(r["status"] == "complete" for r in runs)
    first = meta[min(meta)] if meta else {}
    return {
        "path": str(root),
        "speeds": speeds,
        "runs": runs,
        "runs_complete": n_complete,
        "runs_in_flight": sum(r["status"] == "in_flight" for r in runs),
        "runs_total": len(runs),
        "complete": n_complete == len(runs),
        "package_version": first.get("package_version"),
        "drum_radius": first.get("drum_radius"),
        "mean_diameter": first.get("mean_diameter"),
        "density": first.get("density"),
    }


def _bytes(n: int) -> str:
    value = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    raise AssertionError


def _duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def _in_flight_line(r: dict[str, Any]) -> str:
    if not r.get("readable"):
        return f"    {r['label']}: in flight, checkpoint unreadable ({r.get('checkpoint')})"
    step, total = r.get("step"), r.get("steps_total")
    pct = f" ({100 * step / total:.0f} %)" if step is not None and total else ""
    t = r.get("sim_time_s")
    return (f"    {r['label']}: in flight, {r.get('phase')}, step {step:,}/{total or 0:,}{pct}, "
            f"t = {t if t is None else f'{t:.3g}'} s, frames {r.get('frames')}/"
            f"{r.get('n_frames')}, wall {_duration(r.get('wall_s'))}, ETA "
            f"{_duration(r.get('eta_s'))}; last checkpoint {r.get('checkpoint_at')} "
            f"({_duration(r.get('checkpoint_age_s'))} ago)")


def _branched_from(manifest: dict[str, Any]) -> dict[str, Any] | None:
    """A branched run's source (docs/dataset.md, "branch") and the solver settings the branch
    changed, ``{key: [source's, run's]}``, from its manifest (as the layout scan read it)."""
    source = manifest.get("branched_from")
    if not isinstance(source, dict):
        return None
    before = source.get("solver") or {}
    after = (manifest.get("config") or {}).get("solver") or {}
    changed = {k: [before.get(k), after.get(k)] for k in sorted(set(before) | set(after))
               if before.get(k) != after.get(k) and k != "threads"}
    return {"checkpoint": source.get("checkpoint"), "step": source.get("step"),
            "changed": changed}


def _branch_line(r: dict[str, Any]) -> str:
    b = r["branched_from"]
    changes = ", ".join(f"{k} {old} -> {new}" for k, (old, new) in b["changed"].items())
    return (f"    run {r['run']} branched at step {b['step']} from {b['checkpoint']}"
            + (f" ({changes})" if changes else ""))


def format_info(info: dict[str, Any]) -> str:
    """A human-readable summary of :func:`dataset_info`."""
    lines = [f"dataset {info['path']}"]
    if info.get("drum_radius") is not None:
        lines.append(
            f"  drum radius {info['drum_radius']} m, mean diameter {info['mean_diameter']} m, "
            f"density {info['density']} kg/m^3, written by {info['package_version']}")
    flight = info.get("runs_in_flight", 0)
    lines.append(
        f"  runs: {info['runs_complete']} complete of {info['runs_total']}"
        + (f", {flight} in flight" if flight else "")
        + ("" if info["complete"] else " (INCOMPLETE: the others are skipped by analyze)"))
    runs = info.get("runs", [])
    for label, s in info["speeds"].items():
        flying = s.get("runs_in_flight", [])
        groups = (("in flight", flying),
                  ("incomplete", [r for r in s["runs_incomplete"] if r not in flying]),
                  ("missing", s.get("runs_missing", [])))
        extra = [f"{name}: {', '.join(map(str, group))}" for name, group in groups if group]
        lines.append(f"  rpm {label}: {len(s['runs_complete'])} complete run(s)"
                     + "".join(f", {e}" for e in extra)
                     + f"; frames per run {', '.join(map(str, s['frames_per_run'])) or '-'}")
        for table, t in s["tables"].items():
            lines.append(f"    {table:8s} {t['rows']:>12,d} rows  {t['files']:>4d} file(s)  "
                         f"{_bytes(t['bytes']):>9s}")
        lines += [_in_flight_line(r) for r in runs
                  if r["rpm"] == s["rpm"] and r["status"] == "in_flight"]
        lines += [_branch_line(r) for r in runs if r["rpm"] == s["rpm"] and "branched_from" in r]
    return "\n".join(lines)
