"""Benchmark of the Lagrangian pass (drumrheo.fields.lagrangian): grain-rows per second of
`lagrangian_fields` end to end (Parquet reading, neighbour search, batched affine fits, binning),
with 1 and 2 threads, and of the per-frame kernel `affine_step` alone.

    python benchmarks/lagrangian.py [--dir /tmp/drumrheo-bench-lagr] [--runs 4] [--frames 40]
                                    [--repeat 3]

Dataset: benchmarks/analysis.py's paper-sized drum (8 384 grains on a jittered triangular
lattice, the recorder's Parquet layout), ``--runs`` runs of ``--frames`` frames, written once
under ``--dir``. The measurements alternate 1 and 2 threads, ``--repeat`` times each; medians of
wall time and of CPU time per row (all threads: robust to other jobs on a shared machine) are
printed with the 1-minute load average.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import time
from pathlib import Path

import numpy as np


def _write(root: Path, runs: int, frames: int) -> int:
    spec = importlib.util.spec_from_file_location("bench_analysis",
                                                  Path(__file__).with_name("analysis.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return int(mod.write(root, runs, frames, "recorder"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", type=Path, default=Path("/tmp/drumrheo-bench-lagr"))
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from drumrheo.data.dataset import open_dataset
    from drumrheo.fields.lagrangian import affine_step, iter_frames, lagrangian_fields
    from drumrheo.fields.surface import measure_surface, speed_info

    root = args.dir / f"runs{args.runs}-frames{args.frames}"
    rows = _write(root, args.runs, args.frames)
    ds = open_dataset(root)
    info = measure_surface(ds, speed_info(ds, 6.0))
    print(f"dataset {root}: {rows} grain-rows, {os.cpu_count()} cores")

    results: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
    for _ in range(args.repeat):
        for threads in (1, 2):
            load = os.getloadavg()[0]
            t, cpu = time.perf_counter(), time.process_time()
            _, meta = lagrangian_fields(ds, {6.0: info}, 1.0, threads=threads)
            wall, cpu = time.perf_counter() - t, time.process_time() - cpu
            assert meta["rows"] == rows
            results[threads].append((wall, cpu))
            print(f"  threads={threads}: {rows / wall / 1e6:.3f} M rows/s wall, "
                  f"{cpu / rows * 1e9:.0f} CPU ns/row (load {load:.1f})")
    for threads, r in results.items():
        wall = statistics.median(w for w, _ in r)
        cpu = statistics.median(c for _, c in r)
        print(f"lagrangian_fields threads={threads}: median {rows / wall / 1e6:.3f} M rows/s "
              f"wall, {cpu / rows * 1e9:.0f} CPU ns/row, {rows / cpu / 1e6:.3f} M rows/CPU-s")

    frames = iter_frames(ds.files("grains", 6.0)[:1])
    (_, _, a, _), (_, _, b, _) = next(frames), next(frames)
    p0, p1 = a / info.mean_diameter, b / info.mean_diameter
    times = []
    for _ in range(max(5, args.repeat)):
        t = time.perf_counter()
        affine_step(p0, p1)
        times.append(time.perf_counter() - t)
    med = float(np.median(times))
    print(f"affine_step alone ({len(p0)} grains): median {med * 1e3:.2f} ms, "
          f"{len(p0) / med / 1e6:.3f} M rows/s (load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
