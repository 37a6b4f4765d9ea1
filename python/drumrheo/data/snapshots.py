"""One run's grains, frame by frame: what the views (VTK, extended XYZ, movies) read.

A run's part files are read batch by batch with pyarrow and cut where the ``frame`` column
changes, so at most one batch and one frame are in memory whatever the run's length. Frames are
non-decreasing within a run (docs/dataset.md, "Minimal contract"); a file that breaks this is
refused, naming it.

Per-grain stress: a grain's contact moment S (N, per unit thickness) divided by its own area
π r² is its mean contact stress (N/m² per unit thickness, tension positive), the same
normalisation as the cell stress σᶜ = ⟨Σ S⟩/|cell| of docs/physics.md §4 with the grain's disk as
the cell, so that a cell's σᶜ is the area-weighted mean of its grains' stresses. The grain's
pressure is p = −(S_xx + S_yy) / (2 π r²), positive in compression like the fields' P.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from drumrheo.data.dataset import Dataset
from drumrheo.data.paths import rpm_label, run_label, run_of_part
from drumrheo.errors import ConfigError, DatasetError

#: Columns every view reads (required by the contract), then the optional ones they use.
VIEW_COLUMNS = ("frame", "radius", "x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy")
OPTIONAL_COLUMNS = ("t", "grain", "omega")
#: Rows per batch read from a part file: bounds the memory of a pass over a run.
BATCH_ROWS = 65_536


@dataclass
class Snapshot:
    """One frame of one run: ``frame``, its time ``t`` (s; the frame index when the table has
    no ``t`` column) and the columns as numpy arrays (one value per grain)."""

    frame: int
    t: float
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns["x"])


def grain_stress(s: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """A grain's mean contact stress S / (π r²) (N/m², tension positive); ``s`` of any
    component, broadcast against the radii."""
    r = np.asarray(radius, dtype=float)
    return np.asarray(s, dtype=float) / (math.pi * r * r)


def grain_pressure(sxx: np.ndarray, syy: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Per-grain pressure p = −(S_xx + S_yy) / (2 π r²), N/m², positive in compression."""
    return -0.5 * grain_stress(np.asarray(sxx) + np.asarray(syy), radius)


def drum_frame_speed(snap: Snapshot, omega: float) -> np.ndarray:
    """|w|, w = v − Ω ẑ × x = (v_x + Ω y, v_y − Ω x): the speed in the frame turning with the
    drum (docs/physics.md §4), m/s."""
    return np.hypot(snap["vx"] + omega * snap["y"], snap["vy"] - omega * snap["x"])


def select_runs(ds: Dataset, rpm: float | None = None, run: int | None = None
                ) -> list[tuple[float, int]]:
    """The complete runs a view covers: all of them, those of one speed, or one run. A speed or
    run the dataset does not hold is a ConfigError naming the allowed values."""
    speeds = ds.speeds
    if rpm is None:
        if run is not None:
            if len(speeds) != 1:
                raise ConfigError(f"--run {run}: give --rpm too (speeds of the dataset: "
                                  f"{', '.join(rpm_label(s) for s in speeds)})")
            rpm = speeds[0]
        else:
            return ds.complete_runs
    rpm = float(rpm)
    if rpm not in speeds:
        raise ConfigError(f"rpm = {rpm_label(rpm)}: not a speed of {ds.root} (allowed: "
                          f"{', '.join(rpm_label(s) for s in speeds)})")
    runs = ds.runs_of(rpm)
    if run is None:
        return [(rpm, r) for r in runs]
    if int(run) not in runs:
        raise ConfigError(f"run = {run}: not a complete run of rpm={rpm_label(rpm)} in "
                          f"{ds.root} (allowed: {', '.join(str(r) for r in runs)})")
    return [(rpm, int(run))]


def one_run(ds: Dataset, rpm: float | None, run: int | None) -> tuple[float, int]:
    """The one run a movie shows: ``rpm`` may be left out when the dataset has one speed,
    ``run`` then defaults to that speed's first complete run."""
    if rpm is None and len(ds.speeds) > 1:
        raise ConfigError(f"--rpm: needed, the dataset has several speeds (allowed: "
                          f"{', '.join(rpm_label(s) for s in ds.speeds)})")
    runs = select_runs(ds, rpm, run)
    return runs[0]


def run_files(ds: Dataset, rpm: float, run: int) -> list[Path]:
    """The grains part files of one complete run, in part order."""
    return [p for p in ds.files("grains", rpm) if run_of_part(p) == run]


def view_columns(ds: Dataset, purpose: str) -> list[str]:
    """Columns a view reads: the required ones and the optional ones the dataset has (one
    warning naming those it lacks and what goes without them)."""
    lacking = ds.missing("grains", OPTIONAL_COLUMNS, purpose)
    return [*VIEW_COLUMNS, *(c for c in OPTIONAL_COLUMNS if c not in lacking)]


def _snapshot(pieces: list[dict[str, np.ndarray]]) -> Snapshot:
    cols = pieces[0] if len(pieces) == 1 else {
        name: np.concatenate([p[name] for p in pieces]) for name in pieces[0]}
    frame = int(cols["frame"][0])
    t = float(cols["t"][0]) if "t" in cols else float(frame)
    return Snapshot(frame, t, cols)


def iter_snapshots(ds: Dataset, rpm: float, run: int,
                   columns: Sequence[str] = VIEW_COLUMNS) -> Iterator[Snapshot]:
    """The frames of one run, in order, one Snapshot at a time (bounded memory: one batch of
    BATCH_ROWS rows and one frame)."""
    cols = list(dict.fromkeys(["frame", *columns]))
    pending: list[dict[str, np.ndarray]] = []
    last = -1
    for path in run_files(ds, rpm, run):
        with pq.ParquetFile(path) as pf:
            for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=cols):
                if batch.num_rows == 0:
                    continue
                arrays = {name: batch.column(name).to_numpy() for name in cols}
                frame = arrays["frame"]
                if frame[0] < last or (np.diff(frame.astype(np.int64)) < 0).any():
                    raise DatasetError(f"{path}: column 'frame' decreases within "
                                       f"{run_label(rpm, run)} (frames must be non-decreasing)")
                cuts = [0, *(np.flatnonzero(np.diff(frame)) + 1).tolist(), len(frame)]
                for a, b in itertools.pairwise(cuts):
                    if pending and int(frame[a]) != last:
                        yield _snapshot(pending)
                        pending = []
                    pending.append({name: v[a:b] for name, v in arrays.items()})
                    last = int(frame[a])
    if pending:
        yield _snapshot(pending)


def frame_count(ds: Dataset, rpm: float, run: int) -> int:
    """Distinct frames of a run, from the ``frame`` column alone."""
    seen: set[int] = set()
    for path in run_files(ds, rpm, run):
        col = pq.read_table(path, columns=["frame"]).column("frame").to_numpy()
        seen.update(np.unique(col).tolist())
    return len(seen)
