"""Plots of the rheological protocols: oscillatory, start-up, relaxation and creep.

Each function takes run Datasets (or the results of :mod:`epmflow.analysis.oscillatory` and
:mod:`epmflow.analysis.transients`) and an optional Axes, draws on it and returns it; nothing
is shown or saved.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from ..analysis.oscillatory import lissajous
from ..analysis.transients import relaxation_curve, startup_curve, startup_overshoot
from .base import new_axes

__all__ = [
    "plot_lissajous",
    "plot_moduli_sweep",
    "plot_startup",
    "plot_relaxation",
    "plot_creep",
    "plot_bifurcation",
]


def _many(ds) -> list[xr.Dataset]:
    return [ds] if isinstance(ds, xr.Dataset) else list(ds)


def plot_lissajous(ds: xr.Dataset, ax=None, against: str = "strain", cycle: int = -1):
    """Lissajous-Bowditch loop of one cycle: stress against strain (elastic view) or against
    shear rate (viscous view).

    Parameters
    ----------
    ds
        An oscillatory run Dataset, or the output of
        :func:`~epmflow.analysis.oscillatory.lissajous`.
    ax
        Axes to draw on (a new figure when None).
    against
        ``"strain"`` or ``"shear_rate"``.
    cycle
        Which whole cycle (for a run Dataset; default the last).

    Returns
    -------
    matplotlib.axes.Axes
        With one line, the loop (closed on its first sample).
    """
    if against not in ("strain", "shear_rate"):
        raise ValueError(f"against must be 'strain' or 'shear_rate', not {against!r}")
    loop = ds if ds.attrs.get("kind") == "lissajous" else lissajous(ds, cycle=cycle)
    ax = new_axes(ax)
    x = np.append(loop[against].values, loop[against].values[:1])
    y = np.append(loop["stress"].values, loop["stress"].values[:1])
    ax.plot(x, y, "-", color="C0", lw=1.2)
    if against == "strain":
        ax.set_xlabel(r"shear strain $\gamma$ [1]")
    else:
        ax.set_xlabel(r"shear rate $\dot\gamma$ [$1/\tau$]")
    ax.set_ylabel(r"shear stress $\langle\sigma_{xy}\rangle$ [$\sigma_y$]")
    ax.set_title(rf"$\gamma_0$ = {loop.attrs['strain_amplitude']:g}, "
                 rf"$\omega$ = {loop.attrs['angular_frequency']:g} $1/\tau$, "
                 f"cycle {loop.attrs['cycle']}", fontsize="small")
    return ax


def plot_moduli_sweep(sweep_ds: xr.Dataset, ax=None):
    """Storage and loss moduli with error bars against strain amplitude or frequency
    (log-log), with the crossover ``G' = G''`` marked when the sweep has one.

    Parameters
    ----------
    sweep_ds
        Output of :func:`~epmflow.analysis.oscillatory.amplitude_sweep` or
        :func:`~epmflow.analysis.oscillatory.frequency_sweep`.
    ax
        Axes to draw on (a new figure when None).

    Returns
    -------
    matplotlib.axes.Axes
        Two error-bar series (``G'`` then ``G''``) and, with a crossover, a vertical line
        at ``gamma_c`` with its error band.
    """
    dim = "strain_amplitude" if "strain_amplitude" in sweep_ds.dims else "angular_frequency"
    ax = new_axes(ax)
    x = sweep_ds[dim].values
    for name, label, color in (("storage_modulus", "$G'$", "C0"),
                               ("loss_modulus", "$G''$", "C3")):
        ax.errorbar(x, sweep_ds[name].values, yerr=sweep_ds[f"{name}_sem"].values, fmt="o-",
                    ms=4, color=color, label=label)
    gc = float(sweep_ds.attrs.get("crossover_strain", np.nan))
    if dim == "strain_amplitude" and np.isfinite(gc):
        err = float(sweep_ds.attrs.get("crossover_strain_err", np.nan))
        ax.axvline(gc, color="k", lw=0.8, ls="--", label=rf"$\gamma_c$ = {gc:.3g}")
        if np.isfinite(err) and err > 0:
            ax.axvspan(max(gc - err, gc * 1e-3), gc + err, color="k", alpha=0.1, lw=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    values = np.concatenate([sweep_ds[n].values for n in ("storage_modulus", "loss_modulus")])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size:  # round-off moduli (G'' ~ 1e-15 of a purely elastic response) are zero
        top = values.max()
        shown = values[values > 1e-9 * top]
        ax.set_ylim(shown.min() / 3, top * 2)
    ax.set_xlabel(r"strain amplitude $\gamma_0$ [1]" if dim == "strain_amplitude"
                  else r"angular frequency $\omega$ [$1/\tau$]")
    ax.set_ylabel(r"moduli $G'$, $G''$ [$\sigma_y$]")
    ax.legend(fontsize="small")
    return ax


def _label_key(datasets: list[xr.Dataset], names: Sequence[str]) -> str | None:
    for name in names:
        values = {ds.attrs.get(name) for ds in datasets}
        if len(values) > 1:
            return name
    return names[0] if names and names[0] in datasets[0].attrs else None


_LABELS = {"waiting_time": (r"$t_w$", r"$\tau$"), "shear_rate": (r"$\dot\gamma$", r"$1/\tau$"),
           "shear_stress": (r"$\Sigma$", r"$\sigma_y$")}


def _label(ds: xr.Dataset, key: str | None) -> str | None:
    if key is None or key not in ds.attrs:
        return None
    sym, unit = _LABELS.get(key, (key, ""))
    return f"{sym} = {float(ds.attrs[key]):g} {unit}".strip()


def plot_startup(datasets, ax=None, label_by: str | None = None, peaks: bool = True):
    """Stress against strain since the start of shearing, one line per start-up run.

    Parameters
    ----------
    datasets
        Start-up run Datasets (one or a sequence); reads ``mean_stress_xy``, ``strain``,
        ``time`` and the attributes ``waiting_time``, ``shear_rate``.
    ax
        Axes to draw on (a new figure when None).
    label_by
        Attribute named in the legend; default ``waiting_time`` when it differs between the
        runs, else ``shear_rate``.
    peaks
        Mark each run's peak as :func:`~epmflow.analysis.transients.startup_overshoot`
        reports it (default arguments), a dot with its uncertainty as an error bar.

    Returns
    -------
    matplotlib.axes.Axes
        One line per run (the rest period left out), and a marker per peak.
    """
    runs = _many(datasets)
    key = label_by or _label_key(runs, ("waiting_time", "shear_rate"))
    ax = new_axes(ax)
    for i, ds in enumerate(runs):
        curve = startup_curve(ds)
        ax.plot(curve["strain_since_start"].values, curve.values, "-", color=f"C{i % 10}",
                lw=1.0, label=_label(ds, key))
        if peaks:
            res = startup_overshoot(ds)
            err = float(res.overshoot_err) * float(res.steady_stress)
            ax.errorbar([float(res.peak_strain)], [float(res.peak_stress)],
                        yerr=[err if np.isfinite(err) else 0.0], fmt="o", ms=4,
                        color=f"C{i % 10}", capsize=2, zorder=3)
    ax.set_xlabel(r"strain since start of shearing $\gamma$ [1]")
    ax.set_ylabel(r"shear stress $\langle\sigma_{xy}\rangle$ [$\sigma_y$]")
    if key is not None:
        ax.legend(fontsize="small")
    return ax


def plot_relaxation(datasets, ax=None, fit: bool = False):
    """Stress against time since cessation (log time), one line per relaxation run.

    Parameters
    ----------
    datasets
        Relaxation run Datasets or :func:`~epmflow.analysis.transients.relaxation_analysis`
        results (one or a sequence).
    ax
        Axes to draw on (a new figure when None).
    fit
        Also draw the fitted stretched exponential (dashed) of results that have one.

    Returns
    -------
    matplotlib.axes.Axes
        One line per run (and one dashed line per fit when ``fit``).
    """
    items = _many(datasets)
    key = _label_key(items, ("shear_rate",))
    ax = new_axes(ax)
    for i, ds in enumerate(items):
        curve = ds["stress"] if "residual_stress" in ds.data_vars else relaxation_curve(ds)
        t = curve["time_since_cessation"].values
        color = f"C{i % 10}"
        ax.plot(t, curve.values, "-", color=color, lw=1.0, label=_label(ds, key))
        if fit and "fit_stress" in ds.data_vars and np.isfinite(ds["fit_stress"].values).all():
            ax.plot(t, ds["fit_stress"].values, "--", color=color, lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel(r"time since cessation $t - t_c$ [$\tau$]")
    ax.set_ylabel(r"shear stress $\langle\sigma_{xy}\rangle$ [$\sigma_y$]")
    if key is not None:
        ax.legend(fontsize="small")
    return ax


def plot_creep(datasets, ax=None):
    """Strain against time (log-log) of creep runs: one colour per imposed stress, one line
    per run (seeds share their stress's colour and legend entry).

    Parameters
    ----------
    datasets
        Creep run Datasets (one or a sequence); reads ``strain``, ``time`` and the attribute
        ``shear_stress``.
    ax
        Axes to draw on (a new figure when None).

    Returns
    -------
    matplotlib.axes.Axes
        One line per run (samples with ``strain > 0`` and ``time > 0``).
    """
    runs = _many(datasets)
    stresses = sorted({float(ds.attrs.get("shear_stress", np.nan)) for ds in runs})
    ax = new_axes(ax)
    seen = set()
    for ds in runs:
        sigma = float(ds.attrs.get("shear_stress", np.nan))
        k = stresses.index(sigma) if sigma in stresses else 0
        t, g = ds["time"].values, ds["strain"].values
        ok = (t > 0) & (g > 0)
        label = None if sigma in seen else _label(ds, "shear_stress")
        seen.add(sigma)
        ax.plot(t[ok], g[ok], "-", color=f"C{k % 10}", lw=1.0, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"time $t$ [$\tau$]")
    ax.set_ylabel(r"shear strain $\gamma$ [1]")
    ax.legend(fontsize="small")
    return ax


def plot_bifurcation(bifurcation_ds: xr.Dataset, ax=None):
    """Final shear rate against imposed stress (log rate), with the critical-stress bracket
    shaded.

    Parameters
    ----------
    bifurcation_ds
        Output of :func:`~epmflow.analysis.transients.viscosity_bifurcation`.
    ax
        Axes to draw on (a new figure when None).

    Returns
    -------
    matplotlib.axes.Axes
        One error-bar series (rates below the attribute ``rate_floor`` drawn at it, so that
        arrested stresses stay on the log axis); the bracket ``[critical_stress_low,
        critical_stress_high]`` as a shaded span (a patch) and its midpoint as a vertical
        line, when defined.
    """
    ax = new_axes(ax)
    a = bifurcation_ds.attrs
    floor = float(a.get("rate_floor", 1e-6))
    stress = bifurcation_ds["shear_stress"].values
    ax.errorbar(stress, np.maximum(bifurcation_ds["final_rate"].values, floor),
                yerr=bifurcation_ds["final_rate_sem"].values, fmt="o-", ms=4, color="C0",
                label="final rate")
    low = float(a.get("critical_stress_low", np.nan))
    high = float(a.get("critical_stress_high", np.nan))
    if np.isfinite(low) and np.isfinite(high) and high > low:
        ax.axvspan(low, high, color="C1", alpha=0.2, lw=0, label="critical-stress bracket")
        ax.axvline(0.5 * (low + high), color="C1", lw=0.8, ls="--",
                   label=rf"$\Sigma_c$ = {0.5 * (low + high):.3g}")
    ax.set_yscale("log")
    ax.set_xlabel(r"imposed shear stress $\Sigma$ [$\sigma_y$]")
    ax.set_ylabel(r"final shear rate $\dot\gamma$ [$1/\tau$]")
    ax.legend(fontsize="small")
    return ax
