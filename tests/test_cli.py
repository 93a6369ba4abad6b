"""The command line: outputs, one-line errors with exit status 2, Ctrl-C and resume."""

import os
import signal
import subprocess
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
from epmflow.cli import app
from epmflow.config import default_config
from epmflow.io import open_dataset

runner = CliRunner()
SMALL = ["--set", "lattice.lx=16", "--set", "lattice.ly=16", "--set", "run.t_end=40",
         "--no-progress"]
EPMFLOW = [sys.executable, "-m", "epmflow.cli"]


def test_run_writes_output_and_prints_summary(tmp_path):
    out = tmp_path / "r.nc"
    res = runner.invoke(app, ["run", "-o", str(out), *SMALL])
    assert res.exit_code == 0, res.output
    assert "second half: <sigma_xy> =" in res.output and "reached run.t_end" in res.output
    ds = open_dataset(out)
    assert ds.sizes["time"] == 4 and ds.sizes["x"] == 16
    assert not (tmp_path / "r.ckpt.nc").exists()  # finished: no checkpoint kept


@pytest.mark.parametrize("bad", [["--set", "run.dt=0.5"], ["--set", "lattice.lx=0"],
                                 ["--set", "material.mu=nan"], ["--set", "lattice.nope=1"],
                                 ["--set", "lattice.lx"]])
def test_bad_input_exit_2_one_line_no_file(tmp_path, bad):
    out = tmp_path / "r.nc"
    res = runner.invoke(app, ["run", "-o", str(out), *bad])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not any(tmp_path.iterdir())


def test_bad_config_file_and_rates(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[run]\ndt = -1\n")
    res = runner.invoke(app, ["run", str(cfg), "-o", str(tmp_path / "x.nc")])
    assert res.exit_code == 2 and "run.dt" in res.output
    res = runner.invoke(app, ["flowcurve", "--rates", "1e-2,abc", "-o", str(tmp_path / "f.nc")])
    assert res.exit_code == 2 and "--rates" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_config_prints_full_default_toml():
    res = runner.invoke(app, ["config"])
    assert res.exit_code == 0
    data = tomllib.loads(res.output)
    assert set(data) == {"lattice", "material", "loading", "run", "convection", "channel",
                         "oscillatory", "startup", "relaxation", "flowcurve", "couette_cell"}
    assert data["material"]["sigma_uy"] == 0.17
    assert default_config().model_validate(data) == default_config()
    res = runner.invoke(app, ["config", "--set", "lattice.lx=8"])
    assert tomllib.loads(res.output)["lattice"]["lx"] == 8


def test_flowcurve_and_plot(tmp_path):
    out = tmp_path / "fc.nc"
    res = runner.invoke(app, ["flowcurve", "-o", str(out), "--rates", "0.05,0.1,0.3,1",
                              "--seeds", "1", "--set", "lattice.lx=12", "--set",
                              "lattice.ly=12", "--set", "flowcurve.strain_total=2",
                              "--set", "flowcurve.strain_transient=0.5", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "Herschel-Bulkley: sigma_d =" in res.output
    ds = open_dataset(out)
    np.testing.assert_allclose(ds.shear_rate, [0.05, 0.1, 0.3, 1.0])
    png = tmp_path / "fc.png"
    res = runner.invoke(app, ["plot", str(out), "-o", str(png)])
    assert res.exit_code == 0 and png.stat().st_size > 1000
    res = runner.invoke(app, ["plot", str(tmp_path / "missing.nc")])
    assert res.exit_code == 2


def test_response_command(tmp_path):
    out = tmp_path / "resp.nc"
    res = runner.invoke(app, ["response", "--geometry", "periodic", "--lx", "64", "--ly", "64",
                              "--row", "10", "--col", "20", "--refine", "1", "-o", str(out)])
    assert res.exit_code == 0, res.output
    ds = open_dataset(out)
    assert ds.eps_xy.dims == ("y", "x") and ds.u_x.dims == ("y", "x")
    # G(0) = -1 here (imposed strain): the kernel mean -0.570410 minus 1/N
    assert float(ds.eps_xy[10, 20]) == pytest.approx(-0.570410 - 1 / 4096, abs=1e-6)
    res = runner.invoke(app, ["response", "--geometry", "channel", "--lx", "32", "--ly", "8",
                              "--row", "0", "-o", str(tmp_path / "c.nc")])
    assert res.exit_code == 0
    ds = open_dataset(tmp_path / "c.nc")
    np.testing.assert_allclose(ds.eps_xy.mean("x"), -1 / (32 * 8), atol=1e-12)
    for bad in (["--row", "99"], ["--geometry", "torus"], ["--walls", "centre",
                                                          "--geometry", "channel",
                                                          "--refine", "1"]):
        res = runner.invoke(app, ["response", *bad, "-o", str(tmp_path / "bad.nc")])
        assert res.exit_code == 2 and res.output.startswith("error: ")
    assert not (tmp_path / "bad.nc").exists()


def test_channel_command(tmp_path):
    out = tmp_path / "ch.nc"
    res = runner.invoke(app, ["channel", "--width", "8", "--wall-stress", "0.5", "--set",
                              "lattice.lx=24", "--set", "run.t_end=60", "--set",
                              "channel.transient=20", "--no-progress", "-o", str(out)])
    assert res.exit_code == 0, res.output
    ds = open_dataset(out)
    assert ds.velocity.dims == ("time", "y") and ds.max_velocity.dims == ("time",)
    for name in ("line_stress_xy", "line_plastic_fraction", "shear_rate_mean",
                 "shear_rate_fluctuation", "fluidity", "yield_angle_mean", "yield_angle_std",
                 "yield_count"):
        assert ds[name].dims == ("y",), name
    assert ds.attrs["wall_stress"] == pytest.approx(0.5) and ds.sizes["y"] == 8
    res = runner.invoke(app, ["channel", "--wall-stress", "-1"])
    assert res.exit_code == 2 and "loading.wall_stress" in res.output


def test_help_of_every_command_lists_its_options():
    expected = {"run": ["--set", "--output", "--checkpoint"],
                "flowcurve": ["--set", "--rates", "--seeds", "--workers"],
                "resume": ["--t-end", "--output"], "plot": ["--output"], "config": ["--set"],
                "channel": ["--wall-stress", "--width", "--set"],
                "response": ["--geometry", "--lx", "--ly", "--row", "--col", "--component",
                             "--refine", "--walls", "--wall-kernel", "--output"]}
    for cmd, options in expected.items():
        res = runner.invoke(app, [cmd, "--help"], env={"COLUMNS": "200"})
        assert res.exit_code == 0
        for opt in options:
            assert opt in res.output, (cmd, opt)


def test_ctrl_c_writes_data_and_checkpoint_then_resume_equals_straight_run(tmp_path):
    out = tmp_path / "long.nc"
    args = [*EPMFLOW, "run", "-o", str(out), "--set", "lattice.lx=16", "--set",
            "lattice.ly=16", "--set", "run.t_end=1e7", "--set", "run.record_interval=5",
            "--set", "run.snapshots=false", "--set", "run.checkpoint_interval=20",
            "--no-progress"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ckpt = tmp_path / "long.ckpt.nc"
    deadline = time.time() + 120
    while not ckpt.exists() and time.time() < deadline:  # started, and stepping (a fixed
        time.sleep(0.05)  # wait was too short on a loaded machine: the start-up's message)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted by SIGINT" in stdout and "epmflow resume" in stderr
    ds = open_dataset(out)
    assert ds.attrs["stop_reason"] == "interrupted" and ds.sizes["time"] > 2
    step = open_dataset(ckpt).attrs["checkpoint_step"]
    assert step == ds.attrs["steps_total"]  # written at the stop, not the periodic one
    t_stop = step * 0.01
    t_end = round(t_stop + 50.0)
    res = subprocess.run([*EPMFLOW, "resume", str(ckpt), "--t-end", str(t_end),
                          "--no-progress", "-o", str(tmp_path / "resumed.nc")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    # the straight run in this process (the same configuration as the command line's; a
    # third process cost most of this test's time in imports and loading the kernels)
    b = epmflow.simulate(default_config().replace(
        lattice={"lx": 16, "ly": 16},
        run={"t_end": t_end, "record_interval": 5, "snapshots": False}), progress=False)
    a = open_dataset(tmp_path / "resumed.nc")
    np.testing.assert_array_equal(a.mean_stress_xy.values, b.mean_stress_xy.values)
    np.testing.assert_array_equal(a.time.values, b.time.values)
    assert Path(tmp_path / "resumed.nc").exists()


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGUSR1, 138)])
def test_batch_signals_write_data_and_checkpoint_and_exit_128_plus_the_signal(tmp_path, signum,
                                                                                code):
    """SIGTERM (a batch time limit) and SIGUSR1 (sent ahead of it) stop a run as Ctrl-C does:
    the data so far, a checkpoint that resumes, and an exit status that is not a finished
    run's."""
    out = tmp_path / "long.nc"
    args = [*EPMFLOW, "run", "-o", str(out), "--set", "lattice.lx=16", "--set",
            "lattice.ly=16", "--set", "run.t_end=1e7", "--set", "run.record_interval=5",
            "--set", "run.snapshots=false", "--set", "run.checkpoint_interval=20",
            "--no-progress"]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ckpt = tmp_path / "long.ckpt.nc"
    deadline = time.time() + 120
    while not ckpt.exists() and time.time() < deadline:  # started, and stepping
        time.sleep(0.05)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    name = signal.Signals(signum).name
    assert f"interrupted ({name})" in stderr and "epmflow resume" in stderr
    ds = open_dataset(out)
    assert ds.attrs["stop_reason"] == "interrupted" and ds.attrs["stop_signal"] == name
    step = open_dataset(ckpt).attrs["checkpoint_step"]
    assert step == ds.attrs["steps_total"] > 0


def test_a_wall_time_stop_exits_75_and_resumes(tmp_path):
    out = tmp_path / "w.nc"
    res = runner.invoke(app, ["run", "-o", str(out), "--set", "lattice.lx=16", "--set",
                              "lattice.ly=16", "--set", "run.t_end=1e7", "--set",
                              "run.wall_time=1.0", "--set", "run.snapshots=false",
                              "--no-progress"])
    assert res.exit_code == 75, res.output
    assert "stopped by run.wall_time" in res.output
    assert open_dataset(out).attrs["stop_reason"] == "wall_time"
    assert (tmp_path / "w.ckpt.nc").exists()


def test_output_paths_are_checked_before_any_compute(tmp_path):
    """A path that cannot be written is a one-line error with status 2 before the first
    step (the run would take 1e7 tau), and nothing is written; resuming a checkpoint named
    like an output does not write over it."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    cfg = tmp_path / "c.toml"
    cfg.write_text("[lattice]\nlx = 16\nly = 16\n[run]\nt_end = 1e7\n")
    cases = [(["-o", str(tmp_path / "afile" / "out.nc")], "is not a directory"),
             (["-o", str(tmp_path / "adir")], "output " + str(tmp_path / "adir") +
              ": is a directory"),
             (["-o", str(cfg)], "is an input of this command"),
             (["-o", str(tmp_path / "o.nc"), "--checkpoint", str(tmp_path / "o.nc")],
              "is also the checkpoint"),
             (["-o", str(tmp_path / "o.nc"), "--checkpoint",
               str(tmp_path / "afile" / "c.nc")], "checkpoint")]
    for args, message in cases:
        t0 = time.perf_counter()
        res = runner.invoke(app, ["run", str(cfg), *args, "--no-progress"])
        assert res.exit_code == 2 and message in res.output, (args, res.output)
        assert time.perf_counter() - t0 < 30 and res.output.count("\n") == 1
    assert cfg.read_text().startswith("[lattice]") and not (tmp_path / "o.nc").exists()
    res = runner.invoke(app, ["flowcurve", "-o", str(tmp_path / "adir")])
    assert res.exit_code == 2 and "is a directory" in res.output
    state = tmp_path / "state.nc"
    res = runner.invoke(app, ["run", "-o", str(tmp_path / "a.nc"), "--checkpoint", str(state),
                              "--set", "lattice.lx=16", "--set", "lattice.ly=16", "--set",
                              "run.t_end=20", "--no-progress"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["resume", str(state), "--t-end", "40", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert open_dataset(state).attrs["checkpoint"] == 1  # still the checkpoint
    assert open_dataset(tmp_path / "state-resumed.nc").attrs["time_final"] == 40.0


def test_runs_that_would_record_nothing_are_refused(tmp_path):
    """t_end below dt (0 steps), below the sample interval (0 samples kept), or a resume to
    a time before the checkpoint: a one-line error, exit 2, nothing written, the checkpoint
    unchanged; a resume to the checkpoint's own time (a finished run) is allowed."""
    small = ["--set", "lattice.lx=16", "--set", "lattice.ly=16", "--no-progress"]
    for t_end, message in (("0.005", "nothing to run (below dt = 0.01)"),
                           ("5", "no sample would be recorded (the sample interval is 10")):
        out = tmp_path / f"e{t_end}.nc"
        res = runner.invoke(app, ["run", "-o", str(out), "--set", f"run.t_end={t_end}",
                                  *small])
        assert res.exit_code == 2 and message in res.output, res.output
        assert not out.exists() and not out.with_suffix(".ckpt.nc").exists()
    out = tmp_path / "r.nc"
    res = runner.invoke(app, ["run", "-o", str(out), "--set", "run.t_end=30", *small,
                              "--keep-checkpoint"])
    assert res.exit_code == 0, res.output
    ck = tmp_path / "r.ckpt.nc"
    before = ck.read_bytes()
    res = runner.invoke(app, ["resume", str(ck), "--t-end", "20", "-o",
                              str(tmp_path / "r2.nc"), "--no-progress"])
    assert res.exit_code == 2 and "before the checkpoint's time 30" in res.output
    assert ck.read_bytes() == before and not (tmp_path / "r2.nc").exists()
    res = runner.invoke(app, ["resume", str(ck), "-o", str(tmp_path / "r3.nc"),
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    assert np.array_equal(open_dataset(tmp_path / "r3.nc").mean_stress_xy.values,
                          open_dataset(out).mean_stress_xy.values)


def test_analyze_channel_runs_against_a_flow_curve(tmp_path):
    """epmflow analyze bulk | fluidity | babel read saved runs and a flow curve, write a
    Dataset and its figure; bad input is a one-line error with status 2, nothing written."""
    import epmflow
    from epmflow.analysis.flowcurve import run_flow_curve
    from epmflow.io import open_dataset, write_dataset

    with warnings.catch_warnings():  # a 1-strain curve is not stationary: the check says so
        warnings.filterwarnings("ignore", "flow curve: runs not stationary")
        fc = run_flow_curve(epmflow.default_config().replace(
            lattice={"lx": 12, "ly": 12},
            flowcurve={"strain_total": 1.0, "strain_transient": 0.3, "min_duration": 10.0}),
            rates=[3e-3, 1e-2, 0.1, 1.0], progress=False)
    write_dataset(fc, tmp_path / "fc.nc")
    for s in (0.4, 0.7):
        ds = epmflow.simulate(epmflow.default_config("channel").replace(
            lattice={"lx": 16, "ly": 8}, loading={"wall_stress": s},
            run={"t_end": 60.0, "progress": False}, channel={"transient": 10.0}))
        write_dataset(ds, tmp_path / f"ch{s}.nc")
    runs = [str(tmp_path / "ch0.4.nc"), str(tmp_path / "ch0.7.nc")]
    fcp = str(tmp_path / "fc.nc")
    res = runner.invoke(app, ["analyze", "bulk", runs[1], "--flowcurve", fcp,
                              "-o", str(tmp_path / "bulk.nc")])
    assert res.exit_code == 0, res.output
    assert "velocity_bulk" in open_dataset(tmp_path / "bulk.nc")
    assert (tmp_path / "bulk.png").stat().st_size > 1000
    res = runner.invoke(app, ["analyze", "fluidity", *runs, "--flowcurve", fcp,
                              "-o", str(tmp_path / "fl.nc")])
    assert res.exit_code == 0, res.output
    assert "xi0 = " in res.output and open_dataset(tmp_path / "fl.nc").attrs["xi_xi0"] > 0
    res = runner.invoke(app, ["analyze", "babel", *runs, "--flowcurve", fcp, "--xi0", "0.5",
                              "-o", str(tmp_path / "ba.nc")])
    assert res.exit_code == 0, res.output
    assert "babel" in open_dataset(tmp_path / "ba.nc")
    for args, message in ((["viscosity", runs[0]], "mode: must be one of"),
                          (["bulk", *runs], "bulk: takes one channel file"),
                          (["bulk", runs[0], "--form", "cubic"], "--form: must be one of"),
                          (["babel", runs[0], "--xi0", "-1"], "--xi0: must be > 0"),
                          (["bulk", str(tmp_path / "none.nc")], "no such file"),
                          (["bulk", fcp], "must be channel runs")):
        res = runner.invoke(app, ["analyze", *args, "--flowcurve", fcp,
                                  "-o", str(tmp_path / "bad.nc")])
        assert res.exit_code == 2, (args, res.output)
        assert message in res.output and res.output.count("\n") == 1, res.output
        assert not (tmp_path / "bad.nc").exists()
