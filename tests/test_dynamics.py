"""Rates, the exponential-clock switching, and the macroscopic balance of the Euler step."""

import numpy as np
import pytest
from scipy import stats

import epmflow
from epmflow.drive import Drive
from epmflow.dynamics import (
    ExponentialPool,
    Lattice,
    Params,
    Work,
    euler_update,
    recovery_rate,
    switch_probability,
    vexp,
    yield_rate,
)
from epmflow.ledger import blank_ledger
from epmflow.material import Material
from epmflow.simulation import Simulation

PAPER = Material()


def small(**tables):
    base = {"lattice": {"lx": 24, "ly": 20, "refine": 2},
            "run": {"t_end": 50.0, "record_interval": 1.0, "snapshots": False,
                    "progress": False}}
    for k, v in tables.items():
        base.setdefault(k, {}).update(v)
    return epmflow.default_config().replace(**base)


def test_paper_rates():
    assert PAPER.sigma_uy == 0.17 and PAPER.x_loc == 0.249 and PAPER.x_res == 1.66
    s = np.array([0.1, 0.17, 0.5, 1.0, 1.5])
    l_rate = yield_rate(s, PAPER)
    assert l_rate[0] == 0.0 and l_rate[1] == 0.0  # Theta(|sigma| - sigma_uy), strict
    np.testing.assert_allclose(l_rate[2:], np.exp((s[2:] - 1.0) / 0.249))
    assert l_rate[3] == pytest.approx(1.0)  # at the yield stress the rate is 1/tau
    np.testing.assert_allclose(recovery_rate(s, PAPER), np.exp((0.17 - s) / 1.66))
    assert recovery_rate(0.17, PAPER) == pytest.approx(1.0)
    np.testing.assert_allclose(switch_probability(2.0, 0.01), 1 - np.exp(-0.02))


def test_vexp_within_one_ulp():
    import numba

    @numba.njit
    def apply(x, out):
        for i in range(x.size):
            out[i] = vexp(x[i])

    x = np.concatenate([np.linspace(-700, 700, 200001), np.random.default_rng(0).uniform(-5, 5,
                                                                                        10000)])
    out = np.empty_like(x)
    apply(x, out)
    ref = np.exp(x)
    assert np.max(np.abs(out - ref) / np.spacing(ref)) <= 1.0


def test_vexp_is_bitwise_the_form_with_integer_conversions():
    """The exponent read from the bits of ``n + 1.5 * 2^52`` (no float <-> int64 conversion,
    which AVX2 lacks for vectors) gives the bits of the earlier form, ``np.int64(n)`` of an
    ``n = math.floor(...)``, in the fast-math loop of the clock pass (vectorised) and over
    the whole clamped range."""
    import math

    import numba

    from epmflow.dynamics import _LN2_HI, _LN2_LO, _LOG2E, FAST_MATH, _int64_bits_as_float64

    @numba.njit(inline="always", fastmath={"contract"})
    def vexp_conversions(x):  # the form of epmflow 0.1's first releases
        x = min(max(x, -708.0), 709.0)
        n = math.floor(x * _LOG2E + 0.5)
        r = x - n * _LN2_HI - n * _LN2_LO
        p = 1.0 / 6227020800.0
        for c in (1.0 / 479001600.0, 1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0,
                  1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0,
                  1.0 / 6.0, 0.5, 1.0, 1.0):
            p = p * r + c
        return p * _int64_bits_as_float64((np.int64(n) + 1023) << 52)

    @numba.njit(fastmath=FAST_MATH)
    def both(x, a, b):
        for i in range(x.size):
            a[i] = vexp(x[i])
        for i in range(x.size):
            b[i] = vexp_conversions(x[i])

    rng = np.random.default_rng(3)
    x = np.concatenate([np.linspace(-760, 760, 400001), rng.uniform(-40, 10, 200000),
                        [-1e300, -708.0, -707.9, 709.0, 709.5, 1e300, 0.0, -0.0]])
    a, b = np.empty_like(x), np.empty_like(x)
    both(x, a, b)
    np.testing.assert_array_equal(a, b)


def test_clock_switching_is_the_bernoulli_chain():
    """A block held at constant stress switches after K steps with P(K > k) = (1 - p)^k,
    p = 1 - exp(-l dt): the exponential clock is the per-step Bernoulli chain."""
    ly, lx = 100, 100
    n = ly * lx
    sigma = 0.8
    dt = 0.01
    rate = float(yield_rate(sigma, PAPER))
    p = float(switch_probability(rate, dt))
    rng = np.random.default_rng(7)
    sxx = np.zeros(n)
    sxy = np.full(n, sigma)
    plastic = np.zeros(n, np.uint8)
    inert = np.zeros(n, np.uint8)
    clock = rng.standard_exponential(n)
    rows = np.zeros(ly, np.int64)
    pool = ExponentialPool(rng, n)
    params = Params(dt, 1.0, 1.0, PAPER.sigma_y, PAPER.sigma_uy, PAPER.x_loc, PAPER.x_res)
    no_drive = Drive.rest()
    first = np.zeros(n, dtype=int)
    for step in range(1, 3000):
        wxx = np.zeros(n)
        wxy = np.zeros(n)
        sxy[:] = sigma  # no elastic coupling, constant stress
        pool.ensure()
        euler_update(Lattice(sxx, sxy, plastic, inert, clock),
                     Work(wxx, wxy, rows, *np.zeros((4, ly))), params, no_drive, pool.draws,
                     blank_ledger(ly))
        new = (plastic == 1) & (first == 0)
        first[new] = step
        plastic[:] = 0  # keep every block elastic: we only time the first switch
        if (first > 0).all():
            break
    assert (first > 0).all()
    k = np.arange(1, 1500)
    expected = (1 - p) ** (k - 1) * p
    counts = np.bincount(first, minlength=k.size + 1)[1:k.size + 1]
    # chi-square over bins of equal expected mass
    edges = np.searchsorted(np.cumsum(expected) / expected.sum(), np.linspace(0, 1, 21)[1:-1])
    obs = np.add.reduceat(counts, np.r_[0, edges])
    exp_ = np.add.reduceat(expected, np.r_[0, edges]) * n
    exp_ *= obs.sum() / exp_.sum()
    chi2 = ((obs - exp_) ** 2 / exp_).sum()
    assert stats.chi2.sf(chi2, obs.size - 1) > 1e-3
    assert first.mean() == pytest.approx(1 / p, rel=0.03)


def test_mean_stress_balance_each_step():
    """Strain control, G(0) = -1: per step, <sigma_xy> grows by dt (mu gamma_dot -
    <n sigma_xy>/tau) exactly, and <sigma_xx> by -dt <n sigma_xx>/tau."""
    cfg = small(loading={"shear_rate": 0.05})
    sim = Simulation(cfg)
    sim.advance(2000)
    for _ in range(20):
        st = sim.state
        n = st.plastic.astype(bool)
        before = st.stress.mean(axis=(1, 2))
        plastic_mean = (st.stress * n).mean(axis=(1, 2))
        sim.advance(1)
        after = st.stress.mean(axis=(1, 2))
        assert after[1] - before[1] == pytest.approx(0.01 * (0.05 - plastic_mean[1]), abs=1e-13)
        assert after[0] - before[0] == pytest.approx(-0.01 * plastic_mean[0], abs=1e-13)


def test_steady_state_plastic_rate_equals_imposed_rate():
    """In steady imposed-rate shear, mu gamma_dot = <n sigma_xy> / tau."""
    cfg = small(loading={"shear_rate": 0.1}, run={"t_end": 80.0, "record_interval": 0.5})
    ds = epmflow.simulate(cfg)
    tail = ds.plastic_shear_rate.sel(time=slice(20, None)).values
    from epmflow.analysis.flowcurve import batch_sem

    mean, sem = batch_sem(tail)
    assert abs(mean - 0.1) < 4 * sem + 1e-4
    assert sem < 0.01


def test_creep_keeps_mean_stress_and_measures_rate():
    cfg = small(loading={"protocol": "shear_stress", "shear_stress": 0.5},
                run={"t_end": 30.0})
    sim = Simulation(cfg)
    strain0 = sim.state.strain
    for _ in range(30):
        st = sim.state
        rate = (st.stress[1] * st.plastic).mean()
        s0 = st.strain
        sim.advance(1)
        assert st.stress[1].mean() == pytest.approx(0.5, abs=1e-12)
        assert st.strain - s0 == pytest.approx(0.01 * rate, abs=1e-15)
    sim.advance(3000)
    assert sim.state.strain > strain0
    assert sim.state.stress[1].mean() == pytest.approx(0.5, abs=1e-11)


def test_same_seed_same_result_other_seed_differs():
    a = epmflow.simulate(small())
    b = epmflow.simulate(small())
    c = epmflow.simulate(small(run={"seed": 1}))
    np.testing.assert_array_equal(a.mean_stress_xy.values, b.mean_stress_xy.values)
    assert not np.array_equal(a.mean_stress_xy.values, c.mean_stress_xy.values)


def test_pool_refills_identically_after_restore():
    rng1 = np.random.default_rng(11)
    pool1 = ExponentialPool(rng1, 50)
    pool1.ensure()
    pool1.cursor[0] += 70  # use some values
    saved_values = pool1.remaining.copy()
    saved_rng = rng1.bit_generator.state
    rng2 = np.random.default_rng()
    rng2.bit_generator.state = saved_rng
    pool2 = ExponentialPool(rng2, 50, saved_values)
    for _ in range(5):
        pool1.ensure()
        pool2.ensure()
        np.testing.assert_array_equal(pool1.remaining[:40], pool2.remaining[:40])
        pool1.cursor[0] += 40
        pool2.cursor[0] += 40


@pytest.mark.slow
@pytest.mark.parametrize("rate", [1e-2, 1.0])
def test_halving_dt_changes_flow_stress_by_less_than_2_percent(rate):
    from epmflow.analysis.flowcurve import run_flow_curve

    out = {}
    for dt in (0.01, 0.005):
        cfg = epmflow.default_config().replace(
            lattice={"lx": 32, "ly": 32}, run={"dt": dt},
            flowcurve={"strain_total": 6.0, "strain_transient": 2.0, "seeds": 2})
        ds = run_flow_curve(cfg, rates=[rate], progress=False)
        out[dt] = (float(ds.stress[0]), float(ds.stress_sem[0]))
    (s1, e1), (s2, e2) = out[0.01], out[0.005]
    change = abs(s1 - s2) / s2
    print(f"rate {rate}: stress {s1:.4f} +- {e1:.4f} (dt 0.01) vs {s2:.4f} +- {e2:.4f} "
          f"(dt 0.005): change {100 * change:.2f} %")
    assert change < 0.02
