"""`drumrheo export DIR --xyz`: one extended-XYZ trajectory per run, for OVITO (or ASE).

One frame per block, written by ASE's extxyz writer, read back by ``ase.io.read(path,
index=":")`` and by OVITO's XYZ reader. Per frame the comment line holds
``Lattice`` = the drum's bounding box (2R × 2R in the plane, the largest grain diameter out of
it), ``Origin`` = its corner (−R, −R, −r_max), ``pbc="F F F"``, ``Time`` (s; the frame index
when the grains table has no ``t``) and ``frame``. Per grain (SI, lab frame):

- ``species`` ``X`` (ASE's dummy element: a grain is not an atom), ``pos`` (z = 0);
- ``radius`` (m, OVITO's particle radius), ``velo`` (m/s, z = 0, OVITO's velocity),
  ``omega`` (rad/s, when recorded), ``grain`` (id, when recorded);
- ``grain_stress``: the grain's mean contact stress S / (π r²) (N/m², tension positive, 9
  components row-major, z row and column zero; not ``stress``, which ASE reads as the frame's
  stress) and ``pressure`` p = −(S_xx + S_yy) / (2 π r²)
  (`drumrheo.data.snapshots`). The stress rather than S (N) itself because the writer's fixed
  8 decimals would keep only about four digits of the small moments.

Frames are read and appended one at a time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import run_label
from drumrheo.data.snapshots import (
    Snapshot,
    grain_pressure,
    grain_stress,
    iter_snapshots,
    select_runs,
    view_columns,
)
from drumrheo.report.views import require, views_dir

XYZ_NAME = "grains.extxyz"


def stress_tensor(snap: Snapshot) -> np.ndarray:
    """S / (π r²) as N × 9, row-major 3 × 3 with zero z row and column."""
    s = np.zeros((len(snap), 9))
    for k, name in ((0, "sxx"), (1, "sxy"), (3, "syx"), (4, "syy")):
        s[:, k] = grain_stress(snap[name], snap["radius"])
    return s


def frame_atoms(ase: Any, snap: Snapshot, drum_radius: float, r_max: float) -> Any:
    """The ase.Atoms of one frame."""
    n = len(snap)
    zeros = np.zeros(n)
    atoms = ase.Atoms(symbols=["X"] * n,
                      positions=np.column_stack([snap["x"], snap["y"], zeros]),
                      cell=np.diag([2 * drum_radius, 2 * drum_radius, 2 * r_max]), pbc=False)
    atoms.new_array("radius", np.asarray(snap["radius"], dtype=float))
    atoms.new_array("velo", np.column_stack([snap["vx"], snap["vy"], zeros]))
    for name in ("omega", "grain"):
        if name in snap.columns:
            atoms.new_array(name, np.asarray(snap[name], dtype=float if name == "omega"
                                             else np.int64))
    atoms.new_array("grain_stress", stress_tensor(snap))
    atoms.new_array("pressure", grain_pressure(snap["sxx"], snap["syy"], snap["radius"]))
    atoms.info["Time"] = float(snap.t)
    atoms.info["frame"] = int(snap.frame)
    atoms.info["Origin"] = np.array([-drum_radius, -drum_radius, -r_max])
    return atoms


def export_xyz(dataset: str | Path | Dataset, out: str | Path | None = None, *,
               rpm: float | None = None, run: int | None = None) -> list[Path]:
    """Write ``OUT/rpm=<rpm>/run=<run>/grains.extxyz`` for every selected complete run (all by
    default; ``OUT`` defaults to ``DIR/views``); return the paths."""
    ase = require("ase", "drumrheo export --xyz")
    ase_io = require("ase.io", "drumrheo export --xyz")
    ds = open_dataset(dataset)
    runs = select_runs(ds, rpm, run)
    base = views_dir(ds.root, out)
    cols = view_columns(ds, "extended XYZ written without them (Time = frame index without t)")
    written = []
    for r, k in runs:
        drum_radius = float(ds.metadata(r, k)["drum_radius"])
        target = base / run_label(r, k)
        target.mkdir(parents=True, exist_ok=True)
        path = target / XYZ_NAME
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w") as fh:
            for snap in iter_snapshots(ds, r, k, cols):
                r_max = float(np.max(snap["radius"])) if len(snap) else 0.0
                ase_io.write(fh, frame_atoms(ase, snap, drum_radius, r_max), format="extxyz")
        tmp.replace(path)
        written.append(path)
    return written
