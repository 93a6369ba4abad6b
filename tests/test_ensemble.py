"""Ensemble stepping (issue 25, item 1): replicas advanced together equal their single runs.

Bit for bit (the whole state: stresses, states, clocks, step, strain, plastic count, running
sums, yield angles, the pool and the generator): with dense steps only, through the batched
FFT and through the per-replica fallback, and with the default paths (thinned segments and
sparse steps taken by each replica on its own). Then the callers: a replica's snapshot
resumed alone, per-run checkpoints, :func:`simulate_ensemble` against :func:`simulate`,
the flow curve and ``epmflow flowcurve --seeds N`` with and without ``--no-ensemble``.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
import epmflow.ensemble as ensemble_module
from conftest import assert_states_equal, whole_state
from epmflow.analysis.flowcurve import run_flow_curve
from epmflow.cli import app
from epmflow.ensemble import ensemble_refusal, simulate_ensemble
from epmflow.io import open_dataset
from epmflow.propagators.fft import available_backends
from epmflow.simulation import Simulation
from epmflow.steppers.ensemble import MIN_LANE_REPLICAS, Ensemble, EnsembleLanes, lane_count

DENSE = {"sparse_max_plastic": 0, "thinned_max_plastic": 0, "progress": False}


def shear(n=16, rate=0.1, **run):
    r = dict(DENSE)
    r.update(run)
    return epmflow.default_config().replace(lattice={"lx": n, "ly": n},
                                            loading={"protocol": "shear_rate",
                                                     "shear_rate": rate}, run=r)


def seeds(cfg, k):
    return [cfg.replace(run={"seed": cfg.run.seed + i}) for i in range(k)]


def assert_bitwise(singles, replicas):
    for a, b in zip(singles, replicas, strict=True):
        sa, sb = whole_state(a), whole_state(b)
        assert_states_equal(sa, sb, rtol=0.0, atol=0.0, what=f"seed {a.config.run.seed}")


@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("batched", [True, False], ids=["batched", "each"])
def test_replicas_equal_their_single_dense_runs_bit_for_bit(backend, batched):
    configs = seeds(shear(fft_backend=backend), 4)
    singles = [Simulation(c) for c in configs]
    for sim in singles:
        sim.advance(1500)
    replicas = [Simulation(c) for c in configs]
    ens = Ensemble(replicas)
    if not batched:
        ens.batched = False  # each replica through its own plan
    assert ens.advance(700) == 700 and ens.advance(800) == 800
    assert all(sim.n_plastic > 0 for sim in replicas)  # (a flowing state: FFTs taken)
    assert_bitwise(singles, replicas)
    assert replicas[0].path_steps["ensemble"] == 1500


def test_replicas_may_differ_by_material_scalars():
    base = shear()
    configs = [base.replace(run={"seed": 1}),
               base.replace(run={"seed": 2}, material={"sigma_y": 0.9, "x_loc": 0.05}),
               base.replace(run={"seed": 3}, material={"mu": 1.5, "tau": 0.8})]
    assert ensemble_refusal(configs) is None
    singles = [Simulation(c) for c in configs]
    for sim in singles:
        sim.advance(1200)
    replicas = [Simulation(c) for c in configs]
    Ensemble(replicas).advance(1200)
    assert_bitwise(singles, replicas)
    assert singles[0].state.strain == replicas[0].state.strain  # (same rate, all three)


def test_a_replica_snapshot_resumes_alone_exactly():
    configs = seeds(shear(), 3)
    replicas = [Simulation(c) for c in configs]
    Ensemble(replicas).advance(900)
    alone = Simulation(configs[1], snapshot=replicas[1].snapshot())
    alone.advance(600)
    single = Simulation(configs[1])
    single.advance(1500)
    assert_bitwise([single], [alone])


def test_what_an_ensemble_refuses():
    base = shear()
    assert "two or more" in ensemble_refusal([base])
    assert "differs" in ensemble_refusal([base, base.replace(lattice={"lx": 12})])
    assert "differs" in ensemble_refusal([base, base.replace(run={"dt": 0.02})])
    conv = base.replace(convection={"enabled": True})
    assert "without step hooks" in ensemble_refusal(seeds(conv, 2))
    rows = base.replace(material={"rows": {"sigma_y": [1.0] * 8 + [1.2] * 8}})
    assert "uniform material" in ensemble_refusal(seeds(rows, 2))
    chan = epmflow.default_config("channel").replace(lattice={"lx": 16, "ly": 8})
    assert ensemble_refusal(seeds(chan, 2)) is not None
    with pytest.raises(ValueError, match="ensemble: needs two or more"):
        Ensemble([Simulation(base)])
    started = Simulation(base)
    started.advance(3)
    with pytest.raises(ValueError, match="differs from replica 0"):
        Ensemble([started, Simulation(base.replace(run={"seed": 9}))])


def _same_run(a, b):
    assert list(a.data_vars) == list(b.data_vars)
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    np.testing.assert_array_equal(a.time.values, b.time.values)
    differ = {k for k in a.attrs if a.attrs[k] != b.attrs.get(k)}
    assert differ <= {"stepping_paths", "steppers", "wall_seconds", "created"}, differ


def test_simulate_ensemble_gives_each_run_its_dataset():
    configs = seeds(shear(n=12, t_end=40.0, record_interval=2.0), 3)
    together = simulate_ensemble(configs)
    for cfg, ds in zip(configs, together, strict=True):
        _same_run(ds, epmflow.simulate(cfg, progress=False))
        assert ds.attrs["stepping_paths"].endswith("ensemble 4000")
    for ds, other in zip(together, simulate_ensemble(configs, threads=2), strict=True):
        _same_run(ds, other)  # (on two threads: the same Datasets)


FC = {"strain_total": 2.0, "strain_transient": 0.5, "min_duration": 10.0}


def test_flow_curve_is_the_same_with_and_without_the_ensemble(monkeypatch):
    calls = []
    real = ensemble_module.simulate_ensemble
    monkeypatch.setattr(ensemble_module, "simulate_ensemble",
                        lambda configs, **kw: calls.append(len(configs)) or real(configs, **kw))
    cfg = shear(n=12).replace(flowcurve=FC)
    a = run_flow_curve(cfg, [0.1, 0.3], 3, progress=False)
    assert calls == [3, 3]  # one ensemble per rate
    b = run_flow_curve(cfg, [0.1, 0.3], 3, progress=False, ensemble=False)
    assert calls == [3, 3]
    for name in a.data_vars:
        if name != "wall_seconds":
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert a.attrs == b.attrs


def test_flow_curve_falls_back_to_single_runs_where_the_ensemble_refuses(monkeypatch):
    calls = []
    monkeypatch.setattr(ensemble_module, "simulate_ensemble", lambda c, **kw: calls.append(c))
    cfg = shear(n=12).replace(flowcurve=FC, convection={"enabled": True})
    ds = run_flow_curve(cfg, [0.3], 2, progress=False)
    assert calls == [] and np.isfinite(ds.stress.values).all()


def test_cli_flowcurve_seeds_with_and_without_the_ensemble(tmp_path):
    runner = CliRunner()
    args = ["--rates", "0.05,0.3", "--seeds", "3", "--no-progress", "--set", "lattice.lx=12",
            "--set", "lattice.ly=12", "--set", "flowcurve.strain_total=2", "--set",
            "flowcurve.strain_transient=0.5", "--set", "flowcurve.min_duration=10"]
    out = {}
    for flag in ("--ensemble", "--no-ensemble"):
        path = tmp_path / f"fc{flag}.nc"
        res = runner.invoke(app, ["flowcurve", "-o", str(path), flag, *args])
        assert res.exit_code == 0, res.output
        out[flag] = open_dataset(path)
    a, b = out["--ensemble"], out["--no-ensemble"]
    for name in a.data_vars:
        if name != "wall_seconds":
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert a.sizes["seed"] == 3


@pytest.mark.parametrize(("n", "rate", "chunks", "after"), [
    (16, 0.1, (1000, 1, 2999), 0), (16, 0.03, (4000,), 0),
    (12, 0.3, (1,) * 300 + (7,) * 100, 0), (16, 0.03, (1000, 1, 2999), 500_000)])
def test_replicas_take_their_single_runs_paths_bit_for_bit(n, rate, chunks, after):
    """The default paths (thinned segments and sparse steps while few blocks are plastic,
    dense steps otherwise): a replica leaves the batch where another of its steppers wants
    its state and takes those steps on its own, so that it still equals its single run
    (in calls of any length: 12 x 12 in calls of 1 and 7 steps, where replicas that reach
    the end of a call on their own wait while the others take batched steps). With
    ``run.auto_after_updates`` (the last case: from step 1954 on), the replicas leave the
    batch for the automatic paths at the step their single runs do."""
    configs = seeds(shear(n=n, rate=rate, sparse_max_plastic=-1, thinned_max_plastic=-1,
                          auto_after_updates=after), 4)
    singles = [Simulation(c) for c in configs]
    for sim in singles:
        sim.advance(sum(chunks) // 2)
        sim.advance(sum(chunks) - sum(chunks) // 2)
    replicas = [Simulation(c) for c in configs]
    ens = Ensemble(replicas)
    for k in chunks:
        ens.advance(k)
    assert_bitwise(singles, replicas)
    for rep, single in zip(replicas, singles, strict=True):  # the same paths, step by step
        p, q = rep.path_steps, single.path_steps
        assert p["ensemble"] == q["dense"] > 0 and p["dense"] == 0
        assert {k: v for k, v in p.items() if k not in ("ensemble", "dense")} == \
            {k: v for k, v in q.items() if k != "dense"}
        assert p["thinned"] > 0


@pytest.mark.parametrize(("threads", "lanes"), [(2, 2), (3, 2)])
def test_lanes_on_threads_keep_every_replica_its_single_run_bit_for_bit(threads, lanes):
    """Replicas split over threads (five: lanes of 2 and 3; a lane takes two at least), with the
    default paths (thinned and sparse steps on a replica's own, dense steps in its lane's
    batch), in calls of several lengths: every replica is its single run, bit for bit (a
    replica that a lane dropped, stepped twice or gave another's state fails here)."""
    import threading

    configs = seeds(shear(n=16, rate=0.03, sparse_max_plastic=-1, thinned_max_plastic=-1), 5)
    singles = [Simulation(c) for c in configs]
    for sim in singles:
        sim.advance(2100)
    replicas = [Simulation(c) for c in configs]
    with EnsembleLanes(replicas, threads=threads) as ens:
        assert len(ens.lanes) == lanes and ens.sims == replicas
        assert sorted(id(s) for lane in ens.lanes for s in lane.sims) == \
            sorted(id(s) for s in replicas)
        seen = {}  # lane -> the threads that stepped it
        for i, lane in enumerate(ens.lanes):
            def advance(n, lane_advance=lane.advance, i=i):
                seen.setdefault(i, set()).add(threading.get_ident())
                return lane_advance(n)
            lane.advance = advance
        for k in (1000, 1, 1099):
            assert ens.advance(k) == k
        assert ens.step == 2100 == replicas[-1].state.step
    # (each lane on one thread of its own, the first on this one: not one after the other)
    assert seen[0] == {threading.get_ident()}
    assert len(set.union(*seen.values())) == lanes and all(len(t) == 1 for t in seen.values())
    assert_bitwise(singles, replicas)
    for rep, single in zip(replicas, singles, strict=True):
        assert rep.path_steps["ensemble"] == single.path_steps["dense"] > 0
        assert rep.path_steps["thinned"] == single.path_steps["thinned"] > 0


def test_lane_count_is_the_thread_budget_with_enough_replicas_per_lane(monkeypatch):
    import epmflow.steppers.ensemble as ens_module

    monkeypatch.setattr(ens_module, "available_cores", lambda: 4)
    many = [Simulation(c) for c in seeds(shear(n=8), 4 * MIN_LANE_REPLICAS)]
    assert lane_count(many) == 4  # (the cores, where run.fft_threads is 0)
    assert lane_count(many[: 2 * MIN_LANE_REPLICAS + 1]) == 2
    assert lane_count(many[: MIN_LANE_REPLICAS + 1]) == 1
    one = [Simulation(c) for c in seeds(shear(n=8, fft_threads=1), 4 * MIN_LANE_REPLICAS)]
    assert lane_count(one) == 1  # (a budget of one thread: a sweep worker's)
    assert len(EnsembleLanes(one).lanes) == 1


def _add_tracker(monkeypatch, tracker_class):
    """Every replica of the ensembles built from now on gets a ``tracker_class()`` too."""
    real = ensemble_module.build_trackers
    monkeypatch.setattr(ensemble_module, "build_trackers",
                        lambda sim, progress: real(sim, progress) + [tracker_class()])


@pytest.mark.parametrize("threads", [1, 2])
def test_each_run_keeps_its_checkpoint_and_resumes_alone(tmp_path, monkeypatch, threads):
    """Stopped (as by Ctrl-C, after its first chunk of steps), every run of an ensemble
    leaves its own checkpoint; each resumed on its own finishes as its single run (dense
    steps: bit for bit). On two threads too (lanes of 2: every lane ends its steps before
    the checkpoints are written)."""
    from epmflow.simulation import clear_stop, request_stop
    from epmflow.trackers import Tracker

    class StopSoon(Tracker):
        every_chunk = True

        def handle(self, sim):
            request_stop()

    _add_tracker(monkeypatch, StopSoon)
    configs = seeds(shear(n=12, t_end=30.0, record_interval=1.0), 4)
    checkpoints = [tmp_path / f"r{i}.ckpt.nc" for i in range(4)]
    try:
        stopped = simulate_ensemble(configs, checkpoints=checkpoints, threads=threads)
    finally:
        clear_stop()
    assert {ds.attrs["stop_reason"] for ds in stopped} == {"interrupted"}
    assert all(0 < ds.attrs["steps_total"] < 3000 for ds in stopped)
    monkeypatch.undo()
    for cfg, ck in zip(configs, checkpoints, strict=True):
        resumed = epmflow.resume(ck, progress=False)
        single = epmflow.simulate(cfg, progress=False)
        assert resumed.attrs["stop_reason"] == "t_end"
        for name in single.data_vars:
            np.testing.assert_array_equal(resumed[name].values, single[name].values,
                                          err_msg=name)


def test_a_real_sigterm_while_the_lanes_step_stops_every_run_at_one_step(tmp_path,
                                                                          monkeypatch):
    """SIGTERM (the batch system's) delivered while two lanes are stepping (0.3 s after the
    first chunk, in a run far too long to end first): the main thread waits for both lanes
    to end their steps, every run stops interrupted at the same step and leaves a checkpoint
    that resumes alone into its single run, bit for bit."""
    import os
    import signal
    import threading

    from epmflow.trackers import Tracker

    timers = []

    class SignalSoon(Tracker):
        every_chunk = True

        def handle(self, sim):
            if not timers:
                timers.append(threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM)))
                timers[0].start()

    _add_tracker(monkeypatch, SignalSoon)
    configs = seeds(shear(n=12, t_end=1e6, record_interval=5.0), 4)
    checkpoints = [tmp_path / f"s{i}.ckpt.nc" for i in range(4)]
    try:
        stopped = simulate_ensemble(configs, checkpoints=checkpoints, threads=2)
    finally:
        for timer in timers:
            timer.cancel()
    monkeypatch.undo()
    assert {ds.attrs["stop_reason"] for ds in stopped} == {"interrupted"}
    assert {ds.attrs["stop_signal"] for ds in stopped} == {"SIGTERM"}
    steps = {ds.attrs["steps_total"] for ds in stopped}
    assert len(steps) == 1
    t_end = steps.pop() * configs[3].run.dt + 5.0
    for r in (0, 3):  # (a replica of the main thread's lane and one of the other's)
        resumed = epmflow.resume(checkpoints[r], t_end=t_end, progress=False)
        single = epmflow.simulate(configs[r].replace(run={"t_end": t_end}), progress=False)
        assert resumed.attrs["stop_reason"] == "t_end"
        for name in single.data_vars:
            np.testing.assert_array_equal(resumed[name].values, single[name].values,
                                          err_msg=f"{name}, replica {r}")


def test_a_failed_ensemble_retries_its_runs_alone(monkeypatch, capsys):
    calls = []

    def broken(configs, **kw):
        calls.append(len(configs))
        raise RuntimeError("replica trouble")

    monkeypatch.setattr(ensemble_module, "simulate_ensemble", broken)
    cfg = shear(n=12).replace(flowcurve=FC)
    a = run_flow_curve(cfg, [0.3], 3, progress=False)
    assert calls == [3]  # then each run alone, as with --no-ensemble
    b = run_flow_curve(cfg, [0.3], 3, progress=False, ensemble=False)
    np.testing.assert_array_equal(a.stress_per_seed.values, b.stress_per_seed.values)
    assert "replica trouble" in capsys.readouterr().err


def test_calibration_design_is_the_same_with_and_without_the_ensemble(monkeypatch):
    from epmflow.analysis.calibration import simulate_design

    calls = []
    real = ensemble_module.simulate_ensemble
    monkeypatch.setattr(ensemble_module, "simulate_ensemble",
                        lambda configs, **kw: calls.append(len(configs)) or real(configs, **kw))
    base = epmflow.default_config().replace(lattice={"lx": 12, "ly": 12}, flowcurve=FC,
                                            run={"progress": False})
    design = np.array([[0.17, 0.249, 1.66], [0.3, 0.2, 1.2], [0.1, 0.3, 2.0]])
    a = simulate_design(base, design, [0.1, 0.3], seeds=2)
    assert calls == [6, 6]  # every design point and seed of a rate together
    b = simulate_design(base, design, [0.1, 0.3], seeds=2, ensemble=False)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_sweep_folder_run_as_ensembles_keeps_its_files(tmp_path):
    from epmflow.sweep import make_sweep, run_sweep

    cfg = shear(n=12, t_end=20.0, record_interval=1.0, sparse_max_plastic=-1,
                thinned_max_plastic=-1)
    axes = {"material.sigma_uy": [0.17, 0.3]}
    together = make_sweep(cfg, axes, tmp_path / "a", seeds=2)
    apart = make_sweep(cfg, axes, tmp_path / "b", seeds=2)
    res = run_sweep(together, workers=1, progress=False, ensemble=True)
    assert len(res.done) == 4 and not res.failed
    run_sweep(apart, workers=1, progress=False, ensemble=False)
    for ra, rb in zip(together.runs, apart.runs, strict=True):
        da, db = open_dataset(ra.output), open_dataset(rb.output)
        assert "ensemble" in da.attrs["stepping_paths"]
        for name in db.data_vars:
            np.testing.assert_array_equal(da[name].values, db[name].values, err_msg=name)
        assert not ra.checkpoint.exists()  # (removed when the run is done, as alone)
    again = run_sweep(together, workers=1, progress=False, ensemble=True)
    assert len(again.skipped) == 4
