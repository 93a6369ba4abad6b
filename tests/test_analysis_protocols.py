"""Analyses and plots of the rheological protocols (oscillatory, start-up, relaxation, creep).

Every Dataset here is synthetic, built on the step grid of the run schema: a sample ending at
``e dt`` is the mean of the post-step values at ``m dt``, ``m = e - L + 1, ..., e``; those means
are computed by brute force over the steps, independently of the closed forms under test.
"""

import ast
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from epmflow.analysis import oscillatory as osc  # noqa: E402
from epmflow.analysis import transients as tr  # noqa: E402
from epmflow.analysis.oscillatory import (  # noqa: E402
    amplitude_sweep,
    frequency_sweep,
    harmonic_basis,
    lissajous,
    oscillatory_moduli,
)
from epmflow.analysis.transients import (  # noqa: E402
    creep_analysis,
    overshoot_summary,
    relaxation_analysis,
    residual_summary,
    startup_overshoot,
    viscosity_bifurcation,
)
from epmflow.plotting import protocols as pp  # noqa: E402

# ----------------------------------------------------------------------------- builders


def step_grid(dt, steps, n_samples):
    """End times (N,) and the step times of every sample (N, L)."""
    e = steps * np.arange(1, n_samples + 1)
    m = e[:, None] - steps + 1 + np.arange(steps)[None, :]
    return e * dt, m * dt


def run_dataset(time, dt, steps, **variables_and_attrs):
    data = {k: ("time", np.asarray(v, dtype=float)) for k, v in variables_and_attrs.items()
            if isinstance(v, np.ndarray)}
    attrs = {k: v for k, v in variables_and_attrs.items() if not isinstance(v, np.ndarray)}
    return xr.Dataset(data, coords={"time": ("time", time, {"units": "tau"})},
                      attrs={"dt": dt, "sample_steps": steps, **attrs})


def oscillatory_run(signal, gamma0, omega, dt, steps, periods, noise=0.0, seed=0):
    """``signal(t)`` (stress at step times) averaged over each sample, plus Gaussian noise."""
    n = int(round(periods * 2 * np.pi / omega / (steps * dt)))
    time, tm = step_grid(dt, steps, n)
    stress = signal(tm).mean(axis=1)
    if noise:
        stress = stress + noise * np.random.default_rng(seed).standard_normal(n)
    strain = gamma0 * np.sin(omega * time)
    return run_dataset(time, dt, steps, mean_stress_xy=stress, strain=strain,
                       shear_rate=np.gradient(strain, time), plastic_fraction=0 * time,
                       mean_stress_xx=0 * time, protocol="oscillatory",
                       strain_amplitude=gamma0, angular_frequency=omega)


def viscoelastic(gamma0, omega, g1, g2, offset=0.0, third=(0.0, 0.0)):
    def signal(t):
        w = omega * t
        return (offset + gamma0 * (g1 * np.sin(w) + g2 * np.cos(w))
                + third[0] * np.sin(3 * w) + third[1] * np.cos(3 * w))
    return signal


# ----------------------------------------------------------------------------- oscillatory


# (phases up to ~200 rad: beyond, the brute force itself loses ~eps * phase)
@pytest.mark.parametrize("dt, steps, omega, n, samples", [
    (0.01, 7, 0.3, 1, 40), (0.05, 10, 2 * np.pi / 0.5, 1, 20), (0.02, 1, 1.7, 5, 40),
    (0.1, 4, np.pi / 0.1, 1, 10),                    # n omega dt = pi
    (0.1, 6, 2 * np.pi / 0.1 * (1 + 1e-9), 1, 5),    # n omega dt ~ 2 pi: sin(x/2) ~ 0
    (0.1, 5, 2 * np.pi / 0.1 * (1 + 1e-3), 2, 4),    # n omega dt ~ 4 pi
    (0.01, 33, 2 * np.pi / 3.3, 3, 20),
])
def test_harmonic_basis_is_the_mean_over_the_steps(dt, steps, omega, n, samples):
    time, tm = step_grid(dt, steps, samples)
    s, c = harmonic_basis(time, dt, steps, omega, n)
    np.testing.assert_allclose(s, np.sin(n * omega * tm).mean(axis=1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(c, np.cos(n * omega * tm).mean(axis=1), rtol=0, atol=1e-13)


def test_harmonic_basis_rejects_times_off_the_step_grid():
    with pytest.raises(ValueError, match="multiples of dt"):
        harmonic_basis(np.array([0.105, 0.2]), 0.01, 10, 1.0)


ELASTIC_CASES = [
    (0.01, 100, 0.1),             # sample 1 tau, period 62.8 tau: not commensurate
    (0.05, 13, 2 * np.pi / 7.3),  # sample 0.65 tau, period 7.3 tau
    (0.1, 1, 1.0),                # one step per sample
    (0.02, 37, 2 * np.pi / 3),    # sample 0.74 tau, period 3 tau
    (0.01, 50, 2 * np.pi / 10),   # commensurate: 20 samples a period
]


@pytest.mark.parametrize("mu", [1.0, 0.7])
@pytest.mark.parametrize("dt, steps, omega", ELASTIC_CASES)
def test_elastic_limit_gives_g_storage_mu_and_no_loss(mu, dt, steps, omega):
    gamma0 = 0.05
    ds = oscillatory_run(viscoelastic(gamma0, omega, mu, 0.0), gamma0, omega, dt, steps, 6.5)
    res = oscillatory_moduli(ds)
    assert int(res.n_cycles) == 4
    assert abs(float(res.storage_modulus) - mu) < 1e-10
    assert abs(float(res.loss_modulus)) < 1e-10
    assert float(res.storage_modulus_sem) < 1e-10
    assert abs(float(res.phase_angle)) < 1e-8
    assert abs(float(res.stress_amplitude) - mu * gamma0) < 1e-11
    np.testing.assert_allclose(res.harmonic_ratio.sel(harmonic=[3, 5]), 0, atol=1e-9)
    for name in res.variables:
        assert "units" in res[name].attrs and "long_name" in res[name].attrs, name


def test_coarse_sampling_drops_the_unresolved_harmonics():
    # sample 0.74 tau, period 1 tau: 5 samples in the 4 kept cycles, too few for n = 5
    ds = oscillatory_run(viscoelastic(0.05, 2 * np.pi, 0.7, 0.0), 0.05, 2 * np.pi, 0.02, 37,
                         6.5)
    res = oscillatory_moduli(ds)
    assert abs(float(res.storage_modulus) - 0.7) < 1e-10 and abs(float(res.loss_modulus)) < 1e-10
    assert list(res.attrs["unresolved_harmonics"]) == [5]
    assert np.isnan(float(res.harmonic_ratio.sel(harmonic=5)))
    assert np.isnan(float(res.storage_modulus_sem))  # one sample a cycle: no per-cycle fit


def test_viscoelastic_moduli_recovered_within_their_error():
    gamma0, omega, g1, g2, noise = 0.05, 2 * np.pi / 8, 0.8, 0.3, 0.005
    ds = oscillatory_run(viscoelastic(gamma0, omega, g1, g2, offset=0.02), gamma0, omega,
                         0.01, 20, 22, noise=noise, seed=3)
    res = oscillatory_moduli(ds)
    assert int(res.n_cycles) == 20
    gs, gl = float(res.storage_modulus), float(res.loss_modulus)
    s_gs, s_gl = float(res.storage_modulus_sem), float(res.loss_modulus_sem)
    # least-squares error of a sine coefficient from M samples of noise `noise`
    expected = noise * math.sqrt(2.0 / (40 * 20)) / gamma0
    assert 0.5 * expected < s_gs < 2.0 * expected
    assert 0.5 * expected < s_gl < 2.0 * expected
    assert abs(gs - g1) < 4 * s_gs
    assert abs(gl - g2) < 4 * s_gl
    assert abs(float(res.stress_offset) - 0.02) < 0.002
    assert abs(float(res.phase_angle) - math.degrees(math.atan2(g2, g1))) < 2.0


def test_third_harmonic_ratio():
    gamma0, omega, g1, g2, a3, b3 = 0.3, 2 * np.pi / 5, 0.6, 0.4, -0.02, 0.015
    ds = oscillatory_run(viscoelastic(gamma0, omega, g1, g2, third=(a3, b3)), gamma0, omega,
                         0.01, 9, 5.2)
    res = oscillatory_moduli(ds, harmonics=(1, 3, 5))
    assert list(res.harmonic.values) == [1, 3, 5]
    assert abs(float(res.harmonic_in_phase.sel(harmonic=3)) - a3) < 1e-12
    assert abs(float(res.harmonic_out_of_phase.sel(harmonic=3)) - b3) < 1e-12
    ratio = math.hypot(a3, b3) / (gamma0 * math.hypot(g1, g2))
    assert abs(float(res.harmonic_ratio.sel(harmonic=3)) - ratio) < 1e-10
    assert abs(float(res.harmonic_ratio.sel(harmonic=5))) < 1e-10
    assert float(res.harmonic_ratio.sel(harmonic=1)) == 1.0
    assert abs(float(res.storage_modulus) - g1) < 1e-11


def test_fewer_than_one_cycle_is_an_error():
    ds = oscillatory_run(viscoelastic(0.1, 1.0, 1.0, 0.0), 0.1, 1.0, 0.01, 10, 2.9)
    with pytest.raises(ValueError, match="whole cycle"):
        oscillatory_moduli(ds, transient_cycles=2.0)
    assert int(oscillatory_moduli(ds, transient_cycles=1.0).n_cycles) == 1
    assert np.isnan(float(oscillatory_moduli(ds, transient_cycles=1.0).storage_modulus_sem))


def test_lissajous_returns_the_last_whole_cycle():
    gamma0, omega = 0.1, 2 * np.pi / 4
    ds = oscillatory_run(viscoelastic(gamma0, omega, 1.0, 0.0), gamma0, omega, 0.01, 10, 3.5)
    loop = lissajous(ds)
    assert loop.sizes["sample"] == 40 and loop.attrs["cycle"] == 2
    np.testing.assert_allclose(loop.time.values, np.arange(81, 121) * 0.1)
    np.testing.assert_allclose(loop.stress, loop.strain, atol=1e-14)  # elastic, mu = 1
    assert lissajous(ds, cycle=0).time.values[0] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="out of range"):
        lissajous(ds, cycle=3)


GAMMA_C, G_C = 0.137, 0.9


def sweep_runs(amplitudes, seeds=2):
    """Power-law moduli crossing at GAMMA_C: G'/G'' = (gamma0/GAMMA_C)^-0.4."""
    omega, runs = 2 * np.pi / 8, []
    for i, gamma0 in enumerate(amplitudes):
        g1 = G_C * (gamma0 / GAMMA_C) ** -0.6
        g2 = G_C * (gamma0 / GAMMA_C) ** -0.2
        for k in range(seeds):
            runs.append(oscillatory_run(viscoelastic(gamma0, omega, g1, g2), gamma0, omega,
                                        0.05, 4, 8, noise=0.01 * gamma0, seed=100 * i + k))
    return runs


@pytest.fixture(scope="module")
def amp_sweep():
    return amplitude_sweep(sweep_runs(np.geomspace(0.02, 1.0, 8)[::-1]))


def test_amplitude_sweep_recovers_the_crossover(amp_sweep):
    sw = amp_sweep
    assert np.all(np.diff(sw.strain_amplitude.values) > 0)
    assert list(sw.n_seeds.values) == [2] * 8
    gc, err = sw.attrs["crossover_strain"], sw.attrs["crossover_strain_err"]
    assert 0 < err < 0.01 * GAMMA_C
    assert abs(gc - GAMMA_C) < 3 * err + 1e-12
    assert abs(gc - GAMMA_C) < 0.03 * GAMMA_C
    sc, sc_err = sw.attrs["crossover_stress"], sw.attrs["crossover_stress_err"]
    assert abs(sc - G_C * math.sqrt(2) * GAMMA_C) < 0.03 * sc
    assert sc_err > 0 and sw.attrs["crossover_mc_used"] > 0.9


def test_sweep_seed_errors_combine_and_fall_back_to_the_spread():
    runs = sweep_runs([0.05], seeds=3)
    res = [oscillatory_moduli(r) for r in runs]
    sw = amplitude_sweep(runs)
    gp = np.array([float(r.storage_modulus) for r in res])
    sems = np.array([float(r.storage_modulus_sem) for r in res])
    assert float(sw.storage_modulus[0]) == pytest.approx(gp.mean(), rel=1e-14)
    assert float(sw.storage_modulus_sem[0]) == pytest.approx(math.sqrt((sems**2).sum()) / 3)
    res[1]["storage_modulus_sem"] = res[1]["storage_modulus_sem"] * np.nan
    sw = amplitude_sweep(res)
    assert float(sw.storage_modulus_sem[0]) == pytest.approx(gp.std(ddof=1) / math.sqrt(3))
    assert np.isnan(sw.attrs["crossover_strain"]) and "fewer than two" in sw.attrs[
        "crossover_note"]


def test_amplitude_sweep_without_crossover_says_why():
    sw = amplitude_sweep(sweep_runs([0.02, 0.04, 0.08], seeds=1))
    assert np.isnan(sw.attrs["crossover_strain"]) and np.isnan(sw.attrs["crossover_stress_err"])
    assert "G' > G''" in sw.attrs["crossover_note"]


def test_frequency_sweep_maxwell_moduli_sorted():
    gamma0, tau_m, runs = 0.02, 2.0, []
    omegas = [3.0, 0.2, 1.0, 0.5]
    for omega in omegas:
        wt = omega * tau_m
        g1, g2 = wt**2 / (1 + wt**2), wt / (1 + wt**2)
        steps = max(1, round(2 * np.pi / omega / 40 / 0.01))
        runs.append(oscillatory_run(viscoelastic(gamma0, omega, g1, g2), gamma0, omega, 0.01,
                                    steps, 3.5))
    sw = frequency_sweep(runs)
    w = np.sort(omegas)
    np.testing.assert_array_equal(sw.angular_frequency.values, w)
    wt = w * tau_m
    np.testing.assert_allclose(sw.storage_modulus, wt**2 / (1 + wt**2), atol=1e-10)
    np.testing.assert_allclose(sw.loss_modulus, wt / (1 + wt**2), atol=1e-10)
    assert sw.attrs["strain_amplitude"] == gamma0
    with pytest.raises(ValueError, match="one strain_amplitude"):
        frequency_sweep(runs + sweep_runs([0.05], seeds=1))


# ----------------------------------------------------------------------------- start-up


def startup_run(t_w=5.0, rate=0.1, noise=0.002, seed=0, peak=0.6, steady=0.45):
    """Elastic rise sigma = gamma up to gamma = peak, then decay to `steady` (rest at 0.7)."""
    dt, steps = 0.01, 10
    time, _ = step_grid(dt, steps, int((t_w + 40.0) / (dt * steps)))
    strain = rate * np.clip(time - t_w, 0, None)
    stress = np.where(strain <= peak, strain,
                      steady + (peak - steady) * np.exp(-(strain - peak) / 0.15))
    rng = np.random.default_rng(seed)
    stress = np.where(time <= t_w + 1e-9, 0.7, stress + noise * rng.standard_normal(time.size))
    return run_dataset(time, dt, steps, mean_stress_xy=stress, strain=strain,
                       shear_rate=np.where(time > t_w, rate, 0.0), protocol="startup",
                       waiting_time=t_w).assign_attrs(shear_rate=rate)


def test_startup_overshoot_peak_and_plateau():
    raw = startup_overshoot(startup_run(), steady_strain=2.0, smooth_strain=0.0)
    assert abs(float(raw.peak_stress) - 0.6) < 0.01  # the rest (at 0.7) is excluded
    res = startup_overshoot(startup_run(), steady_strain=2.0)
    # white noise 0.002 on every sample: the adaptive mean keeps the cusp within ~2 % (a
    # fixed mean over 0.05 of strain, 5 samples here, gives 0.588)
    assert abs(float(res.peak_stress) - 0.6) < 0.006
    assert abs(float(res.peak_strain) - 0.6) < 0.03
    st, sem = float(res.steady_stress), float(res.steady_stress_sem)
    assert 0 < sem < 5e-4 and abs(st - 0.45) < 4 * sem
    assert float(res.overshoot) == pytest.approx(float(res.peak_stress) / st - 1)
    assert abs(float(res.overshoot) - 1 / 3) < 0.015
    assert 0 < float(res.overshoot_err) < 0.02 and float(res.overshoot) > 10 * float(
        res.overshoot_err)  # resolved
    assert float(res.stress_at_rest_end) == 0.7
    assert int(res.n_steady_samples) == 201
    no_rest = startup_overshoot(startup_run(t_w=0.0))
    assert np.isnan(float(no_rest.stress_at_rest_end))


def test_a_sharp_deterministic_peak_is_kept():
    """Without noise (the elastic loading from rest is deterministic) the peak is the largest
    sample, a cusp included: no smoothing applies where there is no noise; a linear ramp is
    smoothed without bias."""
    res = startup_overshoot(startup_run(noise=0.0), steady_strain=2.0)
    raw = startup_overshoot(startup_run(noise=0.0), steady_strain=2.0, smooth_strain=0.0)
    assert float(res.peak_stress) == pytest.approx(float(raw.peak_stress), abs=1e-12)
    assert abs(float(res.peak_stress) - 0.6) < 1e-3 and int(res.peak_samples) == 1
    assert float(res.overshoot) == pytest.approx(0.6 / 0.45 - 1, abs=2e-3)
    ramp = np.linspace(0.0, 1.0, 41)
    sm, n = tr._adaptive_smooth(ramp, np.zeros(41), 3)
    np.testing.assert_allclose(sm, ramp, atol=1e-12)
    assert n[20] == 7 and n[0] == 1  # the full width inside, one sample at the (open) end


def test_the_peak_precedes_the_steady_window():
    """A larger excursion inside the steady window (strain >= steady_strain) is not the
    overshoot's peak; it does enter the noise overshoot measured there."""
    ds = startup_run(noise=0.0)
    s = ds["mean_stress_xy"].values.copy()
    g = ds["strain"].values
    s[np.argmin(np.abs(g - 2.5))] = 0.9  # one sample, well inside the steady window
    ds["mean_stress_xy"] = ("time", s)
    res = startup_overshoot(ds, steady_strain=2.0)
    assert float(res.peak_strain) == pytest.approx(0.6, abs=0.011)
    assert float(res.peak_stress) == pytest.approx(0.6, abs=1e-3)
    assert float(res.noise_overshoot) > 0.5  # (0.9 / 0.45 - 1) scaled


def test_smoothing_removes_the_noise_bias_of_the_peak():
    """A start-up that continues a steady flow (no overshoot) with noisy samples: the largest
    raw sample sits ~3 noise amplitudes above the plateau, the adaptive peak much closer, and
    within two of its errors (the noise overshoot measured on the steady window) of 0."""
    runs = [startup_run(t_w=0.0, peak=0.45, steady=0.45, noise=0.01, seed=s) for s in range(5)]
    raw = [float(startup_overshoot(r, smooth_strain=0.0).overshoot) for r in runs]
    res = [startup_overshoot(r) for r in runs]
    smooth = [float(r.overshoot) for r in res]
    assert np.mean(raw) > 0.05  # > 2.5 noise amplitudes / 0.45
    assert np.mean(smooth) < 0.65 * np.mean(raw)
    for r in res:
        assert 0.01 < float(r.noise_overshoot) < 0.05
        assert float(r.overshoot) < 2 * float(r.overshoot_err)
        assert float(r.overshoot_err) >= float(r.noise_overshoot)


def test_local_noise_is_the_sample_noise_and_zero_on_a_ramp():
    rng = np.random.default_rng(3)
    x = 0.02 * np.arange(4000) + 0.01 * rng.standard_normal(4000)
    noise = tr._local_noise(x, 50)
    assert abs(float(np.median(noise)) - 0.01) < 0.0008
    assert np.all(tr._local_noise(0.3 * np.arange(100.0), 10) < 1e-12)


def test_overshoot_summary_groups_seeds():
    runs = [startup_run(t_w=t_w, seed=s, peak=0.5 + 0.01 * s + 0.02 * t_w)
            for t_w in (10.0, 1.0) for s in range(3)] + [startup_run(t_w=3.0, seed=7)]
    out = overshoot_summary(runs, by="waiting_time")
    np.testing.assert_array_equal(out.waiting_time.values, [1.0, 3.0, 10.0])
    np.testing.assert_array_equal(out.n_seeds.values, [3, 1, 3])
    peaks = np.array([float(startup_overshoot(r).peak_stress) for r in runs[3:6]])
    assert float(out.peak_stress[0]) == pytest.approx(peaks.mean())
    assert float(out.peak_stress_sem[0]) == pytest.approx(peaks.std(ddof=1) / math.sqrt(3))
    assert np.isnan(float(out.overshoot_sem[1]))
    assert set(out.data_vars) >= {"peak_strain", "steady_stress", "steady_stress_sem"}
    with pytest.raises(ValueError, match="by must be"):
        overshoot_summary(runs, by="seed")


# ----------------------------------------------------------------------------- relaxation

SIGMA_0, SIGMA_RES, TAU_R, BETA = 0.5, 0.2, 3.0, 0.6


def relaxation_run(rate=0.1, seed=0, residual=SIGMA_RES, noise=0.001):
    dt, steps, t_c = 0.05, 4, 20.0
    time, tm = step_grid(dt, steps, int((t_c + 200.0) / (dt * steps)))
    after = np.clip(tm - t_c, 0, None)
    point = np.where(tm <= t_c, SIGMA_0,
                     residual + (SIGMA_0 - residual) * np.exp(-((after / TAU_R) ** BETA)))
    stress = point.mean(axis=1) + noise * np.random.default_rng(seed).standard_normal(time.size)
    return run_dataset(time, dt, steps, mean_stress_xy=stress, strain=0 * time,
                       protocol="relaxation", cessation_time=t_c).assign_attrs(shear_rate=rate)


def test_relaxation_recovers_the_stretched_exponential():
    res = relaxation_analysis(relaxation_run())
    assert res.sizes["time_since_cessation"] == 1000
    assert float(res.time_since_cessation[0]) == pytest.approx(0.125)  # centroid of 4 steps
    assert abs(float(res.stress_before) - SIGMA_0) < 4 * float(res.stress_before_sem)
    r, r_sem = float(res.residual_stress), float(res.residual_stress_sem)
    assert 0 < r_sem < 3e-4 and abs(r - SIGMA_RES) < 4 * r_sem
    tau, tau_err = float(res.relaxation_time), float(res.relaxation_time_err)
    beta, beta_err = float(res.stretching_exponent), float(res.stretching_exponent_err)
    assert abs(tau - TAU_R) < 0.02 * TAU_R and abs(tau - TAU_R) < 5 * tau_err
    assert abs(beta - BETA) < 0.02 * BETA and abs(beta - BETA) < 5 * beta_err
    assert abs(float(res.fit_residual_stress) - SIGMA_RES) < 1e-3
    assert abs(float(res.half_time) - TAU_R * math.log(2) ** (1 / BETA)) < 0.05
    assert "fit_note" not in res.attrs


def test_residual_summary_groups_by_rate():
    runs = [relaxation_run(rate=g, seed=s, residual=0.2 + g) for g in (0.1, 0.01)
            for s in range(2)]
    out = residual_summary(runs)
    np.testing.assert_allclose(out.shear_rate.values, [0.01, 0.1])
    np.testing.assert_allclose(out.residual_stress.values, [0.21, 0.3], atol=1e-3)
    assert np.all(out.residual_stress_sem.values > 0) and list(out.n_seeds.values) == [2, 2]


# ----------------------------------------------------------------------------- creep


def creep_run(sigma, flows, t_f=50.0, seed=0):
    """Primary creep spike, then arrest (rate -> 0) or fluidisation at t_f to rate r_f."""
    dt, steps = 0.1, 10
    time, _ = step_grid(dt, steps, 400)
    tc = time - 0.5 * (steps - 1) * dt
    rng = np.random.default_rng(seed)
    rate = 0.01 * np.exp(-tc / 2.0) + 1e-7 * rng.standard_normal(time.size)
    if flows:
        rate += 0.05 * (sigma - 0.45) / (1 + np.exp(-(tc - t_f) / 3.0))
    strain = sigma + np.cumsum(rate * steps * dt)
    return run_dataset(time, dt, steps, strain=strain, shear_rate=rate, protocol="shear_stress",
                       shear_stress=sigma)


@pytest.fixture(scope="module")
def creep_runs():
    runs = []
    for sigma in (0.3, 0.4, 0.5, 0.6, 0.7):
        for k in range(2):
            flows = sigma > 0.55 or (sigma == 0.5 and k == 0)
            runs.append(creep_run(sigma, flows, t_f=50.0 + 10 * k, seed=k))
    return runs


def test_creep_flowing_and_arrested(creep_runs):
    flowing = creep_analysis(creep_runs[6])  # 0.6, seed 0
    assert bool(flowing.flowing)
    assert float(flowing.final_rate) == pytest.approx(0.05 * 0.15, rel=1e-3)
    assert abs(float(flowing.fluidisation_time) - 50.0) < 0.5
    arrested = creep_analysis(creep_runs[2])
    assert not bool(arrested.flowing) and np.isnan(float(arrested.fluidisation_time))
    assert abs(float(arrested.final_rate)) < 1e-7


def test_creep_flow_needs_the_floor_and_three_errors():
    """A run flows when its final rate exceeds both ``rate_floor`` and three standard errors:
    a steady rate below the floor is arrested, and so is a noisy rate whose mean, above the
    floor, is within its errors of 0."""
    run = creep_run(0.4, flows=False)
    below = run.assign(shear_rate=("time", np.full(run.sizes["time"], 5e-7)))
    res = creep_analysis(below)
    assert float(res.final_rate) == pytest.approx(5e-7) and not bool(res.flowing)
    rng = np.random.default_rng(11)
    noisy = run.assign(shear_rate=("time", 3e-5 + 1e-3 * rng.standard_normal(run.sizes["time"])))
    res = creep_analysis(noisy)
    final, sem = float(res.final_rate), float(res.final_rate_sem)
    assert 1e-6 < final < 3 * sem  # above the floor, but not resolved
    assert not bool(res.flowing) and np.isnan(float(res.fluidisation_time))
    steady = run.assign(shear_rate=("time", 3e-3 + 1e-4 * rng.standard_normal(run.sizes["time"])))
    assert bool(creep_analysis(steady).flowing)


def test_viscosity_bifurcation_brackets_the_critical_stress(creep_runs):
    bif = viscosity_bifurcation(creep_runs)
    np.testing.assert_allclose(bif.flowing_fraction, [0, 0, 0.5, 1, 1])
    assert bif.attrs["critical_stress_low"] == 0.4
    assert bif.attrs["critical_stress_high"] == 0.6
    assert bif.attrs["critical_stress"] == pytest.approx(0.5)
    assert float(bif.fluidisation_time.sel(shear_stress=0.6)) == pytest.approx(55.0, abs=0.5)
    assert np.isnan(float(bif.fluidisation_time_sem.sel(shear_stress=0.5)))
    sems = [float(creep_analysis(r).final_rate_sem) for r in creep_runs[8:]]
    assert float(bif.final_rate_sem[-1]) == pytest.approx(math.hypot(*sems) / 2)
    low_only = viscosity_bifurcation(creep_runs[:4])
    assert np.isnan(low_only.attrs["critical_stress"])
    assert "every seed flows" in low_only.attrs["critical_stress_note"]


# ----------------------------------------------------------------------------- plots


@pytest.fixture
def ax():
    fig, ax = plt.subplots()
    yield ax
    plt.close(fig)


@pytest.mark.parametrize("against", ["strain", "shear_rate"])
def test_plot_lissajous(ax, against):
    gamma0, omega = 0.1, 2 * np.pi / 4
    ds = oscillatory_run(viscoelastic(gamma0, omega, 0.5, 0.5), gamma0, omega, 0.01, 10, 3.5)
    assert pp.plot_lissajous(ds, ax=ax, against=against) is ax
    assert len(ax.lines) == 1
    x, y = ax.lines[0].get_data()
    loop = lissajous(ds)
    assert x.size == loop.sizes["sample"] + 1
    np.testing.assert_allclose(x[:-1], loop[against])
    np.testing.assert_allclose(y[:-1], loop.stress)
    assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel()


def test_plot_moduli_sweep(ax, amp_sweep):
    assert pp.plot_moduli_sweep(amp_sweep, ax=ax) is ax
    assert len(ax.containers) == 2
    np.testing.assert_allclose(ax.containers[0].lines[0].get_ydata(),
                               amp_sweep.storage_modulus)
    np.testing.assert_allclose(ax.containers[1].lines[0].get_ydata(), amp_sweep.loss_modulus)
    vlines = [ln for ln in ax.lines if ln not in (c.lines[0] for c in ax.containers)]
    assert len(vlines) == 1
    assert vlines[0].get_xdata()[0] == pytest.approx(amp_sweep.attrs["crossover_strain"])
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"


def test_plot_startup(ax):
    runs = [startup_run(t_w=t_w) for t_w in (1.0, 5.0, 10.0)]
    assert pp.plot_startup(runs, ax=ax) is ax
    curves = [ln for ln in ax.lines if ln.get_linestyle() == "-"]
    assert len(curves) == 3 and len(ax.containers) == 3  # a line and a peak marker per run
    assert "t_w" in ax.get_legend().get_texts()[2].get_text()
    x, _ = curves[1].get_data()
    assert x[0] > 0 and x.size == 400  # the 50 rest samples of t_w = 5 are left out
    (px,), (py,) = ax.containers[1].lines[0].get_data()
    res = startup_overshoot(runs[1])
    assert (px, py) == (float(res.peak_strain), float(res.peak_stress))


def test_plot_relaxation(ax):
    runs = [relaxation_run(rate=g) for g in (0.1, 0.01)]
    assert pp.plot_relaxation(runs, ax=ax) is ax
    assert len(ax.lines) == 2 and ax.get_xscale() == "log"
    fig, ax2 = plt.subplots()
    pp.plot_relaxation([relaxation_analysis(r) for r in runs], ax=ax2, fit=True)
    assert len(ax2.lines) == 4
    plt.close(fig)


def test_plot_creep(ax, creep_runs):
    assert pp.plot_creep(creep_runs, ax=ax) is ax
    assert len(ax.lines) == 10
    assert len(ax.get_legend().get_texts()) == 5
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"


def test_plot_bifurcation(ax, creep_runs):
    bif = viscosity_bifurcation(creep_runs)
    assert pp.plot_bifurcation(bif, ax=ax) is ax
    assert len(ax.containers) == 1
    np.testing.assert_allclose(ax.containers[0].lines[0].get_xdata(), bif.shear_stress)
    y = ax.containers[0].lines[0].get_ydata()
    np.testing.assert_allclose(y[-2:], bif.final_rate[-2:])
    np.testing.assert_array_equal(y[:2], 1e-6)  # arrested: drawn at the rate floor
    assert len(ax.patches) == 1  # the shaded bracket
    assert len(ax.lines) == 2    # the data and the midpoint
    assert ax.lines[1].get_xdata()[0] == pytest.approx(0.5)


@pytest.mark.parametrize("module", [osc, tr, pp])
def test_no_module_level_matplotlib_import(module):
    """matplotlib is imported inside the plot functions only (importing epmflow stays light)."""
    tree = ast.parse(Path(module.__file__).read_text())
    for node in tree.body:
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        assert not any(n.split(".")[0] == "matplotlib" for n in names), module.__name__
