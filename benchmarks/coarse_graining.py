"""The kernel coarse-graining pass (drumrheo.fields.coarse.speed_pass): rows per second.

    python benchmarks/coarse_graining.py [--dir D] [--kernels gauss:1,lucy:1] [--cell 1]
                                         [--threads 1,2] [--repeat 3] [--json F]

``--dir`` is a dataset recorded with its contacts (`drumrheo simulate --contacts`); without it the
quick preset's drum is simulated at 12 rpm, one run (about 3 minutes on 2 cores). For each kernel
the pass over every run of the first speed is timed with each thread count, alternating, and the
medians of ``--repeat`` are printed: rows (grain rows + contact rows) per wall second and CPU ns
per row (all threads). The surface pass that gives the analysis frame is not timed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any


def _dataset(where: Path | None) -> Path:
    if where is not None:
        return where
    from drumrheo.sim.ensemble import simulate

    out = Path(tempfile.mkdtemp(prefix="cg-bench-")) / "quick"
    summary = simulate("quick", out, rpm=[12.0], runs=1, contacts=True, workers=1,
                       progress=False)
    assert summary.ok, summary.describe()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path)
    ap.add_argument("--kernels", default="gauss:1,lucy:1")
    ap.add_argument("--cell", type=float, default=1.0)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from drumrheo.data.dataset import open_dataset
    from drumrheo.fields.accumulate import accumulate
    from drumrheo.fields.coarse import speed_pass
    from drumrheo.fields.kernels import parse_kernel

    ds = open_dataset(_dataset(args.dir))
    info = accumulate(ds, args.cell).speeds[ds.speeds[0]]
    threads = [int(t) for t in args.threads.split(",")]
    results: dict[str, Any] = {}
    for label in args.kernels.split(","):
        kernel = parse_kernel(label)
        wall: dict[int, list[float]] = {t: [] for t in threads}
        cpu: dict[int, list[float]] = {t: [] for t in threads}
        rows = 0
        for _ in range(args.repeat):
            for t in threads:
                c0, w0 = time.process_time(), time.perf_counter()
                p = speed_pass(ds, info, [kernel], args.cell, threads=t)
                wall[t].append(time.perf_counter() - w0)
                cpu[t].append(time.process_time() - c0)
                rows = p.grain_rows + p.contact_rows
        results[kernel.label] = {
            "rows": rows,
            **{f"threads={t}": {
                "rows_per_s": rows / statistics.median(wall[t]),
                "cpu_ns_per_row": 1e9 * statistics.median(cpu[t]) / rows,
                "wall_s": wall[t]} for t in threads},
        }
        for t in threads:
            r = results[kernel.label][f"threads={t}"]
            print(f"{kernel.label} cell {args.cell:g} d, threads {t}: {rows} rows, median "
                  f"{r['rows_per_s'] / 1e3:.1f} k rows/s, {r['cpu_ns_per_row']:.0f} CPU ns/row")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
