r"""A thinned segment's bookkeeping: its arrays (:class:`Segment`), what the bounds need of
the propagator (:class:`Norms`), and the kernels that open, renew, bound and evaluate a
segment (see :mod:`epmflow.steppers.thinned` for the method).

The elastic energy
------------------
The ledger's ``elastic_energy`` needs ``Q = sum_i |sigma_i|^2`` every step, while the
segment evaluates no elastic block's stress. With the linear form of the field (the
package docstring), ``sigma_i = B_i + Sigma_ext_dot t + sum_l G_il A_l``, and the correlation
of the propagator with itself, ``M_ll' = sum_i G_il^T G_il'`` (periodic: a function
``M(l - l')`` of the offset, one table computed by FFT, :func:`correlation_table`), one step
``sigma_i += dt (e + sum_l G_il s_l)`` changes ``Q`` by

.. math::

    \Delta Q = 2 dt (e \cdot S + \sum_l s_l \cdot Y_l)
              + dt^2 (N |e|^2 + 2 e \cdot \sum_l C s_l + \sum_l s_l \cdot z_l),
    \qquad z_l = \sum_{l'} M_{ll'} s_{l'},

with ``S = sum_i sigma_i``, ``C = sum_i G_il`` (the column sums) and ``Y_l = sum_i G_il^T
sigma_i``, the projection of the field on source ``l``'s column, which a step changes by
``dt (C^T e + z_l)``. So a step costs ``O(n_p^2)`` more (``z``, beside ``G_PP s_P``), a
yielding block's ``Y`` costs ``O(N)`` (like its bound) and a renewal ``O(N n_p)`` (like its
field). The energy is exact in exact arithmetic, as the lazy field is.

The pair matrices
-----------------
``G_PP`` and ``M_PP`` are built from the tables when a segment starts or is renewed
(:func:`pair_matrices` over all pairs) and kept through its switches: a recovered source's
rows and columns are dropped in place (:func:`compact_pairs`, the others keeping their
order, so that every sum over the sources runs in the same order as with a fresh build), a
joining source's row and column filled (``O(n_p)`` table reads instead of ``O(n_p^2)``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ...dynamics import FAST_MATH, JIT_OPTIONS, vexp
from ..sparse import MAX_TABLE_BYTES, add_columns

__all__ = ["Segment", "Norms", "auto_thinned_max", "peek_segment", "open_segment",
           "renew_segment", "correlation_table", "pair_matrices", "compact_pairs", "DRIFT_TOL",
           "BUDGET_TIME", "BUDGET_FLOOR", "SEGMENT_STATE"]

DRIFT_TOL = 0.005
BUDGET_TIME = 1.0
BUDGET_FLOOR = 0.05
NO_HORIZON = 1 << 60  # a horizon that never comes
LATER = 1e300  # a firing step that never comes (finite: the minima are taken with fastmath)
MAX_CAP = 1024
RETIRED_MAX = 6  # recovered sources folded into a segment's start field before it is renewed
CHUNK = 64  # blocks per chunk of the firing steps' running minima


def auto_thinned_max(ly: int, lx: int) -> int:
    """Plastic blocks up to which thinned segments are used (``run.thinned_max_plastic = -1``).

    Measured on the reference machine (``benchmarks/bench_sparse.py``, 32 x 32): a thinned
    step with ``n_p`` plastic blocks costs ~6 us at ``n_p = 21`` and ~30 us at ``n_p = 49``,
    a dense step ~12 us. Beyond a few plastic blocks the cost is dominated by the renewals of
    segments, ``~ N n_p`` each at a rate ``~ n_p``, against the dense ``~ N log N``: the
    crossover grows like ``sqrt(log N)``, ``9.5 sqrt(log2 N)`` (30 at 32 x 32). Deterministic in
    the lattice size, so that a configuration always takes the same path. 0 (off) where the
    propagator columns (the sparse step's table, ``64 N`` bytes) would exceed 256 MiB, above
    2048 x 2048; an explicit ``thinned_max_plastic`` overrides this."""
    n = ly * lx
    if 64 * n > MAX_TABLE_BYTES:
        return 0
    return int(min(128, max(4, 9.5 * math.sqrt(math.log2(max(n, 2))))))


class Norms(NamedTuple):
    """What the bounds and the energy need of the propagator columns."""

    gnorm: np.ndarray  # (n_tab, 2 lx): spectral norms of the 2 x 2 blocks, doubled along x
    colsum: np.ndarray  # (rows, 4): each column summed over the lattice (periodic: 1 row)
    mtab: np.ndarray  # (ly, 4, 2 lx): M(d) = sum_u K(u)^T K(u + d), [2a + b], doubled along x


class Segment(NamedTuple):
    """The bookkeeping of a thinned segment (arrays used in place by the kernels). ``N`` is
    the number of blocks, ``cap`` the most sources a segment holds."""

    base: np.ndarray  # (2, N) start field (recovered sources folded in)
    sclock: np.ndarray  # (N,) dominating clocks at their reference step
    ref: np.ndarray  # (N,) int64 reference step of each dominating clock
    fire: np.ndarray  # (N,) firing step (float holding an integer; LATER for none)
    cmin: np.ndarray  # (N / CHUNK,) earliest firing step of each chunk of blocks
    bound: np.ndarray  # (N,) dominating hazard per step, l(sbar) dt / tau
    sbar: np.ndarray  # (N,) bound on the block's stress norm over the segment
    idx: np.ndarray  # (cap,) int64 blocks of the sources
    gone: np.ndarray  # (cap,) uint8 scratch: sources recovering this step
    pst: np.ndarray  # (2, cap) stresses of the sources
    acc: np.ndarray  # (2, cap) accumulated plastic stress dt n sigma / tau of the sources
    budget: np.ndarray  # (cap,) bound on |acc| over the segment
    gpp: np.ndarray  # (4, cap, cap) propagator between the sources
    cand: np.ndarray  # (N,) int64 scratch: blocks firing this step
    work: np.ndarray  # (6, cap) scratch: responses, sources and M s of a step
    proj: np.ndarray  # (2, cap) Y_l: the field projected on each source's column
    mpp: np.ndarray  # (4, cap, cap) the propagator's correlation between the sources
    open: np.ndarray  # (1,) int64: 1 while a segment is open
    step: np.ndarray  # (1,) steps since the segment started
    horizon: np.ndarray  # (1,) steps the drive's share of the bound covers
    count: np.ndarray  # (1,) sources held
    violations: np.ndarray  # (1,) evaluated rates above their bound (0 unless a bug)
    opens: np.ndarray  # (1,) segments opened
    firings: np.ndarray  # (1,) firings of dominating clocks
    incremental: np.ndarray  # (1,) switches taken without a new segment
    retired: np.ndarray  # (1,) recovered sources folded into the start field
    mean_xx: np.ndarray  # (1,) float: lattice mean of sigma_xx, running
    mean_xy: np.ndarray  # (1,)
    ref_xx: np.ndarray  # (1,) the drive-only reference of the mean when no source is held
    ref_xy: np.ndarray  # (1,)
    next_fire: np.ndarray  # (1,) the earliest firing step
    energy: np.ndarray  # (1,) lattice mean of the energy density |sigma|^2 / (2 mu), running
    ref_energy: np.ndarray  # (1,) the drive-only reference of the energy (no source held)

    @classmethod
    def empty(cls, n: int, cap: int) -> Segment:
        i1 = lambda: np.zeros(1, dtype=np.int64)  # noqa: E731
        f1 = lambda: np.zeros(1)  # noqa: E731
        return cls(
            base=np.zeros((2, n)), sclock=np.zeros(n), ref=np.zeros(n, dtype=np.int64),
            fire=np.full(n, LATER), cmin=np.full((n + CHUNK - 1) // CHUNK, LATER),
            bound=np.zeros(n), sbar=np.zeros(n), idx=np.zeros(cap, dtype=np.int64),
            gone=np.zeros(cap, dtype=np.uint8), pst=np.zeros((2, cap)),
            acc=np.zeros((2, cap)), budget=np.zeros(cap), gpp=np.zeros((4, cap, cap)),
            cand=np.zeros(n, dtype=np.int64), work=np.zeros((6, cap)),
            proj=np.zeros((2, cap)), mpp=np.zeros((4, cap, cap)),
            open=i1(), step=i1(), horizon=i1(), count=i1(), violations=i1(), opens=i1(),
            firings=i1(), incremental=i1(), retired=i1(),
            mean_xx=f1(), mean_xy=f1(), ref_xx=f1(), ref_xy=f1(), next_fire=f1(),
            energy=f1(), ref_energy=f1())


# what a checkpoint keeps of an open segment (cmin, gpp and mpp follow from them; the rest
# is scratch or counters)
SEGMENT_STATE = ("base", "sclock", "ref", "fire", "bound", "sbar", "idx", "pst", "acc",
                 "budget", "open", "step", "horizon", "count", "violations", "opens",
                 "firings", "incremental", "retired", "mean_xx", "mean_xy", "ref_xx",
                 "ref_xy", "next_fire", "energy", "ref_energy", "proj")
ENERGY_STATE = ("energy", "ref_energy", "proj")
"""The parts of :data:`SEGMENT_STATE` that checkpoints of versions before the elastic energy
lack (:meth:`ThinnedStepper.set_state` recomputes them from the state)."""


def _block_norms(table: np.ndarray) -> np.ndarray:
    """Spectral norms of the 2 x 2 blocks ``table[t, :, d]``: shape (n_tab, 2 lx), doubled
    along x like the table."""
    a, b, c, d = (table[:, k, :] for k in range(4))
    fro2 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))
    # a hair above the exact norm, so that round-off never makes the bound too small
    return np.sqrt(0.5 * (fro2 + disc)) * (1.0 + 1e-12) + 1e-300


def correlation_table(table: np.ndarray) -> np.ndarray:
    """``M[a, b](d) = sum_u sum_c K[c, a](u) K[c, b](u + d)`` of a periodic columns table
    (``K[c, a] = table[:, 2 c + a]``), by FFT; shape (ly, 4, 2 lx), component ``2 a + b``,
    doubled along x like the table."""
    lx = table.shape[2] // 2
    spec = np.fft.fft2(table[:, :, :lx], axes=(0, 2))  # (ly, 4, lx)
    out = np.empty((table.shape[0], 4, lx))
    for a in range(2):
        for b in range(2):
            acc = sum(np.conj(spec[:, 2 * c + a]) * spec[:, 2 * c + b] for c in range(2))
            out[:, 2 * a + b] = np.fft.ifft2(acc, axes=(0, 1)).real
    return np.ascontiguousarray(np.concatenate([out, out], axis=2))


def _column_sums(table: np.ndarray, periodic: bool, ly: int) -> np.ndarray:
    """``colsum[r, c]``: the response component ``c // 2`` summed over the lattice for a unit
    source of component ``c % 2`` on row ``r`` (periodic: one row)."""
    table = table[:, :, :table.shape[2] // 2]  # one copy of the doubled x axis
    if periodic:
        return np.ascontiguousarray(table.sum(axis=(0, 2))[None, :])
    out = np.zeros((ly, 4))
    for jb in range(ly):
        out[jb] = table[jb::ly].sum(axis=(0, 2))
    return out


@numba.njit(inline="always", **JIT_OPTIONS)
def _tab_index(k, l, lx, ly, periodic):  # pragma: no cover - compiled
    """Table row and x offset of the response at block ``k`` to a source at block ``l``."""
    j = k // lx
    jb = l // lx
    t = (j - jb) % ly if periodic else j * ly + jb
    return t, (k - j * lx - (l - jb * lx)) % lx


@numba.njit(**JIT_OPTIONS)
def pair_matrices(idx, lo, count, gpp, mpp, table, mtab, periodic,
                  ly):  # pragma: no cover - compiled
    """The propagator ``gpp`` and its correlation ``mpp`` between the ``count`` sources,
    for the pairs that involve a source from ``lo`` on (``lo = 0``: all of them; a join
    appends its sources after the others and fills only their rows and columns)."""
    lx = table.shape[2] // 2
    for a in range(lo, count):
        ka = idx[a]
        for b in range(a + 1):
            kb = idx[b]
            t, d = _tab_index(ka, kb, lx, ly, periodic)
            u, e = _tab_index(kb, ka, lx, ly, periodic)
            for c in range(4):
                gpp[c, a, b] = table[t, c, d]
                mpp[c, a, b] = mtab[t, c, d]
                gpp[c, b, a] = table[u, c, e]
                mpp[c, b, a] = mtab[u, c, e]


@numba.njit(**JIT_OPTIONS)
def compact_pairs(gone, count, gpp, mpp):  # pragma: no cover - compiled
    """Drop the rows and columns of the ``gone`` sources from ``gpp`` and ``mpp`` in place,
    the others keeping their order (as the source lists are compacted): each kept row's runs
    of kept columns are moved, contiguous copies, the leading block that stays put is not
    touched."""
    na = 0
    for a in range(count):
        if gone[a]:
            continue
        nb = 0
        start = 0
        for b in range(count + 1):
            if b == count or gone[b]:
                run = b - start
                if run and (na != a or nb != start):
                    for c in range(4):
                        for j in range(run):
                            gpp[c, na, nb + j] = gpp[c, a, start + j]
                        for j in range(run):
                            mpp[c, na, nb + j] = mpp[c, a, start + j]
                nb += run
                start = b + 1
        na += 1


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def project_field(fxx, fxy, k, table, periodic, ly):  # pragma: no cover - compiled
    """``Y = sum_i G_ik^T f_i``: the field ``f`` (flat) projected on block ``k``'s column."""
    lx = fxx.size // ly
    jb = k // lx
    ib = k - jb * lx
    yx = 0.0
    yy = 0.0
    for j in range(ly):
        t = (j - jb) % ly if periodic else j * ly + jb
        r0 = table[t, 0, lx - ib:2 * lx - ib]
        r1 = table[t, 1, lx - ib:2 * lx - ib]
        r2 = table[t, 2, lx - ib:2 * lx - ib]
        r3 = table[t, 3, lx - ib:2 * lx - ib]
        base = j * lx
        for i in range(lx):
            fx = fxx[base + i]
            fy = fxy[base + i]
            yx += r0[i] * fx + r2[i] * fy
            yy += r1[i] * fx + r3[i] * fy
    return yx, yy


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _add_norms(out, k, a, gnorm, periodic, ly):  # pragma: no cover - compiled
    """``out += ||G(., k)|| a`` (flat; ``gnorm`` doubled along x)."""
    lx = out.size // ly
    jb = k // lx
    ib = k - jb * lx
    for j in range(ly):
        t = (j - jb) % ly if periodic else j * ly + jb
        row = gnorm[t, lx - ib:2 * lx - ib]
        base = j * lx
        for i in range(lx):
            out[base + i] += row[i] * a


@numba.njit(inline="always", **JIT_OPTIONS)
def _budget(sxx, sxy, inv_tau):  # pragma: no cover - compiled
    """The bound ``a_l`` on a source's accumulated plastic stress over a segment."""
    return (math.sqrt(sxx * sxx + sxy * sxy) + BUDGET_FLOOR) * BUDGET_TIME * inv_tau


@numba.njit(inline="always", **JIT_OPTIONS)
def _first_fire(clock, per_step):  # pragma: no cover - compiled
    """Steps after which a clock run down by ``per_step`` a step fires: the least ``q >= 0``
    with ``(q + 1) per_step >= clock`` (a float holding an integer; inf for ``per_step = 0``).
    """
    if per_step <= 0.0:
        return LATER
    return min(max(math.ceil(clock / per_step) - 1.0, 0.0), LATER)


@numba.njit(fastmath={"contract", "arcp", "nsz"}, **JIT_OPTIONS)
def _rebase_pass(sbar, plastic, inert, sclock, ref, bound, fire, cmin, m, m_new, dto,
                 sigma_y, sigma_uy, inv_x_loc):  # pragma: no cover - compiled
    """New dominating hazards from the bound stresses ``sbar``: every elastic block's
    dominating clock is run down to step ``m`` with its old hazard, and its firing step
    recomputed with the new one, counting steps from ``m_new`` on (``m_new = 0``: a renewed
    segment). Returns the earliest firing step. Branch-free, so that it vectorises."""
    for k in range(sbar.size):
        s = sbar[k]
        live = (plastic[k] == 0) & (inert[k] == 0) & (s > sigma_uy)
        c = max(sclock[k] - (m - ref[k]) * bound[k], 1e-300)
        b = dto * vexp((s - sigma_y) * inv_x_loc) if live else 0.0
        sclock[k] = c
        ref[k] = m_new
        bound[k] = b
        # _first_fire, branch-free (calling it here costs the vectorisation: 4.3 vs 2.8 us)
        f = min(m_new + max(math.ceil(c / b) - 1.0, 0.0), LATER) if live else LATER
        fire[k] = f
    return _chunk_mins(fire, cmin)


@numba.njit(fastmath={"contract", "arcp", "nsz", "nnan", "ninf", "reassoc"}, **JIT_OPTIONS)
def _chunk_min(fire, lo, hi):  # pragma: no cover - compiled
    v = LATER
    for k in range(lo, hi):
        x = fire[k]
        v = x if x < v else v
    return v


@numba.njit(**JIT_OPTIONS)
def _chunk_mins(fire, cmin):  # pragma: no cover - compiled
    """``cmin[c]``: the earliest firing step of chunk ``c`` (``CHUNK`` blocks); returns the
    earliest of all."""
    n = fire.size
    nxt = LATER
    for c in range(cmin.size):
        v = _chunk_min(fire, c * CHUNK, min(n, (c + 1) * CHUNK))
        cmin[c] = v
        nxt = min(nxt, v)
    return nxt


@numba.njit(inline="always", **JIT_OPTIONS)
def _horizon(ext_xx, ext_xy, dt):  # pragma: no cover - compiled
    """Steps in a segment (the drive's share of the bound below ``DRIFT_TOL``) and the
    drive's stress change over them."""
    ext = math.sqrt(ext_xx * ext_xx + ext_xy * ext_xy)
    if ext == 0.0:
        return NO_HORIZON, 0.0, 0.0
    horizon = max(np.int64(1), np.int64(min(1e15, DRIFT_TOL / (ext * dt))))
    return horizon, ext_xx * horizon * dt, ext_xy * horizon * dt


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _shift_pass(base, dxx, dxy):  # pragma: no cover - compiled
    for k in range(base.shape[1]):
        base[0, k] += dxx
        base[1, k] += dxy


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _square_sum(base):  # pragma: no cover - compiled
    """``sum_k |base_k|^2`` (a pass of its own: the bound pass's sums keep their order)."""
    q = 0.0
    for k in range(base.shape[1]):
        q += base[0, k] * base[0, k] + base[1, k] * base[1, k]
    return q


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _bound_pass(base, sbar, dxx, dxy):  # pragma: no cover - compiled
    """``sbar <- max(|base|, |base + drift|)``; returns the sums of the two components and
    of ``|base|^2``."""
    sum_xx = 0.0
    sum_xy = 0.0
    for k in range(sbar.size):
        a = base[0, k]
        b = base[1, k]
        sum_xx += a
        sum_xy += b
        s0 = a * a + b * b
        a += dxx
        b += dxy
        sbar[k] = math.sqrt(max(s0, a * a + b * b))
    return sum_xx, sum_xy, _square_sum(base)


@numba.njit(**JIT_OPTIONS)
def _start_segment(lat, par, drive, seg, cols, norms):  # pragma: no cover
    """Bounds, budgets and dominating clocks of a segment that starts from the field
    ``base`` with the ``count = seg.count[0]`` sources ``idx`` (stresses ``pst``); the clocks
    are first run down to step ``m = seg.step[0]`` of the previous segment (0 for a fresh
    one). (Both read from the segment, not passed: an integer constant passed to a kernel is
    a literal type, compiled as a specialisation of its own, seconds of a first run each.)"""
    count = seg.count[0]
    m = seg.step[0]
    zero = np.int64(0)  # (not a literal: one specialisation of the callees below)
    plastic = lat.plastic
    inert = lat.inert
    base = seg.base
    sclock = seg.sclock
    ref = seg.ref
    fire = seg.fire
    cmin = seg.cmin
    bound = seg.bound
    sbar = seg.sbar
    idx = seg.idx
    gone = seg.gone
    pst = seg.pst
    acc = seg.acc
    budget = seg.budget
    table = cols.table
    periodic = cols.periodic
    ly = cols.ly
    gnorm = norms.gnorm
    dt = par.dt
    inv_tau = par.inv_tau
    sigma_y = par.sigma_y
    sigma_uy = par.sigma_uy
    x_loc = par.x_loc
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    horizon, dxx, dxy = _horizon(ext_xx, ext_xy, dt)
    sum_xx, sum_xy, sum_q = _bound_pass(base, sbar, dxx, dxy)
    for a in range(count):
        gone[a] = 0
        acc[0, a] = 0.0
        acc[1, a] = 0.0
        budget[a] = _budget(pst[0, a], pst[1, a], inv_tau)
        _add_norms(sbar, idx[a], budget[a], gnorm, periodic, ly)
        yx, yy = project_field(base[0], base[1], idx[a], table, periodic, ly)
        seg.proj[0, a] = yx
        seg.proj[1, a] = yy
    seg.next_fire[0] = _rebase_pass(sbar, plastic, inert, sclock, ref, bound, fire, cmin, m,
                                    zero, dt * inv_tau, sigma_y, sigma_uy, 1.0 / x_loc)
    pair_matrices(idx, zero, count, seg.gpp, seg.mpp, table, norms.mtab, periodic, ly)
    n = sbar.size
    seg.mean_xx[0] = seg.ref_xx[0] = sum_xx / n
    seg.mean_xy[0] = seg.ref_xy[0] = sum_xy / n
    seg.energy[0] = seg.ref_energy[0] = sum_q / n * 0.5 * par.inv_mu
    seg.open[0] = 1
    seg.opens[0] += 1
    seg.step[0] = 0
    seg.horizon[0] = horizon
    seg.retired[0] = 0


@numba.njit(**JIT_OPTIONS)
def renew_segment(lat, par, drive, seg, cols, norms):  # pragma: no cover - compiled
    """Start a new segment where the open one stands (same law, fresh bounds), without
    going through the state arrays: the start field becomes the current field, the sources
    start again from zero, the dominating clocks are run down and re-bounded."""
    base = seg.base
    idx = seg.idx
    pst = seg.pst
    acc = seg.acc
    table = cols.table
    periodic = cols.periodic
    ly = cols.ly
    dt = par.dt
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    m = seg.step[0]
    count = seg.count[0]
    _shift_pass(base, ext_xx * m * dt, ext_xy * m * dt)
    add_columns(base[0], base[1], idx, acc[0], acc[1], count, table, periodic, ly)
    for a in range(count):
        k = idx[a]
        base[0, k] = pst[0, a]
        base[1, k] = pst[1, a]
    _start_segment(lat, par, drive, seg, cols, norms)


@numba.njit(**JIT_OPTIONS)
def open_segment(n_max, lat, par, drive, seg, cols, norms):  # pragma: no cover - compiled
    """Start a segment at the current state. Returns False (nothing done) if more than
    ``n_max`` blocks are plastic."""
    sxx = lat.sxx
    sxy = lat.sxy
    plastic = lat.plastic
    clock = lat.clock
    base = seg.base
    sclock = seg.sclock
    ref = seg.ref
    bound = seg.bound
    idx = seg.idx
    pst = seg.pst
    count = 0
    for k in range(sxx.size):
        if plastic[k]:
            if count == n_max:
                return False
            idx[count] = k
            pst[0, count] = sxx[k]
            pst[1, count] = sxy[k]
            count += 1
    for k in range(sxx.size):  # (loops, not slice copies: the kernels run without NRT)
        base[0, k] = sxx[k]
        base[1, k] = sxy[k]
        sclock[k] = clock[k]
        bound[k] = 0.0
        ref[k] = 0
    seg.count[0] = count
    seg.step[0] = 0
    _start_segment(lat, par, drive, seg, cols, norms)
    return True


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _drift_pass(sxx, sxy, base, ext_xx, ext_xy, t):  # pragma: no cover - compiled
    for k in range(sxx.size):
        sxx[k] = base[0, k] + ext_xx * t
        sxy[k] = base[1, k] + ext_xy * t


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _clock_pass(clock, plastic, sclock, ref, bound, m):  # pragma: no cover - compiled
    """Remaining clocks of the elastic blocks after ``m`` steps of the segment."""
    for k in range(clock.size):
        v = max(sclock[k] - (m - ref[k]) * bound[k], 1e-300)
        clock[k] = v if plastic[k] == 0 else clock[k]


@numba.njit(**JIT_OPTIONS)
def peek_segment(lat, par, drive, seg, cols):  # pragma: no cover - compiled
    """Write the current state of an open segment into the state arrays (stresses of every
    block, remaining clocks of the elastic ones); the segment itself is not changed."""
    sxx = lat.sxx
    sxy = lat.sxy
    plastic = lat.plastic
    clock = lat.clock
    base = seg.base
    sclock = seg.sclock
    ref = seg.ref
    bound = seg.bound
    idx = seg.idx
    pst = seg.pst
    acc = seg.acc
    table = cols.table
    periodic = cols.periodic
    ly = cols.ly
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    dt = par.dt
    m = seg.step[0]
    _drift_pass(sxx, sxy, base, ext_xx, ext_xy, m * dt)
    count = seg.count[0]
    add_columns(sxx, sxy, idx, acc[0], acc[1], count, table, periodic, ly)
    for a in range(count):
        k = idx[a]
        sxx[k] = pst[0, a]
        sxy[k] = pst[1, a]
    _clock_pass(clock, plastic, sclock, ref, bound, m)


@numba.njit(inline="always", **JIT_OPTIONS)
def _lazy_stress(k, t, base, idx, acc, count, table, periodic, ly, lx, ext_xx,
                 ext_xy):  # pragma: no cover - compiled
    """Stress of block ``k`` at segment time ``t`` from the linear formula."""
    vxx = base[0, k] + ext_xx * t
    vxy = base[1, k] + ext_xy * t
    for a in range(count):
        r, d = _tab_index(k, idx[a], lx, ly, periodic)
        vxx += table[r, 0, d] * acc[0, a] + table[r, 1, d] * acc[1, a]
        vxy += table[r, 2, d] * acc[0, a] + table[r, 3, d] * acc[1, a]
    return vxx, vxy


