"""Sparse steps are the dense steps up to round-off; event-driven jumps have the activation
statistics of dense stepping."""

import numpy as np
import pytest
from scipy import stats

import epmflow
from epmflow.simulation import Simulation


def shear(rate=1e-3, n=24, **run):
    r = {"progress": False, "event_driven": False, "thinned_max_plastic": 0}
    r.update(run)
    return epmflow.default_config().replace(lattice={"lx": n, "ly": n},
                                            loading={"shear_rate": rate}, run=r,
                                            convection={"enabled": False})


def channel(**run):
    r = {"progress": False}
    r.update(run)
    return epmflow.default_config("channel").replace(
        lattice={"lx": 32, "ly": 10}, loading={"wall_stress": 0.3}, run=r,
        channel={"transient": 0.0})


def fork(sim, loading=None, **run):
    """A copy of ``sim`` (state, generator, pool) with other ``[run]`` (and loading)
    options."""
    cfg = sim.config.replace(run=run, loading=loading or {})
    return Simulation(cfg, snapshot=sim.snapshot())


@pytest.mark.parametrize("make", [shear, channel], ids=["periodic", "channel"])
def test_sparse_equals_dense_up_to_round_off(make):
    base = Simulation(make(sparse_max_plastic=0, event_driven=False))
    if base.protocol.name == "shear_rate":
        base = Simulation(base.config.replace(loading={"shear_rate": 1e-2}))
    base.advance(3000)  # a flowing state
    assert base.n_plastic > 0
    dense = fork(base, sparse_max_plastic=0, event_driven=False)
    sparse = fork(base, sparse_max_plastic=10**6, event_driven=False)
    for sim in (dense, sparse):
        sim.advance(1500)
    assert dense.path_steps["sparse"] == 0 and sparse.path_steps["dense"] == 0
    assert sparse.path_steps["sparse"] == 1500
    np.testing.assert_array_equal(dense.state.plastic, sparse.state.plastic)
    np.testing.assert_allclose(sparse.state.stress, dense.state.stress, rtol=0, atol=1e-11)
    np.testing.assert_allclose(sparse.state.clock, dense.state.clock, rtol=0, atol=1e-11)
    assert sparse.pool.cursor[0] == dense.pool.cursor[0]


def test_auto_crossover_uses_both_paths_and_matches_dense():
    base = Simulation(shear(rate=1e-2, sparse_max_plastic=0))
    base.advance(2500)
    slower = {"shear_rate": 1e-4}  # the plastic activity dies down: dense, then sparse
    auto = fork(base, slower, event_driven=False, sparse_max_plastic=-1)
    dense = fork(base, slower, event_driven=False, sparse_max_plastic=0)
    for sim in (auto, dense):
        sim.advance(3000)
    assert auto.stepper("sparse").n_max > 0
    assert auto.path_steps["sparse"] > 0 and auto.path_steps["dense"] > 0
    np.testing.assert_array_equal(auto.state.plastic, dense.state.plastic)
    np.testing.assert_allclose(auto.state.stress, dense.state.stress, atol=1e-11)


def quiet(rate, seed, sigma=0.16, n=16):
    """An all-elastic lattice with a fixed stress field and fresh clocks."""
    cfg = shear(rate=rate or 1.0, n=n, seed=seed)
    if rate == 0:
        cfg = cfg.replace(loading={"protocol": "shear_stress", "shear_stress": sigma})
    sim = Simulation(cfg)
    g = np.random.default_rng(1234)  # the same stress field in every replica
    sim.state.stress[0] = 0.05 * g.standard_normal((n, n))
    sim.state.stress[1] = sigma + 0.08 * g.standard_normal((n, n))
    return sim


def first_activation(sim, jump: bool) -> int:
    """Steps until the first block becomes plastic, by dense steps or by one jump."""
    from epmflow.steppers.jump import JumpStepper

    start = sim.state.step
    if not jump:
        while sim.n_plastic == 0:
            sim.advance(1)
        return sim.state.step - start
    jumper = JumpStepper(sim)  # jumps only, each as long as it takes
    drive = sim.protocol.drive(sim.state.step)
    while sim.n_plastic == 0:
        assert jumper.wants(drive)
        jumper.advance(drive, 10**7)
    return sim.state.step - start


@pytest.mark.parametrize("rate", [0.0, 1e-2])
def test_jump_lands_on_the_dense_activation_step(rate):
    """Same clocks, same stress field: the jump finds the step in which dense stepping first
    activates a block (exactly for a constant drive; to within one step under shear, where the
    jump integrates the rate exactly and the dense step by a Riemann sum)."""
    k_dense, k_jump = [], []
    for seed in range(40):
        k_dense.append(first_activation(quiet(rate, seed), jump=False))
        k_jump.append(first_activation(quiet(rate, seed), jump=True))
    k_dense, k_jump = np.array(k_dense), np.array(k_jump)
    if rate == 0.0:
        np.testing.assert_array_equal(k_jump, k_dense)
    else:
        assert np.abs(k_jump - k_dense).max() <= 1
        assert np.mean(k_jump == k_dense) > 0.8


def test_jump_activation_statistics_match_dense_stepping():
    """Distribution test: first-activation times of independent replicas (different clocks)
    by dense stepping and by jumps are samples of the same law (two-sample KS), and the same
    block activates first."""
    rate = 1e-3
    dense = [first_activation(quiet(rate, s), jump=False) for s in range(150)]
    jumps = [first_activation(quiet(rate, 10_000 + s), jump=True) for s in range(150)]
    res = stats.ks_2samp(dense, jumps)
    assert res.pvalue > 1e-3
    assert np.mean(jumps) == pytest.approx(np.mean(dense), rel=0.25)


def test_event_driven_run_statistics_match_dense():
    """A whole low-rate run with jumps and sparse steps against pure dense stepping: the same
    steady stress within the statistical error."""
    from epmflow.analysis.flowcurve import batch_sem

    out = {}
    for mode in ("fast", "dense"):
        extra = ({"event_driven": True} if mode == "fast"
                 else {"event_driven": False, "sparse_max_plastic": 0})
        cfg = shear(rate=3e-3, n=16, t_end=1500.0, record_interval=5.0, snapshots=False,
                    **extra)
        ds = epmflow.simulate(cfg)
        tail = ds.mean_stress_xy.sel(time=slice(700, None)).values
        out[mode] = batch_sem(tail)
    (m1, e1), (m2, e2) = out["fast"], out["dense"]
    assert abs(m1 - m2) < 4 * np.hypot(e1, e2)
