r"""Cooperativity in the bulk flow of the channel (paper: section "Cooperativity in the bulk
flow", subsection "Nonlocal effects in the velocity profiles", Appendix "Estimation of the
deviations due to bulk cooperativity"; Figs. 9-11 and 14-16).

Model units throughout: stress in ``sigma_y``, time in ``tau``, length in block sizes ``a``;
fluidity ``f = shear_rate / stress`` in ``1/(sigma_y tau)``.

Bulk prediction (Fig. 9)
------------------------
The *bulk* flow curve (simple shear, :mod:`epmflow.analysis.flowcurve`) is inverted,
``shear_rate_bulk(sigma)``, and applied to the measured streamline stress ``sigma(y)`` of a
channel run; the predicted velocity integrates that rate from the walls with the streamline
formula of the simulation (:func:`epmflow.hooks.convection.line_velocity`), so measured and
predicted velocities are integrated alike.

Fluidity diffusion (Fig. 10)
----------------------------
The paper's eq. ``fluidity_diffusion``,

.. math::  \xi^2 f''(y) - \left(f(y) - f_{\mathrm{bulk}}[\sigma(y)]\right) = 0,

is solved on the row positions with Dirichlet values at the first and last rows ("the
fluidity at a point close to the wall set to the value measured in simulations"; with the
measured values at both ends the paper's symmetry condition ``f(0) = f(L_y)`` holds for a
symmetric profile), either with a constant cooperativity length ``xi = xi0`` or with the
power law ``xi = xi0 (|sigma| f tau)^(-1/4)`` (Bocquet et al. 2009); ``xi0`` is fitted by least
squares (:func:`fit_xi0`).

Babel number (Fig. 11)
----------------------
``Ba = (xi |d sigma / dy| / (|sigma| - sigma_d))^2`` where ``|sigma| > sigma_d`` (the paper's
estimate, to leading order, of the relative deviation ``delta f / f`` from the bulk fluidity),
compared with the measured ``(f - f_bulk) / f`` (:func:`collect_babel`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy import stats
from scipy.interpolate import PchipInterpolator
from scipy.linalg import solve_banded
from scipy.optimize import least_squares

from .flowcurve import fit_herschel_bulkley

__all__ = [
    "bulk_shear_rate",
    "bulk_plateau",
    "bulk_prediction",
    "solve_fluidity",
    "power_law_xi",
    "PowerLawXi",
    "fit_xi0",
    "fit_channel_xi0",
    "XiFit",
    "babel_number",
    "relative_deviation",
    "collect_babel",
    "plastic_fraction_vs_fluidity",
]

METHODS = ("interpolate", "hb")
DEPARTURE_TOLERANCE = 0.3  # Fig. 14: relative departure of plastic fraction / fluidity


# --------------------------------------------------------------------------------------------
# inverse bulk flow curve
# --------------------------------------------------------------------------------------------
class _InverseFlowCurve:
    """``|sigma| -> shear rate`` of a flow curve; ``sigma_d`` its plateau (rate 0 below)."""

    def __init__(self, flowcurve_ds: xr.Dataset, method: str, band: float):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {method!r}")
        self.method = method
        if method == "hb":
            a = flowcurve_ds.attrs
            try:
                sd, tau, n = float(a["hb_sigma_d"]), float(a["hb_tau_hb"]), float(a["hb_n"])
            except KeyError as err:
                raise ValueError(f"method 'hb' needs the flow curve's Herschel-Bulkley attrs "
                                 f"(missing {err.args[0]!r})") from None
            if band != 0.0:
                rate, stress = _flow_curve_points(flowcurve_ds, band)
                fit = fit_herschel_bulkley(rate, stress, a.get("hb_rate_min"),
                                           a.get("hb_rate_max"))
                sd, tau, n = fit.sigma_d, fit.tau_hb, fit.n
            self.sigma_d, self.tau_hb, self.n = sd, tau, n
        else:
            rate, stress = _flow_curve_points(flowcurve_ds, band)
            log_r, log_s = np.log(rate), np.log(stress)
            self.sigma_d = float(stress[0])
            self.stress_max = float(stress[-1])
            self._pchip = PchipInterpolator(log_s, log_r, extrapolate=False)
            self._log_r_end = float(log_r[-1])
            self._log_s_end = float(log_s[-1])
            self._tail = float((log_r[-1] - log_r[-2]) / (log_s[-1] - log_s[-2]))

    def __call__(self, magnitude: np.ndarray) -> np.ndarray:
        s = np.asarray(magnitude, dtype=float)
        out = np.where(np.isnan(s), np.nan, 0.0)
        if self.method == "hb":
            flowing = s > self.sigma_d
            out[flowing] = (s[flowing] / self.sigma_d - 1.0) ** (1.0 / self.n) / self.tau_hb
            return out
        inside = (s >= self.sigma_d) & (s <= self.stress_max)
        above = s > self.stress_max
        out[inside] = np.exp(self._pchip(np.log(s[inside])))
        out[above] = np.exp(self._log_r_end + self._tail * (np.log(s[above]) - self._log_s_end))
        return out


def _flow_curve_points(flowcurve_ds: xr.Dataset, band: float) -> tuple[np.ndarray, np.ndarray]:
    """The finite points ``(rate, stress + band * stress_sem)`` with rate, stress > 0,
    checked to be strictly increasing in both."""
    rate = np.asarray(flowcurve_ds["shear_rate"].values, dtype=float)
    stress = np.asarray(flowcurve_ds["stress"].values, dtype=float)
    if band != 0.0:
        stress = stress + band * np.asarray(flowcurve_ds["stress_sem"].values, dtype=float)
    keep = np.isfinite(rate) & np.isfinite(stress) & (rate > 0) & (stress > 0)
    rate, stress = rate[keep], stress[keep]
    if rate.size < 2:
        raise ValueError("the flow curve needs at least 2 finite points with rate, stress > 0")
    if np.any(np.diff(rate) <= 0):
        raise ValueError("the flow curve's shear_rate coordinate must be strictly increasing")
    bad = np.flatnonzero(np.diff(stress) <= 0)
    if bad.size:
        pairs = ", ".join(f"{rate[i]:g} -> {rate[i + 1]:g}" for i in bad[:5])
        raise ValueError(f"non-monotonic flow curve (band = {band:g}): the stress must increase "
                         f"with the shear rate, but it does not between the rates {pairs}; "
                         "it cannot be inverted")
    return rate, stress


def bulk_shear_rate(flowcurve_ds: xr.Dataset, sigma: float | np.ndarray,
                    method: str = "interpolate", band: float = 0.0) -> np.ndarray:
    r"""Inverse bulk flow curve: the shear rate of homogeneous flow at shear stress ``sigma``.

    Odd in ``sigma``: the rate has the sign of ``sigma`` and is computed from ``|sigma|``.

    Parameters
    ----------
    flowcurve_ds : xr.Dataset
        Flow curve: coordinate ``shear_rate`` (increasing), ``stress`` and ``stress_sem``
        (dim ``shear_rate``); for ``method="hb"`` the attrs ``hb_sigma_d``, ``hb_tau_hb``,
        ``hb_n``.
    sigma : array_like, shape (...)
        Shear stresses [sigma_y].
    method : {"interpolate", "hb"}
        ``"interpolate"``: monotone (PCHIP) interpolation of ``log(rate)`` against
        ``log(stress)`` through the points. The plateau ``sigma_d`` is the stress of the
        lowest-rate point and the rate is 0 for ``|sigma| < sigma_d``: the inverse jumps from
        0 to the lowest measured rate at ``sigma_d``, so that rate is the resolution of the
        plateau. Above the highest point: the power law through the last two points.
        ``"hb"``: the inverse of ``sigma = sigma_d (1 + (tau_hb rate)^n)``,
        ``rate = (|sigma| / sigma_d - 1)^(1/n) / tau_hb`` (0 below ``sigma_d``).
    band : float
        Shift every point's stress by ``band * stress_sem`` before inverting (``band = -1,
        +1`` give the uncertainty band; a lower stress gives a higher rate). With ``"hb"`` and
        ``band != 0`` the shifted points are refitted with
        :func:`~epmflow.analysis.flowcurve.fit_herschel_bulkley` (in the window
        ``hb_rate_min``-``hb_rate_max`` of the attrs).

    Returns
    -------
    np.ndarray, shape of ``sigma``
        Shear rates [1/tau]; NaN where ``sigma`` is NaN.

    Raises
    ------
    ValueError
        For a non-monotonic flow curve (the stress must increase with the rate), an unknown
        method, or missing attrs.
    """
    sigma = np.asarray(sigma, dtype=float)
    inverse = _InverseFlowCurve(flowcurve_ds, method, float(band))
    return np.sign(sigma) * inverse(np.abs(sigma))


def bulk_plateau(flowcurve_ds: xr.Dataset, method: str = "interpolate",
                 band: float = 0.0) -> float:
    """The plateau (dynamic yield stress) ``sigma_d`` of the bulk flow curve [sigma_y].

    ``"interpolate"``: the stress of the lowest-rate point (shifted by ``band * stress_sem``);
    ``"hb"``: ``hb_sigma_d`` (see :func:`bulk_shear_rate`).
    """
    return float(_InverseFlowCurve(flowcurve_ds, method, float(band)).sigma_d)


# --------------------------------------------------------------------------------------------
# bulk prediction of a channel run
# --------------------------------------------------------------------------------------------
def inert_rows(channel_ds: xr.Dataset) -> np.ndarray:
    """Rows that are not bulk material: the wall rows with ``walls = "centre"``."""
    n = channel_ds.sizes["y"]
    inert = np.zeros(n, dtype=bool)
    if channel_ds.attrs.get("walls", "boundary") == "centre":
        inert[[0, -1]] = True
    return inert


def _streamline_velocity(rate: np.ndarray, walls: str) -> np.ndarray:
    from ..hooks.convection import line_velocity, streamline_coefficients

    rate = np.ascontiguousarray(rate, dtype=np.float64)
    v = np.empty_like(rate)
    line_velocity(rate, streamline_coefficients(rate.size, walls), 0.0, v)
    return v


def _level_crossings(y: np.ndarray, s: np.ndarray, level: float) -> list[float]:
    """Positions where the piecewise-linear ``s(y)`` crosses ``level``."""
    d = s - level
    out = []
    for i in range(d.size - 1):
        a, b = d[i], d[i + 1]
        if not (np.isfinite(a) and np.isfinite(b)) or a == b:
            continue
        if a == 0.0:
            out.append(float(y[i]))
        elif a * b < 0.0 or b == 0.0:
            out.append(float(y[i] - a * (y[i + 1] - y[i]) / (b - a)))
    return out


def _plug(y: np.ndarray, stress: np.ndarray, sigma_d: float, walls: str,
          width: float) -> tuple[float, float]:
    """Half width and centre of ``|stress| <= sigma_d`` (linear interpolation of the signed
    stress between rows, exact for a linear profile)."""
    lower_wall = 0.5 if walls == "centre" else 0.0
    crossings = (_level_crossings(y, stress, sigma_d)
                 + _level_crossings(y, stress, -sigma_d))
    finite = np.isfinite(stress)
    if not crossings:
        if finite.any() and np.all(np.abs(stress[finite]) <= sigma_d):
            return 0.5 * width, lower_wall + 0.5 * width
        return 0.0, float("nan")
    lo, hi = min(crossings), max(crossings)
    if len(crossings) == 1:  # the plug reaches a wall
        c = crossings[0]
        inside_below = np.abs(stress[finite][0]) <= sigma_d
        lo, hi = (lower_wall, c) if inside_below else (c, lower_wall + width)
    return 0.5 * (hi - lo), 0.5 * (hi + lo)


def bulk_prediction(channel_ds: xr.Dataset, flowcurve_ds: xr.Dataset,
                    method: str = "interpolate") -> xr.Dataset:
    """Profiles predicted by the bulk flow curve applied to the measured stress (Fig. 9).

    Parameters
    ----------
    channel_ds : xr.Dataset
        Channel run: coordinate ``y`` (N,), ``line_stress_xy`` (N,), attrs ``walls`` and
        optionally ``channel_width``, ``grad_p``, ``wall_stress``.
    flowcurve_ds : xr.Dataset
        Bulk flow curve (see :func:`bulk_shear_rate`).
    method : {"interpolate", "hb"}
        Inversion of the flow curve (see :func:`bulk_shear_rate`).

    Returns
    -------
    xr.Dataset
        Dim ``y`` (N,): ``shear_rate_bulk`` [1/tau] (sign of the stress), ``fluidity_bulk``
        (``rate / stress``, NaN where the stress is 0) and ``velocity_bulk`` [a/tau], each
        with ``*_lower`` and ``*_upper`` from the flow curve's stresses shifted by -1 and +1
        standard error (``*_lower``: the lower stresses, hence the *larger* rates and speeds).
        0-d: ``plug_half_width`` [a] (half the width of ``|stress| <= sigma_d``, linear
        interpolation of the stress between rows), ``plug_centre`` [a], ``flow_rate_bulk``
        (and bands) [a^2/tau]: ``sum_j velocity_bulk_j seg_j`` with ``seg_j`` the row's length
        inside the medium.

    Notes
    -----
    The velocity is :func:`epmflow.hooks.convection.line_velocity` of the predicted row
    rates: zero on both walls, ``v_j = sum_{i<j} r_i seg_i + r_j part_j - (sum_i r_i seg_i /
    width) pos_j``. With ``walls = "centre"`` the first and last rows are plastically inert
    wall rows: they are not bulk material, their predicted rate (and fluidity) is set to 0,
    as the simulation's streamline velocity gets no plastic rate from them.
    """
    walls = channel_ds.attrs.get("walls", "boundary")
    y = np.asarray(channel_ds["y"].values, dtype=float)
    stress = np.asarray(channel_ds["line_stress_xy"].values, dtype=float)
    inert = inert_rows(channel_ds)
    from ..hooks.convection import streamline_coefficients

    seg = streamline_coefficients(y.size, walls).seg
    width = float(channel_ds.attrs.get("channel_width", seg.sum()))

    variables: dict = {}
    flow_rates = {}
    for suffix, band in (("", 0.0), ("_lower", -1.0), ("_upper", 1.0)):
        inverse = _InverseFlowCurve(flowcurve_ds, method, band)
        rate = np.sign(stress) * inverse(np.abs(stress))
        rate[inert] = 0.0
        with np.errstate(invalid="ignore", divide="ignore"):
            fluidity = np.where(stress != 0.0, rate / stress, np.nan)
        velocity = _streamline_velocity(rate, walls)
        where = {"": "", "_lower": " (flow-curve stresses - 1 s.e.)",
                 "_upper": " (flow-curve stresses + 1 s.e.)"}[suffix]
        variables["shear_rate_bulk" + suffix] = ("y", rate, {
            "units": "1/tau", "long_name": "bulk flow curve's shear rate at the local stress"
                                           + where})
        variables["fluidity_bulk" + suffix] = ("y", fluidity, {
            "units": "1/(sigma_y tau)", "long_name": "bulk fluidity at the local stress" + where})
        variables["velocity_bulk" + suffix] = ("y", velocity, {
            "units": "a/tau", "long_name": "streamline velocity integrated from the walls "
                                           "with the bulk shear rate" + where})
        flow_rates[suffix] = float(np.sum(velocity * seg))
        if suffix == "":
            sigma_d = inverse.sigma_d
    half, centre = _plug(y, stress, sigma_d, walls, width)
    for suffix, q in flow_rates.items():
        variables["flow_rate_bulk" + suffix] = ((), q, {
            "units": "a^2/tau", "long_name": "flow rate of the bulk prediction per unit depth"
                                             + {"": "", "_lower": " (lower band)",
                                                "_upper": " (upper band)"}[suffix]})
    variables["plug_half_width"] = ((), half, {
        "units": "a", "long_name": "half width of the region |line_stress_xy| <= sigma_d"})
    variables["plug_centre"] = ((), centre, {
        "units": "a", "long_name": "centre of the region |line_stress_xy| <= sigma_d"})
    coord = channel_ds["y"]
    ds = xr.Dataset(variables, coords={"y": ("y", y, dict(coord.attrs) or {
        "units": "a", "long_name": "row centre"})})
    ds.attrs.update(
        kind="bulk_prediction", method=method, sigma_d=float(sigma_d), walls=walls,
        channel_width=width,
        **{k: channel_ds.attrs[k] for k in ("grad_p", "wall_stress") if k in channel_ds.attrs},
        band="*_lower / *_upper: flow-curve stresses shifted by -1 / +1 standard error",
    )
    return ds


# --------------------------------------------------------------------------------------------
# fluidity diffusion equation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PowerLawXi:
    """``xi(f) = xi0 max(|sigma f|, floor)^(-1/4)``: the cooperativity length of Bocquet et
    al. (2009) with the local shear rate ``sigma f`` (tau = 1)."""

    xi0: float
    sigma: np.ndarray | float
    floor: float = 1e-12

    def _rate(self, f: np.ndarray) -> np.ndarray:
        return np.abs(np.asarray(self.sigma, dtype=float) * np.asarray(f, dtype=float))

    def __call__(self, f: np.ndarray) -> np.ndarray:
        """Shape of ``f`` (N,) [a]."""
        return self.xi0 * np.maximum(self._rate(f), self.floor) ** -0.25

    def derivative(self, f: np.ndarray) -> np.ndarray:
        """``d xi_i / d f_i`` (N,): ``-xi / (4 f)`` above the floor, 0 below."""
        f = np.asarray(f, dtype=float)
        above = self._rate(f) > self.floor
        with np.errstate(divide="ignore", invalid="ignore"):
            d = -0.25 * self(f) / f
        return np.where(above, d, 0.0)


def power_law_xi(xi0: float, sigma: float | np.ndarray, floor: float = 1e-12) -> PowerLawXi:
    """The callable ``f -> xi0 * max(|sigma * f|, floor) ** -0.25`` for :func:`solve_fluidity`.

    Parameters
    ----------
    xi0 : float
        Prefactor [a tau^(-1/4)].
    sigma : float or array_like, shape (N,)
        Local shear stress on the rows [sigma_y].
    floor : float
        Lower bound on the shear rate ``|sigma f|`` [1/tau] (no division by zero where the
        stress or the fluidity vanishes).
    """
    return PowerLawXi(float(xi0), np.asarray(sigma, dtype=float), float(floor))


def _spacing(y: np.ndarray) -> float:
    if y.ndim != 1 or y.size < 3:
        raise ValueError("y must be 1-d with at least 3 points")
    d = np.diff(y)
    h = float(d.mean())
    if h <= 0 or not np.allclose(d, h, rtol=1e-8, atol=0.0):
        raise ValueError("y must be increasing with a uniform spacing")
    return h


def _tridiagonal(c: np.ndarray, diag: np.ndarray) -> np.ndarray:
    """Banded form (l = u = 1) of the interior operator: row i has ``c_i`` off the diagonal
    and ``diag_i`` on it."""
    m = diag.size
    ab = np.zeros((3, m))
    ab[0, 1:] = c[:-1]
    ab[1] = diag
    ab[2, :-1] = c[1:]
    return ab


XiLike = float | np.ndarray | Callable[[np.ndarray], np.ndarray]


def solve_fluidity(y: np.ndarray, f_bulk: float | np.ndarray, xi: XiLike,
                   f_wall: float | Sequence[float], *, rtol: float = 1e-12,
                   max_iter: int = 50) -> np.ndarray:
    r"""Solve the fluidity diffusion equation ``xi^2 f'' - (f - f_bulk) = 0`` (eq.
    fluidity_diffusion) with Dirichlet values at the first and last points.

    Second-order central differences on the uniform grid ``y``; the interior equations form a
    tridiagonal system (:func:`scipy.linalg.solve_banded`).

    Parameters
    ----------
    y : array_like, shape (N,)
        Positions (uniform spacing h, N >= 3) [a].
    f_bulk : float or array_like, shape (N,)
        Bulk fluidity ``f_bulk[sigma(y)]`` (finite; below the plateau it is 0).
    xi : float, array_like of shape (N,), or callable
        Cooperativity length [a]: a constant, a profile, or a local function ``xi(f) -> (N,)``
        of the fluidity profile (``xi(f)_i`` depending on ``f_i`` only), e.g.
        :func:`power_law_xi`. A callable is solved by Newton iterations (tridiagonal
        Jacobian; ``d xi / d f`` from its ``derivative`` method when it has one, else central
        finite differences), with a backtracking line search, started from the solution with
        ``xi`` frozen at ``f_bulk``.
    f_wall : float or pair of floats
        Values at the first and last points (one value for both, or ``(first, last)``): the
        fluidity next to the wall fixed to the measured one.
    rtol : float
        Newton: stop when the step's largest component is below ``rtol * max |f|``.
    max_iter : int
        Newton: the most iterations.

    Returns
    -------
    np.ndarray, shape (N,)
        The fluidity profile ``f`` (``f[0]``, ``f[-1]`` the wall values).

    Raises
    ------
    ValueError
        Non-uniform ``y``, non-finite inputs, wrong shapes.
    RuntimeError
        Newton did not converge in ``max_iter`` iterations.
    """
    y = np.asarray(y, dtype=float)
    h = _spacing(y)
    n = y.size
    fb = np.broadcast_to(np.asarray(f_bulk, dtype=float), (n,)).copy()
    fw = np.broadcast_to(np.asarray(f_wall, dtype=float), (2,))
    if not (np.all(np.isfinite(fb)) and np.all(np.isfinite(fw))):
        raise ValueError("f_bulk and f_wall must be finite (use 0 for the bulk fluidity "
                         "below the plateau)")

    def linear(xi_values: np.ndarray) -> np.ndarray:
        c = (np.asarray(xi_values, dtype=float)[1:-1] / h) ** 2
        rhs = -fb[1:-1].copy()
        rhs[0] -= c[0] * fw[0]
        rhs[-1] -= c[-1] * fw[1]
        f = np.empty(n)
        f[0], f[-1] = fw
        f[1:-1] = solve_banded((1, 1), _tridiagonal(c, -2.0 * c - 1.0), rhs)
        return f

    if not callable(xi):
        xi_values = np.broadcast_to(np.asarray(xi, dtype=float), (n,))
        if not np.all(np.isfinite(xi_values)):
            raise ValueError("xi must be finite")
        return linear(xi_values)

    def derivative(f: np.ndarray) -> np.ndarray:
        if hasattr(xi, "derivative"):
            return np.asarray(xi.derivative(f), dtype=float)
        eps = 1e-6 * np.maximum(np.abs(f), 1e-6 * max(float(np.max(np.abs(f))), 1e-300))
        return (np.asarray(xi(f + eps)) - np.asarray(xi(f - eps))) / (2.0 * eps)

    def residual(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(xi(f), dtype=float)
        lap = f[:-2] - 2.0 * f[1:-1] + f[2:]
        return (x[1:-1] / h) ** 2 * lap - f[1:-1] + fb[1:-1], x, lap

    f = linear(np.asarray(xi(fb), dtype=float))
    res, x, lap = residual(f)
    step_size = float("inf")
    for _ in range(max_iter):
        c = (x[1:-1] / h) ** 2
        diag = -2.0 * c - 1.0 + 2.0 * x[1:-1] * derivative(f)[1:-1] * lap / h**2
        step = solve_banded((1, 1), _tridiagonal(c, diag), -res)
        scale = max(float(np.max(np.abs(f))), 1e-300)
        step_size = float(np.max(np.abs(step))) / scale
        if not np.isfinite(step_size):
            break
        if step_size <= rtol:
            f[1:-1] += step
            return f
        norm = float(np.linalg.norm(res))
        alpha = 1.0
        while True:
            trial = f.copy()
            trial[1:-1] += alpha * step
            new_res, new_x, new_lap = residual(trial)
            new_norm = float(np.linalg.norm(new_res))
            if new_norm <= (1.0 - 1e-4 * alpha) * norm or alpha < 1e-3:
                break
            alpha *= 0.5
        f, res, x, lap = trial, new_res, new_x, new_lap
    raise RuntimeError(f"solve_fluidity: Newton iterations did not converge in {max_iter} "
                       f"iterations (last relative step {step_size:.3g}, tolerance {rtol:g})")


# --------------------------------------------------------------------------------------------
# fit of the cooperativity length
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class XiFit:
    """Least-squares fit of ``xi0`` of the fluidity diffusion equation (see :func:`fit_xi0`).

    ``predicted[k]`` (shape of ``y[k]``) is the solution at the fitted ``xi0`` for profile
    ``k``; ``y`` and ``f_bulk`` are the positions and bulk fluidities it was solved with.
    """

    xi0: float
    xi0_err: float
    form: str
    rms_residual: float
    n_points: int
    predicted: list
    y: list
    f_bulk: list

    def xi(self, sigma=None) -> float | PowerLawXi:
        """The fitted cooperativity length (a number, or :func:`power_law_xi` of ``sigma``)."""
        return self.xi0 if self.form == "constant" else power_law_xi(self.xi0, sigma)

    def attrs(self) -> dict:
        """As Dataset attributes (``xi_xi0``, ``xi_xi0_err``, ...)."""
        law = ("xi = xi0" if self.form == "constant"
               else "xi = xi0 * (|stress| * fluidity * tau)**(-1/4)")
        return {"xi_xi0": self.xi0, "xi_xi0_err": self.xi0_err, "xi_form": self.form,
                "xi_law": law, "xi_rms_residual": self.rms_residual,
                "xi_n_points": self.n_points, "xi_n_profiles": len(self.predicted)}


def _per_profile(value, n: int, several: bool, name: str) -> list:
    """One entry per profile: ``value`` itself for a single profile, else a list of ``n``."""
    if not several:
        return [value]
    if value is None:
        return [None] * n
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ValueError(f"{name}: give a list with one entry per profile ({n})")
    return list(value)


ArrayOrList = np.ndarray | Sequence[np.ndarray]


def fit_xi0(y: ArrayOrList, f_measured: ArrayOrList, f_bulk: ArrayOrList,
            form: str = "constant", sigma: ArrayOrList | None = None, f_wall=None,
            weights: ArrayOrList | None = None, xi0_guess: float = 0.5) -> XiFit:
    r"""Fit the cooperativity length ``xi0`` of :func:`solve_fluidity` to measured fluidities.

    Parameters
    ----------
    y : array_like, shape (N,), or list of them
        Row positions of each profile (uniform spacing) [a].
    f_measured : array_like, shape (N,), or list of them
        Measured fluidity profiles; several profiles (a list, of possibly different lengths)
        are fitted with one common ``xi0``. Non-finite interior values are left out of the
        fit.
    f_bulk : array_like, shape (N,), or list of them
        Bulk fluidity on the same rows (finite; 0 below the plateau).
    form : {"constant", "power"}
        ``xi = xi0`` or ``xi = xi0 (|sigma| f)^(-1/4)`` (:func:`power_law_xi`).
    sigma : array_like, shape (N,), or list of them
        Local shear stress; required for ``form="power"``.
    f_wall : float, pair, or list of them, optional
        Dirichlet values of each profile; default the measured first and last values.
    weights : array_like, shape (N,), or list of them, optional
        Residual weights (e.g. ``1 / sem``); default 1.
    xi0_guess : float
        Starting value [a].

    Returns
    -------
    XiFit
        ``xi0`` and ``xi0_err`` (``cov = s^2 / (J^T J)`` in ``log xi0``, ``s^2 = sum r^2 /
        (n_points - 1)``, propagated to ``xi0``); ``rms_residual`` the root mean square of the
        (weighted) residuals ``f_predicted - f_measured`` over the ``n_points`` interior points
        fitted (the Dirichlet points are fixed, not fitted).

    Notes
    -----
    ``log xi0`` is optimised with :func:`scipy.optimize.least_squares`.
    """
    if form not in ("constant", "power"):
        raise ValueError(f"form must be 'constant' or 'power', not {form!r}")
    several = isinstance(f_measured, list | tuple) and np.ndim(f_measured[0]) == 1
    n_prof = len(f_measured) if several else 1
    fms = [np.asarray(v, dtype=float) for v in _per_profile(f_measured, n_prof, several,
                                                             "f_measured")]
    ys = [np.asarray(v, dtype=float) for v in _per_profile(y, n_prof, several, "y")]
    fbs = [np.broadcast_to(np.asarray(v, dtype=float), fm.shape)
           for v, fm in zip(_per_profile(f_bulk, n_prof, several, "f_bulk"), fms, strict=True)]
    if form == "power" and sigma is None:
        raise ValueError("form='power' needs the local stress sigma")
    sigmas = _per_profile(sigma, n_prof, several, "sigma")
    walls = [(fm[0], fm[-1]) if w is None else w
             for w, fm in zip(_per_profile(f_wall, n_prof, several, "f_wall"), fms, strict=True)]
    ws = [np.ones_like(fm) if w is None else np.broadcast_to(np.asarray(w, float), fm.shape)
          for w, fm in zip(_per_profile(weights, n_prof, several, "weights"), fms, strict=True)]
    masks = []
    for yk, fm in zip(ys, fms, strict=True):
        if yk.shape != fm.shape:
            raise ValueError("y and f_measured must have the same shape for each profile")
        m = np.isfinite(fm)
        m[[0, -1]] = False
        masks.append(m)
    n_points = int(sum(int(m.sum()) for m in masks))
    if n_points < 2:
        raise ValueError("fit_xi0 needs at least 2 finite interior points")

    def predict(xi0: float) -> list[np.ndarray]:
        out = []
        for yk, fb, sk, wk in zip(ys, fbs, sigmas, walls, strict=True):
            xi = xi0 if form == "constant" else power_law_xi(xi0, sk)
            out.append(solve_fluidity(yk, fb, xi, wk))
        return out

    def resid(theta: np.ndarray) -> np.ndarray:
        pred = predict(math.exp(float(theta[0])))
        return np.concatenate([(w * (p - fm))[m]
                               for p, fm, w, m in zip(pred, fms, ws, masks, strict=True)])

    sol = least_squares(resid, x0=[math.log(xi0_guess)], method="trf", x_scale=[1.0],
                        bounds=([math.log(1e-8)], [math.log(1e8)]), xtol=1e-12, ftol=1e-12,
                        gtol=1e-12)
    xi0 = math.exp(float(sol.x[0]))
    jtj = float(sol.jac[:, 0] @ sol.jac[:, 0])
    s2 = 2.0 * float(sol.cost) / max(1, n_points - 1)
    xi0_err = xi0 * math.sqrt(s2 / jtj) if jtj > 0 else float("nan")
    return XiFit(xi0=xi0, xi0_err=float(xi0_err), form=form,
                 rms_residual=float(np.sqrt(np.mean(sol.fun**2))), n_points=n_points,
                 predicted=predict(xi0), y=ys, f_bulk=[np.array(fb) for fb in fbs])


# --------------------------------------------------------------------------------------------
# Babel number and the measured deviations
# --------------------------------------------------------------------------------------------
def babel_number(y: np.ndarray, sigma: np.ndarray, xi: float | np.ndarray,
                 sigma_d: float) -> np.ndarray:
    r"""The Babel number ``Ba = (xi |d sigma / dy| / (|sigma| - sigma_d))^2`` (Appendix
    "Estimation of the deviations due to bulk cooperativity").

    Parameters
    ----------
    y : array_like, shape (N,)
        Positions [a].
    sigma : array_like, shape (N,)
        Shear stress profile [sigma_y]; its derivative by :func:`numpy.gradient`.
    xi : float or array_like, shape (N,)
        Cooperativity length [a].
    sigma_d : float
        Plateau of the bulk flow curve [sigma_y].

    Returns
    -------
    np.ndarray, shape (N,)
        ``Ba`` where ``|sigma| > sigma_d``, NaN elsewhere.
    """
    y = np.asarray(y, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    grad = np.gradient(sigma, y)
    excess = np.abs(sigma) - sigma_d
    out = np.full(sigma.shape, np.nan)
    ok = excess > 0
    xi = np.broadcast_to(np.asarray(xi, dtype=float), sigma.shape)
    out[ok] = (xi[ok] * np.abs(grad[ok]) / excess[ok]) ** 2
    return out


def relative_deviation(f: np.ndarray, f_bulk: np.ndarray) -> np.ndarray:
    """The relative deviation ``delta f / f = (f - f_bulk) / f`` of the local fluidity from the
    bulk one (the paper's definition, with ``f`` the local fluidity; to leading order in
    ``delta f`` it equals ``(f - f_bulk) / f_bulk``).

    Parameters
    ----------
    f, f_bulk : array_like, shape (N,)

    Returns
    -------
    np.ndarray, shape (N,)
        NaN where either is not finite or ``f <= 0``.
    """
    f = np.asarray(f, dtype=float)
    fb = np.asarray(f_bulk, dtype=float)
    f, fb = np.broadcast_arrays(f, fb)
    ok = np.isfinite(f) & np.isfinite(fb) & (f > 0)
    out = np.full(f.shape, np.nan)
    out[ok] = (f[ok] - fb[ok]) / f[ok]
    return out


def _many(ds) -> list[xr.Dataset]:
    return [ds] if isinstance(ds, xr.Dataset) else list(ds)


def _point_dataset(columns: dict, attrs: dict) -> xr.Dataset:
    return xr.Dataset({k: ("point", np.asarray(v, dtype=float), {"units": u, "long_name": ln})
                       for k, (v, u, ln) in columns.items()}, attrs=attrs)


def collect_babel(channel_datasets: Sequence[xr.Dataset] | xr.Dataset, flowcurve_ds: xr.Dataset,
                  xi0: float, form: str = "constant",
                  method: str = "interpolate") -> xr.Dataset:
    """Babel number and measured relative deviation of every flowing row (Fig. 11).

    Parameters
    ----------
    channel_datasets : xr.Dataset or sequence of them
        Channel runs (``y``, ``line_stress_xy``, ``fluidity``; attrs ``channel_width``,
        ``wall_stress``).
    flowcurve_ds : xr.Dataset
        Bulk flow curve: ``f_bulk`` and ``sigma_d`` (see :func:`bulk_shear_rate`).
    xi0 : float
        Cooperativity length (the paper sets ``xi0 = 0.037``) [a].
    form : {"constant", "power"}
        ``xi = xi0``, or ``xi0 (|sigma| f)^(-1/4)`` with ``f`` the measured fluidity.
    method : {"interpolate", "hb"}
        Inversion of the flow curve.

    Returns
    -------
    xr.Dataset
        Dim ``point`` (every row with ``|sigma| > sigma_d`` of every run; with ``walls =
        "centre"`` the inert wall rows left out): ``babel``, ``relative_deviation``
        (:func:`relative_deviation`), ``stress``, ``y``, ``channel_width``, ``wall_stress``,
        ``run`` (index of the run). Attrs: ``spearman_rho``, ``spearman_pvalue`` (rank
        correlation of ``babel`` and ``relative_deviation`` over the finite points),
        ``loglog_slope``, ``loglog_intercept``, ``loglog_n_points`` (least squares of
        ``log relative_deviation`` on ``log babel`` where both are positive), ``xi0``,
        ``xi_form``, ``sigma_d``.
    """
    if form not in ("constant", "power"):
        raise ValueError(f"form must be 'constant' or 'power', not {form!r}")
    sigma_d = bulk_plateau(flowcurve_ds, method)
    cols: dict[str, list] = {k: [] for k in ("babel", "relative_deviation", "stress", "y",
                                             "channel_width", "wall_stress", "run")}
    for k, ds in enumerate(_many(channel_datasets)):
        y = np.asarray(ds["y"].values, dtype=float)
        sigma = np.asarray(ds["line_stress_xy"].values, dtype=float)
        f = np.asarray(ds["fluidity"].values, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            fb = bulk_shear_rate(flowcurve_ds, sigma, method) / sigma
        xi = xi0 if form == "constant" else power_law_xi(xi0, sigma)(f)
        ba = babel_number(y, sigma, xi, sigma_d)
        keep = (np.abs(sigma) > sigma_d) & ~inert_rows(ds)
        n = int(keep.sum())
        cols["babel"].append(ba[keep])
        cols["relative_deviation"].append(relative_deviation(f, fb)[keep])
        cols["stress"].append(sigma[keep])
        cols["y"].append(y[keep])
        cols["channel_width"].append(np.full(n, float(ds.attrs.get("channel_width", np.nan))))
        cols["wall_stress"].append(np.full(n, float(ds.attrs.get("wall_stress", np.nan))))
        cols["run"].append(np.full(n, float(k)))
    data = {k: np.concatenate(v) if v else np.array([]) for k, v in cols.items()}
    ba, dev = data["babel"], data["relative_deviation"]
    finite = np.isfinite(ba) & np.isfinite(dev)
    rho, pvalue = (stats.spearmanr(ba[finite], dev[finite]) if finite.sum() >= 3
                   else (np.nan, np.nan))
    pos = finite & (ba > 0) & (dev > 0)
    if pos.sum() >= 2:
        reg = stats.linregress(np.log(ba[pos]), np.log(dev[pos]))
        slope, intercept = float(reg.slope), float(reg.intercept)
    else:
        slope = intercept = float("nan")
    meta = {
        "babel": ("1", "Babel number (xi |d sigma/dy| / (|sigma| - sigma_d))^2"),
        "relative_deviation": ("1", "relative deviation (f - f_bulk) / f of the local "
                                    "fluidity"),
        "stress": ("sigma_y", "local shear stress line_stress_xy"),
        "y": ("a", "row centre"),
        "channel_width": ("a", "distance between the walls"),
        "wall_stress": ("sigma_y", "shear stress at the walls"),
        "run": ("1", "index of the channel run"),
    }
    attrs = {"kind": "babel", "xi0": float(xi0), "xi_form": form, "sigma_d": sigma_d,
             "method": method, "spearman_rho": float(rho), "spearman_pvalue": float(pvalue),
             "loglog_slope": slope, "loglog_intercept": intercept,
             "loglog_n_points": int(pos.sum())}
    return _point_dataset({k: (data[k], *meta[k]) for k in meta}, attrs)


def plastic_fraction_vs_fluidity(
        channel_datasets: Sequence[xr.Dataset] | xr.Dataset) -> xr.Dataset:
    """Time-averaged plastic fraction of each row against its fluidity (Fig. 14).

    The paper finds the plastic fraction proportional to the fluidity, with discrepancies at
    low fluidity (in the plug).

    Parameters
    ----------
    channel_datasets : xr.Dataset or sequence of them
        Channel runs (``fluidity``, ``line_plastic_fraction``).

    Returns
    -------
    xr.Dataset
        Dim ``point`` (every row with finite fluidity and plastic fraction; with ``walls =
        "centre"`` the inert wall rows left out): ``fluidity``, ``plastic_fraction``,
        ``ratio`` (plastic fraction / fluidity, NaN where the fluidity is <= 0), ``y``,
        ``channel_width``, ``wall_stress``, ``run``. Attrs: ``median_ratio``, the median ratio
        over the points with fluidity above the median fluidity (of the points with positive
        fluidity); ``departure_fluidity``, the largest fluidity among the points whose ratio
        departs from ``median_ratio`` by more than 30 % (every point above it is within 30 %;
        NaN if none departs); ``departure_tolerance`` (0.3); ``n_departing``.
    """
    cols: dict[str, list] = {k: [] for k in ("fluidity", "plastic_fraction", "y",
                                             "channel_width", "wall_stress", "run")}
    for k, ds in enumerate(_many(channel_datasets)):
        f = np.asarray(ds["fluidity"].values, dtype=float)
        pf = np.asarray(ds["line_plastic_fraction"].values, dtype=float)
        keep = np.isfinite(f) & np.isfinite(pf) & ~inert_rows(ds)
        n = int(keep.sum())
        cols["fluidity"].append(f[keep])
        cols["plastic_fraction"].append(pf[keep])
        cols["y"].append(np.asarray(ds["y"].values, dtype=float)[keep])
        cols["channel_width"].append(np.full(n, float(ds.attrs.get("channel_width", np.nan))))
        cols["wall_stress"].append(np.full(n, float(ds.attrs.get("wall_stress", np.nan))))
        cols["run"].append(np.full(n, float(k)))
    data = {k: np.concatenate(v) if v else np.array([]) for k, v in cols.items()}
    f, pf = data["fluidity"], data["plastic_fraction"]
    positive = f > 0
    ratio = np.full(f.shape, np.nan)
    ratio[positive] = pf[positive] / f[positive]
    median_ratio = departure = float("nan")
    n_departing = 0
    if positive.any():
        fp, rp = f[positive], ratio[positive]
        high = fp > np.median(fp)
        if not high.any():
            high = fp >= np.median(fp)
        median_ratio = float(np.median(rp[high]))
        departs = np.abs(rp / median_ratio - 1.0) > DEPARTURE_TOLERANCE
        n_departing = int(departs.sum())
        if departs.any():
            departure = float(fp[departs].max())
    meta = {
        "fluidity": ("1/(sigma_y tau)", "local fluidity"),
        "plastic_fraction": ("1", "time-averaged fraction of plastic blocks on the row"),
        "ratio": ("sigma_y tau", "plastic fraction / fluidity"),
        "y": ("a", "row centre"),
        "channel_width": ("a", "distance between the walls"),
        "wall_stress": ("sigma_y", "shear stress at the walls"),
        "run": ("1", "index of the channel run"),
    }
    data["ratio"] = ratio
    attrs = {"kind": "plastic_fraction_vs_fluidity", "median_ratio": median_ratio,
             "departure_fluidity": departure, "departure_tolerance": DEPARTURE_TOLERANCE,
             "n_departing": n_departing}
    return _point_dataset({k: (data[k], *meta[k]) for k in meta}, attrs)



def fit_channel_xi0(channel_datasets: Sequence[xr.Dataset] | xr.Dataset,
                    flowcurve_ds: xr.Dataset, form: str = "constant",
                    method: str = "interpolate") -> tuple[XiFit, xr.Dataset]:
    """Fit one ``xi0`` to the measured fluidity profiles of channel runs (paper Fig. 10).

    The bulk fluidity of every row is the flow curve's at the row's stress
    (:func:`bulk_prediction`); the measured ``fluidity`` profiles are fitted by
    :func:`fit_xi0` with the measured values of the first and last medium rows as the
    Dirichlet values (the paper's "fluidity at a point close to the wall set to the value
    measured in simulations"); inert wall rows and rows without a finite fluidity are left
    out. Returns the fit and a Dataset along ``point`` (every fitted row of every run):
    ``run``, ``y``, ``stress``, ``fluidity`` (measured), ``fluidity_bulk``, ``fluidity_fit``,
    with the fit's attributes.
    """
    runs = _many(channel_datasets)
    ys, fs, fbs, sigmas = [], [], [], []
    for ds in runs:
        pred = bulk_prediction(ds, flowcurve_ds, method=method)
        keep = ~inert_rows(ds)
        y = ds["y"].values[keep]
        f = np.asarray(ds["fluidity"].values, dtype=float)[keep]
        fb = np.asarray(pred["fluidity_bulk"].values, dtype=float)[keep]
        s = np.abs(np.asarray(ds["line_stress_xy"].values, dtype=float))[keep]
        fb = np.where(np.isfinite(fb), fb, 0.0)
        ys.append(y)
        fs.append(f)
        fbs.append(fb)
        sigmas.append(s)
    fit = fit_xi0(ys, fs, fbs, form=form, sigma=sigmas if form == "power" else None)
    cols = {"run": [], "y": [], "stress": [], "fluidity": [], "fluidity_bulk": [],
            "fluidity_fit": []}
    for k, (y, f, fb, s) in enumerate(zip(ys, fs, fbs, sigmas, strict=True)):
        cols["run"].append(np.full(y.size, k))
        cols["y"].append(y)
        cols["stress"].append(s)
        cols["fluidity"].append(f)
        cols["fluidity_bulk"].append(fb)
        cols["fluidity_fit"].append(np.asarray(fit.predicted[k], dtype=float))
    meta = {"run": ("1", "index of the channel run"), "y": ("a", "row centre"),
            "stress": ("sigma_y", "|line_stress_xy| of the row"),
            "fluidity": ("1/(sigma_y tau)", "measured fluidity of the row"),
            "fluidity_bulk": ("1/(sigma_y tau)", "bulk fluidity at the row's stress"),
            "fluidity_fit": ("1/(sigma_y tau)", "solution of the fluidity diffusion equation "
                                                "with the fitted xi0")}
    ds = xr.Dataset({k: ("point", np.concatenate(v), {"units": meta[k][0],
                                                      "long_name": meta[k][1]})
                     for k, v in cols.items()})
    ds.attrs.update(fit.attrs())
    ds.attrs["kind"] = "fluidity_fit"
    return fit, ds
