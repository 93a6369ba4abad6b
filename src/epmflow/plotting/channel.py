"""Channel-flow plots (paper Figs. 6-8, 12, 13). Each takes a run Dataset (or a list of them,
for the figures that compare channels) and an optional Axes, and returns the Axes. The plots
against the bulk flow curve and the fluidity (Figs. 9-11, 14-16) are in
:mod:`epmflow.plotting.cooperativity`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from .base import new_axes, register_plot

__all__ = [
    "plot_velocity_profile",
    "plot_yield_angles",
    "plot_max_velocity",
    "plot_shear_rate_fluctuation",
]


def _many(ds) -> list[xr.Dataset]:
    return list(ds) if isinstance(ds, Sequence) else [ds]


def _label(ds: xr.Dataset) -> str:
    width = ds.attrs.get("channel_width", ds.sizes["y"])
    return f"W={width:g}, $\\sigma_w$={ds.attrs.get('wall_stress', float('nan')):.2f}"


def plot_velocity_profile(ds, ax=None, flowcurve=None, relative: bool = True):
    """Time-averaged streamline velocity across the channel (Figs. 6 and 9).

    ``relative``: plot ``v - v_max`` (the paper's way, independent of wall slip in
    experiments); ``flowcurve`` (a flow-curve Dataset): also draw the bulk prediction
    (:func:`epmflow.analysis.cooperativity.bulk_prediction`, Fig. 9)."""
    from ..analysis.cooperativity import bulk_prediction

    ax = new_axes(ax)
    for i, d in enumerate(_many(ds)):
        v = d["velocity_mean"].values
        speed = np.abs(v)
        y = d["y"].values
        ref = speed.max() if relative else 0.0
        ax.plot(y, speed - ref, "o", ms=3, color=f"C{i}", label=_label(d))
        if flowcurve is not None:
            pred = np.abs(bulk_prediction(d, flowcurve)["velocity_bulk"].values)
            ax.plot(y, pred - (pred.max() if relative else 0.0), "-", color=f"C{i}", lw=1)
    ax.set_xlabel("y [a]")
    ax.set_ylabel(r"$|v| - |v|_{max}$ [a/$\tau$]" if relative else r"$|v|$ [a/$\tau$]")
    ax.legend(fontsize="small")
    return ax


def plot_yield_angles(ds, ax=None, sigma_d: float | None = None):
    """Principal direction of the stress of yielding blocks vs position (Fig. 7), mean with
    standard deviation; dashed lines bound the plug ``|<sigma_xy>| <= sigma_d``."""
    ax = new_axes(ax)
    for i, d in enumerate(_many(ds)):
        ok = d["yield_count"].values > 0
        y = d["y"].values[ok]
        ax.errorbar(y, d["yield_angle_mean"].values[ok], yerr=d["yield_angle_std"].values[ok],
                    fmt="o", ms=3, capsize=2, color=f"C{i}", label=_label(d))
        if sigma_d is not None:
            plug = np.abs(d["line_stress_xy"].values) <= sigma_d
            if plug.any():
                yy = d["y"].values[plug]
                for edge in (yy.min() - 0.5, yy.max() + 0.5):
                    ax.axvline(edge, ls="--", color="0.5", lw=0.8)
    ax.set_xlabel("y [a]")
    ax.set_ylabel(r"$\theta$ at yield [deg]")
    ax.set_ylim(-50, 50)
    ax.legend(fontsize="small")
    return ax


def plot_max_velocity(ds, ax=None):
    """Maximal streamline speed vs time, rescaled by its time average (Fig. 8)."""
    ax = new_axes(ax)
    for i, d in enumerate(_many(ds)):
        vm = d["max_velocity"]
        t0 = d.attrs.get("profile_start_time", 0.0)
        vm = vm.sel(time=slice(t0, None))
        ax.plot(vm["time"], vm / vm.mean(), lw=0.8, color=f"C{i}", label=_label(d))
    ax.set_xlabel(r"t [$\tau$]")
    ax.set_ylabel(r"$v_{max}(t) / \langle v_{max} \rangle$")
    ax.legend(fontsize="small")
    return ax


def plot_shear_rate_fluctuation(ds, ax=None):
    """Shear-rate fluctuation profiles ``delta_gamma_dot(y)`` (Figs. 12, 13 and 18; the wall
    rows of centre walls, which are not material, left out)."""
    from ..analysis.cooperativity import inert_rows

    ax = new_axes(ax)
    for i, d in enumerate(_many(ds)):
        y = d["y"].values
        keep = ~inert_rows(d)
        ax.plot(y[keep] - y.mean(), d["shear_rate_fluctuation"].values[keep], "o-", ms=3,
                color=f"C{i}", label=_label(d))
    ax.set_yscale("log")
    ax.set_xlabel("y - centre [a]")
    ax.set_ylabel(r"$\delta\dot\gamma$ [1/$\tau$]")
    ax.legend(fontsize="small")
    return ax


def _channel_overview(ds: xr.Dataset, ax=None):
    return plot_velocity_profile(ds, ax=ax)


register_plot("channel", _channel_overview)
register_plot("run", _channel_overview, protocol="channel")
register_plot("run", _channel_overview, protocol="couette")
