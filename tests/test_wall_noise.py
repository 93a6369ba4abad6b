"""Fictitious plastic sources on the wall rows (issue 11, item 2; paper: subsection
"Fictitious plastic events along the wall as mechanical noise sources", Figs. 17-18;
epmflow.hooks.wallnoise, docs/wallnoise.md)."""

import numpy as np
import pytest

import epmflow
from epmflow.config import ConfigError, load_config
from epmflow.hooks.wallnoise import WallNoise, source_pattern
from epmflow.simulation import Simulation

LX, LY, A = 30, 11, 4.5


def noisy(t_end=20.0, **channel):
    cc = {"walls": "centre", "noise_fraction": 1 / 3, "noise_amplitude": A, "transient": 5.0}
    cc.update(channel)
    return epmflow.default_config("channel").replace(
        lattice={"lx": LX, "ly": LY}, channel=cc,
        run={"t_end": t_end, "record_interval": 1.0, "progress": False})


def test_the_sources_are_a_fraction_of_each_wall_row_with_the_sign_of_its_shear():
    """round(phi lx) = 10 sources on each wall row and nowhere else, s_xy = -A on the lower
    wall and +A on the upper for grad_p > 0 (the sign of the wall's stress), the reverse for
    grad_p < 0; s_xx = 0; a pattern depends on the seed and its index only."""
    for grad_p, lower in ((0.08, -1.0), (-0.08, 1.0)):
        sim = Simulation(noisy().replace(loading={"grad_p": grad_p}))
        h = sim.hook("wallnoise")
        src = h.source
        assert np.all(src[0] == 0)
        assert np.all(src[1, 1:-1] == 0)
        for row, sign in ((0, lower), (LY - 1, -lower)):
            values = src[1, row][src[1, row] != 0]
            assert values.size == 10
            np.testing.assert_array_equal(values, sign * A)
            assert np.sign(sim.state.stress[1, row].mean()) == sign  # along the wall's shear
    a = source_pattern(0, 3, LX, 10)
    np.testing.assert_array_equal(a, source_pattern(0, 3, LX, 10))
    assert not np.array_equal(a, source_pattern(0, 4, LX, 10))
    assert not np.array_equal(a, source_pattern(1, 3, LX, 10))
    assert not np.array_equal(a[0], a[1])  # the two walls are drawn independently


def test_the_response_is_the_propagator_s_and_keeps_equilibrium():
    """R = G * s_fict is the sum of the propagator's unit columns times +-A (the same
    propagator as the plastic events); its streamwise mean vanishes on every row (as many
    sources of each sign: mechanical equilibrium, no change of the mean stress profile); and
    the sources do negative work on their own response, <s, G s> < 0 (G's spectrum lies in
    [-1, 0]: they relax the stress they create, as plastic events do)."""
    sim = Simulation(noisy())
    h = sim.hook("wallnoise")
    prop = sim.propagator
    expected = np.zeros((2, LY, LX))
    for w, row in enumerate((0, LY - 1)):
        for col in h.columns[w]:
            expected += h.sign[w] * A * prop.response("xy", row, col)
    np.testing.assert_allclose(h.response, expected, atol=1e-12)
    np.testing.assert_allclose(h.response.mean(axis=2), 0.0, atol=1e-13)
    assert np.sum(h.source * h.response) < 0
    # each source block's own response opposes its source (like a plastic block's)
    for w, row in enumerate((0, LY - 1)):
        assert np.all(h.sign[w] * h.response[1, row, h.columns[w]] < 0)


def test_one_step_adds_dt_times_the_response_amplitude_convention():
    """The amplitude is a plastic stress rate (the model's s = n sigma / tau = 2 mu eps_pl_dot):
    from a state without plastic blocks, one step changes the stress by exactly
    dt (G * s_fict) with |s_fict_xy| = noise_amplitude, against the run without noise;
    twice the amplitude, twice the change."""
    def one_step(amplitude):
        cfg = noisy(noise_amplitude=amplitude) if amplitude else noisy(noise_fraction=0.0)
        sim = Simulation(cfg.replace(convection={"enabled": False}))  # (no row shifts)
        assert int(sim.state.plastic.sum()) == 0
        before = sim.state.stress.copy()
        sim.advance(1)
        return sim, sim.state.stress - before
    _, plain = one_step(0.0)
    sim, change = one_step(A)
    h = sim.hook("wallnoise")
    np.testing.assert_allclose(change - plain, sim.dt * h.response, atol=1e-15)
    _, change2 = one_step(2 * A)
    np.testing.assert_allclose(change2 - plain, 2 * (change - plain), atol=1e-15)


def test_wall_rows_never_yield_and_the_sources_are_their_only_plastic_activity():
    """Over a run with noise the wall rows are never plastic and record no yield; their
    plastic shear rate is exactly the sources', -+n A / (lx mu) (n = 10 sources of lx = 30);
    the medium flows (its rows yield)."""
    cfg = noisy(t_end=30.0)
    sim = Simulation(cfg)
    for _ in range(30):
        sim.advance(100)
        assert sim.state.plastic[[0, -1]].sum() == 0
    ds = epmflow.simulate(cfg)
    assert ds.yield_count.values[[0, -1]].sum() == 0
    assert ds.yield_count.values[1:-1].sum() > 0
    rate = ds.line_plastic_shear_rate.values
    np.testing.assert_allclose(rate[[0, -1]], [-10 * A / LX, 10 * A / LX], rtol=1e-12)
    np.testing.assert_array_equal(ds.line_plastic_fraction.values[[0, -1]], 0.0)


def test_the_streamwise_mean_stress_stays_linear_without_the_correction():
    """With the homogeneity correction off, the row means of sigma_xy after a noisy run are
    grad_p (y - ly/2) plus one uniform part, to round-off: the sources break no
    equilibrium. (The correction, when on, stays at round-off.)"""
    cfg = noisy(t_end=30.0, restore_homogeneity=False)
    sim = Simulation(cfg)
    sim.advance(3000)
    rows = sim.state.stress[1].mean(axis=1)
    dev = rows - sim.protocol.grad_p * (np.arange(LY) + 0.5 - LY / 2)
    assert np.ptp(dev) < 1e-10, np.ptp(dev)
    ds = epmflow.simulate(noisy(t_end=30.0))
    assert float(ds.homogeneity_correction.max()) < 1e-10


def test_zero_amplitude_adds_nothing_bit_for_bit():
    """The noise hook with amplitude 0 on the plain centre-wall channel: the same trajectory
    bit for bit; and a configuration with noise_amplitude = 0 (or noise_fraction = 0) builds
    no hook at all: existing runs are unchanged."""
    base = noisy(noise_fraction=0.0)
    assert [h.name for h in Simulation(noisy(noise_amplitude=0.0)).hooks] == ["channel"]
    a, b = Simulation(base), Simulation(base)
    a.use_steppers("dense")
    b.use_steppers("dense")
    b.hooks.insert(0, WallNoise(b, amplitude=0.0))
    for _ in range(10):
        a.advance(150)
        b.advance(150)
    assert a.state.plastic.sum() > 0
    np.testing.assert_array_equal(a.state.stress, b.state.stress)
    np.testing.assert_array_equal(a.state.plastic, b.state.plastic)
    np.testing.assert_array_equal(a.state.row_shift, b.state.row_shift)
    pa, pb = a.hook("channel").profiles(), b.hook("channel").profiles()
    for name in ("velocity_mean", "shear_rate_fluctuation", "line_stress_xy"):
        np.testing.assert_array_equal(pa[name].values, pb[name].values, err_msg=name)


def test_only_the_dense_path_takes_noise():
    sim = Simulation(noisy().replace(run={"sparse_max_plastic": 10**6,
                                          "thinned_max_plastic": 10**6}))
    assert [s.name for s in sim.steppers] == ["dense"]
    assert [h.name for h in sim.hooks] == ["wallnoise", "channel"]


def test_a_restart_with_reshuffles_is_bit_for_bit(tmp_path):
    """N + M steps == N steps, checkpoint, resume, M steps, with the sources redrawn every
    5 tau (the checkpoint at 17.37 falls between redraws): velocities, profiles, final state
    and pattern."""
    full_cfg = noisy(t_end=40.0, noise_reshuffle_interval=5.0)
    full = epmflow.simulate(full_cfg, checkpoint=tmp_path / "full.ckpt.nc")
    epmflow.simulate(full_cfg.replace(run={"t_end": 17.37}), checkpoint=tmp_path / "p.ckpt.nc")
    resumed = epmflow.resume(tmp_path / "p.ckpt.nc", t_end=40.0)
    for name in ("velocity", "flow_rate", "velocity_mean", "shear_rate_fluctuation",
                 "line_stress_xy", "yield_count"):
        np.testing.assert_array_equal(resumed[name].values, full[name].values, err_msg=name)
    a = epmflow.io.open_dataset(tmp_path / "full.ckpt.nc")
    b = epmflow.io.open_dataset(tmp_path / "p.ckpt.nc")
    for name in ("state_stress", "state_plastic", "part_hook_wallnoise__columns",
                 "part_hook_wallnoise__pattern"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert int(a["part_hook_wallnoise__pattern"].values[0]) == 8  # t = 40: the 8th redraw
    assert full.attrs["noise_amplitude"] == A and full.attrs["noise_sources_per_wall"] == 10


def test_reshuffling_redraws_the_pattern_at_its_interval():
    sim = Simulation(noisy(noise_reshuffle_interval=2.0))
    h = sim.hook("wallnoise")
    first = h.columns.copy()
    sim.advance(199)
    np.testing.assert_array_equal(h.columns, first)
    sim.advance(1)
    assert h.pattern == 1 and not np.array_equal(h.columns, first)
    np.testing.assert_array_equal(h.columns, source_pattern(0, 1, LX, 10))


@pytest.mark.parametrize(("overrides", "message"), [
    (["channel.walls=boundary"], 'wall noise needs channel.walls = "centre"'),
    (["loading.protocol=couette"], 'wall noise needs protocol "channel"'),
    (["lattice.lx=2", "channel.noise_fraction=0.1"], "is no source"),
    (["channel.noise_fraction=1.5"], "channel.noise_fraction: Input should be less"),
    (["channel.noise_amplitude=-1"], "channel.noise_amplitude: Input should be greater"),
])
def test_bad_noise_settings_are_one_line_errors(overrides, message):
    base = ["loading.protocol=channel", "channel.walls=centre", "lattice.ly=11",
            "channel.noise_fraction=0.33", "channel.noise_amplitude=4.5"]
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")) as err:
        load_config(None, base + overrides)
    assert "\n" not in str(err.value)


def test_fluctuation_plots_leave_the_wall_rows_out():
    import matplotlib

    matplotlib.use("Agg")
    from epmflow.plotting.channel import plot_shear_rate_fluctuation

    ds = epmflow.simulate(noisy(t_end=10.0))
    ax = plot_shear_rate_fluctuation(ds)
    assert ax.lines[0].get_xdata().size == LY - 2
    assert ax.get_legend().get_texts()[0].get_text().startswith("W=10,")


@pytest.mark.slow
def test_noise_raises_the_near_wall_shear_rate_and_its_fluctuation():
    """Width 12, sigma_w 0.48, lx 32, 400 tau (measured: mean shear rate of the first row of
    the medium 0.182 with noise against 0.035 1/tau without, its fluctuation 0.071 against
    0.036): with the paper's noise the first row of the medium shears several times faster
    and fluctuates more."""
    def run(fraction):
        cfg = epmflow.default_config("channel").replace(
            lattice={"lx": 32, "ly": 13}, loading={"wall_stress": 0.48},
            channel={"walls": "centre", "noise_fraction": fraction, "noise_amplitude": A,
                     "transient": 100.0}, run={"t_end": 400.0, "progress": False})
        return epmflow.simulate(cfg)
    plain, noise = run(0.0), run(1 / 3)
    r0, r1 = (np.abs(d.shear_rate_mean.values[[1, -2]]).mean() for d in (plain, noise))
    g0, g1 = (d.shear_rate_fluctuation.values[[1, -2]].mean() for d in (plain, noise))
    assert r1 > 3 * r0, (r0, r1)
    assert g1 > 1.5 * g0, (g0, g1)
