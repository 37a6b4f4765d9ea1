"""What a whole campaign costs on this machine, projected from a short window of flow per speed.

    python benchmarks/campaign_cost.py --preset paper [--steps 200] [--speeds 2,6,12]
        [--spinup-turns 0.2] [--workers 2,16,60] [--state-dir DIR] [--json FILE]

One engine thread, as one Dask worker runs one run. The packing of the campaign's first run is
settled at rest (timed: the settling of every run is counted at this cost), then, at each speed,
the drum turns ``--spinup-turns`` of a turn from that packing (not timed) and ``--steps``
steps are timed one by one. The window is taken in the flowing state because the cost of a step
is the NLGS sweeps it needs, and those differ several-fold between a pile in rigid rotation
(tens of sweeps per step) and the surface flow that the transient and recorded turns are made of
(hundreds): 0.2 turn is past the first avalanche and is the "steady flow" state of issue 11 (the
paper drum 2 s into 6 rpm). Each speed's window gives its wall seconds per step; a run's cost is
then the measured settling plus its transient and recorded steps (the run crate's plan:
``round(transient_turns · n_frames · steps_per_frame)`` and ``n_frames · steps_per_frame``) at
that per-step cost, and the campaign ``runs`` such runs per speed. The wall time on W single-thread
workers is at least the longest run and at least the total over W; the larger of the two is
printed, with which one binds. Both projections are printed: at the measured wall time per step
and at the process CPU time per step (on a machine shared with other jobs the wall time counts
their share of the cores too; idle, the two agree).

``--state-dir`` keeps each speed's spun-up state (named by the campaign identity, the speed, the
seed and the spin-up) so a rerun times the same window without turning the drum again.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any

DEFAULT_WORKERS = (2, 16, 60)


def run_plan(config: dict[str, Any], rpm: float, settle_steps: int) -> dict[str, int]:
    """Steps of one run at ``rpm`` (rust/run/src/protocol/plan.rs `Plan::new`/`total_steps`)."""
    from drumrheo.config import steps_per_frame

    protocol = config["protocol"]
    spf = steps_per_frame(config, rpm)
    per_turn = int(protocol["n_frames"]) * spf
    transient = round(float(protocol["transient_turns"]) * per_turn)
    return {"settling": int(settle_steps), "transient": transient, "recorded": per_turn,
            "steps_per_frame": spf}


def project(plans: dict[str, dict[str, int]], step_wall_s: dict[str, float], settle_wall_s: float,
            runs: int, workers: tuple[int, ...]) -> dict[str, Any]:
    """Core-hours of the campaign and its wall time on each worker count.

    A run costs the measured settling wall time plus (transient + recorded) steps at its speed's
    measured wall time per step; the campaign is ``runs`` runs of every speed."""
    run_s = {rpm: settle_wall_s + (p["transient"] + p["recorded"]) * step_wall_s[rpm]
             for rpm, p in plans.items()}
    total_s = runs * sum(run_s.values())
    longest = max(run_s.values())
    wall = {}
    for w in workers:
        spread = total_s / w
        wall[str(w)] = {"wall_h": max(longest, spread) / 3600.0,
                        "binds": "longest run" if longest >= spread else "total / workers"}
    return {"run_core_h": {rpm: s / 3600.0 for rpm, s in run_s.items()},
            "core_h": total_s / 3600.0, "longest_run_h": longest / 3600.0,
            "wall_on_workers": wall}


def machine() -> dict[str, Any]:
    model = "unknown"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return {"cpu": model, "cores": len(os.sched_getaffinity(0)), "load_1min": os.getloadavg()[0]}


def _spun_up(snapshot: bytes, config: dict[str, Any], rpm: float, spinup_steps: int,
             cache: Path | None) -> Any:
    from drumrheo.sim.engine import Simulation

    if cache is not None and cache.is_file():
        return Simulation.restore(cache.read_bytes(), config)
    sim = Simulation.restore(snapshot, config)
    sim.set_rpm(rpm)
    sim.advance(spinup_steps)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_name(cache.name + f".{os.getpid()}.tmp")
        tmp.write_bytes(sim.save())
        tmp.replace(cache)  # whole or absent for another process reading it
    return sim


def measure_window(sim: Any, steps: int) -> dict[str, Any]:
    """Times ``steps`` steps one by one; sweeps, cap hits and contacts of each."""
    sweeps, capped, contacts = [], 0, []
    wall = cpu = 0.0
    for _ in range(steps):
        t0, c0 = time.perf_counter(), time.process_time()
        sim.advance(1)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        s = sim.stats
        sweeps.append(int(s["sweeps"]))
        capped += not bool(s["converged"])
        contacts.append(int(s["active_contacts"]))
    return {"steps": steps, "wall_s": wall, "wall_s_per_step": wall / steps,
            "cpu_s": cpu, "cpu_s_per_step": cpu / steps,
            "sweeps_mean": statistics.fmean(sweeps), "sweeps_max": max(sweeps),
            "steps_at_cap": capped, "active_contacts_mean": statistics.fmean(contacts),
            "surface_angle_deg": sim.surface_angle_deg()}


def campaign_cost(preset: str = "paper", *, steps: int = 200, speeds: list[float] | None = None,
                  spinup_turns: float = 0.2, workers: tuple[int, ...] = DEFAULT_WORKERS,
                  state_dir: Path | None = None, say: Any = print) -> dict[str, Any]:
    from drumrheo import __version__
    from drumrheo.config import load_config, run_seed
    from drumrheo.data.paths import rpm_label
    from drumrheo.errors import ConfigError
    from drumrheo.sim.engine import Simulation
    from drumrheo.sim.identity import campaign_identity

    if steps < 1:
        raise ConfigError(f"steps = {steps}: allowed an integer >= 1")
    if not spinup_turns >= 0:
        raise ConfigError(f"spinup_turns = {spinup_turns}: allowed a number >= 0")
    overrides: dict[str, Any] = {"solver": {"threads": 1}}
    if speeds is not None:
        overrides["drum"] = {"rpm": [float(r) for r in speeds]}
    config = load_config(preset, **overrides)
    rpms = [float(r) for r in config["drum"]["rpm"]]
    dt = float(config["solver"]["dt"])
    runs = int(config["protocol"]["runs"])
    # the packing of the preset's first run, whichever speeds are measured: runs of a few
    # speeds each (e.g. in parallel) share it and the spun-up states of --state-dir
    first_rpm = float(load_config(preset)["drum"]["rpm"][0])
    seed = run_seed(int(config["protocol"]["seed"]), first_rpm, 0)
    at_start = machine()
    say(f"{at_start['cpu']}, {at_start['cores']} cores, load {at_start['load_1min']:.2f}; "
        f"preset {preset}: {config['grains']['n']} disks, dt {dt:g} s, {runs} runs × "
        f"{len(rpms)} speeds; one engine thread")

    sim = Simulation(config, seed=seed)
    t0, c0 = time.perf_counter(), time.process_time()
    settle = sim.settle()
    settle_wall, settle_cpu = time.perf_counter() - t0, time.process_time() - c0
    say(f"settling (seed {seed}): {settle['steps']} steps ({settle['time']:.3f} s simulated) in "
        f"{settle_wall:.1f} s wall ({settle_cpu:.1f} s CPU)")
    snapshot = sim.save()
    # the cached states belong to one config and one engine version
    ident = hashlib.sha256(json.dumps([campaign_identity(config), __version__],
                                      sort_keys=True).encode()).hexdigest()[:12]

    plans, step_wall, step_cpu, windows = {}, {}, {}, {}
    for rpm in rpms:
        label = rpm_label(rpm)
        spinup_steps = round(spinup_turns * 60.0 / abs(rpm) / dt)
        cache = None if state_dir is None else (
            state_dir / f"campaign-{Path(preset).stem}-{ident}-seed{seed}-{label}rpm-"
                        f"spinup{spinup_turns:g}.state")
        t0 = time.perf_counter()
        run = _spun_up(snapshot, config, rpm, spinup_steps, cache)
        spin_wall = time.perf_counter() - t0
        win = measure_window(run, steps)
        win.update(spinup_steps=spinup_steps, spinup_wall_s=spin_wall,
                   wall_s_per_simulated_s=win["wall_s_per_step"] / dt,
                   cpu_s_per_simulated_s=win["cpu_s_per_step"] / dt)
        windows[label] = win
        step_wall[label] = win["wall_s_per_step"]
        step_cpu[label] = win["cpu_s_per_step"]
        plans[label] = run_plan(config, rpm, int(settle["steps"]))
        say(f"{label} rpm: after {spinup_steps} steps ({spinup_turns:g} turn, {spin_wall:.0f} s "
            f"wall) {steps} steps in {win['wall_s']:.2f} s = "
            f"{win['wall_s_per_simulated_s']:.1f} wall s ({win['cpu_s_per_simulated_s']:.1f} CPU "
            "s) per simulated s; "
            f"{win['sweeps_mean']:.0f} sweeps per step (max {win['sweeps_max']}, "
            f"{win['steps_at_cap']} at the cap), {win['active_contacts_mean']:.0f} active "
            f"contacts, surface {win['surface_angle_deg']:.1f}°")

    proj = project(plans, step_wall, settle_wall, runs, workers)
    proj_cpu = project(plans, step_cpu, settle_cpu, runs, workers)
    at_end = machine()
    for label, p in plans.items():
        say(f"  one run at {label} rpm: {p['settling']} + {p['transient']} + {p['recorded']} "
            f"steps (settling + transient + recorded) ≈ {proj['run_core_h'][label]:.3g} core-h "
            f"({proj_cpu['run_core_h'][label]:.3g} at the CPU time)")
    for name, pr in (("wall time", proj), ("CPU time", proj_cpu)):
        say(f"campaign at the measured {name} per step: {runs} × {len(rpms)} runs ≈ "
            f"{pr['core_h']:.3g} core-h (longest run {pr['longest_run_h']:.3g} h); "
            + "; ".join(f"on {w} workers ≥ {v['wall_h']:.3g} h ({v['binds']} binds)"
                        for w, v in pr["wall_on_workers"].items()))
    say(f"load {at_start['load_1min']:.2f} at start, {at_end['load_1min']:.2f} at end (on an "
        "idle machine wall and CPU time agree; with other jobs the wall time is the larger)")
    return {"preset": preset, "n_grains": int(config["grains"]["n"]), "dt": dt, "runs": runs,
            "seed": seed, "spinup_turns": spinup_turns,
            "settle": {"steps": int(settle["steps"]), "wall_s": settle_wall,
                       "cpu_s": settle_cpu, "settled": bool(settle["settled"])},
            "plans": plans, "windows": windows, "projection": proj, "projection_cpu": proj_cpu,
            "machine": {**at_start, "load_1min_end": at_end["load_1min"]}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="paper",
                        help="a shipped preset or a TOML configuration file (default: paper)")
    parser.add_argument("--steps", type=int, default=200, help="timed steps per speed")
    parser.add_argument("--speeds", help="comma-separated rpm (default: the preset's)")
    parser.add_argument("--spinup-turns", type=float, default=0.2)
    parser.add_argument("--workers", default=",".join(map(str, DEFAULT_WORKERS)))
    parser.add_argument("--state-dir", type=Path, help="keep and reuse the spun-up states here")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    speeds = None if args.speeds is None else [float(s) for s in args.speeds.split(",")]
    result = campaign_cost(args.preset, steps=args.steps, speeds=speeds,
                           spinup_turns=args.spinup_turns,
                           workers=tuple(int(w) for w in args.workers.split(",")),
                           state_dir=args.state_dir)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
