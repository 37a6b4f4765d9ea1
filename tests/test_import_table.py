"""`drumrheo import table`: CSV and NumPy sources (data/importers/table.py) of a known flow."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest

from drumrheo.cli import main
from drumrheo.data import synthetic as sy
from drumrheo.data.dataset import open_dataset
from drumrheo.data.importers import rows as tb
from drumrheo.data.importers.table import import_table
from drumrheo.data.writer import RunWriter
from drumrheo.errors import DatasetError
from drumrheo.fields import grain_scale_fields

DRUM = sy.SyntheticDrum()
D = DRUM.mean_diameter
ANGLE, RPM, DT = 22.0, 6.0, 1e-4
SHEAR = 3.0  # 1/s: u_x = SHEAR z in the analysis frame
L1, L2, PHI = -1.0, -5.0, 20.0  # N: S = R(φ) diag(λ1, λ2) R(φ)ᵀ on every grain
STEPS = (1000, 1500, 2000)  # the frame values: time steps of DT
ARGS = {"rpm": RPM, "drum_radius": DRUM.drum_radius, "density": DRUM.density, "dt": DT,
        "mean_diameter": D}  # d given: the radii drawn below average 0.95 d


def _known_frames() -> list[dict[str, np.ndarray]]:
    """Grains on the lattice of tests/test_fields.py: simple shear, uniform S, ids shuffled."""
    x, z = sy.half_drum_lattice(DRUM.radius_d)
    c, s = math.cos(math.radians(PHI)), math.sin(math.radians(PHI))
    s_ab = {"xx": L1 * c * c + L2 * s * s, "zz": L1 * s * s + L2 * c * c,
            "xz": (L1 - L2) * c * s, "zx": (L1 - L2) * c * s}
    rng = np.random.default_rng(3)
    frames = []
    for k in range(len(STEPS)):
        g = sy.grains_from_analysis(x, z, drum=DRUM, surface_angle_deg=ANGLE,
                                    omega=sy.omega_of(RPM), ux=SHEAR * z * D, s_ab=s_ab,
                                    spin=0.1 * k, radius_d=rng.uniform(0.45, 0.5, len(x)))
        g["radius"] = g["radius"].astype(np.float64)
        g["id"] = np.arange(len(x)) + 7
        order = rng.permutation(len(x))
        frames.append({name: v[order] for name, v in g.items()})
    return frames


FRAMES = _known_frames()
N = len(FRAMES[0]["x"])


def _csv(path: Path, frames: list[dict[str, np.ndarray]] = FRAMES,
         rename: dict[str, str] | None = None) -> Path:
    df = pl.concat([pl.DataFrame({"frame": np.full(len(f["x"]), STEPS[k]), **f})
                    for k, f in enumerate(frames)])
    df = df.rename(rename or {})
    if path.suffix == ".gz":
        with gzip.open(path, "wt") as out:
            out.write(df.write_csv())
    else:
        df.write_csv(path)
    return path


def _npz(path: Path, frames: list[dict[str, np.ndarray]] = FRAMES) -> Path:
    np.savez_compressed(path, frame=np.array(STEPS),
                        **{k: np.stack([f[k] for f in frames]) for k in frames[0]})
    return path


def _npz_dir(path: Path, frames: list[dict[str, np.ndarray]] = FRAMES) -> Path:
    path.mkdir()
    for k, f in enumerate(frames):  # frame-2 sorts before frame-10: natural order of names
        np.savez(path / f"frame-{2 + 8 * k}.npz", frame=np.array(STEPS[k]), **f)
    return path


def _grains(root: Path) -> pl.DataFrame:
    return open_dataset(root).grains.sort("frame", "grain").collect()


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("table")
    sources = {"csv": _csv(tmp / "grains.csv.gz"), "npz": _npz(tmp / "grains.npz"),
               "dir": _npz_dir(tmp / "frames")}
    out = {}
    for name, src in sources.items():
        import_table(src, tmp / name, frames_per_part=2, **ARGS)  # type: ignore[arg-type]
        out[name] = tmp / name
    return out


def test_per_grain_values_round_trip(imported: dict[str, Path]) -> None:
    g = _grains(imported["csv"])
    assert g.height == N * 3 and g["frame"].unique().to_list() == [0, 1, 2]
    assert open_dataset(imported["csv"]).metadata(RPM, 0)["n_frames"] == 3
    for k, f in enumerate(FRAMES):
        order = np.argsort(f["id"])  # grains are written in id order
        gk = g.filter(pl.col("frame") == k)
        for name in ("x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"):
            np.testing.assert_array_equal(gk[name].to_numpy(), f[name][order], err_msg=name)
        np.testing.assert_array_equal(gk["radius"].to_numpy(),
                                      f["radius"][order].astype(np.float32))
        # t = frame value × dt
        assert gk["t"].to_list() == pytest.approx([STEPS[k] * DT] * N, rel=1e-15)
    for other in ("npz", "dir"):
        assert _grains(imported[other]).equals(g), other


def test_fields_of_the_known_state(imported: dict[str, Path]) -> None:
    """One grain per 1 d cell: P = −(λ1+λ2)/(2d²), |τ|/P from λ1, λ2, θ_τ = φ and
    |γ̇ᵈ| = s/2 (study convention), as tests/test_fields.py has them for the synthetic writer;
    the radii are not those of the lattice, so ν is not tested here."""
    res = grain_scale_fields(imported["npz"], surface_angle_deg={RPM: ANGLE}, min_samples=1)
    f = res.fields.filter(pl.col("gdot_norm").is_not_nan())
    assert len(f) > 200
    np.testing.assert_allclose(f["P"], -(L1 + L2) / (2 * D * D), rtol=1e-9)
    np.testing.assert_allclose(f["tau_norm"], (L1 - L2) / (2 * D * D), rtol=1e-9)
    np.testing.assert_allclose(f["theta_tau"], PHI, atol=1e-7)
    np.testing.assert_allclose(f["gdot_norm"], SHEAR / 2, rtol=1e-9)


def _contacts(frames: list[dict[str, np.ndarray]], force: float, points: bool
              ) -> dict[str, np.ndarray]:
    """Every lattice neighbour pair pushes its grains apart with `force` N, and the grains
    nearest the wall are pushed inwards by it with the same force."""
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("frame", "i", "j", "fx", "fy", "cx",
                                                         "cy")}
    for k, f in enumerate(frames):
        x, y, ids = f["x"], f["y"], f["id"]
        dx, dy = x[None, :] - x[:, None], y[None, :] - y[:, None]
        i, j = np.nonzero(np.triu(np.abs(np.hypot(dx, dy) - D) < 1e-9 * D, 1))
        ex, ey = dx[i, j] / D, dy[i, j] / D
        rho = np.hypot(x, y)
        w = np.flatnonzero(rho > DRUM.drum_radius - D)
        for name, v in (("i", ids[np.r_[i, w]]), ("j", np.r_[ids[j], np.full(len(w), -1)]),
                        ("fx", -force * np.r_[ex, x[w] / rho[w]]),
                        ("fy", -force * np.r_[ey, y[w] / rho[w]]),
                        ("cx", np.r_[x[i] + ex * D / 2, x[w] + D / 2 * x[w] / rho[w]]),
                        ("cy", np.r_[y[i] + ey * D / 2, y[w] + D / 2 * y[w] / rho[w]])):
            rows[name].append(v)
        rows["frame"].append(np.full(len(i) + len(w), STEPS[k]))
    out = {k: np.concatenate(v) for k, v in rows.items()}
    if not points:
        del out["cx"], out["cy"]
    return out


@pytest.mark.parametrize("points", [False, True])
def test_moment_rebuilt_from_contacts(tmp_path: Path, points: bool) -> None:
    """A grain of radius d/2 pushed by its 4 lattice neighbours with F: S = Σ ℓ⊗f =
    −F (d/2) Σ ê⊗ê = −F d I; a wall contact adds −F (d/2) x̂⊗x̂ (x̂ the radial direction)."""
    frames = [{**f, "radius": np.full(N, D / 2)} for f in FRAMES]
    for f in frames:
        for c in ("sxx", "sxy", "syx", "syy"):
            del f[c]
    force = 2.0
    contacts = _contacts(frames, force, points)
    cpath = tmp_path / "contacts.npz"
    np.savez(cpath, **contacts)
    src = _csv(tmp_path / "g.csv", frames)
    import_table(src, tmp_path / "ds", contacts=cpath, **ARGS)  # type: ignore[arg-type]
    g = _grains(tmp_path / "ds").filter(pl.col("frame") == 1)
    f = frames[1]
    ids = np.sort(f["id"])
    pos = {int(v): r for r, v in enumerate(ids)}
    here = (contacts["frame"] == STEPS[1]) & (contacts["j"] >= 0)
    n_pairs = np.bincount([pos[int(v)] for v in np.r_[contacts["i"][here], contacts["j"][here]]],
                          minlength=N)
    inner = np.flatnonzero(n_pairs == 4)
    rho = np.hypot(g["x"].to_numpy(), g["y"].to_numpy())
    inner = inner[rho[inner] < DRUM.drum_radius - D]
    assert len(inner) > 200
    for name, want in (("sxx", -force * D), ("syy", -force * D), ("sxy", 0.0), ("syx", 0.0)):
        np.testing.assert_allclose(g[name].to_numpy()[inner], want, atol=1e-12 * force * D)
    # the same from CSV contacts (the row readers agree)
    pl.DataFrame(contacts).write_csv(tmp_path / "contacts.csv")
    import_table(src, tmp_path / "ds2", contacts=tmp_path / "contacts.csv",
                 **ARGS)  # type: ignore[arg-type]
    assert _grains(tmp_path / "ds2").equals(_grains(tmp_path / "ds"))
    # the outermost grain: each contact, its wall push included, adds −F d/2 to the trace
    # (ℓ ∥ f, pointing against it), and S stays symmetric
    wall = int(np.argmax(rho))
    assert g["sxx"][wall] + g["syy"][wall] == pytest.approx(-force * D / 2 * (n_pairs[wall] + 1),
                                                            rel=1e-9)
    assert g["sxy"][wall] == pytest.approx(g["syx"][wall], rel=1e-9, abs=1e-15)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _edit_csv(tmp_path: Path, line: int, edit: dict[str, str]) -> Path:
    """The CSV of FRAMES with the cells of `edit` (column: text) changed on `line` (1-based)."""
    path = _csv(tmp_path / "data.csv")
    lines = _lines(path)
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    for col, text in edit.items():
        cells[header.index(col)] = text
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(("line", "edit", "message"), [
    (17, {"x": "abc"}, r"data.csv:17: field 'x' = 'abc' is not a number, allowed a number"),
    (30, {"vx": ""}, r"data.csv:30: field 'vx' is empty, allowed a number"),
    (40, {"vy": "nan"}, r"data.csv:40: field 'vy' = nan, allowed a finite number"),
    (50, {"radius": "-0.001"}, r"data.csv:50: field 'radius' = -0.001, allowed > 0 \(m\)"),
    (N + 9, {"frame": "1000"}, rf"data.csv:{N + 9}: field 'frame' = 1000 after 1500, allowed "
                               r"increasing frame values"),
    (5, {"frame": "2.5"}, r"data.csv:5: field 'frame' = '2.5' is not an integer"),
    (6, {"x": "10"}, r"data.csv:6: field 'x': centre \(10, .* from the drum axis"),
    (int(np.flatnonzero(FRAMES[0]["id"] == 7)[0]) % (N - 1) + 3, {"id": "7"},
     r"data.csv:\d+: field 'id' = 7 appears twice in frame 1000"),
])
def test_malformed_csv_is_one_line_naming_file_line_field(
        tmp_path: Path, line: int, edit: dict[str, str], message: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = _edit_csv(tmp_path, line, edit)
    with pytest.raises(DatasetError, match=message):
        import_table(path, tmp_path / "ds", **ARGS)  # type: ignore[arg-type]
    assert main(["import", "table", str(path), str(tmp_path / "ds2"), "--rpm", "6",
                 "--drum-radius", str(DRUM.drum_radius), "--density", "2700"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drumrheo: error: ") and "\n" not in err
    assert "data.csv:" in err


def test_missing_column_and_row_length(tmp_path: Path) -> None:
    path = _csv(tmp_path / "data.csv", rename={"vx": "velx"})
    with pytest.raises(DatasetError, match=r"data.csv:1: no column 'vx' \(field vx\) among "
                                           r"frame, .*; name it with --columns vx=NAME"):
        import_table(path, tmp_path / "ds", **ARGS)  # type: ignore[arg-type]
    # mapped, it imports
    import_table(path, tmp_path / "ds", columns={"vx": "velx"}, **ARGS)  # type: ignore[arg-type]
    lines = _lines(path)
    lines[11] = "1000,0.001,0.002"
    path.write_text("\n".join(lines) + "\n")
    n = len(lines[0].split(","))
    with pytest.raises(DatasetError, match=rf"data.csv:12: 3 fields, the header names {n}"):
        import_table(path, tmp_path / "ds3", columns={"vx": "velx"},
                     **ARGS)  # type: ignore[arg-type]


def test_malformed_npz_names_array_and_index(tmp_path: Path) -> None:
    frames = [dict(f) for f in FRAMES]
    frames[1]["vx"] = frames[1]["vx"].copy()
    frames[1]["vx"][5] = np.nan
    with pytest.raises(DatasetError, match=r"bad.npz: array 'vx' \[1, 5\] = nan, allowed a "
                                           r"finite number"):
        import_table(_npz(tmp_path / "bad.npz", frames), tmp_path / "ds",
                     **ARGS)  # type: ignore[arg-type]
    with pytest.raises(DatasetError, match=r"frame-10.npz: array 'vx' \[5\] = nan"):
        import_table(_npz_dir(tmp_path / "frames", frames), tmp_path / "ds2",
                     **ARGS)  # type: ignore[arg-type]
    np.savez(tmp_path / "short.npz", x=np.zeros((3, 4)), y=np.zeros((3, 4)),
             vx=np.zeros((3, 4)), vy=np.zeros((2, 4)), radius=np.ones(4))
    with pytest.raises(DatasetError, match=r"short.npz: array 'vy' has shape \(2, 4\), allowed "
                                           r"\(3, 4\)"):
        import_table(tmp_path / "short.npz", tmp_path / "ds3", **ARGS)  # type: ignore[arg-type]


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("kind", ["csv", "npz"])
def test_resume_gives_the_bytes_of_an_uninterrupted_import(
        tmp_path: Path, kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    src = _csv(tmp_path / "g.csv") if kind == "csv" else _npz(tmp_path / "g.npz")
    import_table(src, tmp_path / "whole", frames_per_part=1, **ARGS)  # type: ignore[arg-type]
    real = RunWriter.write_part
    calls = []

    def killed_at_the_second(self: RunWriter, table: str, k: int, data: pa.Table) -> Path:
        calls.append(k)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, table, k, data)

    monkeypatch.setattr(RunWriter, "write_part", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        import_table(src, tmp_path / "resumed", frames_per_part=1,
                     **ARGS)  # type: ignore[arg-type]
    monkeypatch.setattr(RunWriter, "write_part", real)
    part0 = tmp_path / "resumed/grains/rpm=6/run=0/part-0.parquet"
    before = part0.stat().st_mtime_ns
    assert not (tmp_path / "resumed/runs").exists()  # no manifest: not complete
    import_table(src, tmp_path / "resumed", frames_per_part=1, **ARGS)  # type: ignore[arg-type]
    assert part0.stat().st_mtime_ns == before  # kept, not rewritten
    assert _tree(tmp_path / "resumed") == _tree(tmp_path / "whole")
    # a part of another source is refused, not mixed in
    (tmp_path / "resumed/runs/rpm=6/run=0.json").unlink()
    other = _csv(tmp_path / "g.csv", FRAMES[::-1]) if kind == "csv" else _npz(
        tmp_path / "g.npz", FRAMES[::-1])
    with pytest.raises(DatasetError, match=r"part-0.parquet: left by another import "
                                           r"\(metadata differ in source\)"):
        import_table(other, tmp_path / "resumed", frames_per_part=1,
                     **ARGS)  # type: ignore[arg-type]


def test_csv_streams_in_blocks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Blocks of 8 KiB, frames spanning several: the first frame comes before the reader has
    reached the bad last line (the 1 MiB default block holds this whole file, so the error
    would come first), and the import writes the bytes of one read in a single block."""
    src = _csv(tmp_path / "g.csv")
    import_table(src, tmp_path / "big", **ARGS)  # type: ignore[arg-type]
    monkeypatch.setattr(tb, "CSV_BLOCK", 8192)
    import_table(src, tmp_path / "small", **ARGS)  # type: ignore[arg-type]
    assert _tree(tmp_path / "small") == _tree(tmp_path / "big")
    lines = _lines(src)
    src.write_text("\n".join([*lines[:-1], lines[-1].replace(",", ",x", 1)]) + "\n")
    csv = tb.CsvSource(src, tb.GRAIN_FIELDS, ("frame",), {}, "--columns")
    frames = tb.grouped(csv, list(csv.columns))
    assert next(frames).cols["x"].shape == (N,)
    with pytest.raises(DatasetError, match=rf"g.csv:{len(lines)}: field 'radius' = 'x"):
        list(frames)


def test_import_table_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _csv(tmp_path / "g.csv", rename={"x": "px", "y": "py"})
    argv = ["import", "table", str(src), str(tmp_path / "ds"), "--rpm", "6", "--drum-radius",
            str(DRUM.drum_radius), "--density", "2700", "--dt", str(DT),
            "--columns", "x=px,y=py", "--centre", "0,0"]
    assert main(argv) == 0
    assert "imported into" in capsys.readouterr().out
    x0 = _grains(tmp_path / "ds").filter(pl.col("frame") == 0)["x"].to_numpy()
    np.testing.assert_array_equal(x0, FRAMES[0]["x"][np.argsort(FRAMES[0]["id"])])
    assert main([*argv[:3], str(tmp_path / "ds3"), *argv[4:], "--pairs", "p.dump"]) == 2
    assert "--pairs: an option of `import lammps`" in capsys.readouterr().err
    assert main([*argv, "--columns", "speed=vx"]) == 2
    assert "unknown field, allowed frame, id" in capsys.readouterr().err


@pytest.mark.parametrize(("row", "field", "value", "message"), [
    (4, "i", "99999", r"contacts.csv:6: field 'i' = 99999: no grain of that id in frame 1000"),
    (4, "frame", "1200", r"contacts.csv:6: field 'frame' = 1200: no grains frame has that "
                         r"value"),
    (4, "fx", "inf", r"contacts.csv:6: field 'fx' = inf, allowed a finite number"),
])
def test_malformed_contacts(tmp_path: Path, row: int, field: str, value: str,
                            message: str) -> None:
    frames = [{k: v for k, v in f.items() if not k.startswith("s")} for f in FRAMES]
    contacts = pl.DataFrame(_contacts(frames, 1.0, False)).with_columns(
        pl.col(field).cast(pl.String))
    contacts = contacts.with_columns(
        pl.when(pl.int_range(pl.len()) == row).then(pl.lit(value)).otherwise(pl.col(field))
        .alias(field))
    if field == "frame":  # the rest of frame 1000 too: a frame between two of the grains'
        contacts = contacts.with_columns(
            pl.when((pl.int_range(pl.len()) > row) & (pl.col("frame") == "1000"))
            .then(pl.lit(value)).otherwise(pl.col("frame")).alias("frame"))
    contacts.write_csv(tmp_path / "contacts.csv")  # row 4 is line 6
    src = _csv(tmp_path / "g.csv", frames)
    with pytest.raises(DatasetError, match=message):
        import_table(src, tmp_path / "ds", contacts=tmp_path / "contacts.csv",
                     **ARGS)  # type: ignore[arg-type]
