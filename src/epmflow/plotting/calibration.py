"""Plots of a calibration (``epmflow calibrate``): the data, the scaled model, the residuals."""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["plot_calibration"]


def plot_calibration(ds: xr.Dataset, axes=None):
    """Measured flow curve (points; open where outside the fitted window) and the model's
    curve scaled to Pa and 1/s (line) on log-log axes, and the relative residuals
    ``log(measured / fitted)`` below. ``axes``: two Axes, or one (no residual panel), or
    ``None`` (a new figure). Returns the Axes drawn on (an array)."""
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 1, figsize=(5.0, 5.0), sharex=True, height_ratios=(3, 1.3),
                               constrained_layout=True)
    axes = np.atleast_1d(axes)
    top, bottom = axes[0], (axes[1] if axes.size > 1 else None)
    a = ds.attrs
    rate, stress = ds.shear_rate.values, ds.stress_measured.values
    used = ds.used_in_fit.values.astype(bool)
    top.loglog(rate[used], stress[used], "o", color="C0", label=f"data {a.get('sample', '')}")
    if (~used).any():
        top.loglog(rate[~used], stress[~used], "o", mfc="none", color="C0",
                   label="outside the window")
    label = (f"model, S = {a['stress_scale']:.3g} $\\pm$ {a['stress_scale_err']:.2g} Pa, "
             f"T = {a['time_scale']:.3g} $\\pm$ {a['time_scale_err']:.2g} s")
    top.loglog(ds.model_rate_fine.values, ds.model_stress_fine.values, "-", color="C3",
               label=label)
    top.loglog(ds.model_rate.values, ds.model_stress.values, "+", color="C3", ms=5)
    if a.get("fit") == "full":
        top.set_title(f"$\\sigma_{{uy}}$ = {a['sigma_uy']:.3f} $\\pm$ {a['sigma_uy_err']:.2g}, "
                      f"$x_{{loc}}$ = {a['x_loc']:.3f} $\\pm$ {a['x_loc_err']:.2g}, "
                      f"$x_{{res}}$ = {a['x_res']:.2f} $\\pm$ {a['x_res_err']:.2g}",
                      fontsize="small")
    top.set_ylabel("shear stress [Pa]")
    top.legend(fontsize="x-small")
    if bottom is None:
        top.set_xlabel("shear rate [1/s]")
        return axes
    res = ds.relative_residual.values
    bottom.semilogx(rate[used], res[used], "o", color="C0")
    if (~used).any():
        bottom.semilogx(rate[~used], res[~used], "o", mfc="none", color="C0")
    bottom.axhline(0.0, color="k", lw=0.6)
    bottom.set_xlabel("shear rate [1/s]")
    bottom.set_ylabel("log(data / fit)")
    bottom.set_title(f"rms relative residual {a['rms_relative_residual']:.3f}",
                     fontsize="x-small")
    return np.array([top, bottom])
