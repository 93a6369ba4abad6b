r"""Transient protocols: start-up shear, relaxation after cessation, and creep.

All functions take run Datasets (dim ``time``; attributes ``dt`` and ``sample_steps``); see
:mod:`epmflow.analysis.oscillatory` for the sampling convention. A sample is an interval mean
over its ``L = sample_steps`` steps; where a time is attached to an interval mean (the stress
after cessation, the creep rate) it is the centroid of its step times,
``t_e - (L - 1) dt / 2``. The ``strain`` series is the strain at the end of each sample.

Start-up (``protocol = "startup"``; ``shear_rate``, ``waiting_time`` t_w). The samples with
``time <= t_w`` are the rest; the others give the stress against the strain since the start of
shearing (the ``strain`` series minus its value at the end of the rest, which is 0). The peak
is the largest value, before the steady window, of ``mean_stress_xy`` smoothed by a running
mean whose width adapts to the local noise (:func:`startup_overshoot`: a sharp deterministic
peak keeps its samples, a noisy plateau is averaged over ``smooth_strain``); the steady stress
the mean over the samples with strain ``>= steady_strain`` with its batch-means error
(:func:`~epmflow.analysis.flowcurve.batch_sem`); the overshoot ``peak / steady - 1``, with an
error that includes the overshoot the estimator finds in the steady window (a flow without
one).

Relaxation (``protocol = "relaxation"``; ``shear_rate``, ``cessation_time`` t_c). Samples that
end at or before t_c are the pre-shear, those that start at or after it the relaxation (a
sample that straddles t_c, if any, belongs to neither). The stress before is the mean of the
last ``pre_window`` fraction of the pre-shear samples, the residual stress that of the last
``residual_window`` fraction of the relaxation samples (batch-means errors from at least
``2 * N_BATCHES`` samples, NaN otherwise). The half time is where the stress first falls below
``(before + residual) / 2``, interpolated linearly between samples (from ``(0, before)`` when
the first sample is already below). The stretched exponential

.. math::

    \sigma(t) = \sigma_\mathrm{res} + (\sigma_0 - \sigma_\mathrm{res})
    \exp\left[-(t / \tau_r)^\beta\right]

is fitted to the relaxation curve by ``scipy.optimize.curve_fit`` with
``(sigma_0, sigma_res, ln tau_r, beta)`` free (``0.05 <= beta <= 5``); errors from the
covariance scaled by the residual variance.

Creep (``protocol = "shear_stress"``; ``shear_stress``). The final rate is the mean of
``shear_rate`` over the last ``final_window`` fraction of the samples with its batch-means
error; a run flows when that rate exceeds ``rate_floor`` and three standard errors (the floor
alone when the error is NaN). The fluidisation time of a flowing run is the first upward
crossing of half the final rate by the rate smoothed with a centred moving average of
``smooth`` samples, interpolated linearly; a run whose smoothed rate is never below half its
final rate gets the first sample's time (an upper bound).

Seeds. Summaries group runs by one attribute; means over seeds and standard errors
``std(ddof=1) / sqrt(n)`` over seeds (NaN for one seed), except the bifurcation's final rate,
combined like the flow curve: ``sqrt(sum sem_i^2) / n`` (the spread over seeds when a per-run
error is NaN).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import xarray as xr
from scipy.ndimage import median_filter
from scipy.optimize import OptimizeWarning, curve_fit

from .flowcurve import N_BATCHES, batch_sem
from .oscillatory import _group_by_attrs, _sample_bounds, _sampling, _seed_mean_sem, _var

__all__ = [
    "startup_curve",
    "startup_overshoot",
    "overshoot_summary",
    "relaxation_curve",
    "relaxation_analysis",
    "stretched_exponential",
    "residual_summary",
    "creep_analysis",
    "viscosity_bifurcation",
]

NAN = float("nan")
MIN_SEM_SAMPLES = 2 * N_BATCHES
ICI_GAMMA = 2.0  # half-width, in noise units, of the intervals of the adaptive smoothing


def _attr(ds: xr.Dataset, name: str) -> float:
    try:
        return float(ds.attrs[name])
    except KeyError:
        raise ValueError(f"run Dataset lacks the attribute {name!r} (protocol "
                         f"{ds.attrs.get('protocol', '?')!r})") from None


def _centroid(ds: xr.Dataset) -> np.ndarray:
    """Centroid of the step times of each sample, shape (N,)."""
    dt, steps = _sampling(ds)
    _, t_end = _sample_bounds(ds)
    return t_end - 0.5 * (steps - 1) * dt


def _tail(values: np.ndarray, fraction: float) -> np.ndarray:
    if not 0 < fraction <= 1:
        raise ValueError(f"window fraction must be in (0, 1], got {fraction!r}")
    k = max(1, int(round(fraction * values.size)))
    return values[values.size - k:]


def _mean_sem(values: np.ndarray) -> tuple[float, float]:
    """Mean and batch-means error (NaN error below ``MIN_SEM_SAMPLES`` samples)."""
    if values.size == 0:
        return NAN, NAN
    if values.size < MIN_SEM_SAMPLES:
        return float(values.mean()), NAN
    return batch_sem(values)


def _results(items, marker: str, fn: Callable[..., xr.Dataset], **kw) -> list[xr.Dataset]:
    """Analyse the run Datasets among ``items``; results (with ``marker``) pass through."""
    return [it if marker in it.data_vars else fn(it, **kw) for it in items]


def _summary(results: list[xr.Dataset], by: str, names: dict[str, tuple[str, str]],
             kind: str, by_attrs: dict) -> xr.Dataset:
    """Means and seed errors of the 0-d variables ``names`` (name -> (units, long_name))."""
    groups = _group_by_attrs(results, (by,))
    x = np.array([key[0] for key, _ in groups])
    data = {}
    for name, (units, long_name) in names.items():
        stats = np.array([_seed_mean_sem([float(m[name]) for m in members])
                          for _, members in groups])
        data[name] = _var(stats[:, 0], units, f"{long_name} (mean over seeds)", by)
        data[f"{name}_sem"] = _var(stats[:, 1], units, f"standard error of the {long_name} "
                                                       "over seeds", by)
    data["n_seeds"] = _var(np.array([len(m) for _, m in groups]), "1", "runs (seeds) averaged",
                           by)
    return xr.Dataset(data, coords={by: (by, x, by_attrs)},
                      attrs={"kind": kind, "seed_error_rule": "std(ddof=1) / sqrt(n_seeds) "
                                                              "over seeds"})


# ----------------------------------------------------------------------------- start-up


def _rest(ds: xr.Dataset) -> np.ndarray:
    """True for the samples of the rest period (``time <= waiting_time``), shape (N,)."""
    t_w = float(ds.attrs.get("waiting_time", 0.0))
    dt, _ = _sampling(ds)
    return ds["time"].values <= t_w + 1e-6 * dt


def startup_curve(ds: xr.Dataset) -> xr.DataArray:
    """Shear stress against the strain since the start of shearing of a start-up run.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "startup"``); reads ``mean_stress_xy``, ``strain``,
        ``time`` and the attributes ``waiting_time`` (0 when absent), ``dt``.

    Returns
    -------
    xarray.DataArray, shape (M,)
        The samples after the rest, dim ``time`` (kept as a coordinate), with the coordinate
        ``strain_since_start`` (``strain`` minus its value at the end of the rest).
    """
    rest = _rest(ds)
    strain = np.asarray(ds["strain"].values, dtype=float)
    strain0 = float(strain[rest][-1]) if rest.any() else 0.0
    shear = ds.isel(time=np.flatnonzero(~rest))
    return xr.DataArray(
        np.asarray(shear["mean_stress_xy"].values, dtype=float), dims="time",
        coords={"time": shear["time"].variable,
                "strain_since_start": ("time", strain[~rest] - strain0,
                                       {"units": "1", "long_name": "shear strain since the "
                                                                   "start of shearing"})},
        name="stress", attrs={"units": "sigma_y", "long_name": "macroscopic shear stress"})


def _local_noise(s: np.ndarray, width: int) -> np.ndarray:
    """Sample-to-sample noise of ``s`` near each sample, shape (N,).

    ``1.4826 median|d2| / sqrt(6)`` over a centred window of ``2 width + 1`` samples, ``d2`` the
    second differences (a robust noise estimate that a smooth trend, a linear ramp included,
    does not enter; 0 on a deterministic elastic branch)."""
    if s.size < 3:
        return np.zeros(s.size)
    d2 = np.abs(np.diff(s, 2))
    d2 = np.concatenate([[d2[0]], d2, [d2[-1]]])
    med = median_filter(d2, size=max(5, 2 * int(width) + 1), mode="nearest")
    return 1.4826 * med / math.sqrt(6.0)


def _adaptive_smooth(s: np.ndarray, noise: np.ndarray, max_half: int,
                     gamma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Running means whose width adapts to the noise (intersection of confidence intervals).

    At each sample the centred means over ``2h + 1`` samples (narrower at the ends),
    ``h = 0 ... max_half``, with intervals ``mean +- gamma noise / sqrt(n)``; the width kept
    is the largest for which every interval up to it has a common point (Katkovnik's ICI
    rule): a flat noisy stretch gets the widest mean, a sharp peak or a corner the narrow
    ones. ``gamma``: default :data:`ICI_GAMMA`. Returns the smoothed values and the number of
    samples averaged, shapes (N,)."""
    gamma = ICI_GAMMA if gamma is None else float(gamma)
    n = s.size
    c = np.concatenate([[0.0], np.cumsum(s)])
    i = np.arange(n)
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    out, count = s.copy(), np.ones(n)
    alive = np.ones(n, dtype=bool)
    for h in range(max_half + 1):
        a, b = np.clip(i - h, 0, n), np.clip(i + h + 1, 0, n)
        k = (b - a).astype(float)
        m = (c[b] - c[a]) / k
        half = gamma * noise / np.sqrt(k)
        lo, hi = np.maximum(lo, m - half), np.minimum(hi, m + half)
        alive &= lo <= hi + 1e-12 * np.abs(m)
        out = np.where(alive, m, out)
        count = np.where(alive, k, count)
        if not alive.any():
            break
    return out, count


def startup_overshoot(ds: xr.Dataset, steady_strain: float = 2.0,
                      smooth_strain: float = 0.05) -> xr.Dataset:
    """Stress overshoot of a start-up run, its peak measured without bias.

    The largest raw sample of a fluctuating curve is biased upward by the noise (it reports an
    "overshoot" for a run that continues a steady flow), and a running mean of fixed width
    removes that bias but also cuts a sharp peak (from rest at a low rate the stress rises
    elastically to the yield threshold and drops within a few samples: a mean over 0.05 of
    strain reports 0.160 for a peak of 0.170). So the curve is smoothed with a width that
    adapts to the noise (:func:`_adaptive_smooth`: the centred mean over up to
    ``smooth_strain`` of strain, as wide as the intersection-of-confidence-intervals rule
    allows, with the local noise of :func:`_local_noise`); a deterministic branch (no noise)
    keeps its samples, a noisy plateau gets the full width. The peak is the largest value of
    that curve before the steady window (strain ``< steady_strain``).

    Uncertainty. ``peak_stress_sem`` is the noise of the mean at the peak
    (``noise / sqrt(samples averaged)``). What remains of the noise bias is measured, not
    assumed: ``noise_overshoot`` is the overshoot the same estimator reports on the steady
    window (a flow without overshoot: its largest smoothed value over the steady mean),
    scaled to the number of samples before the steady window by the growth ``sqrt(ln n)`` of
    the largest of ``n`` Gaussian values. ``overshoot_err`` combines in quadrature the
    standard errors of the peak and of the steady stress and ``noise_overshoot``: an
    overshoot within ``2 overshoot_err`` of 0 is not one the run resolves.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "startup"``). Reads ``mean_stress_xy``, ``strain``, ``time``
        and the attributes ``waiting_time`` (0 when absent) and ``shear_rate``.
    steady_strain
        Strain since the start of shearing from which the stress counts as steady.
    smooth_strain
        Largest width in strain of the adaptive running mean (0: the raw samples).

    Returns
    -------
    xarray.Dataset
        0-d variables ``peak_stress``, ``peak_stress_sem``, ``peak_strain``,
        ``steady_stress``, ``steady_stress_sem``, ``overshoot``, ``overshoot_err``,
        ``noise_overshoot``, ``stress_at_rest_end`` (NaN without rest samples),
        ``peak_samples`` (samples averaged at the peak) and ``n_steady_samples``; the run's
        attributes, with ``kind = "startup_overshoot"``, ``steady_strain``,
        ``smooth_strain`` and ``smooth_samples`` (the largest width, in samples).
    """
    rest = _rest(ds)
    if rest.all():
        raise ValueError("startup_overshoot: no sample after the waiting time "
                         f"{float(ds.attrs.get('waiting_time', 0.0)):g} tau")
    stress = np.asarray(ds["mean_stress_xy"].values, dtype=float)
    rest_stress = float(stress[rest][-1]) if rest.any() else NAN
    curve = startup_curve(ds)
    s, g = curve.values, curve["strain_since_start"].values
    width = 1
    if smooth_strain > 0 and g.size > 1:
        step = float(np.median(np.diff(g)))
        width = max(1, int(round(smooth_strain / step))) if step > 0 else 1
    noise = _local_noise(s, width) if width > 1 else np.zeros(s.size)
    smooth, count = _adaptive_smooth(s, noise, width // 2) if width > 1 else (s, np.ones(s.size))
    in_steady = g >= steady_strain - 1e-12
    before = np.flatnonzero(~in_steady)  # an overshoot precedes the plateau
    ipk = int(before[np.argmax(smooth[before])]) if before.size else int(np.argmax(smooth))
    steady = s[in_steady]
    st, st_sem = batch_sem(steady) if steady.size else (NAN, NAN)
    peak = float(smooth[ipk])
    peak_sem = float(noise[ipk] / math.sqrt(count[ipk]))
    null = NAN
    if steady.size >= 2 and before.size >= 2 and st:
        scale = math.sqrt(math.log(before.size) / math.log(steady.size))
        null = max(0.0, float(smooth[in_steady].max()) / st - 1.0) * scale
    overshoot = peak / st - 1.0 if st else NAN
    stat = math.hypot(peak_sem / st, peak * st_sem / st**2) if st else NAN
    err = math.hypot(stat, null) if np.isfinite(null) else stat
    attrs = dict(ds.attrs)
    attrs.update(kind="startup_overshoot", steady_strain=float(steady_strain),
                 smooth_strain=float(smooth_strain), smooth_samples=int(width))
    if not steady.size:
        attrs["note"] = f"no sample reaches the steady strain {steady_strain:g}"
    return xr.Dataset({
        "peak_stress": _var(peak, "sigma_y", "peak of the noise-adaptive smoothed "
                                             "stress-strain curve"),
        "peak_stress_sem": _var(peak_sem, "sigma_y", "noise of the smoothed curve at the peak"),
        "peak_strain": _var(float(g[ipk]), "1", "strain since the start of shearing at the "
                                                "peak"),
        "steady_stress": _var(st, "sigma_y", "steady shear stress"),
        "steady_stress_sem": _var(st_sem, "sigma_y", "batch-means standard error of the "
                                                     "steady shear stress"),
        "overshoot": _var(overshoot, "1", "stress overshoot peak / steady - 1"),
        "overshoot_err": _var(err, "1", "uncertainty of the overshoot (standard errors of "
                                        "the peak and the steady stress, and the noise "
                                        "overshoot, in quadrature)"),
        "noise_overshoot": _var(null, "1", "overshoot the estimator reports on the steady "
                                           "window (a flow without one), scaled to the "
                                           "samples before it"),
        "stress_at_rest_end": _var(rest_stress, "sigma_y", "shear stress of the last sample "
                                                           "of the rest"),
        "peak_samples": _var(int(count[ipk]), "1", "samples averaged at the peak"),
        "n_steady_samples": _var(int(steady.size), "1", "samples in the steady window"),
    }, attrs=attrs)


def overshoot_summary(datasets: Sequence[xr.Dataset], by: str = "waiting_time",
                      steady_strain: float = 2.0) -> xr.Dataset:
    """Overshoot statistics of start-up runs grouped by ``waiting_time`` or ``shear_rate``.

    Parameters
    ----------
    datasets
        Start-up run Datasets, or :func:`startup_overshoot` results (recognised by their
        ``peak_stress`` variable); runs with equal ``by`` attribute are seeds of one point.
    by
        ``"waiting_time"`` or ``"shear_rate"``.
    steady_strain
        Passed to :func:`startup_overshoot`.

    Returns
    -------
    xarray.Dataset
        Along dim ``by`` (sorted, shape (P,)): ``peak_stress``, ``peak_strain``,
        ``overshoot``, ``overshoot_err`` and ``noise_overshoot`` (of one run, their means),
        ``steady_stress``, each with ``*_sem`` (over seeds), and ``n_seeds``.
    """
    if by not in ("waiting_time", "shear_rate"):
        raise ValueError(f"by must be 'waiting_time' or 'shear_rate', not {by!r}")
    results = _results(datasets, "peak_stress", startup_overshoot, steady_strain=steady_strain)
    names = {"peak_stress": ("sigma_y", "peak shear stress"),
             "peak_strain": ("1", "strain at the peak"),
             "overshoot": ("1", "stress overshoot"),
             "overshoot_err": ("1", "uncertainty of the overshoot of one run"),
             "noise_overshoot": ("1", "overshoot of a flow without one (noise)"),
             "steady_stress": ("sigma_y", "steady shear stress")}
    coord = ({"units": "tau", "long_name": "waiting time at rest before shearing"}
             if by == "waiting_time" else {"units": "1/tau", "long_name": "start-up shear rate"})
    out = _summary(results, by, names, "overshoot_summary", coord)
    out.attrs["steady_strain"] = float(steady_strain)
    return out


# ----------------------------------------------------------------------------- relaxation


def stretched_exponential(t, stress_0: float, residual: float, tau_r: float, beta: float):
    """``residual + (stress_0 - residual) exp(-(t / tau_r)^beta)``; ``t`` of any shape."""
    t = np.asarray(t, dtype=float)
    return residual + (stress_0 - residual) * np.exp(-((np.clip(t, 0, None) / tau_r) ** beta))


def _split_cessation(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray, float]:
    t_c = _attr(ds, "cessation_time")
    dt, _ = _sampling(ds)
    t_start, t_end = _sample_bounds(ds)
    tol = 1e-6 * dt
    return t_end <= t_c + tol, t_start >= t_c - tol, t_c


def relaxation_curve(ds: xr.Dataset) -> xr.DataArray:
    """Shear stress against the time since cessation of a relaxation run.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "relaxation"``); reads ``mean_stress_xy``, ``time`` and the
        attributes ``cessation_time``, ``dt``, ``sample_steps``.

    Returns
    -------
    xarray.DataArray, shape (M,)
        The samples after cessation, dim ``time_since_cessation`` (the centroid of each
        sample's step times minus ``cessation_time``, > 0).
    """
    _, post, t_c = _split_cessation(ds)
    t = _centroid(ds)[post] - t_c
    return xr.DataArray(
        np.asarray(ds["mean_stress_xy"].values, dtype=float)[post], dims="time_since_cessation",
        coords={"time_since_cessation": ("time_since_cessation", t,
                                         {"units": "tau", "long_name": "time since the "
                                                                       "cessation of shear"})},
        name="stress", attrs={"units": "sigma_y", "long_name": "macroscopic shear stress"})


def _half_time(t: np.ndarray, s: np.ndarray, before: float, level: float) -> float:
    below = np.flatnonzero(s < level)
    if below.size == 0 or not np.isfinite(level):
        return NAN
    i = int(below[0])
    t0, s0 = (0.0, before) if i == 0 else (t[i - 1], s[i - 1])
    if not s0 > level:  # the first sample is already below and `before` is not above
        return float(t[i])
    return float(t0 + (s0 - level) / (s0 - s[i]) * (t[i] - t0))


def _fit_relaxation(t, s, before, residual, half) -> tuple[np.ndarray, np.ndarray, str]:
    nan4 = np.full(4, NAN)
    if t.size < 6:
        return nan4, nan4, "too few samples after cessation for the fit"

    def model(tt, s0, sres, ln_tau, beta):
        return sres + (s0 - sres) * np.exp(-np.exp(beta * (np.log(tt) - ln_tau)))

    lo, hi = math.log(t[0]) - 7.0, math.log(t[-1]) + 7.0
    tau0 = half / math.log(2.0) ** (1 / 0.7) if np.isfinite(half) and half > 0 else np.median(t)
    s0 = before if np.isfinite(before) else s[0]
    sres = residual if np.isfinite(residual) else s[-1]
    p0 = [s0, sres, float(np.clip(math.log(tau0), lo + 1, hi - 1)), 0.7]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", OptimizeWarning)
            popt, pcov = curve_fit(model, t, s, p0=p0, bounds=([-np.inf, -np.inf, lo, 0.05],
                                                               [np.inf, np.inf, hi, 5.0]),
                                   maxfev=20000)
    except (RuntimeError, ValueError, OptimizeWarning) as err:
        return nan4, nan4, f"stretched-exponential fit failed: {err}"
    err = np.sqrt(np.clip(np.diag(pcov), 0, None))
    if not np.all(np.isfinite(err)):
        return popt, nan4, "fit converged but its covariance is undefined"
    return popt, err, ""


def relaxation_analysis(ds: xr.Dataset, residual_window: float = 0.2,
                        pre_window: float = 0.2) -> xr.Dataset:
    """Stress relaxation after the cessation of shear.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "relaxation"``); reads ``mean_stress_xy``, ``time`` and the
        attributes ``cessation_time``, ``shear_rate`` (kept), ``dt``, ``sample_steps``.
    residual_window
        Fraction of the relaxation samples (the last ones) averaged for the residual stress.
    pre_window
        Fraction of the pre-shear samples (the last ones) averaged for the stress before.

    Returns
    -------
    xarray.Dataset
        ``stress`` and ``fit_stress`` along ``time_since_cessation`` (shape (M,), see
        :func:`relaxation_curve`); 0-d ``stress_before``, ``stress_before_sem``,
        ``residual_stress``, ``residual_stress_sem``, ``half_time``, and the fit's
        ``relaxation_time`` (tau_r), ``stretching_exponent`` (beta), ``fit_stress_0``,
        ``fit_residual_stress``, each with ``*_err`` (NaN, and the attribute ``fit_note``,
        when the fit fails). The run's attributes, with ``kind = "relaxation_analysis"``.
    """
    pre, post, _ = _split_cessation(ds)
    stress = np.asarray(ds["mean_stress_xy"].values, dtype=float)
    if not post.any():
        raise ValueError("relaxation_analysis: no sample after the cessation time")
    before, before_sem = _mean_sem(_tail(stress[pre], pre_window)) if pre.any() else (NAN, NAN)
    curve = relaxation_curve(ds)
    t, s = curve["time_since_cessation"].values, curve.values
    residual, residual_sem = _mean_sem(_tail(s, residual_window))
    half = _half_time(t, s, before, 0.5 * (before + residual))
    popt, perr, note = _fit_relaxation(t, s, before, residual, half)
    tau, tau_err = math.exp(popt[2]), math.exp(popt[2]) * perr[2]
    fit = (stretched_exponential(t, popt[0], popt[1], tau, popt[3]) if np.isfinite(tau)
           else np.full(t.shape, NAN))
    attrs = dict(ds.attrs)
    attrs.update(kind="relaxation_analysis", residual_window=float(residual_window),
                 pre_window=float(pre_window),
                 fit_model="stress = res + (stress_0 - res) * exp(-(t / tau_r)**beta)")
    if note:
        attrs["fit_note"] = note
    d = "time_since_cessation"
    return xr.Dataset({
        "stress": curve.variable,
        "fit_stress": _var(fit, "sigma_y", "fitted stretched exponential", d),
        "stress_before": _var(before, "sigma_y", "shear stress before cessation"),
        "stress_before_sem": _var(before_sem, "sigma_y", "batch-means standard error of the "
                                                         "stress before cessation"),
        "residual_stress": _var(residual, "sigma_y", "residual shear stress"),
        "residual_stress_sem": _var(residual_sem, "sigma_y", "batch-means standard error of "
                                                             "the residual stress"),
        "half_time": _var(half, "tau", "time after cessation to relax half way"),
        "relaxation_time": _var(tau, "tau", "stretched-exponential relaxation time tau_r"),
        "relaxation_time_err": _var(tau_err, "tau", "fit error of tau_r"),
        "stretching_exponent": _var(popt[3], "1", "stretching exponent beta"),
        "stretching_exponent_err": _var(perr[3], "1", "fit error of beta"),
        "fit_stress_0": _var(popt[0], "sigma_y", "fitted stress at cessation"),
        "fit_stress_0_err": _var(perr[0], "sigma_y", "fit error of the stress at cessation"),
        "fit_residual_stress": _var(popt[1], "sigma_y", "fitted residual stress"),
        "fit_residual_stress_err": _var(perr[1], "sigma_y", "fit error of the residual stress"),
    }, coords={d: curve[d].variable}, attrs=attrs)


def residual_summary(datasets: Sequence[xr.Dataset], residual_window: float = 0.2
                     ) -> xr.Dataset:
    """Relaxation statistics of runs grouped by pre-shear rate.

    Parameters
    ----------
    datasets
        Relaxation run Datasets, or :func:`relaxation_analysis` results (recognised by their
        ``residual_stress`` variable); grouped by the attribute ``shear_rate``.
    residual_window
        Passed to :func:`relaxation_analysis`.

    Returns
    -------
    xarray.Dataset
        Along dim ``shear_rate`` (sorted, shape (P,)): ``residual_stress``, ``half_time``,
        ``stress_before``, each with ``*_sem`` (over seeds), and ``n_seeds``.
    """
    results = _results(datasets, "residual_stress", relaxation_analysis,
                       residual_window=residual_window)
    names = {"residual_stress": ("sigma_y", "residual shear stress"),
             "half_time": ("tau", "half relaxation time"),
             "stress_before": ("sigma_y", "shear stress before cessation")}
    return _summary(results, "shear_rate", names, "residual_summary",
                    {"units": "1/tau", "long_name": "pre-shear rate"})


# ----------------------------------------------------------------------------- creep


def _moving_average(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average of ``width`` samples, narrower at the ends; shape of ``x``."""
    half = max(0, int(width) // 2)
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(x.size)
    lo, hi = np.clip(i - half, 0, x.size), np.clip(i + half + 1, 0, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


def creep_analysis(ds: xr.Dataset, final_window: float = 0.2, rate_floor: float = 1e-6,
                   smooth: int = 5) -> xr.Dataset:
    """Final rate, flowing or arrested, and fluidisation time of a creep run.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "shear_stress"``); reads ``shear_rate``, ``strain``,
        ``time`` and the attributes ``shear_stress`` (kept), ``dt``, ``sample_steps``.
    final_window
        Fraction of the samples (the last ones) averaged for the final rate.
    rate_floor
        Rates at or below it count as arrested, in 1/tau.
    smooth
        Width, in samples, of the moving average applied before the fluidisation search.

    Returns
    -------
    xarray.Dataset
        0-d ``final_rate``, ``final_rate_sem``, ``flowing`` (bool), ``fluidisation_time``
        (NaN when arrested), ``final_strain``; the run's attributes, with
        ``kind = "creep_analysis"``.
    """
    rate = np.asarray(ds["shear_rate"].values, dtype=float)
    if rate.size == 0:
        raise ValueError("creep_analysis: empty run")
    final, final_sem = _mean_sem(_tail(rate, final_window))
    flowing = bool(final > rate_floor and not (np.isfinite(final_sem) and final <= 3 * final_sem))
    t_fl = NAN
    if flowing:
        tc = _centroid(ds)
        sm = _moving_average(rate, smooth)
        level = 0.5 * final
        up = np.flatnonzero((sm[1:] >= level) & (sm[:-1] < level))
        if not np.any(sm < level):
            t_fl = float(tc[0])
        elif up.size:
            i = int(up[0]) + 1
            t_fl = float(tc[i - 1] + (level - sm[i - 1]) / (sm[i] - sm[i - 1])
                         * (tc[i] - tc[i - 1]))
    attrs = dict(ds.attrs)
    attrs.update(kind="creep_analysis", final_window=float(final_window),
                 rate_floor=float(rate_floor), smooth=int(smooth))
    return xr.Dataset({
        "final_rate": _var(final, "1/tau", "final shear rate"),
        "final_rate_sem": _var(final_sem, "1/tau", "batch-means standard error of the final "
                                                   "shear rate"),
        "flowing": _var(flowing, "1", "the run flows (final rate > 3 sem and > rate_floor)"),
        "fluidisation_time": _var(t_fl, "tau", "time at which the smoothed shear rate first "
                                               "reaches half the final rate"),
        "final_strain": _var(float(ds["strain"].values[-1]), "1", "final shear strain"),
    }, attrs=attrs)


def viscosity_bifurcation(datasets: Sequence[xr.Dataset], final_window: float = 0.2,
                          rate_floor: float = 1e-6) -> xr.Dataset:
    """Final shear rate against imposed stress, and the critical-stress bracket.

    Parameters
    ----------
    datasets
        Creep run Datasets, or :func:`creep_analysis` results (recognised by their
        ``final_rate`` variable); grouped by the attribute ``shear_stress``.
    final_window, rate_floor
        Passed to :func:`creep_analysis`.

    Returns
    -------
    xarray.Dataset
        Along dim ``shear_stress`` (sorted, shape (P,)): ``final_rate``, ``final_rate_sem``
        (``sqrt(sum sem_i^2) / n``, or the spread over seeds), ``flowing_fraction``,
        ``fluidisation_time`` and ``fluidisation_time_sem`` (over the flowing seeds),
        ``n_seeds``. Attributes ``critical_stress_low`` (largest stress at which no seed
        flows), ``critical_stress_high`` (smallest stress at which all seeds flow),
        ``critical_stress`` (their midpoint), NaN where undefined, and ``critical_stress_note``
        when the bracket is empty or inverted; ``rate_floor``.
    """
    results = _results(datasets, "final_rate", creep_analysis, final_window=final_window,
                       rate_floor=rate_floor)
    groups = _group_by_attrs(results, ("shear_stress",))
    stress = np.array([key[0] for key, _ in groups])
    rows = []
    for _, members in groups:
        rate, rate_sem = _seed_mean_sem([float(m["final_rate"]) for m in members],
                                        [float(m["final_rate_sem"]) for m in members])
        flows = np.array([bool(m["flowing"]) for m in members])
        t_fl = [float(m["fluidisation_time"]) for m in members if bool(m["flowing"])]
        t_mean, t_sem = _seed_mean_sem(t_fl)
        rows.append((rate, rate_sem, flows.mean(), t_mean, t_sem, flows.size))
    rate, rate_sem, frac, t_mean, t_sem, n = (np.array(c) for c in zip(*rows, strict=True))
    none, every = stress[frac == 0], stress[frac == 1]
    low = float(none.max()) if none.size else NAN
    high = float(every.min()) if every.size else NAN
    attrs = {"kind": "viscosity_bifurcation", "rate_floor": float(rate_floor),
             "critical_stress_low": low,
             "critical_stress_high": high, "critical_stress": 0.5 * (low + high),
             "seed_error_rule": "final_rate: sqrt(sum sem_i^2) / n_seeds (spread over seeds "
                                "when a sem is NaN); fluidisation_time: std(ddof=1) / sqrt(n) "
                                "over the flowing seeds"}
    if not (np.isfinite(low) and np.isfinite(high)):
        attrs["critical_stress_note"] = ("no stress at which no seed flows" if np.isnan(low)
                                         else "no stress at which every seed flows")
    elif low >= high:
        attrs["critical_stress_note"] = "non-monotonic: an arrested stress above a flowing one"
    d = "shear_stress"
    return xr.Dataset({
        "final_rate": _var(rate, "1/tau", "final shear rate (mean over seeds)", d),
        "final_rate_sem": _var(rate_sem, "1/tau", "standard error of the final shear rate", d),
        "flowing_fraction": _var(frac, "1", "fraction of the seeds that flow", d),
        "fluidisation_time": _var(t_mean, "tau", "fluidisation time (mean over the flowing "
                                                 "seeds)", d),
        "fluidisation_time_sem": _var(t_sem, "tau", "standard error of the fluidisation time",
                                      d),
        "n_seeds": _var(n.astype(np.int64), "1", "runs (seeds) averaged", d),
    }, coords={d: (d, stress, {"units": "sigma_y", "long_name": "imposed shear stress"})},
        attrs=attrs)
