"""Per-grain records of one run (issue 3): schema, frames, metadata, the contact moment S,
determinism, skip/overwrite/stop, and the single-run error paths.

Every run here is a ~60-disk drum of radius 2.5 cm at 24 rpm (one turn = 2500 steps of 1 ms),
a fraction of a second to a few seconds each.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import drumrheo
from drumrheo.config import load_config, run_seed, steps_per_frame
from drumrheo.data.paths import checkpoint_path, manifest_path, part_name, run_dir
from drumrheo.data.schemas import SCHEMAS, grains_parquet_options
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.sim.runner import prepare_output, run_one

RPM = 24.0
N_FRAMES = 20


def small_config(**protocol: Any) -> dict[str, Any]:
    return load_config(
        "quick",
        grains={"n": 60},
        drum={"radius": 0.025, "rpm": [RPM]},
        solver={"max_checks": 40, "dt": 1.0e-3},
        protocol={
            "n_frames": N_FRAMES,
            "frames_per_part": 8,
            "frames_per_row_group": 4,
            "transient_turns": 0.1,
            "settle_min_s": 0.05,
            "settle_max_s": 0.3,
            **protocol,
        },
    )


def table(out: Path, name: str) -> pl.DataFrame:
    files = sorted(run_dir(out, name, RPM, 0).glob("part-*.parquet"),
                   key=lambda p: int(p.stem.split("-")[1]))
    return pl.concat([pl.read_parquet(p) for p in files])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], dict]:
    out = tmp_path_factory.mktemp("records")
    config = small_config()
    prepare_output(out, config)
    manifest = run_one(config, out, RPM, 0, seed=run_seed(1, RPM, 0), contacts=True)
    return out, config, manifest


def test_schema_names_and_types(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, _, _ = recorded
    for name in ("grains", "contacts", "stats"):
        files = list((out / name).rglob("*.parquet"))
        assert files, name
        for f in files:
            schema = pq.read_schema(f)
            got = [(fld.name, fld.type) for fld in schema]
            want = [(fld.name, fld.type) for fld in SCHEMAS[name]]
            assert got == want, f
        # zstd for the frame column, as the recorder promises.
        meta = pq.ParquetFile(files[0]).metadata
        assert meta.row_group(0).column(0).compression == "ZSTD"
    assert not list(out.rglob("*.tmp"))


def _layout(path: Path) -> dict[str, tuple[str, set[str]]]:
    """Column -> (compression, data encodings) of row group 0 (levels' RLE left out: pyarrow's
    columns are nullable, the recorder's required)."""
    rg = pq.ParquetFile(path).metadata.row_group(0)
    return {rg.column(k).path_in_schema: (rg.column(k).compression,
                                          set(rg.column(k).encodings) - {"RLE"})
            for k in range(rg.num_columns)}


def test_python_writes_grains_as_the_recorder(recorded: tuple[Path, dict[str, Any], dict],
                                              tmp_path: Path) -> None:
    """An imported dataset is laid out like a recorded one (grains_parquet_options mirrors
    rust/run/src/records/options.rs), so that it analyses as fast."""
    out, _, _ = recorded
    recorded_file = sorted((out / "grains").rglob("*.parquet"))[0]
    table = pq.read_table(recorded_file)
    mine = tmp_path / "grains.parquet"
    pq.write_table(table, mine, **grains_parquet_options(table.column_names))
    got, want = _layout(mine), _layout(recorded_file)
    assert got == want
    assert want["x"] == ("UNCOMPRESSED", {"PLAIN"})
    assert want["radius"] == ("ZSTD", {"PLAIN"})


def test_frames_count_and_spacing(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, config, manifest = recorded
    g = table(out, "grains")
    spf = steps_per_frame(config, RPM)
    dt = config["solver"]["dt"]
    assert spf == 125  # 60 s / 24 rpm / (20 frames × 1 ms)
    assert g["frame"].unique().sort().to_list() == list(range(N_FRAMES))
    per_frame = g.group_by("frame").agg(pl.len(), pl.col("grain").sort()).sort("frame")
    assert set(per_frame["len"].to_list()) == {60}
    assert per_frame["grain"].to_list()[0] == list(range(60))
    t = g.group_by("frame").agg(pl.col("t").first()).sort("frame")["t"].to_numpy()
    # Frame k is the end of step s0 + (k + 1)·spf, s0 = settling + transient steps.
    s0 = manifest["settle"]["steps"] + manifest["transient_steps"]
    assert t[0] == pytest.approx((s0 + spf) * dt, rel=1e-12)
    assert t[1:] - t[:-1] == pytest.approx([spf * dt] * (N_FRAMES - 1), rel=1e-9)
    # The frames span one turn exactly: N intervals of spf steps = 60 / rpm seconds.
    assert (t[-1] - t[0] + spf * dt) == pytest.approx(60.0 / RPM, rel=1e-9)
    assert manifest["transient_steps"] == round(0.1 * 60.0 / RPM / dt)
    # Parts: 8 + 8 + 4 frames; the manifest counts them.
    assert manifest["files"]["grains"] == {
        "parts": 3, "rows": 60 * N_FRAMES,
        "bytes": sum(p.stat().st_size for p in (out / "grains").rglob("*.parquet")),
    }


def test_stats_table_shows_the_protocol(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, _, manifest = recorded
    s = table(out, "stats")
    phases = s["phase"].to_list()
    order = ["settling", "transient", "recording"]
    assert sorted(set(phases), key=order.index) == order
    assert [order.index(p) for p in phases] == sorted(order.index(p) for p in phases)
    rec = s.filter(pl.col("phase") == "recording")
    assert rec["frame"].to_list() == list(range(N_FRAMES))
    assert set(s.filter(pl.col("phase") != "recording")["frame"].to_list()) == {-1}
    assert s["step"].is_sorted()
    # Per-row counters add up to the run's totals.
    assert int(s["unconverged_steps"].sum()) == manifest["solver"]["unconverged_steps"]
    assert s["sweeps_max"].max() == manifest["solver"]["sweeps_max"]
    assert (rec["sweeps_mean"] > 0).all()
    assert (rec["active_contacts"] > 0).all() and (rec["kinetic_energy"] > 0).all()
    # The drum drives the bed counter-clockwise: positive torque and power on average,
    # and the bed surface tilts up on +x.
    assert rec["wall_torque"].mean() > 0 and rec["wall_power"].mean() > 0  # type: ignore[operator]
    assert rec["surface_angle_deg"].mean() > 5  # type: ignore[operator]
    assert (s.filter(pl.col("phase") == "settling")["wall_power"] == 0).all()


def test_metadata_round_trip(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, config, _ = recorded
    seed = run_seed(1, RPM, 0)
    for f in out.rglob("*.parquet"):
        meta = json.loads(pq.read_schema(f).metadata[b"drumrheo"])
        assert meta["schema_version"] == 1
        assert meta["package_version"] == drumrheo.__version__
        assert meta["rpm"] == RPM and meta["run"] == 0 and meta["seed"] == seed
        assert meta["omega"] == pytest.approx(RPM * 2 * math.pi / 60, rel=1e-15)
        assert meta["drum_radius"] == 0.025 and meta["density"] == 2700.0
        assert meta["mean_diameter"] == pytest.approx(3.3e-3, rel=1e-12)
        assert meta["gravity"] == 9.81 and meta["dt"] == 1e-3 and meta["n_frames"] == N_FRAMES
        assert meta["config"] == config
        # The key-value entry of the Parquet footer holds the same JSON.
        kv = pq.ParquetFile(f).metadata.metadata
        assert json.loads(kv[b"drumrheo"]) == meta
    m = json.loads(manifest_path(out, RPM, 0).read_text())
    assert m["complete"] is True and m["seed"] == seed and m["config"] == config
    assert m["package_version"] == drumrheo.__version__
    assert list(m)[-1] == "complete"
    assert not checkpoint_path(out, RPM, 0).exists()  # removed once the manifest is written
    ds = drumrheo.open_dataset(out)
    assert ds.speeds == [RPM] and ds.metadata(RPM, 0)["seed"] == seed
    assert ds.grains.select(pl.len()).collect().item() == 60 * N_FRAMES


def test_contacts_agree_with_grain_counts(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, _, _ = recorded
    g, c = table(out, "grains"), table(out, "contacts")
    assert set(c["status"].unique().to_list()) <= {0, 1, 2}
    assert (c["j"] == -1).any() and (c["gap"] <= 0).all()
    loaded = c.filter((pl.col("rn") != 0) | (pl.col("rt") != 0))
    ends = pl.concat([loaded.select("frame", grain=pl.col("i")),
                      loaded.filter(pl.col("j") >= 0).select("frame", grain=pl.col("j"))])
    counts = ends.group_by("frame", "grain").len()
    joined = g.select("frame", pl.col("grain").cast(pl.Int32), "n_contacts").join(
        counts, on=["frame", "grain"], how="left").fill_null(0)
    assert (joined["n_contacts"].cast(pl.Int64) == joined["len"].cast(pl.Int64)).all()


def test_one_disk_on_the_bottom_has_syy_minus_m_g_r(tmp_path: Path) -> None:
    # docs/physics.md §3: for a disk resting on the wall under gravity S_yy = -m g r, the rest ~0.
    # The drum turns (24 rpm), so the disk rocks about the bottom: within 1 % here.
    config = load_config("quick", grains={"n": 1}, drum={"radius": 0.025, "rpm": [RPM]},
                         protocol={"n_frames": 10, "transient_turns": 0.5, "settle_max_s": 1.0})
    run_one(config, tmp_path, RPM, 0, seed=3)
    g = table(tmp_path, "grains")
    r = g["radius"].cast(pl.Float64).to_numpy()
    m = 2700.0 * math.pi * r**2  # 2D mass per unit thickness
    expected = -m * 9.81 * r
    assert g["syy"].to_numpy() == pytest.approx(expected, rel=0.01)
    for col in ("sxx", "sxy", "syx"):
        assert abs(g[col].to_numpy()).max() < 0.06 * abs(expected).min(), col
    assert (g["n_contacts"] == 1).all()


def test_same_config_and_seed_give_identical_tables(tmp_path: Path,
                                                    recorded: tuple[Path, dict, dict]) -> None:
    out, config, _ = recorded
    again = tmp_path / "again"
    run_one(config, again, RPM, 0, seed=run_seed(1, RPM, 0), contacts=True)
    for name in ("grains", "contacts", "stats"):
        assert table(again, name).equals(table(out, name)), name
        for a in sorted((out / name).rglob("*.parquet")):
            b = again / a.relative_to(out)
            assert a.read_bytes() == b.read_bytes(), a  # byte-identical files, too
    other = tmp_path / "other"
    run_one(config, other, RPM, 0, seed=run_seed(1, RPM, 1))
    assert not table(other, "grains").equals(table(out, "grains"))


def test_complete_runs_are_skipped_unless_overwrite(tmp_path: Path) -> None:
    config = small_config(n_frames=10)
    seed = run_seed(1, RPM, 0)
    first = run_one(config, tmp_path, RPM, 0, seed=seed)
    calls: list[dict[str, Any]] = []
    again = run_one(config, tmp_path, RPM, 0, seed=seed, progress=calls.append)
    assert again == first and calls == []
    redo = run_one(config, tmp_path, RPM, 0, seed=seed, overwrite=True, progress=calls.append)
    assert calls and calls[-1]["phase"] == "done" and redo["complete"] is True
    assert {"rpm", "run", "phase", "step", "total_steps", "frames", "n_frames"} <= set(calls[0])
    with pytest.raises(DatasetError, match="another campaign"):
        run_one(config, tmp_path, RPM, 0, seed=seed + 1)


def test_progress_stop_keeps_checkpoint_and_resumes_identically(
    tmp_path: Path, recorded: tuple[Path, dict[str, Any], dict]
) -> None:
    out, config, _ = recorded
    seed = run_seed(1, RPM, 0)

    def stop_mid_recording(report: dict[str, Any]) -> str | None:
        return "stop" if report["frames"] >= 8 else None

    # A report after every step: on a fast machine a few-second run would otherwise end
    # between two reports, before the callback ever sees frame 8.
    part = run_one(config, tmp_path, RPM, 0, seed=seed, contacts=True,
                   progress=stop_mid_recording, progress_s=0.0)
    assert part["complete"] is False and part["interrupted"] is True
    assert part["phase"] == "recording" and part["frames"] >= 8
    assert not manifest_path(tmp_path, RPM, 0).exists()
    assert checkpoint_path(tmp_path, RPM, 0).exists()
    assert not list(tmp_path.rglob("*.tmp"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DatasetError, match="no complete runs"):
            drumrheo.open_dataset(tmp_path)
    # The campaign grows meanwhile (another speed, more runs): the run still resumes, and
    # every file keeps the metadata of the run's start.
    grown = load_config(config, drum={"rpm": [RPM, 12.0]}, protocol={"runs": 3})
    done = run_one(grown, tmp_path, RPM, 0, seed=seed, contacts=True)
    assert done["complete"] is True and done["timings"]["sessions"] == 2
    for name in ("grains", "contacts", "stats"):
        assert table(tmp_path, name).equals(table(out, name)), name
    for f in tmp_path.rglob("*.parquet"):
        assert json.loads(pq.read_schema(f).metadata[b"drumrheo"])["config"] == config


def test_the_engine_writes_where_it_is_told(tmp_path: Path) -> None:
    """drumrheo.data.paths owns the layout: the engine writes exactly the files it is given (any
    directories, any checkpoint name), naming only the parts inside them (`part_name`)."""
    core: Any = importlib.import_module("drumrheo._core")
    paths = {"grains_dir": tmp_path / "g", "contacts_dir": tmp_path / "c",
             "stats_dir": tmp_path / "deep" / "s", "checkpoint": tmp_path / "k" / "x.ckpt"}
    config = small_config()
    result = core.run_protocol(json.dumps(config), RPM, 0, 5, label="the run", contacts=True,
                               **{k: str(p) for k, p in paths.items()})
    assert result["complete"] is True
    parts = result["files"]["grains"]["parts"]
    expected = {paths["checkpoint"]}  # phase "done": the caller deletes it after the manifest
    for key in ("grains_dir", "contacts_dir", "stats_dir"):
        expected |= {paths[key] / part_name(k) for k in range(parts)}
    assert {p for p in tmp_path.rglob("*") if p.is_file()} == expected
    # Errors name the run by the given label.
    with pytest.raises(ConfigError, match=r"^the run: solver\.dt"):
        core.run_protocol(json.dumps(config), 7.0, 0, 5, label="the run",
                          **{k: str(p) for k, p in paths.items()})


# --- errors: one line, the right class, exit 2 through the CLI -------------------------------


def one_line(err: BaseException) -> str:
    text = str(err)
    assert text and "\n" not in text, text
    return text


def test_unknown_preset_and_bad_fields() -> None:
    with pytest.raises(ConfigError) as e:
        load_config("nope")
    assert "preset" in one_line(e.value)
    config = small_config()
    bad = json.loads(json.dumps(config))
    bad["grains"]["n"] = 0
    with pytest.raises(ConfigError) as e:
        run_one(bad, Path("/nonexistent-never-created"), RPM, 0, seed=1)
    assert "grains.n" in one_line(e.value)
    bad = json.loads(json.dumps(config))
    bad["grains"]["colour"] = "red"
    with pytest.raises(ConfigError) as e:
        prepare_output(Path("/nonexistent-never-created"), bad)
    assert "colour" in one_line(e.value)
    # 7 rpm over 20 frames is 428.57 steps per frame: refused, naming the run.
    with pytest.raises(ConfigError) as e:
        run_one(config, Path("/nonexistent-never-created"), 7.0, 0, seed=1)
    assert one_line(e.value).startswith("rpm=7/run=0: ") and "steps per frame" in str(e.value)
    with pytest.raises(ConfigError) as e:
        run_one(config, Path("/nonexistent-never-created"), 24.0000001, 0, seed=1)
    assert "significant digits" in one_line(e.value)


def test_unwritable_directory(tmp_path: Path) -> None:
    # Running as root makes chmod useless: a regular file in the way cannot be a directory.
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        with pytest.raises(DatasetError) as e:
            prepare_output(out, small_config())
        assert str(out) in one_line(e.value)
    with pytest.raises(DatasetError) as e:
        run_one(small_config(), blocker / "sub", RPM, 0, seed=1)
    assert one_line(e.value).startswith("rpm=24/run=0: ")


def test_directory_of_another_campaign(tmp_path: Path) -> None:
    config = small_config()
    prepare_output(tmp_path, config)
    prepare_output(tmp_path, config)  # idempotent
    other = load_config(config, grains={"n": 61})
    with pytest.raises(DatasetError) as e:
        prepare_output(tmp_path, other)
    assert "another campaign" in one_line(e.value) and "grains.n" in str(e.value)
    with pytest.raises(DatasetError, match=r"protocol\.seed"):
        prepare_output(tmp_path, load_config(config, protocol={"seed": 2}))
    # More speeds, more runs, other thread counts: the same campaign, grown.
    grown = load_config(config, drum={"rpm": [RPM, 12.0]}, protocol={"runs": 5},
                        solver={"threads": 2})
    prepare_output(tmp_path, grown)
    stored = load_config(tmp_path / "config.toml")
    assert stored["drum"]["rpm"] == [RPM, 12.0] and stored["protocol"]["runs"] == 5
    prepare_output(tmp_path, config)  # the smaller campaign still fits
    assert load_config(tmp_path / "config.toml")["drum"]["rpm"] == [RPM, 12.0]
    # Dataset files without a config.toml cannot be claimed.
    bare = tmp_path / "bare"
    (bare / "grains").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"no config\.toml"):
        prepare_output(bare, config)


def test_foreign_or_damaged_checkpoint(tmp_path: Path) -> None:
    config = small_config(n_frames=10)
    seed = run_seed(1, RPM, 0)
    part = run_one(config, tmp_path, RPM, 0, seed=seed,
                   progress=lambda r: "stop")  # the first report, at step 0
    assert part["interrupted"] is True
    with pytest.raises(DatasetError) as e:
        run_one(config, tmp_path, RPM, 0, seed=seed, contacts=True)
    assert "--contacts" in one_line(e.value) and "--overwrite" in str(e.value)
    ckpt = checkpoint_path(tmp_path, RPM, 0)
    ckpt.write_bytes(ckpt.read_bytes()[:-10])
    with pytest.raises(DatasetError) as e:
        run_one(config, tmp_path, RPM, 0, seed=seed)
    assert "checksum" in one_line(e.value)
    assert run_one(config, tmp_path, RPM, 0, seed=seed, overwrite=True)["complete"] is True


def cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "drumrheo", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def assert_exit_2(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _fake_run(root: Path, write: Any) -> Path:
    path = run_dir(root, "grains", 6, 0) / part_name(0)
    path.parent.mkdir(parents=True)
    write(path)
    m = manifest_path(root, 6, 0)
    m.parent.mkdir(parents=True)
    m.write_text(json.dumps({"rpm": 6.0, "run": 0, "seed": 1, "complete": True}))
    return path


def test_info_on_foreign_or_corrupt_parquet_exits_2(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign"
    _fake_run(foreign, lambda p: pq.write_table(pa.table({"x": [1.0, 2.0]}), p))
    assert_exit_2(cli("info", foreign), "foreign Parquet")
    with pytest.raises(DatasetError, match="foreign"):
        drumrheo.open_dataset(foreign)
    corrupt = tmp_path / "corrupt"
    _fake_run(corrupt, lambda p: p.write_bytes(b"PAR1 this is not parquet PAR1"))
    assert_exit_2(cli("info", corrupt), "not a readable Parquet")
    with pytest.raises(DatasetError, match="not a readable Parquet"):
        drumrheo.open_dataset(corrupt)


def test_info_of_a_recorded_run(recorded: tuple[Path, dict[str, Any], dict]) -> None:
    out, _, _ = recorded
    proc = cli("info", out)
    assert proc.returncode == 0, proc.stderr
    # The fixture runs run 0 only of a campaign whose config.toml plans protocol.runs = 2.
    assert "1 complete of 2" in proc.stdout, proc.stdout
    assert "rpm 24: 1 complete run(s), missing: 1" in proc.stdout, proc.stdout
    assert "grains" in proc.stdout and "1,200 rows" in proc.stdout


def test_simulate_cli_input_errors_exit_2(tmp_path: Path) -> None:
    # These fail before any cluster starts (config resolution and prepare_output).
    assert_exit_2(cli("simulate", "--preset", "nope", "--out", tmp_path / "a"), "preset")
    bad = tmp_path / "bad.toml"
    bad.write_text("[grains]\nn = 0\n")
    assert_exit_2(cli("simulate", "--config", bad, "--out", tmp_path / "b"), "grains.n")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_exit_2(cli("simulate", "--preset", "quick", "--out", blocker / "sub"), "cannot write")
    other = tmp_path / "other"
    prepare_output(other, small_config())
    assert_exit_2(cli("simulate", "--preset", "quick", "--out", other), "another campaign")
