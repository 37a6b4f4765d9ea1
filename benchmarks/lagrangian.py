"""Benchmark of the Lagrangian pass (drumrheo.fields.lagrangian): grain-rows per second of
`lagrangian_fields` end to end (Parquet reading, neighbour search, affine fits, δ_L, binning) by
the compiled kernel (``kernel="native"``, rust/fields/src/lagrangian) with 1 and 2 threads and by
the numpy/cKDTree reference (``kernel="reference"``) with 2, in the same session, and of the
per-frame-pair fits `affine_step` alone (both implementations).

    python benchmarks/lagrangian.py [--dir /tmp/drumrheo-bench-lagr] [--runs 4] [--frames 40]
                                    [--repeat 3]

Dataset: benchmarks/analysis.py's paper-sized drum (8 384 grains on a jittered triangular
lattice, the recorder's Parquet layout), ``--runs`` runs of ``--frames`` frames, written once
under ``--dir``. The measurements alternate the three configurations, ``--repeat`` times each;
medians of wall time and of CPU time per row (all threads: robust to other jobs on a shared
machine) are printed with the 1-minute load average and the CPU model (lscpu).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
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


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", type=Path, default=Path("/tmp/drumrheo-bench-lagr"))
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from drumrheo.data.dataset import open_dataset
    from drumrheo.fields import lagrangian_reference as ref
    from drumrheo.fields.lagrangian import affine_step, lagrangian_fields
    from drumrheo.fields.surface import measure_surface, speed_info

    root = args.dir / f"runs{args.runs}-frames{args.frames}"
    rows = _write(root, args.runs, args.frames)
    ds = open_dataset(root)
    info = measure_surface(ds, speed_info(ds, 6.0))
    print(f"dataset {root}: {rows} grain-rows, {os.cpu_count()} cores, {cpu_model()}")

    configs = [("native", 1), ("native", 2), ("reference", 2)]
    results: dict[tuple[str, int], list[tuple[float, float, float]]] = {c: [] for c in configs}
    tables = {}
    for _ in range(args.repeat):
        for kernel, threads in configs:
            load = os.getloadavg()[0]
            t, cpu = time.perf_counter(), time.process_time()
            tables[kernel], meta = lagrangian_fields(ds, {6.0: info}, 1.0, threads=threads,
                                                     kernel=kernel)
            wall, cpu = time.perf_counter() - t, time.process_time() - cpu
            assert meta["rows"] == rows
            results[(kernel, threads)].append((wall, cpu, load))
            print(f"  {kernel} threads={threads}: {rows / wall / 1e6:.3f} M rows/s wall, "
                  f"{cpu / rows * 1e9:.0f} CPU ns/row (load {load:.1f})")
    medians = {}
    for (kernel, threads), r in results.items():
        wall = statistics.median(w for w, _, _ in r)
        cpu = statistics.median(c for _, c, _ in r)
        loads = [ld for _, _, ld in r]
        medians[(kernel, threads)] = wall
        print(f"lagrangian_fields {kernel} threads={threads}: median {rows / wall / 1e6:.3f} M "
              f"rows/s wall, {cpu / rows * 1e9:.0f} CPU ns/row, {rows / cpu / 1e6:.3f} M "
              f"rows/CPU-s (load {min(loads):.1f}-{max(loads):.1f})")
    print(f"native / reference at 2 threads: "
          f"{medians[('reference', 2)] / medians[('native', 2)]:.1f}x (median wall)")
    a, b = (tables[k]["deformation_lagrangian"].to_numpy() for k in ("native", "reference"))
    both = np.isfinite(a) & np.isfinite(b) & (b != 0)
    worst = float(np.max(np.abs(a[both] / b[both] - 1.0), initial=0.0))
    print(f"native vs reference: max relative difference of deformation_lagrangian {worst:.1e} "
          f"({both.sum()} cells)")

    frames = ref.iter_frames(ds.files("grains", 6.0)[:1])
    (_, _, p, _), (_, _, q, _) = next(frames), next(frames)
    p0, p1 = p / info.mean_diameter, q / info.mean_diameter
    for name, fit, kw in (("native threads=1", affine_step, {"threads": 1}),
                          ("native threads=2", affine_step, {"threads": 2}),
                          ("reference", ref.affine_step, {})):
        times = []
        for _ in range(max(5, args.repeat)):
            t = time.perf_counter()
            fit(p0, p1, **kw)
            times.append(time.perf_counter() - t)
        med = float(np.median(times))
        print(f"affine_step {name} ({len(p0)} grains): median {med * 1e3:.2f} ms, "
              f"{len(p0) / med / 1e6:.3f} M rows/s (load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
