"""`drumrheo movie DIR`: one run as an animation of disks in the drum (matplotlib).

Grains are an EllipseCollection with radii in data units (lab frame, metres), the drum wall a
circle of radius R; one colour per grain and frame:

- ``speed``: |w|, the speed in the frame turning with the drum (docs/physics.md §4), m/s; scale
  0 … the run's 99th percentile;
- ``pressure``: the per-grain pressure p = −(S_xx + S_yy)/(2 π r²), N/m²
  (`drumrheo.data.snapshots`); scale 0 … the run's 99th percentile;
- ``mu``: the departure |τ|/P − μ(I) of the grain's cell (figure 5: μ(I) fitted at x = 0), read
  from the analysis results (``DIR/results`` by default); grey where the cell has none.

The scales are fixed for the whole movie (one pass over the run's columns first), so colours
compare across frames. Every frame is blitted: the figure without the grains is drawn once, and
each frame restores it and draws the grains, the wall and the title over it (a full redraw costs
most of its time in the colour bar's text). mp4: the frames' pixels piped to ffmpeg (on PATH, else
the binary of the imageio-ffmpeg package when it is installed); else a gif (Pillow, frames kept
as 8-bit palettes until written).
"""

from __future__ import annotations

import contextlib
import math
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
from matplotlib.collections import EllipseCollection
from matplotlib.patches import Circle
from PIL import Image

from drumrheo.data.dataset import Dataset, open_dataset
from drumrheo.data.frame import analysis_basis
from drumrheo.data.paths import results_path, rpm_label, run_label
from drumrheo.data.snapshots import (
    Snapshot,
    drum_frame_speed,
    grain_pressure,
    iter_snapshots,
    one_run,
    run_files,
)
from drumrheo.errors import ConfigError, DatasetError, DrumrheoError
from drumrheo.report.views import run_stem, views_dir

COLORS = ("speed", "pressure", "mu")
DRUM_COLOUR = "#303030"
INSIDE_COLOUR = "#e8e8e8"  # the drum's inside, so that white grains (μ departure 0) show
BAD_COLOUR = "#c8c8c8"
#: Figure layout: a square axes of SIDE inches holding the drum, a colour bar to its right.
SIDE, BAR = 6.0, 1.1
DPI = 100
LIMIT = 1.04  # axes half-width in drum radii
CMAPS = {"speed": "viridis", "pressure": "magma", "mu": "RdBu_r"}
LABELS = {"speed": "speed in the drum frame |w|, m/s",
          "pressure": "grain pressure −(S_xx+S_yy)/(2πr²), N/m²",
          "mu": "|τ|/P − μ(I) fitted at x = 0 (grain's cell)"}


def _check_color(color: str) -> None:
    if color not in COLORS:
        raise ConfigError(f"--color {color!r}: allowed {', '.join(COLORS)}")


def _quantile(ds: Dataset, rpm: float, run: int, expr: pl.Expr, q: float = 0.99) -> float:
    files = [str(p) for p in run_files(ds, rpm, run)]
    value = pl.scan_parquet(files).select(expr.quantile(q)).collect().item()
    return float(value) if value is not None and math.isfinite(value) and value > 0 else 1.0


class CellDeparture:
    """|τ|/P − μ(I) per cell of one speed (figure 5's map), looked up at grain centres."""

    def __init__(self, results_dir: Path, rpm: float, omega: float, mean_diameter: float):
        from drumrheo.report.results import load_results
        from drumrheo.rheology.fits import jop_mu

        if not (results_dir / "fields.parquet").exists():
            raise DatasetError(f"--color mu: no {results_dir / 'fields.parquet'}; run "
                               "`drumrheo analyze` on the dataset first")
        r = load_results(results_dir)
        key = rpm_label(rpm)
        f = r.fields.filter(pl.col("rpm") == rpm)
        fit = r.fits.get(key, {}).get("mu_fit_x0") or {}
        params = [(fit.get(k) or {}).get("value") for k in ("mu_s", "mu_2", "I0")]
        if f.height == 0 or not all(params):
            raise DatasetError(f"--color mu: {results_dir} has no fields or μ(I) fit at x = 0 "
                               f"for rpm={key} (rerun `drumrheo analyze`)")
        mu_s, mu_2, i0 = (float(v) for v in params)  # type: ignore[arg-type]
        law = jop_mu(np.maximum(f["I"].to_numpy(), 1e-300), mu_s, mu_2, i0)
        excess = f["mu"].to_numpy() - law
        self.ix, self.iz = f["ix"].to_numpy(), f["iz"].to_numpy()
        self.grid = np.full((self.ix.max() - self.ix.min() + 1,
                             self.iz.max() - self.iz.min() + 1), np.nan)
        self.grid[self.ix - self.ix.min(), self.iz - self.iz.min()] = excess
        self.e_x, self.e_z = analysis_basis(float(r.meta["surface_angle_deg"][key]), omega)
        self.cell_m = float(r.meta["cell_d"]) * mean_diameter

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xa = x * self.e_x[0] + y * self.e_x[1]
        za = x * self.e_z[0] + y * self.e_z[1]
        i = np.floor(xa / self.cell_m + 0.5).astype(np.int64) - self.ix.min()
        k = np.floor(za / self.cell_m + 0.5).astype(np.int64) - self.iz.min()
        ok = (i >= 0) & (i < self.grid.shape[0]) & (k >= 0) & (k < self.grid.shape[1])
        out = np.full(len(x), np.nan)
        out[ok] = self.grid[i[ok], k[ok]]
        return out


class DrumView:
    """The figure of one run's movie: ``draw(snapshot)`` updates it to one frame."""

    def __init__(self, dataset: str | Path | Dataset, rpm: float | None = None,
                 run: int | None = None, *, color: str = "speed",
                 results: str | Path | None = None):
        _check_color(color)
        self.ds = open_dataset(dataset)
        self.rpm, self.run = one_run(self.ds, rpm, run)
        self.color = color
        meta = self.ds.metadata(self.rpm, self.run)
        self.omega = float(meta["omega"])
        self.drum_radius = float(meta["drum_radius"])
        self.departure = None
        norm: dict[str, float] = {}
        if color == "mu":
            res = Path(results) if results is not None else results_path(self.ds.root)
            self.departure = CellDeparture(res, self.rpm, self.omega,
                                           float(meta["mean_diameter"]))
            norm = {"vmin": -0.3, "vmax": 0.3}
        elif color == "speed":
            om = self.omega
            w = ((pl.col("vx") + om * pl.col("y")) ** 2
                 + (pl.col("vy") - om * pl.col("x")) ** 2).sqrt()
            norm = {"vmin": 0.0, "vmax": _quantile(self.ds, self.rpm, self.run, w)}
        else:
            p = -(pl.col("sxx") + pl.col("syy")) / (
                2 * math.pi * pl.col("radius").cast(pl.Float64) ** 2)
            norm = {"vmin": 0.0, "vmax": _quantile(self.ds, self.rpm, self.run, p)}
        self.fig = plt.figure(figsize=(SIDE + BAR, SIDE), dpi=DPI)
        self.ax = self.fig.add_axes((0.0, 0.0, SIDE / (SIDE + BAR), 1.0))
        lim = LIMIT * self.drum_radius
        self.ax.set_xlim(-lim, lim)
        self.ax.set_ylim(-lim, lim)
        self.ax.set_aspect("equal")
        self.ax.set_axis_off()
        cmap = plt.get_cmap(CMAPS[color]).with_extremes(bad=BAD_COLOUR)
        self.grains = EllipseCollection([], [], [], units="xy", offsets=np.zeros((0, 2)),
                                        offset_transform=self.ax.transData, cmap=cmap,
                                        edgecolors="none")
        self.grains.set_clim(norm["vmin"], norm["vmax"])
        self.grains.set_array(np.zeros(0))
        self.inside = Circle((0.0, 0.0), self.drum_radius, facecolor=INSIDE_COLOUR,
                             edgecolor="none", zorder=0)
        self.ax.add_patch(self.inside)
        self.ax.add_collection(self.grains)
        self.wall = Circle((0.0, 0.0), self.drum_radius, fill=False, lw=3.0,
                           edgecolor=DRUM_COLOUR, zorder=3)
        self.ax.add_patch(self.wall)
        self.bar_ax = self.fig.add_axes((SIDE / (SIDE + BAR) + 0.01, 0.1, 0.03, 0.8))
        self.fig.colorbar(self.grains, cax=self.bar_ax, label=LABELS[color])
        self.title = self.ax.text(0.01, 0.99, "", transform=self.ax.transAxes, va="top",
                                  fontsize=9)

    def values(self, snap: Snapshot) -> np.ndarray:
        """The colour value of every grain of a frame."""
        if self.color == "speed":
            return drum_frame_speed(snap, self.omega)
        if self.color == "pressure":
            return grain_pressure(snap["sxx"], snap["syy"], snap["radius"])
        assert self.departure is not None
        return self.departure(snap["x"], snap["y"])

    def draw(self, snap: Snapshot) -> None:
        diameter = 2.0 * np.asarray(snap["radius"], dtype=float)
        self.grains.set_widths(diameter)
        self.grains.set_heights(diameter)
        self.grains.set_angles(np.zeros(len(snap)))
        self.grains.set_offsets(np.column_stack([snap["x"], snap["y"]]))
        self.grains.set_array(np.ma.masked_invalid(self.values(snap)))
        self.title.set_text(f"{run_label(self.rpm, self.run)}   frame {snap.frame}   "
                            f"t = {snap.t:.3f} s")

    def start_blitting(self) -> None:
        """Keep the drawn figure without grains, wall and title; `rgba` draws them over it
        (the wall too: drawn twice, its antialiased edge would darken)."""
        moving = (self.grains, self.wall, self.title)
        for artist in moving:
            artist.set_visible(False)
        self.fig.canvas.draw()
        self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)  # type: ignore[attr-defined]
        for artist in moving:
            artist.set_visible(True)

    def rgba(self, snap: Snapshot) -> np.ndarray:
        """The RGBA image (H × W × 4, the canvas's own buffer: valid until the next frame) of
        one frame, blitted: the kept background with this frame's grains, wall and title drawn
        over it (what a full redraw gives, pixel for pixel, faster)."""
        self.draw(snap)
        canvas = self.fig.canvas
        canvas.restore_region(self._background)  # type: ignore[attr-defined]
        for artist in (self.grains, self.wall, self.title):
            self.ax.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba())  # type: ignore[attr-defined]

    def pixels(self, snap: Snapshot) -> np.ndarray:
        """The RGB image (H × W × 3) of one frame, blitted (`rgba`)."""
        return self.rgba(snap)[..., :3]

    def snapshots(self, frames: int | None = None) -> Any:
        cols = ["frame", "radius", "x", "y", "vx", "vy", "sxx", "syy"]
        if "t" in self.ds.columns("grains"):
            cols.append("t")
        for k, snap in enumerate(iter_snapshots(self.ds, self.rpm, self.run, cols)):
            if frames is not None and k >= frames:
                return
            yield snap

    def close(self) -> None:
        plt.close(self.fig)


def ffmpeg_exe() -> str | None:
    """ffmpeg on PATH, else the one the imageio-ffmpeg package ships when it is installed."""
    exe = shutil.which(str(matplotlib.rcParams["animation.ffmpeg_path"]))
    if exe is not None:
        return exe
    try:
        import imageio_ffmpeg  # type: ignore[import-not-found,unused-ignore]

        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        return None


def movie_path(root: Path, out: str | Path | None, rpm: float, run: int, color: str) -> Path:
    """``--out``, or ``DIR/views/movie-rpm=<rpm>-run=<run>-<color>.mp4`` (``.gif`` without
    ffmpeg). An ``.mp4`` asked for without ffmpeg is a ConfigError."""
    ffmpeg = ffmpeg_exe() is not None
    if out is None:
        suffix = "mp4" if ffmpeg else "gif"
        return views_dir(root, None) / f"movie-{run_stem(rpm, run)}-{color}.{suffix}"
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ConfigError(f"--out {path}: allowed suffixes .mp4, .gif")
    if suffix == ".mp4" and not ffmpeg:
        raise ConfigError(f"--out {path}: .mp4 needs ffmpeg on PATH or `pip install "
                          "imageio-ffmpeg` (allowed without them: .gif)")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def make_movie(dataset: str | Path | Dataset, rpm: float | None = None, run: int | None = None,
               *, color: str = "speed", out: str | Path | None = None, fps: int = 10,
               results: str | Path | None = None, frames: int | None = None) -> Path:
    """Write one run's movie (all its frames, or the first ``frames``); return its path."""
    _check_color(color)
    if not 1 <= fps <= 120:
        raise ConfigError(f"--fps {fps}: allowed 1 … 120")
    view = DrumView(dataset, rpm, run, color=color, results=results)
    try:
        path = movie_path(view.ds.root, out, view.rpm, view.run, color)
        if path.suffix.lower() == ".mp4":
            exe = ffmpeg_exe()
            assert exe is not None  # movie_path checked
            _write_mp4(view, path, fps, frames, exe)
        else:
            _write_gif(view, path, fps, frames)
    finally:
        view.close()
    return path


def _write_mp4(view: DrumView, path: Path, fps: int, frames: int | None, exe: str) -> None:
    """H.264 through ffmpeg, fed the blitted frames as raw RGB on its standard input; written
    to a .tmp name and renamed, so an interrupted movie leaves no playable-looking file."""
    view.start_blitting()
    height, width = np.asarray(view.fig.canvas.buffer_rgba()).shape[:2]  # type: ignore[attr-defined]
    tmp = path.with_name(path.name + ".tmp")
    cmd = [exe, "-nostdin", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba",
           "-s", f"{width}x{height}", "-r", str(fps), "-i", "-",
           # yuv420p needs even sides
           "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-preset", "veryfast",
           "-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)]
    n = 0
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=log)
        assert proc.stdin is not None
        try:
            try:
                for snap in view.snapshots(frames):
                    n += 1
                    proc.stdin.write(np.ascontiguousarray(view.rgba(snap)).data)
            except BrokenPipeError:
                pass  # ffmpeg stopped: its exit code and message say why
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()
            code = proc.wait()
        finally:
            with contextlib.suppress(OSError):
                proc.stdin.close()
            if proc.poll() is None:  # interrupted: no half-written movie
                proc.kill()
                proc.wait()
                tmp.unlink(missing_ok=True)
        log.seek(0)
        said = log.read().decode(errors="replace").strip().splitlines()
    if n == 0:
        tmp.unlink(missing_ok=True)
        raise DatasetError(f"{run_label(view.rpm, view.run)}: no frames to show")
    if code != 0:
        tmp.unlink(missing_ok=True)
        raise DrumrheoError(f"{exe} failed (exit {code}) writing {path}: "
                            f"{said[-1] if said else 'no message'}")
    tmp.replace(path)


def _write_gif(view: DrumView, path: Path, fps: int, frames: int | None) -> None:
    """The gif through Pillow: frames mapped onto the first frame's 256-colour palette
    (every frame has the colour bar, so that palette holds the whole colour map), written at
    the end (8 bits a pixel in memory until then)."""
    view.start_blitting()
    images: list[Image.Image] = []
    palette: Image.Image | None = None
    for snap in view.snapshots(frames):
        rgb = Image.fromarray(np.ascontiguousarray(view.pixels(snap)))
        if palette is None:
            palette = rgb.quantize(256, method=Image.Quantize.FASTOCTREE)
        images.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
    if not images:
        raise DatasetError(f"{run_label(view.rpm, view.run)}: no frames to show")
    tmp = path.with_name(path.name + ".tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                   duration=round(1000 / fps), loop=0)
    tmp.replace(path)


def render_frame(dataset: str | Path | Dataset, path: str | Path, rpm: float | None = None,
                 run: int | None = None, *, frame: int = 0, color: str = "speed",
                 results: str | Path | None = None) -> Path:
    """One frame of the movie as a PNG (the ``frame``-th recorded frame of the run)."""
    view = DrumView(dataset, rpm, run, color=color, results=results)
    try:
        for k, snap in enumerate(view.snapshots(frame + 1)):
            if k == frame:
                view.draw(snap)
                break
        else:
            raise ConfigError(f"frame = {frame}: the run has fewer frames")
        view.fig.savefig(path, dpi=DPI)
    finally:
        view.close()
    return Path(path)


def gif_frames(path: str | Path) -> int:
    """Frames in a gif (PIL), for checks."""
    with Image.open(path) as im:
        return int(getattr(im, "n_frames", 1))
