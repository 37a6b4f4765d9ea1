"""The run-health figure: drawn from a full stats table (drumrheo.data.synthetic), from a
foreign one with columns missing (their panels left out, one warning naming them), not at all
without a stats table; embedded in report.html."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from drumrheo.data import synthetic as sy
from drumrheo.data.paths import run_dir
from drumrheo.report.health import HEALTH_FILE, PANELS, health_figure, write_health
from drumrheo.report.html import health_section

RUNS = 2


def _panels(fig: object) -> list[str]:
    return [ax.get_ylabel() for ax in fig.axes if ax.get_visible()]  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = sy.write_flowing_drum(tmp_path_factory.mktemp("health") / "ds", speeds=(6.0,),
                                 runs=RUNS, n_frames=4)
    # stats that move: a kinetic energy decaying over the settling row, then steady
    for run in range(RUNS):
        part = run_dir(root, "stats", 6.0, run) / "part-0.parquet"
        t = pq.read_table(part)
        ke = np.linspace(1.0, 0.1, t.num_rows) * (1 + run)
        t = t.set_column(t.schema.get_field_index("kinetic_energy"), "kinetic_energy",
                         pa.array(ke))
        pq.write_table(t, part)
    return root


def test_full_stats_table_gives_every_panel(dataset: Path, tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = health_figure(dataset)
    assert fig is not None
    assert _panels(fig) == [label for _, label, _, _ in PANELS]
    energy = fig.axes[0]
    runs = [line for line in energy.get_lines() if line.get_linestyle() == "-"]
    assert len(runs) == RUNS and energy.get_yscale() == "log"
    np.testing.assert_allclose(runs[1].get_ydata(), np.linspace(2.0, 0.2, 5))
    # one dashed vertical per run where recording starts (after the settling row)
    starts = [line for line in energy.get_lines() if line.get_linestyle() == "--"]
    assert len(starts) == RUNS
    path = write_health(dataset, tmp_path)
    assert path == tmp_path / HEALTH_FILE and path.stat().st_size > 10_000


def test_missing_columns_are_left_out_with_one_warning(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "foreign"
    shutil.copytree(dataset, root)
    dropped = ["wall_power", "sweeps_mean", "sweeps_max", "max_overlap_d", "step", "phase"]
    for run in range(RUNS):
        part = run_dir(root, "stats", 6.0, run) / "part-0.parquet"
        t = pq.read_table(part)
        pq.write_table(t.drop_columns(dropped), part)
    with pytest.warns(UserWarning) as record:
        fig = health_figure(root)
    assert len(record) == 1
    assert "lacks wall_power, sweeps_mean, sweeps_max, max_overlap_d: their run-health" in str(
        record[0].message)
    assert fig is not None
    assert _panels(fig) == ["kinetic energy, J/m", "surface angle (engine), °",
                            "wall torque, N·m/m (CCW +)", "unconverged steps since the last row"]
    assert "not in the stats table: wall_power" in fig.texts[0].get_text()


def test_no_stats_table_no_figure(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "bare"
    shutil.copytree(dataset, root, ignore=shutil.ignore_patterns("stats"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert health_figure(root) is None and write_health(root, tmp_path) is None


def test_report_section_embeds_the_figure_or_says_why_not(dataset: Path,
                                                          tmp_path: Path) -> None:
    """(report.html as a whole, with this section, is checked in test_figures_report.py)"""
    section = health_section(write_health(dataset, tmp_path))
    assert 'alt="run_health"' in section and section.count("data:image/png;base64,") == 1
    assert "no stats table" in health_section(None)
