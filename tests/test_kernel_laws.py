"""Each physical law of the compiled step kernel (:func:`epmflow.dynamics.euler_update`), one
step at a time on lattices of independent blocks (no propagator: ``G * s`` is whatever the
test puts in the work arrays).

The laws (section "Probabilities for the onset and end of a plastic event", eq. Master_eq):

* yield, elastic -> plastic: ``l = Theta(|sigma| - sigma_uy) exp((|sigma| - sigma_y) / x_loc)
  / tau``;
* recovery, plastic -> elastic: ``e = exp((sigma_uy - |sigma|) / x_res) / tau``, at any
  stress;
* a block switches in a step with probability ``1 - exp(-rate dt)``, the rate taken at the
  start-of-step stress; inert blocks never switch;
* the stress: ``sigma <- sigma + dt (Sigma_ext_dot + G * s)`` for every block, then the
  source ``s = n sigma / tau`` of the new state.

Each law is measured twice: exactly, from the clock's decrement over a step (the kernel runs
every block's exponential clock down by ``rate dt``), and statistically, from the fraction of
blocks with fresh Exp(1) clocks that switch in one step. The material is not the paper's
(``tau = 2``, ``mu = 0.5``, ``sigma_y = 1.3``, ...) so that a parameter in the wrong place, or
a missing ``1 / tau``, changes a rate; ``x_loc`` and ``x_res`` differ by a factor of 4, so
the kernel with one temperature in place of the other fails both tests of that law.
"""

import numpy as np
import pytest
from scipy import stats

from epmflow.drive import Drive
from epmflow.dynamics import (
    ExponentialPool,
    Lattice,
    Params,
    Work,
    euler_update,
    recovery_rate,
    switch_probability,
    yield_rate,
)
from epmflow.ledger import SUMS, blank_ledger
from epmflow.material import Material

MAT = Material(mu=0.5, tau=2.0, sigma_y=1.3, sigma_uy=0.3, x_loc=0.25, x_res=1.0)
PAPER = Material()


def params(mat, dt):
    return Params(dt, 1.0 / mat.tau, 1.0 / mat.mu, mat.sigma_y, mat.sigma_uy, mat.x_loc,
                  mat.x_res)


def stresses(norm, rng):
    """(sigma_xx, sigma_xy) of von Mises norm ``norm`` at random principal directions, so that
    both components matter."""
    phi = rng.uniform(0, 2 * np.pi, np.shape(norm))
    return norm * np.sin(phi), norm * np.cos(phi)


def step(sxx, sxy, plastic, clock, mat, dt, *, wxx=None, wxy=None, inert=None,
         ext=(0.0, 0.0), rows=1, seed=0):
    """One :func:`euler_update` on flat arrays (in place; ``rows`` lattice rows). Returns
    ``(n_plastic after, plastic rate, totals vector, Exp(1) values used)``."""
    n = sxx.size
    wxx = np.zeros(n) if wxx is None else wxx
    wxy = np.zeros(n) if wxy is None else wxy
    inert = np.zeros(n, np.uint8) if inert is None else inert
    pool = ExponentialPool(np.random.default_rng(seed), n)
    pool.ensure()
    c0 = int(pool.cursor[0])
    ledger = blank_ledger(rows, n_plastic=int(plastic.sum()))
    lat = Lattice(sxx, sxy, plastic, inert, clock)
    work = Work(wxx, wxy, np.zeros(rows, np.int64), *np.zeros((4, rows)))
    drive = Drive(ext_xx=ext[0], ext_xy=ext[1], imposed=False, imposed_rate=0.0, steps=1)
    rate = euler_update(lat, work, params(mat, dt), drive, pool.draws, ledger)
    totals = np.array([v[0] for v in ledger.sums])
    return int(ledger.n_plastic[0]), rate, totals, int(pool.cursor[0]) - c0


def measured_rate(norm, plastic_state, mat, dt, seed):
    """The kernel's rate at each stress ``norm``: the decrement of a clock set to twice the
    expected decrement (so that it does not run out), over ``dt / tau``."""
    rng = np.random.default_rng(seed)
    sxx, sxy = stresses(norm, rng)
    expected = (yield_rate if plastic_state == 0 else recovery_rate)(norm, mat)
    clock = 2.0 * expected * dt + 1e-3
    before = clock.copy()
    plastic = np.full(norm.size, plastic_state, np.uint8)
    step(sxx, sxy, plastic, clock, mat, dt)
    assert np.all(plastic == plastic_state)  # no clock ran out
    return (before - clock) / dt, expected


def switch_fractions(norm, plastic_state, mat, dt, per_level, seed):
    """Fraction of ``per_level`` blocks at each stress in ``norm`` that switch in one step
    from fresh Exp(1) clocks, with its binomial standard error against the expected
    ``1 - exp(-rate dt)``; returns ``(observed, expected, z-scores)``."""
    rng = np.random.default_rng(seed)
    s = np.repeat(norm, per_level)
    sxx, sxy = stresses(s, rng)
    plastic = np.full(s.size, plastic_state, np.uint8)
    clock = rng.standard_exponential(s.size)
    step(sxx, sxy, plastic, clock, mat, dt, seed=seed + 1)
    switched = (plastic != plastic_state).reshape(norm.size, per_level)
    observed = switched.mean(axis=1)
    rate = (yield_rate if plastic_state == 0 else recovery_rate)(norm, mat)
    expected = switch_probability(rate, dt)
    z = (observed - expected) / np.sqrt(expected * (1 - expected) / per_level)
    return observed, expected, z


@pytest.mark.parametrize("mat", [MAT, PAPER], ids=["other", "paper"])
def test_yield_rate_is_activated_with_x_loc_above_sigma_uy(mat):
    """Elastic blocks: the clock runs down by ``exp((|sigma| - sigma_y) / x_loc) dt / tau``
    (to round-off), and one step switches the fraction ``1 - exp(-l dt)`` of blocks (within
    4 standard errors per stress, chi-square over all). Fails with ``x_res`` (or any other
    temperature) in the yield rate, ``sigma_uy`` in place of ``sigma_y``, a missing ``1 /
    tau``, the norm of one component instead of von Mises, or switching probability
    ``rate dt`` instead of ``1 - exp(-rate dt)`` (at ``l dt`` ~ 1)."""
    norm = np.linspace(mat.sigma_uy + 0.01, 1.6, 400)
    got, expected = measured_rate(norm, 0, mat, 0.01, seed=1)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    # the number itself, not only the library's formula: at sigma_y the rate is 1/tau
    at_yield = measured_rate(np.array([mat.sigma_y]), 0, mat, 0.01, seed=2)[0][0]
    assert at_yield == pytest.approx(1.0 / mat.tau, rel=1e-12)
    # one step of length dt = 1.5 tau from fresh clocks: switch probabilities 0.06 ... 0.99
    levels = np.linspace(mat.sigma_uy + 0.05, mat.sigma_y + 0.3, 8)
    observed, expected, z = switch_fractions(levels, 0, mat, 1.5 * mat.tau, 20000, seed=3)
    assert expected.min() < 0.1 and expected.max() > 0.9  # the law is probed, not a point
    assert np.abs(z).max() < 4.0, (observed, expected)
    assert stats.chi2.sf((z**2).sum(), z.size) > 1e-3


@pytest.mark.parametrize("mat", [MAT, PAPER], ids=["other", "paper"])
def test_recovery_rate_is_activated_with_x_res_at_any_stress(mat):
    """Plastic blocks: the clock runs down by ``exp((sigma_uy - |sigma|) / x_res) dt / tau``,
    at any stress (below ``sigma_uy`` too: recovery has no threshold), and one step switches
    the fraction ``1 - exp(-e dt)``. Fails with ``x_loc`` in place of ``x_res`` (at |sigma| =
    1.5 the paper's rate would be 0.007 instead of 0.49), ``sigma_y`` in place of
    ``sigma_uy``, the yield rate's threshold applied to recovery, or a missing ``1 / tau``."""
    norm = np.linspace(0.0, 1.8, 400)
    got, expected = measured_rate(norm, 1, mat, 0.01, seed=4)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    at_threshold = measured_rate(np.array([mat.sigma_uy]), 1, mat, 0.01, seed=5)[0][0]
    assert at_threshold == pytest.approx(1.0 / mat.tau, rel=1e-12)
    # the temperature itself: the log-rate falls by 1 / x_res per unit of stress
    slope = np.polyfit(norm, np.log(got * mat.tau), 1)[0]
    assert slope == pytest.approx(-1.0 / mat.x_res, rel=1e-9)
    levels = np.array([0.0, 0.1, mat.sigma_uy, 0.6, 1.0, 1.4, 1.8, 2.5])
    observed, expected, z = switch_fractions(levels, 1, mat, 1.5 * mat.tau, 20000, seed=6)
    assert expected.max() - expected.min() > 0.3
    assert np.abs(z).max() < 4.0, (observed, expected)
    assert stats.chi2.sf((z**2).sum(), z.size) > 1e-3


def test_yield_threshold_and_inert_blocks():
    """No elastic block yields at ``|sigma| <= sigma_uy`` (strict Theta: at the threshold
    itself the rate is 0), however small its clock, and its clock is left as it was; just
    above the threshold the full activated rate applies at once (no ramp). The threshold is
    on the von Mises norm: components each below ``sigma_uy`` with a norm above it yield.
    Inert blocks never switch in either state. Plastic blocks below the threshold recover
    (tested above). Fails with ``>=`` for ``>``, a threshold on ``sigma_xy`` alone, or a
    threshold on ``sigma_y``."""
    mat = MAT
    uy = mat.sigma_uy
    # at or below the threshold: zero, inside, exactly at it (either sign), both components
    # below it with a norm below it; above it: just above, both components below it with a
    # norm above it (1.06 sigma_uy), a norm of sigma_xx alone
    sxx = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.6 * uy, 0.0, 0.75 * uy, uy * (1 + 1e-9)])
    sxy = np.array([0.0, 0.5 * uy, uy * (1 - 1e-12), uy, -uy, 0.7 * uy, -uy * 1.001,
                    0.75 * uy, 0.0])
    n = sxx.size
    plastic = np.zeros(n, np.uint8)
    clock = np.full(n, 1e-300)  # would run out at any non-zero rate
    step(sxx.copy(), sxy.copy(), plastic, clock, mat, 0.01)
    below = np.hypot(sxx, sxy) <= uy
    assert below[:6].all() and not below[6:].any()
    assert np.all(plastic[below] == 0) and np.all(clock[below] == 1e-300)
    assert np.all(plastic[~below] == 1)
    # just above the threshold, the rate is l(sigma_uy+), not a small number
    got, expected = measured_rate(np.array([uy * (1 + 1e-9)]), 0, mat, 0.01, seed=7)
    assert got[0] == pytest.approx(np.exp((uy - mat.sigma_y) / mat.x_loc) / mat.tau,
                                   rel=1e-6)
    # inert blocks: elastic far above sigma_y or plastic at zero stress, clocks that would
    # run out: nothing switches, clocks unchanged
    m = 6
    s_in = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0])
    state = np.array([1, 1, 1, 0, 0, 0], np.uint8)
    clock = np.full(m, 1e-300)
    step(np.zeros(m), s_in.copy(), state, clock, mat, 0.01, inert=np.ones(m, np.uint8))
    np.testing.assert_array_equal(state, [1, 1, 1, 0, 0, 0])
    assert np.all(clock == 1e-300)


def test_euler_stress_update_and_source_in_step_order():
    """Every block: ``sigma <- sigma + dt (Sigma_ext_dot + G * s)`` (to round-off), whatever
    its state; on exit the work arrays hold the next source ``n sigma / tau`` of the new
    state and stress; the rates of the step use the *start-of-step* stress (a block lifted
    across ``sigma_uy`` by this step's increment has not yet run its clock; one pushed below
    it has, at its old rate); the step returns the plastic shear rate ``<n sigma_xy> /
    (mu tau)`` of the start of the step and the new number of plastic blocks, and the
    totals hold the new lattice means. Fails with the update applied only to plastic blocks,
    a missing dt or ``Sigma_ext_dot``, rates evaluated after the update, or a source
    ``n sigma`` without ``1 / tau``."""
    mat = MAT
    dt = 0.01
    rng = np.random.default_rng(11)
    ly, lx = 6, 50
    n = ly * lx
    sxx = rng.normal(0, 0.3, n)
    sxy = rng.normal(0, 0.5, n)
    wxx = rng.normal(0, 0.2, n)
    wxy = rng.normal(0, 0.2, n)
    plastic = (rng.random(n) < 0.4).astype(np.uint8)
    clock = np.full(n, 1e6)  # no switch in the first part
    ext = (0.03, -0.07)
    old = (sxx.copy(), sxy.copy(), plastic.copy())
    w_in = (wxx.copy(), wxy.copy())  # the kernel overwrites them with the next source
    n_pl, rate, totals, used = step(sxx, sxy, plastic, clock, mat, dt, wxx=wxx, wxy=wxy,
                                    ext=ext, rows=ly)
    np.testing.assert_allclose(sxx, old[0] + dt * (ext[0] + w_in[0]), atol=1e-15)
    np.testing.assert_allclose(sxy, old[1] + dt * (ext[1] + w_in[1]), atol=1e-15)
    np.testing.assert_array_equal(plastic, old[2])
    np.testing.assert_allclose(wxx, plastic * sxx / mat.tau, atol=1e-15)
    np.testing.assert_allclose(wxy, plastic * sxy / mat.tau, atol=1e-15)
    assert used == 0 and n_pl == old[2].sum()
    assert rate == pytest.approx((old[2] * old[1]).mean() / (mat.mu * mat.tau), rel=1e-12)
    dict_t = dict(zip(SUMS, totals, strict=True))
    assert dict_t["steps"] == 1.0
    assert dict_t["stress_xy"] == pytest.approx(sxy.mean(), rel=1e-12)
    assert dict_t["stress_xx"] == pytest.approx(sxx.mean(), rel=1e-12)
    assert dict_t["plastic_fraction"] == pytest.approx(plastic.mean(), rel=1e-12)

    # order: the rates are those of the start-of-step stress
    uy = mat.sigma_uy
    sxy = np.array([uy - 0.01, uy + 0.01, 1.0])  # lifted above, pushed below, plastic
    wxy = np.array([3.0, -3.0, 0.0])  # dt * 3 = 0.03 across the threshold
    plastic = np.array([0, 0, 1], np.uint8)
    clock = np.full(3, 5.0)
    step(np.zeros(3), sxy, plastic, clock, mat, dt, wxy=wxy)
    assert sxy[0] > uy > sxy[1]
    assert clock[0] == 5.0  # no clock ran: rate 0 at the start of the step
    assert 5.0 - clock[1] == pytest.approx(yield_rate(uy + 0.01, mat) * dt, rel=1e-9)
    assert 5.0 - clock[2] == pytest.approx(recovery_rate(1.0, mat) * dt, rel=1e-9)

    # switches: a block that yields gets the source of its new stress, one that recovers 0,
    # and each switch draws one fresh clock
    sxy = np.array([1.0, 1.0])
    plastic = np.array([0, 1], np.uint8)
    wxy = np.array([2.0, 2.0])
    clock = np.full(2, 1e-300)
    n_pl, _, _, used = step(np.zeros(2), sxy, plastic, clock, mat, dt, wxy=wxy)
    np.testing.assert_array_equal(plastic, [1, 0])
    assert sxy == pytest.approx([1.02, 1.02], abs=1e-15)
    assert wxy[0] == pytest.approx(1.02 / mat.tau, abs=1e-15) and wxy[1] == 0.0
    assert used == 2 and n_pl == 1 and np.all(clock > 0)

