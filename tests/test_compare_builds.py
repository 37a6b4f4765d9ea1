"""benchmarks/compare_builds.py: the figure it reads, the speed-ups it reports, its one-line
errors. The bench is stood in for by a script that prints a given figure."""

from __future__ import annotations

import importlib.util
import os
import stat
import sys
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "compare_builds", Path(__file__).resolve().parent.parent / "benchmarks" / "compare_builds.py")
assert _SPEC is not None and _SPEC.loader is not None
compare = importlib.util.module_from_spec(_SPEC)
sys.modules["compare_builds"] = compare
_SPEC.loader.exec_module(compare)


def fake_bench(tmp_path: Path, name: str, body: str) -> str:
    path = tmp_path / name
    path.write_text(f"#!{sys.executable}\nimport sys\n{body}\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


def test_the_speed_up_is_the_first_commands_time_over_the_others_round_by_round() -> None:
    # Round by round 2.0, 2.5 and 1.0 times faster: the median is 2.0, whatever the medians of
    # the times themselves (40 / 20 would say 2.0 too, 30 / 20 1.5).
    summary = compare.ratio_summary([40.0, 50.0, 20.0], [20.0, 20.0, 20.0])
    assert summary.startswith("median 2.000")
    assert summary.endswith("range 1.000–2.500")


def test_the_figure_is_the_last_wall_line_the_bench_printed() -> None:
    line = "wall seconds per simulated second : {}\n"
    out = "restored x\n" + line.format(12.5) + line.format(7.25)
    assert compare.figure(out, "a") == 7.25
    with pytest.raises(compare.CompareError, match="b: no 'wall seconds per simulated second'"):
        compare.figure("sweeps per step: 3\n", "b")


def test_alternated_and_side_by_side_runs_report_per_round_speed_ups(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    slow = fake_bench(tmp_path, "slow", 'print("wall seconds per simulated second : 30.0")')
    # The bench arguments reach the command: the fast one prints its first one as its figure.
    fast = fake_bench(tmp_path, "fast",
                      'print("wall seconds per simulated second : " + sys.argv[1])')
    args = ["--run", f"slow={slow}", "--run", f"fast={fast}", "--rounds", "3",
            "--cwd", str(tmp_path), "--", "12.0"]
    assert compare.main(args) == 0
    out = capsys.readouterr().out
    assert "round 3: slow 30.0  fast 12.0" in out
    assert "fast: median 12.00; faster than slow: median 2.500" in out
    if len(os.sched_getaffinity(0)) >= 2:
        assert compare.main([*args[:-2], "--side-by-side", "--", "15.0"]) == 0
        assert "faster than slow: median 2.000" in capsys.readouterr().out


def test_bad_input_gets_one_line_naming_the_option(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ok = fake_bench(tmp_path, "ok", 'print("wall seconds per simulated second : 1.0")')
    broken = fake_bench(tmp_path, "broken", 'print("panicked"); sys.exit(3)')
    cases = [
        (["--run", f"a={ok}"], "--run: give at least 2 commands, got 1"),
        (["--run", "a", "--run", f"b={ok}"], "--run 'a': expected NAME=COMMAND"),
        (["--run", f"a={ok}", "--run", f"b={ok}", "--rounds", "0"], "--rounds: must be at least 1"),
        (["--run", f"a={ok}", "--run", f"b={ok}", "--run", f"c={ok}", "--side-by-side"],
         "--side-by-side: needs exactly 2 commands, got 3"),
        (["--run", f"a={ok}", "--run", f"b={broken}", "--rounds", "1"],
         "b: exit status 3 (panicked)"),
    ]
    for argv, message in cases:
        assert compare.main([*argv, "--cwd", str(tmp_path)]) == 1
        err = capsys.readouterr().err.strip()
        assert err == f"compare_builds: {message}" or err.startswith(f"compare_builds: {message}")
        assert "\n" not in err
