"""Bulk cooperativity analysis (paper Figs. 9-11 and 14-16), on synthetic data: the inverse
flow curve, the fluidity diffusion equation against closed forms, the fit of xi0, the Babel
number, the bulk prediction of a channel, and the plots."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from epmflow.analysis.cooperativity import (  # noqa: E402
    XiFit,
    babel_number,
    bulk_plateau,
    bulk_prediction,
    bulk_shear_rate,
    collect_babel,
    fit_xi0,
    plastic_fraction_vs_fluidity,
    power_law_xi,
    relative_deviation,
    solve_fluidity,
)
from epmflow.analysis.flowcurve import herschel_bulkley  # noqa: E402
from epmflow.plotting import cooperativity as cplot  # noqa: E402

SD, TAU, N_HB = 0.5, 2.0, 0.5


def hb_rate(sigma, sd=SD, tau=TAU, n=N_HB):
    s = np.abs(np.asarray(sigma, dtype=float))
    return np.sign(sigma) * np.clip(s / sd - 1.0, 0.0, None) ** (1.0 / n) / tau


def flow_curve(rates=None, rel_sem=0.01):
    rates = np.geomspace(1e-4, 1.0, 13) if rates is None else np.asarray(rates, dtype=float)
    stress = herschel_bulkley(rates, SD, TAU, N_HB)
    ds = xr.Dataset({"stress": ("shear_rate", stress),
                     "stress_sem": ("shear_rate", rel_sem * stress)},
                    coords={"shear_rate": rates})
    ds.attrs.update(hb_sigma_d=SD, hb_tau_hb=TAU, hb_n=N_HB, hb_rate_min=float(rates[0]),
                    hb_rate_max=float(rates[-1]))
    return ds


def channel(width=12, grad_p=0.12, walls="boundary", rate_of=hb_rate, seed=None):
    """A channel run whose rows follow ``rate_of(stress)`` (the bulk flow curve by default)."""
    y = np.arange(width) + 0.5
    stress = grad_p * (y - width / 2)
    rate = rate_of(stress)
    if seed is not None:
        rate = rate * (1 + 0.05 * np.random.default_rng(seed).standard_normal(width))
    with np.errstate(invalid="ignore", divide="ignore"):
        fluidity = rate / stress
    wall_width = width if walls == "boundary" else width - 1
    ds = xr.Dataset({
        "line_stress_xy": ("y", stress), "shear_rate_mean": ("y", rate),
        "fluidity": ("y", fluidity), "velocity_mean": ("y", -np.cos(np.pi * (y / width - 0.5))),
        "line_plastic_fraction": ("y", 0.3 * np.abs(fluidity)),
        "shear_rate_fluctuation": ("y", 0.01 + 0.1 * np.abs(rate)),
    }, coords={"y": y})
    ds.attrs.update(walls=walls, channel_width=float(wall_width), grad_p=grad_p,
                    wall_stress=grad_p * wall_width / 2)
    return ds


# -- inverse flow curve ----------------------------------------------------------------------
def test_bulk_shear_rate_interpolation_inverts_the_points_and_is_odd_and_monotone():
    fc = flow_curve()
    rates, stress = fc.shear_rate.values, fc.stress.values
    np.testing.assert_allclose(bulk_shear_rate(fc, stress), rates, rtol=1e-12)
    np.testing.assert_allclose(bulk_shear_rate(fc, -stress), -rates, rtol=1e-12)
    assert bulk_plateau(fc) == stress[0]
    s = np.linspace(0.0, 2.0 * stress[-1], 2001)
    r = bulk_shear_rate(fc, s)
    assert np.all(r[s < stress[0]] == 0.0)
    assert np.all(np.diff(r) >= 0.0) and np.all(np.diff(r[s >= stress[0]]) > 0.0)
    np.testing.assert_array_equal(bulk_shear_rate(fc, -s), -r)
    # between the points: close to the Herschel-Bulkley law the points sample
    mid = np.sqrt(stress[4:-1] * stress[5:])
    np.testing.assert_allclose(bulk_shear_rate(fc, mid), hb_rate(mid), rtol=1e-2)
    # above the last point: the power law through the last two points
    slope = np.log(rates[-1] / rates[-2]) / np.log(stress[-1] / stress[-2])
    np.testing.assert_allclose(bulk_shear_rate(fc, 2 * stress[-1]), rates[-1] * 2**slope,
                               rtol=1e-12)
    assert np.isnan(bulk_shear_rate(fc, np.nan))


def test_bulk_shear_rate_hb_inverts_herschel_bulkley():
    fc = flow_curve()
    rate = np.geomspace(1e-6, 1e2, 50)
    sigma = herschel_bulkley(rate, SD, TAU, N_HB)
    np.testing.assert_allclose(bulk_shear_rate(fc, sigma, method="hb"), rate, rtol=1e-12)
    s = np.linspace(0.51, 3.0, 40)
    np.testing.assert_allclose(herschel_bulkley(bulk_shear_rate(fc, s, "hb"), SD, TAU, N_HB), s,
                               rtol=1e-12)
    assert np.all(bulk_shear_rate(fc, np.array([0.0, 0.3, -0.49]), "hb") == 0.0)
    assert bulk_plateau(fc, "hb") == SD


@pytest.mark.parametrize("method", ["interpolate", "hb"])
def test_bulk_shear_rate_band_brackets_the_central_curve(method):
    fc = flow_curve()
    s = np.linspace(0.55, 1.2, 30)
    lower, central, upper = (bulk_shear_rate(fc, s, method, band=b) for b in (-1, 0, 1))
    assert np.all(lower > central) and np.all(central > upper)
    # interpolation: the shifted points are inverted exactly
    if method == "interpolate":
        shifted = fc.stress.values + fc.stress_sem.values
        np.testing.assert_allclose(bulk_shear_rate(fc, shifted, band=1.0), fc.shear_rate,
                                   rtol=1e-12)
        assert bulk_plateau(fc, band=-1.0) == pytest.approx(0.99 * fc.stress.values[0])


def test_non_monotonic_flow_curve_is_refused():
    fc = flow_curve()
    fc["stress"][5] = fc.stress.values[4] * 0.99
    with pytest.raises(ValueError, match="non-monotonic"):
        bulk_shear_rate(fc, 0.7)


# -- fluidity diffusion ----------------------------------------------------------------------
def cosh_solution(y, fb, fw, xi):
    c = 0.5 * (y[0] + y[-1])
    return fb + (fw - fb) * np.cosh((y - c) / xi) / np.cosh((y[0] - c) / xi)


def test_solve_fluidity_constant_bulk_matches_cosh_closed_form_at_second_order():
    y = np.linspace(0.0, 1.0, 20_001)
    f = solve_fluidity(y, 0.3, 1.0, 1.0)
    np.testing.assert_allclose(f, cosh_solution(y, 0.3, 1.0, 1.0), rtol=0, atol=1e-10)
    errors = []
    for n in (21, 41, 81):
        yy = np.linspace(0.0, 1.0, n)
        errors.append(np.max(np.abs(solve_fluidity(yy, 0.3, 1.0, 1.0)
                                    - cosh_solution(yy, 0.3, 1.0, 1.0))))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.02)


def test_solve_fluidity_at_one_point_per_row_is_the_lattice_cosh():
    """At the channel's resolution (h = 1 a, xi ~ 0.7 a) the solution is the discrete cosh
    ``cosh(kappa (y - c))`` with ``2 (cosh kappa - 1) = (h / xi)^2``, not the continuum one:
    the boundary layer decays 10 % more slowly per row, i.e. the fitted xi0 is the lattice
    equation's, equivalent to a continuum length ``h / kappa`` 7.5 % larger
    (docs/cooperativity.md)."""
    y = np.arange(12) + 0.5
    xi = 0.7
    f = solve_fluidity(y, 0.05, xi, 0.3)
    kappa = np.arccosh(1.0 + 0.5 / xi**2)
    c = 0.5 * (y[0] + y[-1])
    lattice = 0.05 + 0.25 * np.cosh(kappa * (y - c)) / np.cosh(kappa * (y[0] - c))
    np.testing.assert_allclose(f, lattice, rtol=1e-13)
    decay = (f[1] - 0.05) / (f[0] - 0.05)
    assert decay == pytest.approx(0.2648, abs=2e-4)  # continuum exp(-1/0.7) = 0.2397
    assert decay / np.exp(-1.0 / xi) == pytest.approx(1.105, abs=2e-3)
    assert 1.0 / kappa == pytest.approx(0.7526, abs=1e-4)


def homogeneous_fit(y, fb, fw, xi):
    """``fb + A cosh((y - c)/xi) + B sinh((y - c)/xi)`` through the two Dirichlet values."""
    c = 0.5 * (y[0] + y[-1])
    m = np.array([[np.cosh((y[k] - c) / xi), np.sinh((y[k] - c) / xi)] for k in (0, -1)])
    a, b = np.linalg.solve(m, [fw[0] - fb[0], fw[1] - fb[-1]])
    return fb + a * np.cosh((y - c) / xi) + b * np.sinh((y - c) / xi)


@pytest.mark.parametrize("f_wall", [(0.9, 0.9), (0.2, 1.4)])
def test_solve_fluidity_linear_bulk_and_asymmetric_walls(f_wall):
    y = np.linspace(0.0, 1.0, 20_001)
    fb = 0.4 + 0.5 * y
    xi = 1.0
    f = solve_fluidity(y, fb, xi, f_wall)
    assert f[0] == f_wall[0] and f[-1] == f_wall[1]
    np.testing.assert_allclose(f, homogeneous_fit(y, fb, f_wall, xi), rtol=0, atol=1e-10)
    # xi given as a profile: the same
    np.testing.assert_allclose(solve_fluidity(y[::200], fb[::200], np.full(101, xi), f_wall),
                               solve_fluidity(y[::200], fb[::200], xi, f_wall), rtol=1e-14)


def bulk_fluidity(sigma):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nan_to_num(hb_rate(sigma) / sigma)


def test_solve_fluidity_power_law_newton_matches_picard_fixed_point():
    y = np.arange(12) + 0.5
    sigma = 0.1 * (y - 6.0)
    fb = bulk_fluidity(sigma)
    wall = (1.5 * fb[0], 1.2 * fb[-1])
    xi = power_law_xi(0.3, sigma)
    f = solve_fluidity(y, fb, xi, wall)
    np.testing.assert_allclose(xi(f), 0.3 * np.abs(sigma * f) ** -0.25, rtol=1e-15)
    g = fb.copy()
    g[[0, -1]] = wall
    for _ in range(300):
        g_new = solve_fluidity(y, fb, xi(g), wall)
        if np.max(np.abs(g_new - g)) < 1e-15:
            break
        g = g_new
    np.testing.assert_allclose(f, g_new, rtol=1e-12)
    # the equation holds at the interior points
    x = xi(f)[1:-1]
    lap = f[:-2] - 2 * f[1:-1] + f[2:]
    np.testing.assert_allclose(x**2 * lap - f[1:-1] + fb[1:-1], 0.0, atol=1e-14)
    # a plain callable (finite-difference derivative) reaches the same solution
    np.testing.assert_allclose(solve_fluidity(y, fb, lambda ff: xi(ff), wall), f, rtol=1e-12)
    with pytest.raises(RuntimeError, match="did not converge"):
        solve_fluidity(y, fb, xi, wall, max_iter=1)


def test_solve_fluidity_refuses_a_nonuniform_grid_and_nan():
    with pytest.raises(ValueError, match="uniform"):
        solve_fluidity(np.array([0.0, 1.0, 3.0]), 0.1, 1.0, 0.2)
    with pytest.raises(ValueError, match="finite"):
        solve_fluidity(np.arange(4.0), np.array([0.1, np.nan, 0.1, 0.1]), 1.0, 0.2)


# -- fit of xi0 -------------------------------------------------------------------------------
def synthetic_profile(width, grad_p, xi0, form, wall_factor=1.6, noise=0.01, seed=0,
                      relative=False):
    """Solution of the diffusion equation on the rows of a channel, with Gaussian noise of
    standard deviation ``noise`` times the largest fluidity (``relative``: times the local
    fluidity) on the interior points."""
    y = np.arange(width) + 0.5
    sigma = grad_p * (y - width / 2)
    fb = bulk_fluidity(sigma)
    wall = (wall_factor * fb[0], wall_factor * fb[-1])
    xi = xi0 if form == "constant" else power_law_xi(xi0, sigma)
    f = solve_fluidity(y, fb, xi, wall)
    scale = noise * (f if relative else f.max())
    noisy = f + scale * np.random.default_rng(seed).standard_normal(width)
    noisy[[0, -1]] = wall
    return y, sigma, fb, f, noisy


@pytest.mark.parametrize(("form", "xi0"), [("constant", 0.8), ("power", 0.4)])
def test_fit_xi0_recovers_xi0_of_one_profile(form, xi0):
    y, sigma, fb, exact, noisy = synthetic_profile(12, 0.12, xi0, form)
    fit = fit_xi0(y, noisy, fb, form=form, sigma=sigma, xi0_guess=0.3)
    assert isinstance(fit, XiFit) and fit.form == form and fit.n_points == 10
    assert abs(fit.xi0 - xi0) < 3 * fit.xi0_err
    assert fit.xi0 == pytest.approx(xi0, rel=0.03)
    assert 0 < fit.xi0_err < 0.05 * xi0
    np.testing.assert_allclose(fit.predicted[0], exact, rtol=0, atol=0.01 * exact.max())
    # exact data: exact recovery, zero residual
    exact_fit = fit_xi0(y, exact, fb, form=form, sigma=sigma)
    assert exact_fit.xi0 == pytest.approx(xi0, rel=1e-6)
    assert exact_fit.rms_residual < 1e-8
    assert fit.attrs()["xi_xi0"] == fit.xi0


@pytest.mark.parametrize(("form", "xi0"), [("constant", 0.8), ("power", 0.4)])
def test_fit_xi0_several_profiles_share_xi0(form, xi0):
    cases = [(12, 0.12, 1), (16, 0.09, 2), (10, 0.16, 3)]
    profiles = [synthetic_profile(w, g, xi0, form, seed=s, relative=True) for w, g, s in cases]
    ys, sigmas, fbs, exact, noisy = (list(t) for t in zip(*profiles, strict=True))
    # relative noise: weights 1 / (its standard deviation)
    fit = fit_xi0(ys, noisy, fbs, form=form, sigma=sigmas,
                  weights=[1 / (0.01 * f) for f in exact])
    assert fit.n_points == sum(w - 2 for w, _, _ in cases)
    assert len(fit.predicted) == 3 and [p.size for p in fit.predicted] == [12, 16, 10]
    assert abs(fit.xi0 - xi0) < 3 * fit.xi0_err
    assert fit.xi0 == pytest.approx(xi0, rel=0.03)


def test_fit_xi0_power_needs_sigma():
    y, sigma, fb, exact, _ = synthetic_profile(12, 0.12, 0.4, "power")
    with pytest.raises(ValueError, match="sigma"):
        fit_xi0(y, exact, fb, form="power")


# -- Babel number -----------------------------------------------------------------------------
def test_babel_number_of_a_linear_stress_profile():
    y = np.arange(16) + 0.5
    grad = 0.09
    sigma = grad * (y - 8.0)
    sd, xi = 0.3, 0.037
    ba = babel_number(y, sigma, xi, sd)
    flowing = np.abs(sigma) > sd
    np.testing.assert_allclose(ba[flowing], (xi * grad / (np.abs(sigma[flowing]) - sd)) ** 2,
                               rtol=1e-12)
    assert np.all(np.isnan(ba[~flowing])) and (~flowing).sum() == 6
    np.testing.assert_allclose(babel_number(y, sigma, np.full(16, xi), sd), ba, rtol=1e-15)


def test_relative_deviation():
    f = np.array([2.0, 1.0, 0.0, -1.0, np.nan, 1.0])
    fb = np.array([1.0, 1.0, 1.0, 1.0, 1.0, np.inf])
    np.testing.assert_array_equal(relative_deviation(f, fb),
                                  [0.5, 0.0, np.nan, np.nan, np.nan, np.nan])


def test_collect_babel_recovers_a_power_law_of_deviation_on_babel():
    fc = flow_curve()
    sd = bulk_plateau(fc)
    xi0, amp, p = 0.037, 3.0, 0.5
    runs = []
    for width, grad_p in ((12, 0.12), (16, 0.09), (24, 0.06)):
        ds = channel(width, grad_p)
        y, sigma = ds.y.values, ds.line_stress_xy.values
        fb = bulk_shear_rate(fc, sigma) / sigma
        dev = amp * babel_number(y, sigma, xi0, sd) ** p  # (f - fb) / f = amp Ba^p
        ds["fluidity"] = ("y", fb / (1 - dev))
        runs.append(ds)
    out = collect_babel(runs, fc, xi0)
    n_flowing = sum(int((np.abs(d.line_stress_xy) > sd).sum()) for d in runs)
    assert out.sizes["point"] == n_flowing
    assert out.attrs["loglog_slope"] == pytest.approx(p, rel=1e-9)
    assert out.attrs["loglog_intercept"] == pytest.approx(np.log(amp), rel=1e-9)
    assert out.attrs["spearman_rho"] == pytest.approx(1.0)
    assert set(np.unique(out.channel_width)) == {12.0, 16.0, 24.0}
    assert all("units" in out[v].attrs and "long_name" in out[v].attrs for v in out.data_vars)


def test_plastic_fraction_vs_fluidity_median_ratio_and_departure():
    ds = channel(24, 0.06)
    f = np.geomspace(1e-3, 1.0, 24)
    pf = 0.3 * f
    pf[f < 0.02] += 0.01  # departs at low fluidity
    ds["fluidity"] = ("y", f)
    ds["line_plastic_fraction"] = ("y", pf)
    out = plastic_fraction_vs_fluidity([ds])
    assert out.attrs["median_ratio"] == pytest.approx(0.3, rel=1e-12)
    dev = np.abs(pf / f / 0.3 - 1)
    assert out.attrs["departure_fluidity"] == pytest.approx(f[dev > 0.3].max())
    assert out.attrs["departure_fluidity"] < 0.02
    np.testing.assert_allclose(out.ratio, pf / f)


# -- bulk prediction of a channel -------------------------------------------------------------
@pytest.mark.parametrize("method", ["interpolate", "hb"])
def test_bulk_prediction_velocity_and_plug(method):
    fc = flow_curve()
    grad_p = 0.12
    ds = channel(12, grad_p)
    pred = bulk_prediction(ds, fc, method=method)
    sd = bulk_plateau(fc, method)
    rate = bulk_shear_rate(fc, ds.line_stress_xy.values, method)
    np.testing.assert_allclose(pred.shear_rate_bulk, rate, rtol=1e-15)
    v = pred.velocity_bulk.values
    # direct integration of the row rates from the lower wall (rows of unit height)
    direct = np.cumsum(rate) - 0.5 * rate
    np.testing.assert_allclose(v, direct, rtol=0, atol=1e-13)
    # zero on both walls: half a row from the first and last row centres
    assert v[0] - 0.5 * rate[0] == pytest.approx(0.0, abs=1e-14)
    assert v[-1] + 0.5 * rate[-1] == pytest.approx(0.0, abs=1e-13)
    assert np.all(v <= 0) and v.min() < 0  # grad_p > 0: flow toward -x
    assert float(pred.plug_half_width) == pytest.approx(sd / grad_p, rel=1e-12)
    assert float(pred.plug_centre) == pytest.approx(6.0, rel=1e-12)
    assert float(pred.flow_rate_bulk) == pytest.approx(v.sum(), rel=1e-12)
    assert np.all(pred.velocity_bulk_lower <= pred.velocity_bulk + 1e-15)
    assert np.all(pred.velocity_bulk_upper >= pred.velocity_bulk - 1e-15)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.testing.assert_allclose(pred.fluidity_bulk, rate / ds.line_stress_xy.values)
    assert all("units" in pred[v].attrs and "long_name" in pred[v].attrs
               for v in pred.data_vars)


def test_bulk_prediction_centre_walls_and_zero_stress_row():
    fc = flow_curve()
    ds = channel(13, 0.15, walls="centre")  # odd width: the middle row has zero stress
    pred = bulk_prediction(ds, fc)
    rate = pred.shear_rate_bulk.values
    assert rate[0] == rate[-1] == 0.0  # inert wall rows
    v = pred.velocity_bulk.values
    assert v[0] == 0.0 and abs(v[-1]) < 1e-14  # walls on the centre lines of rows 0, ly - 1
    direct = np.cumsum(rate) - 0.5 * rate
    np.testing.assert_allclose(v, direct, atol=1e-13)
    assert np.isnan(pred.fluidity_bulk.values[6])
    assert float(pred.plug_half_width) == pytest.approx(bulk_plateau(fc) / 0.15, rel=1e-12)
    seg = np.r_[0.5, np.ones(11), 0.5]
    assert float(pred.flow_rate_bulk) == pytest.approx(np.sum(v * seg), rel=1e-12)


# -- plots -------------------------------------------------------------------------------------
@pytest.fixture
def axes():
    fig, ax = plt.subplots()
    yield ax
    plt.close(fig)


def test_plot_bulk_prediction(axes):
    ds = channel(12, 0.12)
    out = cplot.plot_bulk_prediction(ds, bulk_prediction(ds, flow_curve()), ax=axes)
    assert out is axes and len(axes.lines) == 2
    np.testing.assert_allclose(axes.lines[0].get_ydata(), ds.velocity_mean)


def test_plot_fluidity_fits(axes):
    profiles = [synthetic_profile(w, g, 0.8, "constant", noise=0) for w, g in ((12, 0.12),
                                                                               (16, 0.09))]
    runs = []
    for y, sigma, _, f, _ in profiles:
        ds = channel(y.size, float(sigma[1] - sigma[0]))
        ds["fluidity"] = ("y", f)
        runs.append(ds)
    fit = fit_xi0([p[0] for p in profiles], [p[3] for p in profiles],
                  [p[2] for p in profiles])
    out = cplot.plot_fluidity_fits(runs, [fit, fit], ax=axes)
    assert out is axes and len(axes.lines) == 2 + 2 + 2 * 2  # data, bulk, two fits


def test_plot_babel(axes):
    fc = flow_curve()
    collected = collect_babel([channel(12, 0.12, seed=1), channel(16, 0.09, seed=2)], fc, 0.037)
    out = cplot.plot_babel(collected, ax=axes)
    assert out is axes and len(axes.lines) == 2 and axes.get_xscale() == "log"


def test_plot_plastic_vs_fluidity(axes):
    ds = plastic_fraction_vs_fluidity([channel(12, 0.12, seed=1), channel(16, 0.09, seed=2)])
    out = cplot.plot_plastic_vs_fluidity(ds, ax=axes)
    assert out is axes and len(axes.lines) == 2 + 1 + int(np.isfinite(
        ds.attrs["departure_fluidity"]))


def test_plot_fluctuation_vs_fluidity(axes):
    out = cplot.plot_fluctuation_vs_fluidity([channel(12, 0.12), channel(16, 0.09)], ax=axes)
    assert out is axes and len(axes.lines) == 2


def test_plot_local_flow_curve(axes):
    out = cplot.plot_local_flow_curve(channel(24, 0.06), flow_curve(), ax=axes)
    assert out is axes and len(axes.lines) == 3
    assert axes.get_xscale() == "log" and axes.get_yscale() == "log"
