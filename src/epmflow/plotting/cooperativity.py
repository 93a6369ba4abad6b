"""Plots of the bulk cooperativity analysis (paper Figs. 9-11 and 14-16;
:mod:`epmflow.analysis.cooperativity`). Each function draws on ``ax`` (a new figure when
``None``) and returns the Axes; nothing is shown or saved."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from .base import new_axes

__all__ = [
    "plot_bulk_prediction",
    "plot_fluidity_fits",
    "plot_babel",
    "plot_plastic_vs_fluidity",
    "plot_fluctuation_vs_fluidity",
    "plot_local_flow_curve",
]

_FIT_STYLES = ("--", "-", ":", "-.")


def _many(ds) -> list[xr.Dataset]:
    return [ds] if isinstance(ds, xr.Dataset) else list(ds)


def _label(ds: xr.Dataset) -> str:
    width = ds.attrs.get("channel_width", ds.sizes["y"])
    return f"W={width:g}, $\\sigma_w$={ds.attrs.get('wall_stress', float('nan')):.2f}"


def plot_bulk_prediction(channel_ds: xr.Dataset, prediction_ds: xr.Dataset, ax=None):
    """Measured streamline velocity and the bulk-flow-curve prediction with its band (Fig. 9).

    Parameters
    ----------
    channel_ds : xr.Dataset
        Channel run (``y``, ``velocity_mean``).
    prediction_ds : xr.Dataset
        :func:`~epmflow.analysis.cooperativity.bulk_prediction` of the run.

    Draws two lines (the measured velocity as markers, the prediction), the band of the
    prediction (flow-curve stresses +- 1 standard error) as a shaded area, and the plug
    ``|sigma| <= sigma_d`` as a grey span.
    """
    ax = new_axes(ax)
    y = channel_ds["y"].values
    ax.plot(y, channel_ds["velocity_mean"].values, "o", ms=3, color="C0",
            label="simulation")
    ax.plot(prediction_ds["y"].values, prediction_ds["velocity_bulk"].values, "-", color="C3",
            label="bulk flow curve")
    ax.fill_between(prediction_ds["y"].values, prediction_ds["velocity_bulk_lower"].values,
                    prediction_ds["velocity_bulk_upper"].values, color="C3", alpha=0.25, lw=0)
    half = float(prediction_ds["plug_half_width"])
    centre = float(prediction_ds.get("plug_centre", np.nan))
    if half > 0 and np.isfinite(centre):
        ax.axvspan(centre - half, centre + half, color="0.85", zorder=0, label="plug")
    ax.set_xlabel("y [a]")
    ax.set_ylabel(r"streamline velocity $v$ [a/$\tau$]")
    ax.set_title(_label(channel_ds), fontsize="small")
    ax.legend(fontsize="small")
    return ax


def plot_fluidity_fits(channel_datasets: Sequence[xr.Dataset] | xr.Dataset, fits: Sequence,
                       ax=None, offset: float = 0.0):
    """Measured fluidity profiles and the fitted solutions of the fluidity diffusion
    equation (Fig. 10).

    Parameters
    ----------
    channel_datasets : xr.Dataset or sequence of them
        The runs whose ``fluidity`` was fitted, in the order of the fits' profiles.
    fits : sequence of XiFit
        Fits (:func:`~epmflow.analysis.cooperativity.fit_xi0`), each over all the runs.
    offset : float
        Profile ``k`` is shifted up by ``k * offset`` (the paper shifts them for clarity).

    Draws, per run, the measured fluidity (markers) and the bulk fluidity of the first fit
    (thin dash-dotted), and, per fit and run, the fitted solution: ``2 n_runs + n_fits
    n_runs`` lines.
    """
    ax = new_axes(ax)
    runs = _many(channel_datasets)
    for k, ds in enumerate(runs):
        ax.plot(ds["y"].values, ds["fluidity"].values + k * offset, "o", ms=3, color=f"C{k}",
                label=_label(ds))
    if fits:
        first = fits[0]
        for k, (y, fb) in enumerate(zip(first.y, first.f_bulk, strict=True)):
            ax.plot(y, np.asarray(fb) + k * offset, "-.", lw=0.6, color=f"C{k}")
    for j, fit in enumerate(fits):
        style = _FIT_STYLES[j % len(_FIT_STYLES)]
        for k, (y, pred) in enumerate(zip(fit.y, fit.predicted, strict=True)):
            label = (rf"{fit.form}: $\xi_0$={fit.xi0:.3g}$\pm${fit.xi0_err:.2g}" if k == 0
                     else None)
            ax.plot(y, np.asarray(pred) + k * offset, style, lw=1, color=f"C{k}", label=label)
    ax.set_xlabel("y [a]")
    ax.set_ylabel(r"fluidity $f$ [1/($\sigma_y\tau$)]")
    ax.legend(fontsize="small")
    return ax


def plot_babel(collected_ds: xr.Dataset, ax=None):
    """Relative deviation ``(f - f_bulk) / f`` against the Babel number, log x, one colour per
    channel width (Fig. 11); ``collected_ds`` from
    :func:`~epmflow.analysis.cooperativity.collect_babel`. One line per width."""
    ax = new_axes(ax)
    ba = collected_ds["babel"].values
    dev = collected_ds["relative_deviation"].values
    width = collected_ds["channel_width"].values
    ok = np.isfinite(ba) & np.isfinite(dev) & (ba > 0)
    for i, w in enumerate(np.unique(width[ok])):
        sel = ok & (width == w)
        ax.plot(ba[sel], dev[sel], "o", ms=3, color=f"C{i}", label=f"W={w:g}")
    ax.set_xscale("log")
    ax.set_xlabel(r"Babel number $\mathrm{Ba} = (\xi\,|\nabla\sigma| / (|\sigma| - "
                  r"\sigma_d))^2$")
    ax.set_ylabel(r"$\delta f / f$")
    a = collected_ds.attrs
    ax.set_title(rf"$\xi_0$={a.get('xi0', float('nan')):g}, Spearman $\rho$="
                 f"{a.get('spearman_rho', float('nan')):.2f}", fontsize="small")
    ax.legend(fontsize="small")
    return ax


def plot_plastic_vs_fluidity(ds: xr.Dataset, ax=None):
    """Plastic fraction of each row against its fluidity, log-log, one colour per channel
    width (Fig. 14); ``ds`` from
    :func:`~epmflow.analysis.cooperativity.plastic_fraction_vs_fluidity`. Draws one line per
    width, the proportionality ``median_ratio * f``, and a vertical line at
    ``departure_fluidity`` when it is finite."""
    ax = new_axes(ax)
    f = ds["fluidity"].values
    pf = ds["plastic_fraction"].values
    width = ds["channel_width"].values
    ok = np.isfinite(f) & np.isfinite(pf) & (f > 0) & (pf > 0)
    for i, w in enumerate(np.unique(width[ok])):
        sel = ok & (width == w)
        ax.plot(f[sel], pf[sel], "o", ms=3, color=f"C{i}", label=f"W={w:g}")
    ratio = ds.attrs.get("median_ratio", float("nan"))
    if ok.any():
        ff = np.geomspace(f[ok].min(), f[ok].max(), 50)
        ax.plot(ff, ratio * ff, "k-", lw=0.8, label=rf"$\propto f$ (ratio {ratio:.3g})")
    dep = ds.attrs.get("departure_fluidity", float("nan"))
    if np.isfinite(dep):
        ax.axvline(dep, color="0.5", ls=":", lw=0.8, label="30 % departure")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"fluidity $\langle f\rangle$ [1/($\sigma_y\tau$)]")
    ax.set_ylabel(r"plastic fraction $\langle n_{plast}\rangle$")
    ax.legend(fontsize="small")
    return ax


def plot_fluctuation_vs_fluidity(channel_datasets: Sequence[xr.Dataset] | xr.Dataset,
                                 ax=None):
    """Shear-rate fluctuation of each row against its fluidity, log-log, one line per run
    (Fig. 15)."""
    ax = new_axes(ax)
    for i, d in enumerate(_many(channel_datasets)):
        ax.plot(d["fluidity"].values, d["shear_rate_fluctuation"].values, "o", ms=3,
                color=f"C{i}", label=_label(d))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"fluidity $\langle f\rangle$ [1/($\sigma_y\tau$)]")
    ax.set_ylabel(r"$\delta\dot\gamma$ [1/$\tau$]")
    ax.legend(fontsize="small")
    return ax


def plot_local_flow_curve(channel_ds: Sequence[xr.Dataset] | xr.Dataset,
                          flowcurve_ds: xr.Dataset, ax=None):
    """Local ``|line_stress_xy|`` against ``|shear_rate_mean|`` of every row (one line per
    run; the wall rows of centre walls, which are not material, left out), with the bulk flow
    curve: its points with error bars and the interpolated inverse
    (:func:`~epmflow.analysis.cooperativity.bulk_shear_rate`), log-log (Figs. 16 and 17)."""
    from ..analysis.cooperativity import bulk_shear_rate, inert_rows

    ax = new_axes(ax)
    for i, d in enumerate(_many(channel_ds)):
        keep = ~inert_rows(d)
        ax.plot(np.abs(d["shear_rate_mean"].values[keep]),
                np.abs(d["line_stress_xy"].values[keep]), "o", ms=3, color=f"C{i}",
                label=_label(d))
    stress = flowcurve_ds["stress"].values
    ax.errorbar(flowcurve_ds["shear_rate"].values, stress, yerr=flowcurve_ds["stress_sem"].values,
                fmt="ks", ms=3, label="bulk flow curve")
    ss = np.geomspace(np.nanmin(stress), np.nanmax(stress), 200)
    ax.plot(bulk_shear_rate(flowcurve_ds, ss), ss, "k-", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"local shear rate $|\dot\gamma|$ [1/$\tau$]")
    ax.set_ylabel(r"local shear stress $|\sigma_{xy}|$ [$\sigma_y$]")
    ax.legend(fontsize="small")
    return ax
