r"""Steady-state flow curves in simple shear and the Herschel-Bulkley fit.

Protocol (imposed shear rate, paper section "Fitting of model parameters"): for each rate
``gamma_dot`` and seed, start stressless and shear to ``strain_total`` (or for ``min_duration``,
200 tau, whichever is longer: at high rates a few strain units are only a few stress
correlation times, about tau, and the error bars would be meaningless); discard the start-up up
to ``strain_transient``; the stress of the point is the time mean of the macroscopic shear
stress over the rest.

Steady-state criterion: (1) the strain criterion above, and (2) a stationarity check on the
kept window: the means of its first and second halves must agree within
``4 sqrt(sem_1^2 + sem_2^2)`` (each half's standard error from 10 batch means; with so few
batches the ratio has heavy tails, hence 4 rather than 3). A point that fails (2) is kept but
flagged (``steady = 0``) and a warning names it.

Standard errors: the kept series is split into ``n_batches`` (10) consecutive batches; the
batch means are treated as independent (each batch spans ``(strain_total -
strain_transient)/10`` of strain, much longer than the stress correlation strain, about 0.1
here). Seeds are independent: the point's mean is the mean over seeds and its standard error
``sqrt(sum sem_i^2) / n_seeds``.

Herschel-Bulkley fit: ``sigma = sigma_d [1 + (tau_HB gamma_dot)^n]`` by
``scipy.optimize.least_squares`` on *relative* residuals ``(model - sigma)/sigma`` (every decade
of rate weighs the same), parameters ``(sigma_d, ln tau_HB, n)`` with bounds ``sigma_d > 0``,
``0.05 <= n <= 2``; parameter standard errors from the Jacobian, ``cov = s^2 (J^T J)^{-1}``
with ``s^2 = sum r^2 / (N - 3)``. Over four decades the model follows this form only
approximately, so the fitted ``n`` depends on the window of rates: the window is always
returned with the fit.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.optimize import least_squares

from ..config import Config, default_config

__all__ = [
    "herschel_bulkley",
    "HerschelBulkleyFit",
    "fit_herschel_bulkley",
    "batch_sem",
    "steady_state_stats",
    "flow_curve_configs",
    "flow_curve_dataset",
    "run_flow_curve",
]

N_BATCHES = 10
STATIONARITY_Z = 4.0


def herschel_bulkley(rate, sigma_d: float, tau_hb: float, n: float):
    """``sigma_d [1 + (tau_hb rate)^n]``."""
    rate = np.asarray(rate, dtype=float)
    return sigma_d * (1.0 + (tau_hb * rate) ** n)


@dataclass(frozen=True)
class HerschelBulkleyFit:
    """A Herschel-Bulkley fit with its standard errors and the window of rates used."""

    sigma_d: float
    tau_hb: float
    n: float
    sigma_d_err: float
    tau_hb_err: float
    n_err: float
    rate_min: float
    rate_max: float
    n_points: int
    rms_relative_residual: float

    def __call__(self, rate):
        return herschel_bulkley(rate, self.sigma_d, self.tau_hb, self.n)

    def attrs(self) -> dict:
        """As Dataset attributes (``hb_sigma_d``, ``hb_sigma_d_err``, ...)."""
        return {
            "hb_sigma_d": self.sigma_d, "hb_sigma_d_err": self.sigma_d_err,
            "hb_tau_hb": self.tau_hb, "hb_tau_hb_err": self.tau_hb_err,
            "hb_n": self.n, "hb_n_err": self.n_err,
            "hb_rate_min": self.rate_min, "hb_rate_max": self.rate_max,
            "hb_n_points": self.n_points,
            "hb_rms_relative_residual": self.rms_relative_residual,
            "hb_form": "stress = sigma_d * (1 + (tau_hb * shear_rate)**n); relative residuals",
        }

    def summary(self) -> str:
        return (f"sigma_d = {self.sigma_d:.4f} +- {self.sigma_d_err:.4f}, "
                f"tau_HB = {self.tau_hb:.4g} +- {self.tau_hb_err:.2g}, "
                f"n = {self.n:.3f} +- {self.n_err:.3f} "
                f"(rates {self.rate_min:g} to {self.rate_max:g}, {self.n_points} points, "
                f"rms relative residual {self.rms_relative_residual:.3g})")


def fit_herschel_bulkley(rate, stress, rate_min: float | None = None,
                         rate_max: float | None = None) -> HerschelBulkleyFit:
    """Fit ``sigma = sigma_d (1 + (tau_HB rate)^n)`` to a flow curve (see module docstring).

    Parameters
    ----------
    rate, stress : array_like, shape (N,)
        Shear rates (> 0) and mean steady shear stresses (> 0).
    rate_min, rate_max
        Optional window of rates (inclusive) used in the fit.
    """
    rate = np.asarray(rate, dtype=float)
    stress = np.asarray(stress, dtype=float)
    keep = np.isfinite(rate) & np.isfinite(stress) & (rate > 0) & (stress > 0)
    if rate_min is not None:
        keep &= rate >= rate_min * (1 - 1e-12)
    if rate_max is not None:
        keep &= rate <= rate_max * (1 + 1e-12)
    r, s = rate[keep], stress[keep]
    if r.size < 4:
        raise ValueError("a Herschel-Bulkley fit needs at least 4 points in the window")

    def resid(theta):
        sd, ln_tau, n = theta
        return (sd * (1.0 + np.exp(n * (ln_tau + np.log(r)))) - s) / s

    s_min = float(s.min())
    best = None
    # a few starts: the relative-residual landscape has a shallow valley along (tau, n)
    for n0 in (0.3, 0.5, 0.8):
        sd0 = 0.9 * s_min
        excess = np.clip(s / sd0 - 1.0, 1e-6, None)
        ln_tau0 = float(np.median(np.log(excess) / n0 - np.log(r)))
        sol = least_squares(resid, x0=[sd0, ln_tau0, n0],
                            bounds=([1e-12, -50.0, 0.05], [float(s.max()), 50.0, 2.0]),
                            x_scale=[s_min, 1.0, 0.1], method="trf", xtol=1e-14, ftol=1e-14,
                            gtol=1e-14, max_nfev=10000)
        if best is None or sol.cost < best.cost:
            best = sol
    jac = best.jac
    dof = max(1, r.size - 3)
    s2 = 2.0 * best.cost / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        err = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        err = np.full(3, np.nan)
    sd, ln_tau, n = best.x
    tau = math.exp(ln_tau)
    return HerschelBulkleyFit(
        sigma_d=float(sd), tau_hb=tau, n=float(n), sigma_d_err=float(err[0]),
        tau_hb_err=float(tau * err[1]), n_err=float(err[2]), rate_min=float(r.min()),
        rate_max=float(r.max()), n_points=int(r.size),
        rms_relative_residual=float(np.sqrt(np.mean(best.fun**2))))


def batch_sem(values, n_batches: int = N_BATCHES) -> tuple[float, float]:
    """Mean and batch-means standard error of a correlated series."""
    x = np.asarray(values, dtype=float)
    nb = min(n_batches, x.size)
    if nb < 2:
        return float(x.mean()), float("nan")
    usable = x[: (x.size // nb) * nb].reshape(nb, -1).mean(axis=1)
    return float(x.mean()), float(usable.std(ddof=1) / math.sqrt(nb))


def steady_state_stats(ds: xr.Dataset, strain_transient: float) -> dict:
    """Steady-state mean stress etc. of one run (see module docstring for the criterion).

    Returns a dict with ``stress``, ``stress_sem``, ``plastic_fraction``,
    ``plastic_fraction_sem``, ``steady`` (bool), ``stationarity_z`` and ``samples``.
    """
    keep = ds["strain"].values - _sample_strain(ds) >= strain_transient - 1e-12
    stress = ds["mean_stress_xy"].values[keep]
    frac = ds["plastic_fraction"].values[keep]
    if stress.size < 2 * N_BATCHES:
        raise ValueError(f"only {stress.size} samples after the transient; record more")
    m, sem = batch_sem(stress)
    fm, fsem = batch_sem(frac)
    half = stress.size // 2
    m1, s1 = batch_sem(stress[:half])
    m2, s2 = batch_sem(stress[half:])
    z = abs(m1 - m2) / math.sqrt(s1**2 + s2**2) if s1 > 0 or s2 > 0 else 0.0
    return {"stress": m, "stress_sem": sem, "plastic_fraction": fm,
            "plastic_fraction_sem": fsem, "steady": bool(z <= STATIONARITY_Z), "stationarity_z": z,
            "samples": int(stress.size)}


def _sample_strain(ds: xr.Dataset) -> np.ndarray:
    """Strain covered by each sample (a sample is kept when it starts after the transient)."""
    strain = ds["strain"].values
    start = np.concatenate([[0.0], strain[:-1]])
    return strain - start


def flow_curve_configs(config: Config, rates: Sequence[float], seeds: int) -> list[Config]:
    """One imposed-rate configuration per (rate, seed), rate-major order."""
    fc = config.flowcurve
    out = []
    for rate in rates:
        t_end = max(fc.strain_total / rate, fc.min_duration)
        interval = t_end / fc.samples
        interval = max(config.run.dt, round(interval / config.run.dt) * config.run.dt)
        for k in range(seeds):
            out.append(config.replace(
                loading={"protocol": "shear_rate", "shear_rate": float(rate)},
                run={"t_end": t_end, "record_interval": interval, "snapshots": False,
                     "progress": False, "seed": config.run.seed + k,
                     "checkpoint_interval": None}))
    return out


def _run_point(cfg: Config) -> dict:
    from ..api import simulate

    return _point_stats(simulate(cfg, progress=False), cfg.flowcurve.strain_transient)


def _point_stats(ds: xr.Dataset, strain_transient: float) -> dict:
    from ..io import dataset_config

    out = steady_state_stats(ds, strain_transient)
    out["rate"] = dataset_config(ds.attrs).loading.shear_rate
    out["seed"] = int(ds.attrs["seed"])
    out["wall_seconds"] = float(ds.attrs["wall_seconds"])
    return out


def flow_curve_dataset(config: Config, rates: Sequence[float], seeds: int,
                       points: list[dict]) -> xr.Dataset:
    """Assemble per-run results (from :func:`run_flow_curve`) into the flow-curve Dataset."""
    from ..io import standard_attrs

    rates = np.asarray(rates, dtype=float)
    nr = rates.size
    grid = {k: np.full((nr, seeds), np.nan) for k in
            ("stress", "stress_sem", "plastic_fraction", "plastic_fraction_sem",
             "stationarity_z", "wall_seconds")}
    steady = np.zeros((nr, seeds), dtype=np.int8)
    for i, pt in enumerate(points):
        ir, ks = divmod(i, seeds)
        for k in grid:
            grid[k][ir, ks] = pt[k]
        steady[ir, ks] = pt["steady"]
    mean = grid["stress"].mean(axis=1)
    sem = np.sqrt(np.sum(grid["stress_sem"] ** 2, axis=1)) / seeds
    fmean = grid["plastic_fraction"].mean(axis=1)
    fsem = np.sqrt(np.sum(grid["plastic_fraction_sem"] ** 2, axis=1)) / seeds
    coords = {
        "shear_rate": xr.DataArray(rates, dims="shear_rate",
                                   attrs={"units": "1/tau", "long_name": "imposed shear rate"}),
        "seed": xr.DataArray(config.run.seed + np.arange(seeds), dims="seed",
                             attrs={"units": "1", "long_name": "seed of the run"}),
    }
    fc = config.flowcurve
    ds = xr.Dataset(
        {
            "stress": ("shear_rate", mean, {"units": "sigma_y",
                                            "long_name": "mean steady shear stress"}),
            "stress_sem": ("shear_rate", sem, {"units": "sigma_y",
                                               "long_name": "standard error of the mean "
                                                            "steady shear stress"}),
            "plastic_fraction": ("shear_rate", fmean,
                                 {"units": "1", "long_name": "mean steady plastic fraction"}),
            "plastic_fraction_sem": ("shear_rate", fsem,
                                     {"units": "1", "long_name": "standard error of the "
                                                                "plastic fraction"}),
            "stress_per_seed": (("shear_rate", "seed"), grid["stress"],
                                {"units": "sigma_y", "long_name": "steady shear stress of "
                                                                  "each run"}),
            "stress_sem_per_seed": (("shear_rate", "seed"), grid["stress_sem"],
                                    {"units": "sigma_y", "long_name": "batch-means standard "
                                                                      "error of each run"}),
            "steady": (("shear_rate", "seed"), steady,
                       {"units": "1", "long_name": "1 if the run passed the stationarity "
                                                   "check"}),
            "stationarity_z": (("shear_rate", "seed"), grid["stationarity_z"],
                               {"units": "1", "long_name": "|mean(first half) - "
                                                          "mean(second half)| / its error"}),
            "wall_seconds": (("shear_rate", "seed"), grid["wall_seconds"],
                             {"units": "s", "long_name": "wall-clock time of each run"}),
        },
        coords=coords,
    )
    attrs = standard_attrs(config, "flowcurve", strain_total=fc.strain_total,
                           strain_transient=fc.strain_transient, n_batches=N_BATCHES,
                           steady_state_criterion="strain >= strain_transient and the two "
                           f"halves of the kept window agree within {STATIONARITY_Z:g} "
                           "standard errors")
    try:
        fit = fit_herschel_bulkley(rates, mean, fc.fit_rate_min, fc.fit_rate_max)
        attrs.update(fit.attrs())
    except ValueError as err:
        attrs["hb_error"] = str(err)
    ds.attrs.update(attrs)
    bad_idx = zip(*np.nonzero(steady == 0), strict=True)
    bad = [(float(rates[i]), int(config.run.seed + k)) for i, k in bad_idx]
    if bad:
        warnings.warn(f"flow curve: runs not stationary after the transient (rate, seed): {bad}",
                      stacklevel=2)
    return ds


def run_flow_curve(config: Config | None = None, rates: Sequence[float] | None = None,
                   seeds: int | None = None, client=None, progress: bool = True,
                   folder=None, ensemble: bool = True) -> xr.Dataset:
    """Run the flow-curve protocol and return its Dataset (dim ``shear_rate``).

    Parameters
    ----------
    config
        Base configuration (lattice, material, dt, seed, ``[flowcurve]``).
    rates, seeds
        Override ``config.flowcurve.rates`` and ``config.flowcurve.seeds``.
    client
        A ``dask.distributed.Client`` to run the points in parallel (see :mod:`epmflow.sweep`);
        ``None`` runs them one after the other in this process.
    folder
        Keep each run's file (and checkpoint) there, through the sweep machinery: calling
        again with the same folder reuses the finished runs and resumes the others.
    ensemble
        Run the seeds of each rate as one ensemble (:mod:`epmflow.ensemble`: one batched
        FFT and one compiled pass per step for all of them) where the configuration allows
        it (CPU, periodic lattice, no convection, uniform material) and the runs are here
        (no ``client``; with a ``folder``, the runs that start afresh, each with its own
        file and checkpoint); ``False``: one run after the other. Each seed's run
        is its single run, bit for bit (its dense steps batched, its thinned and sparse
        steps on its own): the same Dataset either way.
    """
    import functools

    from ..sweep import run_points

    config = config or default_config()
    rates = list(config.flowcurve.rates if rates is None else rates)
    seeds = int(config.flowcurve.seeds if seeds is None else seeds)
    configs = flow_curve_configs(config, rates, 1)
    fields = {"loading": ("protocol", "shear_rate"), "run": ("t_end", "record_interval")}
    points = [{t: {f: getattr(getattr(c, t), f) for f in names} for t, names in fields.items()}
              for c in configs]
    base = configs[0].replace(run={"seed": config.run.seed})
    reduce = functools.partial(_point_stats, strain_transient=config.flowcurve.strain_transient)
    stats = run_points(base, points, seeds, client=client, progress=progress,
                       desc="flow curve", folder=folder, reduce=reduce,
                       ensemble=ensemble)
    return flow_curve_dataset(config, rates, seeds, stats)
