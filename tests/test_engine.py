"""The engine through its Python API: config validation, stepping, arrays, save/restore."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from drumrheo import ConfigError, SimulationError
from drumrheo.config import load_config, preset_names, run_seed, steps_per_frame
from drumrheo.sim.engine import Simulation

# An 80-disk drum at the former quick preset's 1 ms step: these tests count steps and time
# windows (0.2 s of rolling) in steps of 1 ms.
SMALL = {"grains": {"n": 80}, "drum": {"radius": 0.025, "rpm": [24.0]}, "solver": {"dt": 1.0e-3}}


def test_presets_resolve_to_the_reference_setup() -> None:
    assert set(preset_names()) == {"paper", "paper-lite", "quick"}
    paper = load_config("paper")
    assert paper["grains"]["n"] == 7183
    assert paper["drum"]["radius"] == 0.225
    assert paper["solver"]["dt"] == 5e-4
    # docs/physics.md §1: whole steps per snapshot at 2, 6, 12 rpm are 150, 50, 25.
    assert [steps_per_frame(paper, r) for r in (2, 6, 12)] == [150, 50, 25]


@pytest.mark.parametrize(
    ("overrides", "field", "allowed"),
    [
        ({"grains": {"d_min": -1e-3}}, "grains.d_min = -0.001", "> 0"),
        ({"grains": {"n": None, "fill": 1.0}}, "grains.fill = 1", "0 < fill < 1"),
        ({"contact": {"e_n": 1.5}}, "contact.e_n = 1.5", "[0, 1]"),
        ({"contact": {"mu": math.nan}}, "contact.mu = nan", "finite"),
        ({"solver": {"dt": 0.05}}, "solver.dt = 0.05", "ΩR·dt < 0.1 d"),
        ({"grains": {"d_min": 4e-3}}, "grains.d_min = 0.004", "<= grains.d_max"),
        ({"drum": {"radius": 0.0}}, "drum.radius = 0", "> 0"),
    ],
)
def test_bad_fields_name_field_value_and_range(
    overrides: dict, field: str, allowed: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_config("quick", **overrides)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(field), message
    assert allowed in message, message


def test_unknown_preset_and_unknown_key_are_config_errors() -> None:
    allowed = r"preset = \"nope\": allowed one of paper, paper-lite, quick"
    with pytest.raises(ConfigError, match=allowed):
        load_config("nope")
    with pytest.raises(ConfigError, match="radiuss"):
        load_config("quick", drum={"radiuss": 1.0})
    with pytest.raises(ConfigError, match="seed = -1"):
        run_seed(-1, 6.0, 0)


def test_stepping_gives_arrays_by_grain_id_and_statistics() -> None:
    sim = Simulation("quick", seed=3, **SMALL)
    report = sim.settle()
    assert report["settled"]
    sim.set_rpm(24.0)
    sim.advance(300)
    assert sim.step == report["steps"] + 300
    assert sim.positions.shape == (80, 2) and sim.velocities.shape == (80, 3)
    radii = sim.radii
    assert np.all((radii >= 1.5e-3) & (radii <= 1.8e-3))
    stats = sim.stats
    assert stats["active_contacts"] > 80
    assert stats["candidate_contacts"] >= stats["active_contacts"]
    assert stats["sweeps"] >= 10
    contacts = sim.contacts()
    assert len(contacts["i"]) == stats["active_contacts"]
    assert set(np.unique(contacts["status"])) <= {0, 1, 2}
    assert np.all(contacts["gap"] <= 0.0)
    assert np.all(contacts["rn"] >= 0.0)
    # The walls carry the bed: averaged over 0.2 s of steady rolling, the vertical wall force
    # is the grains' weight (docs/physics.md §7 sees 1 %; 3 % allows for this 80-disk bed's surges).
    g = sim.grains()
    weight = (2700.0 * np.pi * g["radius"] ** 2).sum() * 9.81
    forces = []
    for _ in range(200):
        sim.advance(1)
        forces.append(sim.stats["wall_force"][1])
    assert abs(np.mean(forces) - weight) < 0.03 * weight


def test_save_restore_continues_bit_identically() -> None:
    sim = Simulation("quick", seed=5, **SMALL)
    sim.settle()
    sim.set_rpm(24.0)
    sim.advance(100)
    state = sim.save()
    copy = Simulation.restore(state, sim.config)
    sim.advance(200)
    copy.advance(200)
    a, b = sim.grains(), copy.grains()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_restore_with_a_config_steps_with_that_configs_solver() -> None:
    # The state keeps the solver it was made with (quick: Chebyshev, a check every 10 sweeps);
    # restored with a config, that config's solver applies from the next step: plain NLGS
    # checks, and so stops, only on multiples of its check_every.
    sim = Simulation("quick", seed=5, **SMALL)
    sim.settle()
    sim.set_rpm(24.0)
    sim.advance(100)
    state = sim.save()
    plain = load_config("quick", grains=SMALL["grains"], drum=SMALL["drum"],
                        solver={"dt": 1.0e-3, "chebyshev_rho": 0.0, "check_every": 7,
                                "max_checks": 5000})
    copy = Simulation.restore(state, plain)
    kept, switched = [], []
    for _ in range(30):
        sim.advance(1)
        copy.advance(1)
        kept.append(int(sim.stats["sweeps"]))
        switched.append(int(copy.stats["sweeps"]))
    assert all(s > 0 and s % 7 == 0 for s in switched), switched
    assert any(s % 7 for s in kept), kept


def test_restore_refuses_a_config_of_another_number_of_disks() -> None:
    sim = Simulation("quick", seed=5, **SMALL)
    other = load_config("quick", grains={"n": 81}, drum=SMALL["drum"], solver=SMALL["solver"])
    with pytest.raises(ConfigError, match=r"grains\.n = 81: allowed 80"):
        Simulation.restore(sim.save(), other)


def test_different_seeds_give_different_packings() -> None:
    a = Simulation("quick", seed=1, **SMALL).positions
    b = Simulation("quick", seed=2, **SMALL).positions
    assert not np.array_equal(a, b)
    assert np.array_equal(a, Simulation("quick", seed=1, **SMALL).positions)


def test_velocity_bound_stops_the_run_naming_step_and_grain() -> None:
    sim = Simulation("quick", seed=1, **{**SMALL, "solver": {"dt": 1.0e-3, "max_speed": 0.05}})
    with pytest.raises(SimulationError, match=r"step \d+: grain \d+ moves at .* solver\.max_speed"):
        sim.advance(2000)


def test_corrupt_state_is_refused_with_one_line() -> None:
    with pytest.raises(Exception, match="state file"):
        Simulation.restore(b"not a state at all, clearly" * 4)


def test_ctrl_c_interrupts_advance_within_a_second() -> None:
    code = (
        "import os, signal, threading, time\n"
        "from drumrheo.sim.engine import Simulation\n"
        # A chunk of 200 steps (the interval of the Ctrl-C check) of this small drum is a
        # fraction of a second; of the 600-disk preset itself it can approach one.
        f"s = Simulation('quick', seed=1, **{SMALL!r})\n"
        "threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()\n"
        "t = time.monotonic()\n"
        "try:\n"
        "    s.advance(10**7)\n"
        "except KeyboardInterrupt:\n"
        "    print('stopped after', round(time.monotonic() - t - 1.0, 2))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.startswith("stopped after"), out.stdout + out.stderr
    assert float(out.stdout.split()[-1]) < 1.0
