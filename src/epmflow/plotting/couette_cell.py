"""Couette-cell plots (:mod:`epmflow.protocols.couette_cell`,
:mod:`epmflow.analysis.couette_cell`). Each takes a cell run Dataset (or a list of them) and
an optional Axes, and returns the Axes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from .base import new_axes, register_plot

__all__ = ["plot_cell_velocity", "plot_critical_radius", "plot_cell_flow_curve",
           "plot_transition_width"]


def _many(ds) -> list[xr.Dataset]:
    return list(ds) if isinstance(ds, Sequence) else [ds]


def plot_cell_velocity(ds, ax=None, flowcurve=None, normalise: bool = False):
    """Time-averaged velocity against the radius, with the bulk prediction (lines) when
    ``flowcurve`` (a flow-curve Dataset) is given and the measured ``r_c`` (ticks);
    ``normalise``: divide by the inner wall's velocity."""
    from ..analysis.couette_cell import bulk_prediction, critical_radius

    ax = new_axes(ax)
    for i, d in enumerate(_many(ds)):
        r = d["radius"].values
        v = d["velocity_mean"].values
        scale = float(v[0]) if normalise and v[0] > 0 else 1.0
        label = rf"$\sigma_i$={float(d['wall_stress_mean']):.3g}"
        ax.plot(r, v / scale, "o", ms=3, color=f"C{i}", label=label)
        if flowcurve is not None:
            pred = bulk_prediction(d, flowcurve)
            ax.plot(r, pred["velocity_bulk"].values / scale, "-", lw=1, color=f"C{i}")
        rc = critical_radius(d)
        if not rc.fully_sheared:
            ax.axvline(rc.radius, color=f"C{i}", ls=":", lw=0.8)
    ax.set_xlabel("r [a]")
    ax.set_ylabel(r"$v / v_i$" if normalise else r"$v$ [a/$\tau$]")
    ax.legend(fontsize="small")
    return ax


def plot_critical_radius(ds, flowcurve, ax=None):
    """``r_c`` of torque-controlled runs against the inner wall's stress, with the bulk
    curve's ``R_i sqrt(sigma_i / sigma_d)`` (line)."""
    from ..analysis.cooperativity import bulk_plateau
    from ..analysis.couette_cell import bulk_critical_radius, critical_radius

    ax = new_axes(ax)
    runs = _many(ds)
    s = np.array([float(d["wall_stress_mean"]) for d in runs])
    rcs = [critical_radius(d) for d in runs]
    flowing = np.array([c.flowing for c in rcs])
    ax.errorbar(s[flowing], [c.radius for c in rcs if c.flowing],
                yerr=[c.error for c in rcs if c.flowing], fmt="o", ms=4,
                label="runs (velocity to 1 % of the wall's)")
    if not flowing.all():
        ax.plot(s[~flowing], [c.radius for c in rcs if not c.flowing], "x", color="C3",
                label="at rest (no block yielded)")
    bulk = [bulk_critical_radius(d, flowcurve)[0] for d in runs]
    ax.plot(s, bulk, "s", mfc="none", color="k", label="bulk curve at the runs")
    d0 = runs[0]
    r_in = float(d0.attrs["inner_radius"])
    r_out = r_in + float(d0.attrs["channel_width"])
    sigma_d = bulk_plateau(flowcurve)
    grid = np.linspace(sigma_d, max(s.max(), sigma_d) * 1.05, 200)
    ax.plot(grid, np.clip(r_in * np.sqrt(grid / sigma_d), r_in, r_out), "-", color="k", lw=1,
            label=r"$R_i\sqrt{\sigma_i/\sigma_d}$")
    ax.axhline(r_out, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel(r"inner wall stress $\sigma_i$ [$\sigma_y$]")
    ax.set_ylabel(r"$r_c$ [a]")
    ax.legend(fontsize="small")
    return ax


def plot_cell_flow_curve(ds, ax=None, flowcurve=None):
    """Rotation-rate-controlled runs: the inner wall's stress against its velocity (the
    rheometer's flow curve) with errors; ``flowcurve``: the bulk stress at the apparent
    shear rate ``V / W`` for comparison."""
    from ..analysis.flowcurve import batch_sem

    ax = new_axes(ax)
    runs = _many(ds)
    v = np.array([float(d["wall_velocity_mean"]) for d in runs])
    stats = []
    for d in runs:
        t = d["time"].values
        stats.append(batch_sem(d["wall_stress"].values[t > d.attrs["profile_start_time"]]))
    s = np.array([m for m, _ in stats])
    err = np.array([e for _, e in stats])
    ax.errorbar(v, s, yerr=err, fmt="o", ms=4, label="cell: inner wall stress")
    if v.size >= 4:
        from ..analysis.flowcurve import fit_herschel_bulkley

        try:
            fit = fit_herschel_bulkley(v, s)
        except Exception:  # (no line without a fit)
            fit = None
        if fit is not None:
            grid = np.geomspace(0.5 * v.min(), 2 * v.max(), 100)
            ax.plot(grid, fit(grid), ":", color="C0", lw=1,
                    label=rf"HB fit: apparent $\sigma_y$ = {fit.sigma_d:.3g}")
    if flowcurve is not None:
        width = float(runs[0].attrs["channel_width"])
        ax.plot(flowcurve["shear_rate"].values * width, flowcurve["stress"].values, "-",
                color="k", lw=1, label=r"bulk curve at $\dot\gamma = V/W$")
        ax.set_xlim(0.5 * v.min(), 2 * v.max())
    ax.set_xscale("log")
    ax.set_xlabel(r"inner wall velocity $V$ [a/$\tau$]")
    ax.set_ylabel(r"$\sigma_i$ [$\sigma_y$]")
    ax.legend(fontsize="small")
    return ax


def plot_transition_width(widths, xis, ax=None, labels=None):
    """Measured transition widths (``(value, error)`` pairs) against the fitted ``xi``
    (``(value, error)`` pairs), with the line ``width = xi``."""
    ax = new_axes(ax)
    w = np.array([a for a, _ in widths])
    we = np.array([b for _, b in widths])
    x = np.array([a for a, _ in xis])
    xe = np.array([b for _, b in xis])
    ax.errorbar(x, w, xerr=xe, yerr=we, fmt="o", ms=4)
    for i, lab in enumerate(labels or []):
        ax.annotate(lab, (x[i], w[i]), fontsize="x-small", xytext=(3, 3),
                    textcoords="offset points")
    finite = np.isfinite(np.concatenate([w, x]))
    top = float(np.nanmax(np.concatenate([w, x])[finite])) * 1.2 if finite.any() else 1.0
    ax.plot([0, top], [0, top], "--", color="0.5", lw=0.8, label="width = xi")
    ax.set_xlabel(r"$\xi$ of the fluidity equation [a]")
    ax.set_ylabel("decay length of the shear rate [a]")
    ax.legend(fontsize="small")
    return ax


register_plot("run", lambda ds, ax=None: plot_cell_velocity(ds, ax=ax), protocol="couette_cell")
