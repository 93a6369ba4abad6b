"""A material that varies from row to row or block to block (issue 11, item 3, in part:
sigma_y, sigma_uy, x_loc, x_res on the dense path; docs/model.md)."""

import numpy as np
import pytest
import xarray as xr

import epmflow
from epmflow.config import ConfigError, load_config
from epmflow.dynamics import (
    NEVER,
    TOTALS,
    Drive,
    ExponentialPool,
    Lattice,
    Params,
    Sites,
    Totals,
    Work,
    euler_update_sites,
)


def test_each_block_runs_its_clock_with_its_own_thresholds_and_temperatures():
    """One step of the compiled kernel with random per-block sigma_y, sigma_uy, x_loc, x_res:
    every clock decreases by that block's law times dt / tau (yield above its sigma_uy with
    its x_loc, recovery with its x_res, nothing below its threshold), to 1e-9."""
    rng = np.random.default_rng(4)
    n, tau, dt = 4000, 2.0, 0.01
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
    par = Params(dt, 1.0 / tau, 1.0, 99.0, 99.0, 99.0, 99.0)  # scalars that must not be used
    euler_update_sites(lat, work, par, Drive(0.0, 0.0, False, 0.0, NEVER), pool.draws,
                       Totals.over(np.zeros(len(TOTALS)), np.zeros((3, 1))), int(plastic.sum()),
                       Sites(sy, suy, 1.0 / xl, 1.0 / xr_))
    np.testing.assert_allclose(clock0 - clock, rate * dt, rtol=1e-9, atol=1e-16)
    assert (rate == 0).any() and (plastic == 1).any()


def small(**material):
    return epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16}, material=material,
        run={"t_end": 200.0, "record_interval": 10.0, "progress": False})


def test_a_uniform_profile_is_the_dense_run_bit_for_bit():
    """Rows that repeat the scalars: the same trajectory as the uniform material on the dense
    path, bit for bit (and the run uses the dense stepper only)."""
    dense = small().replace(run={"thinned_max_plastic": 0, "sparse_max_plastic": 0})
    a = epmflow.simulate(dense)
    b = epmflow.simulate(small(rows={"sigma_y": [1.0] * 16, "x_res": [1.66] * 16}))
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
    ("material.rows={tau=[1.0]}", "tau per row is not supported yet"),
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
