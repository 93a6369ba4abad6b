"""Real units and calibration: the CSV loader, the unit fit, conversions, the calibration
(issue 13; docs/calibration.md)."""

import math

import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
from epmflow.analysis import calibration as cal
from epmflow.cli import app

runner = CliRunner()


def one_error_line(result) -> str:
    assert "Traceback" not in result.output, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, result.output
    return errors[0]


# a flow curve of the model at the paper's parameters (16 x 16, one seed): its values
# (docs/calibration.md), so that these tests need no simulation
SIM_RATES = np.array(cal.CAL_RATES)
SIM_STRESS = np.array([0.1338, 0.1365, 0.1436, 0.1689, 0.2520, 0.3747, 0.5453, 0.7457, 1.1856,
                       3.0011])
SIM_SEM = SIM_STRESS * 0.003


def test_csv_loader_reads_names_positions_and_samples(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("sample_id,shear_rate_1/s,stress_Pa\nb,2,20\na,1,10\na,3,14\na,2,12\n"
                    "b,1,18\nb,3,23\n")
    curves = cal.load_flow_curve_csv(path)
    assert list(curves) == ["b", "a"]
    np.testing.assert_array_equal(curves["a"].rate, [1, 2, 3])  # sorted by rate
    np.testing.assert_array_equal(curves["a"].stress, [10, 12, 14])
    one = cal.load_flow_curve_csv(path, sample="b", rate_column=1, stress_column="2")
    assert list(one) == ["b"] and one["b"].stress.tolist() == [18, 20, 23]
    plain = tmp_path / "p.csv"
    plain.write_text("rate,tau\n1,5\n10,7\n100,9\n")
    c = cal.load_flow_curve_csv(plain, rate_column="rate", stress_column="tau")
    assert list(c) == [""] and c[""].sample is None
    for kwargs, msg in (({"sample": "z"}, "no sample 'z'"), ({"rate_column": "gdot"},
                                                             "no shear rate column 'gdot'"),
                        ({"stress_column": 7}, "stress column 7")):
        with pytest.raises(ValueError, match=msg):
            cal.load_flow_curve_csv(path, **kwargs)
    bad = tmp_path / "b.csv"
    bad.write_text("shear_rate_1/s,stress_Pa\n1,2\nx,3\n4,5\n")
    with pytest.raises(ValueError, match="line 3"):
        cal.load_flow_curve_csv(bad)
    with pytest.raises(ValueError, match="positive"):
        cal.measured_flow_curve([1, 2, 3], [1, -2, 3])


def test_unit_fit_recovers_known_scales_exactly_without_noise():
    """A model curve stretched by S = 37 Pa and T = 0.02 s is fitted back to 1e-6."""
    curve = cal._Curve(SIM_RATES, SIM_STRESS, SIM_SEM / SIM_STRESS)
    rates = np.logspace(-1.5, 1.5, 11)
    stress = 37.0 * np.exp(curve.g(np.log(rates * 0.02)))
    fit = cal.fit_scales((SIM_RATES, SIM_STRESS, SIM_SEM), cal.measured_flow_curve(rates, stress),
                         scatter=0.01)
    assert fit.stress_scale == pytest.approx(37.0, rel=1e-6)
    assert fit.time_scale == pytest.approx(0.02, rel=1e-6)
    assert fit.rms_relative_residual < 1e-6


@pytest.mark.parametrize("noise_seed", range(6))
def test_unit_fit_recovers_known_scales_within_its_uncertainty(noise_seed):
    """3 % noise (digitised data): the scales within 2.5 of their reported errors for each of
    six noise draws, and the reported errors neither zero nor huge."""
    curve = cal._Curve(SIM_RATES, SIM_STRESS, SIM_SEM / SIM_STRESS)
    rng = np.random.default_rng(noise_seed)
    rates = np.logspace(-2, 2, 13)
    s_true, t_true = 25.0, 0.0178
    stress = s_true * np.exp(curve.g(np.log(rates * t_true)) + 0.03 * rng.standard_normal(13))
    fit = cal.fit_scales((SIM_RATES, SIM_STRESS, SIM_SEM), cal.measured_flow_curve(rates,
                                                                                   stress))
    assert abs(fit.stress_scale - s_true) < 2.5 * fit.stress_scale_err
    assert abs(fit.time_scale - t_true) < 2.5 * fit.time_scale_err
    assert 0.005 < fit.stress_scale_err / fit.stress_scale < 0.2
    assert 0.01 < fit.data_scatter < 0.08  # the scatter estimate finds the 3 %


def test_a_window_wider_than_the_simulated_curve_is_refused():
    rates = np.logspace(-3, 3, 9)
    with pytest.raises(ValueError, match="spans 6.00 decades"):
        cal.fit_scales((SIM_RATES, SIM_STRESS, SIM_SEM),
                       cal.measured_flow_curve(rates, 1 + rates**0.5))


def test_units_convert_to_pa_and_s_and_back():
    cfg = epmflow.default_config().replace(lattice={"lx": 8, "ly": 8},
                                           run={"t_end": 20.0, "record_interval": 5.0,
                                                "progress": False})
    ds = epmflow.simulate(cfg)
    phys = cal.to_physical(ds, 141.0, 0.5)
    assert phys.mean_stress_xy.attrs["units"] == "Pa"
    assert phys.time.attrs["units"] == "s" and phys.shear_rate.attrs["units"] == "1/s"
    np.testing.assert_allclose(phys.mean_stress_xy.values, 141.0 * ds.mean_stress_xy.values)
    np.testing.assert_allclose(phys.time.values, 0.5 * ds.time.values)
    np.testing.assert_allclose(phys.shear_rate.values, ds.shear_rate.values / 0.5)
    np.testing.assert_allclose(phys.strain.values, ds.strain.values)  # dimensionless
    back = cal.to_model(phys)
    for name in ("mean_stress_xy", "time", "shear_rate", "stress_xy"):
        np.testing.assert_allclose(back[name].values, ds[name].values, rtol=1e-14)
        assert back[name].attrs["units"] == ds[name].attrs["units"]


def _analytic_flow_curve(theta, rates):
    """A smooth stand-in for the model's flow curve, with the parameters' roles: a yield
    stress from sigma_uy, a rate scale from x_loc, an exponent from x_res."""
    su, xl, xr = theta
    return 0.6 * su + (rates / (xl * 10)) ** (0.3 + 0.1 * xr) + rates


def test_calibration_recovers_parameters_on_an_exact_model(monkeypatch):
    """The design, surrogate and five-parameter fit, with the simulations replaced by an
    analytic flow curve: noise-free data made from known parameters and scales are fitted to
    within the quadratic surrogate's own error (0.1 %), and the known values are within two
    reported errors (which are large where the curve leaves two parameters degenerate, as
    sigma_uy and the stress scale here, and small where it does not: x_res)."""
    def fake(base, design, rates, seeds=1, client=None, folder=None, progress=False):
        s = np.array([_analytic_flow_curve(row, np.asarray(rates)) for row in design])
        return s, 0.002 * s

    monkeypatch.setattr(cal, "simulate_design", fake)
    truth = np.array([0.2, 0.3, 1.5])
    rates = np.logspace(-2, 2, 13)
    stress = 30.0 * _analytic_flow_curve(truth, rates * 0.02)
    res = cal.calibrate(cal.measured_flow_curve(rates, stress), points=30, rounds=2,
                        scatter=0.01)
    for name, t in zip(cal.NAMES, truth, strict=True):
        assert abs(res.values[name] - t) < 2 * res.errors[name], name
    assert abs(res.scales.stress_scale - 30.0) < 2 * res.scales.stress_scale_err
    assert abs(res.scales.time_scale - 0.02) < 2 * res.scales.time_scale_err
    assert res.scales.rms_relative_residual < 1e-3
    assert res.errors["x_res"] < 0.2 * truth[2]
    assert res.correlation.shape == (5, 5)
    np.testing.assert_allclose(np.diag(res.correlation), 1.0)


@pytest.mark.slow
def test_calibration_recovers_the_models_own_parameters():
    """A synthetic flow curve made by the model itself (8 x 8, another seed than the
    design's, 13 rates over 4 decades, 3 % noise like the digitised data), stretched by S =
    25 Pa and T = 0.0178 s: the calibration (its default 3 rounds of 25 design points, on
    8 x 8 like the synthetic curve: under a minute on one core, against 4 minutes on 16 x 16)
    finds sigma_uy, x_loc, x_res and the scales within 2 of their reported errors, and those
    errors are small enough that a biased fit would show: on 8 x 8 they came out smaller
    than on 16 x 16 (sigma_uy 0.033, x_loc 0.037, against 0.087 and 0.083 in
    docs/calibration.md; deviations 0.03-0.8 of them), so they are bounded here at a quarter
    of the first design box's width."""
    truth = {"sigma_uy": 0.21, "x_loc": 0.30, "x_res": 1.3}
    n = 8
    cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n}, material=truth,
                                           run={"seed": 101})
    from epmflow.analysis.flowcurve import run_flow_curve

    mrates = np.logspace(-2, 2, 13)
    ds = run_flow_curve(cfg, list(mrates * 0.0178), 1, progress=False)
    rng = np.random.default_rng(3)
    noisy = 25.0 * ds.stress.values * np.exp(0.03 * rng.standard_normal(13))
    res = cal.calibrate(cal.measured_flow_curve(mrates, noisy), lattice=n, points=24)
    for k, t in truth.items():
        assert abs(res.values[k] - t) < 2 * res.errors[k], (k, res.values[k], res.errors[k])
    for k in ("sigma_uy", "x_loc"):  # (x_res: the least constrained, docs/calibration.md)
        lo, hi = cal.BOX[k]
        assert res.errors[k] < 0.25 * (hi - lo), (k, res.errors[k])
    assert abs(res.scales.stress_scale - 25.0) < 2 * res.scales.stress_scale_err
    assert abs(res.scales.time_scale - 0.0178) < 2 * res.scales.time_scale_err
    assert res.seconds < 900


def _mason():
    pytest.importorskip("rheodata")
    from importlib import resources

    return resources.files("rheodata.datasets") / "mason1996_fig5" / "data.csv"


def test_mason_emulsions_load_from_rheodata():
    curves = cal.load_flow_curve_csv(str(_mason()))
    assert sorted(curves) == ["phi_0.55", "phi_0.57", "phi_0.58", "phi_0.60", "phi_0.63",
                              "phi_0.65"]
    assert all(c.rate.size >= 12 for c in curves.values())


def test_cli_calibrate_scales_writes_the_named_outputs(tmp_path):
    fc = tmp_path / "fc.nc"
    import xarray as xr

    ds = xr.Dataset({"stress": ("shear_rate", SIM_STRESS, {"units": "sigma_y",
                                                          "long_name": "stress"}),
                     "stress_sem": ("shear_rate", SIM_SEM, {"units": "sigma_y",
                                                           "long_name": "sem"})},
                    coords={"shear_rate": ("shear_rate", SIM_RATES,
                                           {"units": "1/tau", "long_name": "rate"})},
                    attrs={"kind": "flowcurve"})
    epmflow.io.write_dataset(ds, fc)
    out = tmp_path / "c.nc"
    res = runner.invoke(app, ["calibrate", str(_mason()), "--sample", "phi_0.63",
                              "--flowcurve", str(fc), "-o", str(out)])
    assert res.exit_code == 0, res.output
    back = epmflow.io.open_dataset(out)
    for key in ("stress_scale", "stress_scale_err", "time_scale", "time_scale_err",
                "rms_relative_residual"):
        assert math.isfinite(back.attrs[key]), key
    # the paper's parameters put the emulsion's stress unit at tens of Pa (docs)
    assert 10 < back.attrs["stress_scale"] < 40
    assert (tmp_path / "c.png").stat().st_size > 5000
    assert back.stress_measured.attrs["units"] == "Pa"


@pytest.mark.parametrize(("args", "message"), [
    (["--fit", "both"], "--fit: must be one of scales, full"),
    ([], "--sample: "),
    (["--sample", "phi_0.63", "--rate-min", "10", "--rate-max", "1"], "--rate-min: must be "
                                                                       "below"),
    (["--sample", "phi_0.63", "--rate-min", "90"], "fewer than 3 points"),
    (["--sample", "phi_9"], "no sample 'phi_9'"),
    (["--sample", "phi_0.63", "--rate-column", "gdot"], "no shear rate column 'gdot'"),
    (["--sample", "phi_0.63", "--fit", "full", "--flowcurve", "x.nc"], "--flowcurve: only"),
])
def test_cli_calibrate_bad_input_is_one_line(tmp_path, args, message):
    res = runner.invoke(app, ["calibrate", str(_mason()), "-o", str(tmp_path / "o.nc"), *args])
    assert res.exit_code == 2, res.output
    assert message in one_error_line(res)
    assert not list(tmp_path.iterdir())


def test_a_calibration_resumes_from_its_runs_and_plots(tmp_path):
    """With a folder the design's runs are files (the sweep machinery): a second calibration
    reuses them (same result, a fraction of the time); `epmflow plot` draws its file. (The
    model's curves at 6 rates, 1e-3 to 0.3, around the data's 1e-3 to 0.1: the behaviour, in
    a fraction of the default 10 rates' time.)"""
    import time

    rates = np.logspace(-1, 1, 9)
    curve = cal._Curve(SIM_RATES, SIM_STRESS, SIM_SEM / SIM_STRESS)
    data = cal.measured_flow_curve(rates, 20.0 * np.exp(curve.g(np.log(rates * 0.01))))
    kw = {"lattice": 8, "points": 12, "rounds": 1, "folder": tmp_path / "runs",
          "rates": cal.CAL_RATES[2:8]}
    t0 = time.perf_counter()
    first = cal.calibrate(data, **kw)
    t1 = time.perf_counter()
    again = cal.calibrate(data, **kw)
    t2 = time.perf_counter()
    assert again.values == first.values
    np.testing.assert_array_equal(again.stresses, first.stresses)
    assert t2 - t1 < 0.5 * (t1 - t0)
    ds = cal.calibration_dataset(data, first.scales, first.rates, first.fitted_curve, first)
    assert ds.attrs["at_bound"] == (", ".join(first.at_bound) or "none")
    path = tmp_path / "cal.nc"
    epmflow.io.write_dataset(ds, path)
    res = runner.invoke(app, ["plot", str(path), "-o", str(tmp_path / "cal.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cal.png").stat().st_size > 5000
