"""Writers of synthetic datasets that follow the Parquet contract of docs/dataset.md.

Used by the tests (grains on a lattice, velocities and moments set analytically) and by the
analysis benchmark. Fields are usually prescribed in the analysis frame of docs/physics.md §4
(x down the surface, z out of the bed, lengths in d, drum-frame velocities) and converted here to
what an engine would record (lab frame, SI units, lab velocities, lab-frame moments).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from drumrheo.data.frame import analysis_basis
from drumrheo.data.paths import config_path, manifest_path, part_name, rpm_label, run_dir
from drumrheo.data.schemas import GRAINS_SCHEMA, METADATA_KEY, SCHEMA_VERSION, STATS_SCHEMA
from drumrheo.errors import ConfigError


@dataclass(frozen=True)
class SyntheticDrum:
    """Geometry and material of a synthetic drum (SI units)."""

    drum_radius: float = 20 * 0.0033
    mean_diameter: float = 0.0033
    density: float = 2700.0
    gravity: float = 9.81
    dt: float = 5e-4

    @property
    def radius_d(self) -> float:
        return self.drum_radius / self.mean_diameter


def omega_of(rpm: float) -> float:
    """Drum angular velocity (rad/s, CCW positive) of a speed in rpm."""
    return 2.0 * math.pi * rpm / 60.0


def run_metadata(
    drum: SyntheticDrum, rpm: float, run: int, n_frames: int, seed: int = 0,
    omega: float | None = None,
) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "package_version": "synthetic",
        "rpm": float(rpm),
        "omega": omega_of(rpm) if omega is None else float(omega),
        "run": int(run),
        "seed": int(seed),
        "drum_radius": drum.drum_radius,
        "density": drum.density,
        "mean_diameter": drum.mean_diameter,
        "gravity": drum.gravity,
        "dt": drum.dt,
        "n_frames": int(n_frames),
        "config": {"synthetic": True, **asdict(drum)},
    }


# --- lattices and conversion to lab records ---------------------------------------------------


def half_drum_lattice(
    radius_d: float,
    *,
    surface_z_d: float = 0.0,
    spacing_d: float = 1.0,
    grain_radius_d: float = 0.5,
    kind: str = "square",
) -> tuple[np.ndarray, np.ndarray]:
    """Lattice sites (X, Z) in d inside the drum (|p| ≤ R − r) and below Z = ``surface_z_d``.

    ``kind="square"`` puts sites on multiples of the spacing (cell centres for cell = spacing);
    ``kind="hex"`` is a triangular lattice.
    """
    n = math.ceil(radius_d / spacing_d) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-2 * n, 2 * n + 1), indexing="ij")
    if kind == "square":
        xs, zs = i * spacing_d, j * spacing_d
    elif kind == "hex":
        xs = (i + 0.5 * (j % 2)) * spacing_d
        zs = j * spacing_d * math.sqrt(3.0) / 2.0
    else:
        raise ConfigError(f"kind = {kind!r}: allowed 'square' or 'hex'")
    xs, zs = xs.ravel().astype(float), zs.ravel().astype(float)
    keep = (np.hypot(xs, zs) <= radius_d - grain_radius_d) & (zs <= surface_z_d + 1e-12)
    return xs[keep], zs[keep]


def grains_from_analysis(
    x_d: np.ndarray,
    z_d: np.ndarray,
    *,
    drum: SyntheticDrum,
    surface_angle_deg: float,
    omega: float,
    radius_d: np.ndarray | float = 0.5,
    ux: np.ndarray | float = 0.0,
    uz: np.ndarray | float = 0.0,
    s_ab: Mapping[str, np.ndarray | float] | None = None,
    spin: np.ndarray | float = 0.0,
) -> dict[str, np.ndarray]:
    """Lab-frame records of grains prescribed in the analysis frame.

    (x_d, z_d): positions in d; (ux, uz): drum-frame velocity along (e_x, e_z), m/s; ``s_ab``:
    moment components S_xx, S_xz, S_zx, S_zz (N) with S_ab = e_a·S·e_b. The lab velocity adds the
    drum's rigid rotation Ω ẑ × x.
    """
    e_x, e_z = analysis_basis(surface_angle_deg, omega)
    d = drum.mean_diameter
    n = len(x_d)
    bx = np.broadcast_to
    px = d * (x_d * e_x[0] + z_d * e_z[0])
    py = d * (x_d * e_x[1] + z_d * e_z[1])
    uxa, uza = bx(ux, (n,)), bx(uz, (n,))
    vx = uxa * e_x[0] + uza * e_z[0] - omega * py
    vy = uxa * e_x[1] + uza * e_z[1] + omega * px
    s = {k: bx((s_ab or {}).get(k, 0.0), (n,)) for k in ("xx", "xz", "zx", "zz")}
    basis = {"x": e_x, "z": e_z}
    lab = {}
    for i, li in enumerate("xy"):
        for j, lj in enumerate("xy"):
            lab[f"s{li}{lj}"] = sum(
                s[a + b] * basis[a][i] * basis[b][j] for a in "xz" for b in "xz"
            )
    return {
        "radius": np.asarray(bx(radius_d, (n,)) * d, dtype=np.float32),
        "x": px,
        "y": py,
        "vx": vx,
        "vy": vy,
        "omega": np.asarray(bx(spin, (n,)), dtype=float),
        **{k: np.asarray(v, dtype=float) for k, v in lab.items()},
    }


# --- writing ----------------------------------------------------------------------------------


def grains_table(frames: Iterable[tuple[int, Mapping[str, np.ndarray]]], dt_frame: float
                 ) -> pa.Table:
    """A grains table (schema of docs/dataset.md) from (frame index, lab-frame arrays) pairs."""
    cols: dict[str, list[np.ndarray]] = {f.name: [] for f in GRAINS_SCHEMA}
    for k, g in frames:
        n = len(g["x"])
        cols["frame"].append(np.full(n, k, dtype=np.uint32))
        cols["t"].append(np.full(n, k * dt_frame))
        cols["grain"].append(np.arange(n, dtype=np.uint32))
        for name in ("radius", "x", "y", "vx", "vy", "sxx", "sxy", "syx", "syy"):
            cols[name].append(np.asarray(g[name]))
        cols["omega"].append(np.asarray(g.get("omega", np.zeros(n)), dtype=float))
        cols["n_contacts"].append(np.asarray(g.get("n_contacts", np.zeros(n)), dtype=np.uint16))
    arrays = [
        pa.array(np.concatenate(cols[f.name]).astype(f.type.to_pandas_dtype()), type=f.type)
        for f in GRAINS_SCHEMA
    ]
    return pa.Table.from_arrays(arrays, schema=GRAINS_SCHEMA)


def stats_table(n_frames: int, dt_frame: float, surface_angle_deg: float = float("nan")
                ) -> pa.Table:
    """A plausible stats table: one settling row, then one row per recorded frame."""
    frames = np.concatenate([[-1], np.arange(n_frames)]).astype(np.int32)
    n = len(frames)
    data = {
        "frame": frames,
        "step": np.arange(n, dtype=np.uint64) * 10,
        "t": np.maximum(frames, 0) * dt_frame,
        "phase": ["settling"] + ["recording"] * n_frames,
        "kinetic_energy": np.zeros(n),
        "active_contacts": np.zeros(n, dtype=np.uint32),
        "candidate_contacts": np.zeros(n, dtype=np.uint32),
        "sweeps_mean": np.zeros(n),
        "sweeps_max": np.zeros(n, dtype=np.uint32),
        "unconverged_steps": np.zeros(n, dtype=np.uint32),
        "max_overlap_d": np.zeros(n),
        "wall_torque": np.zeros(n),
        "wall_power": np.zeros(n),
        "surface_angle_deg": np.full(n, surface_angle_deg),
    }
    return pa.Table.from_pydict(data, schema=STATS_SCHEMA)


def _with_meta(table: pa.Table, meta: dict[str, Any]) -> pa.Table:
    return table.replace_schema_metadata({METADATA_KEY: json.dumps(meta)})


def write_parts(directory: Path, table: pa.Table, parts: int, compression: str = "zstd",
                **options: Any) -> None:
    """Write ``table`` as part-0.parquet … part-<parts-1>.parquet (via a .tmp name, then rename);
    ``options`` go to :func:`pyarrow.parquet.write_table` (encodings, row-group size, …)."""
    directory.mkdir(parents=True, exist_ok=True)
    n = table.num_rows
    bounds = np.linspace(0, n, parts + 1).astype(int)
    for k in range(parts):
        final = directory / part_name(k)
        tmp = final.with_name(final.name + ".tmp")
        pq.write_table(table.slice(bounds[k], bounds[k + 1] - bounds[k]), tmp,
                       compression=compression, **options)
        tmp.rename(final)


def write_run(
    root: str | Path,
    drum: SyntheticDrum,
    rpm: float,
    run: int,
    frames: Iterable[tuple[int, Mapping[str, np.ndarray]]] | pa.Table,
    *,
    n_frames: int,
    parts: int = 1,
    complete: bool = True,
    manifest: bool = True,
    stats: bool = True,
    seed: int = 0,
    omega: float | None = None,
    compression: str = "zstd",
    parquet_options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write one run: grains (and stats) parts with metadata, then the manifest (last).
    ``parquet_options`` (encodings, row-group size, …) apply to the grain files."""
    root = Path(root)
    meta = run_metadata(drum, rpm, run, n_frames, seed, omega)
    period = 60.0 / abs(rpm) if rpm else 1.0
    dt_frame = period / n_frames
    table = frames if isinstance(frames, pa.Table) else grains_table(frames, dt_frame)
    write_parts(run_dir(root, "grains", rpm, run), _with_meta(table, meta), parts, compression,
                **dict(parquet_options or {}))
    if stats:
        write_parts(run_dir(root, "stats", rpm, run),
                    _with_meta(stats_table(n_frames, dt_frame), meta), 1)
    if manifest:
        path = manifest_path(root, rpm, run)
        path.parent.mkdir(parents=True, exist_ok=True)
        body = {"rpm": float(rpm), "run": run, "seed": seed, "complete": complete,
                "config": meta["config"]}
        path.write_text(json.dumps(body, indent=1))
    return meta


def write_config(root: str | Path, drum: SyntheticDrum, speeds: Iterable[float], runs: int,
                 n_frames: int) -> Path:
    """A minimal config.toml describing the synthetic campaign."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rpm = ", ".join(rpm_label(s) for s in speeds)
    text = (
        "# synthetic dataset written by drumrheo.data.synthetic\n"
        f"[drum]\nradius = {drum.drum_radius!r}\n\n"
        f"[grains]\nmean_diameter = {drum.mean_diameter!r}\ndensity = {drum.density!r}\n\n"
        f"[campaign]\nrpm = [{rpm}]\nruns = {runs}\nframes = {n_frames}\n"
    )
    path = config_path(root)
    path.write_text(text)
    return path


FieldFn = Any  # Callable[[X, Z, rpm, run, frame], dict of grains_from_analysis keywords]


def write_lattice_dataset(
    root: str | Path,
    fields: FieldFn,
    *,
    drum: SyntheticDrum | None = None,
    speeds: Iterable[float] = (6.0,),
    runs: int = 2,
    n_frames: int = 3,
    surface_angle_deg: float = 22.0,
    surface_z_d: float = 0.0,
    kind: str = "square",
    parts: int = 1,
) -> Path:
    """A dataset of grains on a half-drum lattice in the analysis frame at a given surface angle.

    ``fields(X, Z, rpm, run, frame)`` returns keywords of :func:`grains_from_analysis` (ux, uz,
    s_ab, radius_d, and optionally X/Z to move the grains) for each frame.
    """
    drum = drum or SyntheticDrum()
    speeds = list(speeds)
    root = Path(root)
    write_config(root, drum, speeds, runs, n_frames)
    X, Z = half_drum_lattice(drum.radius_d, surface_z_d=surface_z_d, kind=kind)
    for rpm in speeds:
        om = omega_of(rpm)
        angle = surface_angle_deg if rpm >= 0 else -surface_angle_deg
        for run in range(runs):
            frames = []
            for k in range(n_frames):
                kw = dict(fields(X, Z, rpm, run, k))
                xk, zk = kw.pop("X", X), kw.pop("Z", Z)
                frames.append((k, grains_from_analysis(
                    xk, zk, drum=drum, surface_angle_deg=angle, omega=om, **kw)))
            write_run(root, drum, rpm, run, frames, n_frames=n_frames, parts=parts, seed=run)
    return root


def write_flowing_drum(
    root: str | Path,
    *,
    speeds: Iterable[float] = (2.0, 6.0),
    runs: int = 3,
    n_frames: int = 2,
    drum: SyntheticDrum | None = None,
    mu_law: tuple[float, float, float] = (0.3, 0.8, 0.05),
    seed: int = 0,
) -> Path:
    """A plausible drum for end-to-end tests and demos: a flowing layer of 6 d over an
    exponentially creeping bed (ξ = 1.5 d), hydrostatic pressure, shear stress from μ(I)
    (study convention) with a few per-cent noise per run. Not a simulation."""
    drum = drum or SyntheticDrum()
    rng = np.random.default_rng(seed)
    z0, xi = -6.0, 1.5
    mu_s, mu_2, i0 = mu_law
    d = drum.mean_diameter

    def fn(x: np.ndarray, z: np.ndarray, rpm: float, run: int, frame: int) -> dict[str, Any]:
        om = abs(omega_of(rpm))
        u0 = om * abs(z0) * d
        b = 0.02 * u0  # m/s per d in the flowing layer
        ux = np.where(z >= z0, u0 + b * (z - z0), u0 * np.exp((z - z0) / xi))
        dudz = np.where(z >= z0, b, u0 / xi * np.exp((z - z0) / xi)) / d  # 1/s
        p = drum.density * 0.8 * drum.gravity * d * (0.5 - z)  # Pa
        i = 0.5 * np.abs(dudz) * d / np.sqrt(p / drum.density)
        mu = (mu_s + (mu_2 - mu_s) / (i0 / np.maximum(i, 1e-12) + 1.0)) * (
            1 + 0.03 * rng.standard_normal(len(z)))
        area = d * d
        return {"ux": ux + 1e-4 * u0 * rng.standard_normal(len(z)),
                "radius_d": rng.uniform(0.45, 0.5, len(z)),
                "s_ab": {"xx": -p * area, "zz": -p * area, "xz": mu * p * area,
                         "zx": mu * p * area}}

    return write_lattice_dataset(root, fn, drum=drum, speeds=speeds, runs=runs,
                                 n_frames=n_frames)
