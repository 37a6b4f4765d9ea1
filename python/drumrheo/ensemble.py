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

Progress travels as Dask events: each run's progress callback logs a small dict under one topic
(at most a few per second), the scheduler relays it to the client, and the client sums the steps
of all runs into one tqdm bar. Events ride the connections the cluster already has, so this works
the same on a LocalCluster and across machines.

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

import logging
import math
import os
import signal
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drumrheo.config import ConfigSource, load_config, run_seed, steps_per_frame
from drumrheo.errors import ConfigError, DrumrheoError

RunFn = Callable[..., Mapping[str, Any]]

#: Seconds between two progress events of one run (the last one is always sent).
PROGRESS_INTERVAL_S = 0.5
#: Seconds between two looks of a run at the campaign's stop flag.
STOP_POLL_S = 2.0
#: Seconds the client waits, after Ctrl-C, for running runs to stop cleanly.
STOP_GRACE_S = 20.0
#: Seconds the client waits for a remote scheduler to answer.
CONNECT_TIMEOUT_S = 30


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
        return f"rpm={self.rpm:g}/run={self.run}"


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


def _complete_manifest(out: Path, rpm: float, run: int) -> dict[str, Any] | None:
    from drumrheo.runner import manifest_path, read_manifest

    try:
        body = read_manifest(manifest_path(out, rpm, run))
    except DrumrheoError:  # damaged: let the run itself decide (and say so)
        return None
    return body if body is not None and body.get("complete") is True else None


def _plain(value: Any) -> Any:
    """msgpack-safe copy of a progress value (numbers, strings, lists, dicts)."""
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def _publisher(
    topic: str | None, key: str, stop_event: str | None
) -> Callable[..., str | None] | None:
    """The progress callback of one run on this worker: logs throttled events under ``topic``
    and answers ``"stop"`` (run_one's clean stop) once the client has set ``stop_event``."""
    if topic is None and stop_event is None:
        return None
    from distributed import Event, get_worker

    try:
        worker = get_worker()
    except ValueError:  # not on a worker (called directly): nothing to feed, nobody to stop us
        return None
    last = [0.0, time.monotonic()]
    stop: list[Any] = []

    def publish(info: dict[str, Any], force: bool = False) -> str | None:
        now = time.monotonic()
        if topic is not None and (force or now - last[0] >= PROGRESS_INTERVAL_S):
            last[0] = now
            worker.log_event(topic, {"key": key, **_plain(dict(info))})
        if stop_event is not None and now - last[1] >= STOP_POLL_S:
            last[1] = now
            try:
                if not stop:
                    stop.append(Event(stop_event))
                if stop[0].is_set():
                    return "stop"
            except Exception:  # the scheduler is going away: the run goes on, or is killed
                pass
        return None

    return publish


def _stopped(stop_event: str) -> bool:
    from distributed import Event

    try:
        return bool(Event(stop_event).is_set())
    except Exception:  # no scheduler to ask (called directly): not stopped
        return False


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
    key = f"{rpm:g}/{run}"
    where = f"{socket.gethostname()}:{os.getpid()}"
    publish = _publisher(topic, key, stop_event)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"rpm": rpm, "run": run, "seed": seed, "worker": where}
    if not overwrite:
        manifest = _complete_manifest(root, rpm, run)
        if manifest is not None:
            if publish:
                publish({"phase": "skipped"}, True)
            return {**result, "status": "skipped", "manifest": manifest}
    if stop_event is not None and _stopped(stop_event):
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
    return {**result, "status": "done", "manifest": _plain(manifest), "wall_s": wall}


# --- the client ---------------------------------------------------------------------------------


def _default_workers(threads: int) -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, threads))


def _security(
    security: Any, tls_ca_file: str | None, tls_cert: str | None, tls_key: str | None
) -> Any:
    """A `distributed.security.Security` from explicit files, else None (Dask config applies)."""
    if security is not None:
        return security
    if tls_ca_file or tls_cert or tls_key:
        from distributed.security import Security

        for name, path in (("tls_ca_file", tls_ca_file), ("tls_cert", tls_cert),
                           ("tls_key", tls_key)):
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"{name} = {path}: allowed an existing file")
        return Security(tls_ca_file=tls_ca_file, tls_client_cert=tls_cert,
                        tls_client_key=tls_key, require_encryption=True)
    return None


def dask_setup(worker: Any) -> None:
    """Dask preload of the local cluster's workers (``preload=["drumrheo.ensemble"]``).

    The worker processes share the terminal's process group, so a Ctrl-C would kill them
    mid-step with nothing checkpointed. They ignore SIGINT instead; the client, which gets it,
    asks the runs to stop cleanly (`_stop_runs`) and then closes the cluster.
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _connect(
    scheduler: str | Path | None, workers: int | None, threads: int, security: Any
) -> tuple[Any, Any, str]:
    """(client, local cluster or None, description)."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers if workers is not None else _default_workers(threads)
        if n < 1:
            raise ConfigError(f"workers = {n}: allowed >= 1")
        # Loopback only, scheduler and dashboard both: whoever reaches a Dask scheduler can run
        # arbitrary code as this user. Port 0: the OS picks a free one (no clash with others).
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            scheduler_port=0,
            dashboard_address="127.0.0.1:0",
            security=security,
            preload=[__name__],  # dask_setup: workers leave Ctrl-C to this process
            # Runs report their own errors; Dask's warnings (e.g. on Ctrl-C, a worker killed
            # mid-run) would only bury them.
            silence_logs=logging.ERROR,
        )
        try:
            client = Client(cluster, security=security)
        except BaseException:
            cluster.close()
            raise
        return client, cluster, f"a local Dask cluster of {n} worker(s)"
    if workers is not None:
        raise ConfigError(
            f"workers = {workers}: allowed only without a scheduler (it sizes the local cluster)"
        )
    text = str(scheduler)
    kwargs: dict[str, Any] = {"timeout": CONNECT_TIMEOUT_S}
    if security is not None:
        kwargs["security"] = security
    if "://" in text or (":" in text and not Path(text).exists()):
        kwargs["address"] = text
        what = f"the Dask cluster at {text}"
    else:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(
                f"scheduler = {text}: allowed an address (tcp://HOST:PORT, tls://HOST:PORT) "
                "or an existing scheduler file"
            )
        kwargs["scheduler_file"] = str(path)
        what = f"the Dask cluster of {path}"
    try:
        client = Client(**kwargs)
    except Exception as err:  # refused, timed out, TLS mismatch (a TypeError in Dask): one line
        raise DrumrheoError(
            f"scheduler {text}: cannot connect: {' '.join(str(err).split())}"
        ) from None
    return client, None, what


def _close(client: Any, cluster: Any) -> None:
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()


class _Progress:
    """One tqdm bar over all runs' steps, fed by events from the workers."""

    def __init__(self, keys: list[str], estimates: dict[str, float], enabled: bool):
        self.lock = threading.Lock()
        self.total = dict(estimates)
        self.step = dict.fromkeys(keys, 0.0)
        self.phase: dict[str, str] = {}
        self.bar: Any = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=round(sum(self.total.values())), unit="step",
                            desc=f"simulate {len(keys)} run(s)", file=sys.stderr,
                            dynamic_ncols=True, smoothing=0.05)

    def handle(self, event: tuple[float, Any]) -> None:
        """Subscriber of the progress topic (runs on the client's event-loop thread)."""
        msg = event[1] if isinstance(event, tuple | list) and len(event) == 2 else event
        if not isinstance(msg, dict) or msg.get("key") not in self.step:
            return
        key = msg["key"]
        with self.lock:
            phase = msg.get("phase")
            if isinstance(phase, str):
                self.phase[key] = phase
            total = _first_number(msg, "total_steps", "steps_total", "total")
            step = _first_number(msg, "step", "steps")
            if total is not None and total > 0:
                self.total[key] = total
            if step is not None:
                self.step[key] = max(self.step[key], min(step, self.total[key]))

    def finish(self, key: str, status: str) -> None:
        with self.lock:
            self.phase[key] = status
            if status in ("done", "skipped"):
                self.step[key] = self.total[key]
            else:  # nothing more will come: do not wait for it in the ETA
                self.total[key] = self.step[key]

    def refresh(self) -> None:
        if self.bar is None:
            return
        with self.lock:
            total = round(sum(self.total.values()))
            done = round(sum(self.step.values()))
            phases = list(self.phase.values())
        counts = {s: phases.count(s) for s in ("done", "skipped", "failed")}
        running = len(self.step) - sum(counts.values()) - phases.count("cancelled")
        self.bar.total = max(total, 1)
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        postfix = f"complete {counts['done'] + counts['skipped']}/{len(self.step)}"
        if counts["failed"]:
            postfix += f", failed {counts['failed']}"
        self.bar.set_postfix_str(f"{postfix}, running {max(running, 0)}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.refresh()
            self.bar.close()


def _first_number(msg: Mapping[str, Any], *names: str) -> float | None:
    for name in names:
        value = msg.get(name)
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    return None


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
    from drumrheo.runner import prepare_output, run_one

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
    ``overwrite``. ``run_fn`` replaces `drumrheo.runner.run_one` (same signature; it must be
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
    keys = [f"{r:g}/{k}" for r, k, _ in tasks]
    estimates = {key: estimated_steps(config, r) for key, (r, _, _) in zip(keys, tasks,
                                                                            strict=True)}
    sec = _security(security, tls_ca_file, tls_cert, tls_key)
    client, cluster, where = _connect(scheduler, workers, threads, sec)
    address = str(client.scheduler.address)
    bar = _Progress(keys, estimates, progress)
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
                key=f"drumrheo-run-{r:g}-{k}-{uuid.uuid4().hex[:8]}", pure=False, retries=0,
                # longest first (the slow speeds), so that no long run starts last and the
                # campaign's makespan stays near total work / workers
                priority=round(estimates[key]),
            )
        pending = dict(futures)
        while pending:
            for key, fut in list(pending.items()):
                if fut.done():
                    del pending[key]
                    results[key] = _collect(fut, tasks[keys.index(key)])
                    bar.finish(key, results[key].status)
            bar.refresh()
            if pending:
                time.sleep(0.25)
    except KeyboardInterrupt:
        _stop_runs(client, futures, stop_event, bar)
        raise
    finally:
        bar.close()
        if progress:
            try:
                client.unsubscribe_topic(topic)
            except Exception:  # the client may already be gone
                pass
        _close(client, cluster)
    ordered = [results[key] for key in keys]
    return SimulationSummary(root, ordered, time.perf_counter() - t0, where, address, config)


def _stop_runs(client: Any, futures: dict[str, Any], stop_event: str, bar: _Progress) -> None:
    """After Ctrl-C: raise the campaign's stop flag, so that running runs stop cleanly at their
    next look (keeping a checkpoint) and queued ones return as soon as they start; wait a little
    for that, then cancel whatever is left. A second Ctrl-C skips the wait."""
    from distributed import Event

    try:
        Event(stop_event, client=client).set()
        if bar.bar is not None:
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
