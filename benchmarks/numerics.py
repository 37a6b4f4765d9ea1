"""Numerics independence (issue 10, item 2): do the study's outputs move when the solver
tolerance is tightened or the time step halved?

    python benchmarks/numerics.py --preset quick --rpm 12 --runs 2 \
        --variant solver.tol=1.666e-4 --variant solver.dt=1.25e-4 [--out DIR] [--workers 2]

The base campaign (the preset at one speed, ``--runs`` runs) and one campaign per variant (the
same config and seeds with one or more settings changed, ``section.key=value[,section.key=
value]``) are simulated into ``OUT/<name>`` (complete runs are reused on a rerun). Each run is
analysed alone, exactly as `drumrheo validate` analyses each side, and every variant is set
against the base with the same comparison: the scalars (surface angle, flowing layer, creep
length, overlaps, sweeps, fits), u_x(z) and ν(z) at x = 0 and the curves binned in I, each
difference in units of the run-to-run standard deviation pooled over both sides. A base that
already holds complete runs of the same config and seeds (another campaign's, copied or
hard-linked into ``OUT/base`` with a config.toml of this speed) is reused as it is.
``OUT/numerics.md`` holds the tables, ``OUT/numerics.json`` every number,
``OUT/numerics-<name>.png`` the overlays.

``--variant-runs N`` gives the variants fewer runs than the base (the first N seeds of the base's)
when a variant costs many times the base; the difference is then read against the base's scatter
alone. ``--only NAME`` simulates that one campaign and stops, so that the base and a variant can run
side by side in two processes (one worker each); a last call without ``--only`` reuses both and
writes the comparison.

``--branch-turns T`` starts every variant run from its base run's state T turns before the end
of the transient (the base runs stop there once, keep that checkpoint in ``OUT/branch-points``
and go on to the end, bit for bit as uninterrupted): the variant solves the last T turns of the
transient and the recorded turn under its own settings (`drumrheo.sim.runner.run_one`'s
``branch_from``; only ``[solver]`` may differ, not ``dt``). For a tight tolerance, whose first
avalanche costs hours on the paper drum, this measures the steady flow under the tight setting
after T turns to adapt; the manifests' ``branched_from`` say where each run started.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import polars as pl

from drumrheo.config import load_config, run_seed, steps_per_frame
from drumrheo.data.dataset import open_dataset
from drumrheo.data.manifest import complete_manifest, read_manifest
from drumrheo.data.paths import checkpoint_path, manifest_path, run_dir
from drumrheo.errors import ConfigError
from drumrheo.report.comparison import compare
from drumrheo.report.comparison_view import comparison_figure, markdown
from drumrheo.sim.ensemble import simulate
from drumrheo.sim.runner import branch_point, branched_runs, prepare_output
from drumrheo.validation import analyse_each_run


def parse_variant(spec: str) -> dict[str, dict[str, Any]]:
    """``solver.tol=1e-5,solver.dt=1.25e-4`` as nested overrides (values parsed as JSON, so
    numbers are numbers)."""
    out: dict[str, dict[str, Any]] = {}
    for item in spec.split(","):
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise ConfigError(f"--variant {spec!r}: expected section.key=value[,...]")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        out.setdefault(section, {})[name] = parsed
    return out


def variant_name(overrides: dict[str, dict[str, Any]]) -> str:
    return "_".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                    for section in overrides.values() for k, v in section.items())


def branch_points(base: dict[str, Any], out: Path, rpm: float, turns: float, points: Path,
                  workers: int | None, say: Any) -> None:
    """The base runs' states ``turns`` before the end of their transients, where the variants
    start, made once (each base run resumes from it afterwards)."""
    transient = float(base["protocol"]["transient_turns"])
    if not 0 < turns <= transient:
        raise ConfigError(f"--branch-turns must be in (0, {transient:g}] (the transient's "
                          f"turns), got {turns:g}")
    branch_steps = round(turns * int(base["protocol"]["n_frames"]) * steps_per_frame(base, rpm))
    wanted = []
    for run in range(int(base["protocol"]["runs"])):
        if checkpoint_path(points, rpm, run).exists():
            continue
        if complete_manifest(out, rpm, run) is not None:
            raise ConfigError(f"base run {run} is complete but has no branch point in {points}: "
                              "remove it from the base or drop --branch-turns")
        wanted.append(run)
    if not wanted:
        return
    prepare_output(out, base)
    seeds = [run_seed(int(base["protocol"]["seed"]), rpm, run) for run in wanted]
    targets = [checkpoint_path(points, rpm, run) for run in wanted]
    parallel = min(len(wanted), workers or 2)
    with ProcessPoolExecutor(max_workers=parallel) if parallel > 1 else nullcontext() as pool:
        mapper = pool.map if pool is not None else map
        steps = mapper(functools.partial(branch_point, base, out, rpm,
                                         steps_before_recording=branch_steps),
                       wanted, seeds, targets)
        for run, step in zip(wanted, steps, strict=True):
            say(f"base run {run}: branch point at step {step}")


def stats_rows(root: Path, rpm: float, run: int) -> pl.DataFrame:
    """The run's stats table (settling, transient and recording rows), in step order."""
    return pl.read_parquet(run_dir(root, "stats", rpm, run) / "*.parquet").sort("step")


STATS_PANELS = (
    ("sweeps_mean", "NLGS sweeps a step (mean over the row)"),
    ("max_overlap_d", "largest overlap of the row (fraction of d)"),
    ("surface_angle_deg", "bed-centroid angle (°)"),
    ("wall_torque", "torque on the drum (N·m per m)"),
)


def branch_figure(out: Path, name: str, rpm: float, runs: int, path: Path) -> Path:
    """The stats rows of each base run and its branched variant from the branch point on: what
    the variant solver changes, and how long its flow takes to adapt (the recording starts at
    the dotted line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(STATS_PANELS), 1, figsize=(10, 11), sharex=True,
                             layout="constrained")
    for run in range(runs):
        manifest = read_manifest(manifest_path(out / name, rpm, run)) or {}
        start = int((manifest.get("branched_from") or {}).get("step", 0))
        recording = int(manifest.get("steps", 0)) - int(manifest.get("n_frames", 0)) * int(
            manifest.get("steps_per_frame", 0))
        for side, colour, style in (("base", "k", "--"), (name, "tab:orange", "-")):
            rows = stats_rows(out / side, rpm, run).filter(pl.col("step") > start)
            for ax, (column, _) in zip(axes, STATS_PANELS, strict=True):
                ax.plot(rows["t"], rows[column], color=colour, ls=style, lw=0.8,
                        label=f"{side}, run {run}")
        dt = float(manifest.get("dt", 0.0))
        for ax in axes:
            ax.axvline(recording * dt, color="grey", ls=":", lw=1)
    for ax, (_, label) in zip(axes, STATS_PANELS, strict=True):
        ax.set_ylabel(label, fontsize=8)
    axes[0].legend(fontsize=7, ncols=2)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{rpm:g} rpm: base and {name} from the branch point "
                 "(recording from the dotted line)", fontsize=10)
    # Thousands of rows a line: at 80 dpi the figure stays a few hundred kB.
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick",
                   help="a shipped preset or a TOML configuration file (default: quick)")
    p.add_argument("--rpm", type=float, required=True)
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--variant", action="append", required=True,
                   help="section.key=value[,section.key=value] (repeatable)")
    p.add_argument("--out", type=Path, default=Path("drumrheo-numerics"))
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--variant-runs", type=int, default=None,
                   help="runs per variant (default: --runs), the first of the base's seeds")
    p.add_argument("--only", default=None,
                   help="simulate only this campaign (base or a variant's name) and stop")
    p.add_argument("--branch-turns", type=float, default=None,
                   help="start the variants from the base's state this many turns before the "
                        "end of the transient")
    args = p.parse_args(argv)
    try:
        variants = [parse_variant(v) for v in args.variant]
        base = load_config(args.preset, drum={"rpm": [args.rpm]},
                           protocol={"runs": args.runs})
        variant_runs = args.runs if args.variant_runs is None else args.variant_runs
        if not 1 <= variant_runs <= args.runs:
            raise ConfigError(f"--variant-runs must be in 1..{args.runs} (--runs), "
                              f"got {variant_runs}")
        configs = {"base": base}
        for v in variants:
            overrides = copy.deepcopy(v)
            overrides.setdefault("protocol", {}).setdefault("runs", variant_runs)
            configs[variant_name(v)] = load_config(copy.deepcopy(base), **overrides)
        if args.only is not None and args.only not in configs:
            raise ConfigError(f"--only must be one of {', '.join(configs)}, got {args.only!r}")
    except ConfigError as err:
        print(f"numerics: {err}", file=sys.stderr)
        return 2

    def say(msg: str) -> None:
        print(f"numerics: {msg}", file=sys.stderr, flush=True)

    measured: dict[str, Any] = {}
    cost: dict[str, float] = {}
    points = args.out / "branch-points"
    if args.branch_turns is not None and args.only in (None, "base"):
        t0 = time.perf_counter()
        try:
            branch_points(base, args.out / "base", args.rpm, args.branch_turns, points,
                          args.workers, say)
        except ConfigError as err:
            say(str(err))
            return 2
        cost["base to the branch points"] = time.perf_counter() - t0
    elif args.branch_turns is not None:
        missing = [k for k in range(variant_runs)
                   if not checkpoint_path(points, args.rpm, k).is_file()]
        if missing:
            say(f"--branch-turns: no branch point for run(s) {missing} in {points}: run the base "
                "first (without --only, or with --only base)")
            return 2
    for name, config in configs.items():
        if args.only is not None and name != args.only:
            continue
        t0 = time.perf_counter()
        run_fn = (branched_runs(points) if args.branch_turns is not None and name != "base"
                  else None)
        summary = simulate(config, args.out / name, workers=args.workers, run_fn=run_fn)
        cost[name] = time.perf_counter() - t0
        if not summary.ok:
            say(f"{name}: {len(summary.failed)} run(s) failed: {summary.failed[0].error}")
            return 1
        if args.only is not None:
            say(f"{name}: simulated in {cost[name]:.0f} s; rerun without --only to compare")
            return 0
        ds = open_dataset(args.out / name)
        measured[name] = analyse_each_run(ds, args.rpm, args.out / "analysis" / name, name, say)
    result: dict[str, Any] = {"preset": args.preset, "rpm": args.rpm, "runs": args.runs,
                              "variant_runs": variant_runs, "branch_turns": args.branch_turns,
                              "configs": configs, "simulate_s": cost, "variants": {}}
    runs_said = (f"{args.runs} run(s) each" if variant_runs == args.runs
                 else f"{args.runs} base run(s), {variant_runs} per variant")
    if args.branch_turns is not None:
        runs_said += (f"; the variants start from the base's state {args.branch_turns:g} turn "
                      "before the end of the transient")
    sections = [f"# Numerics independence: {args.preset} preset, {args.rpm:g} rpm, "
                f"{runs_said}", ""]
    for name in configs:
        if name == "base":
            continue
        cmp = compare(measured["base"], measured[name])
        result["variants"][name] = cmp
        png = f"numerics-{name}.png"
        comparison_figure(cmp, args.out / png, "base", name,
                          f"{args.preset}, {args.rpm:g} rpm: base vs {name}")
        sections.append(markdown(cmp, "base", name, f"{name} against the base", png))
        if args.branch_turns is not None:
            branch_png = f"numerics-{name}-branch.png"
            branch_figure(args.out, name, args.rpm, variant_runs, args.out / branch_png)
            sections.append(f"![{name}: the stats rows from the branch point]({branch_png})\n")
    (args.out / "numerics.json").write_text(json.dumps(result, indent=1, default=str))
    (args.out / "numerics.md").write_text("\n".join(sections))
    say(f"wrote {args.out / 'numerics.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
