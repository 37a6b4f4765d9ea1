"""`import_table`: any code's grains as CSV or NumPy files, imported as one run of a dataset.

Sources (docs/dataset.md, "Importing tables"):

- **CSV** (``.csv``, ``.csv.gz``, any other name read as CSV): a header line, then one row per
  grain per frame, the rows of a frame together and frames in increasing order of their
  ``frame`` value (an index or a time step);
- **one .npz** of arrays of shape (frames, grains) (``np.savez``/``np.savez_compressed``):
  x, y, vx, vy and optionally omega, sxx, sxy, syx, syy, id; radius of shape (grains,) or
  (frames, grains); frame and t optionally of shape (frames,);
- **a directory of .npz files**, one per frame in the natural order of their names
  (frame-2 before frame-10), each with arrays of shape (grains,) and optionally scalars frame, t.

Fields (`GRAIN_FIELDS`): ``frame id t radius x y vx vy omega sxx sxy syx syy``, each read from
the column (CSV) or array (npz) of its own name unless ``columns`` maps it to another
(``{"x": "pos_x"}``). Required: radius, x, y, vx, vy, and frame for CSV. Grains are written in the
order of ``id`` (grain = its rank), otherwise in row order.

The contact moment S comes, by preference, from a contact list (``contacts``: a CSV, or an .npz
of 1-D arrays, of rows ``frame i j fx fy [cx cy]``: the grain ids, the force on i, the contact
point; j < 0 a wall contact), rebuilt as the LAMMPS importer does (`importers.moment`); else from
the sxx … syy fields; else S = 0 with a warning. Without contact points a pair's is on the line
of centres and a wall's on the grain's surface away from the drum axis.

Streaming: a CSV is read in blocks by pyarrow (one block and one frame in memory; a first pass
over the frame column counts the frames), an .npz member frame by frame from its zip stream.
Malformed input is a DatasetError naming the file, the line (or array index) and the field.
Resumable as the LAMMPS importer: parts in place are kept, the manifest is written last.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from drumrheo.data.importers.moment import add_moment, add_pair_moment
from drumrheo.data.importers.npz import NpzFrames, NpzList, NpzStack, natural
from drumrheo.data.importers.rows import (
    CONTACT_FIELDS,
    GRAIN_FIELDS,
    INTEGER_FIELDS,
    MOMENT_FIELDS,
    CsvSource,
    Frame,
    grouped,
)
from drumrheo.data.writer import FRAMES_PER_PART, FrameParts, RunWriter, run_metadata
from drumrheo.errors import ConfigError, DatasetError

__all__ = ["CONTACT_FIELDS", "GRAIN_FIELDS", "MOMENT_FIELDS", "import_table"]


# --- checks and rows --------------------------------------------------------------------------


def _check(fr: Frame, floats: list[str]) -> None:
    for field in floats:
        v = fr.cols[field]
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{fr.where(k, field)} = {v[k]}, allowed a finite number")
    if "radius" in fr.cols:
        bad = np.flatnonzero(fr.cols["radius"] <= 0)
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{fr.where(k, 'radius')} = {fr.cols['radius'][k]}, allowed > 0 "
                               "(m)")


def _contact_moment(g: dict[str, np.ndarray], ids: np.ndarray, c: Frame,
                    centre: tuple[float, float]) -> np.ndarray:
    n = len(g["x"])
    ranks = {}
    for field in ("i", "j"):
        v = c.cols[field]
        pos = np.minimum(np.searchsorted(ids, v), max(n - 1, 0))
        ok = (ids[pos] == v) if n else np.zeros(len(v), bool)
        if field == "j":
            ok |= v < 0
        bad = np.flatnonzero(~ok)
        if bad.size:
            k = int(bad[0])
            raise DatasetError(f"{c.where(k, field)} = {v[k]}: no grain of that id in frame "
                               f"{c.label} of the grains")
        ranks[field] = pos
    i, j = ranks["i"], ranks["j"]
    fx, fy = c.cols["fx"], c.cols["fy"]
    pair = c.cols["j"] >= 0
    x, y, r = g["x"], g["y"], g["radius"]
    s = np.zeros((n, 2, 2))
    if "cx" in c.cols and "cy" in c.cols:
        cx, cy = c.cols["cx"] - centre[0], c.cols["cy"] - centre[1]
        add_moment(s, i, cx - x[i], cy - y[i], fx, fy)
        jp = j[pair]
        add_moment(s, jp, cx[pair] - x[jp], cy[pair] - y[jp], -fx[pair], -fy[pair])
        return s
    add_pair_moment(s, x, y, r, i[pair], j[pair], fx[pair], fy[pair])
    wall = i[~pair]
    rho = np.hypot(x[wall], y[wall])
    ux = np.where(rho > 0, x[wall] / np.where(rho > 0, rho, 1), 0.0)
    uy = np.where(rho > 0, y[wall] / np.where(rho > 0, rho, 1), 0.0)
    add_moment(s, wall, r[wall] * ux, r[wall] * uy, fx[~pair], fy[~pair])
    return s


def _rows(fr: Frame, k: int, contacts: Frame | None, centre: tuple[float, float],
          drum_radius: float, dt: float | None) -> dict[str, np.ndarray]:
    c = fr.cols
    n = len(c["x"])
    ids = c["id"] if "id" in c else np.arange(n)
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    dup = np.flatnonzero(np.diff(ids) == 0)
    if dup.size:
        raise DatasetError(f"{fr.where(int(order[dup[0] + 1]), 'id')} = {ids[dup[0]]} appears "
                           f"twice in frame {fr.label}, allowed one row per grain")
    g = {f: v[order] for f, v in c.items()}
    g["x"], g["y"] = g["x"] - centre[0], g["y"] - centre[1]
    far = np.flatnonzero(np.hypot(g["x"], g["y"]) > 1.05 * drum_radius)
    if far.size:
        k0 = int(far[0])
        raise DatasetError(
            f"{fr.where(int(order[k0]), 'x')}: centre ({c['x'][order[k0]]:.6g}, "
            f"{c['y'][order[k0]]:.6g}) is {np.hypot(g['x'][k0], g['y'][k0]):.6g} m from the "
            f"drum axis ({centre[0]:g}, {centre[1]:g}), allowed <= drum_radius "
            f"{drum_radius:.6g} m (SI units)")
    if contacts is not None:
        s = _contact_moment(g, ids, contacts, centre)
    else:
        s = np.zeros((n, 2, 2))
        if "sxx" in g:
            s[:, 0, 0], s[:, 0, 1], s[:, 1, 0], s[:, 1, 1] = (g[f] for f in MOMENT_FIELDS)
    rows = {"frame": np.full(n, k), "grain": np.arange(n), "radius": g["radius"],
            "x": g["x"], "y": g["y"], "vx": g["vx"], "vy": g["vy"],
            "sxx": s[:, 0, 0], "sxy": s[:, 0, 1], "syx": s[:, 1, 0], "syy": s[:, 1, 1]}
    if "omega" in g:
        rows["omega"] = g["omega"]
    if "t" in g:
        rows["t"] = g["t"]
    elif dt is not None:
        rows["t"] = np.full(n, fr.label * dt)
    return rows


# --- the importer -----------------------------------------------------------------------------


def _digest(path: Path) -> str:
    """A content hash of the source, in the metadata: a resume refuses parts of another one."""
    h = hashlib.blake2b(digest_size=16)
    for p in sorted(path.glob("*.npz"), key=natural) if path.is_dir() else [path]:
        h.update(p.name.encode() + b"\0")
        with open(p, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()


def _is_npz(path: Path) -> bool:
    return path.suffix == ".npz"


def _grain_source(path: Path, columns: Mapping[str, str]
                  ) -> tuple[str, int, Iterator[Frame], dict[str, str]]:
    """(format, frames, the frames, field -> column) of a grains source."""
    if path.is_dir():
        src = NpzFrames(path, columns)
        return "npz-frames", src.n_frames, src.frames(), src.columns
    if not path.is_file():
        raise DatasetError(f"{path}: no such file or directory")
    if _is_npz(path):
        stack = NpzStack(path, columns)
        return "npz", stack.n_frames, stack.frames(), stack.columns
    csv = CsvSource(path, GRAIN_FIELDS, ("frame", "radius", "x", "y", "vx", "vy"), columns,
                    "--columns")
    fields = list(csv.columns)
    n_frames = sum(1 for _ in grouped(csv, ["frame"]))
    return "csv", n_frames, grouped(csv, fields), csv.columns


def import_table(
    source: str | Path,
    root: str | Path,
    *,
    rpm: float,
    run: int = 0,
    drum_radius: float,
    density: float,
    columns: Mapping[str, str] | None = None,
    contacts: str | Path | None = None,
    contact_columns: Mapping[str, str] | None = None,
    mean_diameter: float | None = None,
    gravity: float = 9.81,
    dt: float | None = None,
    centre: tuple[float, float] = (0.0, 0.0),
    frames_per_part: int = FRAMES_PER_PART,
) -> Path:
    """Import one run from CSV or NumPy files into the dataset ``root``; return its manifest.

    ``source``: a CSV (or .csv.gz), an .npz of (frames, grains) arrays or a directory of one
    .npz per frame (module docstring); ``columns`` maps fields to the source's names;
    ``contacts``: a CSV or .npz contact list (frame i j fx fy [cx cy], names mapped by
    ``contact_columns``) to rebuild S from. SI units; ``centre`` is the drum axis in the
    source's coordinates; ``dt`` is the time per unit of the frame value (the time step when
    frames are step numbers) and gives ``t`` when the source has none; ``mean_diameter``
    defaults to the first frame's mean diameter. Rerunning after an interruption resumes.
    """
    path = Path(source)
    fmt, n_frames, frames, used = _grain_source(path, dict(columns or {}))
    if n_frames == 0:
        raise DatasetError(f"{path}: no rows")
    moment = [f for f in MOMENT_FIELDS if f in used]
    if moment and len(moment) < 4:
        raise DatasetError(f"{path}: has {', '.join(moment)} but not "
                           f"{', '.join(f for f in MOMENT_FIELDS if f not in used)}: give the "
                           "four moment fields or none")
    cpath = Path(contacts) if contacts is not None else None
    contact_frames: Iterator[Frame] | None = None
    contact_used: dict[str, str] = {}
    if cpath is not None:
        if moment:
            raise ConfigError(f"{path} has the moment fields {', '.join(moment)} and contacts "
                              f"{cpath} are given: use one (drop the contacts or map the moment "
                              "fields away)")
        csource: CsvSource | NpzList
        if _is_npz(cpath):
            csource = NpzList(cpath, CONTACT_FIELDS, CONTACT_FIELDS[:5],
                              dict(contact_columns or {}), "--contact-columns")
        elif cpath.is_file():
            csource = CsvSource(cpath, CONTACT_FIELDS, CONTACT_FIELDS[:5],
                                dict(contact_columns or {}), "--contact-columns")
        else:
            raise DatasetError(f"{cpath}: no such file")
        contact_used = csource.columns
        if ("cx" in contact_used) != ("cy" in contact_used):
            raise DatasetError(f"{cpath}: give both contact point fields cx, cy or neither")
        contact_frames = grouped(csource, list(contact_used))
    elif not moment:
        warnings.warn(f"{path}: neither contact forces nor the moment fields sxx, sxy, syx, syy:"
                      " S = 0, the stress fields are not measured", stacklevel=2)
    first = next(frames)
    floats = [f for f in first.cols if f not in INTEGER_FIELDS]
    _check(first, floats)
    d = mean_diameter if mean_diameter is not None else float(2 * np.mean(first.cols["radius"]))
    meta = run_metadata(
        rpm=rpm, run=run, drum_radius=drum_radius, density=density, mean_diameter=d,
        n_frames=n_frames, gravity=gravity, dt=dt,
        extra={"source": {"format": fmt, "grains": path.name, "columns": used,
                          "digest": _digest(path),
                          "contacts": cpath.name if cpath else None,
                          "contact_columns": contact_used or None,
                          "contacts_digest": _digest(cpath) if cpath else None,
                          "centre": [float(centre[0]), float(centre[1])]}})
    parts = FrameParts(RunWriter(root, meta), n_frames, frames_per_part, drum_radius)
    pending = next(contact_frames, None) if contact_frames is not None else None

    def all_frames() -> Iterator[Frame]:
        yield first
        yield from frames

    k, before = -1, None
    for k, fr in enumerate(all_frames()):
        mine = None
        if pending is not None and pending.label < fr.label:
            raise DatasetError(f"{pending.where(0, 'frame')} = {pending.label}: no grains frame "
                               "has that value (the grains have "
                               + (f"{before} then {fr.label})" if before is not None else
                                  f"{fr.label} first)"))
        before = fr.label
        if pending is not None and pending.label == fr.label:
            assert contact_frames is not None
            mine, pending = pending, next(contact_frames, None)
        if not parts.wanted(k):
            continue  # written by an earlier, interrupted import
        if k:
            _check(fr, floats)
        if mine is not None:
            _check(mine, [f for f in mine.cols if f not in INTEGER_FIELDS])
        if contact_frames is not None and mine is None:
            mine = Frame(fr.label, {f: np.zeros(0, np.int64 if f in INTEGER_FIELDS else float)
                                    for f in contact_used}, fr.where)
        parts.add(k, _rows(fr, k, mine, centre, drum_radius, dt))
    if k + 1 != n_frames:
        raise DatasetError(f"{path}: {k + 1} frames read, {n_frames} counted: the source "
                           "changed during the import")
    if pending is not None:
        raise DatasetError(f"{pending.where(0, 'frame')} = {pending.label}: after the last "
                           "grains frame")
    return parts.writer.finish({"source": meta["source"], "n_grains": len(first.cols["x"])})
