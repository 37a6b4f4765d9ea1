"""Generated configurations (issue 13, item 3): every field of every section, given values of
every type (NaN, ±inf, negative, zero, huge, wrong types), unknown keys and wrong sections,
written as TOML. Each either validates, and then a few engine steps of it stay finite, inside the
drum and without overlap blow-up, or `drumrheo simulate --config` exits 2 with one line naming
the field and its allowed range: never a traceback, never a Rust panic message.

The default run draws a bounded number of examples; the ``slow`` profile draws many more
(``pytest -m slow tests/test_config_fuzz.py``).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drumrheo.cli import main
from drumrheo.config import FIELD_TYPES, load_config, toml_key
from drumrheo.errors import ConfigError, SimulationError
from drumrheo.sim.engine import Simulation
from tiny_drum import tiny_drum_sections

#: The 40-disk drum of tests/test_campaign.py as the partial config a user would write.
BASE: dict[str, Any] = tiny_drum_sections([60.0, 120.0], runs=2, n_frames=10)
QUICK = load_config("quick")

FEW = settings(max_examples=100, deadline=None, derandomize=True,
               suppress_health_check=[HealthCheck.too_slow])
MANY = settings(max_examples=3000, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


# --- TOML text for any value, including the ones no config may hold ---------------------------


def toml_string(text: str) -> str:
    # JSON's escapes are TOML's, but for surrogate pairs (TOML escapes a whole code point) and
    # DEL, which TOML wants escaped
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_string(str(k))} = {toml_value(v)}"
                               for k, v in value.items() if v is not None) + "}"
    raise TypeError(value)


def to_toml(config: dict[str, Any]) -> str:
    lines = [f"{toml_string(str(k))} = {toml_value(v)}" for k, v in config.items()
             if not isinstance(v, dict) and v is not None]
    for section, body in config.items():
        if isinstance(body, dict):
            lines.append(f"[{toml_string(str(section))}]")
            lines += [f"{toml_string(str(k))} = {toml_value(v)}" for k, v in body.items()
                      if v is not None]
    return "\n".join(lines) + "\n"


# --- what is generated --------------------------------------------------------------------------

SPECIAL_FLOATS = [0.0, -0.0, -1.0, 1e-300, 5e-324, 1e308, -1e308, math.nan, math.inf, -math.inf]
SPECIAL_INTS = [0, -1, 1, 2**31, 2**32 - 1, 2**32, 2**63, 2**64 - 1, 2**64, -(2**63), 10**30]
SCALES = [0.0, -1.0, 1e-9, 1e-3, 0.5, 0.9, 1.1, 2.0, 10.0, 1e3, 1e9]

any_value = st.recursive(
    st.one_of(
        st.none(), st.booleans(), st.sampled_from(SPECIAL_FLOATS), st.sampled_from(SPECIAL_INTS),
        st.floats(), st.integers(), st.text(max_size=8),
    ),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=2),
    max_leaves=4,
)


def near(default: Any) -> st.SearchStrategy[Any]:
    """Values of the field's own type near its default: most of the valid configs come from
    here (a factor, a sign change, an integer step)."""
    if isinstance(default, bool) or default is None:
        return any_value
    if isinstance(default, int):
        return st.sampled_from([0, 1, 2, 3, 7, 100, 10**4, 2**32 - 1]).map(
            lambda k: k if k != 7 else default + 1)
    if isinstance(default, float):
        return st.sampled_from(SCALES).map(lambda s: default * s)
    if isinstance(default, str):
        return st.sampled_from(["predicted_gap", "gap_term", "closing_gap", "gap", "",
                                default.upper()])
    if isinstance(default, list):
        return st.lists(st.sampled_from([60.0, -60.0, 120.0, 30.0, 1e-3, 1e6, 0.0, 59.999]),
                        max_size=3)
    return any_value


@st.composite
def mutation(draw: st.DrawFn) -> tuple[str, str | None, Any]:
    """(section, key, value): a known field, an unknown key, a wrong section, or a section
    replaced whole."""
    kind = draw(st.sampled_from(["field"] * 6 + ["unknown key", "wrong section", "section"]))
    section = draw(st.sampled_from(sorted(FIELD_TYPES)))
    if kind == "wrong section":
        section = draw(st.sampled_from(["drums", "Grains", "", "engine", "preset"]))
        return section, None, draw(any_value)
    if kind == "section":
        return section, None, draw(any_value)
    if kind == "unknown key":
        other = draw(st.sampled_from([k for s, f in FIELD_TYPES.items() if s != section
                                      for k in f]))
        key = draw(st.sampled_from([other, "bogus", "Radius", ""]))
        return section, key, draw(any_value)
    key = draw(st.sampled_from(sorted(FIELD_TYPES[section])))
    default = BASE.get(section, {}).get(key, QUICK[section].get(key))
    return section, key, draw(st.one_of(near(default), any_value))


def mutated(changes: list[tuple[str, str | None, Any]]) -> dict[str, Any]:
    config = copy.deepcopy(BASE)
    for section, key, value in changes:
        if key is None:
            config[section] = value
        else:
            body = config.setdefault(section, {})
            if isinstance(body, dict):
                body[key] = value
            else:
                config[section] = {key: value}
    return config


# --- the properties -----------------------------------------------------------------------------

#: What an error line may begin with: a field, a section, or the TOML parser's "config: ".
NAMES = {f"{s}.{k}" for s, f in FIELD_TYPES.items() for k in f} | set(FIELD_TYPES) | {"preset"}


def cli_error(path: Path, out: Path) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["simulate", "--config", str(path), "--out", str(out), "--no-progress"])
    return code, err.getvalue()


def assert_one_line_naming_a_field(text: str, config: dict[str, Any]) -> None:
    text = text.strip()
    assert "\n" not in text, text
    assert "panicked" not in text and "Traceback" not in text, text
    assert text.startswith("drumrheo: error: "), text
    message = text.removeprefix("drumrheo: error: ")
    unknown = {toml_key(s) for s in config} | {
        f"{toml_key(s)}.{toml_key(k)}" for s, body in config.items() if isinstance(body, dict)
        for k in body}
    assert any(message.startswith(f"{name}{end}") for name in NAMES | unknown
               for end in (": ", " = ", " and ")), message
    assert re.search(r"allowed|missing|give one of them", message), message


def reachable_speed(config: dict[str, Any]) -> float:
    """A speed grains reach in a sane run: free fall across the drum plus the wall's speed."""
    radius = config["drum"]["radius"]
    omega = max(abs(r) for r in config["drum"]["rpm"]) * math.pi / 30
    return math.sqrt(2 * 9.81 * 2 * radius) + omega * radius


def few_steps(config: dict[str, Any]) -> str:
    """A few steps at the first speed: finite, inside the drum, no overlap blow-up; or, when
    the config's own speed bound is below what any run reaches, the engine's guard stops it in
    one line naming the step, the grain and the speed."""
    sim = Simulation(config, seed=1)
    sim.set_rpm(config["drum"]["rpm"][0])
    try:
        sim.advance(5)
    except SimulationError as err:
        text = str(err)
        assert config["solver"]["max_speed"] < reachable_speed(config), text
        assert "\n" not in text and re.match(r"step \d+: grain \d+ moves at", text), text
        return "stopped by solver.max_speed"
    g = sim.grains()
    x, y, r = g["x"], g["y"], g["radius"]
    for name in ("x", "y", "vx", "vy", "omega"):
        assert np.isfinite(g[name]).all(), name
    radius = config["drum"]["radius"]
    d = float(np.mean(r)) * 2
    assert (np.hypot(x, y) + r <= radius + 0.05 * d).all(), "a grain left the drum"
    gaps = sim.contacts()["gap"]
    assert gaps.size == 0 or gaps.min() > -0.05 * d, f"overlap of {-gaps.min() / d:.3f} d"
    return "stepped"


def without_none(value: Any) -> Any:
    """What TOML can say of a value: a None (no TOML spelling) is a key left out."""
    if isinstance(value, dict):
        return {k: without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [without_none(v) for v in value if v is not None]
    return value


def check(changes: list[tuple[str, str | None, Any]], tmp: Path) -> str:
    config = mutated(changes)
    # The Python API (None included) refuses in one line naming a field, or resolves.
    try:
        load_config(config)
    except ConfigError as err:
        assert_one_line_naming_a_field(f"drumrheo: error: {err}", config)
    path = tmp / "c.toml"
    path.write_text(to_toml(without_none(config)))
    try:
        resolved = load_config(path)
    except ConfigError:
        code, err = cli_error(path, tmp / "out")
        assert code == 2, err
        assert_one_line_naming_a_field(err, config)
        return "refused"
    assert load_config(without_none(config)) == resolved  # the dict and its TOML agree
    grains = resolved["grains"]["n"] or 0
    sweeps = resolved["solver"]["check_every"] * resolved["solver"]["max_checks"]
    # Bigger drums and step budgets are valid but not for a test of seconds (the engine
    # benches step those).
    if grains <= 2000 and sweeps <= 10**5:
        return few_steps(resolved)
    return "valid"


def test_field_table_is_the_engines() -> None:
    """FIELD_TYPES (python/drumrheo/config.py) lists exactly the fields of the Rust config."""
    assert {s: set(f) for s, f in FIELD_TYPES.items()} == {
        s: set(body) for s, body in QUICK.items() if s != "preset"
    }


@FEW
@given(changes=st.lists(mutation(), min_size=1, max_size=3))
def test_generated_configs_validate_and_step_or_name_the_field(
        changes: list[tuple[str, str | None, Any]], tmp_path_factory: pytest.TempPathFactory
) -> None:
    event(check(changes, tmp_path_factory.mktemp("fuzz", numbered=True)))


@pytest.mark.slow
@MANY
@given(changes=st.lists(mutation(), min_size=1, max_size=4))
def test_generated_configs_many(
        changes: list[tuple[str, str | None, Any]], tmp_path_factory: pytest.TempPathFactory
) -> None:
    event(check(changes, tmp_path_factory.mktemp("fuzz", numbered=True)))


@pytest.mark.parametrize(("text", "field"), [
    ('preset = "quick"\n[grains]\nn = -3\n', "grains.n"),
    ('preset = "quick"\n[protocol]\nseed = 18446744073709551616\n', "protocol.seed"),
    ('preset = "quick"\n[drum]\nradius = 1979-05-27\n', "drum.radius"),
    ('preset = "quick"\n[solver]\ntol = nan\n', "solver.tol"),
    ('preset = "quick"\nsolver = 3\n', "solver"),
    ('preset = "quick"\n[drum]\nradius = "big"\n', "drum.radius"),
    ('preset = "quick"\n[drums]\nradius = 1.0\n', "drums"),
])
def test_cli_in_a_subprocess_exits_2_with_one_line(tmp_path: Path, text: str,
                                                   field: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "drumrheo", "simulate", "--config", str(path), "--out",
         str(tmp_path / "out"), "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and line.startswith(f"drumrheo: error: {field}"), line
    assert "allowed" in line, line


def test_a_binary_config_file_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes(b"\x00\xff\xfe[drum]\n")
    code, err = cli_error(path, tmp_path / "out")
    assert code == 2
    assert err.strip() == (f"drumrheo: error: config: {path} is not UTF-8 text (byte 1): "
                           "allowed a TOML file")


# --- the analysis options: cell size, speeds, bootstrap count ------------------------------------


@pytest.fixture(scope="module")
def flowing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from drumrheo.data.synthetic import write_flowing_drum

    return write_flowing_drum(tmp_path_factory.mktemp("flowing") / "ds", speeds=(2.0, 6.0),
                              runs=2, n_frames=2)


cell_value = st.one_of(
    st.sampled_from(["0.6", "1", "2.5"]),
    st.sampled_from(["nan", "inf", "-inf", "0", "-0", "-1", "1e-300", "1e308", "0.4", "1e400"]),
    st.sampled_from(["x", "", "0x10"]), st.floats(allow_nan=True).map(repr),
)
# Valid bootstrap counts stay small (each resample refits every speed); the invalid ones span
# the integers.
boot_value = st.one_of(
    st.sampled_from(["0", "1", "2", "3"]), st.sampled_from(["-1", "100001", str(2**64)]),
    st.sampled_from(["x", "1.5", ""]), st.integers(max_value=3).map(str),
)
speed_list = st.one_of(
    st.lists(st.sampled_from(["2", "6", "6.0", "2.000001", "7", "-6", "nan", "inf", "1e400", "x",
                              ""]), min_size=1, max_size=3).map(",".join),
    st.just(","),
)


@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
# --n-boot is always given: its default (100 resamples) would make each example a minute long.
@given(cell=st.one_of(st.none(), cell_value), n_boot=boot_value,
       rpm=st.one_of(st.none(), speed_list))
def test_generated_analysis_options_run_or_name_the_option(
        flowing: Path, tmp_path_factory: pytest.TempPathFactory,
        monkeypatch: pytest.MonkeyPatch, cell: str | None, n_boot: str | None,
        rpm: str | None) -> None:
    import drumrheo.report.render as render

    # figures read only the results, which these options do not shape beyond the fields
    monkeypatch.setattr(render, "render_figures", lambda *a, **k: None)
    args = ["analyze", str(flowing), "--out", str(tmp_path_factory.mktemp("results"))]
    for flag, value in (("--cell", cell), ("--n-boot", n_boot), ("--rpm", rpm)):
        if value is not None:
            args.append(f"{flag}={value}")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(args)
        except SystemExit as exit_:  # argparse: a value that is not a number at all
            code = exit_.code
    text = err.getvalue().strip()
    if code == 0:
        event("analysed")
        return
    assert code == 2, text
    assert "Traceback" not in text and "panicked" not in text, text
    if text.startswith("usage:"):  # argparse's usage line, then its one-line error
        last = text.splitlines()[-1]
        assert re.search(r"argument --(cell|n-boot|rpm)", last), text
        event("argparse refused")
        return
    assert "\n" not in text, text
    assert re.match(r"drumrheo: error: (cell|n_boot|speeds)\b.*allowed", text), text
    event("refused")
