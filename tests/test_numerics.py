"""benchmarks/numerics.py (issue 10, item 2): how a variant is spelled and refused."""

from __future__ import annotations

import pytest

from benchmark_script import benchmark_script
from drumrheo.errors import ConfigError


def test_a_variant_is_nested_overrides_with_numbers_parsed() -> None:
    nm = benchmark_script("numerics")
    v = nm.parse_variant("solver.tol=1.666e-4,solver.dt=1.25e-4,protocol.n_frames=50")
    assert v == {"solver": {"tol": 1.666e-4, "dt": 1.25e-4}, "protocol": {"n_frames": 50}}
    assert nm.variant_name(v) == "tol=0.0001666_dt=0.000125_n_frames=50"


@pytest.mark.parametrize("spec", ["tol=1e-5", "solver.tol", "=3", "solver.=1"])
def test_a_malformed_variant_is_refused(spec: str) -> None:
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        benchmark_script("numerics").parse_variant(spec)


def test_a_bad_value_exits_2_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert benchmark_script("numerics").main(["--rpm", "12", "--variant", "solver.tol=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tol" in err
