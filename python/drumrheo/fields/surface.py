"""The free surface of one speed: the angle α that defines the analysis frame (docs/physics.md §4).

The surface pass (columns x, y, radius) gives, per frame, the bed's mass and first moments and,
per lab cell of side d, the grain area. The bed centroid gives a first estimate of the free
surface (for a flat surface the centroid of the circular segment lies on the chord's
perpendicular through the drum centre, whatever the fill); the line where the time-averaged ν
falls to half its bulk value then corrects it.
"""

from __future__ import annotations

import math

import numpy as np
import polars as pl

from drumrheo.data.dataset import Dataset
from drumrheo.data.frame import analysis_basis, wrap_line_angle
from drumrheo.data.paths import rpm_label
from drumrheo.errors import ConfigError, DatasetError
from drumrheo.fields import native, reference
from drumrheo.fields.sums import KERNELS, SpeedInfo


def speed_info(ds: Dataset, rpm: float) -> SpeedInfo:
    runs = ds.runs_of(rpm)
    metas = [ds.metadata(rpm, r) for r in runs]
    first = metas[0]
    for k in ("omega", "density", "mean_diameter", "drum_radius", "gravity"):
        values = {float(m[k]) for m in metas}
        if len(values) > 1:
            raise DatasetError(
                f"{ds.root}: runs of rpm={rpm_label(rpm)} disagree on '{k}' ({sorted(values)})"
            )
    return SpeedInfo(
        rpm=rpm,
        omega=float(first["omega"]),
        density=float(first["density"]),
        mean_diameter=float(first["mean_diameter"]),
        drum_radius=float(first["drum_radius"]),
        gravity=float(first["gravity"]),
        runs=runs,
        frames_per_run={},
    )



def _half_nu_surface(
    grid: pl.DataFrame, n_frames: int, alpha0_deg: float, omega: float, radius_d: float
) -> float | None:
    """Refine the surface angle: fit the line where the smoothed lab ν falls to half its bulk
    value, sampled along the normals of the first estimate. None if it cannot be found."""
    from scipy import ndimage

    jx = grid["jx"].to_numpy()
    jy = grid["jy"].to_numpy()
    x0, y0 = int(jx.min()) - 3, int(jy.min()) - 3
    nu = np.zeros((int(jx.max()) - x0 + 4, int(jy.max()) - y0 + 4))
    nu[jx - x0, jy - y0] = grid["area_d2"].to_numpy() / n_frames
    nu = ndimage.gaussian_filter(nu, sigma=1.0, mode="constant")
    e_x, e_z = analysis_basis(alpha0_deg, omega)

    def sample(xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        px = xs * e_x[0] + zs * e_z[0]
        py = xs * e_x[1] + zs * e_z[1]
        return np.asarray(
            ndimage.map_coordinates(nu, [px - x0, py - y0], order=1, mode="constant")
        )

    zs = np.arange(radius_d, -radius_d, -0.25)
    deep = sample(np.zeros(1), np.array([-0.5 * radius_d]))[0]
    bulk = float(np.median(sample(np.linspace(-0.3, 0.3, 7) * radius_d,
                                  np.full(7, -0.5 * radius_d))))
    bulk = max(bulk, deep)
    if not bulk > 0:
        return None

    def crossing(xc: float) -> float | None:
        prof = sample(np.full(zs.shape, xc), zs)
        above = np.nonzero(prof >= 0.5 * bulk)[0]
        if len(above) == 0 or above[0] == 0:
            return None
        k = int(above[0])
        f0, f1 = prof[k - 1], prof[k]
        return float(zs[k - 1] + (0.5 * bulk - f0) / (f1 - f0) * (zs[k] - zs[k - 1]))

    z_mid = crossing(0.0)
    if z_mid is None or abs(z_mid) >= radius_d:
        return None
    half_chord = math.sqrt(radius_d**2 - z_mid**2)
    xs_fit, zs_fit = [], []
    for xc in np.arange(-0.6 * half_chord, 0.6 * half_chord + 1e-9, 0.5):
        zc = crossing(float(xc))
        if zc is not None:
            xs_fit.append(float(xc))
            zs_fit.append(zc)
    if len(xs_fit) < 5:
        return None
    slope = float(np.polyfit(xs_fit, zs_fit, 1)[0])
    direction = e_x + slope * e_z
    return wrap_line_angle(math.degrees(math.atan2(direction[1], direction[0])))



def check_kernel(kernel: str) -> None:
    if kernel not in KERNELS:
        raise ConfigError(f"kernel = {kernel!r}: allowed one of {', '.join(map(repr, KERNELS))}")


def measure_surface(ds: Dataset, info: SpeedInfo, *, kernel: str = "native", threads: int = 0
                    ) -> SpeedInfo:
    """Fill ``info`` with frames per run, the largest radius and the measured surface angle.

    ``kernel`` does the row-level work: ``"native"`` (compiled, ``threads`` threads, 0 = all
    cores) or ``"polars"`` (the reference expressions)."""
    check_kernel(kernel)
    if kernel == "native":
        frames, grid = native.surface_pass(ds, info, threads)
    else:
        frames, grid = reference.surface_pass(ds, info)
    info.frames_per_run = {
        int(run): int(n) for run, n in frames.sort("run").select("run", "frames").iter_rows()
    }
    info.max_radius_d = float(grid["r_max_d"].max())  # type: ignore[arg-type]
    # lab cells of side d centred on multiples of d: |x|/d < |j| + 1/2
    jmax = max(grid["jx"].abs().max(), grid["jy"].abs().max())  # type: ignore[type-var]
    info.extent_d = float(jmax) + 1.0  # type: ignore[arg-type]
    a, ax, ay = (float(grid[c].sum()) for c in ("area_d2", "ax", "ay"))
    cx, cy = ax / a, ay / a
    if math.hypot(cx, cy) < 1e-12 * info.drum_radius:
        raise DatasetError(
            f"rpm={rpm_label(info.rpm)}: the bed's centroid is at the drum centre; the free "
            "surface cannot be located"
        )
    # e_z = −centroid direction = (−sin α, cos α)
    alpha0 = wrap_line_angle(math.degrees(math.atan2(cx, -cy)))
    info.surface_angle_centroid_deg = alpha0
    refined = _half_nu_surface(
        grid, info.n_frames, alpha0, info.omega, info.drum_radius / info.mean_diameter
    )
    info.surface_angle_deg = alpha0 if refined is None else refined
    return info

