"""Thinned steps are the dense step's Markov chain: without switches the lazy field is the
dense field up to round-off; with them, activation times, and the steady state, follow the law
of dense stepping; and a trajectory does not depend on how the run is cut into calls."""

import numpy as np
import pytest
from scipy import stats

import epmflow
from epmflow.analysis.flowcurve import batch_sem
from epmflow.simulation import Simulation

DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "event_driven": False}
THINNED = {"thinned_max_plastic": 10**6}


def shear(rate, n=16, protocol="shear_rate", **run):
    r = {"progress": False}
    r.update(run)
    return epmflow.default_config().replace(
        lattice={"lx": n, "ly": n}, run=r, convection={"enabled": False},
        loading={"protocol": protocol, "shear_rate": rate, "shear_stress": 0.3})


def fork(sim, **run):
    """A copy of ``sim`` (state, generator, pool) with other ``[run]`` options."""
    return Simulation(sim.config.replace(run=run), snapshot=sim.snapshot())


def flowing(rate=1e-2, n=16, steps=3000, seed=0):
    sim = Simulation(shear(rate, n, seed=seed, **DENSE))
    sim.advance(steps)
    return sim


@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_lazy_field_equals_dense_field_without_switches(protocol):
    """Clocks that never run out: the plastic blocks' explicit steps and the elastic blocks'
    field evaluated at the ends of segments (several, as budgets run out) are the dense
    stresses up to round-off, and the lattice means accumulate alike."""
    base = flowing()
    if protocol != "shear_rate":
        base = Simulation(base.config.replace(loading={"protocol": protocol}),
                          state=base.state.copy())
    assert 3 <= base.n_plastic <= 40
    base.state.clock[...] = 1e300
    dense, thin = fork(base, **DENSE), fork(base, **THINNED)
    for sim in (dense, thin):
        sim.advance(450)
    assert thin.path_steps["thinned"] == 450 and dense.path_steps["dense"] == 450
    assert thin.stepper("thinned").counters()["segments"] >= 3  # renewed on the way
    np.testing.assert_array_equal(thin.state.plastic, dense.state.plastic)
    np.testing.assert_allclose(thin.state.stress, dense.state.stress, rtol=0, atol=1e-12)
    np.testing.assert_allclose(thin.totals, dense.totals, rtol=1e-12, atol=1e-12)
    assert thin.state.strain == pytest.approx(dense.state.strain, rel=1e-12, abs=1e-15)


def quiet(rate, seed, n=16, sigma=0.16, **run):
    """An all-elastic lattice with a fixed stress field (the same in every replica) and the
    seed's clocks."""
    if rate == 0:
        cfg = shear(1.0, n, protocol="shear_stress", seed=seed, **run).replace(
            loading={"shear_stress": sigma})
    else:
        cfg = shear(rate, n, seed=seed, **run)
    sim = Simulation(cfg)
    g = np.random.default_rng(1234)
    sim.state.stress[0] = 0.05 * g.standard_normal((n, n))
    sim.state.stress[1] = sigma + 0.08 * g.standard_normal((n, n))
    return sim


def first_activation(sim):
    start = sim.state.step
    while sim.n_plastic == 0:
        sim.advance(1)
    return sim.state.step - start, int(np.flatnonzero(sim.state.plastic.ravel())[0])


def test_constant_rates_activate_on_the_dense_step():
    """Creep, no plastic block: the bound is the rate itself, so the first firing is accepted
    and lands on the step where dense stepping activates the same block, with the same
    clocks (up to round-off in the clocks' run-down)."""
    same = 0
    for seed in range(30):
        kd, bd = first_activation(quiet(0.0, seed, **DENSE))
        kt, bt = first_activation(quiet(0.0, seed, **THINNED))
        same += (kd == kt) and (bd == bt)
    assert same >= 28


@pytest.mark.parametrize("rate", [1e-3, 3e-2])
def test_activation_times_follow_the_dense_law(rate):
    """Distribution test under shear (the rates rise during the wait, the bound is above
    them and firings are thinned): first-activation times of independent replicas by dense
    and by thinned steps are samples of one law (two-sample KS)."""
    dense = [first_activation(quiet(rate, s, **DENSE))[0] for s in range(150)]
    thin = [first_activation(quiet(rate, 10_000 + s, **THINNED))[0] for s in range(150)]
    assert stats.ks_2samp(dense, thin).pvalue > 1e-3
    assert np.mean(thin) == pytest.approx(np.mean(dense), rel=0.2)


def test_event_lifetimes_and_avalanches_follow_the_dense_law():
    """From one flowing state with a few plastic blocks, the first switch of any block (a
    recovery, or a yield loaded by the plastic ones: thinning against budgets) happens after
    the same law of waiting times, and is a yield as often."""
    base = flowing(rate=3e-3, steps=6000)
    waits = {"dense": [], "thin": []}
    kinds = {"dense": 0, "thin": 0}
    for s in range(200):
        for name, run in (("dense", DENSE), ("thin", THINNED)):
            sim = fork(base, seed=s, **run)
            sim.rng = np.random.default_rng([s, name == "thin"])
            sim.pool.rng = sim.rng
            sim.pool.cursor[0] = sim.pool.values.size  # fresh draws for this replica
            sim.pool.ensure()
            flat = sim.state.clock.reshape(-1)
            flat[:] = sim.rng.standard_exponential(flat.size)  # fresh clocks
            before = sim.state.plastic.copy()
            steps = 0
            while np.array_equal(sim.state.plastic, before):
                sim.advance(1)
                steps += 1
            waits[name].append(steps)
            kinds[name] += int(sim.state.plastic.sum() > before.sum())
    assert stats.ks_2samp(waits["dense"], waits["thin"]).pvalue > 1e-3
    p = (kinds["dense"] + kinds["thin"]) / 400
    assert abs(kinds["dense"] - kinds["thin"]) / 200 < 4 * np.sqrt(2 * p * (1 - p) / 200) + 1e-9


def window_means(sim, windows, steps):
    out = []
    for _ in range(windows):
        s0 = sim.totals.copy()
        sim.advance(steps)
        d = sim.totals - s0
        out.append(d[1:] / d[0])
    return np.array(out)


def test_low_rate_steady_state_equals_dense():
    """A whole low-rate run, mostly thinned, against pure dense stepping: the same steady
    stress and plastic fraction within their statistical errors; no bound is ever wrong."""
    res = {}
    for name, run in (("dense", DENSE), ("mixed", {"thinned_max_plastic": 8})):
        sim = Simulation(shear(3e-3, 16, seed=5, **run))
        sim.advance(70000)
        res[name] = window_means(sim, 80, 1000)
        if name == "mixed":  # thinned, with dense stretches when more than 8 are plastic
            assert sim.path_steps["thinned"] > 0.3 * sim.state.step
            assert sim.path_steps["dense"] > 0
            assert sim.stepper("thinned").violations == 0
    for col in (1, 2):  # mean sigma_xy, plastic fraction
        (m1, e1), (m2, e2) = batch_sem(res["mixed"][:, col]), batch_sem(res["dense"][:, col])
        assert abs(m1 - m2) < 4 * np.hypot(e1, e2), (col, m1, e1, m2, e2)


def test_trajectory_does_not_depend_on_the_chunking():
    """Segments live across calls: one call of N steps, or N steps in random pieces, give
    the same trajectory bit for bit."""
    base = flowing(rate=1e-3, steps=2000)
    one, many = (fork(base, thinned_max_plastic=-1, event_driven=True, auto_after_updates=0)
                 for _ in range(2))  # (the automatic path from the first step)
    one.advance(30000)
    g = np.random.default_rng(7)
    left = 30000
    while left:
        k = int(min(left, g.integers(1, 1500)))
        many.advance(k)
        left -= k
    assert one.path_steps["thinned"] > 10000
    np.testing.assert_array_equal(many.state.stress, one.state.stress)
    np.testing.assert_array_equal(many.state.clock, one.state.clock)
    np.testing.assert_array_equal(many.state.plastic, one.state.plastic)
    np.testing.assert_array_equal(many.totals, one.totals)
    assert many.state.strain == one.state.strain
    assert many.pool.cursor[0] == one.pool.cursor[0]


@pytest.mark.parametrize("lx,ly,refine", [(16, 16, 2), (24, 12, 1)])
def test_replayed_switches_give_the_thinned_field(lx, ly, refine):
    """Independent check of the lazy field through segments that take switches on the way
    (recovered blocks folded into the start field, yielded ones added as sources): replay the
    thinned run's sequence of plastic sets with plain explicit Euler steps and FFT
    convolutions; the stresses agree to round-off (square and rectangular lattices)."""
    base = Simulation(shear(1e-2, seed=2, **DENSE).replace(
        lattice={"lx": lx, "ly": ly, "refine": refine}))
    base.advance(3000)
    thin = Simulation(base.config.replace(loading={"shear_rate": 2e-3},
                                          run={"thinned_max_plastic": 10**6}),
                      state=base.state.copy())
    stress = base.state.stress.copy()
    sets = [thin.state.plastic.copy()]
    for _ in range(4000):
        thin.advance(1)  # one step per call: the segment carries on (see the chunking test)
        sets.append(thin.state.plastic.copy())
    counts = thin.stepper("thinned").counters()
    assert thin.path_steps["thinned"] == 4000
    assert counts["incremental_switches"] >= 10 and counts["segments"] >= 3
    assert any(not np.array_equal(a, b) for a, b in zip(sets[:-1], sets[1:], strict=True))
    drive = thin.protocol.drive(0)
    ext = np.array([drive.ext_xx, drive.ext_xy])[:, None, None]
    prop = thin.propagator
    dt = thin.dt
    for plastic in sets[:-1]:
        stress = stress + dt * (ext + prop.apply(stress * plastic))
    np.testing.assert_allclose(thin.state.stress, stress, rtol=0, atol=1e-10)


def test_pair_matrices_kept_through_switches_equal_a_fresh_build():
    """The propagator and correlation between the sources are kept through a segment's
    switches (rows and columns of a retired source dropped, a joining one's filled): at every
    step of a busy run they equal the matrices built afresh from the source list, entry for
    entry (a wrong compaction or a missed row shifts responses between sources)."""
    from epmflow.steppers.thinned.segment import pair_matrices

    thin = fork(flowing(seed=3), thinned_max_plastic=10**6)
    stepper = thin.stepper("thinned")
    seg = stepper.segment
    checked = 0
    for _ in range(600):
        thin.advance(1)
        n = int(seg.count[0])
        if not seg.open[0] or n < 2:
            continue
        gpp = np.zeros_like(seg.gpp)
        mpp = np.zeros_like(seg.mpp)
        cols = stepper._cols
        pair_matrices(seg.idx, 0, n, gpp, mpp, cols.table, stepper._norms.mtab,
                      cols.periodic, cols.ly)
        assert np.array_equal(seg.gpp[:, :n, :n], gpp[:, :n, :n])
        assert np.array_equal(seg.mpp[:, :n, :n], mpp[:, :n, :n])
        checked += 1
    counts = stepper.counters()
    assert checked > 500 and counts["incremental_switches"] > 100


# Steady stresses on 32 x 32 (strain 6, transient 2) computed with exact-trajectory paths:
# 1e-4 from the dense path alone (one seed, benchmarks/bench_sparse.py, 54 s), the others from
# the 4-seed table of docs/flowcurve.md (dense and sparse steps, jumps).
EXACT_PATH_STRESS = {1e-4: (0.13394, 0.00013), 3e-4: (0.13625, 0.00005),
                     1e-3: (0.14360, 0.00007), 3e-3: (0.16926, 0.00017)}


@pytest.mark.parametrize("rate", sorted(EXACT_PATH_STRESS))
def test_flow_curve_points_at_low_rates_match_exact_path_references(rate):
    """The paper's parameters on 32 x 32, one seed, mostly thinned steps (0.5-1 s a point):
    the steady stress against the exact-trajectory references, within 4 combined SE."""
    from epmflow.analysis.flowcurve import flow_curve_configs, steady_state_stats

    cfg = epmflow.default_config().replace(
        lattice={"lx": 32, "ly": 32}, convection={"enabled": False},
        flowcurve={"strain_total": 6.0, "strain_transient": 2.0, "min_duration": 0.0})
    (one,) = flow_curve_configs(cfg, [rate], 1)
    ds = epmflow.simulate(one)
    st = steady_state_stats(ds, 2.0)
    ref, ref_sem = EXACT_PATH_STRESS[rate]
    assert abs(st["stress"] - ref) < 4 * np.hypot(st["stress_sem"], ref_sem)
    assert st["stress_sem"] < 6e-4
