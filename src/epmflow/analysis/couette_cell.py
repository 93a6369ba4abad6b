r"""Shear localisation in the wide-gap Couette cell (:mod:`epmflow.protocols.couette_cell`).

Model units: stress in ``sigma_y``, time in ``tau``, lengths in blocks ``a``; radii ``r = R_i +
y`` with ``y`` the distance from the inner wall (the run's ``radius`` coordinate).

Critical radius from the velocity profile (:func:`critical_radius`)
    ``r_c`` is where the time-averaged velocity first falls to ``fraction`` (default 1 %) of the
    inner wall's, linearly interpolated between rows; its error is the batch-means
    standard error over ``n_batches`` stretches of the sampled profiles after the transient
    (each stretch's mean profile gives one ``r_c``). The velocity vanishes at the outer wall
    in any case (it is at rest), so a gap whose outer row still shears (its mean shear rate
    above ``fraction`` of the inner row's) flows everywhere: ``r_c`` is the outer radius and
    ``fully_sheared``. A cell at rest gives ``R_i`` and ``flowing = False``.

Bulk prediction (:func:`bulk_prediction`, :func:`bulk_critical_radius`)
    The simple-shear flow curve applied to the local stress (the channel's
    :func:`epmflow.analysis.cooperativity.bulk_shear_rate`), integrated from the outer wall at
    rest; below the plateau ``sigma_d`` the bulk rate is 0, so the bulk curve gives a sharp
    ``r_c = R_i sqrt(sigma_i / sigma_d)`` (clipped to the gap).

Width of the transition (:func:`transition_width`)
    Beyond the bulk ``r_c`` the bulk rate vanishes; the measured shear rate decays there over a
    length that a local law would make zero. It is measured as the decay length of
    ``|shear_rate_mean|`` over the rows beyond the bulk ``r_c`` (a straight line through
    ``log |rate|``), to compare with the cooperativity length ``xi`` of the fluidity equation
    (:func:`epmflow.analysis.cooperativity.fit_channel_xi0`, which takes cell runs as they are).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from .cooperativity import bulk_plateau, bulk_shear_rate

__all__ = ["CriticalRadius", "critical_radius", "bulk_critical_radius", "bulk_prediction",
           "transition_width", "reference_flow_curve", "cell_summary"]

# docs/flowcurve.md: 32 x 32, the paper's parameters, 4 seeds per rate
_REFERENCE = (
    (1e-4, 0.13394, 0.00006), (3e-4, 0.13635, 0.00007), (1e-3, 0.14367, 0.00007),
    (3e-3, 0.16886, 0.00021), (1e-2, 0.25296, 0.00045), (3e-2, 0.37655, 0.00066),
    (0.1, 0.54452, 0.00058), (0.3, 0.74482, 0.00045), (1.0, 1.18718, 0.00025))


def reference_flow_curve() -> xr.Dataset:
    """The simple-shear flow curve of docs/flowcurve.md (32 x 32 blocks, the paper's
    parameters, 4 seeds per rate) as a flow-curve Dataset (coordinate ``shear_rate``,
    ``stress``, ``stress_sem``): the bulk curve of the Couette cell's docs and tests."""
    rate, stress, sem = (np.array(c) for c in zip(*_REFERENCE, strict=True))
    return xr.Dataset(
        {"stress": ("shear_rate", stress, {"units": "sigma_y", "long_name": "steady stress"}),
         "stress_sem": ("shear_rate", sem, {"units": "sigma_y",
                                            "long_name": "standard error of the stress"})},
        coords={"shear_rate": ("shear_rate", rate, {"units": "1/tau"})},
        attrs={"kind": "flowcurve", "source": "docs/flowcurve.md (32 x 32, 4 seeds)"})


def _radius(ds: xr.Dataset) -> np.ndarray:
    if "radius" not in ds.coords and "radius" not in ds:
        raise ValueError("not a couette_cell run (no radius coordinate)")
    return np.asarray(ds["radius"].values, dtype=float)


def _outer_radius(ds: xr.Dataset) -> float:
    return float(ds.attrs["inner_radius"]) + float(ds.attrs["channel_width"])


def _onset(r: np.ndarray, v: np.ndarray, fraction: float, r_outer: float) -> float:
    """First radius where ``v`` falls to ``fraction`` of ``v[0]`` (interpolated)."""
    level = fraction * v[0]
    below = np.nonzero(v <= level)[0]
    if not below.size or not v[0] > 0:
        return r_outer if v[0] > 0 else float(r[0])
    k = int(below[0])
    if k == 0:
        return float(r[0])
    a, b = v[k - 1] - level, v[k] - level
    return float(r[k - 1] + a * (r[k] - r[k - 1]) / (a - b))


@dataclass(frozen=True)
class CriticalRadius:
    """``radius`` [a] where the flow stops, its standard ``error``, ``gap`` (``radius -
    R_i``), ``fully_sheared`` (the outer row still shears: ``radius`` is the outer wall's),
    ``flowing`` (False: the material never flowed, ``radius = R_i``), ``fraction`` (the
    level, of the inner wall's velocity) and ``n_batches``."""

    radius: float
    error: float
    gap: float
    fully_sheared: bool
    flowing: bool
    fraction: float
    n_batches: int


def critical_radius(ds: xr.Dataset, fraction: float = 0.01,
                    n_batches: int = 10) -> CriticalRadius:
    """The critical radius ``r_c`` of a cell run from its velocity profile (module doc).

    Parameters
    ----------
    ds : xr.Dataset
        A couette_cell run: ``velocity`` (time, y), ``velocity_mean`` (y), coordinate
        ``radius`` (y), attrs ``inner_radius``, ``channel_width``, ``profile_start_time``.
    fraction : float
        The level, as a fraction of the inner wall's (row 0's) velocity, below which the
        material counts as at rest.
    n_batches : int
        Stretches of the samples after the transient for the error.
    """
    r = _radius(ds)
    r_in = float(ds.attrs["inner_radius"])
    r_out = _outer_radius(ds)
    vm = np.asarray(ds["velocity_mean"].values, dtype=float)
    rate = np.abs(np.asarray(ds["shear_rate_mean"].values, dtype=float))
    if not vm[0] > 1e-12:  # (at rest: no block ever yielded, or the flow stopped)
        return CriticalRadius(r_in, 0.0, 0.0, False, False, float(fraction), 0)
    if rate[-1] > fraction * rate[0]:  # the outer row shears: the whole gap flows
        return CriticalRadius(r_out, 0.0, r_out - r_in, True, True, float(fraction), 0)
    rc = _onset(r, vm, fraction, r_out)
    t = np.asarray(ds["time"].values, dtype=float)
    v = np.asarray(ds["velocity"].values, dtype=float)[t > float(ds.attrs.get(
        "profile_start_time", 0.0))]
    nb = min(int(n_batches), v.shape[0])
    err = float("nan")
    if nb >= 2:
        usable = v[: (v.shape[0] // nb) * nb].reshape(nb, -1, v.shape[1]).mean(axis=1)
        values = np.array([_onset(r, p, fraction, r_out) for p in usable])
        err = float(values.std(ddof=1) / math.sqrt(nb))
    return CriticalRadius(float(rc), err, float(rc - r_in), bool(rc >= r_out), True,
                          float(fraction), int(nb))


def _wall_stress(ds: xr.Dataset) -> float:
    if "wall_stress_mean" in ds:
        return float(ds["wall_stress_mean"])
    return float(ds.attrs["wall_stress"])


def bulk_critical_radius(ds: xr.Dataset, flowcurve_ds: xr.Dataset,
                         method: str = "interpolate") -> tuple[float, float]:
    """The bulk curve's sharp ``r_c = R_i sqrt(sigma_i / sigma_d)``, clipped to the gap, and
    its error from the plateau's (flow-curve stresses shifted by one standard error)."""
    r_in = float(ds.attrs["inner_radius"])
    r_out = _outer_radius(ds)
    sigma_i = _wall_stress(ds)

    def rc(band: float) -> float:
        sigma_d = bulk_plateau(flowcurve_ds, method, band)
        return float(np.clip(r_in * math.sqrt(max(sigma_i, 0.0) / sigma_d), r_in, r_out))

    return rc(0.0), 0.5 * abs(rc(-1.0) - rc(1.0))


def bulk_prediction(ds: xr.Dataset, flowcurve_ds: xr.Dataset,
                    method: str = "interpolate") -> xr.Dataset:
    """The bulk flow curve applied to a cell run's measured row stresses.

    Returns a Dataset along ``y``: ``shear_rate_bulk`` [1/tau] (the sign of the stress),
    ``fluidity_bulk``, ``velocity_bulk`` [a/tau] (integrated from the outer wall at rest
    with the simulation's streamline rule), each with ``*_lower`` / ``*_upper`` (the
    flow-curve stresses shifted by -1 / +1 standard error), and 0-d
    ``critical_radius_bulk`` with ``critical_radius_bulk_err``.
    """
    from ..hooks.convection import streamline_coefficients

    walls = ds.attrs.get("walls", "boundary")
    stress = np.asarray(ds["line_stress_xy"].values, dtype=float)
    geo = streamline_coefficients(stress.size, walls)
    inert = np.zeros(stress.size, dtype=bool)
    if walls == "centre":
        inert[[0, -1]] = True
    out = {}
    for suffix, band in (("", 0.0), ("_lower", -1.0), ("_upper", 1.0)):
        rate = np.asarray(bulk_shear_rate(flowcurve_ds, stress, method, band), dtype=float)
        rate[inert] = 0.0
        below = np.concatenate([[0.0], np.cumsum(rate * geo.seg)[:-1]])
        velocity = below + rate * geo.part - float(np.sum(rate * geo.seg))
        with np.errstate(invalid="ignore", divide="ignore"):
            fluidity = np.where(stress != 0.0, rate / stress, np.nan)
        out["shear_rate_bulk" + suffix] = ("y", rate, {
            "units": "1/tau", "long_name": "bulk flow curve's shear rate at the row stress"})
        out["fluidity_bulk" + suffix] = ("y", fluidity, {
            "units": "1/(sigma_y tau)", "long_name": "bulk fluidity at the row stress"})
        out["velocity_bulk" + suffix] = ("y", velocity, {
            "units": "a/tau", "long_name": "velocity of the bulk prediction (outer wall at "
                                           "rest)"})
    rc, rc_err = bulk_critical_radius(ds, flowcurve_ds, method)
    out["critical_radius_bulk"] = ((), rc, {"units": "a", "long_name": "radius where the "
                                            "stress falls to the bulk plateau sigma_d"})
    out["critical_radius_bulk_err"] = ((), rc_err, {"units": "a", "long_name": "its error "
                                                    "from the plateau's"})
    pred = xr.Dataset(out, coords={"y": ds["y"], "radius": ("y", _radius(ds))})
    pred.attrs.update(kind="cell_bulk_prediction", method=method,
                      sigma_d=bulk_plateau(flowcurve_ds, method))
    return pred


def transition_width(ds: xr.Dataset, flowcurve_ds: xr.Dataset, method: str = "interpolate",
                     floor: float = 1e-4) -> tuple[float, float, int]:
    """Decay length of ``|shear_rate_mean|`` beyond the bulk ``r_c`` (module doc).

    Rows beyond the bulk critical radius whose ``|shear_rate_mean|`` exceeds ``floor`` times
    the largest are fitted with a straight line in ``log |rate|``; returns ``(width, error,
    rows)`` with ``width = -1 / slope`` [a] (NaN with fewer than 2 rows; the error NaN with
    2).
    """
    r = _radius(ds)
    rate = np.abs(np.asarray(ds["shear_rate_mean"].values, dtype=float))
    rc, _ = bulk_critical_radius(ds, flowcurve_ds, method)
    keep = (r > rc) & np.isfinite(rate) & (rate > floor * np.nanmax(rate))
    # the contiguous run of such rows right beyond r_c
    idx = np.nonzero(keep)[0]
    if idx.size:
        stop = np.nonzero(np.diff(idx) > 1)[0]
        idx = idx[: stop[0] + 1] if stop.size else idx
    if idx.size < 2:
        return float("nan"), float("nan"), int(idx.size)
    if idx.size == 2:  # (a line through two points: no error)
        slope = float(np.diff(np.log(rate[idx]))[0] / np.diff(r[idx])[0])
        slope_err = float("nan")
    else:
        (slope, _), cov = np.polyfit(r[idx], np.log(rate[idx]), 1, cov=True)
        slope_err = math.sqrt(cov[0, 0])
    if slope >= 0:
        return float("nan"), float("nan"), int(idx.size)
    width = -1.0 / slope
    return float(width), float(width ** 2 * slope_err), int(idx.size)


def cell_summary(ds: xr.Dataset, flowcurve_ds: xr.Dataset,
                 method: str = "interpolate") -> dict:
    """One cell run in numbers: ``wall_stress``, ``torque``, ``wall_velocity`` (means after
    the transient), ``critical_radius`` and its error, ``critical_radius_bulk`` and its
    error, ``fully_sheared``, ``flowing``, ``transition_width`` and its error (NaN at
    rest)."""
    rc = critical_radius(ds)
    rb, rb_err = bulk_critical_radius(ds, flowcurve_ds, method)
    width, width_err, _ = transition_width(ds, flowcurve_ds, method)
    if not rc.flowing:
        width = width_err = float("nan")
    return {"wall_stress": _wall_stress(ds), "torque": float(ds["torque_mean"]),
            "wall_velocity": float(ds["wall_velocity_mean"]),
            "critical_radius": rc.radius, "critical_radius_err": rc.error,
            "critical_radius_bulk": rb, "critical_radius_bulk_err": rb_err,
            "fully_sheared": rc.fully_sheared, "flowing": rc.flowing,
            "transition_width": width, "transition_width_err": width_err}
