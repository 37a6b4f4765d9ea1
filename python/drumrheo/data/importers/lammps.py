"""`import_lammps`: a LAMMPS / LIGGGHTS drum run (text dumps) as one run of a drumrheo dataset.

Inputs (tests/data/lammps/drum.in makes both):

- a ``dump custom`` of the grains with ``id radius x y vx vy`` (``omegaz`` optional), and
  optionally a per-atom stress and the wall contacts;
- optionally a ``dump local`` of the grain pairs, ``compute property/local patom1 patom2`` then
  ``compute pair/local dist fx fy p1 p2`` (columns in that order: ids, distance, the normal force
  on the first atom, and for the gran/* pair styles the tangential force p1 p2 on it), written at
  the same steps as the grains.

The per-grain moment S_ab = Σ_c ℓ_a f_b (docs/dataset.md) is built, by preference:

1. from the pairs: ℓ = r_i ê, ê the unit vector from i to j, f the pair force on i; and −r_j ê,
   −f for j (the contact point on each grain's surface, as drumrheo's engine puts it);
2. else from a per-atom stress (``compute stress/atom NULL virial``, columns xx, yy, xy): LAMMPS
   writes −W, W_ab = ½ Σ_j (x_i − x_j)_a F_ij,b (F_ij the force on i; the pair's virial split in
   halves), in pressure·volume units: N·m for SI units and a unit thickness, so N per m of
   thickness, our unit of S. Our ℓ points from i *towards* j, ℓ ≈ ½ (x_j − x_i), so S ≈ +stress
   (both negative in compression); the two differ only in where the branch vector is cut (at
   the half instead of at the contact point), not in the sum over a pair's two grains, what a
   cell sums. Checked on tests/data/lammps: −W rebuilt from the pairs matches stress/atom to
   0.3 %. It leaves out the fix wall/gran forces;
3. plus, in both cases, the wall contacts when the grains dump has them (``fix wall/gran/region
   … contacts``, columns force x, y and contact point x, y): ℓ = c − x_i.

Without any of them S is zero and a warning says the stress fields are not measured.
Streaming: one frame in memory (plus one part of rows); resumable: parts already written are kept
and skipped, the manifest is written last.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drumrheo.data.importers.dump import DumpFrame, count_frames, read_frames
from drumrheo.data.importers.moment import add_moment, add_pair_moment
from drumrheo.data.writer import FRAMES_PER_PART, FrameParts, RunWriter, run_metadata
from drumrheo.errors import DatasetError

PAIR_COLUMNS = ("i", "j", "dist", "fx", "fy", "ftx", "fty")
STRESS_COLUMNS = ("c_stress[1]", "c_stress[2]", "c_stress[4]")  # xx, yy, xy
WALL_COLUMNS = ("f_wall[2]", "f_wall[3]", "f_wall[5]", "f_wall[6]")  # fx, fy, cx, cy


def _moment_from_pairs(g: dict[str, np.ndarray], rank: dict[int, int], pairs: DumpFrame,
                       names: Sequence[str], path: Path) -> np.ndarray:
    cols = list(pairs.columns.values())
    if len(cols) < 5:
        raise DatasetError(f"{path}:{pairs.line}: a pairs frame needs columns {', '.join(names)}"
                           f" (at least 5), it has {len(cols)}")
    i_id, j_id, fx, fy = cols[0], cols[1], cols[3], cols[4]
    if len(cols) >= 7:
        fx, fy = fx + cols[5], fy + cols[6]
    try:
        i = np.array([rank[int(v)] for v in i_id], dtype=np.int64)
        j = np.array([rank[int(v)] for v in j_id], dtype=np.int64)
    except KeyError as err:
        raise DatasetError(f"{path}:{pairs.line}: atom id {err.args[0]} of the pairs dump is "
                           "not in the grains dump's frame") from None
    s = np.zeros((len(g["x"]), 2, 2))
    add_pair_moment(s, g["x"], g["y"], g["radius"], i, j, fx, fy)
    return s


def _frame_rows(frame: DumpFrame, k: int, path: Path, pairs: DumpFrame | None,
                pair_path: Path | None, stress: Sequence[str] | None,
                wall: Sequence[str] | None, centre: tuple[float, float],
                dt: float | None) -> dict[str, np.ndarray]:
    c = frame.columns
    need = ["id", "radius", "x", "y", "vx", "vy"]
    missing = [n for n in need if n not in c]
    if missing:
        raise DatasetError(f"{path}:{frame.line}: the ATOMS line lacks {', '.join(missing)} "
                           "(dump custom … id radius x y vx vy [omegaz])")
    order = np.argsort(c["id"], kind="stable")
    g = {n: c[n][order] for n in c}
    g["x"], g["y"] = g["x"] - centre[0], g["y"] - centre[1]
    n = len(order)
    rank = {int(v): r for r, v in enumerate(g["id"])}
    s = np.zeros((n, 2, 2))
    if pairs is not None:
        assert pair_path is not None
        if pairs.step != frame.step:
            raise DatasetError(f"{pair_path}:{pairs.line}: pairs frame of step {pairs.step}, "
                               f"the grains frame {k} is of step {frame.step}")
        s = _moment_from_pairs(g, rank, pairs, PAIR_COLUMNS, pair_path)
    elif stress is not None:
        xx, yy, xy = (g[name] for name in stress)
        s[:, 0, 0], s[:, 1, 1], s[:, 0, 1], s[:, 1, 0] = xx, yy, xy, xy
    if wall is not None:
        fx, fy, cx, cy = (g[name] for name in wall)
        touching = (fx != 0) | (fy != 0)
        lx = np.where(touching, cx - centre[0] - g["x"], 0.0)
        ly = np.where(touching, cy - centre[1] - g["y"], 0.0)
        add_moment(s, np.arange(n), lx, ly, fx, fy)
    rows = {"frame": np.full(n, k), "grain": np.arange(n), "radius": g["radius"],
            "x": g["x"], "y": g["y"], "vx": g["vx"], "vy": g["vy"],
            "sxx": s[:, 0, 0], "sxy": s[:, 0, 1], "syx": s[:, 1, 0], "syy": s[:, 1, 1]}
    if "omegaz" in g:
        rows["omega"] = g["omegaz"]
    if dt is not None:
        rows["t"] = np.full(n, frame.step * dt)
    return rows


def import_lammps(
    grains: str | Path,
    root: str | Path,
    *,
    rpm: float,
    run: int = 0,
    drum_radius: float,
    density: float,
    pairs: str | Path | None = None,
    stress: Sequence[str] | None = None,
    wall: Sequence[str] | None = None,
    mean_diameter: float | None = None,
    gravity: float = 9.81,
    dt: float | None = None,
    centre: tuple[float, float] = (0.0, 0.0),
    frames_per_part: int = FRAMES_PER_PART,
) -> Path:
    """Import one LAMMPS run into the dataset ``root``; return the run manifest's path.

    ``stress``: the names of the per-atom stress columns xx, yy, xy (e.g. STRESS_COLUMNS);
    ``wall``: the names of the wall-contact columns force x, y, contact point x, y (e.g.
    WALL_COLUMNS); both are looked up in the grains dump. ``mean_diameter`` defaults to the mean
    grain diameter of the first frame; ``dt`` (s per step) gives the ``t`` column; ``centre`` is
    the drum axis in the dump's coordinates. Rerunning after an interruption resumes.
    """
    gpath = Path(grains)
    ppath = Path(pairs) if pairs is not None else None
    n_frames = count_frames(gpath)
    if n_frames == 0:
        raise DatasetError(f"{gpath}: no frame (no 'ITEM: TIMESTEP' line)")
    frames = read_frames(gpath)
    first = next(frames)
    for names, what in ((stress, "stress"), (wall, "wall")):
        lacking = [c for c in names or () if c not in first.columns]
        if lacking:
            raise DatasetError(f"{gpath}:{first.line}: {what} column(s) {', '.join(lacking)} "
                               f"not in the ATOMS line ({' '.join(first.columns)})")
    if ppath is None and stress is None:
        warnings.warn(f"{gpath}: neither pair forces nor a per-atom stress given: S = 0 "
                      "(wall contacts only), the stress fields are not measured", stacklevel=2)
    d = mean_diameter if mean_diameter is not None else float(2 * np.mean(
        first.columns.get("radius", np.array([np.nan]))))
    meta = run_metadata(rpm=rpm, run=run, drum_radius=drum_radius, density=density,
                        mean_diameter=d, n_frames=n_frames, gravity=gravity, dt=dt,
                        extra={"source": {"format": "lammps", "grains": gpath.name,
                                          "pairs": ppath.name if ppath else None,
                                          "stress": list(stress or []) or None,
                                          "wall": list(wall or []) or None}})
    writer = RunWriter(root, meta)
    parts = FrameParts(writer, n_frames, frames_per_part, drum_radius)
    pair_frames = read_frames(ppath) if ppath is not None else None

    def all_frames() -> Any:
        yield first
        yield from frames

    for k, frame in enumerate(all_frames()):
        pf = next(pair_frames, None) if pair_frames is not None else None
        if pair_frames is not None and pf is None:
            raise DatasetError(f"{ppath}: ends before frame {k} (step {frame.step}) of "
                               f"{gpath.name}")
        if parts.wanted(k):
            parts.add(k, _frame_rows(frame, k, gpath, pf, ppath, stress, wall, centre, dt))
    return writer.finish({"source": meta["source"], "n_grains": len(first.columns["id"])})
