"""Flow-curve protocol: steady-state statistics and the Herschel-Bulkley fitter."""

import numpy as np
import pytest
import xarray as xr

import epmflow
from epmflow.analysis.flowcurve import (
    batch_sem,
    fit_herschel_bulkley,
    herschel_bulkley,
    run_flow_curve,
    steady_state_stats,
)


def test_fit_recovers_exact_parameters():
    rate = np.geomspace(1e-4, 1, 9)
    stress = herschel_bulkley(rate, 0.13, 40.0, 0.55)
    fit = fit_herschel_bulkley(rate, stress)
    assert fit.sigma_d == pytest.approx(0.13, rel=1e-6)
    assert fit.tau_hb == pytest.approx(40.0, rel=1e-5)
    assert fit.n == pytest.approx(0.55, rel=1e-6)
    assert fit.rms_relative_residual < 1e-8
    assert (fit.rate_min, fit.rate_max, fit.n_points) == (1e-4, 1.0, 9)


def test_fit_errors_match_scatter_of_noisy_fits():
    """The Jacobian standard errors agree with the spread of fits over noise realisations."""
    rng = np.random.default_rng(5)
    rate = np.geomspace(1e-4, 1, 13)
    clean = herschel_bulkley(rate, 0.13, 40.0, 0.5)
    fits = [fit_herschel_bulkley(rate, clean * (1 + 0.02 * rng.standard_normal(rate.size)))
            for _ in range(200)]
    n = np.array([f.n for f in fits])
    n_err = np.median([f.n_err for f in fits])
    assert n.mean() == pytest.approx(0.5, abs=3 * n.std() / np.sqrt(n.size) + 0.005)
    assert n_err == pytest.approx(n.std(), rel=0.3)
    sd = np.array([f.sigma_d for f in fits])
    assert np.median([f.sigma_d_err for f in fits]) == pytest.approx(sd.std(), rel=0.3)


def test_fit_window():
    rate = np.geomspace(1e-4, 1, 9)
    stress = herschel_bulkley(rate, 0.13, 40.0, 0.55)
    stress[-1] *= 3  # an outlier outside the window
    fit = fit_herschel_bulkley(rate, stress, rate_max=0.5)
    assert fit.rate_max == pytest.approx(rate[-2]) and fit.n == pytest.approx(0.55, rel=1e-6)
    with pytest.raises(ValueError):
        fit_herschel_bulkley(rate[:3], stress[:3])


def test_batch_sem_of_ar1_process():
    """Batch means give the standard error of a correlated series: AR(1) with coefficient
    phi has var(mean) = var / N * (1 + phi) / (1 - phi)."""
    rng = np.random.default_rng(2)
    phi, n, reps = 0.9, 20000, 300
    sems, means = [], []
    for _ in range(reps):
        e = rng.standard_normal(n)
        x = np.empty(n)
        x[0] = e[0] / np.sqrt(1 - phi**2)
        for i in range(1, n):
            x[i] = phi * x[i - 1] + e[i]
        m, s = batch_sem(x)
        means.append(m)
        sems.append(s)
    exact = np.sqrt(1 / (1 - phi**2) / n * (1 + phi) / (1 - phi))
    assert np.std(means) == pytest.approx(exact, rel=0.15)
    assert np.mean(sems) == pytest.approx(exact, rel=0.15)


def test_steady_state_discards_transient_and_flags_drift():
    t = np.arange(1, 401) * 0.01
    strain = t.copy()
    stress = np.where(strain < 1.0, strain * 0.5, 0.5) + 0.001 * np.sin(37 * t)
    mk = lambda s: xr.Dataset({  # noqa: E731
        "strain": ("time", strain), "mean_stress_xy": ("time", s),
        "plastic_fraction": ("time", np.full_like(s, 0.1))})
    out = steady_state_stats(mk(stress), strain_transient=1.0)
    assert out["stress"] == pytest.approx(0.5, abs=2e-4)
    assert out["steady"] and out["samples"] == 300  # samples starting at strain >= 1
    drifting = stress + 0.05 * strain
    assert not steady_state_stats(mk(drifting), strain_transient=1.0)["steady"]


def test_flow_curve_dataset_and_monotonic_stress():
    cfg = epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16},
        flowcurve={"strain_total": 3.0, "strain_transient": 1.0, "samples": 200})
    ds = run_flow_curve(cfg, rates=[0.03, 0.1, 0.3, 1.0], seeds=2, progress=False)
    assert ds.stress.dims == ("shear_rate",) and ds.stress_sem.dims == ("shear_rate",)
    assert ds.stress_per_seed.shape == (4, 2)
    assert np.all(np.diff(ds.stress.values) > 0)
    assert np.all(ds.stress_sem.values > 0) and np.all(ds.stress_sem < 0.05 * ds.stress)
    # the seeds' mean and the propagated error
    np.testing.assert_allclose(ds.stress, ds.stress_per_seed.mean("seed"))
    for key in ("hb_sigma_d", "hb_tau_hb", "hb_n", "hb_sigma_d_err", "hb_tau_hb_err",
                "hb_n_err", "hb_rate_min", "hb_rate_max"):
        assert key in ds.attrs
    assert ds.attrs["kind"] == "flowcurve"


# docs/flowcurve.md: the paper's parameters, 32 x 32, refine 2, dt 0.01, 4 seeds (seeds 0-3 of
# ``epmflow flowcurve --set lattice.lx=32 --set lattice.ly=32 --seeds 4``): rate -> (steady
# stress, standard error), and the Herschel-Bulkley fit over all nine rates with its errors.
TABLE_32 = {1e-4: (0.13394, 0.00006), 3e-4: (0.13635, 0.00007), 1e-3: (0.14367, 0.00007),
            3e-3: (0.16886, 0.00021), 1e-2: (0.25296, 0.00045), 3e-2: (0.37655, 0.00066),
            0.1: (0.54452, 0.00058), 0.3: (0.74482, 0.00045), 1.0: (1.18718, 0.00025)}
HB_32 = {"sigma_d": (0.1040, 0.0126), "n": (0.449, 0.039)}


def assert_on_the_table(ds):
    """Every rate's stress within 4 combined standard errors of the table's."""
    for rate, s, e in zip(ds.shear_rate.values, ds.stress.values, ds.stress_sem.values,
                          strict=True):
        ref, ref_err = TABLE_32[float(rate)]
        assert abs(s - ref) < 4 * np.hypot(e, ref_err), (rate, s, e, ref, ref_err)


def test_paper_flow_curve_points_32():
    """The paper's parameters at the table's resolution (32 x 32), one seed, five rates over
    four decades: each steady stress agrees with docs/flowcurve.md's 4-seed table within 4
    combined standard errors (about 0.1 % at 1e-4, 0.5 % at 1e-2). This is what a wrong law
    in a kernel changes and the Herschel-Bulkley exponent does not see: with ``x_loc`` in
    place of ``x_res`` in the dense step's recovery rate the stress at 1 falls to 1.019 (and
    at 0.1 to 0.461) while the fitted n stays 0.435; in the thinned steps' recovery (the low
    rates) the stress at 1e-4 rises to 0.1378 (60 standard errors), n 0.450."""
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32})
    ds = run_flow_curve(cfg, rates=[1e-4, 1e-3, 1e-2, 0.1, 1.0], seeds=1, progress=False)
    assert ds.stress_sem.values.max() < 0.002  # the errors are small enough to mean something
    assert_on_the_table(ds)


@pytest.mark.slow
def test_paper_flow_curve_32():
    """docs/flowcurve.md's table, recomputed by its own protocol (32 x 32, nine rates 1e-4 ...
    1, four seeds; ~40 s): every point within 4 combined standard errors, the low-rate
    plateau, and the Herschel-Bulkley fit over all rates within the table's errors (sigma_d =
    0.104 +- 0.013, n = 0.449 +- 0.039), not only "n about 0.5"."""
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32})
    ds = run_flow_curve(cfg, seeds=4, progress=False)
    print(ds.stress.values, ds.stress_sem.values, ds.attrs["hb_sigma_d"], ds.attrs["hb_n"])
    np.testing.assert_allclose(ds.shear_rate.values, sorted(TABLE_32))
    assert_on_the_table(ds)
    assert 0.13 < ds.stress.values[0] < 0.14  # dynamic yield stress plateau
    assert (ds.attrs["hb_rate_min"], ds.attrs["hb_rate_max"]) == (1e-4, 1.0)
    for key, (ref, err) in HB_32.items():
        assert abs(ds.attrs[f"hb_{key}"] - ref) < err, (key, ds.attrs[f"hb_{key}"])
