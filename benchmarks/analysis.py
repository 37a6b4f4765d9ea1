"""Benchmark of the analysis: rows per second and peak RSS of grain_scale_fields end to end, with
the native kernel (the default) and the polars one, at two dataset sizes, against the
straightforward pandas groupby a user would write (on a subset of runs: its rate does not depend
on the size).

    python benchmarks/analysis.py [--dir /tmp/drumrheo-bench] [--runs 15] [--frames-small 200]
                                  [--frames-large 400] [--repeat 3] [--threads 0]
                                  [--pandas-runs 2] [--no-polars]
                                  [--layout recorder[,split-zstd,plain-zstd,snappy]]

Dataset: a paper-sized drum (R = 0.225 m, d = 3.3 mm, 8 384 grains on a jittered triangular
lattice, each with its own radius), random velocities and moments; the two sizes have the same
runs (15) and differ in frames per run (200 and 400: 25 M and 50 M grain-rows), so that they have
the same cells × runs, which is what the analysis' memory grows with (its sums are kept per run),
and differ only in rows. ``--layout recorder`` (the default) writes what the engine's recorder
writes (rust/run/src/records/options.rs, through ``grains_parquet_options``): the per-row floats
PLAIN and uncompressed, the other columns zstd level 1, DELTA_BINARY_PACKED grain ids, row
groups of 10 frames, part files of 100 frames. ``split-zstd`` (the recorder's layout before) and
``plain-zstd`` compress the floats with zstd, BYTE_STREAM_SPLIT or PLAIN; ``snappy`` is pyarrow's
default layout (2 parts per run, row groups of 1 Mi rows). Several layouts, comma-separated, are
measured alternately, with their rates as ratios to the first.
Datasets are written once and kept under ``--dir`` (reused while their manifests exist); the
measurements read them from the page cache (the machine has the RAM for both).

Each measurement runs in a fresh Python process, so that its peak RSS (VmHWM) is its own; the
files are read once before the measurements of a size so that every kernel finds them in the page
cache; the timed region is the ``grain_scale_fields`` call (both
passes, the derived fields, the lazy scipy import), not the interpreter or package import. The
native kernel is measured ``--repeat`` times and the median reported (the machine is shared: the
1-minute load average is printed with every figure), with its CPU time per row split into Parquet
reading/decoding and row kernel, per pass.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# the recorder's defaults (rust/run: its config and recorder)
FRAMES_PER_ROW_GROUP = 10
FRAMES_PER_PART = 100
FLOAT_COLUMNS = ["radius", "x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"]


#: --layout names: the recorder's (PLAIN uncompressed per-row floats), the recorder's before
#: (BYTE_STREAM_SPLIT + zstd), PLAIN + zstd, and pyarrow's defaults (snappy).
LAYOUTS = ("recorder", "split-zstd", "plain-zstd", "snappy")


def parquet_layout(layout: str, grains: int, frames: int) -> tuple[int, dict]:
    """(parts per run, pyarrow write options) of a layout."""
    from drumrheo.data.schemas import GRAINS_SCHEMA, grains_parquet_options

    if layout == "snappy":
        return 2, {"compression": "snappy"}
    if layout not in LAYOUTS:
        raise SystemExit(f"--layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    layout_options = grains_parquet_options(GRAINS_SCHEMA.names)
    if layout != "recorder":
        floats = "BYTE_STREAM_SPLIT" if layout == "split-zstd" else "PLAIN"
        layout_options |= {
            "compression": "zstd", "compression_level": 1,
            "column_encoding": {"grain": "DELTA_BINARY_PACKED"}
            | dict.fromkeys(FLOAT_COLUMNS, floats)}
    return max(1, frames // FRAMES_PER_PART), layout_options | {
        "row_group_size": FRAMES_PER_ROW_GROUP * grains}


def write(root: Path, runs: int, frames: int, layout: str) -> int:
    import pyarrow as pa

    from drumrheo.data import synthetic as sy
    from drumrheo.data.paths import manifest_path
    from drumrheo.data.schemas import GRAINS_SCHEMA

    drum = sy.SyntheticDrum(drum_radius=0.225)
    x0, z0 = sy.half_drum_lattice(drum.radius_d, kind="hex", spacing_d=1.0)
    n = len(x0)
    rng = np.random.default_rng(0)
    # a grain keeps its radius; the engine writes every frame in grain order
    radius = (rng.uniform(0.4545, 0.5454, n) * drum.mean_diameter).astype(np.float32)
    e = sy.analysis_basis(22.0, sy.omega_of(6.0))
    d = drum.mean_diameter
    rows = 0
    for run in range(runs):
        if manifest_path(root, 6.0, run).exists():
            rows += n * frames
            continue
        m = n * frames
        xa = np.tile(x0, frames) + rng.normal(0, 0.03, m)
        za = np.tile(z0, frames) + rng.normal(0, 0.03, m)
        cols = {
            "frame": np.repeat(np.arange(frames, dtype=np.uint32), n),
            "t": np.repeat(np.arange(frames) * (10.0 / frames), n),
            "grain": np.tile(np.arange(n, dtype=np.uint32), frames),
            "radius": np.tile(radius, frames),
            "x": d * (xa * e[0][0] + za * e[1][0]),
            "y": d * (xa * e[0][1] + za * e[1][1]),
            "vx": rng.normal(0, 0.01, m),
            "vy": rng.normal(0, 0.01, m),
            "omega": rng.normal(0, 1, m),
            "sxx": rng.normal(-1e-3, 1e-4, m),
            "sxy": rng.normal(0, 1e-4, m),
            "syx": rng.normal(0, 1e-4, m),
            "syy": rng.normal(-1e-3, 1e-4, m),
            "n_contacts": rng.integers(0, 6, m).astype(np.uint16),
        }
        table = pa.Table.from_pydict(cols, schema=GRAINS_SCHEMA)
        parts, options = parquet_layout(layout, n, frames)
        compression = options.pop("compression")
        sy.write_run(root, drum, 6.0, run, table, n_frames=frames, parts=parts,
                     compression=compression, parquet_options=options)
        rows += m
    sy.write_config(root, drum, [6.0], runs, frames)
    return rows


def _peak_rss_mb() -> float:
    """Peak resident set of this process (MB): VmHWM, which starts afresh at exec. (ru_maxrss
    does not: a child forked from a parent that held a dataset in memory inherits its peak.)"""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kB


def measure_fields(root: str, kernel: str, threads: int) -> dict:
    from drumrheo.fields.grain_scale import grain_scale_fields

    load = os.getloadavg()[0]
    t = time.perf_counter()
    cpu = time.process_time()
    # the Eulerian passes only: benchmarks/lagrangian.py measures the Lagrangian one
    res = grain_scale_fields(root, kernel=kernel, threads=threads, lagrangian=False)
    dt = time.perf_counter() - t
    cpu = time.process_time() - cpu  # all threads: robust to other jobs on a shared machine
    rows = res.sums.rows
    timing: dict[str, dict[str, float]] = {}
    for info in res.sums.speeds.values():
        for name, t_pass in info.timing.items():
            acc = timing.setdefault(name, {})
            for k, v in t_pass.items():
                acc[k] = acc.get(k, 0.0) + float(v)
    return {"rows": rows, "seconds": dt, "rows_per_s": rows / dt,
            "cpu_ns_per_row": cpu / rows * 1e9, "peak_rss_mb": _peak_rss_mb(),
            "cells": res.fields.height, "timing": timing, "load_before": load,
            "load_after": os.getloadavg()[0]}


def measure_pandas(root: str, runs: int) -> dict:
    """What a user would write: read each file, numpy row math, DataFrame.groupby().sum()."""
    import pandas as pd

    from drumrheo.data.dataset import open_dataset
    from drumrheo.data.frame import analysis_basis
    from drumrheo.data.paths import run_of_part
    from drumrheo.fields.surface import measure_surface, speed_info

    ds = open_dataset(root)
    info = measure_surface(ds, speed_info(ds, 6.0))
    files = [str(f) for f in ds.files("grains", 6.0) if run_of_part(f) < runs]
    load = os.getloadavg()[0]
    t = time.perf_counter()
    e_x, e_z = analysis_basis(info.surface_angle_deg, info.omega)
    d, om, rho = info.mean_diameter, info.omega, info.density
    parts = []
    rows = 0
    for f in files:
        df = pd.read_parquet(f)
        rows += len(df)
        run = run_of_part(f)
        r = df["radius"].to_numpy().astype(float)
        x, y, vx, vy = (df[c].to_numpy() for c in ("x", "y", "vx", "vy"))
        xd = (x * e_x[0] + y * e_x[1]) / d
        zd = (x * e_z[0] + y * e_z[1]) / d
        wx, wy = vx + om * y, vy - om * x
        m = rho * math.pi * r * r
        ux, uz = wx * e_x[0] + wy * e_x[1], wx * e_z[0] + wy * e_z[1]
        out = pd.DataFrame({
            "run": run, "ix": np.floor(xd + 0.5).astype(np.int32),
            "iz": np.floor(zd + 0.5).astype(np.int32), "n": 1, "m": m, "m_ux": m * ux,
            "m_uz": m * uz, "m_ux_ux": m * ux * ux, "m_ux_uz": m * ux * uz,
            "m_uz_uz": m * uz * uz,
            "m_ux_lab": m * (vx * e_x[0] + vy * e_x[1]),
            "m_uz_lab": m * (vx * e_z[0] + vy * e_z[1]),
        })
        for name, a, b in (("s_xx", e_x, e_x), ("s_xz", e_x, e_z), ("s_zx", e_z, e_x),
                           ("s_zz", e_z, e_z)):
            out[name] = (a[0] * (df["sxx"].to_numpy() * b[0] + df["sxy"].to_numpy() * b[1])
                         + a[1] * (df["syx"].to_numpy() * b[0] + df["syy"].to_numpy() * b[1]))
        rd = r / d
        out["area"] = math.pi * rd * rd
        ixf, izf = out["ix"].to_numpy(), out["iz"].to_numpy()
        hs = {"l": xd - (ixf - 0.5), "r": (ixf + 0.5) - xd,
              "d": zd - (izf - 0.5), "u": (izf + 0.5) - zd}
        seg = {}
        for k, h in hs.items():
            u = np.clip(h / rd, 0, 1)
            seg[k] = rd * rd * (np.arccos(u) - u * np.sqrt(1 - u * u))
            out[f"seg_{k}"] = seg[k]
        for a, b in ("ld", "lu", "rd", "ru"):
            kk = 0.5 * (seg[a] + seg[b]) + hs[a] * hs[b] - math.pi / 4 * rd * rd
            out[f"k_{a}{b}"] = np.where(hs[a] ** 2 + hs[b] ** 2 < rd * rd, np.maximum(kk, 0), 0.0)
        parts.append(out.groupby(["run", "ix", "iz"]).sum())
    total = pd.concat(parts).groupby(level=[0, 1, 2]).sum()
    dt = time.perf_counter() - t
    return {"rows": rows, "seconds": dt, "rows_per_s": rows / dt, "peak_rss_mb": _peak_rss_mb(),
            "cells": len(total), "load_before": load, "load_after": os.getloadavg()[0]}


def _read_all(path: Path) -> int:
    with path.open("rb") as f:
        n = 0
        while chunk := f.read(1 << 24):
            n += len(chunk)
    return n


def _child(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", *args], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _split(r: dict) -> str:
    """CPU ns per row by pass: decode + kernel."""
    rows = r["rows"]
    parts = []
    for name in ("surface", "fields"):
        t = r["timing"].get(name)
        if t:
            decode, kernel = t["decode_s"] / rows * 1e9, t["kernel_s"] / rows * 1e9
            parts.append(f"{name} {decode:.0f} + {kernel:.0f}")
    return ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", type=Path, default=Path("/tmp/drumrheo-bench"))
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--frames-small", type=int, default=200)
    ap.add_argument("--frames-large", type=int, default=400)
    ap.add_argument("--layout", default="recorder",
                    help="comma-separated, measured alternately: " + ", ".join(LAYOUTS)
                    + " (the first is the one polars and pandas read)")
    ap.add_argument("--repeat", type=int, default=3, help="native measurements per size")
    ap.add_argument("--threads", type=int, default=0, help="native kernel threads (0: all)")
    ap.add_argument("--pandas-runs", type=int, default=2)
    ap.add_argument("--no-polars", action="store_true")
    ap.add_argument("--child", nargs="*")
    a = ap.parse_args()
    if a.child:
        kind, root, *rest = a.child
        if kind == "write":
            rows = write(Path(root), int(rest[0]), int(rest[1]), rest[2])
            print(json.dumps({"rows": rows}))
        elif kind == "pandas":
            print(json.dumps(measure_pandas(root, int(rest[0]))))
        else:
            print(json.dumps(measure_fields(root, kind, int(rest[0]))))
        return
    layouts = a.layout.split(",")
    for layout in layouts:
        if layout not in LAYOUTS:
            raise SystemExit(f"--layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    sizes = {name: frames for name, frames in (("small", a.frames_small),
                                                ("large", a.frames_large))}
    roots = {(name, layout): a.dir / f"runs{a.runs}-frames{frames}-{layout}"
             for name, frames in sizes.items() for layout in layouts}
    for (name, layout), root in roots.items():
        t = time.perf_counter()
        rows = _child(["write", str(root), str(a.runs), str(sizes[name]), layout])["rows"]
        size = sum(p.stat().st_size for p in (root / "grains").rglob("*.parquet"))
        print(f"dataset {name} {layout}: {root}, {a.runs} runs × {sizes[name]} frames, "
              f"{rows / 1e6:.1f} M grain-rows, {size / rows:.1f} B a row "
              f"({time.perf_counter() - t:.0f} s to write or find)", flush=True)
    threads = a.threads or os.cpu_count()
    print(f"machine: {os.cpu_count()} cores, native kernel on {threads} threads, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    table = {}
    for name in sizes:
        for layout in layouts:
            root = roots[name, layout]
            warm = sum(_read_all(p) for p in sorted(root.rglob("*.parquet")))
            print(f"{name} {layout}: read {warm / 1e9:.1f} GB of Parquet into the page cache",
                  flush=True)
        runs_native: dict[str, list[dict]] = {layout: [] for layout in layouts}
        # alternated, so that a change of load hits every layout alike
        for _ in range(a.repeat):
            for layout in layouts:
                r = _child(["native", str(roots[name, layout]), str(a.threads)])
                runs_native[layout].append(r)
                print(f"  native {name} {layout}: {r['rows'] / 1e6:.1f} M rows in "
                      f"{r['seconds']:.2f} s = {r['rows_per_s'] / 1e6:.1f} M rows/s, "
                      f"{r['cpu_ns_per_row']:.0f} ns CPU a row (decode + kernel: {_split(r)}), "
                      f"peak RSS {r['peak_rss_mb']:.0f} MB, load {r['load_before']:.1f}",
                      flush=True)
        for layout, runs in runs_native.items():
            native = sorted(runs, key=lambda r: r["rows_per_s"])[len(runs) // 2]
            native["rows_per_s_all"] = [r["rows_per_s"] for r in runs]
            native["peak_rss_mb"] = max(r["peak_rss_mb"] for r in runs)
            table[name, layout] = [native, None]
        if not a.no_polars:
            polars = _child(["polars", str(roots[name, layouts[0]]), "0"])
            print(f"  polars {name} {layouts[0]}: {polars['rows'] / 1e6:.1f} M rows in "
                  f"{polars['seconds']:.2f} s = {polars['rows_per_s'] / 1e6:.2f} M rows/s, "
                  f"{polars['cpu_ns_per_row']:.0f} ns CPU a row, peak RSS "
                  f"{polars['peak_rss_mb']:.0f} MB, load {polars['load_before']:.1f}", flush=True)
            table[name, layouts[0]][1] = polars
    pandas = _child(["pandas", str(roots["small", layouts[0]]), str(a.pandas_runs)])
    print(f"  pandas {a.pandas_runs} runs: {pandas['rows'] / 1e6:.1f} M rows in "
          f"{pandas['seconds']:.2f} s = {pandas['rows_per_s'] / 1e6:.2f} M rows/s, peak RSS "
          f"{pandas['peak_rss_mb']:.0f} MB, load {pandas['load_before']:.1f}", flush=True)
    first = {name: table[name, layouts[0]][0]["rows_per_s"] for name in sizes}
    print("\nsize   layout      M rows  native M rows/s (median; all)   polars   pandas  "
          f"native/polars  native/pandas  /{layouts[0]}  peak RSS native / polars MB")
    for (name, layout), (native, polars) in table.items():
        all_ = ", ".join(f"{v / 1e6:.1f}" for v in native["rows_per_s_all"])
        p_rate = f"{polars['rows_per_s'] / 1e6:6.2f}" if polars else "     -"
        p_ratio = f"{native['rows_per_s'] / polars['rows_per_s']:13.1f}" if polars else " " * 13
        p_rss = f"{polars['peak_rss_mb']:.0f}" if polars else "-"
        print(f"{name:6s} {layout:10s} {native['rows'] / 1e6:6.1f}  "
              f"{native['rows_per_s'] / 1e6:6.1f} ({all_:17s})   {p_rate}   "
              f"{pandas['rows_per_s'] / 1e6:6.2f}  {p_ratio}  "
              f"{native['rows_per_s'] / pandas['rows_per_s']:13.1f}  "
              f"{native['rows_per_s'] / first[name]:9.2f}  "
              f"{native['peak_rss_mb']:.0f} / {p_rss}")


if __name__ == "__main__":
    main()
