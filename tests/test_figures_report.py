"""Figures 1–8 and report.html from an analysis of a small synthetic drum."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from matplotlib.figure import Figure
from PIL import Image

from drumrheo.analysis import analyze
from drumrheo.data import synthetic as sy
from drumrheo.errors import DatasetError
from drumrheo.fields.grain_scale import FIELDS_PARQUET_COLUMNS
from drumrheo.report.figures import FIGURES
from drumrheo.report.render import render_figures
from drumrheo.report.results import load_results


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = sy.write_flowing_drum(tmp_path_factory.mktemp("d") / "ds", runs=3, n_frames=1)
    return analyze(root, n_boot=20)


def test_outputs_follow_design(results: Path) -> None:
    schema = pq.read_schema(results / "fields.parquet")
    assert schema.names == list(FIELDS_PARQUET_COLUMNS)
    meta = json.loads(schema.metadata[b"drumrheo"])
    assert set(meta["surface_angle_deg"]) == {"2", "6"}
    assert meta["cell_d"] == 1.0 and meta["strain_rate_convention"] == "study"
    assert meta["source"].endswith("ds")
    prof = pq.read_table(results / "profiles.parquet").to_pydict()
    assert set(prof["ix"]) == {0}
    fits = json.loads((results / "fits.json").read_text())
    for key in ("2", "6"):
        f = fits[key]
        for k in ("surface_angle_deg", "flowing_layer_thickness_d", "creep_length_d",
                  "creep_length_d_ci", "mu_fit", "nu_fit"):
            assert k in f
        assert set(f["mu_fit"]) == {"mu_s", "mu_2", "I0"} and set(f["nu_fit"]) == {"nu_max", "a"}
        # write_flowing_drum: ξ = 1.5 d below a 6 d layer whose surface is at z = 0.5 d
        assert f["creep_length_d"] == pytest.approx(1.5, rel=0.02)
        assert f["flowing_layer_thickness_d"] == pytest.approx(6.5, abs=0.3)
        # the nonlocal fit runs on the creep cells below z0 = −6 d down to the last cell above
        # the drum wall (its μ is μ(I) + noise, ~μ_s in the creep: no test of the model itself)
        nl = f["nonlocal"]
        assert set(nl["A"]) == {"value", "ci", "se"} and nl["A"]["value"] > 0
        assert nl["creep_z_d"][1] in (-7.0, -6.0) and nl["n_creep_cells"] >= 3
        assert nl["domain_z_d"][1] == nl["creep_z_d"][1] + 1  # the cell at or above z0
        assert set(nl["r2_log_u"]) == {"nonlocal", "local", "measured_rate"}
        assert len(nl["profile"]["z_d"]) == len(nl["profile"]["g_nonlocal"])


def test_figures_return_figures_and_pngs_at_150_dpi(results: Path) -> None:
    r = load_results(results)
    for name, fn in FIGURES:
        fig = fn(r)
        assert isinstance(fig, Figure), name
        assert fig.axes and all(ax.get_xlabel() for ax in fig.axes if ax.get_label() != "<colorbar>"
                                and ax.get_images() == [] and ax.collections == [])
    for name, _ in FIGURES:
        png = results / "figures" / f"{name}.png"
        with Image.open(png) as im:
            dpi = im.info.get("dpi")
        assert dpi is not None and round(dpi[0]) == 150, name


def test_report_is_self_contained(results: Path) -> None:
    html = (results / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 9  # figures 1–8 and run health
    assert "<h2>Nonlocal test" in html and "Kamrin" in html
    assert '<h2>Run health</h2>' in html and 'alt="run_health"' in html
    assert "src=\"http" not in html and "<script" not in html
    assert "μ_s" in html and "rpm 6" in html and "[campaign]" in html
    assert "strain-rate convention <b>study</b>" in html


def test_render_figures_again_and_bad_dir(results: Path, tmp_path: Path) -> None:
    assert render_figures(results) == results / "report.html"
    with pytest.raises(DatasetError, match="not an analysis results directory"):
        render_figures(tmp_path)
