"""Single-event response plots (paper Figs. 1, 3 and 4). Each takes a Dataset from
:mod:`epmflow.analysis.response` and an optional Axes, and returns the Axes."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .base import new_axes

__all__ = ["plot_response_map", "plot_wall_profile", "plot_displacement"]


def _walls(ds: xr.Dataset, ax) -> None:
    for yw in ds.attrs.get("wall_positions", []):
        ax.axhline(yw, color="red", lw=1.5)


def plot_response_map(ds: xr.Dataset, component: str = "xy", ax=None,
                      vmax: float | None = None):
    """Map of ``eps_<component>`` normalised by ``|eps_xy|`` of the event's own block, with
    the event's block masked (paper Fig. 1: its large peak would hide the rest).

    The image's data (``ax.images[0].get_array()``) is the normalised field, masked at the
    event; the colour scale is symmetric about 0, up to ``vmax`` (default: the 99th
    percentile of the absolute values, so that the event's neighbours do not set it).
    """
    if component not in ("xx", "xy"):
        raise ValueError("component must be 'xx' or 'xy'")
    ax = new_axes(ax, figsize=(5.0, 4.0))
    row, col = int(ds.attrs["row"]), int(ds.attrs["col"])
    local = abs(float(ds["eps_xy"].values[row, col]))
    field = np.ma.masked_array(ds[f"eps_{component}"].values / local)
    field[row, col] = np.ma.masked
    if vmax is None:
        vmax = float(np.percentile(np.abs(field.compressed()), 99)) or 1.0
    ly, lx = field.shape
    im = ax.imshow(field, origin="lower", extent=(0, lx, 0, ly), cmap="RdBu_r", vmin=-vmax,
                   vmax=vmax, interpolation="nearest")
    ax.figure.colorbar(im, ax=ax, label=rf"$\epsilon_{{{component}}} / |\epsilon_{{xy}}"
                                        r"(\mathrm{event})|$")
    _walls(ds, ax)
    ax.set_xlabel("x [a]")
    ax.set_ylabel("y [a]")
    ax.set_title(f"{ds.attrs.get('geometry', '')}: unit eps_{ds.attrs.get('component', '')} "
                 f"event at ({col}, {row})", fontsize="small")
    return ax


def plot_wall_profile(ds: xr.Dataset, ax=None):
    """Self-response vs distance to the wall, normalised by the bulk value (paper Fig. 3).

    Plots the rows of the lower half (the profile is mirror symmetric): ``ax.lines[0]``
    holds ``(distance, ratio)``; a dotted line marks the bulk value 1."""
    ax = new_axes(ax)
    ly = ds.sizes["y"]
    half = slice(0, (ly + 1) // 2)
    d = ds["distance"].values[half]
    r = ds["ratio"].values[half]
    kernel = ds.attrs.get("wall_kernel")
    ax.plot(d, r, "o-", ms=4, label=(f"{kernel} kernel, " if kernel else "")
            + f"refine {ds.attrs.get('refine', '')}, {ds.attrs.get('walls', '')} walls")
    ax.axhline(1.0, color="k", lw=0.6, ls=":")
    ax.set_xlabel("distance to the wall [a]")
    ax.set_ylabel(r"$|\epsilon_{xy}^{(1)}|$ (self) / bulk")
    ax.legend(fontsize="small")
    return ax


def plot_displacement(ds: xr.Dataset, ax=None, step: int | None = None):
    """Displacement induced by the event (paper Fig. 4): ``|u|`` as colour, arrows for the
    direction (every ``step``-th block), the event's block outlined in white and the walls
    as red lines. ``ax.images[0]`` holds ``|u|``; the quiver (``ax.collections``) holds the
    unit direction of u on the subsampled blocks."""
    ax = new_axes(ax, figsize=(5.6, 4.0))
    ux, uy = ds["u_x"].values, ds["u_y"].values
    mag = np.hypot(ux, uy)
    ly, lx = mag.shape
    im = ax.imshow(mag, origin="lower", extent=(0, lx, 0, ly), cmap="magma",
                   interpolation="nearest")
    ax.figure.colorbar(im, ax=ax, label=r"$|u|$ per unit plastic strain [a]")
    step = step or max(1, min(lx, ly) // 16)
    xs, ys = ds["x"].values[::step], ds["y"].values[::step]
    sub = (slice(None, None, step), slice(None, None, step))
    norm = np.where(mag[sub] > 0, mag[sub], 1.0)
    ax.quiver(xs, ys, ux[sub] / norm, uy[sub] / norm, color="white", angles="xy",
              pivot="mid", scale=1.6 * max(len(xs), len(ys)))
    row, col = int(ds.attrs["row"]), int(ds.attrs["col"])
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((col, row), 1, 1, fill=False, edgecolor="white", lw=1.2))
    _walls(ds, ax)
    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_xlabel("x [a]")
    ax.set_ylabel("y [a]")
    return ax
