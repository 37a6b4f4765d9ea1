"""The same drum in pymunk, LAMMPS and drumrheo, side by side (issue 11, item 3).

    python benchmarks/peers/run.py --n 1000 [--sim-seconds 0.3] [--spinup 3] [--repeats 3]
        [--only drumrheo,pymunk,lammps] [--pymunk-iterations 20] [--state FILE]
        [--config PRESET|TOML] [--json FILE]

Needs the ``bench`` extra (pymunk, lammps[mpi]); LAMMPS' library needs the venv's lib directory
on LD_LIBRARY_PATH, which this script adds and restarts itself with when it is missing.

drumrheo settles the drum's packing at rest (benchmarks/peers/drum.py says which drum); every
peer starts from that packing with the drum switched on at t = 0 (or, with ``--state``, from a
saved drumrheo state of that drum, positions and velocities: e.g. one that benchmarks/
campaign_cost.py's ``--state-dir`` keeps, already flowing), turns ``--spinup`` simulated
seconds (not timed; at 6 rpm 3 s is 0.3 turn, past the first avalanche of the settled bed), then
runs ``--repeats`` windows of ``--sim-seconds`` each, the peers in turn (window 1 of each, then
window 2 of each, …) so that a change of the machine's load falls on all of them alike. Only the
stepping is timed; frames are sampled every ``--frame-every`` simulated seconds in between.
Prints, per peer: its settings, the median over the windows of wall seconds per simulated
second (and each window's; also process CPU seconds, which the machine's load blurs less),
overlaps mean / p99 / max in % d and the surface angle over every sampled frame, and each ratio
to drumrheo's (the difference, for the angle).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from drum import drum_of, drumrheo_config, overlap_stats, surface_stats

PEERS = ("drumrheo", "pymunk", "lammps")


class DrumrheoDrum:
    name = "drumrheo"

    def __init__(self, sim: Any):
        self.sim = sim
        self.dt = float(sim.config["solver"]["dt"])
        self.threads = 1

    def advance(self, steps: int) -> None:
        self.sim.advance(steps)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self.sim.grains()
        return g["x"], g["y"], g["radius"]

    def settings(self) -> str:
        s = self.sim.config["solver"]
        return (f"NSCD, dt {self.dt:g} s, Quad {s['tol']:g}, ≤ {s['check_every'] * s['max_checks']}"
                f" sweeps")


def _ensure_lammps_libs() -> None:
    lib = str(Path(sys.prefix) / "lib")
    if lib not in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep):
        env = dict(os.environ)
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (lib, env.get("LD_LIBRARY_PATH")) if p)
        os.execve(sys.executable, [sys.executable, *sys.argv], env)


def _say(msg: str) -> None:
    print(msg, flush=True)


def machine() -> dict[str, Any]:
    import subprocess

    model = "unknown"
    out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    for line in out.splitlines():
        if line.startswith("Model name:"):
            model = line.split(":", 1)[1].strip()
    return {"cpu": model, "load_1min": os.getloadavg()[0]}


def peers(n: int, *, sim_seconds: float, spinup: float, repeats: int, frame_every: float,
          only: tuple[str, ...], pymunk_iterations: int, rpm: float = 6.0,
          state: Path | None = None, config_source: str | Path = "paper",
          say: Any = None) -> dict[str, Any]:
    from drumrheo.sim.engine import Simulation

    say = _say if say is None else say
    config, source = drumrheo_config(n, rpm, base=config_source)
    drum = drum_of(config)
    start = machine()
    say(f"{start['cpu']}, load {start['load_1min']:.2f}; drum: {n} disks, R {drum.radius:.5f} m,"
        f" {rpm:g} rpm, drumrheo at {source}")
    if state is None:
        sim = Simulation(config, seed=1)
        t0 = time.perf_counter()
        settle = sim.settle()
        say(f"drumrheo settled the packing in {settle['steps']} steps "
            f"({time.perf_counter() - t0:.0f} s wall); every peer starts from it at rest")
    else:
        sim = Simulation.restore(state.read_bytes(), config)
        if sim.n_grains != n:
            sys.exit(f"--state: {state} holds {sim.n_grains} disks, --n asks for {n}")
        say(f"every peer starts from drumrheo's state {state} (t = {sim.time:.3f} s), "
            "positions and velocities")
    g = sim.grains()
    x, y, r = g["x"].copy(), g["y"].copy(), g["radius"].copy()
    v = None if state is None else np.column_stack([g["vx"], g["vy"], g["omega"]])
    sim.set_rpm(rpm)
    runners: list[Any] = []
    for name in only:
        if name == "drumrheo":
            runners.append(DrumrheoDrum(sim))
        elif name == "pymunk":
            from pymunk_drum import PymunkDrum

            runners.append(PymunkDrum(drum, x, y, r, dt=drum.dt, iterations=pymunk_iterations,
                                      v=v))
        else:
            from lammps_drum import LammpsDrum

            runners.append(LammpsDrum(drum, x, y, r, v))
    for p in runners:
        t0 = time.perf_counter()
        p.advance(round(spinup / p.dt))
        say(f"{p.name}: {p.settings()}; spin-up {spinup:g} s in {time.perf_counter() - t0:.0f} s "
            "wall")
    frames: dict[str, list[Any]] = {p.name: [] for p in runners}
    walls: dict[str, list[float]] = {p.name: [] for p in runners}
    cpus: dict[str, list[float]] = {p.name: [] for p in runners}
    for k in range(repeats):
        for p in runners:
            per_frame = max(1, round(frame_every / p.dt))
            chunks = max(1, round(sim_seconds / (per_frame * p.dt)))
            wall = cpu = 0.0
            for _ in range(chunks):
                t0, c0 = time.perf_counter(), time.process_time()
                p.advance(per_frame)
                wall += time.perf_counter() - t0
                cpu += time.process_time() - c0
                frames[p.name].append(p.frame())
            simulated = chunks * per_frame * p.dt
            walls[p.name].append(wall / simulated)
            cpus[p.name].append(cpu / simulated)
            say(f"  window {k + 1}: {p.name} {walls[p.name][-1]:.1f} wall s "
                f"({cpus[p.name][-1]:.1f} CPU s) per simulated s")
    result: dict[str, Any] = {"n": n, "rpm": rpm, "drumrheo_settings_from": source,
                              "sim_seconds": sim_seconds, "spinup_s": spinup,
                              "repeats": repeats, "start": "settled packing at rest"
                              if state is None else f"drumrheo state {state}", "peers": {}}
    for p in runners:
        row = {"settings": p.settings(), "dt": p.dt, "threads": p.threads,
               "wall_s_per_sim_s": statistics.median(walls[p.name]),
               "wall_s_per_sim_s_windows": walls[p.name],
               "cpu_s_per_sim_s": statistics.median(cpus[p.name]),
               "cpu_s_per_sim_s_windows": cpus[p.name], "frames": len(frames[p.name]),
               **overlap_stats(frames[p.name], drum.mean_diameter),
               **surface_stats(frames[p.name])}
        result["peers"][p.name] = row
    end = machine()
    result["machine"] = {**start, "load_1min_end": end["load_1min"]}
    _print_table(result, say)
    return result


def _print_table(result: dict[str, Any], say: Any) -> None:
    keys = (("wall_s_per_sim_s", "wall s / sim s", "{:.1f}"),
            ("cpu_s_per_sim_s", "CPU s / sim s", "{:.1f}"),
            ("overlap_mean_pct", "overlap mean % d", "{:.2f}"),
            ("overlap_p99_pct", "overlap p99 % d", "{:.2f}"),
            ("overlap_max_pct", "overlap max % d", "{:.2f}"),
            ("surface_angle_deg", "surface angle °", "{:.1f}"),
            ("surface_angle_rms_deg", "angle rms °", "{:.2f}"))
    rows = result["peers"]
    ref = rows.get("drumrheo")
    say(f"\n{result['n']} disks, {result['rpm']:g} rpm, {result['repeats']} × "
        f"{result['sim_seconds']:g} s after {result['spinup_s']:g} s; medians over windows; "
        f"load {result['machine']['load_1min']:.2f} → {result['machine']['load_1min_end']:.2f}")
    say(f"{'':16}" + "".join(f"{name:>22}" for name in rows))
    for key, label, fmt in keys:
        cells = []
        for row in rows.values():
            cell = fmt.format(row[key])
            if ref is not None and row is not ref:
                if key.startswith("surface_angle_deg"):
                    cell += f" ({row[key] - ref[key]:+.1f}°)"
                elif ref[key]:
                    cell += f" ({row[key] / ref[key]:.2f}×)"
            cells.append(f"{cell:>22}")
        say(f"{label:16}" + "".join(cells))
    say("(×: ratio to drumrheo in this run; °: difference of the angle)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=1000, help="disks: 1000 or 7183")
    parser.add_argument("--sim-seconds", type=float, default=0.3, help="per timed window")
    parser.add_argument("--spinup", type=float, default=3.0, help="simulated s before timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--frame-every", type=float, default=0.02, help="simulated s")
    parser.add_argument("--only", default=",".join(PEERS))
    parser.add_argument("--pymunk-iterations", type=int, default=20)
    parser.add_argument("--state", type=Path,
                        help="start every peer from this drumrheo state (Simulation.save bytes)")
    parser.add_argument("--config", default="paper",
                        help="drumrheo's preset or TOML file for any --n but 1000 (the LMGC90 "
                             "reference's settings); default: paper")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    only = tuple(s.strip().lower() for s in args.only.split(","))
    bad = [s for s in only if s not in PEERS]
    if bad:
        sys.exit(f"--only: {bad[0]!r}: allowed a comma-separated subset of {', '.join(PEERS)}")
    if "lammps" in only:
        _ensure_lammps_libs()
    result = peers(args.n, sim_seconds=args.sim_seconds, spinup=args.spinup,
                   repeats=args.repeats, frame_every=args.frame_every, only=only,
                   pymunk_iterations=args.pymunk_iterations, state=args.state,
                   config_source=args.config)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
