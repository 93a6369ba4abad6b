"""The plots of a run's series and fields, and of a flow curve."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .base import new_axes

__all__ = ["plot_series", "plot_snapshot", "plot_flow_curve"]


def plot_series(ds: xr.Dataset, ax=None, x: str = "strain"):
    """Macroscopic shear stress (left axis) and plastic fraction (right axis) of a run."""
    ax = new_axes(ax)
    xv = ds[x].values
    ax.plot(xv, ds["mean_stress_xy"].values, color="C0", label=r"$\langle\sigma_{xy}\rangle$")
    ax.set_xlabel(f"{x} [{ds[x].attrs.get('units', '')}]")
    ax.set_ylabel(r"shear stress $\langle\sigma_{xy}\rangle$ [$\sigma_y$]", color="C0")
    twin = ax.twinx()
    twin.plot(xv, ds["plastic_fraction"].values, color="C1", lw=0.8)
    twin.set_ylabel("plastic fraction", color="C1")
    ax.set_title(ds.attrs.get("protocol_description", ""), fontsize="small")
    return ax


def plot_snapshot(ds: xr.Dataset, variable: str = "stress_xy", time_index: int = -1, ax=None):
    """A field snapshot (``stress_xx``, ``stress_xy`` or ``plastic``) at one sample time."""
    ax = new_axes(ax, figsize=(4.6, 4.0))
    field = ds[variable].isel(time=time_index)
    lx, ly = ds.sizes["x"], ds.sizes["y"]
    im = ax.imshow(field.values, origin="lower", extent=(0, lx, 0, ly), cmap="viridis",
                   interpolation="nearest")
    ax.figure.colorbar(im, ax=ax, label=f"{variable} [{ds[variable].attrs.get('units', '')}]")
    ax.set_xlabel("x [a]")
    ax.set_ylabel("y [a]")
    ax.set_title(f"t = {float(field.time):g} tau", fontsize="small")
    return ax


def plot_flow_curve(ds: xr.Dataset, ax=None):
    """Steady stress vs shear rate with error bars, and the Herschel-Bulkley fit (paper
    Fig. 5) with its window of rates."""
    from ..analysis.flowcurve import herschel_bulkley

    ax = new_axes(ax)
    rate = ds["shear_rate"].values
    ax.errorbar(rate, ds["stress"].values, yerr=ds["stress_sem"].values, fmt="o", ms=4,
                color="C0", label="simulation")
    if "hb_n" in ds.attrs:
        a = ds.attrs
        rr = np.geomspace(a["hb_rate_min"], a["hb_rate_max"], 200)
        ax.plot(rr, herschel_bulkley(rr, a["hb_sigma_d"], a["hb_tau_hb"], a["hb_n"]), "-",
                color="C3", label=(rf"HB: $\sigma_d$={a['hb_sigma_d']:.3f}, "
                                   rf"n={a['hb_n']:.2f}$\pm${a['hb_n_err']:.2f}"))
        ax.axhline(a["hb_sigma_d"], color="C3", lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"shear rate $\dot\gamma$ [$1/\tau$]")
    ax.set_ylabel(r"shear stress $\sigma$ [$\sigma_y$]")
    ax.legend(fontsize="small")
    return ax
