"""The short soak (issue 13, item 5): benchmarks/soak.py with a few runs on a real Dask cluster
while runs and workers are SIGKILLed; nothing may be lost and every run must equal its
undisturbed twin. The full soak (200 runs) is `python benchmarks/soak.py`."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmark_script import benchmark_script

# In the default run (issue 13: at most 2 minutes): 25-55 s on the shared 2-core machine at load 8,
# but 440 s at load 20, where each worker restart costs seconds.
pytestmark = pytest.mark.timeout(900)


def test_short_soak(tmp_path: Path) -> None:
    soak = benchmark_script("soak")
    report = soak.soak(runs=6, workers=2, kill_every=3.0, seed=3, out=tmp_path / "soak")
    assert report["faults_injected"] >= 1, report
    assert report["lost"] == 0, report
    assert report["completed"] == report["runs"] == 6, report
    assert report["differ_from_twin"] == [] and report["twin_ok"], report
