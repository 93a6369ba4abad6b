"""Days-long runs: checkpoints that stay small and are checked, full disks, divergence,
results that are not replaced (issue 14; docs/reliability.md)."""

import errno
import math
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5netcdf
import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import epmflow
from epmflow.api import DivergenceError
from epmflow.checkpoints import CheckpointError, data_dir, load_checkpoint
from epmflow.cli import app
from epmflow.config import Config, ConfigError
from epmflow.io import OutputWriteError, open_dataset, write_dataset
from epmflow.simulation import run

runner = CliRunner()


def small(lx=16, ly=16, **run):
    r = {"t_end": 40.0, "record_interval": 1.0, "snapshots": True, "progress": False}
    r.update(run)
    return epmflow.default_config().replace(lattice={"lx": lx, "ly": ly}, run=r,
                                            convection={"enabled": False})


def one_error_line(result) -> str:
    text = result.output  # (stdout and stderr)
    assert "Traceback" not in text, text
    errors = [ln for ln in text.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, text
    return errors[0]


# -- checkpoints: state only, data in segments ---------------------------------------------

def test_a_checkpoint_does_not_grow_with_the_run_and_its_segments_stay_few(tmp_path):
    """The checkpoint file holds the state (its size is the lattice's); the data goes to
    segments merged four at a time: K checkpoints leave as many as the digits of K in base 4
    add up to (32 = 200 in base 4: two). (Before, every checkpoint rewrote all the data:
    its file grew with the run.)"""
    sizes, segs = [], []
    for t_end in (16.0, 128.0):
        ck = tmp_path / f"r{t_end:g}.ckpt.nc"
        epmflow.simulate(small(t_end=t_end, checkpoint_interval=4.0, auto_after_updates=0),
                         checkpoint=ck)  # (the thinned path from the first step: both open)
        sizes.append(ck.stat().st_size)
        segs.append(sorted(p.name for p in data_dir(ck).iterdir()))
    # 8 times the samples (112 more snapshots: 490 kB when they were inside): the same
    # size, up to the thinned stepper's open segment (10 kB) being there or not
    assert sizes[1] < 1.1 * sizes[0], sizes
    k = 128 // 4  # checkpoints with new samples (the one at the end has none)
    digits = sum(int(d) for d in np.base_repr(k, 4))
    assert len(segs[1]) == digits == 2, segs[1]
    assert len(segs[1]) <= 3 * (math.floor(math.log(k, 4)) + 1)
    # every sample is in exactly one segment: the counts add up to the run's samples
    ck = load_checkpoint(tmp_path / "r128.ckpt.nc")
    assert ck.samples[0].sizes["time"] == 128
    np.testing.assert_array_equal(ck.samples[0].time.values, np.arange(1, 129.0))


def test_a_resume_into_a_new_checkpoint_carries_the_data(tmp_path):
    """resume(new_checkpoint=...) writes the samples so far into the new checkpoint's
    segments: resuming that one gives the uninterrupted run."""
    full = epmflow.simulate(small(t_end=30.0))
    epmflow.simulate(small(t_end=10.5), checkpoint=tmp_path / "a.ckpt.nc")
    epmflow.resume(tmp_path / "a.ckpt.nc", t_end=20.0, new_checkpoint=tmp_path / "b.ckpt.nc")
    back = epmflow.resume(tmp_path / "b.ckpt.nc", t_end=30.0)
    for name in ("mean_stress_xy", "stress_xy", "plastic", "time"):
        np.testing.assert_array_equal(back[name].values, full[name].values, err_msg=name)


def test_periodic_checkpoints_are_on_by_default_by_wall_time(tmp_path):
    assert Config().run.checkpoint_wall_interval == 300.0
    sim = epmflow.Simulation(small(t_end=3000.0, record_interval=100.0))
    from epmflow.api import build_trackers
    from epmflow.trackers import Checkpointer

    trackers = build_trackers(sim, progress=False)
    ck = Checkpointer(tmp_path / "w.ckpt.nc", trackers[:-1], at_end=False,
                      wall_interval=0.02)
    run(sim, trackers + [ck])
    assert ck.written >= 2  # by wall time alone (no simulated-time interval, none at the end)
    assert load_checkpoint(tmp_path / "w.ckpt.nc").snapshot.state.step > 0


def _checkpoint(tmp_path) -> Path:
    ck = tmp_path / "good.ckpt.nc"
    epmflow.simulate(small(t_end=12.0, checkpoint_interval=4.0), checkpoint=ck)
    return ck


def _flip_stress_byte(path: Path) -> None:
    with h5netcdf.File(path, "r") as f:
        offset = f.variables["state_stress"]._h5ds.id.get_offset()
    with open(path, "r+b") as fh:
        fh.seek(offset + 5)
        b = fh.read(1)
        fh.seek(offset + 5)
        fh.write(bytes([b[0] ^ 0x10]))


def _set_attr(path: Path, key: str, fn) -> None:
    with h5netcdf.File(path, "r+") as f:
        f.attrs[key] = fn(f.attrs[key])


def _edit_segment(path: Path) -> None:
    seg = sorted(data_dir(path).iterdir())[0]
    with h5netcdf.File(seg, "r+") as f:
        f.variables["r0__mean_stress_xy"][0] += 1e-9


CORRUPTIONS = {
    "empty": (lambda p: p.write_bytes(b""), "empty file"),
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
                  "not a readable checkpoint"),
    "text file": (lambda p: p.write_text("lattice.lx = 3\n"), "not a readable checkpoint"),
    "foreign netCDF": (lambda p: xr.Dataset({"a": ("t", [1.0])}).to_netcdf(
        p, engine="h5netcdf"), "not an epmflow checkpoint"),
    "an output": (lambda p: write_dataset(epmflow.simulate(small(t_end=2.0)), p),
                  "a run output, not a checkpoint"),
    "flipped byte": (_flip_stress_byte, "checksum mismatch"),
    "dt edited": (lambda p: _set_attr(p, "config_toml",
                                      lambda t: t.replace("dt = 0.01", "dt = 0.02")),
                  "checksum mismatch"),
    "step edited": (lambda p: _set_attr(p, "checkpoint_step", lambda s: s + 7),
                    "checksum mismatch"),
    "newer format": (lambda p: _set_attr(p, "checkpoint_format", lambda s: 99),
                     "format 99"),
    "data folder lost": (lambda p: [q.unlink() for q in data_dir(p).iterdir()],
                         "is missing"),
    "segment edited": (_edit_segment, "checksum mismatch"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_a_damaged_checkpoint_is_refused_in_one_line(tmp_path, case):
    """Each damage gets one line naming the file and exit 2 before any step, and no output
    is written (before, a checkpoint with flipped bytes resumed silently and truncated or
    foreign files gave tracebacks)."""
    ck = _checkpoint(tmp_path)
    damage, expected = CORRUPTIONS[case]
    damage(ck)
    with pytest.raises(CheckpointError, match=expected):
        load_checkpoint(ck)
    res = runner.invoke(app, ["resume", str(ck), "--no-progress"])
    assert res.exit_code == 2, res.output
    line = one_error_line(res)
    assert expected in line and str(ck) in line, line
    assert not (tmp_path / "good.nc").exists()


def test_an_intact_checkpoint_passes_its_checks(tmp_path):
    ck = load_checkpoint(_checkpoint(tmp_path))
    assert ck.snapshot.state.step == 1200 and ck.samples[0].sizes["time"] == 12


# -- configuration and divergence -------------------------------------------------------

def test_fields_assigned_from_python_are_checked_together(tmp_path):
    """cfg.run.dt = 5.0 passes the field's own check; the run re-validates the whole
    configuration before its first step (before, it ran and reached -4.6e50)."""
    cfg = small()
    cfg.run.dt = 5.0
    with pytest.raises(ConfigError, match=r"run\.dt must be <= 0\.1 tau"):
        epmflow.simulate(cfg, output=tmp_path / "x.nc")
    assert not list(tmp_path.iterdir())


def test_a_diverging_run_stops_names_the_cause_and_keeps_the_last_good_state(
        tmp_path, monkeypatch):
    """With the checks bypassed, dt = 5 makes the Euler update unstable: the guard stops the
    run within a few samples, the output holds the data so far with stop_reason diverged,
    the message names the step, the cause and the fix, and the checkpoint is the last
    state that passed the check (finite, resumable up to its configuration)."""
    monkeypatch.setattr(Config, "revalidated", lambda self: self)
    cfg = small(t_end=1000.0, record_interval=10.0)
    cfg.run.dt = 5.0
    out, ck = tmp_path / "d.nc", tmp_path / "d.ckpt.nc"
    with pytest.raises(DivergenceError) as info:
        epmflow.simulate(cfg, output=out, checkpoint=ck)
    msg = str(info.value)
    assert "\n" not in msg
    assert "diverged by step" in msg and "run.dt = 5" in msg and str(ck) in msg
    ds = open_dataset(out)
    assert ds.attrs["stop_reason"] == "diverged"
    assert ds.attrs["steps_total"] < 100  # stopped soon, not at t_end = 1000 (200 steps)
    with h5netcdf.File(ck, "r") as f:
        stress = f.variables["state_stress"][...]
        step = int(f.attrs["checkpoint_step"])
    assert np.isfinite(stress).all() and np.abs(stress).max() < 10
    assert 0 < step < ds.attrs["steps_total"]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, "-2 limit", "2 limit"])
@pytest.mark.parametrize("component", [0, 1])
def test_the_guard_catches_one_bad_block_of_either_sign(bad, component):
    """One block of either component that is NaN, infinite or beyond the runaway limit on
    either side fails the check, with the message naming NaN or the peak; the same state
    with that block put back passes, and so does one at 0.9 times the limit of either
    sign (the bound is the limit itself, on |sigma|)."""
    from epmflow.simulation import Simulation
    from epmflow.trackers import DivergenceGuard

    sim = Simulation(small())
    guard = DivergenceGuard(1.0)
    guard.start(sim, 10)
    if isinstance(bad, str):  # twice the limit, of either sign
        bad = float(bad.split()[0]) * guard.limit
    assert guard.ok(sim) and sim.diverged is None
    keep = sim.state.stress[component, 3, 5]
    sim.state.stress[component, 3, 5] = bad
    assert not guard.ok(sim)
    assert ("is NaN" in sim.diverged) == bool(np.isnan(bad))
    sim.state.stress[component, 3, 5] = keep
    sim.diverged = None
    assert guard.ok(sim)
    for near in (0.9 * guard.limit, -0.9 * guard.limit):
        sim.state.stress[component, 3, 5] = near
        assert guard.ok(sim) and sim.diverged is None


def test_a_stable_run_is_never_stopped_by_the_guard():
    """The runaway limit scales with the loading: a fast shear (stress ~ mu tau rate = 30)
    runs to its end."""
    cfg = small(t_end=20.0).replace(loading={"shear_rate": 30.0})
    ds = epmflow.simulate(cfg)
    assert ds.attrs["stop_reason"] == "t_end"
    assert float(ds.mean_stress_xy[-1]) > 10


# -- full disks and failed writes ---------------------------------------------------------

def test_a_full_disk_keeps_the_previous_checkpoint_and_reports_the_output(
        tmp_path, monkeypatch, capsys):
    """ENOSPC from the 3rd write on (a patched fsync): checkpoints that fail are reported
    and the run goes on; the output fails with a one-line OutputWriteError; the last
    checkpoint that was written resumes to the uninterrupted run."""
    real = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] >= 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)

    full = epmflow.simulate(small(t_end=30.0))
    monkeypatch.setattr(os, "fsync", fsync)
    out, ck = tmp_path / "o.nc", tmp_path / "o.ckpt.nc"
    with pytest.raises(OutputWriteError, match="No space left on device") as info:
        epmflow.simulate(small(t_end=30.0, checkpoint_interval=5.0), output=out,
                         checkpoint=ck)
    assert "\n" not in str(info.value) and str(out) in str(info.value)
    assert "checkpoint at step" in capsys.readouterr().err
    monkeypatch.setattr(os, "fsync", real)
    assert not out.exists()
    assert not [p for p in tmp_path.rglob(".*.tmp")]
    back = epmflow.resume(ck, output=out)
    for name in ("mean_stress_xy", "stress_xy", "time"):
        np.testing.assert_array_equal(back[name].values, full[name].values, err_msg=name)


CHILD = r"""
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (%d, %d))
sys.argv = ["epmflow", "run", "-o", %r, "--no-progress"] + %r
from epmflow.cli import main
main()
"""


def test_a_file_size_limit_is_an_ordinary_error_not_a_crash(tmp_path):
    """A real write failure in a real process (RLIMIT_FSIZE: the kernel refuses to grow a
    file, as a full disk does): before, HDF5 raised on close and the process segfaulted
    (exit 139); now the periodic checkpoints that fail are reported, the output's failure
    is one line, exit 74, and the last checkpoint resumes."""
    out = tmp_path / "big.nc"
    sets = ["--set", "lattice.lx=32", "--set", "lattice.ly=32", "--set", "run.t_end=100",
            "--set", "run.record_interval=0.5", "--set", "run.checkpoint_interval=10"]
    limit = 1_000_000
    r = subprocess.run([sys.executable, "-c", CHILD % (limit, limit, str(out), sets)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 74, r.stderr
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "File too large" in errors[0], r.stderr
    assert not out.exists()
    ck = tmp_path / "big.ckpt.nc"
    assert load_checkpoint(ck).snapshot.state.step > 0


# -- results that are not replaced, temporaries ------------------------------------------------

def test_existing_results_are_not_replaced_without_overwrite(tmp_path):
    out = tmp_path / "r.nc"
    args = ["run", "--keep-checkpoint", "--set", "lattice.lx=16", "--set", "lattice.ly=16",
            "--set", "run.t_end=4", "--set", "run.record_interval=1", "-o", str(out),
            "--no-progress"]
    assert runner.invoke(app, args).exit_code == 0
    stamp = out.stat().st_mtime_ns
    res = runner.invoke(app, args)  # a re-run: refused before it starts
    assert res.exit_code == 2
    assert "exists (a finished run to t = 4)" in one_error_line(res)
    assert out.stat().st_mtime_ns == stamp
    ck = tmp_path / "r.ckpt.nc"
    res = runner.invoke(app, ["resume", str(ck), "--t-end", "2", "-o", str(out)])
    assert res.exit_code == 2 and "holds a longer run (to t = 4)" in one_error_line(res)
    res = runner.invoke(app, ["resume", str(ck), "--t-end", "6", "--no-progress"])
    assert res.exit_code == 0, res.output  # the same run, longer: may replace its output
    assert open_dataset(out).attrs["time_final"] == 6.0
    out.unlink()  # a checkpoint without its output: a new run would replace it
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and "epmflow resume" in one_error_line(res)
    other = tmp_path / "other.nc"
    other.write_text("not netCDF")
    res = runner.invoke(app, args[:-3] + ["-o", str(other), "--no-progress"])
    assert res.exit_code == 2 and "not an epmflow output" in one_error_line(res)
    assert runner.invoke(app, args + ["--overwrite"]).exit_code == 0


def test_temporaries_of_killed_writes_are_removed(tmp_path):
    """A write killed before its rename (SIGKILL) leaves .NAME.HOST-PID.*.tmp; the next
    write of that name removes those of dead processes of this host, not live ones."""
    import socket

    host = socket.gethostname()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".x.nc.{host}-{dead.pid}.abc.tmp"
    live = tmp_path / f".x.nc.{host}-{os.getppid()}.def.tmp"
    stale.write_bytes(b"partial")
    live.write_bytes(b"being written")
    write_dataset(xr.Dataset({"a": ("t", [1.0], {"units": "1", "long_name": "a"})}),
                  tmp_path / "x.nc")
    assert not stale.exists() and live.exists()


def test_sigkill_costs_at_most_a_checkpoint_interval(tmp_path):
    """SIGKILL (no handler can run) mid-run: the periodic checkpoint by wall time survives,
    with no temporary files left that a later write would not remove, and resumes to the
    uninterrupted run's result."""
    out = tmp_path / "k.nc"
    sets = ["--set", "lattice.lx=32", "--set", "lattice.ly=32", "--set", "run.t_end=3000",
            "--set", "run.record_interval=5", "--set", "run.checkpoint_wall_interval=0.5"]
    proc = subprocess.Popen([sys.executable, "-m", "epmflow.cli", "run", "-o", str(out),
                             "--no-progress", *sets], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ck = tmp_path / "k.ckpt.nc"
    deadline = time.time() + 120
    while time.time() < deadline and not ck.exists():
        time.sleep(0.2)
    time.sleep(1.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    step = load_checkpoint(ck).snapshot.state.step
    assert 0 < step < 300_000
    back = epmflow.resume(ck, t_end=step * 0.01 + 50.0)
    full = epmflow.simulate(small(32, 32, t_end=step * 0.01 + 50.0, record_interval=5.0))
    np.testing.assert_array_equal(back.mean_stress_xy.values, full.mean_stress_xy.values)


@pytest.mark.skipif(resource.getrlimit(resource.RLIMIT_FSIZE)[0] != resource.RLIM_INFINITY,
                    reason="file size already limited")
def test_free_space_is_checked_before_the_first_step(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**5, 10**5))
    res = runner.invoke(app, ["run", "--set", "lattice.lx=64", "--set", "lattice.ly=64",
                              "--set", "run.t_end=100", "--set", "run.record_interval=1",
                              "-o", str(tmp_path / "f.nc"), "--no-progress"])
    assert res.exit_code == 2
    assert "the run needs about" in one_error_line(res)
    assert not list(tmp_path.iterdir())


def test_a_short_channel_run_warns_of_nothing():
    """A channel run that ends before its transient (no time-averaged profiles: NaN) and one
    just after it raise no RuntimeWarning (before: invalid value in divide)."""
    import warnings

    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 16, "ly": 8}, run={"t_end": 5.0, "progress": False})
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        ds = epmflow.simulate(cfg)
        assert np.isnan(ds.velocity_mean.values).all()
        ds = epmflow.simulate(cfg.replace(run={"t_end": 12.0}, channel={"transient": 10.0}))
        assert np.isfinite(ds.velocity_mean.values).all()


def test_a_sweep_removes_its_runs_checkpoints_and_their_data(tmp_path):
    """A finished sweep run leaves its output only: the checkpoint and its data folder (the
    periodic checkpoints wrote both) are removed."""
    from epmflow.sweep import make_sweep, run_sweep

    sweep = make_sweep(small(t_end=20.0), {"loading.shear_rate": [0.05]}, tmp_path / "s",
                       checkpoint_interval=5.0, checkpoint_min_seconds=0.0)
    res = run_sweep(sweep, workers=1, progress=False)
    assert len(res.done) == 1
    names = sorted(p.name for p in (tmp_path / "s").iterdir())
    assert not [n for n in names if ".ckpt" in n], names
    assert any(n.endswith(".nc") for n in names)


def test_a_recorder_without_a_samples_method_still_has_its_samples_checkpointed(tmp_path):
    """The Recorder's samples taken, for the test, through its Dataset only (as a new
    recorder without ``samples`` would be): resumed, the run is the uninterrupted one."""
    from epmflow.trackers import Recorder

    full = epmflow.simulate(small(t_end=20.0))
    saved = Recorder.samples
    del Recorder.samples
    try:
        epmflow.simulate(small(t_end=8.5, checkpoint_interval=2.0),
                         checkpoint=tmp_path / "n.ckpt.nc")
        back = epmflow.resume(tmp_path / "n.ckpt.nc", t_end=20.0)
    finally:
        Recorder.samples = saved
    for name in ("mean_stress_xy", "stress_xy", "plastic", "time"):
        np.testing.assert_array_equal(back[name].values, full[name].values, err_msg=name)
