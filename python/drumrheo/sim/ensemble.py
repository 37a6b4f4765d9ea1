"""Ensembles on Dask: the (rpm, run) tasks of a campaign fanned out over a cluster.

`simulate` resolves the config, lays out the output directory, and submits one task per
(rpm, run) to a Dask cluster: by default a LocalCluster of one single-threaded worker process per
core, listening on loopback only (a Dask scheduler runs whatever it is sent, so it must not be
reachable from the network); or a running cluster given by its address (``tcp://``, ``tls://``)
or scheduler file. Workers write straight into the output directory, which must therefore be on
a filesystem that every worker and the client see at the same path.

Why results do not depend on scheduling: a run's seed is ``run_seed(base seed, rpm, run)``, a
function of those three numbers only, and the engine's results do not depend on its thread count,
so any worker can run any task and the bytes come out the same.

Progress travels as Dask events (`drumrheo.sim.progress`); the cluster is `drumrheo.sim.cluster`.

Failures stay local: a task catches its run's exception and returns it as a failed result, so one
bad run never cancels the others; a worker that dies shows up as an errored future and is reported
the same way. Rerunning resumes: a task whose manifest says complete returns at once.

Ctrl-C: Dask cannot interrupt a running task, and a worker killed mid-run loses everything since
its last checkpoint. So the local workers ignore the terminal's SIGINT (a Dask preload), and the
client, on KeyboardInterrupt, sets a campaign-wide Dask `Event`; each run looks at it every few
seconds from its progress callback and answers run_one's ``"stop"``, which stops the engine
cleanly and keeps the checkpoint. The same works for a remote cluster, which never sees the
client's signal at all.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drumrheo.config import ConfigSource, load_config, run_seed, steps_per_frame
from drumrheo.data.manifest import complete_manifest
from drumrheo.data.paths import rpm_label, run_label
from drumrheo.errors import ConfigError, DrumrheoError, Terminated
from drumrheo.sim.cluster import close, connect, quiet_reconnects, security_of
from drumrheo.sim.progress import ProgressBar, plain, publisher, stopped

RunFn = Callable[..., Mapping[str, Any]]

#: Seconds the client waits, after Ctrl-C, for running runs to stop cleanly.
STOP_GRACE_S = 20.0


@dataclass
class RunResult:
    """What became of one (rpm, run) task."""

    rpm: float
    run: int
    seed: int
    #: "done" (computed now), "skipped" (complete before), "failed" or "cancelled"
    status: str
    manifest: dict[str, Any] | None = None
    error: str | None = None
    traceback: str | None = None
    wall_s: float = 0.0
    worker: str | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("done", "skipped")

    @property
    def label(self) -> str:
        return run_label(self.rpm, self.run)


@dataclass
class SimulationSummary:
    """The outcome of a campaign: one `RunResult` per (rpm, run), in config order."""

    out: Path
    results: list[RunResult]
    wall_s: float
    cluster: str
    #: The scheduler's address as this client reached it (tcp://… or tls://…).
    address: str = ""
    config: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every run is complete (computed now or before)."""
        return all(r.ok for r in self.results)

    @property
    def failed(self) -> list[RunResult]:
        return [r for r in self.results if not r.ok]

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    def describe(self) -> str:
        parts = [f"{self.count('done')} computed", f"{self.count('skipped')} already complete"]
        if self.count("failed"):
            parts.append(f"{self.count('failed')} failed")
        if self.count("cancelled"):
            parts.append(f"{self.count('cancelled')} cancelled")
        lines = [
            f"{len(self.results)} run(s) in {self.out}: {', '.join(parts)}; "
            f"{self.wall_s:.1f} s on {self.cluster}"
        ]
        for r in self.failed:
            lines.append(f"  {r.label} (seed {r.seed}) {r.status}: {r.error}")
        if self.failed:
            lines.append("  rerun the same command to retry; complete runs are skipped")
        return "\n".join(lines)


# --- what runs on a worker --------------------------------------------------------------------


def run_task(
    run_fn: RunFn,
    config: dict[str, Any],
    out: str,
    rpm: float,
    run: int,
    seed: int,
    threads: int,
    contacts: bool,
    overwrite: bool,
    topic: str | None = None,
    stop_event: str | None = None,
) -> dict[str, Any]:
    """One (rpm, run) on whichever worker got it; returns a plain dict, never raises.

    Exceptions are caught and returned as text: the client reports them per run, and a custom
    exception class need not unpickle on the client.
    """
    import socket

    root = Path(out)
    key = f"{rpm_label(rpm)}/{run}"
    where = f"{socket.gethostname()}:{os.getpid()}"
    publish = publisher(topic, key, stop_event)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"rpm": rpm, "run": run, "seed": seed, "worker": where}
    if not overwrite:
        manifest = complete_manifest(root, rpm, run)
        if manifest is not None:
            if publish:
                publish({"phase": "skipped"}, True)
            return {**result, "status": "skipped", "manifest": manifest}
    if stop_event is not None and stopped(stop_event):
        return {**result, "status": "cancelled", "error": "not started (stopped)"}
    try:
        manifest = dict(
            run_fn(config, root, rpm, run, seed=seed, threads=threads, contacts=contacts,
                   overwrite=overwrite, progress=publish)
        )
    except BaseException as err:  # reported per run, the others go on
        if isinstance(err, SystemExit | GeneratorExit):
            raise
        if publish:
            publish({"phase": "failed"}, True)
        return {
            **result,
            "status": "cancelled" if isinstance(err, KeyboardInterrupt) else "failed",
            "error": f"{type(err).__name__}: {' '.join(str(err).split())}"[:2000],
            "traceback": traceback.format_exc(),
            "wall_s": time.perf_counter() - t0,
        }
    wall = time.perf_counter() - t0
    if manifest.get("complete") is not True:  # stopped cleanly on the client's request
        if publish:
            publish({"phase": "cancelled"}, True)
        return {**result, "status": "cancelled", "error": "stopped (checkpoint kept)",
                "wall_s": wall}
    if publish:
        publish({"phase": "done"}, True)
    return {**result, "status": "done", "manifest": plain(manifest), "wall_s": wall}


# --- the client ---------------------------------------------------------------------------------

def estimated_steps(config: Mapping[str, Any], rpm: float) -> float:
    """Steps of one run at ``rpm``: settling (at its minimum), transient and recorded turns."""
    protocol = config["protocol"]
    dt = float(config["solver"]["dt"])
    frames = float(protocol["n_frames"]) * steps_per_frame(config, rpm)
    transient = float(protocol["transient_turns"]) * 60.0 / abs(rpm) / dt
    settle = float(protocol.get("settle_min_s", 0.0)) / dt
    return settle + transient + frames


def _resolve(
    source: ConfigSource, rpm: Sequence[float] | None, runs: int | None, seed: int | None
) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    if rpm is not None:
        overrides["drum"] = {"rpm": [float(r) for r in rpm]}
    protocol: dict[str, Any] = {}
    if runs is not None:
        protocol["runs"] = int(runs)
    if seed is not None:
        if seed < 0:
            raise ConfigError(f"seed = {seed}: allowed an integer >= 0")
        protocol["seed"] = int(seed)
    if protocol:
        overrides["protocol"] = protocol
    return load_config(source, **overrides)


def _runner() -> tuple[RunFn, Callable[[Path, dict[str, Any]], None]]:
    from drumrheo.sim.runner import prepare_output, run_one

    return run_one, prepare_output


def simulate(
    source: ConfigSource = "quick",
    out: str | Path = "drumrheo-data",
    *,
    rpm: Sequence[float] | None = None,
    runs: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    contacts: bool = False,
    scheduler: str | Path | None = None,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    security: Any = None,
    tls_ca_file: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    run_fn: RunFn | None = None,
) -> SimulationSummary:
    """Run every (rpm, run) of a campaign on Dask; return a summary (check ``.ok``).

    ``source`` is a preset name, TOML path or config dict; ``rpm``, ``runs`` and ``seed``
    override its drum and protocol sections. ``scheduler`` is a Dask address (``tcp://``,
    ``tls://``) or scheduler-file path; without it a LocalCluster of ``workers`` processes
    (default one per core, divided by ``threads``) runs on loopback. ``security`` (a
    `distributed.security.Security`) or the ``tls_*`` files secure the connection; otherwise
    Dask's configuration (``distributed.comm.tls.*``) applies. Complete runs are skipped unless
    ``overwrite``. ``run_fn`` replaces `drumrheo.sim.runner.run_one` (same signature; it must be
    importable or picklable on the workers), e.g. to wrap it in a custom protocol.

    A run that fails is reported in the summary and does not stop the others. Ctrl-C asks the
    running runs to stop cleanly (each keeps a checkpoint to resume from), drops the queued ones
    and raises KeyboardInterrupt; complete runs are kept.
    """
    t0 = time.perf_counter()
    config = _resolve(source, rpm, runs, seed)
    threads = int(threads) if threads is not None else int(config["solver"].get("threads", 1))
    if not 1 <= threads <= 256:
        raise ConfigError(f"threads = {threads}: allowed 1 to 256")
    root = Path(out).expanduser().absolute()
    default_run, prepare_output = _runner()
    run_fn = run_fn if run_fn is not None else default_run
    prepare_output(root, config)

    base_seed = int(config["protocol"]["seed"])
    speeds = [float(r) for r in config["drum"]["rpm"]]
    tasks = [(r, k, run_seed(base_seed, r, k)) for r in speeds
             for k in range(int(config["protocol"]["runs"]))]
    keys = [f"{rpm_label(r)}/{k}" for r, k, _ in tasks]
    estimates = {key: estimated_steps(config, r) for key, (r, _, _) in zip(keys, tasks,
                                                                            strict=True)}
    sec = security_of(security, tls_ca_file, tls_cert, tls_key)
    client, cluster, where = connect(scheduler, workers, threads, sec)
    address = str(client.scheduler.address)
    bar = ProgressBar(keys, estimates, progress)
    campaign = uuid.uuid4().hex
    topic = f"drumrheo-progress-{campaign}"
    stop_event = f"drumrheo-stop-{campaign}"
    results: dict[str, RunResult] = {}
    futures: dict[str, Any] = {}
    try:
        if progress:
            client.subscribe_topic(topic, bar.handle)
        for key, (r, k, s) in zip(keys, tasks, strict=True):
            futures[key] = client.submit(
                run_task, run_fn, config, str(root), r, k, s, threads, contacts, overwrite,
                topic if progress else None, stop_event,
                key=f"drumrheo-run-{rpm_label(r)}-{k}-{uuid.uuid4().hex[:8]}", pure=False,
                retries=0,
                # longest first (the slow speeds), so that no long run starts last and the
                # campaign's makespan stays near total work / workers
                priority=round(estimates[key]),
            )
        pending = dict(futures)
        with quiet_reconnects():
            while pending:
                for key, fut in list(pending.items()):
                    if fut.done():
                        del pending[key]
                        results[key] = _collect(fut, tasks[keys.index(key)])
                        bar.finish(key, results[key].status)
                lost = [k for k, r in results.items() if r.status == "cancelled"]
                if lost and client.status != "running":
                    open_ = len(pending) + len(lost)
                    raise DrumrheoError(
                        f"scheduler {address}: lost during the campaign ({open_} of "
                        f"{len(keys)} run(s) not reported complete; a run keeps its last "
                        "checkpoint); rerun against a running scheduler to resume"
                    )
                bar.refresh()
                if pending:
                    time.sleep(0.25)
    except KeyboardInterrupt as err:
        # After SIGTERM nobody is at a terminal to press Ctrl-C again: say nothing until the end.
        _stop_runs(client, futures, stop_event, bar, announce=not isinstance(err, Terminated))
        raise
    finally:
        bar.close()
        if progress:
            try:
                client.unsubscribe_topic(topic)
            except Exception:  # the client may already be gone
                pass
        with quiet_reconnects():  # a lost scheduler's client retries until closed
            close(client, cluster)
    ordered = [results[key] for key in keys]
    return SimulationSummary(root, ordered, time.perf_counter() - t0, where, address, config)


def _stop_runs(client: Any, futures: dict[str, Any], stop_event: str, bar: ProgressBar,
               announce: bool = True) -> None:
    """After Ctrl-C: raise the campaign's stop flag, so that running runs stop cleanly at their
    next look (keeping a checkpoint) and queued ones return as soon as they start; wait a little
    for that, then cancel whatever is left. A second Ctrl-C skips the wait."""
    from distributed import Event

    try:
        Event(stop_event, client=client).set()
        if announce and bar.bar is not None:
            bar.bar.write("drumrheo: stopping the runs (Ctrl-C again to abandon them)",
                          file=sys.stderr)
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline and not all(f.done() for f in futures.values()):
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    except Exception:  # the cluster is gone already: nothing left to stop
        pass
    finally:
        client.cancel([f for f in futures.values() if not f.done()], force=True)


def _collect(fut: Any, task: tuple[float, int, int]) -> RunResult:
    rpm, run, seed = task
    if fut.status == "cancelled":
        return RunResult(rpm, run, seed, "cancelled", error="cancelled")
    try:
        body = fut.result()
    except Exception as err:  # a worker died or the task could not run
        return RunResult(rpm, run, seed, "failed",
                         error=f"{type(err).__name__}: {' '.join(str(err).split())}"[:2000])
    return RunResult(
        rpm=rpm, run=run, seed=seed, status=body["status"], manifest=body.get("manifest"),
        error=body.get("error"), traceback=body.get("traceback"),
        wall_s=float(body.get("wall_s", 0.0)), worker=body.get("worker"),
    )

