"""`drumrheo reproduce`: the whole study in one call — simulate, analyze, figures, report.

Each stage is the public function a notebook would call (`drumrheo.sim.ensemble.simulate`,
`drumrheo.analysis.analyze`),
so this module only chains them, stops when a run failed (a report over part of an ensemble would
silently change its statistics), and records how long each stage took. Rerunning after a failure
or Ctrl-C resumes: complete runs are skipped.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from drumrheo.config import ConfigSource, load_config, preset_names
from drumrheo.data.paths import results_path
from drumrheo.errors import ConfigError, SimulationError


def _say(progress: bool, message: str) -> None:
    if progress:
        print(f"drumrheo reproduce: {message}", file=sys.stderr, flush=True)


def reproduce(
    preset: ConfigSource,
    out: str | Path | None = None,
    *,
    scheduler: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    **simulate_options: Any,
) -> Path:
    """Simulate the preset's campaign, analyze it, render figures 1–8; return report.html's path.

    ``preset`` names a shipped preset (``quick``, ``paper``); a TOML path or a config dict works
    too (then ``out`` is required). ``out`` defaults to ``drumrheo-<preset>``; the dataset goes
    there and the analysis to ``OUT/results``. ``scheduler`` and ``workers`` are those of
    `drumrheo.sim.ensemble.simulate`, as are any further keywords (``security``, ``tls_ca_file``,
    ``threads``, …). Raises
    `SimulationError` naming the failed runs if any run failed (the complete ones are kept).
    """
    # The top of the data flow: the simulation, then the analysis of what it wrote (imported
    # here, so that importing drumrheo.sim never pulls in the analysis).
    from drumrheo.analysis import analyze
    from drumrheo.report.results import REPORT_FILE
    from drumrheo.sim.ensemble import simulate

    names = preset_names()
    is_name = isinstance(preset, str) and not preset.endswith(".toml")
    if is_name and preset not in names:
        raise ConfigError(f"preset = {preset!r}: allowed one of {', '.join(names)}")
    if out is None and not is_name:
        raise ConfigError("out: required when the campaign is a config rather than a preset")
    root = Path(out) if out is not None else Path(f"drumrheo-{preset}")
    config = load_config(preset)
    n_runs = len(config["drum"]["rpm"]) * int(config["protocol"]["runs"])
    _say(progress, f"simulating {n_runs} run(s) of preset {preset!r} into {root}")
    t0 = time.perf_counter()
    summary = simulate(config, root, scheduler=scheduler, workers=workers, progress=progress,
                       **simulate_options)
    t_sim = time.perf_counter() - t0
    _say(progress, summary.describe())
    if not summary.ok:
        failed = summary.failed
        first = failed[0]
        raise SimulationError(
            f"{len(failed)} of {len(summary.results)} run(s) failed ({first.label}: "
            f"{first.error}); complete runs are kept in {summary.out}, rerun to retry"
        )
    _say(progress, "analyzing")
    t1 = time.perf_counter()
    results = analyze(summary.out, results_path(summary.out), progress=progress)
    t_ana = time.perf_counter() - t1
    timing = {
        "preset": preset if is_name else config.get("preset"),
        "runs": n_runs,
        "computed": summary.count("done"),
        "skipped": summary.count("skipped"),
        "cluster": summary.cluster,
        "simulate_s": t_sim,
        "analyze_s": t_ana,
        "total_s": time.perf_counter() - t0,
        "run_wall_s": {r.label: r.wall_s for r in summary.results if r.status == "done"},
    }
    (results / "reproduce.json").write_text(json.dumps(timing, indent=1))
    report = results / REPORT_FILE
    _say(progress, f"done in {timing['total_s']:.0f} s")
    return report
