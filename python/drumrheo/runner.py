"""One run of a campaign, start to finish: the single-run building block of `drumrheo.ensemble`.

`run_one` runs (or resumes, or skips) one (rpm, run) of the protocol of PHYSICS.md §1 in the
engine (`drumrheo._core.run_protocol`, GIL released while stepping) and writes the run manifest
``DIR/runs/rpm=<rpm>/run=<run>.json`` last, atomically, once every Parquet part of the run is in
place. The manifest's ``"complete": true`` is what every reader trusts, so a run killed at any
moment leaves nothing that reads as complete; rerunning resumes it from its checkpoint
(``DIR/checkpoints/…``) with records identical to an uninterrupted run.

`prepare_output` lays out a dataset directory for a campaign and refuses one that holds another
campaign's data. Campaign identity: the resolved config stored in ``DIR/config.toml``, compared
field by field except for

* ``drum.rpm`` and ``protocol.runs``: a campaign may grow (more speeds, more runs); the stored
  config becomes the union (speeds in first-seen order, the larger run count), so existing runs
  stay valid and are skipped;
* ``solver.threads`` (results do not depend on it) and ``preset`` (a name, informational).

Everything else (grains, contact law, step, tolerance, protocol, base seed…) changes the records,
so mixing it into one directory would mix two experiments: that is an error naming the first
differing field. Several processes (Dask workers) may call it at once on a shared directory: the
check-and-update runs under an exclusive ``flock`` of ``DIR/.config.lock`` and files are replaced
atomically.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from drumrheo.config import config_to_toml, load_config
from drumrheo.dataset import TABLES, rpm_label
from drumrheo.errors import ConfigError, DatasetError

#: Fields that may differ between calls on one directory (see the module docstring).
_GROWABLE = {("drum", "rpm"), ("protocol", "runs")}
_IGNORED = {("solver", "threads"), ("preset",)}
_DATASET_DIRS = (*TABLES, "runs", "checkpoints")


def _core() -> Any:
    from drumrheo import _core

    return _core


def manifest_path(out: Path, rpm: float, run: int) -> Path:
    """``DIR/runs/rpm=<rpm>/run=<run>.json``."""
    return Path(out) / "runs" / f"rpm={rpm_label(rpm)}" / f"run={int(run)}.json"


def checkpoint_path(out: Path, rpm: float, run: int) -> Path:
    """``DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt`` (the engine's own spelling)."""
    return Path(_core().checkpoint_path(str(out), float(rpm), int(run)))


def read_manifest(path: Path) -> dict[str, Any] | None:
    """A run manifest, or None when there is none."""
    try:
        text = path.read_text()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as err:
        raise DatasetError(f"{path}: unreadable run manifest ({err.strerror})") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: run manifest is not valid JSON ({err.msg})") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path}: run manifest is not a JSON object")
    return manifest


def _write_atomic(path: Path, text: str) -> None:
    """Write ``path`` so that readers see the old file or the whole new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of its own per writer: two processes never share a temporary file.
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    import fcntl

    with open(path, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _first_difference(stored: Any, wanted: Any, path: tuple[str, ...] = ()) -> str | None:
    """The dotted name and values of the first field that differs, outside the exceptions."""
    if path in _GROWABLE or path in _IGNORED:
        return None
    if isinstance(stored, Mapping) and isinstance(wanted, Mapping):
        for key in sorted(set(stored) | set(wanted)):
            found = _first_difference(stored.get(key), wanted.get(key), (*path, str(key)))
            if found is not None:
                return found
        return None
    if stored != wanted:
        return f"{'.'.join(path)} = {stored!r} there, {wanted!r} here"
    return None


def _union(stored: dict[str, Any], wanted: Mapping[str, Any]) -> dict[str, Any]:
    merged = json.loads(json.dumps(stored))
    speeds = [float(r) for r in stored["drum"]["rpm"]]
    speeds += [float(r) for r in wanted["drum"]["rpm"] if float(r) not in speeds]
    merged["drum"]["rpm"] = speeds
    merged["protocol"]["runs"] = max(int(stored["protocol"]["runs"]),
                                     int(wanted["protocol"]["runs"]))
    return dict(merged)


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
        reason = err.strerror or type(err).__name__
        raise DatasetError(f"{out}: cannot write the dataset directory ({reason})") from None
    cfg_path = out / "config.toml"
    with _locked(out / ".config.lock"):
        if not cfg_path.exists():
            found = [d for d in _DATASET_DIRS if (out / d).exists()]
            if found:
                raise DatasetError(
                    f"{out}: holds dataset files ({', '.join(found)}) but no config.toml, so "
                    "they cannot be told to belong to this campaign; use another --out"
                )
            _write_atomic(cfg_path, config_to_toml(wanted))
            return
        try:
            stored = load_config(cfg_path)
        except ConfigError as err:
            raise DatasetError(
                f"{cfg_path}: not the config of a drumrheo campaign ({err})"
            ) from None
        diff = _first_difference(stored, wanted)
        if diff is not None:
            raise DatasetError(
                f"{out}: holds another campaign's data (config.toml differs: {diff}); "
                "use another --out"
            )
        merged = _union(stored, wanted)
        if merged != stored:
            _write_atomic(cfg_path, config_to_toml(merged))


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
) -> dict[str, Any]:
    """Run one (rpm, run) of the protocol into the dataset ``out``; return its manifest.

    A run whose manifest says complete is skipped (its manifest is returned, whatever its
    ``contacts`` setting was) unless ``overwrite``; a run with a checkpoint resumes from it (the
    checkpoint must be of the same config, seed and ``contacts`` setting; ``threads`` may
    differ, results do not depend on it). ``seed`` is the run's own seed
    (`drumrheo.config.run_seed` of the campaign's base seed). ``progress(report)`` is called a
    few times a second with ``rpm, run, phase, step, total_steps, frames, n_frames``; returning
    ``"stop"`` stops the run cleanly: partial files removed, checkpoint kept, and a dict with
    ``"complete": False, "interrupted": True`` returned instead of a manifest. Ctrl-C does the same
    and raises KeyboardInterrupt.

    Errors: ConfigError (bad config or speed), SimulationError (the engine stopped),
    DatasetError (unwritable output, foreign or damaged checkpoint, another campaign's run);
    every message names the run.
    """
    out = Path(out)
    rpm, run, seed = float(rpm), int(run), int(seed)
    label = rpm_label(rpm)
    name = f"rpm={label}/run={run}"
    if float(label) != rpm:
        raise ConfigError(
            f"{name}: rpm = {rpm!r}: allowed at most 6 significant digits (the dataset "
            f"spells speeds f'{{rpm:g}}', here {label})"
        )
    if seed < 0:
        raise ConfigError(f"{name}: seed = {seed}: allowed an integer >= 0")
    mpath = manifest_path(out, rpm, run)
    ckpt = checkpoint_path(out, rpm, run)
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
    result = dict(
        _core().run_protocol(
            json.dumps(dict(config)), str(out), rpm, run, seed, int(threads), bool(contacts),
            progress,
        )
    )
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
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": dict(config),
        "complete": True,
    }
    try:
        _write_atomic(mpath, json.dumps(manifest, indent=1) + "\n")
    except OSError as err:
        raise DatasetError(f"{mpath}: cannot write the run manifest ({err.strerror})") from None
    # The run is complete: its checkpoint (phase "done") has served its purpose.
    with contextlib.suppress(FileNotFoundError):
        ckpt.unlink()
    return manifest
