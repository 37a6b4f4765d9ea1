"""`drumrheo movie`: a frame of a synthetic drum has the drum wall where the wall is and
coloured grains inside; a gif has one image per recorded frame; bad arguments are one line."""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from drumrheo.analysis import analyze
from drumrheo.cli import main
from drumrheo.data import synthetic as sy
from drumrheo.errors import ConfigError, DatasetError, DrumrheoError
from drumrheo.report import movie as mv
from drumrheo.report.views import require

N_FRAMES = 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sy.write_flowing_drum(tmp_path_factory.mktemp("movie") / "ds", speeds=(6.0,),
                                 runs=2, n_frames=N_FRAMES)


def _pixels_of(dataset: Path, xy: np.ndarray, height: int) -> np.ndarray:
    """Image (row, column) of lab points in the movie's layout (a view drawn the same way)."""
    view = mv.DrumView(dataset, 6.0, 0)
    try:
        disp = view.ax.transData.transform(xy)
    finally:
        view.close()
    return np.column_stack([height - 1 - disp[:, 1], disp[:, 0]]).round().astype(int)


def _check_frame(dataset: Path, png: Path) -> np.ndarray:
    with Image.open(png) as im:
        rgb = np.asarray(im.convert("RGB")).astype(int)
    assert rgb.std() > 10, "blank image"
    radius = sy.SyntheticDrum().drum_radius
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    wall = _pixels_of(dataset, radius * np.column_stack([np.cos(angles), np.sin(angles)]),
                      rgb.shape[0])
    drum = np.array([int(mv.DRUM_COLOUR[k:k + 2], 16) for k in (1, 3, 5)])
    on_wall = np.abs(rgb[wall[:, 0], wall[:, 1]] - drum).max(axis=1) < 40
    assert on_wall.mean() > 0.95, f"{on_wall.mean():.2f} of the wall is the drum colour"
    # the lower half of the drum (the bed of write_flowing_drum): grains of several colours
    xs, ys = np.meshgrid(np.linspace(-0.8, 0.8, 40) * radius, np.linspace(-0.8, -0.1, 20) * radius)
    inner = _pixels_of(dataset, np.column_stack([xs.ravel(), ys.ravel()]), rgb.shape[0])
    colours = {tuple(c) for c in rgb[inner[:, 0], inner[:, 1]]}
    assert len(colours) >= 8, f"only {len(colours)} colours in the bed"
    return rgb


@pytest.mark.parametrize("color", ["speed", "pressure"])
def test_frame_shows_the_drum_and_coloured_grains(dataset: Path, tmp_path: Path,
                                                  color: str) -> None:
    png = mv.render_frame(dataset, tmp_path / f"{color}.png", 6.0, 1, frame=2, color=color)
    _check_frame(dataset, png)


def test_mu_colour_needs_the_analysis_then_uses_it(dataset: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["movie", str(dataset), "--color", "mu", "--out", str(tmp_path / "m.gif")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "fields.parquet" in err and "drumrheo analyze" in err
    results = analyze(dataset, tmp_path / "results", n_boot=5, figures=False)
    png = mv.render_frame(dataset, tmp_path / "mu.png", color="mu", results=results)
    _check_frame(dataset, png)


def test_gif_has_one_image_per_frame(dataset: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run1.gif"
    assert main(["movie", str(dataset), "--rpm", "6", "--run", "1", "--out", str(out),
                 "--fps", "5"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert mv.gif_frames(out) == N_FRAMES
    with Image.open(out) as im:
        assert im.info["duration"] == 200
    short = mv.make_movie(dataset, out=tmp_path / "two.gif", frames=2, color="pressure")
    assert mv.gif_frames(short) == 2


def test_bad_arguments_are_one_line_exit_2(dataset: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    cases = [
        (["--color", "temperature"], "allowed speed, pressure, mu"),
        (["--rpm", "3"], "rpm = 3: not a speed"),
        (["--run", "9"], "run = 9: not a complete run of rpm=6"),
        (["--fps", "0"], "--fps 0: allowed 1 … 120"),
        (["--out", str(tmp_path / "m.avi")], "allowed suffixes .mp4, .gif"),
    ]
    for extra, message in cases:
        assert main(["movie", str(dataset), *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and message in err, err
    with pytest.raises(DatasetError, match="no such dataset"):
        mv.make_movie(tmp_path / "nowhere")


def test_missing_view_library_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "meshio", None)  # import meshio now raises ImportError
    with pytest.raises(DrumrheoError, match=r"pip install \"drumrheo\[views\]\""):
        require("meshio", "drumrheo export --vtk")


FFMPEG = mv.ffmpeg_exe()


def test_blitted_frame_is_the_full_drawing(dataset: Path) -> None:
    """What the movie writers get (the kept background, grains, wall and title drawn over it)
    is, pixel for pixel, what a full redraw of the frame gives."""
    view = mv.DrumView(dataset, 6.0, 0, color="pressure")
    try:
        view.start_blitting()
        snap = list(view.snapshots(2))[1]
        blitted = view.pixels(snap).copy()
        view.fig.canvas.draw()
        full = np.asarray(view.fig.canvas.buffer_rgba())[..., :3]  # type: ignore[attr-defined]
    finally:
        view.close()
    assert blitted.std() > 10
    np.testing.assert_array_equal(blitted, full)


@pytest.mark.skipif(FFMPEG is None, reason="no ffmpeg (PATH or imageio-ffmpeg)")
def test_mp4_through_ffmpeg_is_the_default(dataset: Path, tmp_path: Path) -> None:
    assert FFMPEG is not None
    path = mv.make_movie(dataset, frames=2, run=1)
    assert path.suffix == ".mp4" and path.parent == dataset / "views"
    assert path.read_bytes()[4:8] == b"ftyp"  # an MP4 (ISO base media) file
    # its last image, decoded by ffmpeg, shows the drum and coloured grains (what the frame
    # PNG test checks), so the piped pixels are laid out and ordered as ffmpeg was told
    png = tmp_path / "last.png"
    subprocess.run([FFMPEG, "-v", "error", "-sseof", "-0.1", "-i", str(path), "-frames:v", "1",
                    str(png)], check=True, timeout=60)
    _check_frame(dataset, png)


def test_ffmpeg_is_looked_up_on_path_then_in_imageio(
        dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mv.shutil, "which", lambda name: None)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # not installed
    assert mv.ffmpeg_exe() is None
    assert mv.movie_path(dataset, None, 6.0, 0, "speed").suffix == ".gif"
    with pytest.raises(ConfigError, match=r"\.mp4 needs ffmpeg on PATH or `pip install "
                                          r"imageio-ffmpeg`"):
        mv.make_movie(dataset, out=tmp_path / "m.mp4")
    shipped = types.SimpleNamespace(get_ffmpeg_exe=lambda: "/opt/imageio/ffmpeg")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", shipped)
    assert mv.ffmpeg_exe() == "/opt/imageio/ffmpeg"
    assert mv.movie_path(dataset, None, 6.0, 0, "speed").suffix == ".mp4"


def test_failing_ffmpeg_is_one_line_and_leaves_no_file(
        dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mv, "ffmpeg_exe", lambda: "/bin/false")
    out = tmp_path / "m.mp4"
    with pytest.raises(DrumrheoError, match=r"/bin/false failed \(exit 1\) writing .*m\.mp4"):
        mv.make_movie(dataset, out=out, frames=2)
    assert list(tmp_path.iterdir()) == []
