"""Movies of runs with snapshots (``[run] snapshots = true``): the block stresses
``stress_xy`` and ``stress_xx``, the plastic blocks, and for channels the streamline velocity
profile beside the fields. GIF through Pillow; MP4 through ffmpeg (on the PATH, or the binary
of the optional ``imageio-ffmpeg``, extra ``movie``)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["animate_run", "movie_frames", "MovieError"]

_FIELDS = (("stress_xy", r"$\sigma_{xy}$ [$\sigma_y$]", "RdBu_r"),
           ("stress_xx", r"$\sigma_{xx}$ [$\sigma_y$]", "RdBu_r"),
           ("plastic", "plastic (1) / elastic (0)", "Greys"))


class MovieError(ValueError):
    """A run that cannot be animated, or a format without its encoder (one-line message)."""


def movie_frames(ds: xr.Dataset, max_frames: int | None = None, every: int = 1) -> np.ndarray:
    """Indices along ``time`` of the frames: every ``every``-th snapshot, then at most
    ``max_frames`` of them, evenly spaced (first and last kept)."""
    if "stress_xy" not in ds or ds["stress_xy"].sizes.get("time", 0) == 0:
        raise MovieError("the run has no snapshots (run it with run.snapshots = true)")
    idx = np.arange(0, ds.sizes["time"], max(1, int(every)))
    if max_frames is not None and idx.size > max_frames:
        idx = idx[np.unique(np.linspace(0, idx.size - 1, int(max_frames)).round().astype(int))]
    return idx


def _ffmpeg() -> str | None:
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg.get_ffmpeg_exe()


def _writer(path: Path, fps: int):
    from matplotlib import animation, rcParams

    suffix = path.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        exe = _ffmpeg()
        if exe is None:
            raise MovieError("MP4 needs ffmpeg: none on the PATH and imageio-ffmpeg is not "
                             "installed (pip install 'epmflow[movie]'), or write a .gif")
        rcParams["animation.ffmpeg_path"] = exe
        return animation.FFMpegWriter(fps=fps, codec="libx264",
                                      extra_args=["-pix_fmt", "yuv420p"])
    raise MovieError(f"unknown movie format {path.suffix!r}: use .gif or .mp4")


def animate_run(ds: xr.Dataset, path: str | Path, fps: int = 10, max_frames: int | None = None,
                every: int = 1, progress: bool = True, dpi: int = 80) -> Path:
    """Write a movie of the snapshots of ``ds`` to ``path`` (``.gif`` or ``.mp4``).

    Parameters
    ----------
    ds
        A run with snapshots: ``stress_xy``, ``stress_xx``, ``plastic`` (time, y, x); a
        channel run's ``velocity`` (time, y) is drawn beside the fields.
    fps, max_frames, every
        Frames per second; frames as :func:`movie_frames` chooses them.
    progress
        A progress bar (tqdm) over the frames.

    Returns the path; the file is written to a temporary beside it and renamed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from tqdm.auto import tqdm

    path = Path(path)
    writer = _writer(path, fps)  # (an unknown format fails before any work)
    frames = movie_frames(ds, max_frames, every)
    ly, lx = ds["stress_xy"].shape[1:]
    channel = "velocity" in ds and ds["velocity"].dims == ("time", "y")
    aspect = lx / ly
    width = 9.0
    panel_h = max(1.1, min(3.0, width / aspect * (0.72 if channel else 1.0)))
    fig = plt.figure(figsize=(width, 3 * panel_h + 0.8), constrained_layout=True)
    grid = fig.add_gridspec(3, 2 if channel else 1, width_ratios=[4, 1] if channel else None)
    images, axes = [], []
    for k, (name, label, cmap) in enumerate(_FIELDS):
        ax = fig.add_subplot(grid[k, 0])
        data = ds[name].values
        if name == "plastic":
            vmin, vmax = 0.0, 1.0
        else:
            vmax = float(np.nanpercentile(np.abs(data[frames]), 99)) or 1.0
            vmin = -vmax
        im = ax.imshow(data[frames[0]], origin="lower", extent=(0, lx, 0, ly), cmap=cmap,
                       vmin=vmin, vmax=vmax, interpolation="nearest", aspect="auto")
        fig.colorbar(im, ax=ax, label=label, shrink=0.9)
        ax.set_ylabel("y [a]")
        if k == 2:
            ax.set_xlabel("x [a]")
        images.append((im, data))
        axes.append(ax)
    line = None
    if channel:
        axv = fig.add_subplot(grid[:, 1])
        vel = ds["velocity"].values
        y = ds["y"].values
        (line,) = axv.plot(vel[frames[0]], y, "o-", ms=3)
        lo, hi = float(np.nanmin(vel[frames])), float(np.nanmax(vel[frames]))
        pad = 0.05 * (hi - lo or 1.0)
        axv.set_xlim(lo - pad, hi + pad)
        axv.set_ylim(0, ly)
        axv.set_xlabel(r"$v(y)$ [a/$\tau$]")
        axv.set_ylabel("y [a]")
    times = ds["time"].values
    title = fig.suptitle("")

    def draw(i):
        t = frames[i]
        for im, data in images:
            im.set_data(data[t])
        if line is not None:
            line.set_xdata(ds["velocity"].values[t])
        title.set_text(f"t = {times[t]:.1f} tau")
        return [im for im, _ in images]

    anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=False)
    # the encoders pick the format by the file's suffix: a temporary with the same one
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with tqdm(total=len(frames), desc=f"movie {path.name}", disable=not progress,
                  leave=False) as bar:
            anim.save(tmp, writer=writer, dpi=dpi,
                      progress_callback=lambda i, n: bar.update(1))
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
