"""The time-dependent protocols (oscillatory, start-up, relaxation), plane Couette flow and
convection in simple shear: exact limits, schedules, conservation laws, restarts."""

import numpy as np
import pytest

import epmflow
from epmflow.analysis.oscillatory import harmonic_basis
from epmflow.simulation import Simulation


def base(**tables):
    # (the automatic paths from the first step: the realisations the numbers below were
    # pinned on, before run.auto_after_updates)
    run = {"progress": False, "snapshots": False, "auto_after_updates": 0,
           **tables.pop("run", {})}
    return epmflow.default_config().replace(lattice={"lx": 16, "ly": 16}, run=run, **tables)


def oscillatory(amplitude, omega, t_end, **tables):
    loading = {"protocol": "oscillatory", "strain_amplitude": amplitude,
               "angular_frequency": omega}
    return base(loading=loading, run={"t_end": t_end}, **tables)


# -- oscillatory shear ------------------------------------------------------------------
@pytest.mark.parametrize("mu,omega", [(1.0, 0.3), (0.7, 0.3), (1.0, 0.77)])
def test_oscillatory_elastic_limit_is_exact(mu, omega):
    """Below sigma_uy no block can yield: the stress is mu gamma(t) on every step, so the
    moduli are G' = mu and G'' = 0 to round-off (commensurate period or not), the recorded
    strain is gamma_0 sin(omega t) and the stress the step-averaged mu gamma_0 sin."""
    ds = epmflow.simulate(oscillatory(0.05, omega, 120.0, material={"mu": mu}))
    assert float(ds.plastic_fraction.max()) == 0.0
    assert abs(float(ds.storage_modulus) - mu) < 1e-12
    assert abs(float(ds.loss_modulus)) < 1e-12
    t = ds.time.values
    np.testing.assert_allclose(ds.strain.values, 0.05 * np.sin(omega * t), rtol=0, atol=1e-13)
    s1, _ = harmonic_basis(t, ds.attrs["dt"], ds.attrs["sample_steps"], omega)
    np.testing.assert_allclose(ds.mean_stress_xy.values, mu * 0.05 * s1, rtol=0, atol=1e-13)
    assert ds.storage_modulus.attrs["units"] == "sigma_y"
    assert int(ds.n_cycles) >= 3 and ds.attrs["sample_steps"] * ds.attrs["dt"] == pytest.approx(
        2 * np.pi / omega / 64, rel=0.02)


def test_oscillatory_above_yield_dissipates():
    """Beyond the yield strain the response is viscoelastic: G' drops below mu, G'' > 0, and
    the third harmonic appears; the plastic activity follows the strain cycle."""
    ds = epmflow.simulate(oscillatory(0.5, 0.3, 150.0))
    g1, g2 = float(ds.storage_modulus), float(ds.loss_modulus)
    e1, e2 = float(ds.storage_modulus_sem), float(ds.loss_modulus_sem)
    # pinned: seeds 0, 1, 2 of this run give G' 0.9384, 0.9339, 0.9320 (+- 0.006-0.008 over
    # cycles), G'' 0.2855, 0.2990, 0.2930 (+- 0.006-0.007), third harmonic 0.025-0.029
    assert 0.003 < e1 < 0.012 and 0.003 < e2 < 0.012
    assert abs(g1 - 0.9348) < 3 * e1 and abs(g2 - 0.2925) < 3 * e2
    assert abs(float(ds.harmonic_ratio.sel(harmonic=3)) - 0.0275) < 0.006
    assert ds.plastic_fraction.values.max() > 0.05


def test_oscillatory_run_too_short_for_a_cycle_says_so():
    ds = epmflow.simulate(oscillatory(0.05, 0.1, 20.0))
    assert np.isnan(float(ds.storage_modulus))
    assert "fewer than one whole cycle" in ds.attrs["moduli_note"]


# -- start-up and relaxation ------------------------------------------------------------
def test_startup_schedule_and_overshoot():
    """Rest, then shear: the strain is 0 and a stress-free lattice stays stress-free at rest;
    then strain = rate (t - t_w) and the stress overshoots its steady value."""
    from epmflow.analysis.transients import startup_overshoot

    cfg = base(loading={"protocol": "startup", "shear_rate": 0.05},
               startup={"waiting_time": 10.0}, run={"t_end": 100.0})
    ds = epmflow.simulate(cfg)
    t, strain = ds.time.values, ds.strain.values
    rest = t <= 10.0
    assert np.all(strain[rest] == 0.0) and np.all(ds.mean_stress_xy.values[rest] == 0.0)
    np.testing.assert_allclose(strain[~rest], 0.05 * (t[~rest] - 10.0), atol=1e-12)
    assert ds.attrs["waiting_time"] == 10.0 and ds.shear_rate.values[~rest][5] == \
        pytest.approx(0.05, rel=1e-9)
    res = startup_overshoot(ds, steady_strain=2.5)
    # 16 x 16 at rate 0.05: an overshoot of 0.02-0.08 over seeds 0-2, not resolved (its error
    # ~0.06, the noise overshoot of so small a lattice); the steady stress is pinned
    # (seeds 0-2: 0.4436, 0.4444, 0.4444, batch-means errors 0.003-0.004)
    assert float(res.overshoot) < 2 * float(res.overshoot_err)
    assert abs(float(res.steady_stress) - 0.4441) < 3 * float(res.steady_stress_sem)


def startup_from_rest(sample_strain, seed=0):
    cfg = epmflow.default_config().replace(
        lattice={"lx": 32, "ly": 32, "refine": 1}, run={"progress": False, "snapshots": False,
                                                        "t_end": 3000.0, "seed": seed},
        loading={"protocol": "startup", "shear_rate": 1e-3},
        startup={"sample_strain": sample_strain})
    return epmflow.simulate(cfg)


def test_startup_peak_from_rest_is_not_cut():
    """From rest at 1e-3 (32 x 32, refine 1) the stress rises elastically to sigma_uy and
    drops within ~0.05 of strain: the peak of a finely sampled curve (every 5e-4) is 0.1700;
    the default sampling (every 5e-3) must report it within 2 % (a running mean over 0.05
    reported 0.1597, an overshoot of 0.12 instead of 0.18), and resolve the overshoot."""
    from epmflow.analysis.transients import startup_curve, startup_overshoot

    fine = startup_from_rest(5e-4)
    top = float(startup_curve(fine).max())
    assert top == pytest.approx(0.1700, abs=2e-4)
    res = startup_overshoot(startup_from_rest(5e-3))
    peak = float(res.peak_stress)
    assert abs(peak / top - 1) < 0.02
    assert float(res.peak_strain) == pytest.approx(0.175, abs=0.006)
    assert abs(float(res.peak_stress) - float(startup_overshoot(fine).peak_stress)) < 2e-3
    ov, err = float(res.overshoot), float(res.overshoot_err)
    assert abs(ov - 0.184) < 0.01 and ov > 4 * err  # steady 0.1427 +- 0.0002


def test_startup_continuing_a_flow_shows_no_overshoot(tmp_path):
    """t_w = 0 from a flowing state at the same rate: the flow goes on, and the overshoot
    reported is within two of its errors of 0 (seeds 0-3: 0.017-0.028 against errors
    0.016-0.025, the noise overshoot dominating)."""
    from epmflow.analysis.transients import startup_overshoot

    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32, "refine": 1},
                                           run={"progress": False, "snapshots": False})
    epmflow.simulate(cfg.replace(loading={"shear_rate": 1e-3}, run={"t_end": 3000.0}),
                     checkpoint=tmp_path / "flow.ckpt.nc")
    for seed in (0, 1):
        ds = epmflow.simulate(cfg.replace(
            loading={"protocol": "startup", "shear_rate": 1e-3},
            startup={"initial_state": str(tmp_path / "flow.ckpt.nc"), "waiting_time": 0.0},
            run={"t_end": 3000.0, "seed": seed}))
        res = startup_overshoot(ds)
        assert float(res.overshoot) < 2 * float(res.overshoot_err), seed
        assert abs(float(res.steady_stress) - 0.1430) < 0.0015  # the flow curve's 1e-3


def test_startup_from_a_checkpoint_takes_its_stresses_not_its_clocks(tmp_path):
    flow = base(loading={"shear_rate": 0.05}, run={"t_end": 30.0})
    epmflow.simulate(flow, checkpoint=tmp_path / "flow.ckpt.nc")
    ck = epmflow.checkpoints.load_checkpoint(tmp_path / "flow.ckpt.nc").snapshot.state
    cfg = base(loading={"protocol": "startup", "shear_rate": 0.05},
               startup={"initial_state": str(tmp_path / "flow.ckpt.nc"), "waiting_time": 5.0})
    sim = Simulation(cfg)
    np.testing.assert_array_equal(sim.state.stress, ck.stress)
    np.testing.assert_array_equal(sim.state.plastic, ck.plastic)
    assert not np.array_equal(sim.state.clock, ck.clock)  # fresh, from this run's seed
    assert sim.state.step == 0 and sim.state.strain == 0.0
    other = Simulation(cfg.replace(run={"seed": 1}))
    assert not np.array_equal(other.state.clock, sim.state.clock)
    with pytest.raises(ValueError, match="16 x 16 lattice, the configuration 8 x 16"):
        Simulation(cfg.replace(lattice={"lx": 8}))
    with pytest.raises(epmflow.ConfigError,
                       match=r"^startup.initial_state: no such file \(got 'missing.nc'\)$"):
        epmflow.load_config(None, ['loading.protocol="startup"',
                                   'startup.initial_state="missing.nc"'])


def test_relaxation_stops_the_strain_and_the_stress_relaxes():
    from epmflow.analysis.transients import relaxation_analysis

    cfg = base(loading={"protocol": "relaxation", "shear_rate": 0.05},
               relaxation={"preshear_strain": 2.0}, run={"t_end": 240.0})
    ds = epmflow.simulate(cfg)
    tc = ds.attrs["cessation_time"]
    assert tc == pytest.approx(40.0)
    after = ds.time.values > tc
    assert np.all(ds.strain.values[after] == ds.strain.values[after][0])
    assert ds.strain.values[after][0] == pytest.approx(2.0, abs=1e-12)
    res = relaxation_analysis(ds)
    # pinned: seeds 0, 1, 2 leave 0.0752, 0.0811, 0.0776 (batch-means errors <= 2e-4) after a
    # pre-shear at 0.4322, 0.4200, 0.4353, half times 8.5, 9.0, 7.1 tau
    assert abs(float(res.residual_stress) - 0.0780) < 0.006
    assert abs(float(res.stress_before) - 0.429) < 0.015
    assert abs(float(res.half_time) - 8.2) < 1.8
    # the blocks left below sigma_uy never yield again: the residual stress stays positive
    assert float(ds.plastic_fraction.values[-20:].mean()) < 1e-3


# -- plane Couette flow -----------------------------------------------------------------
def couette(**tables):
    run = {"progress": False, "t_end": 150.0, **tables.pop("run", {})}
    return epmflow.default_config("channel").replace(
        lattice={"lx": 32, "ly": 10}, loading={"protocol": "couette", "wall_velocity": 0.4},
        run=run, channel={"transient": 50.0, **tables.pop("channel", {})}, **tables)


def test_couette_stress_is_uniform_and_the_wall_speed_is_imposed():
    """No pressure gradient: the streamline stress is uniform across the gap without any
    correction (mechanical equilibrium, the propagator's streamwise mean); the local shear
    rate averaged over the gap is V / W every step, so its time mean is V / W to round-off;
    the elastic velocity profile is V y / W."""
    from epmflow.hooks.convection import line_velocity, streamline_coefficients

    ds = epmflow.simulate(couette(channel={"restore_homogeneity": False}))
    assert float(ds.homogeneity_correction.max()) < 1e-12  # measured, not applied
    profile = ds.line_stress_xy.values
    np.testing.assert_allclose(profile, profile.mean(), rtol=0, atol=1e-12)
    assert profile.mean() > 0.17  # it flows
    assert float(ds.shear_rate_mean.mean()) == pytest.approx(0.04, rel=1e-10)
    assert ds.attrs["mean_shear_rate"] == pytest.approx(0.04)
    assert ds.strain.values[-1] == pytest.approx(0.04 * 150.0, rel=1e-12)
    v = np.empty(10)
    line_velocity(np.zeros(10), streamline_coefficients(10, "boundary"), 0.04, v)
    np.testing.assert_allclose(v, 0.04 * (np.arange(10) + 0.5), rtol=0, atol=1e-15)
    assert np.all(np.diff(ds.velocity_mean.values) > 0)  # monotonic from 0 to V


# -- restarts ---------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["oscillatory", "startup", "couette", "convection"])
def test_restart_is_bit_for_bit(tmp_path, kind):
    """N + M steps = N steps, checkpoint, resume, M steps, across a time-dependent drive,
    a thinned segment closing at a drive change, the channel hook, convection in shear."""
    cfg = {"oscillatory": oscillatory(0.4, 0.3, 60.0),
           "startup": base(loading={"protocol": "startup", "shear_rate": 0.02},
                           startup={"waiting_time": 20.0}, run={"t_end": 60.0,
                                                                "thinned_max_plastic": 10**6}),
           "couette": couette(run={"t_end": 60.0}, channel={"transient": 10.0}),
           "convection": base(loading={"shear_rate": 0.05}, convection={"enabled": True},
                              run={"t_end": 60.0})}[kind]
    full = epmflow.simulate(cfg)
    epmflow.simulate(cfg.replace(run={"t_end": 23.37}), checkpoint=tmp_path / "p.ckpt.nc")
    resumed = epmflow.resume(tmp_path / "p.ckpt.nc", t_end=60.0)
    for name in full.data_vars:
        np.testing.assert_array_equal(resumed[name].values, full[name].values, err_msg=name)
    assert resumed.attrs["steps_total"] == full.attrs["steps_total"]


# -- convection in simple shear ---------------------------------------------------------
def test_convection_in_simple_shear_shifts_rows_by_the_affine_displacement():
    """Below sigma_uy (no plastic block) the streamlines move affinely: row j by
    gamma_dot t (y_j - ly/2); its shift is floor(displacement + offset), the same on the
    dense path and inside thinned segments, which end before each shift."""
    out = {}
    for name, run in (("dense", {"thinned_max_plastic": 0, "sparse_max_plastic": 0}),
                      ("thinned", {"thinned_max_plastic": 10**6})):
        sim = Simulation(base(loading={"shear_rate": 1e-3}, convection={"enabled": True},
                              run=run))
        sim.advance(10000)  # strain 0.1 < sigma_uy: nothing yields
        out[name] = sim
        st = sim.state
        y = np.arange(16) + 0.5
        np.testing.assert_allclose(st.line_displacement, 1e-3 * 100.0 * (y - 8.0), atol=1e-12)
        np.testing.assert_array_equal(st.row_shift,
                                      np.floor(st.line_displacement + st.convection_offset))
        assert sim.n_plastic == 0
    a, b = out["dense"], out["thinned"]
    assert b.path_steps["thinned"] == 10000
    np.testing.assert_array_equal(a.state.row_shift, b.state.row_shift)
    assert a.state.convection_offset == b.state.convection_offset
    assert int(a.pool.cursor[0]) == int(b.pool.cursor[0])  # the offset's draws alike
    np.testing.assert_allclose(b.state.stress, a.state.stress, rtol=0, atol=1e-12)
    assert a.hook("convection").shift_counts.sum() > 0


def test_convection_switch_defaults_and_old_names():
    """One switch: "auto" (the default) convects between walls and not in simple shear;
    true / false force it; epmflow 0.1's [channel] convection still works."""
    shear, channel = base(), epmflow.default_config("channel")
    assert shear.convection.enabled == "auto"
    assert not epmflow.protocols.build_protocol(shear).convection
    assert epmflow.protocols.build_protocol(channel).convection
    forced = base(convection={"enabled": True})
    assert epmflow.protocols.build_protocol(forced).convection
    assert Simulation(forced).hook("convection").name == "convection"
    off = channel.replace(channel={"convection": False})
    assert off.convection.enabled is False
    assert channel.replace(channel={"convection": True}).convection.enabled == "auto"
    with pytest.raises(epmflow.ConfigError, match="disagree"):
        epmflow.load_config(None, ["channel.convection=false", "convection.enabled=true"])
    ds = epmflow.simulate(forced.replace(run={"t_end": 20.0}))
    assert ds.attrs["convection"] == 1 and ds.row_shift_count.dims == ("y",)
    assert ds.yield_count.dims == ("y",)


def test_convection_inside_thinned_segments_has_the_dense_law():
    """With plastic activity and convection, a run in thinned segments (which end at every
    shift) and one in dense steps with the convection hook: the same steady stress and plastic
    fraction within 4 combined standard errors; on both, every row's shift is
    floor(displacement + offset) whenever a call returns."""
    from epmflow.analysis.flowcurve import batch_sem

    res = {}
    for name, run in (("dense", {"thinned_max_plastic": 0, "sparse_max_plastic": 0}),
                      ("thinned", {"thinned_max_plastic": 10**6})):
        sim = Simulation(base(loading={"shear_rate": 3e-3}, convection={"enabled": True},
                              run={**run, "seed": 4}))
        sim.advance(20000)
        windows = []
        for _ in range(60):
            t0 = sim.totals.copy()
            sim.advance(1000)
            d = sim.totals - t0
            windows.append(d[2:4] / d[0])
            st = sim.state
            np.testing.assert_array_equal(
                st.row_shift, np.floor(st.line_displacement + st.convection_offset))
        res[name] = np.array(windows)
        assert sim.hook("convection").shift_counts.sum() > 200
        if name == "thinned":
            assert sim.path_steps["thinned"] == sim.state.step
            assert sim.stepper("thinned").violations == 0
    for col in (0, 1):
        (m1, e1), (m2, e2) = batch_sem(res["thinned"][:, col]), batch_sem(res["dense"][:, col])
        assert abs(m1 - m2) < 4 * np.hypot(e1, e2), (col, m1, e1, m2, e2)
