"""Benchmark of the analysis: rows per second and peak RSS of grain_scale_fields, two sizes,
against the straightforward pandas groupby a user would write (per row, on a subset).

    python benchmarks/analysis.py [--dir /tmp/drumrheo-bench] [--runs-small 4] [--runs-large 15]

Dataset: a paper-sized drum (R = 0.225 m, d = 3.3 mm, ~8.4k grains on a jittered triangular
lattice), 400 frames per run, random velocities and moments. ``--compression zstd`` (the default)
writes what the engine's recorder writes (rust/recorder.rs): zstd level 1, BYTE_STREAM_SPLIT and
no dictionary for the continuous float columns, DELTA_BINARY_PACKED grain ids, row groups of 10
frames, part files of 100 frames; ``snappy`` is pyarrow's default layout (2 parts per run, row
groups of 1 Mi rows), for comparison. Each measurement runs in a fresh Python process so that
peak RSS (ru_maxrss) is its own.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

FRAMES = 400
# the recorder's defaults (rust/config.rs, rust/recorder.rs)
FRAMES_PER_ROW_GROUP = 10
FRAMES_PER_PART = 100
FLOAT_COLUMNS = ["radius", "x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"]


def parquet_layout(compression: str, grains: int) -> tuple[int, dict]:
    """(parts per run, pyarrow write options) of a layout."""
    if compression == "snappy":
        return 2, {}
    if compression != "zstd":
        raise SystemExit(f"--compression: expected zstd or snappy, got {compression!r}")
    dictionary = ["frame", "t", "n_contacts"]
    return FRAMES // FRAMES_PER_PART, {
        "compression_level": 1,
        "use_dictionary": dictionary,
        "column_encoding": {"grain": "DELTA_BINARY_PACKED"}
        | dict.fromkeys(FLOAT_COLUMNS, "BYTE_STREAM_SPLIT"),
        "row_group_size": FRAMES_PER_ROW_GROUP * grains,
        "write_statistics": True,
    }


def write(root: Path, runs: int, compression: str) -> int:
    import pyarrow as pa

    from drumrheo import synthetic as sy
    from drumrheo.dataset import GRAINS_SCHEMA

    drum = sy.SyntheticDrum(drum_radius=0.225)
    x0, z0 = sy.half_drum_lattice(drum.radius_d, kind="hex", spacing_d=1.0)
    n = len(x0)
    rng = np.random.default_rng(0)
    e = sy.analysis_basis(22.0, sy.omega_of(6.0))
    d = drum.mean_diameter
    rows = 0
    for run in range(runs):
        if (root / "runs" / "rpm=6" / f"run={run}.json").exists():
            rows += n * FRAMES
            continue
        m = n * FRAMES
        xa = np.tile(x0, FRAMES) + rng.normal(0, 0.03, m)
        za = np.tile(z0, FRAMES) + rng.normal(0, 0.03, m)
        cols = {
            "frame": np.repeat(np.arange(FRAMES, dtype=np.uint32), n),
            "t": np.repeat(np.arange(FRAMES) * 0.025, n),
            "grain": np.tile(np.arange(n, dtype=np.uint32), FRAMES),
            "radius": (rng.uniform(0.4545, 0.5454, m) * d).astype(np.float32),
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
        parts, options = parquet_layout(compression, n)
        sy.write_run(root, drum, 6.0, run, table, n_frames=FRAMES, parts=parts,
                     compression=compression, parquet_options=options)
        rows += m
    sy.write_config(root, drum, [6.0], runs, FRAMES)
    return rows


def measure_polars(root: str, binning: str) -> dict:
    from drumrheo.fields import grain_scale_fields

    t = time.perf_counter()
    cpu = time.process_time()
    res = grain_scale_fields(root, nu_binning=binning)
    dt = time.perf_counter() - t
    cpu = time.process_time() - cpu  # all threads: robust to other jobs on a shared machine
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MB (Linux: kB)
    return {"rows": res.sums.rows, "seconds": dt, "rows_per_s": res.sums.rows / dt,
            "cpu_ns_per_row": cpu / res.sums.rows * 1e9, "peak_rss_mb": rss,
            "cells": res.fields.height, "load": os.getloadavg()[0]}


def measure_pandas(root: str, runs: int, exact: bool) -> dict:
    """What a user would write: read the files, numpy row math, DataFrame.groupby().sum()."""
    import glob

    import pandas as pd

    from drumrheo.dataset import open_dataset
    from drumrheo.fields import analysis_basis, measure_surface

    ds = open_dataset(root)
    from drumrheo.fields import _speed_info

    info = measure_surface(ds, _speed_info(ds, 6.0))
    files = sorted(glob.glob(f"{root}/grains/rpm=6/run=*/part-*.parquet"))
    files = [f for f in files if any(f"/run={r}/" in f for r in range(runs))]
    t = time.perf_counter()
    e_x, e_z = analysis_basis(info.surface_angle_deg, info.omega)
    d, om, rho = info.mean_diameter, info.omega, info.density
    parts = []
    rows = 0
    for f in files:
        df = pd.read_parquet(f)
        rows += len(df)
        run = int(f.split("/run=")[1].split("/")[0])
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
        if exact:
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
                out[f"k_{a}{b}"] = np.where(hs[a] ** 2 + hs[b] ** 2 < rd * rd,
                                            np.maximum(kk, 0), 0.0)
        parts.append(out.groupby(["run", "ix", "iz"]).sum())
    total = pd.concat(parts).groupby(level=[0, 1, 2]).sum()
    dt = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"rows": rows, "seconds": dt, "rows_per_s": rows / dt, "peak_rss_mb": rss,
            "cells": len(total)}


def _child(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", *args], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", type=Path, default=Path("/tmp/drumrheo-bench"))
    ap.add_argument("--runs-small", type=int, default=4)
    ap.add_argument("--runs-large", type=int, default=15)
    ap.add_argument("--compression", default="zstd", choices=("zstd", "snappy"))
    ap.add_argument("--child", nargs="*")
    a = ap.parse_args()
    if a.child:
        kind, root, *rest = a.child
        if kind == "polars":
            print(json.dumps(measure_polars(root, rest[0])))
        else:
            print(json.dumps(measure_pandas(root, int(rest[0]), rest[1] == "exact")))
        return
    small, large = a.dir / f"small-{a.compression}", a.dir / f"large-{a.compression}"
    for root, runs in ((small, a.runs_small), (large, a.runs_large)):
        t = time.perf_counter()
        rows = write(root, runs, a.compression)
        print(f"dataset {root}: {rows / 1e6:.1f} M grain-rows, written in "
              f"{time.perf_counter() - t:.0f} s", flush=True)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    results = {}
    for name, root in (("small", small), ("large", large)):
        for binning in ("exact", "centre"):
            r = _child(["polars", str(root), binning])
            results[(name, binning)] = r
            print(f"polars {name:5s} nu={binning:6s}: {r['rows'] / 1e6:6.1f} M rows in "
                  f"{r['seconds']:6.2f} s = {r['rows_per_s'] / 1e6:5.2f} M rows/s "
                  f"({r['cpu_ns_per_row']:.0f} ns CPU a row), peak RSS "
                  f"{r['peak_rss_mb']:6.0f} MB, {r['cells']} cells, load {r['load']:.1f}",
                  flush=True)
    for binning in ("exact", "centre"):
        p = _child(["pandas", str(small), "1", binning])
        ref = results[("small", binning)]
        print(f"pandas 1 run  nu={binning:6s}: {p['rows'] / 1e6:6.1f} M rows in "
              f"{p['seconds']:6.2f} s = {p['rows_per_s'] / 1e6:5.2f} M rows/s, peak RSS "
              f"{p['peak_rss_mb']:6.0f} MB -> polars/pandas speed ratio "
              f"{ref['rows_per_s'] / p['rows_per_s']:.1f}x", flush=True)


if __name__ == "__main__":
    main()
