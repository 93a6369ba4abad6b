"""A material that varies from row to row or block to block (issue 11, item 3: sigma_y,
sigma_uy, x_loc, x_res, tau on the dense path; docs/model.md)."""

import numpy as np
import pytest
import xarray as xr

import epmflow
from epmflow.config import ConfigError, load_config
from epmflow.drive import Drive
from epmflow.dynamics import (
    ExponentialPool,
    Lattice,
    Params,
    Work,
    euler_update_sites,
)
from epmflow.ledger import SUMS, blank_ledger
from epmflow.material import Sites
from epmflow.simulation import Simulation


@pytest.mark.parametrize("own_tau", [False, True], ids=["tau", "tau_i"])
def test_each_block_runs_its_clock_with_its_own_thresholds_and_temperatures(own_tau):
    """One step of the compiled kernel with random per-block sigma_y, sigma_uy, x_loc, x_res
    (and tau): every clock decreases by that block's law times dt / tau_i (yield above its
    sigma_uy with its x_loc, recovery with its x_res, nothing below its threshold; the rates
    in the block's own time unit), to 1e-9."""
    rng = np.random.default_rng(4)
    n, tau0, dt = 4000, 2.0, 0.01
    tau = rng.uniform(0.2, 5.0, n) if own_tau else tau0
    sy = rng.uniform(0.7, 1.4, n)
    suy = rng.uniform(0.05, 0.4, n)
    xl = rng.uniform(0.1, 0.5, n)
    xr_ = rng.uniform(0.5, 3.0, n)
    norm = rng.uniform(0.0, 1.5, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    sxx, sxy = norm * np.sin(phi), norm * np.cos(phi)
    plastic = (rng.random(n) < 0.5).astype(np.uint8)
    rate = np.where(plastic == 1, np.exp((suy - norm) / xr_),
                    np.where(norm > suy, np.exp((norm - sy) / xl), 0.0)) / tau
    clock0 = 2 * rate * dt + 0.01  # nothing switches: the decrements are the rates
    clock = clock0.copy()
    pool = ExponentialPool(np.random.default_rng(0), n)
    pool.ensure()
    lat = Lattice(sxx.copy(), sxy.copy(), plastic, np.zeros(n, np.uint8), clock)
    work = Work(np.zeros(n), np.zeros(n), np.zeros(1, np.int64), *np.zeros((4, 1)))
    par = Params(dt, 1.0 / tau0, 1.0, 99.0, 99.0, 99.0, 99.0)  # scalars that must not be used
    euler_update_sites(lat, work, par, Drive.rest(), pool.draws,
                       blank_ledger(1, n_plastic=int(plastic.sum())),
                       Sites(sy, suy, 1.0 / xl, 1.0 / xr_, tau0 / tau if own_tau else None))
    np.testing.assert_allclose(clock0 - clock, rate * dt, rtol=1e-9, atol=1e-16)
    assert (rate == 0).any() and (plastic == 1).any()


def small(**material):
    return epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16}, material=material,
        run={"t_end": 200.0, "record_interval": 10.0, "progress": False})


def test_a_uniform_profile_is_the_dense_run_bit_for_bit():
    """Rows that repeat the scalars: the same trajectory as the uniform material on the dense
    path, bit for bit (and the run uses the dense stepper only)."""
    off = {"thinned_max_plastic": 0, "sparse_max_plastic": 0}
    a = epmflow.simulate(small().replace(run=off))
    b = epmflow.simulate(small(rows={"sigma_y": [1.0] * 16, "x_res": [1.66] * 16}).replace(
        run=off))
    assert b.attrs["steppers"] == "dense"
    np.testing.assert_array_equal(a.stress_xy.values, b.stress_xy.values)
    np.testing.assert_array_equal(a.plastic.values, b.plastic.values)


def test_a_block_file_and_rows_combine(tmp_path):
    """A netCDF file's per-block arrays override the rows, which override the scalars: a
    weak half (sigma_y 0.5) yields far more often than the strong half."""
    sy = np.ones((16, 16))
    sy[:, :8] = 0.5
    path = tmp_path / "sites.nc"
    xr.Dataset({"sigma_y": (("y", "x"), sy)}).to_netcdf(path, engine="h5netcdf")
    ds = epmflow.simulate(small(sites=str(path), rows={"sigma_y": [2.0] * 16}))
    pl = ds.plastic.values[5:].astype(float).mean(axis=(0, 1))
    assert pl[:8].mean() > 3 * pl[8:].mean()


def test_a_lubrication_layer_at_the_walls_speeds_the_channel_up():
    """The paper's test of a specific wall rheology (section "A specific rheology near the
    walls?"): wall rows with half the yield stress and threshold flow far more (plastic
    fraction of the wall rows 0.57 against 0.13, measured) and the channel's flow rate more
    than doubles (2.88 against 0.88 a^2/tau, width 12, wall stress 0.48, 400 tau)."""
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 32, "ly": 12}, run={"t_end": 400.0, "progress": False},
        channel={"transient": 100.0}, loading={"wall_stress": 0.48})
    plain = epmflow.simulate(cfg)
    layer = epmflow.simulate(cfg.replace(material={"rows": {
        "sigma_y": [0.5] + [1.0] * 10 + [0.5], "sigma_uy": [0.085] + [0.17] * 10 + [0.085]}}))
    q0, q1 = abs(float(plain.flow_rate_mean)), abs(float(layer.flow_rate_mean))
    assert q1 > 2 * q0, (q0, q1)
    pf0, pf1 = plain.line_plastic_fraction.values, layer.line_plastic_fraction.values
    assert pf1[0] > 0.4 > 0.2 > pf0[0]
    assert abs(pf1[6] - pf0[6]) < 0.02  # the plug's middle: hardly changed


@pytest.mark.parametrize(("override", "message"), [
    ("material.rows={sigma_y=[1.0, 1.0]}", "material.rows.sigma_y: needs lattice.ly = 16"),
    ("material.rows={tau=[1.0]}", "material.rows.tau: needs lattice.ly = 16"),
    ("material.rows={tau=[1.0, -1.0]}", "tau: values must be finite and > 0"),
    ("material.rows={tau=[1.0, 0.0]}", "tau: values must be finite and > 0"),
    ("material.rows={tau=[1.0, 0.05]}", "run.dt must be <= 0.1 tau = 0.005"),  # the smallest
    ("material.rows={mu=[1.0]}", "mu: not a per-row field"),
    ("material.rows={x_loc=[0.0]}", "x_loc: values must be finite and > 0"),
    ('material.sites="nowhere.nc"', "material.sites: no such file"),
])
def test_bad_profiles_are_one_line_errors(override, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.").replace("[", r"\[")):
        load_config(None, ["lattice.ly=16", override])


def test_a_block_file_of_the_wrong_shape_is_refused(tmp_path):
    path = tmp_path / "s.nc"
    xr.Dataset({"x_loc": (("y", "x"), np.ones((4, 4)))}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match=r"x_loc has shape \(4, 4\)"):
        epmflow.simulate(small(sites=str(path)))


def test_each_block_relaxes_at_its_own_rate():
    """Plastic blocks with a per-row tau_i and the local response ``G * s = -s`` (a block
    relaxing against a rigid surrounding): the dense Euler step is ``sigma <- sigma (1 -
    dt / tau_i)``, so after n steps ``sigma_0 (1 - dt / tau_i)^n`` exactly (to 1e-12); the
    kernel's sources are ``sigma / tau_i`` and its plastic rate ``<n sigma_xy / tau_i>`` (what
    would fail: a kernel that relaxed every block with the reference tau, or summed the rate
    without the blocks' own tau)."""
    ly, lx, dt, steps, tau0 = 4, 8, 0.01, 300, 1.0
    tau_row = np.array([0.1, 0.5, 1.0, 3.0])
    tau = np.repeat(tau_row, lx)
    n = ly * lx
    rng = np.random.default_rng(1)
    s0 = rng.normal(0.0, 1.0, (2, n))
    sxx, sxy = s0[0].copy(), s0[1].copy()
    lat = Lattice(sxx, sxy, np.ones(n, np.uint8), np.zeros(n, np.uint8), np.full(n, 1e300))
    work = Work(-sxx / tau, -sxy / tau, np.zeros(ly, np.int64), *np.zeros((4, ly)))
    pool = ExponentialPool(np.random.default_rng(0), n)
    pool.ensure()
    ledger = blank_ledger(ly, n_plastic=n)
    sites = Sites(np.ones(n), np.full(n, 0.17), np.full(n, 1 / 0.249), np.full(n, 1 / 1.66),
                  tau0 / tau)
    par = Params(dt, 1.0 / tau0, 1.0, 1.0, 0.17, 0.249, 1.66)
    drive = Drive.rest()
    for _ in range(steps):
        start = sxy.copy()
        rate = euler_update_sites(lat, work, par, drive, pool.draws, ledger, sites)
        work.wxx[:] *= -1.0  # the next step's response -s
        work.wxy[:] *= -1.0
    exact = s0 * (1.0 - dt / tau) ** steps
    np.testing.assert_allclose(np.stack([sxx, sxy]), exact, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(-work.wxy, sxy / tau, rtol=1e-15)
    np.testing.assert_allclose(rate, np.mean(start / tau), rtol=1e-12)
    np.testing.assert_allclose(work.row_plastic_xy * par.inv_tau,
                               (start / tau).reshape(ly, lx).sum(axis=1), rtol=1e-12)
    assert (lat.plastic == 1).all()


@pytest.mark.parametrize("kind", ["shear", "channel"])
@pytest.mark.parametrize("tau", [1.0, 2.0])
def test_a_uniform_tau_array_is_the_scalar_run(kind, tau):
    """``rows.tau = [tau] * ly`` with the reference scalar tau = 1 (the per-block kernels,
    with ratios tau_ref / tau_i = 1 or 1/2, exact in binary) gives the trajectory of the
    scalar ``tau`` on the dense path (to round-off in the lattice sums, see below): in simple
    shear, and in the channel, whose hooks rebuild sources and measure local rates (a place
    that forgot tau_i would differ)."""
    if kind == "shear":
        cfg = small().replace(run={"t_end": 100.0})
    else:
        cfg = epmflow.default_config("channel").replace(
            lattice={"lx": 16, "ly": 8}, loading={"wall_stress": 0.5},
            run={"t_end": 60.0, "record_interval": 10.0, "progress": False},
            channel={"transient": 20.0})
    cfg = cfg.replace(run={"thinned_max_plastic": 0, "sparse_max_plastic": 0})
    ly = cfg.lattice.ly
    a = epmflow.simulate(cfg.replace(material={"tau": tau}))
    per_row = cfg.replace(material={"rows": {"tau": [tau] * ly}})
    assert Simulation(per_row).sites.tau_ratio is not None  # the per-block kernels run
    b = epmflow.simulate(per_row)
    assert b.attrs["steppers"] == "dense"
    flowing = a.plastic if kind == "shear" else a.line_plastic_fraction
    assert float(flowing.values.mean()) > 0.01
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        if x.dtype.kind == "f":
            # lattice sums (strain, means) may differ in the last bit: the two compiled
            # specialisations may fuse their multiply-adds differently (seen on a cold numba
            # cache); every per-block value is the same to 1e-12, a missing tau_i is off by 2
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-15, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


def test_the_measured_plastic_rate_is_the_mean_source_with_each_blocks_tau():
    """Strain-controlled shear relaxes the mean stress by the mean plastic stress rate (G(0) =
    -1), so over n steps ``<sigma_xy>(t) - <sigma_xy>(0) = dt (n mu gamma_dot - sum of the
    plastic rates)``: with tau from 0.5 to 4 across the rows the recorded plastic rate must be
    ``<n sigma_xy / tau_i> / mu`` (to 1e-9; a rate summed with the reference tau would be
    off by the stress's spread of tau)."""
    tau = np.geomspace(0.5, 4.0, 16).tolist()
    cfg = small(rows={"tau": tau}).replace(run={"thinned_max_plastic": 0,
                                                "sparse_max_plastic": 0})
    sim = Simulation(cfg)
    sim.advance(2000)
    s0 = float(sim.state.stress[1].mean())
    k = SUMS.index("plastic_rate")
    r0 = sim.totals[k]
    n = 8000
    sim.advance(n)
    ds1 = float(sim.state.stress[1].mean()) - s0
    rates = sim.totals[k] - r0
    gamma_dot = cfg.loading.shear_rate
    assert abs(ds1 - cfg.run.dt * (n * gamma_dot - rates)) < 1e-9
    assert rates > 0.5 * n * gamma_dot  # it flowed (0.88 of the imposed rate, measured)


def test_a_restart_with_per_block_tau_is_bit_for_bit(tmp_path):
    """N + M steps equal N steps, snapshot, a new Simulation, M steps (per-row tau in the
    channel: the sources rebuilt on restore carry each block's tau)."""
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 16, "ly": 8}, loading={"wall_stress": 0.5},
        run={"progress": False, "thinned_max_plastic": 0, "sparse_max_plastic": 0},
        material={"rows": {"tau": [0.5] + [1.0] * 6 + [0.5]}}, channel={"transient": 5.0})
    one = Simulation(cfg)
    one.advance(1500)
    two = Simulation(cfg, snapshot=one.snapshot())
    one.advance(1500)
    two.advance(1500)
    assert one.n_plastic > 0
    np.testing.assert_array_equal(one.state.stress, two.state.stress)
    np.testing.assert_array_equal(one.state.plastic, two.state.plastic)
    np.testing.assert_array_equal(one.state.clock, two.state.clock)
    np.testing.assert_array_equal(one.totals, two.totals)


def test_a_block_file_with_a_small_tau_is_refused(tmp_path):
    """The time-step check uses the smallest tau of the file (dt <= 0.1 tau_i everywhere);
    a non-positive tau is refused by name."""
    tau = np.ones((16, 16))
    tau[3, 4] = 0.05
    path = tmp_path / "tau.nc"
    xr.Dataset({"tau": (("y", "x"), tau)}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match=r"run\.dt must be <= 0\.1 tau = 0\.005 on every "
                                         r"block \(the smallest tau of material\.sites"):
        Simulation(small(sites=str(path)))
    tau[3, 4] = 0.0
    xr.Dataset({"tau": (("y", "x"), tau)}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match=r"material\.sites: tau must be finite and > 0"):
        Simulation(small(sites=str(path)))


VARYING = {"sigma_y": [0.8, 1.0, 1.2, 1.0] * 4, "tau": [0.5, 1.0, 2.0, 1.0] * 4,
           "x_loc": [0.2, 0.249, 0.3, 0.249] * 4}


def fork(sim, **run):
    return Simulation(sim.config.replace(run=run), snapshot=sim.snapshot())


@pytest.mark.parametrize("kind", ["shear", "channel"])
def test_sparse_steps_follow_the_dense_trajectory_with_a_varying_material(kind):
    """From a flowing state with sigma_y, x_loc and tau per row, sparse steps (real-space
    columns of the sources n sigma / tau_i) and dense steps give the same trajectory up to
    round-off: same states, same pool use (as tests/test_stepping.py for the uniform one)."""
    if kind == "shear":
        cfg = small(rows=VARYING)
    else:
        cfg = epmflow.default_config("channel").replace(
            lattice={"lx": 16, "ly": 16}, loading={"wall_stress": 0.6},
            run={"progress": False}, channel={"transient": 0.0}, material={"rows": VARYING})
    base = Simulation(cfg.replace(run={"sparse_max_plastic": 0, "thinned_max_plastic": 0}))
    base.advance(2000)
    assert base.n_plastic > 0
    dense = fork(base, sparse_max_plastic=0)
    sparse = fork(base, sparse_max_plastic=10**6)
    for sim in (dense, sparse):
        sim.advance(1000)
    assert sparse.path_steps["sparse"] == 1000 and dense.path_steps["sparse"] == 0
    np.testing.assert_array_equal(dense.state.plastic, sparse.state.plastic)
    np.testing.assert_allclose(sparse.state.stress, dense.state.stress, rtol=0, atol=1e-11)
    np.testing.assert_allclose(sparse.state.clock, dense.state.clock, rtol=0, atol=1e-11)
    assert sparse.pool.cursor[0] == dense.pool.cursor[0]


def test_jumps_land_on_the_dense_activation_step_with_a_varying_material():
    """All blocks elastic under a constant stress with sigma_y, x_loc and tau per row: one
    event-driven jump lands on the step (and the block) in which dense stepping first
    activates one, in every replica (the jump's rates are each block's l / tau_i)."""
    from epmflow.steppers.jump import JumpStepper

    for seed in range(12):
        cfg = small(rows=VARYING).replace(
            loading={"protocol": "shear_stress", "shear_stress": 0.5},
            run={"seed": seed, "event_driven": True, "thinned_max_plastic": 0})
        out = []
        for jump in (False, True):
            sim = Simulation(cfg)
            start = sim.state.step
            if jump:
                jumper = JumpStepper(sim)
                drive = sim.protocol.drive(sim.state.step)
                assert jumper.wants(drive)
                jumper.advance(drive, 10**7)
            else:
                while sim.n_plastic == 0:
                    sim.advance(1)
            out.append((sim.state.step - start, np.flatnonzero(sim.state.plastic).tolist()))
        assert out[0] == out[1], (seed, out)
