r"""Sparse steps and event-driven jumps: the same dynamics as the dense step, cheaper when few
or no blocks are plastic (low shear rates, plugs).

Sparse step (exact)
-------------------
The response ``G * s`` is a sum over the plastic blocks of real-space propagator columns:
``R(j, i) = sum_b K(j, j_b, i - i_b) s_b``. The columns are precomputed once from the
propagator itself (unit events on each row at column 0; x translation invariance gives the
others), so the sparse response equals the dense one up to round-off. Periodic geometry: one
kernel ``K(j - j_b, i - i_b)``; channel: one per pair of rows ``(j, j_b)``. Cost per step
``O(n_plastic * N)`` instead of the FFTs' ``O(N log N)``; the switch between the two is at
``run.sparse_max_plastic`` plastic blocks (``-1``: the geometry's measured crossover, see
:func:`auto_sparse_max`). The elementwise part (rates, clocks, Euler update, switches) is the
dense step's own kernel, and for protocols without per-step observers many sparse steps run in
one compiled call. The generator is consumed identically (same clocks, same pool).

Event-driven jumps (statistically exact)
----------------------------------------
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
of a run at round-off level. Thinned steps (:mod:`epmflow.thinned`, the default where they
apply) supersede these jumps and carry their state across calls, so they do not have this
limitation.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .dynamics import _FAST, _JIT, apply_switches, euler_update, vexp

__all__ = ["SparseKernel", "auto_sparse_max", "add_columns", "sparse_response", "sparse_steps",
           "event_jump", "finish_jump", "gauss_legendre"]


class SparseKernel:
    """Real-space propagator columns for the sparse step.

    Attributes
    ----------
    table : ndarray, shape (n_tab, 4, 2 lx)
        ``table[t, c, dx]``: response component ``c // 2`` (xx, xy) to a unit source of
        component ``c % 2`` at x offset ``dx mod lx``; ``t = (j - j_b) mod ly`` (periodic) or
        ``j * ly + j_b`` (channel). Stored twice along x, so that the columns of a source at
        ``i_b`` are the contiguous slice ``lx - i_b : 2 lx - i_b``.
    periodic : bool
    """

    def __init__(self, propagator):
        ly, lx = propagator.shape
        self.periodic = propagator.geometry == "periodic"
        live = propagator.buffer.copy()  # the buffer holds the running source: keep it
        if self.periodic:
            cols = [propagator.response(c, 0, 0) for c in ("xx", "xy")]
            tab = np.empty((ly, 4, lx))
            for src, col in enumerate(cols):
                tab[:, 0 + src] = col[0]
                tab[:, 2 + src] = col[1]
        else:
            tab = np.empty((ly * ly, 4, lx))
            for jb in range(ly):
                for src, comp in enumerate(("xx", "xy")):
                    col = propagator.response(comp, jb, 0)
                    tab[jb::ly, 0 + src] = col[0]
                    tab[jb::ly, 2 + src] = col[1]
        propagator.buffer[...] = live
        self.table = np.ascontiguousarray(np.concatenate([tab, tab], axis=2))
        self.idx = np.zeros(ly * lx, dtype=np.int64)
        self.src = np.zeros((2, ly * lx))


MAX_TABLE_BYTES = 256 * 2**20


def auto_sparse_max(geometry: str, ly: int, lx: int) -> int:
    """Plastic blocks up to which the sparse step is cheaper than the dense one.

    A deterministic model of the measured costs on the reference machine (2-core Xeon,
    ``benchmarks/bench_sparse.py``): dense ~ FFT work, sparse ~ ``n_plastic * N`` column
    additions. Deterministic, so that the choice (which changes round-off) is the same in
    every run of a configuration. 0 (never sparse) where the channel's table of columns,
    ``64 ly^2 lx`` bytes, would exceed 256 MiB.
    """
    n = ly * lx
    if geometry != "periodic" and 64 * ly * ly * lx > MAX_TABLE_BYTES:
        return 0
    # measured: a dense step costs ~3 us of Python plus the transforms (~0.13 ns per
    # 2.5 N log2 N in the periodic geometry, ~0.5 ns in the channel); a sparse step costs
    # the same elementwise work plus ~1.6 ns per block and plastic block (column addition)
    fft_ns = 2.5 * n * math.log2(max(n, 2)) * (0.13 if geometry == "periodic" else 0.5)
    return max(0, int((3000.0 + fft_ns) / (1.6 * n)))


@numba.njit(fastmath=_FAST, **_JIT)
def add_columns(oxx, oxy, idx, axx, axy, count, table, periodic, ly):  # pragma: no cover
    """``o += sum_p G(., idx_p) a_p`` over the lattice: the real-space columns of the
    ``count`` sources at flat indices ``idx`` with strengths ``(axx, axy)`` (flat arrays;
    ``table`` as in :class:`SparseKernel`)."""
    lx = oxx.size // ly
    for p in range(count):
        k = idx[p]
        jb = k // lx
        ib = k - jb * lx
        a = axx[p]
        b = axy[p]
        for j in range(ly):
            t = (j - jb) % ly if periodic else j * ly + jb
            r0 = table[t, 0, lx - ib:2 * lx - ib]
            r1 = table[t, 1, lx - ib:2 * lx - ib]
            r2 = table[t, 2, lx - ib:2 * lx - ib]
            r3 = table[t, 3, lx - ib:2 * lx - ib]
            base = j * lx
            for i in range(lx):
                oxx[base + i] += r0[i] * a + r1[i] * b
                oxy[base + i] += r2[i] * a + r3[i] * b


@numba.njit(fastmath=_FAST, **_JIT)
def sparse_response(plastic, wxx, wxy, table, periodic, ly, idx, src):  # pragma: no cover
    """``(wxx, wxy) <- G * s`` from the plastic blocks' sources, which ``(wxx, wxy)`` hold on
    entry (the dense step leaves ``s`` there). Returns the number of plastic blocks."""
    n = wxx.size
    count = 0
    for k in range(n):
        if plastic[k] == 1:
            idx[count] = k
            src[0, count] = wxx[k]
            src[1, count] = wxy[k]
            count += 1
    for k in range(n):
        wxx[k] = 0.0
        wxy[k] = 0.0
    add_columns(wxx, wxy, idx, src[0], src[1], count, table, periodic, ly)
    return count


@numba.njit(**_JIT)
def sparse_steps(max_steps, n_max, sxx, sxy, plastic, inert, clock, row_switches, wxx, wxy,
                 n_plastic, ext_xx, ext_xy, dt, inv_tau, inv_mu, sigma_y, sigma_uy, x_loc,
                 x_res, pool, cursor, reserve, stats, rows, yield_stats, table, periodic, idx,
                 src, strain, imposed, imposed_rate):  # pragma: no cover - compiled
    """Up to ``max_steps`` sparse steps in one call; stops before a step with no plastic
    block, with more than ``n_max``, or with fewer than ``reserve`` pool values left.
    ``strain`` (1,) is advanced like the dense path does. Returns ``(steps, n_plastic)``."""
    done = 0
    while done < max_steps:
        if n_plastic == 0 or n_plastic > n_max or pool.size - cursor[0] < reserve:
            break
        sparse_response(plastic, wxx, wxy, table, periodic, row_switches.size, idx, src)
        n_plastic, pl_rate = euler_update(
            sxx, sxy, plastic, inert, clock, row_switches, wxx, wxy, n_plastic, ext_xx,
            ext_xy, dt, inv_tau, inv_mu, sigma_y, sigma_uy, x_loc, x_res, pool, cursor, stats,
            rows, yield_stats)
        strain[0] += dt * (imposed_rate if imposed else pl_rate)
        done += 1
    return done, n_plastic


# -- event-driven jumps -------------------------------------------------------------------

_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


@numba.njit(inline="always", **_JIT)
def _log_rate(a, b, rate_b, t, sigma_y, sigma_uy, inv_x_loc):  # pragma: no cover
    """ln(l tau) at time t for sigma = (a, b + rate_b t); -inf below sigma_uy."""
    y = b + rate_b * t
    norm = math.sqrt(a * a + y * y)
    if norm <= sigma_uy:
        return -np.inf
    return (norm - sigma_y) * inv_x_loc


@numba.njit(**_JIT)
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


@numba.njit(**_JIT)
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


@numba.njit(**_JIT)
def _hazard(a, b, rate_b, t, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w):  # pragma: no cover
    n, t0, t1, t2, t3 = _active_interval(a, b, rate_b, t, sigma_uy)
    h = 0.0
    if n >= 1:
        h += _integrate(a, b, rate_b, t0, t1, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w)
    if n == 2:
        h += _integrate(a, b, rate_b, t2, t3, sigma_y, sigma_uy, inv_x_loc, gl_x, gl_w)
    return h


@numba.njit(**_JIT)
def event_jump(max_steps, sxx, sxy, plastic, inert, clock, ext_xy, dt, inv_tau, sigma_y,
               sigma_uy, x_loc, gl_x, gl_w, hazard_out):  # pragma: no cover - compiled
    """Steps ``K <= max_steps`` to the step in which the first block activates (all blocks
    elastic; drive ``(0, ext_xy)``), with ``hazard_out`` the rate integrated over them.

    Returns ``K`` (``max_steps`` if no block activates before). The horizon is first cut to
    ``min_b c_b / l_b(0)`` over the blocks whose rate cannot decrease (an upper bound of
    their activation time), so that only a few blocks need the exact inversion, which is a
    bisection over whole steps."""
    n = clock.size
    inv_x_loc = 1.0 / x_loc
    horizon = max_steps * dt
    for k in range(n):
        if inert[k]:
            continue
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
            hazard_out[k] = inv_tau * _hazard(sxx[k], sxy[k], ext_xy, t, sigma_y, sigma_uy,
                                              inv_x_loc, gl_x, gl_w)
    return best


@numba.njit(**_JIT)
def finish_jump(steps, sxx, sxy, plastic, clock, hazard, row_switches, wxx, wxy, ext_xy, dt,
                inv_tau, pool, cursor, stats, yield_stats):  # pragma: no cover - compiled
    """Apply a jump of ``steps`` steps computed by :func:`event_jump`: stress, clocks, the
    switches at its end, and the statistics the dense steps would have accumulated.
    Returns the number of plastic blocks after it."""
    n = clock.size
    ly = row_switches.size
    lx = n // ly
    d = steps * dt * ext_xy
    sum_xx = 0.0
    sum_xy0 = 0.0
    for k in range(n):
        sum_xx += sxx[k]
        sum_xy0 += sxy[k]
        sxy[k] += d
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
        n_plastic = apply_switches(sxx, sxy, plastic, clock, row_switches, wxx, wxy, inv_tau,
                                   pool, cursor, yield_stats)
    inv_n = 1.0 / n
    delta = dt * ext_xy
    stats[0] += steps
    stats[1] += steps * sum_xx * inv_n
    stats[2] += steps * sum_xy0 * inv_n + delta * steps * (steps + 1) / 2.0
    stats[3] += n_plastic * inv_n
    return n_plastic


def gauss_legendre() -> tuple[np.ndarray, np.ndarray]:
    """The 16-point Gauss-Legendre nodes and weights on [-1, 1] used by the jumps."""
    return _GL_X, _GL_W
