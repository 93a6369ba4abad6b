"""Sweeps: seeds by point and number, validation before compute, Dask runs equal to runs done
one by one, a killed sweep that resumes, failures that do not stop the others, collect."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
from epmflow.cli import app
from epmflow.config import ConfigError
from epmflow.io import open_dataset, write_dataset
from epmflow.sweep import (
    collect_sweep,
    load_sweep,
    make_sweep,
    run_sweep,
    seed_mean,
    sweep_status,
)

runner = CliRunner()


def small(t_end=20.0, **run):
    return epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16},
        run={"t_end": t_end, "record_interval": 2.0, "snapshots": False, **run})


def test_seeds_depend_on_point_and_number_only():
    """Adding axis values, axes' order aside, or seeds keeps every existing run's seed and
    name; seeds differ between runs; offset mode gives run.seed + k."""
    base = small()
    a = make_sweep(base, {"loading.shear_rate": [0.01, 0.1]}, seeds=2)
    b = make_sweep(base, {"loading.shear_rate": [0.03, 0.1, 0.01]}, seeds=3)
    seeds_a = {r.name: r.seed for r in a.runs}
    seeds_b = {r.name: r.seed for r in b.runs}
    assert all(seeds_b[name] == seed for name, seed in seeds_a.items())
    assert len(set(seeds_b.values())) == len(b.runs) == 9
    assert a.runs[0].config.run.seed == a.runs[0].seed != base.run.seed
    c = make_sweep(base.replace(run={"seed": 7}), {"loading.shear_rate": [0.01, 0.1]},
                   seeds=2)
    assert all(c.runs[i].seed != a.runs[i].seed for i in range(4))  # the root matters
    d = make_sweep(base.replace(run={"seed": 7}), {"loading.shear_rate": [0.01, 0.1]},
                   seeds=2, seed_mode="offset")
    assert [r.seed for r in d.runs] == [7, 8, 7, 8]
    assert [r.name for r in a.runs] == ["shear_rate=0.01_seed0", "shear_rate=0.01_seed1",
                                        "shear_rate=0.1_seed0", "shear_rate=0.1_seed1"]


@pytest.mark.parametrize(("axes", "table", "message"), [
    ({"loading.shear": [1]}, {}, "'loading.shear': unknown field; allowed: protocol"),
    ({"load.shear_rate": [1]}, {}, "expected table.field with table one of lattice"),
    ({"loading.shear_rate": []}, {}, "needs at least one value"),
    ({"loading.shear_rate": [0.1, -1.0]}, {},
     "point loading.shear_rate = -1.0: loading.shear_rate: Input should be greater than 0"),
    ({"loading.shear_rate": [0.1, 0.1]}, {}, "axes.loading.shear_rate: repeated values"),
    ({"loading.shear_rate": [0.1], "lattice.ly": [8, 12]}, {"mode": "zip"},
     "mode zip needs axes of equal length"),
    ({"run.seed": [1, 2]}, {}, "seeds come from [sweep] seeds"),
    ({}, {"seeds": 0}, "sweep.seeds: Input should be greater than or equal to 1"),
    ({}, {"mode": "grid"}, "sweep.mode: Input should be 'product' or 'zip'"),
])
def test_bad_sweeps_are_one_line_errors(axes, table, message):
    with pytest.raises(ConfigError) as err:
        make_sweep(small(), axes, **table)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_dask_sweep_equals_the_runs_done_one_by_one(tmp_path):
    """8 runs on a LocalCluster with 2 workers: the same numbers, bit for bit, as each run's
    configuration simulated here (and the sweep's runs carry their seeds)."""
    sweep = make_sweep(small(snapshots=True), {"loading.shear_rate": [0.01, 0.1],
                                               "material.x_loc": [0.2, 0.3]},
                       tmp_path / "runs", seeds=2)
    res = run_sweep(sweep, workers=2, progress=False)
    assert sorted(res.done) == sorted(r.name for r in sweep.runs) and res.ok
    for run in sweep.runs:
        ds = open_dataset(run.output)
        one = epmflow.simulate(run.config, progress=False)
        assert ds.attrs["seed"] == run.seed
        for var in ("mean_stress_xy", "stress_xy", "plastic"):
            assert np.array_equal(ds[var].values, one[var].values), (run.name, var)
        assert not run.checkpoint.exists()  # removed once the output is written
    st = json.loads((sweep.folder / "status.json").read_text())
    assert st["counts"] == {"done": 8, "running": 0, "failed": 0, "pending": 0,
                           "damaged": 0}
    assert st["pid"] is None and {r["seed"] for r in st["runs"].values()} == \
        {r.seed for r in sweep.runs}


SPEC = """
[base]
lattice = {{ lx = 16, ly = 16 }}
run = {{ t_end = {t_end}, record_interval = 10.0, snapshots = false }}
[axes]
"loading.shear_rate" = [0.02, 0.05, 0.1]
[sweep]
seeds = 2
output = "runs"
checkpoint_interval = 125.0
checkpoint_min_seconds = 0.0
"""


@pytest.mark.parametrize("workers", [1, 2])
def test_a_killed_sweep_resumes_without_losing_or_repeating_runs(tmp_path, workers):
    """SIGTERM to a real `epmflow sweep run` part-way: exit 143, the status file lists the
    unfinished runs as pending; running it again skips the finished runs (their files are
    untouched), resumes the interrupted ones from their checkpoints (not from step 0) and
    ends with every run equal to the uninterrupted run."""
    spec = tmp_path / "sweep.toml"
    spec.write_text(SPEC.format(t_end=500.0))
    # (one run after the other: an ensemble's runs finish together, so "one finished and
    # another one checkpointed" would catch the signal between two of their outputs and the
    # status count below races with it; ensembles stopped and resumed: test_ensemble.py)
    cmd = [sys.executable, "-m", "epmflow.cli", "sweep", "run", str(spec), "--workers",
           str(workers), "--no-progress", "--no-ensemble"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    folder = tmp_path / "runs"
    deadline = time.time() + 120
    while time.time() < deadline:  # one run finished and another one checkpointed
        if list(folder.glob("*seed?.nc")) and list(folder.glob("*.ckpt.nc")):
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("the sweep made no progress: " + proc.communicate()[1].decode()[-2000:])
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err.decode()[-2000:]
    assert "sweep interrupted (SIGTERM)" in err.decode()
    sweep = load_sweep(spec)
    first = {r.name: r.output.stat().st_mtime_ns for r in sweep.runs if r.output.exists()}
    partial = [r.name for r in sweep.runs if r.checkpoint.exists()]
    assert first and partial and len(first) < len(sweep.runs)
    st = sweep_status(sweep)
    assert st["counts"]["done"] == len(first) and st["counts"]["running"] == 0
    if workers == 2:  # the workers' runs were asked to checkpoint and stop
        assert "sweep: stopping" in err.decode()
    assert st["resumable"] == len(partial)
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    status = json.loads((folder / "status.json").read_text())
    for run in sweep.runs:
        assert run.output.exists() and not run.checkpoint.exists()
        if run.name in first:
            assert run.output.stat().st_mtime_ns == first[run.name]  # not redone
        if run.name in partial:
            assert status["runs"][run.name]["resumed_from_step"] > 0  # not from scratch
            # the resumed runs against the uninterrupted run, over the whole series (past
            # the restart point too); the finished ones were not touched (above) and the
            # ones started afresh are runs as in test_dask_sweep_equals_the_runs_done_one_by_one
            ds = open_dataset(run.output)
            one = epmflow.simulate(run.config, progress=False)
            assert np.array_equal(ds.mean_stress_xy.values, one.mean_stress_xy.values), \
                run.name
    assert not list(folder.glob(".*.tmp"))


class Boom(RuntimeError):
    pass


def test_a_failing_run_is_reported_retried_and_does_not_stop_the_others(tmp_path):
    sweep = make_sweep(small(10.0), {"loading.shear_rate": [0.01, 0.1]}, tmp_path / "runs",
                       seeds=2, retries=1)
    bad = sweep.runs[1]
    calls = []

    def reduce(ds):
        calls.append(ds.attrs["seed"])
        if ds.attrs["seed"] == bad.seed:
            raise Boom("on purpose")
        return float(ds.mean_stress_xy[-1])

    res = run_sweep(sweep, workers=1, progress=False, reduce=reduce)
    assert res.failed == {bad.name: "Boom: on purpose"}
    assert sorted(res.done) == sorted(r.name for r in sweep.runs if r is not bad)
    assert calls.count(bad.seed) == 2  # one retry
    text = (sweep.folder / f"{bad.name}.error.txt").read_text()
    assert "# attempt 2" in text and f"seed = {bad.seed}" in text and "Boom: on purpose" in text
    st = sweep_status(sweep)
    assert st["counts"] == {"done": 3, "running": 0, "failed": 1, "pending": 0,
                           "damaged": 0}
    assert st["errors"][bad.name] == "Boom: on purpose"


def test_collect_has_the_axes_and_seed_as_dimensions_with_missing_runs_nan(tmp_path):
    sweep = make_sweep(small(10.0), {"loading.shear_rate": [0.01, 0.1],
                                     "lattice.ly": [8, 16]}, tmp_path / "runs", seeds=2)
    run_sweep(sweep, workers=1, progress=False)
    gone = sweep.runs[5]
    gone.output.unlink()
    ds = collect_sweep(sweep, variables=["mean_stress_xy", "plastic_fraction"])
    # simple-shear runs have a variable shear_rate: the axis keeps its full name
    assert ds.mean_stress_xy.dims == ("loading.shear_rate", "ly", "seed", "time")
    assert ds.attrs["missing_runs"] == gone.name and ds.attrs["runs_collected"] == 7
    idx = (*gone.index, gone.seed_index)
    assert np.isnan(ds.mean_stress_xy.values[idx]).all() and ds.finished.values[idx] == 0
    other = sweep.runs[4]
    ref = open_dataset(other.output)
    assert np.array_equal(ds.mean_stress_xy.values[(*other.index, other.seed_index)],
                          ref.mean_stress_xy.values)
    assert int(ds.run_seed.values[idx]) == gone.seed
    assert ds["loading.shear_rate"].attrs["units"] == "1/tau" and ds.ly.attrs["units"] == "a"
    m = seed_mean(ds)
    vals = ds.mean_stress_xy.values
    assert np.allclose(m.mean_stress_xy.values, np.nanmean(vals, axis=2))
    with warnings.catch_warnings():  # the point with one finished seed: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        sem = np.nanstd(vals, axis=2, ddof=1) / np.sqrt(np.sum(~np.isnan(vals), axis=2))
    assert np.allclose(m.mean_stress_xy_sem.values, sem, equal_nan=True)
    assert m.n_seeds.values.tolist() == [[2, 2], [1, 2]]
    write_dataset(m, tmp_path / "m.nc")  # units and long_name on every variable
    write_dataset(ds, tmp_path / "all.nc")
    z = make_sweep(small(10.0), {"loading.shear_rate": [0.01, 0.1], "lattice.ly": [8, 16]},
                   tmp_path / "zip", mode="zip")
    assert [r.name for r in z.runs] == ["shear_rate=0.01_seed0", "shear_rate=0.1_seed0"]
    run_sweep(z, workers=1, progress=False)
    dz = collect_sweep(z, variables=["mean_stress_xy"])
    assert dz.mean_stress_xy.dims == ("point", "seed", "time")
    assert dz.ly.values.tolist() == [8, 16] and dz.attrs["missing_runs"] == "none"
    assert np.array_equal(dz.mean_stress_xy.values[1, 0],
                          open_dataset(z.runs[1].output).mean_stress_xy.values)


def test_a_finished_run_with_another_configuration_is_refused(tmp_path):
    sweep = make_sweep(small(10.0), {"loading.shear_rate": [0.01]}, tmp_path / "runs")
    run_sweep(sweep, workers=1, progress=False)
    changed = make_sweep(small(12.0), {"loading.shear_rate": [0.01]}, tmp_path / "runs")
    with pytest.raises(ConfigError, match="exists with a different configuration"):
        run_sweep(changed, workers=1, progress=False)
    res = run_sweep(changed, workers=1, progress=False, overwrite=True)
    assert res.done == [changed.runs[0].name]
    assert open_dataset(changed.runs[0].output).attrs["time_final"] == pytest.approx(12.0)


def test_sweep_command_line_run_status_collect(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.format(t_end=20.0).replace('output = "runs"\n', ""))
    res = runner.invoke(app, ["sweep", "run", str(spec), "--workers", "1", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "6 run(s) done (0 resumed from a checkpoint), 0 already finished" in res.output
    assert (tmp_path / "s" / "shear_rate=0.05_seed1.nc").exists()  # folder named after it
    res = runner.invoke(app, ["sweep", "status", str(spec)])
    assert "6 runs: 6 done, 0 running, 0 failed, 0 pending" in res.output
    res = runner.invoke(app, ["sweep", "run", str(spec), "--workers", "1", "--no-progress"])
    assert "0 run(s) done" in res.output and "6 already finished" in res.output
    out = tmp_path / "all.nc"
    res = runner.invoke(app, ["sweep", "collect", str(spec), "-o", str(out), "--mean"])
    assert res.exit_code == 0, res.output
    ds = open_dataset(out)
    assert ds.mean_stress_xy.dims[:2] == ("loading.shear_rate", "seed")
    assert "mean_stress_xy_sem" in open_dataset(tmp_path / "all-mean.nc")
    bad = tmp_path / "bad.toml"
    bad.write_text('[axes]\n"loading.shear_rate" = [0.1, 0]\n[sweep]\noutput = "b"\n')
    res = runner.invoke(app, ["sweep", "run", str(bad)])
    assert res.exit_code == 2 and "point loading.shear_rate = 0: loading.shear_rate" in res.output
    assert not (tmp_path / "b").exists()  # nothing written
    for text, message in (('[sweep]\nworkers = 2\n', "sweep.workers: unknown key"),
                          ('base = "none.toml"\n', "none.toml: cannot read"),
                          ('[base]\nlattice = { lx = 1 }\n', "base.lattice.lx")):
        bad.write_text(text)
        res = runner.invoke(app, ["sweep", "status", str(bad)])
        assert res.exit_code == 2 and message in res.output, res.output


def test_flow_curve_with_a_runs_folder_reuses_its_runs(tmp_path):
    cfg = small().replace(flowcurve={"strain_total": 0.5, "strain_transient": 0.1,
                                     "min_duration": 10.0})
    from epmflow.analysis.flowcurve import run_flow_curve

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = run_flow_curve(cfg, rates=[0.05, 0.1], seeds=2, progress=False,
                           folder=tmp_path / "fc")
    files = sorted(p.name for p in (tmp_path / "fc").glob("*.nc"))
    assert files == ["shear_rate=0.05_seed0.nc", "shear_rate=0.05_seed1.nc",
                     "shear_rate=0.1_seed0.nc", "shear_rate=0.1_seed1.nc"]
    mtimes = [p.stat().st_mtime_ns for p in sorted(Path(tmp_path / "fc").glob("*.nc"))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = run_flow_curve(cfg, rates=[0.05, 0.1], seeds=2, progress=False,
                           folder=tmp_path / "fc")
    assert mtimes == [p.stat().st_mtime_ns for p in sorted(Path(tmp_path / "fc").glob("*.nc"))]
    assert np.array_equal(a.stress_per_seed.values, b.stress_per_seed.values)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = run_flow_curve(cfg, rates=[0.05, 0.1], seeds=2, progress=False)
    assert np.array_equal(a.stress_per_seed.values, c.stress_per_seed.values)
    assert a.seed.values.tolist() == [0, 1]


def test_kept_checkpoints_hold_the_final_state_and_resume_extends_the_run(tmp_path):
    sweep = make_sweep(small(10.0), {"loading.shear_rate": [0.1]}, tmp_path / "runs",
                       keep_checkpoints=True)
    run_sweep(sweep, workers=1, progress=False)
    run = sweep.runs[0]
    assert run.checkpoint.exists()
    longer = epmflow.resume(run.checkpoint, t_end=20.0, progress=False,
                            new_checkpoint=tmp_path / "c2.nc")
    ref = epmflow.simulate(run.config.replace(run={"t_end": 20.0}), progress=False)
    assert np.array_equal(longer.mean_stress_xy.values, ref.mean_stress_xy.values)


def test_a_worker_that_dies_costs_its_run_at_most_a_checkpoint_interval(tmp_path):
    """SIGKILL to the worker process of a running run: Dask reruns the task on a new
    worker, which resumes from the run's last checkpoint; the result is the uninterrupted
    run's."""
    import threading

    from epmflow.sweep import local_client

    sweep = make_sweep(small(1000.0, record_interval=10.0), {"loading.shear_rate": [0.02]},
                       tmp_path / "runs", checkpoint_interval=100.0, checkpoint_min_seconds=0)
    run = sweep.runs[0]
    with local_client(2) as client:
        box = {}
        thread = threading.Thread(target=lambda: box.update(
            res=run_sweep(sweep, client=client, progress=False)))
        thread.start()
        deadline = time.time() + 120
        while not run.checkpoint.exists() and time.time() < deadline:
            time.sleep(0.02)
        assert run.checkpoint.exists()
        pids = client.run(os.getpid)
        busy = [w for w, tasks in client.processing().items() if tasks]
        os.kill(pids[busy[0]], signal.SIGKILL)
        thread.join(timeout=300)
    res = box["res"]
    assert res.done == [run.name] and res.resumed[run.name] > 0
    ds = open_dataset(run.output)
    one = epmflow.simulate(run.config, progress=False)
    assert np.array_equal(ds.mean_stress_xy.values, one.mean_stress_xy.values)


def test_sigterm_stops_a_sweep_even_where_sigint_is_ignored():
    """A sweep started with `&` or nohup inherits SIGINT ignored; the batch system's SIGTERM
    must still stop it (it acts as Ctrl-C: before, it re-raised a SIGINT that was ignored,
    and the sweep ran on to the end)."""
    from epmflow.sweep.engine import _sigterm_as_sigint

    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    seen = []
    try:
        with pytest.raises(KeyboardInterrupt), _sigterm_as_sigint(seen):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # (the handler runs at the next bytecode)
    finally:
        signal.signal(signal.SIGINT, before)
    assert seen == [signal.SIGTERM]
