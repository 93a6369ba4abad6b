r"""Event-driven jumps: with no plastic block, straight to the step of the next activation.

With no plastic block, ``G * s = 0`` and the stresses follow the drive deterministically:
``sigma(t) = sigma(0) + Sigma_ext_dot t``. Each block's clock then runs down by its integrated
rate ``H_b(t) = int_0^t l(|sigma_b(t')|) dt'``, so the first activation happens at
``T* = min_b H_b^{-1}(c_b)`` (``c_b`` the clock; blocks below ``sigma_uy`` have rate 0) and the
run can jump straight to the step that contains it: ``K = ceil(T* / dt)`` steps at once,
every clock decreased by ``H_b(K dt)``, the stress by ``K dt Sigma_ext_dot``, then the usual
switches (raster order, pool). Derivation: given the stress path, block b's first passage is
that of an inhomogeneous Poisson process of rate ``l_b(t)``, ``P(T_b > t) = exp(-H_b(t))``;
the exponential clock ``c_b ~ Exp(1)`` is exactly ``H_b(T_b)``; the blocks are independent
until the first activation, which changes the stress field. With a constant drive
(``Sigma_ext_dot = 0``: creep, channel) the rates are constant, ``H_b = l_b t``, and the jump
equals dense stepping up to round-off. Under an imposed shear rate the dense step integrates
the rate by the left Riemann sum of its steps while the jump integrates it exactly (16-point
Gauss-Legendre on pieces over which the rate changes by less than a factor e, where it is
below 1e-15 relative), a difference of relative order ``dt mu gamma_dot / x_loc`` per step
(4e-6 at ``gamma_dot = 1e-4``): the activation statistics agree, trajectories do not agree
bit for bit. A jump is cut where a call to ``Simulation.advance`` ends, and the two pieces'
integrals differ from the whole one by round-off, so the trajectory can depend on the chunking
of a run at round-off level. Thinned steps (:mod:`epmflow.steppers.thinned`, the default
where they apply) supersede these jumps and carry their state across calls, so they do not
have this limitation.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..drive import Drive
from ..dynamics import JIT_OPTIONS, apply_switches, at, compiled, ratio, site_law, vexp
from ..ledger import close_drift
from .base import MIN_STRETCH, Stepper

__all__ = ["JumpStepper", "event_jump", "finish_jump"]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


@numba.njit(inline="always", **JIT_OPTIONS)
def _log_rate(a, b, rate_b, t, sigma_y, sigma_uy, inv_x_loc):  # pragma: no cover
    """ln(l tau) at time t for sigma = (a, b + rate_b t); -inf below sigma_uy."""
    y = b + rate_b * t
    norm = math.sqrt(a * a + y * y)
    if norm <= sigma_uy:
        return -np.inf
    return (norm - sigma_y) * inv_x_loc


@numba.njit(**JIT_OPTIONS)
def _active_interval(a, b, rate_b, t_max, sigma_uy):  # pragma: no cover - compiled
    """Pieces of [0, t_max] where |sigma(t)| > sigma_uy, sigma(t) = (a, b + rate_b t).
    Returns (n, t0, t1, t2, t3): up to two intervals [t0, t1], [t2, t3]."""
    if rate_b == 0.0:
        if math.sqrt(a * a + b * b) > sigma_uy:
            return 1, 0.0, t_max, 0.0, 0.0
        return 0, 0.0, 0.0, 0.0, 0.0
    disc = sigma_uy * sigma_uy - a * a
    if disc <= 0.0:
        return 1, 0.0, t_max, 0.0, 0.0
    r = math.sqrt(disc)
    # |sigma| <= sigma_uy for y = b + rate_b t in [-r, r]
    lo = (-r - b) / rate_b
    hi = (r - b) / rate_b
    if lo > hi:
        lo, hi = hi, lo
    n = 0
    t0 = t1 = t2 = t3 = 0.0
    if lo > 0.0:
        t0, t1 = 0.0, min(lo, t_max)
        n = 1
    if hi < t_max:
        s = max(hi, 0.0)
        if n == 0:
            t0, t1 = s, t_max
        else:
            t2, t3 = s, t_max
        n += 1
    return n, t0, t1, t2, t3


@numba.njit(**JIT_OPTIONS)
def _integrate(a, b, rate_b, t0, t1, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w):  # pragma: no cover
    """int_{t0}^{t1} l tau dt, split so the log-rate changes by < 1 per piece."""
    if t1 <= t0:
        return 0.0
    f0 = _log_rate(a, b, rate_b, t0, sigma_y, sigma_uy, inv_x_loc)
    f1 = _log_rate(a, b, rate_b, t1, sigma_y, sigma_uy, inv_x_loc)
    span = abs(rate_b) * (t1 - t0) * inv_x_loc  # bound on the change of the log-rate
    if not (np.isfinite(f0) and np.isfinite(f1)):
        span += 1.0
    pieces = max(1, min(4096, int(math.ceil(span))))
    h = (t1 - t0) / pieces
    total = 0.0
    for p in range(pieces):
        lo = t0 + p * h
        mid = lo + 0.5 * h
        for q in range(gl_x.size):
            t = mid + 0.5 * h * gl_x[q]
            f = _log_rate(a, b, rate_b, t, sigma_y, sigma_uy, inv_x_loc)
            if f > -700.0:
                total += gl_w[q] * 0.5 * h * vexp(f)
    return total


@numba.njit(**JIT_OPTIONS)
def _hazard(a, b, rate_b, t, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w):  # pragma: no cover
    n, t0, t1, t2, t3 = _active_interval(a, b, rate_b, t, sigma_uy)
    h = 0.0
    if n >= 1:
        h += _integrate(a, b, rate_b, t0, t1, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w)
    if n == 2:
        h += _integrate(a, b, rate_b, t2, t3, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w)
    return h


@numba.njit(inline="always", **JIT_OPTIONS)
def _block_law(law, inv_tau, k):  # pragma: no cover - compiled
    """Block ``k``'s ``(sigma_y, sigma_uy, 1 / x_loc, 1 / tau_k)`` from a
    :func:`~epmflow.dynamics.site_law` tuple (numbers or per-block arrays)."""
    return at(law[0], k), at(law[1], k), at(law[2], k), inv_tau * ratio(law[4], k)


@numba.njit(**JIT_OPTIONS)
def event_jump(max_steps, lat, par, drive, gl_x, gl_w, hazard_out,
               sites):  # pragma: no cover - compiled
    """Steps ``K <= max_steps`` to the step in which the first block activates (all blocks
    elastic; drive ``(0, drive.ext_xy)``), with ``hazard_out`` the rate integrated over them
    (``sites``: the per-block material, :class:`~epmflow.material.Sites`, or ``None``; each
    block's ``sigma_y``, ``sigma_uy``, ``x_loc`` and its rate ``l / tau_i``).

    Returns ``K`` (``max_steps`` if no block activates before). The horizon is first cut to
    ``min_b c_b / l_b(0)`` over the blocks whose rate cannot decrease (an upper bound of
    their activation time), so that only a few blocks need the exact inversion, which is a
    bisection over whole steps."""
    sxx = lat.sxx
    sxy = lat.sxy
    inert = lat.inert
    clock = lat.clock
    ext_xy = drive.ext_xy
    dt = par.dt
    law = site_law(par, sites)  # numbers or per-block arrays
    n = clock.size
    horizon = max_steps * dt
    for k in range(n):
        if inert[k]:
            continue
        sigma_y, sigma_uy, inv_x_loc, inv_tau = _block_law(law, par.inv_tau, k)
        f0 = _log_rate(sxx[k], sxy[k], ext_xy, 0.0, sigma_y, sigma_uy, inv_x_loc)
        if f0 > -700.0 and sxy[k] * ext_xy >= 0.0:  # |sigma| is not decreasing
            horizon = min(horizon, clock[k] / (inv_tau * vexp(f0)))
    k_max = min(max_steps, max(1, int(math.ceil(horizon / dt - 1e-12))))
    t_max = k_max * dt
    best = k_max
    for k in range(n):
        if inert[k]:
            hazard_out[k] = 0.0
            continue
        sigma_y, sigma_uy, inv_x_loc, inv_tau = _block_law(law, par.inv_tau, k)
        h = inv_tau * _hazard(sxx[k], sxy[k], ext_xy, t_max, sigma_y, sigma_uy, inv_x_loc,
                              gl_x, gl_w)
        hazard_out[k] = h
        if h >= clock[k]:
            # the first whole step at whose end the integrated rate reaches the clock
            lo, hi = 0, k_max
            while hi - lo > 1:
                mid = (lo + hi) // 2
                hm = inv_tau * _hazard(sxx[k], sxy[k], ext_xy, mid * dt, sigma_y, sigma_uy,
                                       inv_x_loc, gl_x, gl_w)
                if hm >= clock[k]:
                    hi = mid
                else:
                    lo = mid
            best = min(best, hi)
    if best != k_max:
        t = best * dt
        for k in range(n):
            if inert[k]:
                continue
            sigma_y, sigma_uy, inv_x_loc, inv_tau = _block_law(law, par.inv_tau, k)
            hazard_out[k] = inv_tau * _hazard(sxx[k], sxy[k], ext_xy, t, sigma_y, sigma_uy,
                                              inv_x_loc, gl_x, gl_w)
    return best


@numba.njit(**JIT_OPTIONS)
def finish_jump(steps, lat, work, par, drive, draws, ledger, hazard,
                sites):  # pragma: no cover - compiled
    """Apply a jump of ``steps`` steps computed by :func:`event_jump`: stress, clocks, the
    switches at its end (sources ``sigma / tau_i``; ``sites`` as there), closed in the ledger
    as the dense steps would have closed them (:func:`~epmflow.ledger.close_drift`)."""
    sxx = lat.sxx
    sxy = lat.sxy
    plastic = lat.plastic
    clock = lat.clock
    row_switches = work.row_switches
    ext_xy = drive.ext_xy
    dt = par.dt
    n = clock.size
    ly = row_switches.size
    lx = n // ly
    d = steps * dt * ext_xy
    sum_xx = 0.0
    sum_xy0 = 0.0
    sum_q0 = 0.0
    for k in range(n):
        a = sxx[k]
        b = sxy[k]
        sum_xx += a
        sum_xy0 += b
        sum_q0 += a * a + b * b
        sxy[k] = b + d
    for j in range(ly):
        c = 0
        for i in range(lx):
            k = j * lx + i
            v = clock[k] - hazard[k]
            clock[k] = v
            c += v <= 0.0
        row_switches[j] = c
    from_pool = 0
    for j in range(ly):
        from_pool += row_switches[j]
    n_plastic = 0
    if from_pool:
        n_plastic = apply_switches(sxx, sxy, plastic, clock, row_switches, work.wxx, work.wxy,
                                   par.inv_tau, site_law(par, sites)[4], draws.values,
                                   draws.cursor, ledger.yields)
    inv_n = 1.0 / n
    ref = np.array([sum_xx * inv_n, sum_xy0 * inv_n, sum_q0 * inv_n * 0.5 * par.inv_mu])
    close_drift(ledger, drive, dt, 0, steps, ref[0:1], ref[1:2], ref[2:3], par.inv_mu,
                n_plastic, inv_n)


class JumpStepper(Stepper):
    """Event-driven jumps (``run.event_driven``, off by default; thinned segments supersede
    them). Under a drive with ``ext_xx = 0`` constant over the jump."""

    name = "jump"
    priority = 40
    provides = frozenset()  # many steps in one jump: no hook

    def __init__(self, sim):
        super().__init__(sim)
        self.jumps = 0
        self._hazard = np.zeros(sim.lattice.clock.size)
        self._kernels = None

    @classmethod
    def applies(cls, protocol, config) -> bool:
        run_cfg = config.run
        return run_cfg.backend == "cpu" and run_cfg.event_driven

    def wants(self, drive: Drive) -> bool:
        return self.sim.n_plastic == 0 and drive.ext_xx == 0.0 and drive.steps >= MIN_STRETCH

    def counters(self) -> dict[str, int]:
        return {self.name: self.steps, "jumps": self.jumps}

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        if self._kernels is None:
            self._kernels = (compiled(event_jump, 1, sim.lattice, sim.params, drive, _GL_X,
                                      _GL_W, self._hazard, sim.sites),
                             compiled(finish_jump, 1, sim.lattice, sim.work, sim.params, drive,
                                      sim.draws, sim.ledger, self._hazard, sim.sites))
        jump, finish = self._kernels
        sim.pool.ensure()
        k = jump(min(max_steps, drive.steps), sim.lattice, sim.params, drive, _GL_X, _GL_W,
                 self._hazard, sim.sites)
        finish(k, sim.lattice, sim.work, sim.params, drive, sim.draws, sim.ledger, self._hazard,
               sim.sites)
        self.steps += k
        self.jumps += 1
        return k
