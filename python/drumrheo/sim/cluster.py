"""The Dask cluster of an ensemble: a local one on loopback, or a running one by address or file.

By default a LocalCluster of one single-threaded worker process per core, listening on loopback
only (a Dask scheduler runs whatever it is sent, so it must not be reachable from the network); or
a running cluster given by its address (``tcp://``, ``tls://``) or scheduler file, optionally
with TLS certificates.

Ctrl-C: a worker killed mid-run loses everything since its last checkpoint, so the local workers
ignore the terminal's SIGINT (`dask_setup`, a Dask preload); the client asks the runs to stop
cleanly instead (`drumrheo.sim.ensemble`). SIGTERM, which a batch scheduler sends to the whole
process group at wall time, reaches the workers too: the first one makes the worker's runs stop
cleanly at their next look (`worker_terminated`), a second one (the nanny's, if the worker does
not close in time) kills it as usual.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from drumrheo.errors import ConfigError, DrumrheoError

#: Seconds the client waits for a remote scheduler to answer.
CONNECT_TIMEOUT_S = 30


def default_workers(threads: int) -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, threads))


def security_of(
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


#: Set in a local worker process by the first SIGTERM it gets (see `dask_setup`).
_TERMINATED = threading.Event()


def worker_terminated() -> bool:
    """Whether this (local worker) process was sent SIGTERM: its runs stop at their next look."""
    return _TERMINATED.is_set()


def _on_sigterm(signum: int, frame: Any) -> None:
    _TERMINATED.set()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM kills, as it would have


def dask_setup(worker: Any) -> None:
    """Dask preload of the local cluster's workers (``preload=["drumrheo.sim.cluster"]``).

    The worker processes share the terminal's process group, so a Ctrl-C would kill them
    mid-step with nothing checkpointed. They ignore SIGINT instead; the client, which gets it,
    asks the runs to stop cleanly (`drumrheo.sim.ensemble`) and then closes the cluster. The
    first SIGTERM stops this worker's runs cleanly (`worker_terminated`).
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, _on_sigterm)


def connect(
    scheduler: str | Path | None, workers: int | None, threads: int, security: Any
) -> tuple[Any, Any, str]:
    """(client, local cluster or None, description)."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers if workers is not None else default_workers(threads)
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
    # A Client that failed to connect earlier in this process is left to the garbage collector;
    # if its __del__ runs inside the new Client's loop start-up, distributed's LoopRunner waits on
    # itself forever (seen in the test suite: Client.__init__ → LoopRunner.start → GC →
    # Client.__del__ → LoopRunner.stop). Collect such leftovers first, outside that start-up.
    gc.collect()
    try:
        client = Client(**kwargs)
    except Exception as err:  # refused, timed out, TLS mismatch (a TypeError in Dask): one line
        raise DrumrheoError(
            f"scheduler {text}: cannot connect: {' '.join(str(err).split())}"
        ) from None
    return client, None, what


@contextlib.contextmanager
def quiet_reconnects() -> Iterator[None]:
    """While a campaign waits on its runs: the Client's own log of a lost scheduler (a
    traceback per reconnection attempt) is left out, since `simulate` says it in one line."""
    log = logging.getLogger("distributed.client")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


def close(client: Any, cluster: Any) -> None:
    try:
        client.close()
    finally:
        if cluster is not None:
            cluster.close()

