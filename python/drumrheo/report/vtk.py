"""`drumrheo export DIR --vtk`: one ParaView time series per run, a ``.pvd`` index of one
``.vtu`` file per frame.

Each frame is an unstructured grid of N points and N vertex cells (one per grain), written by
meshio (binary, zlib-compressed; meshio writes no ``.vtp``, and ParaView reads a ``.pvd`` of
``.vtu`` files the same way). Point data, SI units, lab frame (docs/dataset.md):

- ``radius`` (m), ``velocity`` (m/s, 3 components, z = 0), ``omega`` (rad/s, when recorded),
  ``grain`` (id, when recorded);
- ``S``: the contact moment (N) as a 9-component tensor, row-major
  (S_xx, S_xy, 0, S_yx, S_yy, 0, 0, 0, 0), which ParaView shows as a tensor;
- ``pressure``: p = −(S_xx + S_yy) / (2 π r²), N/m², positive in compression
  (`drumrheo.data.snapshots`, where the normalisation is explained).

The ``.pvd`` lists the frames with ``timestep`` = the frame's time ``t`` (s), or the frame index
when the grains table has no ``t``. Frames are read and written one at a time.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import run_label
from drumrheo.data.snapshots import (
    Snapshot,
    grain_pressure,
    iter_snapshots,
    select_runs,
    view_columns,
)
from drumrheo.report.views import require, views_dir

PVD_NAME = "grains.pvd"


def frame_name(frame: int) -> str:
    return f"frame-{int(frame):05d}.vtu"


def moment_tensor(snap: Snapshot) -> np.ndarray:
    """S as N × 9, row-major 3 × 3 with zero z row and column."""
    s = np.zeros((len(snap), 9))
    s[:, 0], s[:, 1] = snap["sxx"], snap["sxy"]
    s[:, 3], s[:, 4] = snap["syx"], snap["syy"]
    return s


def point_data(snap: Snapshot) -> dict[str, np.ndarray]:
    """The per-grain arrays of one frame, as written to VTK."""
    n = len(snap)
    velocity = np.column_stack([snap["vx"], snap["vy"], np.zeros(n)])
    data = {"radius": snap["radius"], "velocity": velocity, "S": moment_tensor(snap),
            "pressure": grain_pressure(snap["sxx"], snap["syy"], snap["radius"])}
    for name in ("omega", "grain"):
        if name in snap.columns:
            data[name] = snap[name]
    return data


def write_pvd(path: Path, entries: list[tuple[float, str]]) -> Path:
    """A ParaView collection: one DataSet per (time, file name relative to ``path``)."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, name in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=name)
    ET.indent(root)
    tmp = path.with_name(path.name + ".tmp")
    ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
    return path


def _write_frame(meshio: Any, path: Path, snap: Snapshot) -> None:
    n = len(snap)
    points = np.column_stack([snap["x"], snap["y"], np.zeros(n)])
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    meshio.write(path, meshio.Mesh(points, cells, point_data=point_data(snap)),
                 file_format="vtu")


def export_vtk(dataset: str | Path | Dataset, out: str | Path | None = None, *,
               rpm: float | None = None, run: int | None = None) -> list[Path]:
    """Write ``OUT/rpm=<rpm>/run=<run>/grains.pvd`` and its ``frame-<k>.vtu`` files for every
    selected complete run (all by default; ``OUT`` defaults to ``DIR/views``); return the
    ``.pvd`` paths."""
    meshio = require("meshio", "drumrheo export --vtk")
    ds = open_dataset(dataset)
    runs = select_runs(ds, rpm, run)
    base = views_dir(ds.root, out)
    cols = view_columns(ds, "VTK files written without them (timestep = frame index without t)")
    written = []
    for r, k in runs:
        target = base / run_label(r, k)
        target.mkdir(parents=True, exist_ok=True)
        entries = []
        for snap in iter_snapshots(ds, r, k, cols):
            name = frame_name(snap.frame)
            _write_frame(meshio, target / name, snap)
            entries.append((snap.t, name))
        written.append(write_pvd(target / PVD_NAME, entries))
    return written
