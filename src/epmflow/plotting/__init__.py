"""Plots: functions ``(ds, ax=None, ...) -> Axes`` for every analysis (matplotlib).

Each function draws on ``ax`` (a new figure when ``None``) and returns the Axes; nothing is
shown or saved here. :func:`plot_file` picks the plot that fits a file's ``kind``.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["plot_series", "plot_snapshot", "plot_flow_curve", "plot_dataset", "new_axes"]


def new_axes(ax=None, figsize=(5.0, 3.6)):
    """``ax`` itself, or the Axes of a new figure."""
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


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


_BY_KIND = {"run": plot_series, "flowcurve": plot_flow_curve}


_BY_PROTOCOL: dict = {}  # the standard plot of a run, by its protocol (default plot_series)


def plot_dataset(ds: xr.Dataset, ax=None):
    """The standard plot of a Dataset, chosen by its ``kind`` (and ``protocol``) attribute."""
    kind = ds.attrs.get("kind", "run")
    if kind == "run" and ds.attrs.get("protocol") in _BY_PROTOCOL:
        return _BY_PROTOCOL[ds.attrs["protocol"]](ds, ax=ax)
    try:
        fn = _BY_KIND[kind]
    except KeyError:
        raise ValueError(f"no standard plot for kind {kind!r}; choose one of "
                         f"{sorted(_BY_KIND)}") from None
    return fn(ds, ax=ax)


def register_plot(kind: str, fn, protocol: str | None = None) -> None:
    """Register the standard plot of a Dataset kind, or of the runs of a protocol."""
    if protocol is not None:
        _BY_PROTOCOL[protocol] = fn
    else:
        _BY_KIND[kind] = fn


from . import channel  # noqa: E402,F401  (registers the channel plots)
from . import response as _response  # noqa: E402

register_plot("single_event_response", _response.plot_response_map)
register_plot("wall_self_response_profile", _response.plot_wall_profile)

from . import calibration as _calibration  # noqa: E402

register_plot("calibration", lambda ds, ax=None: _calibration.plot_calibration(ds, ax)[0])

from . import protocols as _protocols  # noqa: E402

register_plot("run", _protocols.plot_lissajous, protocol="oscillatory")
register_plot("run", lambda ds, ax=None: _protocols.plot_startup([ds], ax=ax),
              protocol="startup")
register_plot("run", lambda ds, ax=None: _protocols.plot_relaxation([ds], ax=ax),
              protocol="relaxation")
register_plot("run", lambda ds, ax=None: _protocols.plot_creep([ds], ax=ax),
              protocol="shear_stress")
