"""Soak: many short runs through a real Dask cluster while runs and workers are SIGKILLed.

    python benchmarks/soak.py [--runs 200] [--workers 2] [--kill-every 2.0] [--seed 1]
                              [--out DIR] [--json FILE]

A `dask scheduler` and ``--workers`` `dask worker` processes (each with its nanny) on 127.0.0.1
run one campaign of ``--runs`` runs of a 40-disk drum (speeds drawn from the valid ones, a random
base seed; 10 frames per run, a checkpoint at every part of 2 frames). Every ``--kill-every``
seconds on average a fault is injected: a worker process SIGKILLed while it runs (its nanny starts
a new one: the run is lost mid-way), or a worker and its nanny both (the worker is gone; a new
`dask worker` joins). The campaign is rerun, as a user would, until every run is complete (at
most 5 times). Then the same campaign runs undisturbed into a second directory and every run's
tables are compared with its twin's.

Prints (and writes as JSON) runs completed, resumed (more than one session), failed on the way
(with their errors), faults injected, bytes written, wall time; exits 1 if a run is missing or
differs from its twin.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

# Whole steps per frame at dt = 1 ms over 10 frames, and ΩR·dt < 0.1 d in a drum of R = 2 cm.
SPEEDS = (30.0, 40.0, 50.0, 60.0, 75.0, 100.0, 120.0, 150.0)


def soak_config(runs: int, rng: random.Random) -> dict[str, Any]:
    from drumrheo.config import load_config

    speeds = sorted(rng.sample(SPEEDS, k=min(len(SPEEDS), max(1, runs // 2))))
    per_speed = -(-runs // len(speeds))
    return load_config(
        "quick",
        grains={"n": 40},
        drum={"radius": 0.02, "rpm": speeds},
        solver={"dt": 1.0e-3},
        protocol={"runs": per_speed, "seed": rng.randrange(2**32), "n_frames": 10,
                  "transient_turns": 0.1, "settle_max_s": 0.5, "frames_per_part": 2,
                  "frames_per_row_group": 1},
    )


class Cluster:
    """A scheduler and workers as separate processes, logs to one file."""

    def __init__(self, root: Path, workers: int):
        self.root = root
        self.log = (root / "dask.log").open("ab")
        self.env = {**os.environ, "PYTHONWARNINGS": "ignore"}
        self.procs: list[subprocess.Popen[bytes]] = []
        sched_file = root / "scheduler.json"
        self.procs.append(self._spawn(["scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--scheduler-file", str(sched_file)]))
        deadline = time.monotonic() + 120
        while not (sched_file.exists() and sched_file.read_text().strip()):
            if time.monotonic() > deadline or self.procs[0].poll() is not None:
                raise RuntimeError("dask scheduler did not start")
            time.sleep(0.1)
        self.address = json.loads(sched_file.read_text())["address"]
        for _ in range(workers):
            self.add_worker()

    def _spawn(self, args: list[str]) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "dask", *args, "--dashboard-address", "127.0.0.1:0"],
            stdout=self.log, stderr=subprocess.STDOUT, env=self.env, cwd=self.root,
        )

    def add_worker(self) -> None:
        self.procs.append(self._spawn(["worker", self.address, "--nthreads", "1",
                                       "--nworkers", "1", "--host", "127.0.0.1"]))

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.log.close()


@contextlib.contextmanager
def cluster(root: Path, workers: int) -> Iterator[Cluster]:
    c = Cluster(root, workers)
    try:
        yield c
    finally:
        c.close()


def chaos(c: Cluster, stop: threading.Event, mean_s: float, rng: random.Random,
          faults: collections.Counter[str]) -> None:
    """Until `stop`: after exponential waits, SIGKILL a busy worker (its nanny restarts it) or
    a worker with its nanny (then a new worker joins)."""
    import psutil
    from distributed import Client

    with Client(c.address, timeout=60) as client:
        # the first fault as soon as a worker is busy, so that even a short soak on a fast
        # machine has one
        wait = min(0.2, mean_s)
        while not stop.wait(wait):
            try:
                busy = [w for w, tasks in client.processing().items() if tasks]
                if not busy:
                    continue
                wait = rng.expovariate(1.0 / mean_s)
                pids = client.run(os.getpid, workers=[rng.choice(busy)], nanny=False)
                worker = psutil.Process(next(iter(pids.values())))
                if rng.random() < 0.7:
                    worker.kill()
                    faults["run killed (worker SIGKILLed, nanny restarts it)"] += 1
                else:
                    nanny = worker.parent()
                    if nanny is not None:
                        nanny.kill()
                    worker.kill()
                    c.add_worker()
                    faults["worker lost (worker and nanny SIGKILLed, a new one joins)"] += 1
            except Exception as err:  # the chosen worker died already, a race: try again
                faults[f"fault not injected ({type(err).__name__})"] += 1


def tables_of(root: Path, rpm: float, run: int) -> dict[str, Any]:
    import polars as pl

    from drumrheo.data.paths import run_dir

    out = {}
    for table in ("grains", "stats"):
        files = sorted(run_dir(root, table, rpm, run).glob("part-*.parquet"),
                       key=lambda p: int(p.stem.split("-")[1]))
        out[table] = pl.concat([pl.read_parquet(f, hive_partitioning=False) for f in files])
    return out


def soak(runs: int, workers: int, kill_every: float, seed: int, out: Path) -> dict[str, Any]:
    from drumrheo.data.manifest import read_manifest
    from drumrheo.data.paths import manifest_path
    from drumrheo.sim.ensemble import simulate

    rng = random.Random(seed)
    config = soak_config(runs, rng)
    data, twin = out / "ds", out / "twin"
    keys = [(r, k) for r in config["drum"]["rpm"] for k in range(config["protocol"]["runs"])]
    faults: collections.Counter[str] = collections.Counter()
    failures: collections.Counter[str] = collections.Counter()
    passes = []
    t0 = time.perf_counter()
    (out / "cluster").mkdir(parents=True)
    with cluster(out / "cluster", workers) as c:
        stop = threading.Event()
        monkey = threading.Thread(target=chaos, args=(c, stop, kill_every, rng, faults))
        monkey.start()
        try:
            for attempt in range(5):
                summary = simulate(config, data, scheduler=c.address, progress=False)
                passes.append({"computed": summary.count("done"),
                               "skipped": summary.count("skipped"),
                               "failed": len(summary.failed), "wall_s": summary.wall_s})
                for r in summary.failed:
                    failures[" ".join(str(r.error).split()[:6])] += 1
                if summary.ok:
                    break
                if attempt == 2:  # the rest without faults: nothing may stay lost
                    stop.set()
        finally:
            stop.set()
            monkey.join()
        disturbed_s = time.perf_counter() - t0
        twin_summary = simulate(config, twin, scheduler=c.address, progress=False)
    manifests = {k: read_manifest(manifest_path(data, *k)) for k in keys}
    complete = [k for k, m in manifests.items() if m is not None and m.get("complete") is True]
    resumed = [k for k in complete if manifests[k]["timings"]["sessions"] > 1]  # type: ignore[index]
    differ = []
    for k in complete:
        a, b = tables_of(data, *k), tables_of(twin, *k)
        if not all(a[t].equals(b[t]) for t in a):
            differ.append(f"rpm={k[0]:g}/run={k[1]}")
    written = sum(p.stat().st_size for p in data.rglob("*") if p.is_file())
    return {
        "runs": len(keys),
        "speeds": config["drum"]["rpm"],
        "workers": workers,
        "kill_every_s": kill_every,
        "faults": dict(faults),
        "faults_injected": sum(n for f, n in faults.items() if not f.startswith("fault not")),
        "passes": passes,
        "completed": len(complete),
        "resumed": len(resumed),
        "failed_on_the_way": dict(failures),
        "lost": len(keys) - len(complete),
        "differ_from_twin": differ,
        "twin_ok": twin_summary.ok,
        "bytes_written": written,
        "disturbed_wall_s": disturbed_s,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--kill-every", type=float, default=2.0,
                        help="mean seconds between faults")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, help="work directory (default: a temporary one)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    work = args.out or Path(tempfile.mkdtemp(prefix="drumrheo-soak-"))
    try:
        report = soak(args.runs, args.workers, args.kill_every, args.seed, work)
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    ok = report["lost"] == 0 and not report["differ_from_twin"] and report["twin_ok"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
