"""Ensembles on Dask: a tiny campaign on a LocalCluster and on a real `dask scheduler` with two
`dask worker` processes on loopback; identical data either way, resume, per-run failures, CLI.

The campaign is 2 speeds × 2 runs of a 40-disk drum (R = 0.02 m) recording 10 frames over one
turn, so each run is well under a second of engine time and the Dask start-up dominates.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from drumrheo.cli import main
from drumrheo.config import config_to_toml, run_seed
from drumrheo.data.dataset import open_dataset
from drumrheo.data.paths import checkpoint_path, manifest_path, rpm_label, run_dir, run_label
from drumrheo.sim.ensemble import simulate
from tiny_drum import tiny_drum

pytestmark = pytest.mark.timeout(300)

SPEEDS = (60.0, 120.0)


def tiny_config() -> dict[str, Any]:
    # 60 and 120 rpm at dt = 1 ms: 1000 and 500 steps per turn, whole steps per frame for 10
    # frames (docs/physics.md §1 asks for that), and ΩR·dt = 2.5e-4 m < 0.1 d at 120 rpm.
    return tiny_drum(SPEEDS, runs=2, n_frames=10)


def _frames(root: Path, table: str, rpm: float, run: int) -> pl.DataFrame:
    files = sorted(run_dir(root, table, rpm, run).glob("part-*.parquet"))
    assert files, f"no {table} files for {run_label(rpm, run)} in {root}"
    return pl.concat([pl.read_parquet(f, hive_partitioning=False) for f in files])


def assert_same_data(a: Path, b: Path) -> None:
    for rpm in SPEEDS:
        for run in (0, 1):
            for table in ("grains", "stats"):
                left, right = _frames(a, table, rpm, run), _frames(b, table, rpm, run)
                assert left.equals(right), f"{table} {run_label(rpm, run)} differ"


# --- a real cluster: `dask scheduler` + two `dask worker` processes on 127.0.0.1 --------------


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@contextlib.contextmanager
def real_cluster(root: Path, *extra: str) -> Iterator[dict[str, Any]]:
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, ports chosen by the OS;
    ``extra`` options (e.g. TLS) go to all three. Killed on exit, whatever happened."""
    sched_file = root / "scheduler.json"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}  # their logs, not our test's warnings
    common = ["--dashboard-address", "127.0.0.1:0", *extra]
    procs: list[subprocess.Popen[bytes]] = []
    with (root / "dask.log").open("wb") as log:
        try:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                 "0", "--scheduler-file", str(sched_file), *common],
                stdout=log, stderr=subprocess.STDOUT, env=env, cwd=root,
            ))
            deadline = time.monotonic() + 60
            while not sched_file.exists() or not sched_file.read_text().strip():
                assert procs[0].poll() is None, "dask scheduler exited"
                assert time.monotonic() < deadline, "dask scheduler did not start"
                time.sleep(0.1)
            address = json.loads(sched_file.read_text())["address"]
            assert address.split("://")[1].startswith("127.0.0.1:")
            for _ in range(2):
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                     "--nworkers", "1", "--host", "127.0.0.1", *common],
                    stdout=log, stderr=subprocess.STDOUT, env=env, cwd=root,
                ))
            yield {"address": address, "file": sched_file}
        finally:
            for proc in reversed(procs):
                _stop(proc)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    with real_cluster(tmp_path_factory.mktemp("cluster")) as info:
        from distributed import Client

        with Client(info["address"], timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            info["worker_pids"] = set(client.run(os.getpid).values())
        yield info


# --- the campaigns --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("local") / "ds"
    return simulate(tiny_config(), out, workers=2, progress=False)


@pytest.fixture(scope="module")
def remote_run(tmp_path_factory: pytest.TempPathFactory, dask_cluster: dict[str, Any]) -> Any:
    out = tmp_path_factory.mktemp("remote") / "ds"
    return simulate(tiny_config(), out, scheduler=dask_cluster["address"], progress=True)


def test_local_cluster_campaign(local_run: Any) -> None:
    assert local_run.ok, local_run.describe()
    assert "local Dask cluster of 2 worker(s)" in local_run.cluster
    # deterministic order: speeds as configured, then runs
    assert [(r.rpm, r.run) for r in local_run.results] == [(s, k) for s in SPEEDS for k in (0, 1)]
    assert all(r.status == "done" for r in local_run.results)
    for r in local_run.results:
        assert r.seed == run_seed(7, r.rpm, r.run)
        assert r.manifest is not None and r.manifest["complete"] is True
        assert r.manifest["seed"] == r.seed
    ds = open_dataset(local_run.out)
    assert sorted(ds.complete_runs) == [(s, k) for s in SPEEDS for k in (0, 1)]
    assert "4 computed" in local_run.describe()


def test_real_scheduler_gives_identical_data(local_run: Any, remote_run: Any,
                                             dask_cluster: dict[str, Any]) -> None:
    assert remote_run.ok, remote_run.describe()
    assert dask_cluster["address"] in remote_run.cluster
    # the runs really ran in the `dask worker` processes, not in this one
    ran_in = {int(str(r.worker).rsplit(":", 1)[1]) for r in remote_run.results}
    assert ran_in <= dask_cluster["worker_pids"] and os.getpid() not in ran_in
    assert [r.seed for r in remote_run.results] == [r.seed for r in local_run.results]
    assert_same_data(local_run.out, remote_run.out)


def test_resume_recomputes_only_the_deleted_run(local_run: Any, tmp_path: Path,
                                                dask_cluster: dict[str, Any]) -> None:
    out = tmp_path / "ds"
    shutil.copytree(local_run.out, out)
    gone = (120.0, 1)
    manifest_path(out, 120, 1).unlink()
    for table in ("grains", "stats", "contacts"):
        shutil.rmtree(run_dir(out, table, 120, 1), ignore_errors=True)
    kept = run_dir(out, "grains", 60, 0)
    before = {p.name: p.stat().st_mtime_ns for p in kept.iterdir()}
    # through the scheduler file this time
    summary = simulate(tiny_config(), out, scheduler=dask_cluster["file"], progress=False)
    assert summary.ok, summary.describe()
    status = {(r.rpm, r.run): r.status for r in summary.results}
    assert status.pop(gone) == "done"
    assert set(status.values()) == {"skipped"}
    assert {p.name: p.stat().st_mtime_ns for p in kept.iterdir()} == before
    assert_same_data(local_run.out, out)


def test_a_failing_run_is_reported_and_the_rest_complete(tmp_path: Path,
                                                         dask_cluster: dict[str, Any]) -> None:
    from drumrheo.sim.runner import run_one

    def flaky(config: dict[str, Any], out: Path, rpm: float, run: int, **kw: Any) -> Any:
        # defined here so it is pickled by value and runs unchanged on the workers
        if (rpm, run) == (60.0, 1):
            raise RuntimeError("engine exploded on purpose")
        return run_one(config, out, rpm, run, **kw)

    out = tmp_path / "ds"
    summary = simulate(tiny_config(), out, scheduler=dask_cluster["address"], progress=False,
                       run_fn=flaky)
    assert not summary.ok
    (bad,) = summary.failed
    assert (bad.rpm, bad.run, bad.status) == (60.0, 1, "failed")
    assert bad.error == "RuntimeError: engine exploded on purpose"
    assert "engine exploded on purpose" in str(bad.traceback)
    assert [r.status for r in summary.results].count("done") == 3
    text = summary.describe()
    assert "1 failed" in text and "rpm=60/run=1" in text and "engine exploded" in text
    assert sorted(open_dataset(out).complete_runs) == [(60.0, 0), (120.0, 0), (120.0, 1)]


def test_cli_simulate_resumes_and_reports(local_run: Any, tmp_path: Path,
                                          dask_cluster: dict[str, Any],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(config_to_toml(tiny_config()))
    out = tmp_path / "ds"
    shutil.copytree(local_run.out, out)
    args = ["simulate", "--config", str(config), "--out", str(out), "--no-progress",
            "--scheduler", dask_cluster["address"]]
    assert main(args) == 0
    assert "4 already complete" in capsys.readouterr().out
    assert main([*args, "--workers", "2"]) == 2  # --workers sizes a local cluster only
    err = capsys.readouterr().err.strip()
    assert err.startswith("drumrheo: error: workers = 2") and "\n" not in err


def test_bad_scheduler_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["simulate", "--preset", "quick", "--out", str(tmp_path / "ds"), "--no-progress"]
    assert main([*args, "--scheduler", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "scheduler" in err and "\n" not in err


def test_reproduce_tiny_campaign(tmp_path: Path, dask_cluster: dict[str, Any]) -> None:
    from drumrheo.sim.campaign import reproduce

    report = reproduce(tiny_config(), tmp_path / "ds", scheduler=dask_cluster["address"],
                       progress=False)
    assert report == tmp_path / "ds" / "results" / "report.html"
    html = report.read_text()
    assert html.count('<img alt="fig') == 8  # figures 1-8
    timing = json.loads((report.parent / "reproduce.json").read_text())
    assert timing["computed"] == 4 and timing["total_s"] > 0


@pytest.mark.slow
def test_reproduce_quick_preset(tmp_path: Path) -> None:
    """The README's main job, end to end (minutes: excluded from the default run)."""
    out = tmp_path / "quick"
    assert main(["reproduce", "--preset", "quick", "--out", str(out), "--no-progress"]) == 0
    html = (out / "results" / "report.html").read_text()
    assert html.count('<img alt="fig') == 8  # figures 1-8


def test_local_cluster_listens_on_loopback_only() -> None:
    """Whoever reaches a Dask scheduler runs code as us: nothing of the default cluster may
    listen beyond 127.0.0.1 (scheduler, dashboard if bokeh is installed, workers, nannies)."""
    import psutil

    from drumrheo.sim.cluster import close as _close
    from drumrheo.sim.cluster import connect as _connect

    client, cluster, _ = _connect(None, 2, 1, None)
    try:
        client.wait_for_workers(2, timeout=60)
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert all(a.startswith("tcp://127.0.0.1:") for a in client.scheduler_info()["workers"])
        me = psutil.Process()
        listening = [
            c.laddr for p in (me, *me.children(recursive=True))
            for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN
        ]
        assert len(listening) >= 3  # scheduler and two workers at least
        assert {addr.ip for addr in listening} == {"127.0.0.1"}
    finally:
        _close(client, cluster)


def test_tls_scheduler(tmp_path: Path) -> None:
    """A `tls://` scheduler with certificates: reached with the certificate options, refused
    in one line without them."""
    pytest.importorskip("cryptography", reason="Security.temporary() makes the certificates")
    from distributed.security import Security

    from drumrheo.errors import DrumrheoError
    from drumrheo.sim import cluster as sim_mod

    temp = Security.temporary()  # one self-signed certificate and key, PEM text
    ca, cert, key = tmp_path / "ca.pem", tmp_path / "cert.pem", tmp_path / "key.pem"
    ca.write_text(temp.tls_ca_file)
    cert.write_text(temp.tls_scheduler_cert)
    key.write_text(temp.tls_scheduler_key)
    tls = ["--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]
    root = tmp_path / "cluster"
    root.mkdir()
    with real_cluster(root, "--protocol", "tls", *tls) as info:
        assert info["address"].startswith("tls://127.0.0.1:")
        config = tiny_config()
        config["drum"]["rpm"] = [120.0]
        config["protocol"]["runs"] = 1
        summary = simulate(config, tmp_path / "ds", scheduler=info["address"], progress=False,
                           tls_ca_file=str(ca), tls_cert=str(cert), tls_key=str(key))
        assert summary.ok, summary.describe()
        assert summary.address.startswith("tls://")
        old = sim_mod.CONNECT_TIMEOUT_S
        sim_mod.CONNECT_TIMEOUT_S = 5
        try:
            with pytest.raises(DrumrheoError, match=r"^scheduler tls://.*cannot connect") as err:
                simulate(config, tmp_path / "ds", scheduler=info["address"], progress=False)
        finally:
            sim_mod.CONNECT_TIMEOUT_S = old
        assert "\n" not in str(err.value)


def test_reproduce_stops_before_the_analysis_when_a_run_failed(
        tmp_path: Path, dask_cluster: dict[str, Any]) -> None:
    from drumrheo.errors import SimulationError
    from drumrheo.sim.campaign import reproduce

    def broken(config: dict[str, Any], out: Path, rpm: float, run: int, **kw: Any) -> Any:
        raise ValueError(f"no engine today for {rpm_label(rpm)} rpm")

    with pytest.raises(SimulationError, match=r"^4 of 4 run\(s\) failed \(rpm=60/run=0: "
                                               r"ValueError: no engine today for 60 rpm\)"):
        reproduce(tiny_config(), tmp_path / "ds", scheduler=dask_cluster["address"],
                  progress=False, run_fn=broken)
    assert not (tmp_path / "ds" / "results").exists()


def _stop_a_stepping_simulate(tmp_path: Path, sig: int) -> tuple[int, str, dict[str, Any], Path]:
    """`drumrheo simulate` of one slow run, sent `sig` to its whole process group once the run
    is stepping: (exit code, stderr, config, dataset)."""
    import re
    import threading

    config = tiny_config()
    # one slow turn: 264 000 steps, about 9 s of engine on a fast core (at 1 rpm the run could
    # end within the 2 s the signal takes to reach it through the cluster)
    config["drum"]["rpm"] = [0.25]
    config["protocol"]["runs"] = 1
    toml = tmp_path / "slow.toml"
    toml.write_text(config_to_toml(config))
    out = tmp_path / "ds"
    proc = subprocess.Popen(
        [sys.executable, "-m", "drumrheo", "simulate", "--config", str(toml), "--out", str(out),
         "--workers", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )
    assert proc.stderr is not None and proc.stdout is not None
    err = bytearray()
    stepping = threading.Event()

    def read_bar(stream: Any) -> None:  # the progress bar says when the run is stepping
        while chunk := stream.read1(4096):
            err.extend(chunk)
            steps = re.findall(rb"\| *(\d+)/\d+ \[", bytes(err[-400:]))
            if steps and int(steps[-1]) > 0:
                stepping.set()

    reader = threading.Thread(target=read_bar, args=(proc.stderr,), daemon=True)
    reader.start()
    try:
        assert stepping.wait(timeout=90), bytes(err).decode(errors="replace")[-500:]
        os.killpg(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        reader.join(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    return proc.returncode, bytes(err).decode(errors="replace"), config, out


def test_ctrl_c_stops_the_runs_cleanly_and_a_rerun_resumes(tmp_path: Path) -> None:
    """SIGINT to the whole process group, as a terminal's Ctrl-C, while a run is stepping: exit
    130, the local worker survives it and stops its run cleanly (checkpoint kept, nothing
    half-written), and the rerun completes that run from its checkpoint."""
    code, err, config, out = _stop_a_stepping_simulate(tmp_path, signal.SIGINT)
    assert code == 130, err[-500:]
    assert "interrupted; completed runs are kept" in err
    _assert_stopped_cleanly_and_resumes(config, out)


def test_sigterm_stops_like_ctrl_c(tmp_path: Path) -> None:
    """Issue 13.7: SIGTERM to the process group, as SLURM or PBS send at wall time: the same clean
    stop as Ctrl-C, one line of ours saying how to resume, exit 143, no warning of
    multiprocessing's about leaked semaphores."""
    code, err, config, out = _stop_a_stepping_simulate(tmp_path, signal.SIGTERM)
    assert code == 143, err[-500:]
    ours = [line for line in err.splitlines() if line.startswith("drumrheo:")]
    assert ours == ["drumrheo: terminated (SIGTERM): running runs stopped at their checkpoints "
                    "and completed runs are kept; rerun the same command to resume"], err[-500:]
    assert "leaked semaphore" not in err and "Traceback" not in err, err[-1000:]
    _assert_stopped_cleanly_and_resumes(config, out)


def _assert_stopped_cleanly_and_resumes(config: dict[str, Any], out: Path) -> None:
    assert not list(out.rglob("*.tmp"))
    rpm = config["drum"]["rpm"][0]
    assert not manifest_path(out, rpm, 0).exists()
    assert checkpoint_path(out, rpm, 0).exists()
    summary = simulate(config, out, workers=1, progress=False)
    assert summary.ok, summary.describe()
    manifest = summary.results[0].manifest
    assert manifest is not None and manifest["timings"]["sessions"] == 2


def test_progress_sums_the_runs_steps() -> None:
    """The bar's arithmetic: estimates until a run reports its own total, finished runs count in
    full, failed ones stop counting towards the total (so the ETA does not wait for them)."""
    from drumrheo.sim.progress import ProgressBar as _Progress

    bar = _Progress(["60/0", "60/1"], {"60/0": 1000.0, "60/1": 1000.0}, enabled=False)
    bar.handle((0.0, {"key": "60/0", "phase": "recording", "step": 300, "total_steps": 1200}))
    bar.handle((0.0, {"key": "60/1", "phase": "settling", "step": 50, "total_steps": 900}))
    bar.handle((0.0, {"key": "elsewhere/0", "step": 5}))  # another campaign's event: ignored
    bar.handle((0.0, {"key": "60/0", "step": 200}))  # late, out-of-order event: never backwards
    assert (bar.step, bar.total) == ({"60/0": 300, "60/1": 50}, {"60/0": 1200, "60/1": 900})
    bar.finish("60/0", "done")
    bar.finish("60/1", "failed")
    assert (bar.step, bar.total) == ({"60/0": 1200, "60/1": 50}, {"60/0": 1200, "60/1": 50})


def test_progress_tells_running_runs_from_queued_ones(capsys: pytest.CaptureFixture[str]) -> None:
    """Runs that have not reported yet wait for a worker: the bar says queued, not running."""
    from drumrheo.sim.progress import ProgressBar as _Progress

    keys = ["60/0", "60/1", "60/2"]
    bar = _Progress(keys, dict.fromkeys(keys, 1000.0), enabled=True)
    bar.handle((0.0, {"key": "60/0", "phase": "transient", "step": 300, "total_steps": 1200}))
    bar.refresh()
    bar.finish("60/1", "skipped")
    bar.refresh()
    bar.close()
    lines = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert any("complete 0/3, running 1, queued 2" in line for line in lines), lines
    assert "complete 1/3, running 1, queued 1" in lines[-1], lines


def test_progress_rate_leaves_out_the_steps_made_before(
        capsys: pytest.CaptureFixture[str]) -> None:
    """A resumed run's first report and a skipped run move the bar, not its rate."""
    from drumrheo.sim.progress import ProgressBar as _Progress

    keys = ["60/0", "60/1"]
    bar = _Progress(keys, dict.fromkeys(keys, 1000.0), enabled=True)
    bar.handle((0.0, {"key": "60/0", "phase": "transient", "step": 600, "total_steps": 1000}))
    bar.finish("60/1", "skipped")
    bar.refresh()
    bar.handle((0.0, {"key": "60/0", "phase": "transient", "step": 610, "total_steps": 1000}))
    bar.refresh()
    assert (bar.bar.n, bar.bar.initial) == (1610, 1600)
    bar.close()
    capsys.readouterr()


def test_the_speed_guard_stops_one_run_and_the_campaign_goes_on(
        tmp_path: Path, dask_cluster: dict[str, Any]) -> None:
    """Issue 13.6: the engine's guard (solver.max_speed) tripped in one run, through the real
    engine: that run fails with the step, the grain and the speed in one line and leaves no
    manifest; the other runs of the campaign complete."""
    from drumrheo.sim.runner import run_one

    def guarded(config: dict[str, Any], out: Path, rpm: float, run: int, **kw: Any) -> Any:
        if (rpm, run) == (120.0, 0):  # a limit any falling grain passes within a few steps
            config = {**config, "solver": {**config["solver"], "max_speed": 1e-3}}
        return run_one(config, out, rpm, run, **kw)

    out = tmp_path / "ds"
    summary = simulate(tiny_config(), out, scheduler=dask_cluster["address"], progress=False,
                       run_fn=guarded)
    (bad,) = summary.failed
    assert (bad.rpm, bad.run, bad.status) == (120.0, 0, "failed")
    assert "\n" not in bad.error
    assert re.search(r"step \d+: grain \d+ moves at [0-9.]+ m/s, beyond solver\.max_speed = "
                     r"0\.001 m/s", bad.error), bad.error
    assert not manifest_path(out, 120.0, 0).exists()
    assert sorted(open_dataset(out).complete_runs) == [(60.0, 0), (60.0, 1), (120.0, 1)]
