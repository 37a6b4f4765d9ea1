"""`drumrheo validate`: drumrheo run at a reference dataset's settings, both analysed alike.

The reference's settings come from the dataset itself: its ``config.toml`` when drumrheo wrote it,
else the ``config`` object of its files' ``drumrheo`` metadata in the form of the LMGC90 reference
(``/work/shared/reference``: N, r_min/r_max, restitution and friction coefficients, dt, θ, the
NLGS settings, settle time, transient turns). drumrheo runs that campaign with ``runs``
realisations (seeds differ: `drumrheo.config.run_seed`) through the normal `simulate` path; every
run of both datasets is then analysed alone by `drumrheo.analysis.analyze` and reduced by
`drumrheo.report.comparison`, so a one-run reference is set against the run-to-run spread.

Where the two protocols cannot be the same, the notes of the output say so (drumrheo switches the
drum on at once after settling at rest where LMGC90 tilts the deposit and ramps the speed; the
transient turn is there to forget the start).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from drumrheo.config import load_config
from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.paths import config_path, rpm_label
from drumrheo.errors import ConfigError, SimulationError

#: The reference shipped with the study's machine; ``DRUMRHEO_REFERENCE`` overrides it.
DEFAULT_REFERENCE = Path(
    os.environ.get("DRUMRHEO_REFERENCE", "/work/shared/reference/lmgc90-n1000-4rpm"))
REPORT_FILE = "validation.md"
JSON_FILE = "validation.json"
#: Gravity of drumrheo's engine (docs/physics.md §1), m/s².
GRAVITY = 9.81


def _need(settings: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in settings or settings[key] is None:
        raise ConfigError(f"reference metadata: {where}{key} missing (needed to run drumrheo "
                          "at the reference's settings)")
    return settings[key]


def config_from_metadata(meta: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """A drumrheo config (partial, onto ``paper``) from a foreign run's ``drumrheo`` metadata in
    the form of the LMGC90 reference, and notes on what cannot be matched."""
    cfg = _need(meta, "config", "")
    if not isinstance(cfg, Mapping):
        raise ConfigError("reference metadata: config is not an object")
    solver = _need(cfg, "solver", "config.")
    notes: list[str] = []
    gravity = float(meta.get("gravity", GRAVITY))
    if abs(gravity - GRAVITY) > 1e-9:
        raise ConfigError(f"reference metadata: gravity = {gravity}: allowed {GRAVITY} "
                          "(drumrheo's engine)")
    dist = cfg.get("radius_distribution", "uniform")
    if dist != "uniform":
        raise ConfigError(f"reference metadata: config.radius_distribution = {dist!r}: allowed "
                          "'uniform' (drumrheo draws diameters uniformly)")
    norm = str(solver.get("norm", "Quad")).strip()
    if norm != "Quad":
        raise ConfigError(f"reference metadata: config.solver.norm = {norm!r}: allowed 'Quad'")
    turns = float(cfg.get("turns_record", 1.0))
    if turns != 1.0:
        raise ConfigError(f"reference metadata: config.turns_record = {turns}: allowed 1 "
                          "(drumrheo records one turn)")
    every = int(_need(solver, "gs_it1", "config.solver."))
    cap = int(_need(solver, "max_sweeps_per_step", "config.solver."))
    if every <= 0 or cap % every:
        raise ConfigError(f"reference metadata: config.solver.max_sweeps_per_step = {cap}: "
                          f"allowed a multiple of gs_it1 = {every}")
    r_min = float(_need(cfg, "r_min", "config."))
    r_max = float(_need(cfg, "r_max", "config."))
    d_mean = r_min + r_max
    e_n = float(_need(cfg, "restitution_normal", "config."))
    transient = float(_need(cfg, "turns_transient", "config."))
    out: dict[str, Any] = {
        "preset": "paper",
        "drum": {"radius": float(_need(cfg, "drum_radius", "config.")),
                 "rpm": [float(_need(meta, "rpm", ""))]},
        "grains": {"n": int(_need(cfg, "N", "config.")), "fill": None, "d_min": 2.0 * r_min,
                   "d_max": 2.0 * r_max, "density": float(_need(cfg, "density", "config."))},
        "contact": {"e_n": e_n, "e_n_wall": e_n,
                    "e_t": float(_need(cfg, "restitution_tangential", "config.")),
                    "mu": float(_need(cfg, "friction_grain_grain", "config.")),
                    "mu_wall": float(_need(cfg, "friction_grain_wall", "config."))},
        "solver": {"dt": float(_need(cfg, "dt", "config.")),
                   "theta": float(_need(cfg, "theta", "config.")),
                   "tol": float(_need(solver, "tol", "config.solver.")),
                   "check_every": every, "max_checks": cap // every,
                   "relaxation": float(solver.get("relax", 1.0)),
                   "alert_d": float(_need(solver, "alert_distance", "config.solver."))
                   / d_mean},
        "protocol": {"n_frames": int(_need(meta, "n_frames", "")),
                     "transient_turns": transient,
                     "settle_min_s": float(cfg.get("t_settle", 0.2))},
    }
    if cfg.get("t_ramp"):
        notes.append(f"the reference ramps the drum up over {cfg['t_ramp']} s after a "
                     f"{cfg.get('t_settle')} s settle of a deposit tilted by "
                     f"{cfg.get('tilt_deg', 0)}°; drumrheo settles a lattice packing at rest (at "
                     "least settle_min_s, until its kinetic-energy criterion) and switches the "
                     "drum on at once; both then turn "
                     f"{transient:g} transient turn(s) before recording")
    if not cfg.get("detection_every_step", True):
        notes.append("the reference does not detect contacts every step; drumrheo does")
    return out, notes


def reference_config(ds: Dataset) -> tuple[dict[str, Any], list[str]]:
    """The config to run drumrheo with, at the reference's settings, and notes."""
    if config_path(ds.root).exists():
        config = load_config(config_path(ds.root), drum={"rpm": ds.speeds})
        return config, []
    rpm, run = ds.complete_runs[0]
    partial, notes = config_from_metadata(ds.metadata(rpm, run))
    partial["drum"]["rpm"] = ds.speeds
    return load_config(partial), notes


def analyse_each_run(ds: Dataset, rpm: float, where: Path, label: str,
                     say: Callable[[str], None]) -> list[Any]:
    from drumrheo.analysis import analyze
    from drumrheo.report.comparison import measure_run

    out = []
    for run in ds.runs_of(rpm):
        results = where / f"rpm={rpm_label(rpm)}" / f"run={run}"
        say(f"analysing {label} rpm={rpm_label(rpm)} run={run} alone")
        analyze(ds.subset([(rpm, run)]), results, figures=False)
        out.append(measure_run(ds, rpm, run, results, f"{label} run {run}"))
    return out


def validate(
    reference: str | Path | None = None,
    out: str | Path = "drumrheo-validate",
    *,
    runs: int = 4,
    seed: int | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> Path:
    """Run drumrheo at the reference's settings, compare; return the Markdown report's path.

    ``OUT/drumrheo`` holds the simulated dataset (complete runs are reused on a rerun),
    ``OUT/analysis/{reference,drumrheo}/rpm=…/run=…`` each run's own analysis, ``OUT/validation
    .json`` every number, ``OUT/validation.md`` the tables and ``OUT/validation-rpm=….png``
    the figure of each speed."""
    from drumrheo.report.comparison import compare
    from drumrheo.report.comparison_view import comparison_figure, markdown
    from drumrheo.report.results import write_json
    from drumrheo.sim.ensemble import simulate

    def say(msg: str) -> None:
        if progress:
            print(f"drumrheo validate: {msg}", file=sys.stderr, flush=True)

    if runs < 1:
        raise ConfigError(f"runs = {runs}: allowed >= 1")
    ref_dir = Path(reference) if reference is not None else DEFAULT_REFERENCE
    ref = open_dataset(ref_dir)
    config, notes = reference_config(ref)
    config["protocol"]["runs"] = runs
    if seed is not None:
        config["protocol"]["seed"] = seed
    root = Path(out)
    sim_dir = root / "drumrheo"
    say(f"simulating {runs} run(s) per speed at the settings of {ref_dir} into {sim_dir}")
    t0 = time.perf_counter()
    summary = simulate(config, sim_dir, workers=workers, progress=progress)
    t_sim = time.perf_counter() - t0
    if not summary.ok:
        first = summary.failed[0]
        raise SimulationError(f"{len(summary.failed)} run(s) failed ({first.label}: "
                              f"{first.error}); complete runs are kept in {sim_dir}")
    sim = open_dataset(sim_dir)
    engine = str(next((m.get("engine") for m in ref.runs if m.get("engine")), ref_dir.name))
    result: dict[str, Any] = {"reference": str(ref_dir), "reference_engine": engine,
                              "config": config, "notes": notes, "speeds": {},
                              "simulate_s": t_sim,
                              "run_wall_s": {r.label: r.wall_s for r in summary.results
                                             if r.status == "done"}}
    sections = []
    for rpm in ref.speeds:
        mine = analyse_each_run(sim, rpm, root / "analysis" / "drumrheo", "drumrheo", say)
        theirs = analyse_each_run(ref, rpm, root / "analysis" / "reference", "reference", say)
        cmp = compare(theirs, mine)
        result["speeds"][rpm_label(rpm)] = cmp
        png = f"validation-rpm={rpm_label(rpm)}.png"
        comparison_figure(cmp, root / png, engine, "drumrheo",
                          f"{engine} vs drumrheo, {rpm_label(rpm)} rpm, N = "
                          f"{config['grains']['n']}")
        sections.append(markdown(cmp, engine, "drumrheo", f"{rpm_label(rpm)} rpm", png))
    write_json(root / JSON_FILE, result)
    head = [f"# drumrheo against {engine}", "",
            f"Reference: `{ref_dir}`. drumrheo: {runs} run(s) per speed at the same settings "
            f"(`{sim_dir}/config.toml`), simulated in {t_sim:.0f} s.", ""]
    head += [f"- {n}" for n in notes] + ([""] if notes else [])
    path = root / REPORT_FILE
    path.write_text("\n".join(head + sections))
    return path
