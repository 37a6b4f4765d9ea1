"""Progress and stop signals of an ensemble, as Dask events.

Each run's progress callback logs a small dict under one topic (at most a few per second,
`publisher`), the scheduler relays it to the client, and the client sums the steps of all runs
into one tqdm bar (`ProgressBar`). Events ride the connections the cluster already has, so this
works the same on a LocalCluster and across machines.

Stopping: on Ctrl-C the client sets a campaign-wide Dask `Event`; each run looks at it every few
seconds from its progress callback and answers `drumrheo.sim.runner.run_one`'s ``"stop"``, which
stops the engine cleanly and keeps the checkpoint. The same works for a remote cluster, which
never sees the client's signal at all.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

#: Seconds between two progress events of one run (the last one is always sent).
PROGRESS_INTERVAL_S = 0.5
#: Seconds between two looks of a run at the campaign's stop flag.
STOP_POLL_S = 2.0


def plain(value: Any) -> Any:
    """msgpack-safe copy of a progress value (numbers, strings, lists, dicts)."""
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def publisher(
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

    from drumrheo.sim.cluster import worker_terminated

    def publish(info: dict[str, Any], force: bool = False) -> str | None:
        if worker_terminated():
            return "stop"
        now = time.monotonic()
        if topic is not None and (force or now - last[0] >= PROGRESS_INTERVAL_S):
            last[0] = now
            worker.log_event(topic, {"key": key, **plain(dict(info))})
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


def stopped(stop_event: str) -> bool:
    from distributed import Event

    try:
        return bool(Event(stop_event).is_set())
    except Exception:  # no scheduler to ask (called directly): not stopped
        return False



class ProgressBar:
    """One tqdm bar over all runs' steps, fed by events from the workers.

    Steps a run had made before this session (a resumed or branched run's first report, a
    skipped run's whole) move the bar but not its rate: counted as tqdm's ``initial``, so the
    ETA is that of the steps being made."""

    def __init__(self, keys: list[str], estimates: dict[str, float], enabled: bool):
        self.lock = threading.Lock()
        self.total = dict(estimates)
        self.step = dict.fromkeys(keys, 0.0)
        self.phase: dict[str, str] = {}
        self.earlier: dict[str, float] = {}
        self.earlier_shown = 0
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
                self.earlier.setdefault(key, self.step[key])

    def finish(self, key: str, status: str) -> None:
        with self.lock:
            self.phase[key] = status
            if status in ("done", "skipped"):
                if status == "skipped":
                    self.earlier[key] = self.total[key]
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
            # A run that has not reported yet waits for a worker.
            queued = len(self.step) - len(self.phase)
            earlier = round(sum(self.earlier.values()))
        if earlier > self.earlier_shown:
            jump = earlier - self.earlier_shown
            self.earlier_shown = earlier
            self.bar.initial += jump
            self.bar.n += jump
            self.bar.last_print_n += jump
        counts = {s: phases.count(s) for s in ("done", "skipped", "failed")}
        running = len(phases) - sum(counts.values()) - phases.count("cancelled")
        self.bar.total = max(total, 1)
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)
        postfix = f"complete {counts['done'] + counts['skipped']}/{len(self.step)}"
        if counts["failed"]:
            postfix += f", failed {counts['failed']}"
        postfix += f", running {max(running, 0)}"
        if queued:
            postfix += f", queued {queued}"
        self.bar.set_postfix_str(postfix, refresh=False)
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

