"""Beyond the paper: the wide-gap Couette cell (:mod:`epmflow.protocols.couette_cell`) at the
paper's parameters, for the report's last section and docs/couette_cell.md.

The paper closes on experiments in Taylor-Couette cells; these runs are not in it. One size
(:class:`CellSize`) sets the gap, the inner radius, the inner-wall stresses of the
torque-controlled runs and the wall velocities of the rotation-rate-controlled ones;
:func:`make_cell_runs` makes (or reuses) them, :func:`cell_figures` draws the four figures
(velocity profiles against the bulk prediction, ``r_c`` against the torque, the transition's
width against ``xi``, the cell's flow curve) and returns report entries with numbers, not
verdicts against the paper (it has none to compare with).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["CellSize", "CELL_SIZES", "CellRuns", "make_cell_runs", "cell_figures",
           "CELL_FIGURES", "apparent_yield_stress"]


@dataclass(frozen=True)
class CellSize:
    """Gap ``gap`` (lattice.ly, boundary walls), length ``lx``, inner radius; the inner-wall
    stresses of the torque-controlled runs (``torques``, the first ``profiles`` of them in
    the velocity figure) and the wall velocities of the rate-controlled ones, each with its
    ``t_end`` and ``transient``."""

    name: str
    gap: int
    lx: int
    inner_radius: float
    torques: tuple[float, ...]
    velocities: tuple[float, ...]
    t_end: float
    transient: float
    rate_t_end: float
    rate_transient: float
    profiles: tuple[float, ...] = ()


CELL_SIZES = {
    "smoke": CellSize("smoke", 8, 16, 8.0, (0.2, 0.6), (0.05, 0.2), 30.0, 10.0, 40.0, 20.0),
    "quick": CellSize("quick", 16, 32, 16.0, (0.2, 0.25, 0.4, 0.7), (0.01, 0.03, 0.1, 0.3),
                      300.0, 100.0, 500.0, 250.0),
    "full": CellSize("full", 32, 64, 32.0, (0.16, 0.2, 0.25, 0.32, 0.4, 0.55, 0.7),
                     (0.01, 0.03, 0.1, 0.3, 1.0), 1500.0, 300.0, 2000.0, 800.0,
                     (0.2, 0.25, 0.4, 0.7)),
}
CELL_SIZES["docs"] = CELL_SIZES["full"]


@dataclass
class CellRuns:
    """``torque``: inner-wall stress -> run; ``rate``: wall velocity -> run."""

    size: CellSize
    torque: dict[float, xr.Dataset]
    rate: dict[float, xr.Dataset]


def _base(size: CellSize, drive: str, t_end: float, transient: float):
    from ..config import default_config

    return default_config("channel").replace(
        lattice={"lx": size.lx, "ly": size.gap},
        loading={"protocol": "couette_cell"},
        couette_cell={"inner_radius": size.inner_radius, "drive": drive},
        run={"t_end": t_end, "record_interval": 1.0, "progress": False},
        channel={"transient": transient})


def make_cell_runs(size: CellSize | str, folder: str | Path | None, client=None,
                   progress: bool = True) -> CellRuns:
    """Make (or, in ``folder``, reuse) the torque- and rate-controlled runs of ``size``."""
    from ..sweep import run_points

    size = CELL_SIZES[size] if isinstance(size, str) else size
    sub = (lambda name: None) if folder is None else (lambda name: Path(folder) / name)
    torque = run_points(_base(size, "wall_stress", size.t_end, size.transient),
                        [{"loading": {"wall_stress": s}} for s in size.torques], 1,
                        client=client, progress=progress, desc="couette cell (torque)",
                        folder=sub("cell-torque"))
    rate = run_points(_base(size, "wall_velocity", size.rate_t_end, size.rate_transient),
                      [{"loading": {"wall_velocity": v}} for v in size.velocities], 1,
                      client=client, progress=progress, desc="couette cell (rate)",
                      folder=sub("cell-rate"))
    return CellRuns(size, dict(zip(size.torques, torque, strict=True)),
                    dict(zip(size.velocities, rate, strict=True)))


CELL_FIGURES = {
    "cell_velocity": ("Couette cell: velocity profiles",
                      "Time-averaged velocity (over the inner wall's) against the radius under "
                      "torque control (points) "
                      "and the bulk flow curve applied to the local stress (lines); dotted: "
                      "the measured r_c."),
    "cell_rc": ("Couette cell: critical radius against the torque",
                "r_c from the velocity profiles (where v falls to 1 % of the inner wall's; "
                "batch-means errors) and the bulk curve's R_i sqrt(sigma_i / sigma_d)."),
    "cell_width": ("Couette cell: width of the transition against xi",
                   "Decay length of the shear rate beyond the bulk r_c against the "
                   "cooperativity length xi fitted to each run's fluidity profile."),
    "cell_flowcurve": ("Couette cell: torque against rotation rate",
                       "Rotation-rate control: the inner wall's mean stress against its "
                       "velocity, with the bulk curve at the apparent rate V / W."),
}


_NUMBER_META = {
    "wall_stress": ("sigma_y", "inner wall's shear stress (time mean)"),
    "torque": ("sigma_y a^2", "torque per unit height 2 pi R_i^2 sigma_i"),
    "wall_velocity": ("a/tau", "inner wall's velocity (time mean)"),
    "critical_radius": ("a", "radius where the velocity falls to 1 % of the wall's"),
    "critical_radius_err": ("a", "its batch-means standard error"),
    "critical_radius_bulk": ("a", "bulk curve's R_i sqrt(sigma_i / sigma_d), in the gap"),
    "critical_radius_bulk_err": ("a", "its error from the plateau's"),
    "transition_width": ("a", "decay length of the shear rate beyond the bulk r_c"),
    "transition_width_err": ("a", "its error from the fit"),
    "xi": ("a", "cooperativity length of the fluidity equation fitted to the run"),
    "xi_err": ("a", "its error from the fit"),
    "imposed": ("sigma_y", "imposed inner wall stress"),
    "fully_sheared": ("1", "whether the whole gap flows"),
    "flowing": ("1", "whether the material flows at all"),
}


def _cell_numbers(runs: CellRuns, flowcurve: xr.Dataset) -> xr.Dataset:
    from ..analysis.cooperativity import fit_channel_xi0
    from ..analysis.couette_cell import cell_summary

    rows = []
    for s, ds in runs.torque.items():
        row = cell_summary(ds, flowcurve)
        row["xi"], row["xi_err"] = np.nan, np.nan
        if row["flowing"]:
            try:
                fit, _ = fit_channel_xi0(ds, flowcurve)
                row["xi"], row["xi_err"] = fit.xi0, fit.xi0_err
            except ValueError:
                pass
        row["imposed"] = s
        rows.append(row)
    flags = ("fully_sheared", "flowing")
    keys = [k for k in rows[0] if k not in flags]
    data = {k: ("run", np.array([r[k] for r in rows], dtype=float)) for k in keys}
    for k in flags:
        data[k] = ("run", np.array([r[k] for r in rows], dtype=bool))
    for k, (units, what) in _NUMBER_META.items():
        data[k] = (*data[k], {"units": units, "long_name": what})
    return xr.Dataset(data, attrs={"kind": "couette_cell_summary",
                                   "inner_radius": runs.size.inner_radius,
                                   "gap": runs.size.gap})


def apparent_yield_stress(runs: CellRuns) -> str:
    """The rate-controlled runs' Herschel-Bulkley fit ``sigma_i = sigma_app (1 + (k V)^n)``
    in words: ``sigma_app`` is the yield stress a rheometer would report."""
    from ..analysis.flowcurve import fit_herschel_bulkley

    v = np.array([float(ds["wall_velocity_mean"]) for ds in runs.rate.values()])
    s = np.array([float(ds["wall_stress_mean"]) for ds in runs.rate.values()])
    if v.size < 4:
        return "apparent yield stress: too few rates for a fit"
    try:
        fit = fit_herschel_bulkley(v, s)
    except Exception as err:  # (a failed fit is a line of the report, not a failed report)
        return f"apparent yield stress: no fit ({type(err).__name__})"
    return (f"apparent yield stress (Herschel-Bulkley fit of sigma_i against V): "
            f"{fit.sigma_d:.4g} ± {fit.sigma_d_err:.2g}, n = {fit.n:.3g} ± {fit.n_err:.2g}")


def cell_figures(runs: CellRuns, flowcurve: xr.Dataset, directory: str | Path,
                 prefix: str = "") -> tuple[list[dict], xr.Dataset]:
    """Draw :data:`CELL_FIGURES` into ``directory`` (PNG and PDF, ``prefix + key``); returns
    the report entries (``key``, ``title``, ``caption``, ``png``, ``pdf``, ``data``,
    ``numbers``: lines of text) and the torque runs' numbers (dim ``run``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..analysis.cooperativity import bulk_plateau
    from ..io import atomic_path
    from ..plotting.couette_cell import (
        plot_cell_flow_curve,
        plot_cell_velocity,
        plot_critical_radius,
        plot_transition_width,
    )

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    numbers = _cell_numbers(runs, flowcurve)
    sigma_d = bulk_plateau(flowcurve)
    shown = [runs.torque[s] for s in (runs.size.profiles or runs.size.torques)]
    draw = {
        "cell_velocity": lambda ax: plot_cell_velocity(shown, ax=ax, flowcurve=flowcurve,
                                                       normalise=True),
        "cell_rc": lambda ax: plot_critical_radius(list(runs.torque.values()), flowcurve,
                                                   ax=ax),
        "cell_width": lambda ax: plot_transition_width(
            list(zip(numbers.transition_width.values, numbers.transition_width_err.values,
                     strict=True)),
            list(zip(numbers.xi.values, numbers.xi_err.values, strict=True)), ax=ax,
            labels=[f"{s:g}" for s in numbers.imposed.values]),
        "cell_flowcurve": lambda ax: plot_cell_flow_curve(list(runs.rate.values()), ax=ax,
                                                          flowcurve=flowcurve),
    }
    lines = {
        "cell_velocity": [f"sigma_d = {sigma_d:.4g} (bulk plateau); inner radius "
                          f"{runs.size.inner_radius:g}, gap {runs.size.gap}"],
        "cell_rc": [f"sigma_i = {s:g}: r_c = {rc:.1f} ± {e:.1f} (bulk {rb:.1f})"
                    + (" (fully sheared)" if full else "")
                    + ("" if flowing else " (at rest: no block yielded)")
                    for s, rc, e, rb, full, flowing in zip(
                        numbers.imposed.values, numbers.critical_radius.values,
                        numbers.critical_radius_err.values,
                        numbers.critical_radius_bulk.values, numbers.fully_sheared.values,
                        numbers.flowing.values, strict=True)],
        "cell_width": [f"sigma_i = {s:g}: width {w:.2f} ± {we:.2f}, xi {x:.2f} ± {xe:.2f}"
                       for s, w, we, x, xe in zip(
                           numbers.imposed.values, numbers.transition_width.values,
                           numbers.transition_width_err.values, numbers.xi.values,
                           numbers.xi_err.values, strict=True)],
        "cell_flowcurve": [f"V = {v:g}: sigma_i = {float(ds['wall_stress_mean']):.4g}, "
                           f"wall velocity {float(ds['wall_velocity_mean']):.4g}"
                           for v, ds in runs.rate.items()] + [apparent_yield_stress(runs)],
    }
    entries = []
    for key, (title, caption) in CELL_FIGURES.items():
        fig, ax = plt.subplots(figsize=(6.0, 4.2), constrained_layout=True)
        draw[key](ax)
        ax.set_title(title, fontsize="medium")
        png, pdf = directory / f"{prefix}{key}.png", directory / f"{prefix}{key}.pdf"
        for path, kw in ((png, {"dpi": 110}), (pdf, {})):
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format=path.suffix[1:], **kw)
        plt.close(fig)
        entries.append({"key": key, "title": title, "caption": caption, "png": png,
                        "pdf": pdf, "data": [], "numbers": lines[key]})
    return entries, numbers
