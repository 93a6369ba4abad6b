r"""Oscillatory shear: storage and loss moduli, higher harmonics, sweeps and Lissajous loops.

Protocol (a run Dataset with ``protocol = "oscillatory"``): the imposed macroscopic strain is
exactly ``gamma(t) = gamma0 sin(omega t)`` at every step time ``t = m dt``, with ``gamma0`` the
attribute ``strain_amplitude`` and ``omega`` the attribute ``angular_frequency``.

Sampling convention. Step ``k`` ends at time ``(k + 1) dt``. A sample whose ``time`` is
``t_e = e dt`` (``e = round(t_e / dt)``) is the mean of the post-step values at the step times
``m dt``, ``m = e - L + 1, ..., e``, with ``L = sample_steps``; it covers the interval
``(t_e - L dt, t_e]``.

Harmonic analysis. The recorded stress is an interval mean, so the basis functions are averaged
in the same way, exactly on the step grid: ``S_n(i) = <sin(n omega m dt)>_m`` and
``C_n(i) = <cos(n omega m dt)>_m`` over the steps of sample ``i``. With ``x = n omega dt`` the
geometric sum gives the closed form (a Dirichlet kernel)

.. math::

    \frac{1}{L} \sum_{m=e-L+1}^{e} e^{i x m} = e^{i x c}\,
    \frac{\sin(L x / 2)}{L \sin(x / 2)}, \qquad c = e - \frac{L - 1}{2},

evaluated with ``x`` reduced to ``(-pi, pi]`` (which changes no ``e^{i x m}``, ``m`` being an
integer) and written as a ratio of ``numpy.sinc`` so that ``sin(x/2) -> 0`` needs no special case.
The moduli are the linear least-squares solution of

.. math::

    \sigma_{xy}(i) \simeq c_0 + \gamma_0 \sum_n \left[G'_n S_n(i) + G''_n C_n(i)\right],

with ``n`` running over ``harmonics`` (1 always included); ``G' = G'_1``, ``G'' = G''_1``. For
the purely elastic stress ``mu gamma0 S_1(i)`` the model is exact, so the fit returns ``G' = mu``
and ``G'' = 0`` to round-off for any ``dt``, ``omega``, ``sample_steps`` and window, commensurate
with the period or not.

Window and errors. The first ``transient_cycles`` periods ``T = 2 pi / omega`` are discarded:
the kept samples are those that start at or after ``transient_cycles T``. The window is then cut
to the whole number of periods it holds, counted from the start of its first sample; a sample
belongs to the cycle in which its midpoint lies. The moduli come from one fit over the whole
window; their standard errors from fitting each cycle separately (same model, or the first
harmonic alone when a cycle has too few samples for it) and taking
``std(ddof=1) / sqrt(n_cycles)`` over cycles (NaN with fewer than 2 cycles).

Seeds. Runs with the same ``(strain_amplitude, angular_frequency)`` are seeds of one point: the
point's value is the mean over seeds and its standard error ``sqrt(sum sem_i^2) / n_seeds``
(as in :mod:`epmflow.analysis.flowcurve`); when a per-run error is NaN, the spread over seeds,
``std(ddof=1) / sqrt(n_seeds)``, is used instead (NaN for a single seed).

Crossover (amplitude sweep). ``gamma_c`` is where ``G' = G''``: ``log(G'/G'')`` is interpolated
linearly against ``log gamma0`` between the first pair of neighbouring amplitudes (among those
with positive moduli) where it changes sign; the crossover stress is
``sigma_c = |G*|(gamma_c) gamma_c`` with ``log |G*|`` interpolated the same way. Their errors
are propagated by Monte Carlo: the four moduli of the bracket are drawn from independent
Gaussians with their standard errors (``numpy.random.default_rng(seed)``, ``n_draws`` draws),
and the error is the standard deviation of ``gamma_c`` (``sigma_c``) over the draws that still
change sign in that bracket.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import xarray as xr

__all__ = [
    "harmonic_basis",
    "oscillatory_moduli",
    "amplitude_sweep",
    "frequency_sweep",
    "lissajous",
]

TWO_PI = 2.0 * math.pi
GRID_TOL = 1e-6  # |time / dt - round(time / dt)| allowed, in steps
CYCLE_TOL = 1e-9  # relative tolerance on period boundaries
MC_DRAWS = 2000
MC_SEED = 20130101


# ----------------------------------------------------------------------------- sampling grid


def _step_index(time, dt: float) -> np.ndarray:
    """Index ``e`` of the last step of each sample (``time = e dt``), as floats."""
    t = np.asarray(time, dtype=float)
    e = np.rint(t / dt)
    if t.size and np.max(np.abs(t / dt - e)) > GRID_TOL:
        raise ValueError(f"sample times are not multiples of dt = {dt:g}: the analysis needs "
                         "the step grid (time = e * dt at the end of each sample)")
    return e


def _sampling(ds: xr.Dataset) -> tuple[float, int]:
    try:
        dt = float(ds.attrs["dt"])
        steps = int(ds.attrs["sample_steps"])
    except KeyError as err:
        raise ValueError(f"run Dataset lacks the attribute {err.args[0]!r} (dt and "
                         "sample_steps are needed to rebuild the step grid)") from None
    if dt <= 0 or steps < 1:
        raise ValueError(f"need dt > 0 and sample_steps >= 1, got {dt!r}, {steps!r}")
    return dt, steps


def _sample_bounds(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Start and end time of each sample interval, shape (N,) each."""
    dt, steps = _sampling(ds)
    end = _step_index(ds["time"].values, dt) * dt
    return end - steps * dt, end


def harmonic_basis(time, dt: float, sample_steps: int, omega: float,
                   n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Interval-averaged sine and cosine of harmonic ``n`` on the step grid.

    Parameters
    ----------
    time : array_like, shape (N,)
        End time of each sample (``e dt`` with ``e`` an integer), in tau.
    dt
        Time step, in tau.
    sample_steps
        Number of steps ``L`` averaged in each sample.
    omega
        Angular frequency of the imposed strain, in 1/tau.
    n
        Harmonic order.

    Returns
    -------
    S, C : numpy.ndarray, shape (N,)
        ``S[i] = mean_m sin(n omega m dt)`` and ``C[i] = mean_m cos(n omega m dt)`` over the
        steps ``m = e_i - L + 1, ..., e_i`` of sample ``i``, computed in closed form (module
        docstring), exact to round-off.
    """
    steps = int(sample_steps)
    if steps < 1:
        raise ValueError("sample_steps must be >= 1")
    e = _step_index(time, float(dt))
    x = float(n) * float(omega) * float(dt)
    x -= TWO_PI * round(x / TWO_PI)  # same e^{i x m} for integer m; now |x| <= pi
    kernel = np.sinc(steps * x / TWO_PI) / np.sinc(x / TWO_PI)  # sin(Lx/2) / (L sin(x/2))
    phase = x * (e - 0.5 * (steps - 1))
    return kernel * np.sin(phase), kernel * np.cos(phase)


# ----------------------------------------------------------------------------- fits


def _harmonics(harmonics: Iterable[int]) -> list[int]:
    hs = sorted({int(h) for h in harmonics} | {1})
    if hs[0] < 1:
        raise ValueError(f"harmonic orders must be positive integers, got {list(harmonics)}")
    return hs


def _design(time, dt: float, steps: int, omega: float, harmonics: Sequence[int]) -> np.ndarray:
    """Columns ``[1, S_n1, C_n1, S_n2, C_n2, ...]``, shape (N, 1 + 2 len(harmonics))."""
    cols = [np.ones(np.size(time))]
    for n in harmonics:
        s, c = harmonic_basis(time, dt, steps, omega, n)
        cols += [s, c]
    return np.column_stack(cols)


def _lstsq(design: np.ndarray, stress: np.ndarray) -> np.ndarray | None:
    """Least-squares coefficients, or None when the problem is rank deficient."""
    if design.shape[0] < design.shape[1]:
        return None
    coef, _, rank, _ = np.linalg.lstsq(design, stress, rcond=None)
    return coef if rank == design.shape[1] else None


def _oscillation(ds: xr.Dataset) -> tuple[float, float]:
    try:
        gamma0 = float(ds.attrs["strain_amplitude"])
        omega = float(ds.attrs["angular_frequency"])
    except KeyError as err:
        raise ValueError(f"oscillatory run lacks the attribute {err.args[0]!r}") from None
    if not (gamma0 > 0 and omega > 0):
        raise ValueError(f"need strain_amplitude > 0 and angular_frequency > 0, got "
                         f"{gamma0!r}, {omega!r}")
    return gamma0, omega


def _cycles(ds: xr.Dataset, omega: float, start_time: float) -> tuple[np.ndarray, int, float]:
    """Cycle index of each sample (-1 outside the whole cycles after ``start_time``).

    Returns ``(cycle, n_cycles, t0)``: ``cycle`` has shape (N,); cycle ``j`` is
    ``[t0 + j T, t0 + (j + 1) T)`` with ``t0`` the start of the first sample that starts at
    or after ``start_time``; a sample belongs to the cycle that holds its midpoint.
    """
    t_start, t_end = _sample_bounds(ds)
    period = TWO_PI / omega
    tol = CYCLE_TOL * max(period, abs(start_time))
    cycle = np.full(t_start.shape, -1, dtype=np.int64)
    after = np.flatnonzero(t_start >= start_time - tol)
    if after.size == 0:
        return cycle, 0, float("nan")
    t0 = float(t_start[after[0]])
    n_cycles = int(math.floor((t_end[-1] - t0) / period + CYCLE_TOL))
    if n_cycles < 1:
        return cycle, 0, t0
    j = np.floor((0.5 * (t_start + t_end) - t0) / period).astype(np.int64)
    inside = (t_start >= start_time - tol) & (j >= 0) & (j < n_cycles)
    cycle[inside] = j[inside]
    return cycle, n_cycles, t0


def _var(value, units: str, long_name: str, dims=()) -> tuple:
    return (dims, value, {"units": units, "long_name": long_name})


def oscillatory_moduli(ds: xr.Dataset, transient_cycles: float = 2.0,
                       harmonics: Sequence[int] = (1, 3, 5)) -> xr.Dataset:
    """Storage and loss moduli (and higher harmonics) of one oscillatory run.

    Parameters
    ----------
    ds
        Run Dataset (``protocol = "oscillatory"``). Reads the variable ``mean_stress_xy``
        (dim ``time``), the coordinate ``time`` and the attributes ``dt``, ``sample_steps``,
        ``strain_amplitude`` and ``angular_frequency``.
    transient_cycles
        Periods ``2 pi / omega`` discarded at the start.
    harmonics
        Orders ``n`` fitted together (1 is always included; odd ones are expected under
        symmetric shear).

    Returns
    -------
    xarray.Dataset
        0-d variables ``storage_modulus``, ``loss_modulus`` (first harmonic, sigma_y),
        ``storage_modulus_sem``, ``loss_modulus_sem`` (over cycles), ``stress_amplitude``
        (``|G*| gamma0``), ``phase_angle`` (degrees, ``atan2(G'', G')``), ``stress_offset``
        (``c0``) and ``n_cycles``; along dim ``harmonic`` (shape (H,)): ``harmonic_in_phase``
        and ``harmonic_out_of_phase`` (``gamma0 G'_n``, ``gamma0 G''_n``, sigma_y) and
        ``harmonic_ratio`` (amplitude of ``n`` over that of 1). The run's attributes are
        kept, with ``kind = "oscillatory_moduli"`` and the window (``window_start``,
        ``window_end``, ``n_samples``, ``transient_cycles``, ``cycle_fit_harmonics``).

        Harmonics that the sampling cannot resolve (a rank-deficient fit, e.g. fewer samples
        than coefficients) are dropped from the highest down: their variables are NaN and
        the attribute ``unresolved_harmonics`` lists them.

    Raises
    ------
    ValueError
        If fewer than one whole cycle is left after the transient, or if the sampling cannot
        resolve even the first harmonic.
    """
    gamma0, omega = _oscillation(ds)
    dt, steps = _sampling(ds)
    hs = _harmonics(harmonics)
    period = TWO_PI / omega
    cycle, n_cycles, t0 = _cycles(ds, omega, transient_cycles * period)
    if n_cycles < 1:
        t_end = float(ds["time"].values[-1]) if ds.sizes.get("time", 0) else 0.0
        raise ValueError(f"oscillatory_moduli: fewer than one whole cycle (period "
                         f"{period:g} tau) after the transient of {transient_cycles:g} cycles "
                         f"(run ends at t = {t_end:g} tau); run longer or lower "
                         "transient_cycles")
    keep = cycle >= 0
    time = ds["time"].values[keep]
    stress = np.asarray(ds["mean_stress_xy"].values, dtype=float)[keep]
    design = _design(time, dt, steps, omega, hs)
    # the highest harmonics are dropped (NaN) while the sampling cannot resolve them
    n_fit = len(hs)
    coef = _lstsq(design, stress)
    while coef is None and n_fit > 1:
        n_fit -= 1
        coef = _lstsq(design[:, : 1 + 2 * n_fit], stress)
    if coef is None:
        raise ValueError(f"oscillatory_moduli: {time.size} samples of {steps} steps cannot "
                         "resolve even the first harmonic (rank-deficient fit)")
    coef = np.concatenate([coef, np.full(2 * (len(hs) - n_fit), np.nan)])
    c0, a, b = coef[0], coef[1::2], coef[2::2]  # a_n = gamma0 G'_n, b_n = gamma0 G''_n
    g_storage, g_loss = a[0] / gamma0, b[0] / gamma0

    # per-cycle fits for the standard errors (first harmonic alone when a cycle is too short)
    per_cycle, cycle_hs = [], hs[:n_fit]
    for j in range(n_cycles):
        sel = cycle[keep] == j
        c = _lstsq(design[sel][:, : 1 + 2 * n_fit], stress[sel])
        if c is None:
            cycle_hs = [1]
            c = _lstsq(design[sel][:, :3], stress[sel])
        per_cycle.append((np.nan, np.nan) if c is None else (c[1] / gamma0, c[2] / gamma0))
    per_cycle = np.asarray(per_cycle)
    if n_cycles >= 2:
        sem = per_cycle.std(axis=0, ddof=1) / math.sqrt(n_cycles)
    else:
        sem = np.array([np.nan, np.nan])

    amp = np.hypot(a, b)
    ratio = amp / amp[0] if amp[0] > 0 else np.full(amp.shape, np.nan)
    attrs = dict(ds.attrs)
    attrs.update(kind="oscillatory_moduli", transient_cycles=float(transient_cycles),
                 window_start=t0, window_end=t0 + n_cycles * period, n_samples=int(time.size),
                 cycle_fit_harmonics=np.asarray(cycle_hs, dtype=np.int64),
                 unresolved_harmonics=np.asarray(hs[n_fit:], dtype=np.int64),
                 fit_model="mean_stress_xy = c0 + gamma0 * sum_n (G'_n S_n + G''_n C_n), "
                           "S_n, C_n interval means of sin, cos(n omega t) on the step grid")
    h = "harmonic"
    return xr.Dataset(
        {
            "storage_modulus": _var(g_storage, "sigma_y", "storage modulus G' (first "
                                                          "harmonic)"),
            "loss_modulus": _var(g_loss, "sigma_y", "loss modulus G'' (first harmonic)"),
            "storage_modulus_sem": _var(sem[0], "sigma_y", "standard error of G' over "
                                                           "cycles"),
            "loss_modulus_sem": _var(sem[1], "sigma_y", "standard error of G'' over cycles"),
            "stress_amplitude": _var(math.hypot(g_storage, g_loss) * gamma0, "sigma_y",
                                     "first-harmonic stress amplitude |G*| gamma0"),
            "phase_angle": _var(math.degrees(math.atan2(g_loss, g_storage)), "degree",
                                "phase angle atan2(G'', G')"),
            "stress_offset": _var(c0, "sigma_y", "constant term c0 of the fit"),
            "n_cycles": _var(n_cycles, "1", "whole cycles in the analysed window"),
            "harmonic_in_phase": _var(a, "sigma_y", "in-phase (sine) stress coefficient of "
                                                    "harmonic n, gamma0 G'_n", h),
            "harmonic_out_of_phase": _var(b, "sigma_y", "out-of-phase (cosine) stress "
                                                        "coefficient of harmonic n, "
                                                        "gamma0 G''_n", h),
            "harmonic_ratio": _var(ratio, "1", "stress amplitude of harmonic n over that "
                                               "of harmonic 1", h),
        },
        coords={h: (h, np.asarray(hs, dtype=np.int64), {"units": "1",
                                                        "long_name": "harmonic order n"})},
        attrs=attrs,
    )


# ----------------------------------------------------------------------------- seeds, sweeps


def _key(value: float) -> float:
    """A float rounded to 12 significant digits, to group runs by a parameter."""
    return float(f"{float(value):.12g}")


def _group_by_attrs(items: Iterable[xr.Dataset], names: Sequence[str]
                    ) -> list[tuple[tuple[float, ...], list[xr.Dataset]]]:
    """Items grouped by the values of the attributes ``names``, sorted by those values."""
    groups: dict[tuple[float, ...], list[xr.Dataset]] = {}
    for item in items:
        try:
            key = tuple(_key(item.attrs[name]) for name in names)
        except KeyError as err:
            raise ValueError(f"a Dataset lacks the attribute {err.args[0]!r} needed to "
                             "group the runs") from None
        groups.setdefault(key, []).append(item)
    if not groups:
        raise ValueError("no Datasets given")
    return sorted(groups.items())


def _seed_mean_sem(values, sems=None) -> tuple[float, float]:
    """Mean over seeds and its standard error (module docstring, "Seeds").

    ``sqrt(sum sem_i^2) / n`` when every ``sems[i]`` is finite, else (or when ``sems`` is
    None) ``std(ddof=1) / sqrt(n)`` over the values, NaN for a single seed.
    """
    v = np.asarray(values, dtype=float)
    n = v.size
    if n == 0:
        return float("nan"), float("nan")
    mean = float(v.mean())
    if sems is not None:
        s = np.asarray(sems, dtype=float)
        if np.all(np.isfinite(s)):
            return mean, float(np.sqrt(np.sum(s**2)) / n)
    if n < 2:
        return mean, float("nan")
    return mean, float(v.std(ddof=1) / math.sqrt(n))


def _moduli_of(item: xr.Dataset, transient_cycles: float,
               harmonics: Sequence[int]) -> xr.Dataset:
    if "storage_modulus" in item.data_vars:
        return item
    return oscillatory_moduli(item, transient_cycles=transient_cycles, harmonics=harmonics)


def _sweep(datasets, dim: str, fixed: str, transient_cycles: float,
           harmonics: Sequence[int]) -> xr.Dataset:
    results = [_moduli_of(d, transient_cycles, harmonics) for d in datasets]
    groups = _group_by_attrs(results, (dim, fixed))
    fixed_values = sorted({key[1] for key, _ in groups})
    if len(fixed_values) > 1:
        raise ValueError(f"a sweep over {dim} needs one {fixed}; got {fixed_values}")
    x = np.array([key[0] for key, _ in groups])
    out = {k: np.full(x.size, np.nan) for k in ("gp", "gps", "gpp", "gpps")}
    n_seeds = np.zeros(x.size, dtype=np.int64)
    for i, (_, members) in enumerate(groups):
        gp = [float(m["storage_modulus"]) for m in members]
        gpp = [float(m["loss_modulus"]) for m in members]
        out["gp"][i], out["gps"][i] = _seed_mean_sem(
            gp, [float(m["storage_modulus_sem"]) for m in members])
        out["gpp"][i], out["gpps"][i] = _seed_mean_sem(
            gpp, [float(m["loss_modulus_sem"]) for m in members])
        n_seeds[i] = len(members)
    gamma0 = x if dim == "strain_amplitude" else np.full(x.size, fixed_values[0])
    d = dim
    coord_attrs = ({"units": "1", "long_name": "strain amplitude gamma0"}
                   if dim == "strain_amplitude" else
                   {"units": "1/tau", "long_name": "angular frequency omega"})
    ds = xr.Dataset(
        {
            "storage_modulus": _var(out["gp"], "sigma_y", "storage modulus G' (mean over "
                                                          "seeds)", d),
            "loss_modulus": _var(out["gpp"], "sigma_y", "loss modulus G'' (mean over seeds)",
                                 d),
            "storage_modulus_sem": _var(out["gps"], "sigma_y", "standard error of G'", d),
            "loss_modulus_sem": _var(out["gpps"], "sigma_y", "standard error of G''", d),
            "stress_amplitude": _var(np.hypot(out["gp"], out["gpp"]) * gamma0, "sigma_y",
                                     "first-harmonic stress amplitude |G*| gamma0", d),
            "phase_angle": _var(np.degrees(np.arctan2(out["gpp"], out["gp"])), "degree",
                                "phase angle atan2(G'', G')", d),
            "n_seeds": _var(n_seeds, "1", "runs (seeds) averaged", d),
        },
        coords={d: (d, x, coord_attrs)},
        attrs={"kind": f"{dim}_sweep", fixed: fixed_values[0],
               "transient_cycles": float(transient_cycles),
               "seed_error_rule": "sqrt(sum sem_i^2) / n_seeds; std(ddof=1) / sqrt(n_seeds) "
                                  "over seeds when a per-run sem is NaN"},
    )
    return ds


def amplitude_sweep(datasets: Sequence[xr.Dataset], transient_cycles: float = 2.0,
                    harmonics: Sequence[int] = (1, 3, 5), n_draws: int = MC_DRAWS,
                    seed: int = MC_SEED) -> xr.Dataset:
    """Moduli against strain amplitude at one frequency, with the G' = G'' crossover.

    Parameters
    ----------
    datasets
        Oscillatory run Datasets (or results of :func:`oscillatory_moduli`, recognised by
        their ``storage_modulus`` variable), possibly several seeds per amplitude; grouped by
        the attributes ``strain_amplitude`` and ``angular_frequency`` (which must be one).
    transient_cycles, harmonics
        Passed to :func:`oscillatory_moduli` for the runs.
    n_draws, seed
        Monte Carlo draws and the seed of their ``numpy.random.Generator`` for the crossover
        errors (module docstring).

    Returns
    -------
    xarray.Dataset
        Along dim ``strain_amplitude`` (sorted, shape (P,)): ``storage_modulus``,
        ``loss_modulus``, their ``*_sem``, ``stress_amplitude``, ``phase_angle``, ``n_seeds``.
        Attributes ``crossover_strain``, ``crossover_strain_err``, ``crossover_stress``,
        ``crossover_stress_err`` (NaN without a sign change of ``G' - G''``, then
        ``crossover_note`` says why), ``crossover_mc_used`` (fraction of draws in the
        bracket), ``angular_frequency``.
    """
    ds = _sweep(datasets, "strain_amplitude", "angular_frequency", transient_cycles, harmonics)
    ds.attrs.update(_crossover(ds["strain_amplitude"].values, ds["storage_modulus"].values,
                               ds["loss_modulus"].values, ds["storage_modulus_sem"].values,
                               ds["loss_modulus_sem"].values, n_draws, seed))
    return ds


def frequency_sweep(datasets: Sequence[xr.Dataset], transient_cycles: float = 2.0,
                    harmonics: Sequence[int] = (1, 3, 5)) -> xr.Dataset:
    """Moduli against angular frequency at one strain amplitude.

    Parameters
    ----------
    datasets
        Oscillatory run Datasets (or :func:`oscillatory_moduli` results), possibly several
        seeds per frequency; grouped by ``angular_frequency`` and ``strain_amplitude`` (which
        must be one).
    transient_cycles, harmonics
        Passed to :func:`oscillatory_moduli`.

    Returns
    -------
    xarray.Dataset
        Along dim ``angular_frequency`` (sorted, shape (P,)): ``storage_modulus``,
        ``loss_modulus``, their ``*_sem``, ``stress_amplitude``, ``phase_angle``, ``n_seeds``;
        attribute ``strain_amplitude``.
    """
    return _sweep(datasets, "angular_frequency", "strain_amplitude", transient_cycles,
                  harmonics)


def _crossing(lx0, lx1, r0, r1, lg0, lg1):
    """Interpolated ``log gamma_c`` (where ``r = log(G'/G'')`` is 0) and ``log |G*|`` there."""
    dr = r1 - r0
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(dr != 0, -r0 / np.where(dr != 0, dr, 1.0), 0.0)
    lxc = lx0 + frac * (lx1 - lx0)
    return lxc, lg0 + frac * (lg1 - lg0)


def _crossover(x, gp, gpp, gp_sem, gpp_sem, n_draws: int, seed: int) -> dict:
    nan = float("nan")
    out = {"crossover_strain": nan, "crossover_strain_err": nan, "crossover_stress": nan,
           "crossover_stress_err": nan, "crossover_mc_used": nan,
           "crossover_mc_draws": int(n_draws), "crossover_mc_seed": int(seed)}
    ok = np.isfinite(gp) & np.isfinite(gpp) & (gp > 0) & (gpp > 0) & (x > 0)
    x, gp, gpp, gp_sem, gpp_sem = (np.asarray(a, dtype=float)[ok]
                                   for a in (x, gp, gpp, gp_sem, gpp_sem))
    if x.size < 2:
        out["crossover_note"] = "fewer than two amplitudes with positive G' and G''"
        return out
    r = np.log(gp / gpp)
    sign = np.sign(r)
    change = np.flatnonzero(sign[:-1] != sign[1:])
    if change.size == 0:
        which = "G' > G''" if sign[0] > 0 else "G' < G''"
        out["crossover_note"] = (f"no crossover in the range: {which} at every amplitude "
                                 f"({x[0]:g} to {x[-1]:g})")
        return out
    i = int(change[0])
    lx, lg = np.log(x), np.log(np.hypot(gp, gpp))
    lxc, lgc = _crossing(lx[i], lx[i + 1], r[i], r[i + 1], lg[i], lg[i + 1])
    out["crossover_strain"] = float(np.exp(lxc))
    out["crossover_stress"] = float(np.exp(lgc + lxc))
    out["crossover_bracket"] = np.array([x[i], x[i + 1]])
    sems = np.array([gp_sem[i], gp_sem[i + 1], gpp_sem[i], gpp_sem[i + 1]])
    if not np.all(np.isfinite(sems)):
        out["crossover_note"] = "standard errors of the bracketing points missing (NaN)"
        return out
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((4, int(n_draws)))
    means = np.array([gp[i], gp[i + 1], gpp[i], gpp[i + 1]])
    p0, p1, q0, q1 = means[:, None] + sems[:, None] * z
    valid = (p0 > 0) & (p1 > 0) & (q0 > 0) & (q1 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r0, r1 = np.log(p0 / q0), np.log(p1 / q1)
        valid &= np.sign(r0) != np.sign(r1)
        lxc_d, lgc_d = _crossing(lx[i], lx[i + 1], r0, r1, np.log(np.hypot(p0, q0)),
                                 np.log(np.hypot(p1, q1)))
    out["crossover_mc_used"] = float(valid.mean())
    if valid.sum() >= 2:
        out["crossover_strain_err"] = float(np.exp(lxc_d[valid]).std(ddof=1))
        out["crossover_stress_err"] = float(np.exp(lgc_d[valid] + lxc_d[valid]).std(ddof=1))
    else:
        out["crossover_note"] = "too few Monte Carlo draws keep the crossover in its bracket"
    return out


# ----------------------------------------------------------------------------- Lissajous


def lissajous(ds: xr.Dataset, cycle: int = -1) -> xr.Dataset:
    """The samples of one whole cycle, for a Lissajous-Bowditch loop.

    Parameters
    ----------
    ds
        Oscillatory run Dataset; reads ``mean_stress_xy``, ``time`` and the attributes
        ``dt``, ``sample_steps``, ``strain_amplitude``, ``angular_frequency``.
    cycle
        Index of the whole cycle ``[j T, (j + 1) T)``, counted from the start of the first
        sample (negative counts from the last whole cycle, default).

    Returns
    -------
    xarray.Dataset
        Along dim ``sample`` (shape (M,)): ``strain`` (``gamma0 S_1``, the interval-mean
        imposed strain), ``shear_rate`` (``gamma0 omega C_1``), ``stress``
        (``mean_stress_xy``) and the coordinate ``time``; attributes ``cycle`` (the
        non-negative index), ``strain_amplitude``, ``angular_frequency``.
    """
    gamma0, omega = _oscillation(ds)
    dt, steps = _sampling(ds)
    t_start, _ = _sample_bounds(ds)
    which, n_cycles, _ = _cycles(ds, omega, float(t_start[0]) if t_start.size else 0.0)
    if n_cycles < 1:
        raise ValueError("lissajous: the run holds no whole cycle")
    j = cycle + n_cycles if cycle < 0 else cycle
    if not 0 <= j < n_cycles:
        raise ValueError(f"cycle {cycle} out of range: the run holds {n_cycles} whole cycles")
    sel = which == j
    time = ds["time"].values[sel]
    s1, c1 = harmonic_basis(time, dt, steps, omega, 1)
    return xr.Dataset(
        {
            "strain": _var(gamma0 * s1, "1", "imposed shear strain (interval mean)",
                           "sample"),
            "shear_rate": _var(gamma0 * omega * c1, "1/tau", "imposed shear rate (interval "
                                                             "mean)", "sample"),
            "stress": _var(np.asarray(ds["mean_stress_xy"].values)[sel], "sigma_y",
                           "macroscopic shear stress (interval mean)", "sample"),
        },
        coords={"time": ("sample", time, {"units": "tau", "long_name": "end of the sample"})},
        attrs={"kind": "lissajous", "cycle": int(j), "strain_amplitude": gamma0,
               "angular_frequency": omega},
    )

