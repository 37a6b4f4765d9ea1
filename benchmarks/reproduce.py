"""Benchmark of the main job.

    python benchmarks/reproduce.py quick [--out DIR] [--workers N]

``quick`` times ``drumrheo reproduce --preset quick`` end to end in a fresh process (from an empty
output directory, so nothing is resumed) and prints the stages from ``results/reproduce.json``.

The cost of the paper campaign is benchmarks/campaign_cost.py's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def quick(out: Path | None, workers: int | None) -> dict:
    root = Path(tempfile.mkdtemp(prefix="drumrheo-bench-")) if out is None else out
    target = root / "drumrheo-quick"
    shutil.rmtree(target, ignore_errors=True)
    cmd = [sys.executable, "-m", "drumrheo", "reproduce", "--preset", "quick", "--out",
           str(target), "--no-progress"]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"reproduce failed ({done.returncode}):\n{done.stderr[-3000:]}")
    timing = json.loads((target / "results" / "reproduce.json").read_text())
    html = (target / "results" / "report.html").read_text()
    result = {
        "command": " ".join(cmd[1:]),
        "wall_s": wall,
        "simulate_s": timing["simulate_s"],
        "analyze_s": timing["analyze_s"],
        "startup_s": wall - timing["total_s"],
        "runs": timing["runs"],
        "run_wall_s": timing["run_wall_s"],
        "figures_in_report": html.count('<img alt="fig'),
        "cores": len(os.sched_getaffinity(0)),
        "load_1min_after": os.getloadavg()[0],
        "out": str(target),
    }
    print(f"drumrheo reproduce --preset quick: {wall:.1f} s wall "
          f"(simulate {timing['simulate_s']:.1f} s for {timing['runs']} runs, "
          f"analyze + figures + report {timing['analyze_s']:.1f} s, "
          f"process start {result['startup_s']:.1f} s); "
          f"{result['figures_in_report']} figures in the report; "
          f"issue 10 budget 180 s -> ratio {wall / 180:.2f}")
    for label, s in sorted(timing["run_wall_s"].items()):
        print(f"  {label}: {s:.1f} s")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    q = sub.add_parser("quick")
    q.add_argument("--out", type=Path)
    q.add_argument("--workers", type=int)
    args = parser.parse_args()
    quick(args.out, args.workers)


if __name__ == "__main__":
    main()
