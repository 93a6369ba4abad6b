"""Real units and calibration: map the model's flow curve onto a measured one (docs/calibration.md).

Measured flow curves come from a CSV file (:func:`load_flow_curve_csv`: shear rate in 1/s,
stress in Pa, optionally several samples in a sample column) or from two arrays
(:func:`measured_flow_curve`). Two fits:

* :func:`fit_scales`: one stress scale ``S`` (Pa per sigma_y) and one time scale ``T`` (s per
  tau) such that ``stress_measured(rate) = S * stress_model(rate * T)``, in log-log space
  over a window of rates. The simulated curve is a monotone (PCHIP) interpolant of its log
  stress in log rate, never extrapolated: the data's window, moved by ``log T``, must fall
  inside the simulated rates.
* :func:`calibrate`: ``sigma_uy``, ``x_loc``, ``x_res`` and the two scales. The model's flow
  curve is simulated on a design of parameter points (a Latin hypercube in a box around the
  paper's values, every point with the same seeds: common random numbers), through the sweep
  machinery (a cluster with ``client``, a resume after a kill with ``folder``); a quadratic
  response surface per rate (log stress against the parameters) is the surrogate, and the five
  parameters are fitted to the data on it. A second design in a box around the first optimum
  refines the surrogate where it matters.

Weights and uncertainties: each measured point's log residual has the variance
``e_model^2 + e_data^2``: ``e_model`` is the simulated curve's relative standard error at the
mapped rate (the runs' batch-means errors, or, for the surrogate, its residual scatter over
the design shrunk by the fit's degrees of freedom), ``e_data`` the data's own relative scatter,
estimated as the rms residual of a cubic in log-log fitted to the sample (the digitised points
of a smooth curve: their scatter about it). The parameters' covariance is the Gauss-Newton
one, ``(J^T J)^-1``, multiplied by the reduced chi-square when that exceeds 1 (the model not
following the data inflates the errors instead of hiding it); correlations follow from it.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

__all__ = ["MeasuredFlowCurve", "load_flow_curve_csv", "measured_flow_curve", "data_scatter",
           "ScaleFit", "fit_scales", "to_physical", "to_model", "CalibrationResult",
           "calibrate", "PAPER_PARAMETERS", "calibration_dataset"]

PAPER_PARAMETERS = {"sigma_uy": 0.17, "x_loc": 0.249, "x_res": 1.66}
"""The paper's fit to its emulsion (section 3, Fig. 5), in sigma_y units."""


@dataclass
class MeasuredFlowCurve:
    """A measured steady flow curve: shear rates (1/s) and stresses (Pa), sorted by rate."""

    rate: np.ndarray
    stress: np.ndarray
    sample: str | None = None
    source: str = ""

    def __post_init__(self):
        rate = np.asarray(self.rate, dtype=float).ravel()
        stress = np.asarray(self.stress, dtype=float).ravel()
        if rate.size != stress.size:
            raise ValueError(f"{rate.size} shear rates but {stress.size} stresses")
        if rate.size < 3:
            raise ValueError(f"a flow curve needs at least 3 points (got {rate.size})")
        if not (np.isfinite(rate).all() and np.isfinite(stress).all()):
            raise ValueError("shear rates and stresses must be finite numbers")
        if (rate <= 0).any() or (stress <= 0).any():
            raise ValueError("shear rates and stresses must be positive (log-log fit)")
        order = np.argsort(rate)
        self.rate, self.stress = rate[order], stress[order]

    def window(self, rate_min: float | None = None, rate_max: float | None = None
               ) -> MeasuredFlowCurve:
        keep = np.ones(self.rate.size, bool)
        if rate_min is not None:
            keep &= self.rate >= rate_min
        if rate_max is not None:
            keep &= self.rate <= rate_max
        if keep.sum() < 3:
            raise ValueError(f"fewer than 3 points of sample {self.sample} in the rate window "
                             f"[{rate_min}, {rate_max}] 1/s")
        return MeasuredFlowCurve(self.rate[keep], self.stress[keep], self.sample, self.source)


MIN_DECADES = 1.0
"""The shortest span of measured rates a calibration fits (decades): over less, the stress
and time scales trade off along the curve's local power law and are not determined (a fit
would still return small error bars, from the curvature of noise)."""


def check_determinable(data: MeasuredFlowCurve, n_params: int) -> None:
    """Refuse (:class:`ValueError`, one line saying why) data that cannot determine
    ``n_params`` parameters: fewer distinct rates than ``n_params + 1`` (one rate measured
    many times determines nothing about the curve's shape), or a span under
    :data:`MIN_DECADES`."""
    rates = np.unique(np.round(np.log10(data.rate), 9))
    what = f"sample {data.sample}" if data.sample else "the data"
    if rates.size < n_params + 1:
        raise ValueError(f"{what} holds {rates.size} distinct shear rate(s) in the window; "
                         f"fitting {n_params} parameters needs at least {n_params + 1}")
    span = float(rates[-1] - rates[0])
    if span < MIN_DECADES - 1e-6:  # (a decade measured as 0.9999999 is one)
        raise ValueError(f"{what} spans {span:.2f} decades of shear rate in the window; the "
                         f"fit needs at least {MIN_DECADES:g} (over less, the stress and time "
                         "scales are not determined)")


def measured_flow_curve(rate, stress, sample: str | None = None) -> MeasuredFlowCurve:
    """A measured flow curve from two arrays (shear rate in 1/s, stress in Pa)."""
    return MeasuredFlowCurve(rate, stress, sample)


def _column(header: list[str], col: str | int, what: str) -> int:
    if isinstance(col, int) or (isinstance(col, str) and col.isdigit()):
        i = int(col)
        if not 0 <= i < len(header):
            raise ValueError(f"{what} column {i}: the file has columns 0..{len(header) - 1}")
        return i
    if col not in header:
        raise ValueError(f"no {what} column {col!r}; columns: {', '.join(header)}")
    return header.index(col)


def load_flow_curve_csv(path: str | Path, sample: str | None = None,
                        rate_column: str | int = "shear_rate_1/s",
                        stress_column: str | int = "stress_Pa",
                        sample_column: str | int | None = "sample_id",
                        ) -> dict[str, MeasuredFlowCurve]:
    """Measured flow curves from a CSV file with a header line: one per sample (a dict by
    sample id; the key ``""`` when the file has no sample column). Columns by name or by
    position (0-based); ``sample`` keeps one sample."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: cannot read ({err})") from None
    if len(rows) < 2:
        raise ValueError(f"{path}: no data rows")
    header = [c.strip() for c in rows[0]]
    ir = _column(header, rate_column, "shear rate")
    istr = _column(header, stress_column, "stress")
    isam = None
    if sample_column is not None and (not isinstance(sample_column, str)
                                      or sample_column.isdigit() or sample_column in header):
        isam = _column(header, sample_column, "sample")
    groups: dict[str, tuple[list[float], list[float]]] = {}
    for n, row in enumerate(rows[1:], start=2):
        try:
            rate, stress = float(row[ir]), float(row[istr])
        except (ValueError, IndexError):
            raise ValueError(f"{path}, line {n}: not numbers in the rate and stress columns "
                             f"({row!r})") from None
        key = row[isam].strip() if isam is not None else ""
        groups.setdefault(key, ([], []))
        groups[key][0].append(rate)
        groups[key][1].append(stress)
    if sample is not None:
        if sample not in groups:
            raise ValueError(f"{path}: no sample {sample!r}; samples: {', '.join(groups)}")
        groups = {sample: groups[sample]}
    out = {}
    for key, (r, s) in groups.items():
        try:
            out[key] = MeasuredFlowCurve(r, s, key or None, str(path))
        except ValueError as err:
            raise ValueError(f"{path}, sample {key!r}: {err}") from None
    return out


def data_scatter(curve: MeasuredFlowCurve, degree: int = 5) -> float:
    """Relative scatter of the data about a smooth curve: the rms residual (degrees of freedom
    counted) of a polynomial of ``degree`` (at most, leaving 4 degrees of freedom) in
    log-log; at least 0.5 %, the resolution of a digitised figure."""
    x, y = np.log(curve.rate), np.log(curve.stress)
    deg = min(degree, x.size - 5)
    if deg < 1:
        return 0.05
    coef = np.polyfit(x, y, deg)
    res = y - np.polyval(coef, x)
    dof = x.size - deg - 1
    return float(max(math.sqrt(np.sum(res**2) / dof), 0.005))


# -- the stress and time scales ---------------------------------------------------------------

@dataclass
class ScaleFit:
    """The two scales mapping the model onto a measured flow curve (see the module
    docstring for how the uncertainties are obtained)."""

    stress_scale: float  # Pa per sigma_y
    stress_scale_err: float
    time_scale: float  # s per tau
    time_scale_err: float
    correlation: float  # of log S and log T
    rms_relative_residual: float
    chi2_reduced: float
    data_scatter: float
    n_points: int
    rate_min: float  # the measured window used (1/s)
    rate_max: float
    residuals: np.ndarray = field(repr=False)  # log(measured / fitted), per point used

    def attrs(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "residuals"}
        return {k: float(v) if isinstance(v, float | np.floating) else v for k, v in d.items()}


class _Curve:
    """A simulated flow curve as a function of log rate: PCHIP of log stress, and the
    relative error linearly interpolated."""

    def __init__(self, rate, stress, rel_err):
        from scipy.interpolate import PchipInterpolator

        rate = np.asarray(rate, float)
        order = np.argsort(rate)
        self.u = np.log(rate[order])
        self.g = PchipInterpolator(self.u, np.log(np.asarray(stress, float)[order]))
        self.e = np.asarray(rel_err, float)[order]

    def err(self, u):
        return np.interp(u, self.u, self.e)


def _simulated(simulated) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(simulated, xr.Dataset):
        rate = simulated["shear_rate"].values
        stress = simulated["stress"].values
        sem = simulated["stress_sem"].values if "stress_sem" in simulated else 0 * stress
    else:
        rate, stress, sem = (np.asarray(a, float) for a in simulated)
    ok = np.isfinite(stress) & (stress > 0)
    if ok.sum() < 3:
        raise ValueError("the simulated flow curve needs at least 3 points with a positive "
                         "stress")
    sem = np.where(np.isfinite(sem), sem, 0.0)
    return rate[ok], stress[ok], sem[ok] / stress[ok]


def _log_t_bounds(curve: _Curve, x: np.ndarray) -> tuple[float, float]:
    lo, hi = curve.u[0] - x.min(), curve.u[-1] - x.max()
    if lo > hi:
        raise ValueError(f"the measured window spans {(x.max() - x.min()) / math.log(10):.2f} "
                         f"decades of rate, the simulated curve "
                         f"{(curve.u[-1] - curve.u[0]) / math.log(10):.2f}: simulate a wider "
                         "range of rates or narrow the window (--rate-min, --rate-max)")
    return lo, hi


def fit_scales(simulated, measured: MeasuredFlowCurve, rate_min: float | None = None,
               rate_max: float | None = None, scatter: float | None = None) -> ScaleFit:
    """Fit ``S`` (Pa per sigma_y) and ``T`` (s per tau): ``stress = S f(rate T)``.

    ``simulated``: a flow-curve Dataset (``shear_rate``, ``stress``, ``stress_sem``) or the
    arrays ``(rate, stress, sem)`` in model units. ``scatter``: the data's relative scatter
    (default :func:`data_scatter`)."""
    from scipy.optimize import least_squares

    data = measured.window(rate_min, rate_max)
    check_determinable(data, 2)
    curve = _Curve(*_simulated(simulated))
    x, y = np.log(data.rate), np.log(data.stress)
    sd = data_scatter(data) if scatter is None else float(scatter)
    lo, hi = _log_t_bounds(curve, x)

    def resid(p):
        u = x + p[1]
        return (y - p[0] - curve.g(u)) / np.sqrt(curve.err(u) ** 2 + sd**2)

    # start: scan log T, log S the weighted mean offset for each; then Gauss-Newton
    best = None
    for lt in np.linspace(lo, hi, 41) if hi > lo else [lo]:
        u = x + lt
        w = 1.0 / (curve.err(u) ** 2 + sd**2)
        ls = float(np.sum(w * (y - curve.g(u))) / np.sum(w))
        cost = float(np.sum(resid([ls, lt]) ** 2))
        if best is None or cost < best[0]:
            best = (cost, ls, lt)
    _, ls0, lt0 = best
    eps = 1e-9 * max(1.0, abs(hi - lo))
    fit = least_squares(resid, [ls0, min(max(lt0, lo + eps), hi - eps) if hi > lo else lo],
                        bounds=([-np.inf, lo - eps], [np.inf, hi + eps]), method="trf",
                        x_scale=[1.0, 1.0])
    cov, chi2r = _covariance(fit.jac, fit.fun, n_params=2)
    ls, lt = fit.x
    # the bounds are widened by eps for the optimiser only: a fit at a bound puts the edge
    # point exactly on the simulated window's edge, not eps outside it (where it would have
    # no model value, a NaN residual, yet count as used)
    lt = float(min(max(lt, lo), hi))
    err = np.sqrt(np.diag(cov))
    corr = float(cov[0, 1] / (err[0] * err[1])) if err.all() else float("nan")
    res = y - ls - curve.g(x + lt)
    return ScaleFit(
        stress_scale=float(math.exp(ls)), stress_scale_err=float(math.exp(ls) * err[0]),
        time_scale=float(math.exp(lt)), time_scale_err=float(math.exp(lt) * err[1]),
        correlation=corr, rms_relative_residual=float(np.sqrt(np.mean(res**2))),
        chi2_reduced=chi2r, data_scatter=sd, n_points=int(x.size),
        rate_min=float(data.rate.min()), rate_max=float(data.rate.max()), residuals=res)


def _covariance(jac, fun, n_params: int) -> tuple[np.ndarray, float]:
    """Gauss-Newton covariance, inflated by the reduced chi-square when it exceeds 1."""
    dof = max(1, fun.size - n_params)
    chi2r = float(np.sum(fun**2) / dof)
    jtj = jac.T @ jac
    cov = np.linalg.pinv(jtj)
    return cov * max(1.0, chi2r), chi2r


# -- units ------------------------------------------------------------------------------------

_TO_PHYSICAL = {"sigma_y": ("Pa", "stress"), "tau": ("s", "time"), "1/tau": ("1/s", "rate"),
                "1/(sigma_y tau)": ("1/(Pa s)", "fluidity")}


def _factor(kind: str, stress_scale: float, time_scale: float) -> float:
    return {"stress": stress_scale, "time": time_scale, "rate": 1.0 / time_scale,
            "fluidity": 1.0 / (stress_scale * time_scale)}[kind]


def _rescale(ds: xr.Dataset, table: dict[str, tuple[str, str]], stress_scale: float,
             time_scale: float, power: int) -> xr.Dataset:
    """Every variable whose ``units`` is a key of ``table`` times its factor ** ``power``,
    with the new units."""
    out = ds.copy()
    for name in list(out.variables):
        units = out[name].attrs.get("units")
        if units in table:
            new, kind = table[units]
            attrs = dict(out[name].attrs, units=new)
            out[name] = out[name] * _factor(kind, stress_scale, time_scale) ** power
            out[name].attrs = attrs
    return out


def to_physical(ds: xr.Dataset, stress_scale: float, time_scale: float) -> xr.Dataset:
    """``ds`` with every variable and coordinate in model units (``units`` sigma_y, tau,
    1/tau, 1/(sigma_y tau)) converted to Pa and s, its ``units`` updated; the scales go into
    ``attrs`` (``stress_scale``, ``time_scale``) so that :func:`to_model` converts back."""
    out = _rescale(ds, _TO_PHYSICAL, stress_scale, time_scale, 1)
    out.attrs.update(stress_scale=float(stress_scale), time_scale=float(time_scale),
                     units_note=f"physical units: stress_scale = {stress_scale:g} Pa per "
                                f"sigma_y, time_scale = {time_scale:g} s per tau")
    return out


def to_model(ds: xr.Dataset, stress_scale: float | None = None,
             time_scale: float | None = None) -> xr.Dataset:
    """The inverse of :func:`to_physical` (scales default to the Dataset's attrs)."""
    s = float(ds.attrs["stress_scale"] if stress_scale is None else stress_scale)
    t = float(ds.attrs["time_scale"] if time_scale is None else time_scale)
    back = {new: (units, kind) for units, (new, kind) in _TO_PHYSICAL.items()}
    out = _rescale(ds, back, s, t, -1)
    out.attrs.pop("units_note", None)
    return out


# -- calibration -------------------------------------------------------------------------------

CAL_RATES = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0)
"""Model rates of a calibration's flow curves (1/tau): 4.5 decades."""

NAMES = ("sigma_uy", "x_loc", "x_res")
BOX = {"sigma_uy": (0.06, 0.30), "x_loc": (0.12, 0.45), "x_res": (0.8, 3.2)}
"""The first design's box (the paper's values inside, the model's plausible range)."""
LIMITS = {"sigma_uy": (0.01, 0.6), "x_loc": (0.03, 1.5), "x_res": (0.2, 8.0)}


@dataclass
class CalibrationResult:
    """The fitted parameters (``values``, ``errors``, ``correlation`` of the five: the three
    material parameters, log S and log T), the scale fit at the optimum, the design and its
    simulated curves, the surrogate's residual scatter, and the parameters that ended at an
    edge of the last design box (``at_bound``)."""

    values: dict[str, float]
    errors: dict[str, float]
    correlation: np.ndarray
    scales: ScaleFit
    design: np.ndarray  # (points, 3)
    rates: np.ndarray
    stresses: np.ndarray  # (points, rates): simulated
    sems: np.ndarray
    surrogate_scatter: np.ndarray  # per rate, relative
    fitted_curve: np.ndarray  # model stress at ``rates`` for the fitted parameters
    chi2_reduced: float
    rounds: int
    lattice: int
    seconds: float
    at_bound: list[str] = field(default_factory=list)
    """Parameters at an edge of the last design's box: a bound, not an optimum (their
    errors are not meaningful; more rounds, or a wider box, move it)."""

    def attrs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"at_bound": ", ".join(self.at_bound) or "none"}
        for k in NAMES:
            out[k] = float(self.values[k])
            out[f"{k}_err"] = float(self.errors[k])
        out.update(stress_scale=self.scales.stress_scale,
                   stress_scale_err=self.scales.stress_scale_err,
                   time_scale=self.scales.time_scale, time_scale_err=self.scales.time_scale_err,
                   rms_relative_residual=self.scales.rms_relative_residual,
                   chi2_reduced=self.chi2_reduced, calibration_rounds=self.rounds,
                   calibration_lattice=self.lattice, calibration_seconds=self.seconds,
                   calibration_design_points=int(self.design.shape[0]))
        return out


class _Surrogate:
    """A quadratic response surface per rate: log stress against the scaled parameters."""

    def __init__(self, design: np.ndarray, logs: np.ndarray, center, half):
        self.center, self.half = np.asarray(center, float), np.asarray(half, float)
        z = (design - self.center) / self.half
        a = self._features(z)
        self.coef, *_ = np.linalg.lstsq(a, logs, rcond=None)
        res = logs - a @ self.coef
        dof = max(1, design.shape[0] - a.shape[1])
        self.scatter = np.sqrt(np.sum(res**2, axis=0) / dof)  # per rate
        # the prediction's own error: the scatter shrunk by the points per coefficient
        self.pred_err = self.scatter * math.sqrt(a.shape[1] / design.shape[0])

    @staticmethod
    def _features(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        cols = [np.ones(z.shape[0])] + [z[:, i] for i in range(3)]
        cols += [z[:, i] * z[:, j] for i in range(3) for j in range(i, 3)]
        return np.stack(cols, axis=1)

    def __call__(self, theta) -> np.ndarray:
        z = (np.asarray(theta, float) - self.center) / self.half
        return (self._features(z) @ self.coef)[0]


def _design(box: dict[str, tuple[float, float]], n: int, seed: int) -> np.ndarray:
    from scipy.stats import qmc

    lo = np.array([box[k][0] for k in NAMES])
    hi = np.array([box[k][1] for k in NAMES])
    pts = qmc.scale(qmc.LatinHypercube(d=3, seed=seed).random(n), lo, hi)
    return np.vstack([(lo + hi) / 2, pts])


def simulate_design(base, design: np.ndarray, rates: Sequence[float], seeds: int = 1,
                    client=None, folder=None, progress: bool = False,
                    ensemble: bool = True):
    """The model's flow curve at every design point (rows: sigma_uy, x_loc, x_res), the same
    seeds everywhere, through the sweep machinery; returns stresses and standard errors,
    shape (points, rates). ``ensemble``: without a ``client``, the runs of one rate (every
    design point and seed: they differ only by material scalars and seed) go as one
    ensemble (:mod:`epmflow.ensemble`; each run bit for bit its single run)."""
    import functools

    from ..sweep import run_points
    from .flowcurve import _point_stats, flow_curve_configs

    configs = flow_curve_configs(base, list(rates), 1)
    points = []
    for row in design:
        material = {k: float(v) for k, v in zip(NAMES, row, strict=True)}
        for c in configs:
            points.append({"material": material,
                           "loading": {"protocol": "shear_rate",
                                       "shear_rate": c.loading.shear_rate},
                           "run": {"t_end": c.run.t_end,
                                   "record_interval": c.run.record_interval}})
    reduce = functools.partial(_point_stats, strain_transient=base.flowcurve.strain_transient)
    stats = run_points(base.replace(run={"checkpoint_interval": None}), points, seeds,
                       client=client, progress=progress, desc="calibration", folder=folder,
                       reduce=reduce, ensemble=ensemble)
    nr = len(rates)
    s = np.array([p["stress"] for p in stats]).reshape(len(design), nr, seeds)
    e = np.array([p["stress_sem"] for p in stats]).reshape(len(design), nr, seeds)
    return s.mean(axis=2), np.sqrt((e**2).sum(axis=2)) / seeds


def _fit_full(sur: _Surrogate, rates, data: MeasuredFlowCurve, sd: float, box, start):
    from scipy.interpolate import PchipInterpolator
    from scipy.optimize import least_squares

    x, y = np.log(data.rate), np.log(data.stress)
    u_rates = np.log(np.asarray(rates, float))
    probe = _Curve(rates, np.ones(len(rates)), np.zeros(len(rates)))
    lo_t, hi_t = _log_t_bounds(probe, x)
    lo = np.array([box[k][0] for k in NAMES])
    hi = np.array([box[k][1] for k in NAMES])

    def resid(p):
        theta, ls, lt = p[:3], p[3], p[4]
        g = PchipInterpolator(u_rates, sur(theta))
        u = x + lt
        e = np.interp(u, u_rates, sur.pred_err)
        return (y - ls - g(u)) / np.sqrt(e**2 + sd**2)

    lower, upper = np.r_[lo, -np.inf, lo_t], np.r_[hi, np.inf, hi_t]
    margin = 1e-9 * np.r_[hi - lo, 1.0, 1.0 + hi_t - lo_t]
    best = None
    for p0 in start:
        p0 = np.clip(p0, lower + margin, upper - margin)
        fit = least_squares(resid, p0, bounds=(lower - margin, upper + margin),
                            x_scale=np.r_[(hi - lo) / 4, 1.0, 1.0])
        if best is None or fit.cost < best.cost:
            best = fit
    return best


def calibrate(measured: MeasuredFlowCurve, base=None, rate_min: float | None = None,
              rate_max: float | None = None, lattice: int = 16, points: int = 24,
              rounds: int = 3, seeds: int = 1, rates: Sequence[float] = CAL_RATES,
              client=None, folder=None, progress: bool = False, seed: int = 0,
              scatter: float | None = None) -> CalibrationResult:
    """Fit ``sigma_uy``, ``x_loc``, ``x_res`` and the two scales to a measured flow curve
    (see the module docstring). ``lattice``: the side of the (square, small) lattice of the
    design's runs; ``points``: design points per round (plus the box's centre); ``folder``:
    keep the runs there (a second call reuses them; ``round<k>`` subfolders)."""
    import time

    from ..config import default_config

    t0 = time.perf_counter()
    base = (base or default_config()).replace(lattice={"lx": lattice, "ly": lattice})
    data = measured.window(rate_min, rate_max)
    check_determinable(data, 2 + len(NAMES))
    sd = data_scatter(data) if scatter is None else float(scatter)
    rates = np.asarray(rates, float)
    box = dict(BOX)
    designs, stresses, sems = [], [], []
    fit = sur = None
    start_theta = np.array([PAPER_PARAMETERS[k] for k in NAMES])
    for k in range(rounds):
        design = _design(box, points, seed + k)
        sub = None if folder is None else Path(folder) / f"round{k}"
        s, e = simulate_design(base, design, rates, seeds, client, sub, progress)
        designs.append(design)
        stresses.append(s)
        sems.append(e)
        d_all, s_all = np.vstack(designs), np.vstack(stresses)
        inside = np.all([(d_all[:, i] >= box[n][0]) & (d_all[:, i] <= box[n][1])
                         for i, n in enumerate(NAMES)], axis=0)
        lo = np.array([box[n][0] for n in NAMES])
        hi = np.array([box[n][1] for n in NAMES])
        sur = _Surrogate(d_all[inside], np.log(s_all[inside]), (lo + hi) / 2, (hi - lo) / 2)
        starts = []
        for theta in (np.clip(start_theta, lo, hi), (lo + hi) / 2):
            g = sur(theta)
            sc = fit_scales((rates, np.exp(g), np.exp(g) * sur.pred_err), data, scatter=sd)
            starts.append(np.r_[theta, math.log(sc.stress_scale), math.log(sc.time_scale)])
        fit = _fit_full(sur, rates, data, sd, box, starts)
        start_theta = fit.x[:3]
        if k + 1 < rounds:  # a box around the optimum: 3 standard errors each way (between
            # an eighth and a half of the box's width), inside the limits
            err = np.sqrt(np.diag(_covariance(fit.jac, fit.fun, n_params=5)[0]))[:3]
            half = np.clip(3 * err, (hi - lo) / 8, (hi - lo) / 2)
            box = {n: (max(LIMITS[n][0], fit.x[i] - half[i]), min(LIMITS[n][1],
                                                                  fit.x[i] + half[i]))
                   for i, n in enumerate(NAMES)}
    cov, chi2r = _covariance(fit.jac, fit.fun, n_params=5)
    err = np.sqrt(np.diag(cov))
    lo = np.array([box[n][0] for n in NAMES])
    hi = np.array([box[n][1] for n in NAMES])
    tol = 1e-3 * (hi - lo)
    at_bound = [n for i, n in enumerate(NAMES)
                if fit.x[i] <= lo[i] + tol[i] or fit.x[i] >= hi[i] - tol[i]]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(err, err)
    theta = fit.x[:3]
    curve = np.exp(sur(theta))
    sc = fit_scales((rates, curve, curve * sur.pred_err), data, scatter=sd)
    # the scales' errors from the five-parameter fit (they include the material's)
    sc.stress_scale_err = float(sc.stress_scale * err[3])
    sc.time_scale_err = float(sc.time_scale * err[4])
    return CalibrationResult(
        values={n: float(theta[i]) for i, n in enumerate(NAMES)},
        errors={n: float(err[i]) for i, n in enumerate(NAMES)}, correlation=corr, scales=sc,
        design=np.vstack(designs), rates=rates, stresses=np.vstack(stresses),
        sems=np.vstack(sems), surrogate_scatter=sur.scatter, fitted_curve=curve,
        chi2_reduced=chi2r, rounds=rounds, lattice=lattice,
        seconds=time.perf_counter() - t0, at_bound=at_bound)


def calibration_dataset(measured: MeasuredFlowCurve, scales: ScaleFit, model_rates,
                        model_stress, result: CalibrationResult | None = None,
                        config=None) -> xr.Dataset:
    """The measured and fitted curves (dims ``point``: the data; ``model_rate``: the model's
    curve in physical units), the parameters and uncertainties in attrs."""
    from ..config import default_config
    from ..io import standard_attrs

    rate, stress = measured.rate, measured.stress
    model_rates = np.asarray(model_rates, float)
    model_stress = np.asarray(model_stress, float)
    phys_rate = model_rates / scales.time_scale
    phys_stress = model_stress * scales.stress_scale
    from scipy.interpolate import PchipInterpolator

    g = PchipInterpolator(np.log(phys_rate), np.log(phys_stress))
    lo, hi = phys_rate.min() * (1 - 1e-9), phys_rate.max() * (1 + 1e-9)
    used = (rate >= scales.rate_min) & (rate <= scales.rate_max)
    inside = (rate >= lo) & (rate <= hi) | used  # (the fit keeps its points in the window)
    fitted = np.where(inside, np.exp(g(np.log(np.clip(rate, phys_rate.min(),
                                                      phys_rate.max())))), np.nan)
    # the model's curve as the fit saw it (the interpolant), finely sampled
    fine = np.geomspace(phys_rate.min(), phys_rate.max(), 200)
    ds = xr.Dataset(
        {
            "stress_measured": ("point", stress, {"units": "Pa",
                                                  "long_name": "measured shear stress"}),
            "stress_fitted": ("point", fitted, {"units": "Pa", "long_name": "the model's "
                                                "flow curve at the measured rates, scaled"}),
            "relative_residual": ("point", np.log(stress / fitted), {
                "units": "1", "long_name": "log(measured / fitted) stress"}),
            "used_in_fit": ("point", used.astype(np.int8), {
                "units": "1", "long_name": "1 where the point is in the fitted window"}),
            "model_stress": ("model_rate", phys_stress, {
                "units": "Pa", "long_name": "the model's flow curve, scaled to Pa"}),
            "model_stress_model_units": ("model_rate", model_stress, {
                "units": "sigma_y", "long_name": "the model's flow curve"}),
            "model_stress_fine": ("model_rate_fine", np.exp(g(np.log(fine))), {
                "units": "Pa", "long_name": "the model's flow curve as fitted (monotone "
                                            "interpolant in log-log), scaled to Pa"}),
        },
        coords={
            "shear_rate": ("point", rate, {"units": "1/s", "long_name": "measured shear "
                                                                       "rate"}),
            "model_rate": ("model_rate", phys_rate, {"units": "1/s", "long_name": "the "
                                                     "model's shear rates, scaled to 1/s"}),
            "model_rate_fine": ("model_rate_fine", fine, {
                "units": "1/s", "long_name": "shear rate of the interpolated model curve"}),
        })
    attrs = standard_attrs(config or default_config(), "calibration")
    attrs.update(scales.attrs())
    attrs.update(sample=measured.sample or "", data_source=measured.source,
                 fit="full" if result is not None else "scales")
    if result is not None:
        attrs.update(result.attrs())
        names = [*NAMES, "log_stress_scale", "log_time_scale"]
        for i, a in enumerate(names):
            for j in range(i + 1, len(names)):
                attrs[f"corr_{a}__{names[j]}"] = float(result.correlation[i, j])
    ds.attrs.update(attrs)
    return ds
