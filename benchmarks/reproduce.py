"""Benchmark of the main job and the cost of the paper campaign.

    python benchmarks/reproduce.py quick [--out DIR] [--workers N]
    python benchmarks/reproduce.py paper [--steps 400] [--speeds 2,6,12] [--state FILE]

``quick`` times ``drumrheo reproduce --preset quick`` end to end in a fresh process (from an empty
output directory, so nothing is resumed) and prints the stages from ``results/reproduce.json``.

``paper`` measures the engine on the paper drum (7183 disks, paper solver settings, one thread,
as one Dask worker runs it): the settling of a fresh packing, then ``--steps`` steps of flow at
each speed, and extrapolates to one run per speed (settle + 1 transient turn + 1 recorded turn)
and to the campaign (speeds × runs), in core-hours and in wall hours on a given worker count. A
full paper run is hours of CPU, so this samples the steady flow rather than timing whole runs;
recording adds a frame every 25–150 steps, small next to the NLGS sweeps (see the quick run's
per-run times against its step counts). ``--state`` samples the flow from a saved flowing state
(e.g. benchmarks/out/engine-paper-spinup2.state, the paper drum after 2 s at 6 rpm, which
`cargo bench --bench engine -- paper --spinup 2` writes) instead of from the packing at rest,
whose flow is not yet steady.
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
          f"budget 300 s -> ratio {wall / 300:.2f}")
    for label, s in sorted(timing["run_wall_s"].items()):
        print(f"  {label}: {s:.1f} s")
    return result


def paper(steps: int, speeds: list[float], state: Path | None, workers: int) -> dict:
    from drumrheo.config import load_config, steps_per_frame
    from drumrheo.data.paths import rpm_label
    from drumrheo.sim.engine import Simulation

    config = load_config("paper", drum={"rpm": speeds})
    dt = float(config["solver"]["dt"])
    protocol = config["protocol"]
    runs = int(protocol["runs"])
    sim = Simulation(config, seed=1)
    t0 = time.perf_counter()
    info = sim.settle()
    settle_wall, settle_steps = time.perf_counter() - t0, int(info["steps"])
    print(f"settle: {settle_steps} steps ({settle_steps * dt:.2f} s simulated) in "
          f"{settle_wall:.0f} s wall", flush=True)
    if state is not None:
        # sample the flow from a state that is already flowing (the settled packing at rest
        # needs a good part of a turn before its surface flow, and its cost, are steady)
        sim = Simulation.restore(state.read_bytes(), config)
        print(f"flow sampled from {state} ({sim.n_grains} disks, t = {sim.time:.3f} s)",
              flush=True)
    snapshot = sim.save()
    per_speed = {}
    campaign_core_s = 0.0
    for rpm in speeds:
        run = Simulation.restore(snapshot, config)
        run.set_rpm(rpm)
        run.advance(min(100, steps))  # leave the start-up of the rotation out of the sample
        t0 = time.perf_counter()
        run.advance(steps)
        wall = time.perf_counter() - t0
        wall_per_sim_s = wall / (steps * dt)
        turn_s = 60.0 / abs(rpm)
        sim_s = (float(protocol["transient_turns"]) + 1.0) * turn_s
        steps_frame = steps_per_frame(config, rpm)
        run_core_s = wall_per_sim_s * sim_s + settle_wall
        campaign_core_s += run_core_s * runs
        per_speed[rpm_label(rpm)] = {
            "wall_s_per_simulated_s": wall_per_sim_s,
            "simulated_s_per_run": sim_s,
            "steps_per_frame": steps_frame,
            "run_core_h": run_core_s / 3600.0,
            "sweeps_last_step": run.stats.get("sweeps"),
            "active_contacts": run.stats.get("active_contacts"),
        }
        print(f"{rpm_label(rpm)} rpm: {wall_per_sim_s:.0f} wall s per simulated s "
              f"(sample {steps} steps "
              f"in {wall:.0f} s); one run ({sim_s:.0f} s simulated + settling) ≈ "
              f"{run_core_s / 3600:.2f} core-h", flush=True)
    total_sim = runs * sum((float(protocol["transient_turns"]) + 1.0) * 60.0 / abs(r)
                           for r in speeds)
    result = {
        "n_grains": sim.n_grains,
        "dt": dt,
        "settle_wall_s": settle_wall,
        "settle_steps": settle_steps,
        "speeds": per_speed,
        "runs_per_speed": runs,
        "campaign_simulated_s": total_sim,
        "campaign_core_h": campaign_core_s / 3600.0,
        f"campaign_wall_h_on_{workers}_workers": campaign_core_s / 3600.0 / workers,
        "load_1min_after": os.getloadavg()[0],
    }
    print(f"paper campaign: {len(speeds)} speeds × {runs} runs = {total_sim:.0f} s simulated "
          f"≈ {result['campaign_core_h']:.0f} core-h; ≈ {campaign_core_s / 3600 / workers:.1f} h "
          f"on {workers} single-threaded workers (the longest single run bounds it from below)")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    q = sub.add_parser("quick")
    q.add_argument("--out", type=Path)
    q.add_argument("--workers", type=int)
    p = sub.add_parser("paper")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--speeds", default="2,6,12")
    p.add_argument("--state", type=Path)
    p.add_argument("--workers", type=int, default=64, help="extrapolate the wall time to this")
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    if args.what == "quick":
        result = quick(args.out, args.workers)
        out_json = None
    else:
        speeds = [float(s) for s in args.speeds.split(",")]
        result = paper(args.steps, speeds, args.state, args.workers)
        out_json = args.json
    if out_json is not None:
        out_json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
