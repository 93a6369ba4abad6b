"""Pressure-driven channel flow: invariants, the plug, cooperativity trends, convection."""

import numpy as np
import pytest

import epmflow
from epmflow.analysis.flowcurve import batch_sem
from epmflow.hooks.convection import line_velocity, streamline_coefficients

SIGMA_D = 0.1339  # low-rate plateau of the flow curve, 32 x 32 (docs/flowcurve.md)


def channel(width=10, wall_stress=0.6, lx=48, t_end=400.0, transient=100.0, **chan):
    c = {"transient": transient}
    c.update(chan)
    return epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": width},
        loading={"wall_stress": wall_stress},
        run={"t_end": t_end, "record_interval": 1.0, "progress": False},
        channel=c)


@pytest.fixture(scope="module")
def flowing():
    return epmflow.simulate(channel())


def linear_residual(y, profile):
    """Slope of the least-squares line through ``profile(y)`` and the largest deviation."""
    slope, icpt = np.polyfit(y, profile, 1)
    return slope, np.abs(profile - (slope * y + icpt)).max()


@pytest.mark.parametrize("walls", ["boundary", "centre"])
def test_streamline_stress_stays_linear_without_the_homogeneity_correction(walls):
    """With ``restore_homogeneity = false`` nothing forces the profile: the recorded
    ``line_stress_xy`` is the measured row means of a flowing channel (sigma_w = 0.6, 100 tau,
    plastic fraction ~0.05-0.09), and mechanical equilibrium alone keeps it linear with slope
    ``grad_p`` to round-off (measured: slope to 4e-16, deviation 1e-15), and the deviation
    measured every step (``homogeneity_correction``, recorded though not applied) stays below
    1e-13 (measured 6e-16 boundary, 1e-15 centre). Fails with a streamwise-mean (p = 0) xy
    response of the propagator that is not uniform across rows (a local relaxation of 1e-3
    gives deviations of 1e-3), with the initial stress of the wrong sign or slope (a slope of
    -grad_p), or with centre walls whose width is not ``ly - 1`` in ``grad_p``. (With the
    correction on, the profile is linear by construction: the correction's size is what is
    tested then, below and in the next test.)"""
    ds = epmflow.simulate(channel(t_end=100.0, transient=20.0, walls=walls,
                                  restore_homogeneity=False))
    width = 10.0 if walls == "boundary" else 9.0
    assert ds.attrs["channel_width"] == width
    assert ds.attrs["grad_p"] == pytest.approx(2 * 0.6 / width, rel=1e-15)
    assert ds.line_plastic_fraction.values.mean() > 0.02  # flowing: the sources are real
    slope, resid = linear_residual(ds.y.values, ds.line_stress_xy.values)
    assert slope == pytest.approx(ds.attrs["grad_p"], rel=1e-9)
    assert resid < 1e-12
    assert ds.homogeneity_correction.max() < 1e-13
    assert ds.attrs["homogeneity_correction_mean"] < 1e-13


def test_homogeneity_correction_is_round_off_in_a_flowing_channel(flowing):
    """The correction applied each step is the deviation the step created: round-off,
    because the propagator's streamwise mean is exact (measured 2e-16; pinned < 1e-13 at every
    sample and on average). Fails with a streamwise-mean xy response that is not uniform across
    rows, a wrong sign of the initial stress (the first step's correction would be 1.2), or a
    correction of the wrong sign (it doubles the round-off every step)."""
    ds = flowing
    assert ds.attrs["grad_p"] == pytest.approx(2 * 0.6 / 10)
    assert ds.homogeneity_correction.max() < 1e-13
    assert ds.attrs["homogeneity_correction_mean"] < 1e-13


@pytest.mark.parametrize("restore", [True, False])
def test_homogeneity_correction_removes_an_injected_violation(restore):
    """A flowing channel whose row means are pushed off the linear profile by ``delta(y)``
    (amplitude 1e-3, with a uniform part). With the correction on, the first step records a
    correction of ``max |delta - <delta>|`` and leaves the row means linear with slope
    ``grad_p`` (to 1e-13). With it off, the violation neither relaxes nor grows (the
    propagator's x-averaged response is uniform, so every row mean moves alike): after 200
    steps the row means still deviate by exactly ``delta - <delta>``, and so does the recorded
    time-averaged ``line_stress_xy`` (the real profile, not the target). Fails with a
    correction that is not applied, of the wrong sign or on the wrong rows, recorded after it
    was applied (0), a non-uniform streamwise-mean response, or a recorded profile that is
    the target instead of the measured row means."""
    from epmflow.simulation import Simulation

    cfg = channel(width=10, wall_stress=0.6, lx=32, t_end=20.0, transient=0.0,
                  restore_homogeneity=restore)
    sim = Simulation(cfg)
    sim.advance(1000)  # flowing
    assert sim.n_plastic > 0
    snap = sim.snapshot()
    snap.parts = {}  # the hook's sums start afresh
    y = np.arange(10) + 0.5
    delta = 1e-3 * (np.cos(np.pi * y / 10) + 0.5 * np.sin(2 * np.pi * y / 10) + 0.3)
    snap.state.stress[1] += delta[:, None]
    sim = Simulation(cfg, snapshot=snap)
    hook = sim.hook("channel")
    grad_p = sim.protocol.grad_p
    expected = delta - delta.mean()

    def deviation():
        rows = sim.state.stress[1].mean(axis=1) - grad_p * (y - 5.0)
        return rows - rows.mean()

    np.testing.assert_allclose(deviation(), expected, atol=1e-14)
    sim.advance(1)
    _, correction = hook.take_interval()
    if restore:
        assert correction == pytest.approx(np.abs(expected).max(), rel=1e-9)
        assert np.abs(deviation()).max() < 1e-13
        sim.advance(200)
        assert hook.take_interval()[1] < 1e-13  # nothing left to correct
    else:
        assert correction == pytest.approx(np.abs(expected).max(), rel=1e-9)  # measured only
        sim.advance(200)
        np.testing.assert_allclose(deviation(), expected, atol=1e-13)
        line = hook.profiles()["line_stress_xy"].values
        np.testing.assert_allclose(line - grad_p * (y - 5.0) - (line - grad_p * (y - 5.0)).mean(),
                                   expected, atol=1e-13)


def test_velocity_vanishes_on_walls_and_integrates_the_local_shear_rate(flowing):
    """The streamline velocity (Appendix B, from the plastic rates) equals the integral of the
    time-averaged local shear rate 2 (eps_pl + eps1) (from the propagator's response), and
    both vanish on the walls."""
    ds = flowing
    g = ds.shear_rate_mean.values
    v_from_rate = np.concatenate([[0], np.cumsum(g)[:-1]]) + 0.5 * g
    assert abs(g.sum()) < 1e-3 * np.abs(g).sum()  # v(L_y) = sum of the shear rate = 0
    np.testing.assert_allclose(v_from_rate, ds.velocity_mean.values, atol=2e-3 * abs(
        ds.velocity_mean).max().item())
    # the time-averaged samples are the time-averaged profile (same steps after the transient)
    sampled = ds.velocity.sel(time=slice(ds.attrs["profile_start_time"] + 1, None)).mean("time")
    np.testing.assert_allclose(sampled, ds.velocity_mean, rtol=1e-3)


def test_profile_symmetric_about_the_centre(flowing):
    ds = flowing.sel(time=slice(100, None))
    v = ds.velocity.values
    mirror = v[:, ::-1]
    diff = v - mirror
    for j in range(v.shape[1] // 2):
        m, e = batch_sem(diff[:, j])
        assert abs(m) < 4 * e + 1e-4, (j, m, e)
    # flow toward -x for grad_p > 0 (the paper's sign), speed largest at the centre
    vm = flowing.velocity_mean.values
    assert np.all(vm < 0) and np.argmax(np.abs(vm)) in (4, 5)


def test_plug_above_dynamic_yield_stress(flowing):
    """sigma_w = 0.6 > sigma_d: the central rows |sigma| <= sigma_d move nearly as a block,
    plastic events there are sparse, the sheared layers near the walls carry the flow."""
    ds = flowing
    sigma = np.abs(ds.line_stress_xy.values)
    plug = sigma <= SIGMA_D
    assert plug.sum() >= 2
    v = np.abs(ds.velocity_mean.values)
    vmax = v.max()
    assert (v[plug].max() - v[plug].min()) < 0.1 * vmax  # nearly solid
    pf = ds.line_plastic_fraction.values
    assert pf[plug].max() < 0.2 * pf[~plug].max()
    assert pf[plug].min() > 0  # but not zero: sparse events in the plug (cooperativity)
    g = np.abs(ds.shear_rate_mean.values)
    assert g[plug].max() < 0.2 * g.max()


def test_flow_stops_below_dynamic_yield_stress():
    """Below sigma_d the flow stops. Starting from rest nothing would even start (all stresses
    below sigma_uy = 0.17 > sigma_d), so the channel first flows at sigma_w = 0.6, then the
    pressure gradient is lowered to sigma_w = 0.12 < sigma_d (the elastic response to the
    change is the change of the linear stress profile) and the flow decays away, down to rare
    activated events."""
    from epmflow.api import build_trackers, run_dataset
    from epmflow.simulation import Simulation, run

    sim = Simulation(channel(width=10, wall_stress=0.6, t_end=100.0, transient=0.0))
    run(sim, build_trackers(sim, progress=False))
    low = channel(width=10, wall_stress=0.12, t_end=700.0, transient=300.0)
    snap = sim.snapshot()  # the state and the generator go on; the profiles start afresh
    snap.parts = {}
    y = np.arange(10) + 0.5
    snap.state.stress[1] += ((2 * 0.12 / 10) - (2 * 0.6 / 10)) * (y - 5.0)[:, None]
    sim2 = Simulation(low, snapshot=snap)
    trackers = build_trackers(sim2, progress=False)
    run(sim2, trackers)
    ds = run_dataset(sim2, [t for t in trackers if hasattr(t, "to_dataset")])
    vmax = ds.max_velocity.values
    assert vmax[:5].mean() > 0.003  # still flowing right after the change
    assert vmax[-300:].mean() < 0.05 * vmax[:5].mean()  # then the flow decays away
    # only rare activated events are left (x_loc > 0: no strict arrest)
    assert ds.plastic_fraction.values[-300:].mean() < 0.02 * ds.plastic_fraction.values[:5].mean()


def test_yield_angles_dispersed_in_plug_concentrated_outside(flowing):
    ds = flowing
    sigma = np.abs(ds.line_stress_xy.values)
    plug = (sigma <= SIGMA_D) & (ds.yield_count.values >= 5)
    wall = sigma > 0.4
    assert plug.any() and wall.any()
    std = ds.yield_angle_std.values
    assert std[plug].mean() > 2.5 * std[wall].mean()
    assert np.abs(ds.yield_angle_mean.values[wall]).max() < 2.0  # centred on 0


def test_channel_restart_bit_for_bit(tmp_path):
    cfg = channel(width=8, lx=24, t_end=60.0, transient=10.0)
    full = epmflow.simulate(cfg, checkpoint=tmp_path / "full.ckpt.nc")
    epmflow.simulate(cfg.replace(run={"t_end": 23.456}), checkpoint=tmp_path / "p.ckpt.nc")
    res = epmflow.resume(tmp_path / "p.ckpt.nc", t_end=60.0)
    for name in ("velocity", "max_velocity", "line_stress_xy", "shear_rate_fluctuation",
                 "yield_angle_std", "row_shift_count", "mean_stress_xy"):
        np.testing.assert_array_equal(res[name].values, full[name].values, err_msg=name)


def test_centre_walls_inert_rows_never_yield():
    """Walls on the centre lines of rows 0 and ly - 1: those rows are inert (no yield, no
    plastic fraction) while the next rows flow. (The slope of the stress profile is tested
    without the homogeneity correction above, where it is not forced.)"""
    ds = epmflow.simulate(channel(width=10, t_end=150.0, transient=50.0, walls="centre"))
    assert ds.attrs["channel_width"] == 9.0
    pf = ds.line_plastic_fraction.values
    assert pf[0] == 0 and pf[-1] == 0 and pf[1] > 0
    assert ds.yield_count.values[0] == 0
    assert ds.homogeneity_correction.max() < 1e-13  # the walls' streamwise mean is exact


def test_convection_unpins_slow_lines():
    """Without the random offset a streamline is shifted only when its own displacement
    crosses a whole block, so the shift count of a row is |d|: slow lines are pinned. With the
    offset every row is re-rounded at each redraw, whatever its speed."""
    on = epmflow.simulate(channel(width=10, t_end=300.0, transient=50.0, offset_interval=1.0))
    off = epmflow.simulate(channel(width=10, t_end=300.0, transient=50.0, random_offset=False))
    v_off = np.abs(off.velocity_mean.values)
    count_off = off.row_shift_count.values
    travelled = v_off * 250.0
    np.testing.assert_allclose(count_off, np.round(travelled), atol=2.0)
    count_on = on.row_shift_count.values
    slow = v_off < 0.5 * v_off.max()
    assert np.all(count_on[slow] > 3 * count_off[slow] + 5)


@pytest.mark.slow
def test_random_offset_changes_no_profile_but_convection_feeds_the_plug():
    """Width 10, sigma_w = 0.36, 3000 tau. The random offset (a device against pinning) must
    not change the time-averaged profiles: with and without it the velocity profiles agree
    within their statistical errors. Convection itself is physics: without it the central
    rows of the plug never yield; with it, stress carried along by the sheared layers makes
    them yield now and then."""
    runs = {}
    for name, extra in (("offset", {}), ("pinned", {"random_offset": False}),
                        ("frozen", {"convection": False})):
        runs[name] = epmflow.simulate(channel(width=10, wall_stress=0.36, lx=64, t_end=3000.0,
                                              transient=300.0, **extra))

    def profile(ds):
        v = np.abs(ds.velocity.sel(time=slice(300, None)).values)
        stats_ = [batch_sem(v[:, j]) for j in range(v.shape[1])]
        return np.array([m for m, _ in stats_]), np.array([e for _, e in stats_])

    (va, ea), (vb, eb) = profile(runs["offset"]), profile(runs["pinned"])
    assert np.all(np.abs(va - vb) < 4 * np.hypot(ea, eb))
    centre = [4, 5]
    assert runs["frozen"].line_plastic_fraction.values[centre].max() == 0.0
    assert runs["offset"].line_plastic_fraction.values[centre].min() > 0.0
    # the sheared layers at the walls are the same with and without convection (within 3 %)
    walls = [0, 9]
    pf = {k: ds.line_plastic_fraction.values[walls] for k, ds in runs.items()}
    np.testing.assert_allclose(pf["offset"], pf["frozen"], rtol=0.03)


@pytest.mark.slow
def test_plug_fluctuations_decrease_and_intermittency_with_width():
    """Paper Figs. 13 and 8: at sigma_w = 0.48 the shear-rate fluctuations at the channel
    centre decrease as the channel widens (6, 10, 16, 24), and the maximal velocity is more
    intermittent in a narrow (6) than in a wide (24) channel."""
    centre, inter = {}, {}
    for w in (6, 10, 16, 24):
        ds = epmflow.simulate(channel(width=w, wall_stress=0.48, lx=64, t_end=1500.0,
                                      transient=300.0))
        f = ds.shear_rate_fluctuation.values
        centre[w] = f[w // 2 - 1: w // 2 + 1].mean()
        vm = ds.max_velocity.sel(time=slice(300, None)).values
        inter[w] = vm.std() / vm.mean()
        print(w, centre[w], inter[w])
    assert centre[6] > centre[10] > centre[16] > centre[24]
    assert inter[6] > 1.5 * inter[24]


@pytest.mark.parametrize("walls", ["boundary", "centre"])
def test_streamline_velocity_is_the_propagators_line_displacement(walls):
    """The hook's streamline velocity (Appendix B from the rows' plastic rates) equals the
    x-average of the channel solver's displacement for the same plastic strain rate field."""
    from epmflow.propagators import ChannelPropagator
    from epmflow.propagators.displacement import line_displacement

    ly, lx = 10, 16
    prop = ChannelPropagator(lx, ly, refine=2, walls=walls)
    rng = np.random.default_rng(4)
    src = rng.standard_normal((2, ly, lx))  # plastic strain rate 2 eps_pl_dot = s / mu
    if walls == "centre":
        src[:, [0, -1]] *= 0.0  # inert wall rows carry no plastic strain
    row_rate = src[1].mean(axis=1)  # gamma_pl = 2 eps_pl_xy per unit plastic stress rate
    v = np.empty(ly)
    line_velocity(row_rate, streamline_coefficients(ly, walls), 0.0, v)
    y = np.arange(ly) + 0.5
    ux = line_displacement(prop, src / 2.0, y)[0].mean(axis=1)  # eps_pl = s / (2 mu)
    np.testing.assert_allclose(v, ux, atol=1e-12)


def test_axial_statistics_of_yield_angles():
    """The principal direction is axial (period 90 degrees): directions spread across the
    folding boundary +-45 have a circular mean near 45 and a small spread, where the linear
    statistics of the folded angle say 0 and ~45; a sum of record_yield matches the closed
    forms of cos 4 theta and sin 4 theta."""
    from epmflow.dynamics import axial_statistics
    from epmflow.ledger import record_yield

    rng = np.random.default_rng(2)
    theta = np.radians(44.0 + 2.0 * rng.standard_normal(2000))  # around the boundary
    phi = 2 * theta  # theta = atan2(sxx, sxy) / 2
    sxx, sxy = 0.3 * np.sin(phi), 0.3 * np.cos(phi)
    yields = np.zeros((3, 1))
    for a, b in zip(sxx, sxy, strict=True):
        record_yield.py_func(yields, 0, a, b)
    count, c, s = yields
    np.testing.assert_allclose(c, np.cos(4 * theta).sum(), rtol=1e-12)
    np.testing.assert_allclose(s, np.sin(4 * theta).sum(), rtol=1e-12)
    mean, std, r = axial_statistics(count, c, s)
    folded = np.degrees(theta) - 90 * np.floor(np.degrees(theta) / 90 + 0.5)
    assert abs(abs(mean[0]) - 44.0) < 0.3 and abs(std[0] - 2.0) < 0.2
    assert folded.std() > 30  # what the linear statistics of the folded angle would say
    assert 0.9 < r[0] < 1.0
    uniform = np.radians(rng.uniform(-45, 45, 4000))
    c2, s2 = np.cos(4 * uniform).sum(), np.sin(4 * uniform).sum()
    assert axial_statistics(np.array([4000.0]), np.array([c2]), np.array([s2]))[2][0] < 0.05
    assert np.isnan(axial_statistics(np.zeros(1), np.zeros(1), np.zeros(1))[0][0])


def test_fluidity_is_masked_where_the_stress_vanishes():
    cfg = channel(width=9, wall_stress=0.5, t_end=60.0, transient=10.0)  # a centre row at 0
    ds = epmflow.simulate(cfg.replace(channel={"walls": "centre"}))
    stress = np.abs(ds.line_stress_xy.values)
    masked = stress < 0.01
    assert masked.any() and np.isnan(ds.fluidity.values[masked]).all()
    assert np.isfinite(ds.fluidity.values[~masked & (stress > 0.2)]).all()
    assert "fluidity NaN where" in ds.attrs["fluidity_mask"]


def test_flow_rate_is_the_integral_of_the_velocity_and_of_the_local_shear_rate():
    """``Q = int v dy`` sample by sample, its time mean after the transient, and, integrating
    by parts with v = 0 on the walls, ``Q = -int (y - c) gamma_dot dy`` from the independently
    accumulated local shear rate."""
    cfg = channel(width=10, wall_stress=0.6, t_end=60.0, transient=10.0)
    ds = epmflow.simulate(cfg)
    v = ds.velocity.values
    np.testing.assert_allclose(ds.flow_rate.values, v.sum(axis=1), rtol=1e-12)
    after = ds.flow_rate.sel(time=slice(10.0 + 1e-9, None)).values
    np.testing.assert_allclose(float(ds.flow_rate_mean), after.mean(), rtol=1e-9)
    y = ds.y.values
    by_parts = -np.sum((y - 5.0) * ds.shear_rate_mean.values)
    np.testing.assert_allclose(float(ds.flow_rate_mean), by_parts, rtol=1e-9)
    assert float(ds.flow_rate_mean) < 0  # grad_p > 0: toward -x
    assert ds.flow_rate.attrs["units"] == "a^2/tau"
