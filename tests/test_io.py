"""Outputs are self-describing and atomic; checkpoints restart runs bit for bit."""

import os
import tomllib

import numpy as np
import pytest
import xarray as xr

import epmflow
from epmflow.io import open_dataset, write_dataset


def small(**run):
    r = {"t_end": 30.0, "record_interval": 1.0, "snapshots": True, "progress": False}
    r.update(run)
    return epmflow.default_config().replace(lattice={"lx": 20, "ly": 16}, run=r,
                                            convection={"enabled": False})


def test_run_dataset_is_self_describing(tmp_path):
    ds = epmflow.simulate(small(), output=tmp_path / "r.nc")
    back = open_dataset(tmp_path / "r.nc")
    for name, var in {**back.data_vars, **back.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
    assert back.stress_xy.dims == ("time", "y", "x")
    assert back.plastic.dims == ("time", "y", "x")
    assert back.mean_stress_xy.dims == ("time",)
    np.testing.assert_allclose(back.y.values, np.arange(16) + 0.5)
    assert back.attrs["seed"] == 0
    assert back.attrs["version_numpy"] == np.__version__
    assert epmflow.Config.model_validate(tomllib.loads(back.attrs["config_toml"])) == small()
    np.testing.assert_allclose(back.strain.values, 0.01 * back.time.values, rtol=1e-12)
    xr.testing.assert_identical(back.mean_stress_xy, ds.mean_stress_xy)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    ds = xr.Dataset({"a": ("t", [1.0], {"units": "1", "long_name": "a"})})
    path = tmp_path / "x.nc"
    write_dataset(ds, path)
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask
    bad = xr.Dataset({"a": ("t", [1.0])})  # no units: refused before anything is written
    with pytest.raises(ValueError, match="lacks units"):
        write_dataset(bad, tmp_path / "y.nc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.nc"]


@pytest.mark.parametrize("protocol,thinned", [("shear_rate", -1), ("shear_stress", -1),
                                              ("shear_rate", 10**6), ("shear_stress", 10**6)])
def test_restart_is_bit_for_bit(tmp_path, protocol, thinned):
    """N + M steps == N steps, checkpoint, resume, M steps (series, fields, final state);
    also with every step thinned, where a segment is open at the checkpoint."""
    loading = {"protocol": protocol, "shear_stress": 0.45, "shear_rate": 0.05}
    full_cfg = small(t_end=40.0, thinned_max_plastic=thinned).replace(loading=loading)
    full = epmflow.simulate(full_cfg, checkpoint=tmp_path / "full.ckpt.nc")
    part_cfg = full_cfg.replace(run={"t_end": 17.37})  # not on a sample boundary
    epmflow.simulate(part_cfg, checkpoint=tmp_path / "part.ckpt.nc")
    if thinned > 0:  # the resume continues an open thinned segment
        with open_dataset(tmp_path / "part.ckpt.nc") as mid:
            assert int(mid["part_stepper_thinned__open"].values[0]) == 1
    resumed = epmflow.resume(tmp_path / "part.ckpt.nc", t_end=40.0)
    for name in ("mean_stress_xy", "mean_stress_xx", "plastic_fraction", "strain",
                 "shear_rate", "stress_xy", "stress_xx", "plastic"):
        np.testing.assert_array_equal(resumed[name].values, full[name].values, err_msg=name)
    np.testing.assert_array_equal(resumed.time.values, full.time.values)
    a = open_dataset(tmp_path / "full.ckpt.nc")
    b = open_dataset(tmp_path / "part.ckpt.nc")
    for name in ("state_stress", "state_plastic", "state_clock", "state_pool"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert a.attrs["rng_state"] == b.attrs["rng_state"]
    assert a.attrs["checkpoint_strain"] == b.attrs["checkpoint_strain"]


@pytest.mark.parametrize("name", ["shear", "channel"])
def test_checkpoints_of_epmflow_0_1_resume_as_0_1_ran(tmp_path, name):
    """Checkpoints written by epmflow 0.1 (tests/data: at t = 17.37, one with a thinned
    segment open, one with the channel's running sums, index-coded) resume to the series 0.1
    recorded in the uninterrupted run to t = 40 (scipy FFT: no planning): the same switches,
    the same values to round-off (bitwise when both use numba's cached code: a kernel just
    compiled in the process rounds its fused operations differently in the last bit,
    docs/model.md, "Determinism and restarts")."""
    import shutil
    from pathlib import Path

    data = Path(__file__).parent / "data"
    ck = tmp_path / "old.ckpt.nc"
    shutil.copy(data / f"v01_{name}.ckpt.nc", ck)
    ds = epmflow.resume(ck, t_end=40.0, progress=False)
    expected = np.load(data / f"v01_{name}_expected.npz")
    changed = {"yield_angle_mean", "yield_angle_std"}  # 0.1: linear; now circular statistics
    for var in set(expected.files) - changed:
        np.testing.assert_allclose(ds[var].values, expected[var], rtol=1e-11, atol=1e-14,
                                   err_msg=var)
    if name == "channel":  # 0.1's linear sums cannot give circular ones: NaN, not made up
        assert np.isnan(ds.yield_angle_mean.values).all()
        np.testing.assert_array_equal(ds.yield_count.values, expected["yield_count"])
    np.testing.assert_array_equal(ds["plastic_fraction"].values, expected["plastic_fraction"])
    assert "part_stepper_thinned__open" in open_dataset(ck) or name == "channel"


def test_a_resumed_open_segment_is_complete_before_any_step(tmp_path):
    """A checkpoint taken inside a thinned segment: the restored simulation's state is the
    checkpointed one, and advancing it by 0 steps evaluates nothing new."""
    cfg = small(t_end=17.37, thinned_max_plastic=10**6).replace(
        loading={"protocol": "shear_rate", "shear_rate": 0.05})
    epmflow.simulate(cfg, checkpoint=tmp_path / "p.ckpt.nc")
    ck = epmflow.checkpoints.load_checkpoint(tmp_path / "p.ckpt.nc")
    assert "stepper.thinned" in ck.snapshot.parts
    sim = epmflow.Simulation(ck.config, snapshot=ck.snapshot)
    assert sim.stepper("thinned").open
    assert sim.advance(0) == 0
    np.testing.assert_array_equal(sim.state.stress, ck.snapshot.state.stress)
    np.testing.assert_array_equal(sim.state.clock, ck.snapshot.state.clock)


def test_files_from_before_the_wall_kernel_keep_the_lattice_kernel():
    """A file's configuration with a [channel] table lacking wall_kernel (files record every
    field, so it predates the field) reads back with the kernel it ran with, "lattice"; a
    file written now keeps its own kernel."""
    from epmflow.io import dataset_config, standard_attrs

    cfg = epmflow.default_config("channel")
    attrs = standard_attrs(cfg, "test")
    assert dataset_config(attrs) == cfg and cfg.channel.wall_kernel == "continuum"
    old = attrs["config_toml"].replace('wall_kernel = "continuum"\n', "")
    assert "wall_kernel" not in old
    assert dataset_config({"config_toml": old}).channel.wall_kernel == "lattice"
