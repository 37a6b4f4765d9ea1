"""Benchmark of the recorder: the cost of writing the dataset, as a ratio of the same run
without recording, and the bytes per grain-frame on disk.

    python benchmarks/recording.py [--dir DIR] [--skip-paper] [--paper-frames 10]

Two cases:

* ``quick``: the quick preset as shipped (390 disks, 12 rpm, 100 frames over one turn, 50 steps
  apart), one whole run of the protocol through `drumrheo.sim.runner.run_one`. The quick
  preset's step
  (1 ms) does not divide one turn into 400 frames, so this case records its own 100.
* ``paper``: the paper drum (7183 disks, 6 rpm, dt = 0.5 ms, 400 frames per turn = a frame every
  50 steps) — but a whole turn is 20 000 steps, hours on this machine, so the run is SHORTENED:
  settling is cut to 10 steps, no transient, and the run is stopped after the first part of
  ``--paper-frames`` frames (a few hundred steps). The bed is still falling into place then, so
  its steps are cheaper than in steady flow (fewer contacts, fewer sweeps) and the overhead ratio
  is an upper bound of the steady-flow one.

For each case two ratios are printed:

* ``internal``: recording-phase wall time / (the same minus the time spent in records: per-grain
  records, Parquet encoding, part close, checkpoints at part close), both measured in the run;
* ``whole-run CPU time``: CPU seconds of the whole run (settling, transient, recording, records)
  / CPU seconds of the same whole run replayed without recording — less sensitive than wall time
  to the other jobs of a shared machine;
* ``replay``: recording-phase wall time / wall time of exactly the same steps replayed without
  any recording (`drumrheo.Simulation` from the same config and seed: settle, spin up, transient,
  then the timed steps; the trajectory is bit-identical). On a shared machine this one carries the
  noise of two separately timed runs.

Bytes per grain-frame = bytes of the grains files / rows (one row per grain per frame); raw data
is 94 B per row (2 × u32, f32, 10 × f64, u16 … as in docs/dataset.md).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from pathlib import Path
from typing import Any

from drumrheo.config import load_config, run_seed
from drumrheo.sim.engine import Simulation
from drumrheo.sim.runner import run_one


def replay_seconds(config: dict[str, Any], rpm: float, seed: int,
                   summary: dict[str, Any]) -> tuple[float, float]:
    """Wall seconds of the recording phase's steps, replayed without recording, and CPU
    seconds of the whole replayed run."""
    cpu0 = time.process_time()
    sim = Simulation(config, seed=seed)
    settled = sim.settle()
    if settled["steps"] != summary["settle"]["steps"]:
        raise AssertionError(f"replay settled in {settled['steps']} steps, run in "
                             f"{summary['settle']['steps']}")
    sim.set_rpm(rpm)
    sim.advance(int(summary["transient_steps"]))
    steps = int(summary["solver"]["recording"]["steps"])
    t0 = time.perf_counter()
    sim.advance(steps)
    return time.perf_counter() - t0, time.process_time() - cpu0


def measure(name: str, config: dict[str, Any], rpm: float, out: Path,
            stop_after_frames: int | None) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    seed = run_seed(int(config["protocol"]["seed"]), rpm, 0)

    def progress(report: dict[str, Any]) -> str | None:
        if stop_after_frames is not None and report["frames"] >= stop_after_frames:
            return "stop"
        return None

    t0, cpu0 = time.perf_counter(), time.process_time()
    summary = run_one(config, out, rpm, 0, seed=seed, progress=progress)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    timings = summary["timings"]
    record_s, writing_s = float(timings["recording_s"]), float(timings["writing_s"])
    plain_s, plain_cpu = replay_seconds(config, rpm, seed, summary)
    grains = summary["files"]["grains"]
    total_bytes = sum(p.stat().st_size for p in out.rglob("*.parquet"))
    result = {
        "case": name,
        "rpm": rpm,
        "n_grains": summary["n_grains"],
        "frames": summary["frames"],
        "steps_per_frame": summary["steps_per_frame"],
        "recording_steps": summary["solver"]["recording"]["steps"],
        "sweeps_mean_recording": summary["solver"]["recording"]["sweeps_sum"]
        / max(summary["solver"]["recording"]["steps"], 1),
        "run_wall_s": wall,
        "recording_s": record_s,
        "writing_s": writing_s,
        "replay_without_recording_s": plain_s,
        "ratio_internal": record_s / max(record_s - writing_s, 1e-12),
        "ratio_replay": record_s / plain_s,
        "run_cpu_s": cpu,
        "replay_cpu_s": plain_cpu,
        "ratio_cpu_whole_run": cpu / plain_cpu,
        "grain_rows": grains["rows"],
        "grain_bytes": grains["bytes"],
        "bytes_per_grain_frame": grains["bytes"] / max(grains["rows"], 1),
        "all_tables_bytes_per_grain_frame": total_bytes / max(grains["rows"], 1),
        "shortened": stop_after_frames is not None,
    }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dir", type=Path, default=Path("/tmp/drumrheo-bench-rec"))
    parser.add_argument("--skip-paper", action="store_true")
    parser.add_argument("--paper-frames", type=int, default=10)
    parser.add_argument("--json", type=Path,
                        default=Path(__file__).parent / "out"
                        / f"recording-{platform.node() or 'host'}.json")
    args = parser.parse_args()
    results = []
    quick = load_config("quick")
    results.append(measure("quick", quick, float(quick["drum"]["rpm"][0]), args.dir / "quick",
                           None))
    if not args.skip_paper:
        k = int(args.paper_frames)
        paper = load_config("paper", drum={"rpm": [6.0]},
                            protocol={"settle_min_s": 0.005, "settle_max_s": 0.005,
                                      "transient_turns": 0.0, "frames_per_part": k})
        results.append(measure("paper (shortened)", paper, 6.0, args.dir / "paper", k))
    for r in results:
        print(f"{r['case']}: {r['n_grains']} grains, {r['frames']} frames "
              f"({r['steps_per_frame']} steps apart, {r['recording_steps']} recording steps, "
              f"{r['sweeps_mean_recording']:.0f} sweeps/step)")
        print(f"  recording phase {r['recording_s']:.2f} s, of which records "
              f"{r['writing_s']:.3f} s; same steps without recording "
              f"{r['replay_without_recording_s']:.2f} s")
        print(f"  overhead ratio: internal {r['ratio_internal']:.3f}, "
              f"replay {r['ratio_replay']:.3f}, whole-run CPU time {r['ratio_cpu_whole_run']:.3f} "
              "(target <= 1.10)")
        print(f"  grains on disk: {r['bytes_per_grain_frame']:.1f} B per grain-frame "
              f"({r['grain_bytes']:,} B for {r['grain_rows']:,} rows; all tables "
              f"{r['all_tables_bytes_per_grain_frame']:.1f} B per grain-frame)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(f"results: {args.json}")


if __name__ == "__main__":
    main()
