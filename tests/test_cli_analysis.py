"""`drumrheo analyze`, `figures` and `info` through the CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drumrheo.cli import main
from drumrheo.data import synthetic as sy
from drumrheo.data.paths import manifest_path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sy.write_flowing_drum(tmp_path_factory.mktemp("c") / "ds", speeds=(6.0,), runs=2,
                                 n_frames=1)


def test_analyze_figures_info(dataset: Path, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "res"
    assert main(["analyze", str(dataset), "--out", str(out), "--convention", "jop"]) == 0
    assert f"results written to {out}" in capsys.readouterr().out
    fits = json.loads((out / "fits.json").read_text())
    assert fits["6"]["strain_rate_convention"] == "jop"
    assert main(["figures", str(out)]) == 0
    assert "report.html" in capsys.readouterr().out
    assert main(["info", str(dataset)]) == 0
    text = capsys.readouterr().out
    assert "rpm 6: 2 complete run(s)" in text


def test_default_out_and_cell(dataset: Path) -> None:
    assert main(["analyze", str(dataset), "--cell", "1.5"]) == 0
    meta = json.loads((dataset / "results" / "summary.json").read_text())["fields"]
    assert meta["cell_d"] == 1.5


@pytest.mark.parametrize("args", [["analyze"], ["figures"], ["info"]])
def test_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    args: list[str]) -> None:
    (tmp_path / "empty").mkdir()
    assert main([*args, str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drumrheo: error: ") and "\n" not in err


def test_incomplete_runs_are_named(dataset: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    manifest = manifest_path(ds, 6, 1)
    body = json.loads(manifest.read_text())
    body["complete"] = False
    manifest.write_text(json.dumps(body))
    with pytest.warns(UserWarning, match=r"rpm=6/run=1"):
        assert main(["analyze", str(ds), "--out", str(tmp_path / "r")]) == 0
    fits = json.loads((tmp_path / "r" / "fits.json").read_text())
    assert fits["6"]["runs"] == 1


@pytest.mark.parametrize("cell", ["0", "-1", "nan", "0.3"])
def test_bad_cell_is_one_line_exit_2(dataset: Path, tmp_path: Path, cell: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A bad --cell (0.3 d is below the largest grain radius) is a ConfigError naming the field:
    exit 2, one line."""
    assert main(["analyze", str(dataset), "--out", str(tmp_path / "r"), "--cell", cell]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drumrheo: error: cell = ") and "allowed" in err and "\n" not in err
