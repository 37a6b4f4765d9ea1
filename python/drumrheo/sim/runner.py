"""One run of a campaign, start to finish: the single-run building block of `drumrheo.sim.ensemble`.

`run_one` runs (or resumes, or skips) one (rpm, run) of the protocol of docs/physics.md §1 in the
engine (`drumrheo._core.run_protocol`, GIL released while stepping) and writes the run manifest
(`drumrheo.data.paths.manifest_path`) last, atomically, once every Parquet part of the run is in
place. The manifest's ``"complete": true`` is what every reader trusts, so a run killed at any
moment leaves nothing that reads as complete; rerunning resumes it from its checkpoint with
records identical to an uninterrupted run.

`prepare_output` lays out a dataset directory for a campaign and refuses one that holds another
campaign's data (`drumrheo.sim.identity`: an error naming the first differing field). Several
processes (Dask workers) may call it at once on a shared directory: the check-and-update runs
under an exclusive ``flock`` of the directory's config lock and files are replaced atomically.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from drumrheo.config import config_to_toml, load_config, steps_per_frame
from drumrheo.data.manifest import read_manifest, write_atomic
from drumrheo.data.paths import (
    CONFIG_LOCK_NAME,
    DATASET_DIRS,
    checkpoint_path,
    config_path,
    manifest_path,
    rpm_label,
    run_label,
    run_paths,
)
from drumrheo.errors import (
    DISK_FULL_HINT,
    ConfigError,
    DatasetError,
    name_os_errors,
    os_reason,
)
from drumrheo.sim.identity import grow, identity_difference


def _core() -> Any:
    from drumrheo import _core

    return _core


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    import fcntl

    with open(path, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def prepare_output(out: Path, config: Mapping[str, Any]) -> None:
    """Create the dataset directory ``out`` for ``config`` (a resolved campaign config) and
    write ``out/config.toml``, or check that the one there belongs to the same campaign.

    Raises DatasetError (one line) for an unwritable directory or one holding another
    campaign's data, ConfigError for an invalid config. Safe to call from several processes.
    """
    out = Path(out)
    wanted = load_config(dict(config))
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: not a directory (the dataset directory must be one)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".drumrheo-probe-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise DatasetError(
            f"{out}: cannot write the dataset directory ({os_reason(err)})"
        ) from None
    try:
        _prepare_locked(out, wanted)
    except OSError as err:  # config.toml or its lock on a full or failing disk
        raise DatasetError(
            f"{err.filename or config_path(out)}: cannot write ({os_reason(err)})"
        ) from None


def _prepare_locked(out: Path, wanted: dict[str, Any]) -> None:
    cfg_path = config_path(out)
    with _locked(out / CONFIG_LOCK_NAME):
        if not cfg_path.exists():
            found = [d for d in DATASET_DIRS if (out / d).exists()]
            if found:
                raise DatasetError(
                    f"{out}: holds dataset files ({', '.join(found)}) but no config.toml, so "
                    "they cannot be told to belong to this campaign; use another --out"
                )
            write_atomic(cfg_path, config_to_toml(wanted))
            return
        try:
            stored = load_config(cfg_path)
        except ConfigError as err:
            raise DatasetError(
                f"{cfg_path}: not the config of a drumrheo campaign ({err})"
            ) from None
        diff = identity_difference(stored, wanted)
        if diff is not None:
            raise DatasetError(
                f"{out}: holds another campaign's data (config.toml differs: {diff}); "
                "use another --out"
            )
        merged = grow(stored, wanted)
        if merged != stored:
            write_atomic(cfg_path, config_to_toml(merged))


ProgressFn = Callable[[dict[str, Any]], Any]


def run_one(
    config: Mapping[str, Any],
    out: Path,
    rpm: float,
    run: int,
    *,
    seed: int,
    threads: int = 1,
    contacts: bool = False,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    progress_s: float = 0.25,
    branch_from: str | Path | None = None,
) -> dict[str, Any]:
    """Run one (rpm, run) of the protocol into the dataset ``out``; return its manifest.

    A run whose manifest says complete is skipped (its manifest is returned, whatever its
    ``contacts`` setting was) unless ``overwrite``; a run with a checkpoint resumes from it (the
    checkpoint must be of the same config, seed and ``contacts`` setting; ``threads`` may
    differ, results do not depend on it). ``seed`` is the run's own seed
    (`drumrheo.config.run_seed` of the campaign's base seed). ``progress(report)`` is called a
    every ``progress_s`` seconds of wall time (0: after every step; at most 1) with ``rpm, run,
    phase, step, total_steps, frames, n_frames``; returning
    ``"stop"`` stops the run cleanly: partial files removed, checkpoint kept, and a dict with
    ``"complete": False, "interrupted": True`` returned instead of a manifest. Ctrl-C does the same
    and raises KeyboardInterrupt.

    ``branch_from``: a checkpoint of another run taken in its transient (the same drum, grains,
    contact law, protocol, speed and seed; only ``[solver]`` may differ, not ``dt``), which a run
    without a checkpoint of its own starts from: the run continues that flow under its own solver
    settings, and its manifest's ``branched_from`` names the source, its step and its solver
    (`branched_runs` makes a campaign of such runs).

    Errors: ConfigError (bad config or speed), SimulationError (the engine stopped),
    DatasetError (unwritable output, foreign or damaged checkpoint, another campaign's run);
    every message names the run.
    """
    out = Path(out)
    rpm, run, seed = float(rpm), int(run), int(seed)
    label = rpm_label(rpm)
    name = run_label(rpm, run)
    if float(label) != rpm:
        raise ConfigError(
            f"{name}: rpm = {rpm!r}: allowed at most 6 significant digits (the dataset "
            f"spells speeds with drumrheo.data.paths.rpm_label, here {label})"
        )
    if seed < 0:
        raise ConfigError(f"{name}: seed = {seed}: allowed an integer >= 0")
    mpath = manifest_path(out, rpm, run)
    paths = run_paths(out, rpm, run)
    ckpt = paths["checkpoint"]
    if overwrite:
        # The manifest goes first: from here on nothing of this run reads as complete.
        for path in (mpath, ckpt):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    else:
        existing = read_manifest(mpath)
        if existing is not None and existing.get("complete") is True:
            if existing.get("seed") != seed:
                raise DatasetError(
                    f"{mpath}: {name} is complete with seed {existing.get('seed')}, this "
                    f"campaign asks for seed {seed}: another campaign's run; use another --out "
                    "or --overwrite"
                )
            return existing
    t0 = time.time()
    try:
        result = dict(
            _core().run_protocol(
                json.dumps(dict(config)), rpm, run, seed, label=name,
                **{k: str(p) for k, p in paths.items()},
                threads=int(threads), contacts=bool(contacts), progress=progress,
                progress_s=float(progress_s),
                branch_from=None if branch_from is None else str(branch_from),
            )
        )
    except DatasetError as err:  # a write failed: say which errno, and what to do if ENOSPC
        raise DatasetError(name_os_errors(str(err))) from None
    if not result.get("complete"):
        return result
    from drumrheo import __version__

    timings = dict(result["timings"])
    timings["last_session_wall_s"] = time.time() - t0
    manifest: dict[str, Any] = {
        "rpm": rpm,
        "omega": result["omega"],
        "run": run,
        "seed": seed,
        "package_version": __version__,
        "schema_version": int(_core().SCHEMA_VERSION),
        "n_grains": result["n_grains"],
        "dt": result["dt"],
        "steps_per_frame": result["steps_per_frame"],
        "transient_steps": result["transient_steps"],
        "n_frames": result["n_frames"],
        "frames": result["frames"],
        "steps": result["steps"],
        "contacts": result["contacts"],
        "threads": result["threads"],
        "settle": result["settle"],
        "solver": result["solver"],
        "files": result["files"],
        "timings": timings,
        **({"branched_from": result["branched_from"]} if result.get("branched_from") else {}),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": dict(config),
        "complete": True,
    }
    try:
        write_atomic(mpath, json.dumps(manifest, indent=1) + "\n")
    except OSError as err:
        reason = os_reason(err)
        if err.errno == errno.ENOSPC:
            reason += f"; {DISK_FULL_HINT}"
        raise DatasetError(f"{mpath}: cannot write the run manifest ({reason})") from None
    # The run is complete: its checkpoint (phase "done") has served its purpose.
    with contextlib.suppress(FileNotFoundError):
        ckpt.unlink()
    return manifest


def branch_point(
    config: Mapping[str, Any],
    out: Path,
    rpm: float,
    run: int,
    seed: int,
    to: Path,
    *,
    steps_before_recording: int,
) -> int:
    """Runs (rpm, run) of ``out`` until ``steps_before_recording`` steps before its recording
    starts, stops it there (its checkpoint kept: a later `run_one` finishes it as if
    uninterrupted) and copies that checkpoint to ``to``, atomically: where runs branch from
    (`branched_runs`). Returns the step it stopped at."""
    recording = int(config["protocol"]["n_frames"]) * steps_per_frame(config, rpm)

    def stop(report: dict[str, Any]) -> str | None:
        at = int(report["total_steps"]) - recording - steps_before_recording
        return "stop" if report["phase"] == "transient" and int(report["step"]) >= at else None

    result = run_one(config, out, rpm, run, seed=seed, progress=stop, progress_s=0.0)
    if result.get("phase") != "transient":
        raise DatasetError(f"{run_label(rpm, run)} of {out} did not stop in its transient (it is "
                           f"{'complete' if result.get('complete') else result.get('phase')}): "
                           "a branch point is taken before the recording")
    to = Path(to)
    to.parent.mkdir(parents=True, exist_ok=True)
    tmp = to.with_name(f"{to.name}.{uuid.uuid4().hex[:8]}.tmp")
    shutil.copyfile(run_paths(out, rpm, run)["checkpoint"], tmp)
    tmp.replace(to)
    return int(result["step"])


def branched_runs(sources: str | Path) -> Callable[..., dict[str, Any]]:
    """A ``run_fn`` for `drumrheo.sim.ensemble.simulate`: each run starts from the checkpoint
    of the same (rpm, run) under the dataset root ``sources``
    (`drumrheo.data.paths.checkpoint_path`), as `run_one`'s ``branch_from`` does. Picklable, so
    it runs on any Dask worker."""
    return functools.partial(_run_branched, sources=str(sources))


def _run_branched(
    config: Mapping[str, Any], out: Path, rpm: float, run: int, *, sources: str, **kwargs: Any
) -> dict[str, Any]:
    return run_one(config, out, rpm, run,
                   branch_from=checkpoint_path(sources, rpm, run), **kwargs)
