"""benchmarks/numerics.py (issue 10, item 2): how a variant is spelled and refused."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

from drumrheo.errors import ConfigError


def _numerics() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "numerics", Path(__file__).parents[1] / "benchmarks" / "numerics.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_variant_is_nested_overrides_with_numbers_parsed() -> None:
    nm = _numerics()
    v = nm.parse_variant("solver.tol=1.666e-4,solver.dt=1.25e-4,protocol.n_frames=50")
    assert v == {"solver": {"tol": 1.666e-4, "dt": 1.25e-4}, "protocol": {"n_frames": 50}}
    assert nm.variant_name(v) == "tol=0.0001666_dt=0.000125_n_frames=50"


@pytest.mark.parametrize("spec", ["tol=1e-5", "solver.tol", "=3", "solver.=1"])
def test_a_malformed_variant_is_refused(spec: str) -> None:
    with pytest.raises(ConfigError, match="section.key=value"):
        _numerics().parse_variant(spec)


def test_a_bad_value_exits_2_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert _numerics().main(["--rpm", "12", "--variant", "solver.tol=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tol" in err
