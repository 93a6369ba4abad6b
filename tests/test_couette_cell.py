"""Stress profiles between walls from a body force, and the wide-gap Couette cell
(protocols.channel body_force, protocols.couette_cell, analysis.couette_cell)."""

import numpy as np
import pytest

import epmflow
from epmflow.analysis.couette_cell import (
    bulk_critical_radius,
    bulk_prediction,
    critical_radius,
    reference_flow_curve,
    transition_width,
)
from epmflow.analysis.flowcurve import batch_sem
from epmflow.config import ConfigError, load_config
from epmflow.protocols.channel import stress_from_body_force

SIGMA_D = 0.13394  # low-rate plateau of docs/flowcurve.md (32 x 32)


def channel(**loading_channel):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 16, "ly": 8},
        run={"t_end": 30.0, "record_interval": 5.0, "progress": False},
        channel={"transient": 10.0})
    return cfg.replace(**loading_channel)


def cell(drive="wall_stress", value=0.4, gap=16, lx=32, radius=16.0, t_end=200.0,
         transient=50.0, **tables):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": gap},
        loading={"protocol": "couette_cell", drive: value},
        couette_cell={"inner_radius": radius},
        run={"t_end": t_end, "record_interval": 2.0, "progress": False},
        channel={"transient": transient})
    return cfg.replace(**tables) if tables else cfg


def whole_state(sim):
    st = sim.state
    out = {"stress": st.stress, "plastic": st.plastic, "clock": st.clock,
           "step": np.array(st.step), "strain": np.array(st.strain),
           "line_displacement": st.line_displacement, "row_shift": st.row_shift,
           "offset": np.array(st.convection_offset), "totals": sim.totals,
           "yields": sim.yields}
    out.update({f"hook.{k}": v for k, v in sim.hook("channel").get_state().items()})
    return {k: np.array(v, copy=True) for k, v in out.items()}


# -- body force ------------------------------------------------------------------------------
def test_stress_from_a_uniform_body_force_is_the_channels_profile():
    """``f = -grad_p`` gives ``grad_p (y - ly/2)`` to round-off (odd and even widths); a
    linear force gives the quadratic profile of ``d sigma / dy = -f`` exactly at the rows
    (the trapezoid rule is exact for it). Fails with the wrong sign of the balance, a
    one-sided sum, or a uniform part other than the channel's (zero mean)."""
    for ly, g in ((8, 0.15), (9, -0.0371)):
        y = np.arange(ly) + 0.5
        np.testing.assert_allclose(stress_from_body_force(np.full(ly, -g)), g * (y - ly / 2),
                                   rtol=0, atol=1e-15)
    y = np.arange(10) + 0.5
    sigma = stress_from_body_force(0.02 * y)  # d sigma / dy = -0.02 y: -0.01 y^2 + c
    np.testing.assert_allclose(sigma - sigma.mean(), -0.01 * (y**2 - np.mean(y**2)),
                               atol=1e-15)


def test_uniform_body_force_gives_the_channels_trajectories():
    """A channel driven by ``[channel] body_force = [-grad_p] * ly`` steps through the same
    states as the channel at ``grad_p`` (3000 steps, flowing: sigma_w = 0.6): stresses and
    clocks to 1e-12 (the profiles differ by round-off, ~1e-16), plastic states, step,
    strain, convection, running sums and the hook's sums equal to 1e-12. Fails if the body
    force reaches the initial stress or the homogeneity target with another profile, sign or
    uniform part (a change of 1e-6 in one row changes the trajectory)."""
    grad_p = 2 * 0.6 / 8
    a = epmflow.Simulation(channel(loading={"grad_p": grad_p}))
    b = epmflow.Simulation(channel(channel={"body_force": [-grad_p] * 8}))
    assert b.protocol.grad_p == pytest.approx(grad_p, rel=1e-15)
    for sim in (a, b):
        sim.advance(3000)
    sa, sb = whole_state(a), whole_state(b)
    assert sa.keys() == sb.keys()
    assert a.n_plastic > 0 and np.abs(sa["strain"]) > 0
    np.testing.assert_array_equal(sa["plastic"], sb["plastic"])
    assert int(sa["step"]) == int(sb["step"]) == 3000
    for k in sa:
        np.testing.assert_allclose(sb[k], sa[k], rtol=0, atol=1e-12, err_msg=k)


def test_a_body_force_profile_holds_in_a_flowing_channel():
    """A non-uniform force (a linear f, quadratic stress): after 20 tau of flow the row means
    of the lattice's sigma_xy are the profile of the force up to a uniform part, to 1e-12.
    Fails if the hook restores the pressure gradient's linear profile instead."""
    f = list(-0.3 * np.linspace(0.2, 1.8, 8) / 4)
    sim = epmflow.Simulation(channel(channel={"body_force": f}))
    sim.advance(2000)
    assert sim.n_plastic > 0
    rows = sim.state.stress[1].mean(axis=1)
    target = stress_from_body_force(f)
    np.testing.assert_allclose(rows - rows.mean(), target - target.mean(), atol=1e-12)
    assert np.ptp(np.diff(target)) > 0.01  # not linear


# -- the cell: configuration ---------------------------------------------------------------------
def test_the_drive_is_the_field_given():
    cfg = load_config(None, ["loading.protocol=couette_cell", "loading.wall_velocity=0.3"])
    assert cfg.couette_cell.drive == "wall_velocity"
    cfg = load_config(None, ["loading.protocol=couette_cell", "loading.wall_stress=0.3"])
    assert cfg.couette_cell.drive == "wall_stress"
    assert cfg.couette_cell.inner_radius == 32.0
    # a full dump reads back (both fields written, the drive with them)
    assert epmflow.Config.model_validate(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="not both"):
        load_config(None, ["loading.protocol=couette_cell", "loading.wall_stress=0.3",
                           "loading.wall_velocity=0.1"])
    with pytest.raises(ConfigError, match="couette_cell.drive: unset"):
        load_config(None, ["loading.protocol=couette_cell"])


# -- the cell: torque control ------------------------------------------------------------------
@pytest.fixture(scope="module")
def torque_run():
    """Gap 16, R_i 16, sigma_i 0.4: sigma_d reached at r = 16 sqrt(0.4 / 0.134) = 27.6,
    inside the gap (outer wall at 32, stress 0.1 there)."""
    sim = epmflow.Simulation(cell())
    rows = []
    for _ in range(10):
        sim.advance(2000)
        rows.append(sim.state.stress[1].mean(axis=1).copy())
    return sim, np.array(rows)


def test_the_imposed_profile_holds_over_a_long_run(torque_run):
    """Every 20 tau over 200 tau the row means of the lattice's sigma_xy are ``-sigma_i (R_i
    / (R_i + j + 1/2))^2``, to 1e-12, while the material flows (the inner wall moves at
    about 0.05). Between the channel's fixed walls (the mean mode not imposed) the mean
    stress would relax by the flow's plastic strain, ~ 0.05 per tau x 200 tau, and the flow
    would stop: this fails then, and with the radius off by half a block (1e-2)."""
    sim, rows = torque_run
    j = np.arange(16) + 0.5
    target = -0.4 * (16.0 / (16.0 + j)) ** 2
    for r in rows:
        np.testing.assert_allclose(r, target, rtol=0, atol=1e-12)
    assert sim.state.line_displacement[0] > 2.0  # the inner row moved along +x


@pytest.fixture(scope="module")
def torque_ds():
    return epmflow.simulate(cell(t_end=300.0, transient=100.0))


def test_recorded_series_and_profiles_of_a_torque_controlled_cell(torque_ds):
    """The channel's per-row series under their names, row 0 at the inner wall, plus the
    torque: ``line_stress_xy`` and ``imposed_stress_xy`` are the profile; the velocity is
    positive, largest at the inner wall and 0 beyond the critical radius; the torque is
    ``2 pi R_i^2 sigma_i``; the wall velocity is row 0's velocity plus half its rate (the
    streamline rule). Fails with velocities integrated from the inner wall, a sign flip, or a
    torque off by R_i."""
    ds = torque_ds
    for name in ("line_stress_xy", "shear_rate_mean", "velocity_mean", "fluidity",
                 "shear_rate_fluctuation", "line_plastic_fraction", "yield_angle_mean",
                 "velocity", "torque", "wall_stress", "wall_velocity", "radius"):
        assert name in ds.variables, name
    j = np.arange(16) + 0.5
    np.testing.assert_allclose(ds.radius, 16 + j)
    np.testing.assert_allclose(ds.line_stress_xy, -0.4 * (16 / (16 + j)) ** 2, atol=1e-12)
    np.testing.assert_allclose(ds.imposed_stress_xy, ds.line_stress_xy, atol=1e-12)
    np.testing.assert_allclose(ds.torque, 2 * np.pi * 16**2 * 0.4, rtol=1e-12)
    v = ds.velocity_mean.values
    assert v[0] > 0.02 and np.argmax(v) == 0
    assert np.all(np.abs(v[-2:]) < 1e-6 * v[0])
    rate = ds.line_plastic_shear_rate.values
    assert float(ds.wall_velocity_mean) == pytest.approx(v[0] - 0.5 * rate[0], rel=1e-9)
    assert ds.attrs["control"] == "torque" and ds.attrs["inner_radius"] == 16.0
    # the local shear rate integrates to the wall's velocity (the free mean mode's rate in)
    assert -ds.shear_rate_mean.sum() == pytest.approx(float(ds.wall_velocity_mean), rel=0.1)


def test_flow_stops_near_the_bulk_critical_radius(torque_ds):
    """Inner stress 0.4 above sigma_d = 0.134, outer 0.1 below: the velocity vanishes beyond
    a radius within 3 blocks of the bulk curve's R_i sqrt(sigma_i / sigma_d) = 27.6, and
    |shear rate| falls monotonically from the inner wall to there (measured: r_c = 27.0 +-
    0.3). Fails for a flow that stops at the wrong place (a profile of the wrong radius or
    exponent: with 1/r instead of 1/r^2 the bulk r_c is 47.8, beyond the gap) or that does
    not stop (the velocity of the channel's fixed walls)."""
    fc = reference_flow_curve()
    rc = critical_radius(torque_ds)
    rb, rb_err = bulk_critical_radius(torque_ds, fc)
    assert rb == pytest.approx(16 * np.sqrt(0.4 / SIGMA_D), rel=1e-3)
    assert not rc.fully_sheared and np.isfinite(rc.error) and rc.error < 2.0
    assert abs(rc.radius - rb) < 3.0
    rate = np.abs(torque_ds.shear_rate_mean.values)
    inside = torque_ds.radius.values < rc.radius
    assert inside.sum() >= 8
    assert np.all(np.diff(rate[inside]) < 0)
    # the bulk prediction: the same sharp radius, a velocity of the right size at the wall
    pred = bulk_prediction(torque_ds, fc)
    vb = pred.velocity_bulk.values
    assert np.all(np.abs(vb[torque_ds.radius.values > rb + 0.5]) < 1e-15) and vb[0] > 0
    assert float(pred.critical_radius_bulk) == pytest.approx(rb)
    width, err, rows = transition_width(torque_ds, fc)
    assert rows >= 2 and 0.1 < width < 5  # (measured: 0.55, a cooperative tail)


def test_cell_restart_bit_for_bit(tmp_path):
    """A run resumed from a checkpoint equals the run in one go (the amplitude under rate
    control and the cell's sums are in the checkpoint). Fails if the amplitude restarts from
    0 (the stress-free start) or the cell's sample lists are not restored."""
    cfg = cell("wall_velocity", 0.1, gap=8, lx=16, radius=8.0, t_end=40.0, transient=10.0)
    full = epmflow.simulate(cfg, checkpoint=tmp_path / "full.ckpt.nc")
    epmflow.simulate(cfg.replace(run={"t_end": 23.456}), checkpoint=tmp_path / "p.ckpt.nc")
    res = epmflow.resume(tmp_path / "p.ckpt.nc", t_end=40.0)
    for name in ("velocity", "wall_stress", "wall_velocity", "torque", "line_stress_xy",
                 "shear_rate_mean", "wall_stress_mean", "wall_velocity_mean"):
        np.testing.assert_array_equal(res[name].values, full[name].values, err_msg=name)


# -- the cell: rotation-rate control ---------------------------------------------------------
def test_rate_control_moves_the_inner_wall_at_the_imposed_velocity():
    """Under rotation-rate control the inner wall's mean velocity after the transient is the
    imposed 0.08 within two batch-means errors (and 2 %), with a steady inner stress between
    sigma_d and 0.6 (measured: 0.0801 +- 0.0010, sigma_i 0.357). Fails if the amplitude's
    correction has the wrong sign (the stress runs away), ignores the elastic share ``sum
    seg shape / mu`` (a velocity off by the elastic drift), or the rows are not driven by
    the amplitude."""
    ds = epmflow.simulate(cell("wall_velocity", 0.08, t_end=500.0, transient=200.0))
    t = ds.time.values
    mean, err = batch_sem(ds.wall_velocity.values[t > 200.0])
    assert abs(mean - 0.08) < max(2 * err, 1e-4) and abs(mean - 0.08) < 0.02 * 0.08
    assert float(ds.wall_velocity_mean) == pytest.approx(0.08, rel=0.02)
    s = float(ds.wall_stress_mean)
    assert SIGMA_D < s < 0.6
    assert ds.attrs["control"] == "rate"
    # the displacement: plastic wall displacement + elastic one = V t exactly
    assert ds.line_stress_xy.values[0] == pytest.approx(-s * (16 / 16.5) ** 2, rel=0.02)
