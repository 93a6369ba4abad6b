r"""Thinned steps: the dense step's Markov chain at a cost set by the plastic blocks alone.

At low shear rates (and in quiet periods of any run) only a handful of blocks are plastic.
Their stresses must be followed step by step, but every other block only receives the
propagator's far field, and only its *yield rate* ever needs that stress. A thinned segment
follows the few plastic blocks exactly and leaves the elastic ones lazy, with their switches
drawn by Poisson thinning against a bound of their rate. The result is the same Markov chain
as dense stepping (the same law, not the same trajectory), with a cost per step of
``O(n_plastic^2)`` and ``O(N n_plastic)`` only at the ends of segments.

Linearity
---------
A segment starts at step ``k0`` from the field ``sigma(t_k0)`` with the list ``P`` of its
sources (the plastic blocks). The explicit Euler step is linear in the sources, so every block
obeys, exactly in exact arithmetic,

.. math::

    \sigma_i(t_m) = \sigma_i(t_{k0}) + \dot\Sigma^{\rm ext} (t_m - t_{k0})
                    + \sum_{l \in P} G_{il} A_l(m), \qquad
    A_l(m) = \sum_{k0 \le k < m} dt\, n_l(t_k) \sigma_l(t_k) / \tau,

with ``G_il`` the real-space propagator (the sparse step's columns, see
:mod:`epmflow.steppers.sparse`). The plastic blocks' stresses are stepped explicitly
(``sigma_P += dt (ext + G_PP s_P)``, ``O(n_p^2)``); any other block's stress is evaluated from
the formula only when it is needed (``O(n_p)``), and the whole field at the end of the segment
(``O(N n_p)``). Switches do not end a segment: a block that yields joins ``P`` with ``A = 0``;
a block that recovers stops accumulating, and its (now constant) column ``G_{.l} A_l`` is
folded into the start field (``O(N)``).

Thinning (why the switches are exact)
-------------------------------------
Dense stepping switches an elastic block in step ``m`` with probability
``p_m = 1 - exp(-l(sigma_i(t_m)) dt)``. Suppose ``l(sigma_i(t_m)) <= Lbar_i`` for every step of
the segment. Let a *dominating* chain fire with probability ``pbar = 1 - exp(-Lbar_i dt)`` per
step (the block's exponential clock run down by ``Lbar_i dt`` per step) and accept a firing in
step ``m`` with probability ``p_m / pbar``. Given the past, the block then switches in step
``m`` with probability ``pbar (p_m / pbar) = p_m``, independently of everything else: the same
chain (Lewis-Shedler thinning, in discrete time). The firing steps of the dominating chain are
known in advance (``ceil(clock / (Lbar dt))``), so nothing is done for a block until its
firing step; only then is its stress evaluated and the acceptance drawn. A rejected firing
draws a fresh clock (memorylessness). Whenever a bound changes (a new source, a new segment),
the block's dominating clock is first run down by what the old chain consumed: the remainder is
again an Exp(1) threshold independent of the past, so the new chain may start from it; the same
holds when the run leaves thinned steps for dense ones. Plastic blocks' recoveries are run
exactly, as in the dense step (their clocks run down by ``e(sigma) dt`` every step).

The bound
---------
``Lbar_i = l(Sbar_i)`` with (triangle inequality and convexity of the norm in ``t``)

.. math::

    |\sigma_i(t_m)| \le \bar S_i = \max(|\sigma_i(t_{k0})|,
        |\sigma_i(t_{k0}) + \dot\Sigma^{\rm ext} H dt|) + \sum_{l} \|G_{il}\| a_l,

the sum over every source the segment has held, valid while ``m - k0 <= H`` and
``|A_l(m)| <= a_l`` for every ``l`` (``||G_il||`` the spectral norm of the 2 x 2 block). The
segment checks both at the start of every step, and a recovering block's last step, and is
renewed (fresh start field, fresh bounds) before a step that would break them; it is also
renewed after ``RETIRED_MAX`` recoveries, whose budgets still inflate the bounds. A yielding
block adds its term to every ``Sbar_i`` (``O(N)``); a recovered block gets the bound of its
own stress plus the budgets still running. Choices (they change only the cost, never the law):
the horizon ``H`` keeps the drive's share ``|Sigma_ext_dot| H dt`` below ``DRIFT_TOL``; the
budgets are ``a_l = (|sigma_l| + BUDGET_FLOOR) BUDGET_TIME / tau`` (``BUDGET_TIME = 1``, the
length of an event). With no plastic block the segment jumps straight to the next firing step
(this replaces the event-driven jump and needs no quadrature; with a constant drive the bound
is the rate itself and the first firing is the dense step's activation).

Determinism and restarts
------------------------
A segment's bookkeeping (its start stresses, accumulated sources, bounds, dominating clocks and
firing steps) lives in the :class:`Segment` beside the state and is checkpointed with it, so a
segment does not end where a call or a run ends: the same seed gives the same trajectory
whatever the chunking, and a restart continues bit for bit. Between calls the
:class:`~epmflow.dynamics.State` is kept current (stresses evaluated, elastic clocks set to
their remaining values), so it is always a complete state from which dense stepping, or a new
Simulation, may continue.

Drives: a segment assumes the drive constant. The stepper takes at most ``drive.steps`` steps
(the steps before a time-dependent drive changes) and closes the segment at a change, so the
next one starts with the new drive (the clocks carry over: memorylessness); it leaves drives
that change more often than every :data:`~epmflow.steppers.base.MIN_STRETCH` steps
(oscillatory shear) to the dense and sparse steps.

Scope: protocols without step hooks (simple shear at imposed rate or stress, start-up,
relaxation; convection is done inside the segments, which end before every shift of a row);
the channel's hooks need every block every step. Random numbers: two pool values per firing
of a dominating clock, one per recovery. Tests: ``tests/test_thinned.py`` (the lazy field
against dense steps and against a replay of the switches with FFT steps, activation-time
laws, the steady state, independence of the chunking, restarts in ``tests/test_io.py``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..dynamics import _FAST, _JIT, Drive, compiled, plastic_source, record_yield, vexp
from ..hooks.convection import Streamlines, line_velocity, roll_lattice_row, streamline_coefficients
from .base import MIN_STRETCH, Stepper, varies
from .sparse import MAX_TABLE_BYTES, SparseKernel, add_columns

__all__ = ["ThinnedStepper", "Segment", "Norms", "auto_thinned_max", "thinned_steps",
           "peek_segment", "DRIFT_TOL", "BUDGET_TIME", "BUDGET_FLOOR"]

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
    """What the bounds need of the propagator columns."""

    gnorm: np.ndarray  # (n_tab, 2 lx): spectral norms of the 2 x 2 blocks, doubled along x
    colsum: np.ndarray  # (rows, 4): each column summed over the lattice (periodic: 1 row)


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
    work: np.ndarray  # (4, cap) scratch: responses and sources of a step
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
            cand=np.zeros(n, dtype=np.int64), work=np.zeros((4, cap)),
            open=i1(), step=i1(), horizon=i1(), count=i1(), violations=i1(), opens=i1(),
            firings=i1(), incremental=i1(), retired=i1(),
            mean_xx=f1(), mean_xy=f1(), ref_xx=f1(), ref_xy=f1(), next_fire=f1())


# what a checkpoint keeps of an open segment (cmin and gpp follow from them; the rest is
# scratch or counters)
SEGMENT_STATE = ("base", "sclock", "ref", "fire", "bound", "sbar", "idx", "pst", "acc",
                 "budget", "open", "step", "horizon", "count", "violations", "opens",
                 "firings", "incremental", "retired", "mean_xx", "mean_xy", "ref_xx",
                 "ref_xy", "next_fire")


def _block_norms(table: np.ndarray) -> np.ndarray:
    """Spectral norms of the 2 x 2 blocks ``table[t, :, d]``: shape (n_tab, 2 lx), doubled
    along x like the table."""
    a, b, c, d = (table[:, k, :] for k in range(4))
    fro2 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))
    # a hair above the exact norm, so that round-off never makes the bound too small
    return np.sqrt(0.5 * (fro2 + disc)) * (1.0 + 1e-12) + 1e-300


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


@numba.njit(inline="always", **_JIT)
def _tab_index(k, l, lx, ly, periodic):  # pragma: no cover - compiled
    """Table row and x offset of the response at block ``k`` to a source at block ``l``."""
    j = k // lx
    jb = l // lx
    t = (j - jb) % ly if periodic else j * ly + jb
    return t, (k - j * lx - (l - jb * lx)) % lx


@numba.njit(**_JIT)
def _pair_matrix(idx, count, gpp, table, periodic, ly):  # pragma: no cover - compiled
    lx = table.shape[2] // 2
    for a in range(count):
        for b in range(count):
            t, d = _tab_index(idx[a], idx[b], lx, ly, periodic)
            for c in range(4):
                gpp[c, a, b] = table[t, c, d]


@numba.njit(fastmath=_FAST, **_JIT)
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


@numba.njit(inline="always", **_JIT)
def _budget(sxx, sxy, inv_tau):  # pragma: no cover - compiled
    """The bound ``a_l`` on a source's accumulated plastic stress over a segment."""
    return (math.sqrt(sxx * sxx + sxy * sxy) + BUDGET_FLOOR) * BUDGET_TIME * inv_tau


@numba.njit(inline="always", **_JIT)
def _first_fire(clock, per_step):  # pragma: no cover - compiled
    """Steps after which a clock run down by ``per_step`` a step fires: the least ``q >= 0``
    with ``(q + 1) per_step >= clock`` (a float holding an integer; inf for ``per_step = 0``).
    """
    if per_step <= 0.0:
        return LATER
    return min(max(math.ceil(clock / per_step) - 1.0, 0.0), LATER)


@numba.njit(fastmath={"contract", "arcp", "nsz"}, **_JIT)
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


@numba.njit(fastmath={"contract", "arcp", "nsz", "nnan", "ninf", "reassoc"}, **_JIT)
def _chunk_min(fire, lo, hi):  # pragma: no cover - compiled
    v = LATER
    for k in range(lo, hi):
        x = fire[k]
        v = x if x < v else v
    return v


@numba.njit(**_JIT)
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


@numba.njit(inline="always", **_JIT)
def _horizon(ext_xx, ext_xy, dt):  # pragma: no cover - compiled
    """Steps in a segment (the drive's share of the bound below ``DRIFT_TOL``) and the
    drive's stress change over them."""
    ext = math.sqrt(ext_xx * ext_xx + ext_xy * ext_xy)
    if ext == 0.0:
        return NO_HORIZON, 0.0, 0.0
    horizon = max(np.int64(1), np.int64(min(1e15, DRIFT_TOL / (ext * dt))))
    return horizon, ext_xx * horizon * dt, ext_xy * horizon * dt


@numba.njit(fastmath=_FAST, **_JIT)
def _shift_pass(base, dxx, dxy):  # pragma: no cover - compiled
    for k in range(base.shape[1]):
        base[0, k] += dxx
        base[1, k] += dxy


@numba.njit(fastmath=_FAST, **_JIT)
def _bound_pass(base, sbar, dxx, dxy):  # pragma: no cover - compiled
    """``sbar <- max(|base|, |base + drift|)``; returns the sums of the two components."""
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
    return sum_xx, sum_xy


@numba.njit(**_JIT)
def _start_segment(count, m, lat, par, drive, seg, cols, norms):  # pragma: no cover
    """Bounds, budgets and dominating clocks of a segment that starts from the field
    ``base`` with the ``count`` sources ``idx`` (stresses ``pst``); the clocks are first run
    down to step ``m`` of the previous segment (0 for a fresh one)."""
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
    gpp = seg.gpp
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
    sum_xx, sum_xy = _bound_pass(base, sbar, dxx, dxy)
    for a in range(count):
        gone[a] = 0
        acc[0, a] = 0.0
        acc[1, a] = 0.0
        budget[a] = _budget(pst[0, a], pst[1, a], inv_tau)
        _add_norms(sbar, idx[a], budget[a], gnorm, periodic, ly)
    seg.next_fire[0] = _rebase_pass(sbar, plastic, inert, sclock, ref, bound, fire, cmin, m, 0,
                           dt * inv_tau, sigma_y, sigma_uy, 1.0 / x_loc)
    _pair_matrix(idx, count, gpp, table, periodic, ly)
    n = sbar.size
    seg.mean_xx[0] = seg.ref_xx[0] = sum_xx / n
    seg.mean_xy[0] = seg.ref_xy[0] = sum_xy / n
    seg.open[0] = 1
    seg.opens[0] += 1
    seg.step[0] = 0
    seg.horizon[0] = horizon
    seg.count[0] = count
    seg.retired[0] = 0


@numba.njit(**_JIT)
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
    _start_segment(count, m, lat, par, drive, seg, cols, norms)


@numba.njit(**_JIT)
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
    base[0] = sxx
    base[1] = sxy
    sclock[:] = clock
    bound[:] = 0.0
    ref[:] = 0
    _start_segment(count, 0, lat, par, drive, seg, cols, norms)
    return True


@numba.njit(fastmath=_FAST, **_JIT)
def _drift_pass(sxx, sxy, base, ext_xx, ext_xy, t):  # pragma: no cover - compiled
    for k in range(sxx.size):
        sxx[k] = base[0, k] + ext_xx * t
        sxy[k] = base[1, k] + ext_xy * t


@numba.njit(fastmath=_FAST, **_JIT)
def _clock_pass(clock, plastic, sclock, ref, bound, m):  # pragma: no cover - compiled
    """Remaining clocks of the elastic blocks after ``m`` steps of the segment."""
    for k in range(clock.size):
        v = max(sclock[k] - (m - ref[k]) * bound[k], 1e-300)
        clock[k] = v if plastic[k] == 0 else clock[k]


@numba.njit(**_JIT)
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


@numba.njit(inline="always", **_JIT)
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


@numba.njit(fastmath=_FAST, **_JIT)
def thinned_steps(max_steps, n_max, lat, par, drive, draws, tot, seg, cols, norms, strain,
                  n_plastic, conv, step0):  # pragma: no cover - compiled
    """Up to ``max_steps`` steps by thinned segments (flat state arrays, in place).

    Stops early when more than ``n_max`` blocks are plastic (the segment is then closed, for
    the dense path to take over) or when fewer than ``reserve`` pool values are left (the
    segment stays open). ``tot`` (:class:`~epmflow.dynamics.Totals`) and ``strain`` (1,)
    accumulate as in :func:`epmflow.dynamics.euler_update`. With ``conv.enabled`` the rows
    are convected after every step as :class:`~epmflow.hooks.convection.ShearConvection`
    does (``step0``: the lattice's step count at the start of the call); a segment ends
    before a shift. Returns ``(steps, n_plastic)``."""
    sxx = lat.sxx
    sxy = lat.sxy
    plastic = lat.plastic
    inert = lat.inert
    clock = lat.clock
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
    gpp = seg.gpp
    cand = seg.cand
    work = seg.work
    table = cols.table
    periodic = cols.periodic
    ly = cols.ly
    gnorm = norms.gnorm
    colsum = norms.colsum
    dt = par.dt
    inv_tau = par.inv_tau
    sigma_y = par.sigma_y
    sigma_uy = par.sigma_uy
    x_loc = par.x_loc
    inv_mu = par.inv_mu
    x_res = par.x_res
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    imposed = drive.imposed
    imposed_rate = drive.imposed_rate
    pool = draws.values
    cursor = draws.cursor
    reserve = draws.reserve
    n = sxx.size
    lx = n // ly
    cap = idx.size
    inv_n = 1.0 / n
    inv_x_loc = 1.0 / x_loc
    inv_x_res = 1.0 / x_res
    dto = dt * inv_tau
    done = 0
    while done < max_steps:
        if seg.open[0] == 0:
            if not open_segment(n_max, lat, par, drive, seg, cols, norms):
                break
        if pool.size - cursor[0] < reserve:
            break
        m = seg.step[0]
        count = seg.count[0]
        horizon = seg.horizon[0]
        # the bound holds for step m only inside the horizon and the budgets
        ok = m < horizon
        for a in range(count):  # (frozen sources too: their last step may have overrun)
            if acc[0, a] * acc[0, a] + acc[1, a] * acc[1, a] > budget[a] * budget[a]:
                ok = False
        if not ok:
            renew_segment(lat, par, drive, seg, cols, norms)
            continue
        nxt = seg.next_fire[0]
        if count == 0 and nxt > m and not conv.enabled:
            # nothing plastic, no firing before step nxt: the drive alone (step by step, so
            # that the sums do not depend on where calls end)
            k = min(min(nxt, horizon) - m, max_steps - done)
            k = np.int64(k)
            for q in range(m + 1, m + k + 1):
                tot.steps[0] += 1.0
                tot.stress_xx[0] += seg.ref_xx[0] + q * dt * ext_xx
                tot.stress_xy[0] += seg.ref_xy[0] + q * dt * ext_xy
                strain[0] += dt * imposed_rate
            seg.mean_xx[0] = seg.ref_xx[0] + (m + k) * dt * ext_xx
            seg.mean_xy[0] = seg.ref_xy[0] + (m + k) * dt * ext_xy
            seg.step[0] = m + k
            done += k
            continue
        # -- one step at offset m: firings of the dominating clocks -----------------------
        t_m = m * dt
        nc = 0
        if nxt == m:
            for ci in range(cmin.size):
                if cmin[ci] == m:
                    for k in range(ci * CHUNK, min(n, (ci + 1) * CHUNK)):
                        if fire[k] == m:
                            cand[nc] = k
                            nc += 1
        c = cursor[0]
        yields = 0
        for q in range(nc):
            k = cand[q]
            vxx, vxy = _lazy_stress(k, t_m, base, idx, acc, count, table, periodic, ly, lx,
                                    ext_xx, ext_xy)
            norm = math.sqrt(vxx * vxx + vxy * vxy)
            b = bound[k]
            e_accept = pool[c]
            fresh = pool[c + 1]
            c += 2
            accept = False
            if norm > sigma_uy:
                r = dto * vexp((norm - sigma_y) * inv_x_loc)
                if r > b * (1.0 + 1e-9):
                    seg.violations[0] += 1
                # accept with probability p / pbar: Exp(1) >= ln(pbar / p)
                accept = e_accept >= math.log(-math.expm1(-b) / -math.expm1(-r))
            sclock[k] = fresh
            ref[k] = m + 1
            if accept:
                fire[k] = LATER
                yields += 1
            else:
                fire[k] = m + 1 + _first_fire(fresh, b)
                cand[q] = -1
        cursor[0] = c
        if nc:
            seg.firings[0] += nc
            nxt = LATER
            for ci in range(cmin.size):
                if cmin[ci] == m:
                    cmin[ci] = _chunk_min(fire, ci * CHUNK, min(n, (ci + 1) * CHUNK))
                nxt = min(nxt, cmin[ci])
            seg.next_fire[0] = nxt
        # recoveries, with the rates at the start of the step
        recoveries = 0
        for a in range(count):
            k = idx[a]
            norm = math.sqrt(pst[0, a] ** 2 + pst[1, a] ** 2)
            v = clock[k] - vexp((sigma_uy - norm) * inv_x_res) * dto
            clock[k] = v
            recoveries += v <= 0.0
        # explicit Euler for the plastic blocks; accumulated sources; lattice means
        for a in range(count):
            work[2, a] = pst[0, a] * inv_tau
            work[3, a] = pst[1, a] * inv_tau
        for a in range(count):
            rx = 0.0
            ry = 0.0
            for b in range(count):
                rx += gpp[0, a, b] * work[2, b] + gpp[1, a, b] * work[3, b]
                ry += gpp[2, a, b] * work[2, b] + gpp[3, a, b] * work[3, b]
            work[0, a] = rx
            work[1, a] = ry
        pl_xy = 0.0
        dmx = 0.0
        dmy = 0.0
        for a in range(count):
            sx = work[2, a]
            sy = work[3, a]
            pl_xy += pst[1, a]
            if conv.enabled:
                conv.rowsum[idx[a] // lx] += pst[1, a]
            r = 0 if periodic else idx[a] // lx
            dmx += colsum[r, 0] * sx + colsum[r, 1] * sy
            dmy += colsum[r, 2] * sx + colsum[r, 3] * sy
            acc[0, a] += dt * sx
            acc[1, a] += dt * sy
            pst[0, a] += dt * (ext_xx + work[0, a])
            pst[1, a] += dt * (ext_xy + work[1, a])
        if count:
            seg.mean_xx[0] += dt * (ext_xx + dmx * inv_n)
            seg.mean_xy[0] += dt * (ext_xy + dmy * inv_n)
        else:  # the same expression as in the skip above
            seg.mean_xx[0] = seg.ref_xx[0] + (m + 1) * dt * ext_xx
            seg.mean_xy[0] = seg.ref_xy[0] + (m + 1) * dt * ext_xy
        m1 = m + 1
        seg.step[0] = m1
        pl_rate = pl_xy * inv_n * inv_tau * inv_mu
        tot.steps[0] += 1.0
        tot.stress_xx[0] += seg.mean_xx[0]
        tot.stress_xy[0] += seg.mean_xy[0]
        tot.plastic_rate[0] += pl_rate
        if recoveries or yields:
            n_after = n_plastic + yields - recoveries
            if count + yields > cap or n_after > n_max:
                # end of the segment: the field at the end of the step, then the switches
                peek_segment(lat, par, drive, seg, cols)
                seg.open[0] = 0
                for q in range(nc):
                    k = cand[q]
                    if k >= 0:
                        plastic[k] = 1
                        clock[k] = sclock[k]
                        record_yield(tot.yield_count, tot.yield_cos, tot.yield_sin,
                                     k // lx, sxx[k], sxy[k])
                c = cursor[0]
                for a in range(count):
                    k = idx[a]
                    if clock[k] <= 0.0:
                        plastic[k] = 0
                        clock[k] = pool[c]
                        c += 1
                cursor[0] = c
            else:
                # the segment goes on: a recovered block's accumulated source is folded into
                # the start field and it gets a bound as an elastic block; yielded blocks join
                # as new sources, which raises every elastic block's bound
                seg.incremental[0] += recoveries + yields
                c = cursor[0]
                rest = (horizon - m1) * dt
                nrec = 0
                overrun = False
                for a in range(count):
                    k = idx[a]
                    if clock[k] <= 0.0:
                        gone[a] = 1
                        plastic[k] = 0
                        clock[k] = pool[c]
                        c += 1
                        # (its last step may have taken it past the budget others rely on)
                        overrun |= acc[0, a] ** 2 + acc[1, a] ** 2 > budget[a] ** 2
                        ax = pst[0, a]
                        ay = pst[1, a]
                        s_now = math.sqrt(ax * ax + ay * ay)
                        s_end = math.sqrt((ax + ext_xx * rest) ** 2 + (ay + ext_xy * rest) ** 2)
                        s = max(s_now, s_end)
                        for b in range(count):
                            if not gone[b]:
                                r, d = _tab_index(k, idx[b], lx, ly, periodic)
                                s += gnorm[r, d] * (budget[b] + math.sqrt(
                                    acc[0, b] ** 2 + acc[1, b] ** 2))
                        sbar[k] = s
                        sclock[k] = clock[k]
                        ref[k] = m1
                        bound[k] = 0.0
                        cand[nc + nrec] = k
                        nrec += 1
                cursor[0] = c
                if nrec:
                    new = 0
                    for a in range(count):
                        if gone[a]:
                            add_columns(base[0], base[1], idx[a:a + 1], acc[0, a:a + 1],
                                        acc[1, a:a + 1], 1, table, periodic, ly)
                            gone[a] = 0
                        else:
                            idx[new] = idx[a]
                            pst[0, new] = pst[0, a]
                            pst[1, new] = pst[1, a]
                            acc[0, new] = acc[0, a]
                            acc[1, new] = acc[1, a]
                            budget[new] = budget[a]
                            new += 1
                    count = new
                    seg.retired[0] += nrec
                for q in range(nc):
                    k = cand[q]
                    if k >= 0:
                        vxx, vxy = _lazy_stress(k, m1 * dt, base, idx, acc, count, table,
                                                periodic, ly, lx, ext_xx, ext_xy)
                        a = count
                        count += 1
                        idx[a] = k
                        pst[0, a] = vxx
                        pst[1, a] = vxy
                        acc[0, a] = 0.0
                        acc[1, a] = 0.0
                        budget[a] = _budget(vxx, vxy, inv_tau)
                        plastic[k] = 1
                        clock[k] = sclock[k]
                        record_yield(tot.yield_count, tot.yield_cos, tot.yield_sin,
                                     k // lx, vxx, vxy)
                        _add_norms(sbar, k, budget[a], gnorm, periodic, ly)
                seg.count[0] = count
                _pair_matrix(idx, count, gpp, table, periodic, ly)
                if count == 0:  # the drive alone from here: the reference for the means
                    seg.ref_xx[0] = seg.mean_xx[0] - m1 * dt * ext_xx
                    seg.ref_xy[0] = seg.mean_xy[0] - m1 * dt * ext_xy
                if overrun or seg.retired[0] > RETIRED_MAX:  # fresh bounds
                    renew_segment(lat, par, drive, seg, cols, norms)
                elif yields:
                    seg.next_fire[0] = _rebase_pass(sbar, plastic, inert, sclock, ref, bound,
                                                    fire, cmin, m1, m1, dto, sigma_y, sigma_uy,
                                                    inv_x_loc)
                else:
                    nxt = seg.next_fire[0]
                    for r in range(nrec):
                        k = cand[nc + r]
                        s = sbar[k]
                        if s > sigma_uy and inert[k] == 0:
                            b = dto * vexp((s - sigma_y) * inv_x_loc)
                            bound[k] = b
                            fire[k] = m1 + _first_fire(sclock[k], b)
                            cmin[k // CHUNK] = min(cmin[k // CHUNK], fire[k])
                            nxt = min(nxt, fire[k])
                        else:
                            fire[k] = LATER
                    seg.next_fire[0] = nxt
            n_plastic = n_after
        tot.plastic_fraction[0] += n_plastic * inv_n
        strain[0] += dt * (imposed_rate if imposed else pl_rate)
        done += 1
        if conv.enabled:
            c = cursor[0]
            cursor[0] = c + _convect(conv, step0 + done, imposed, imposed_rate, dt, pool, c)
            if conv.pending[0]:  # rows to shift: the state, exact, then the shifts
                if seg.open[0]:
                    peek_segment(lat, par, drive, seg, cols)
                    seg.open[0] = 0
                _shift_rows(lat, conv)
    return done, n_plastic


class Convection(NamedTuple):
    """Convection inside thinned steps (the arrays of the ShearConvection hook and the state);
    ``enabled = False`` with empty arrays when the run has none."""

    enabled: bool
    geo: Streamlines
    inv_lx_mu_tau: float
    offset_steps: int
    random_offset: bool
    velocity: np.ndarray  # (ly,)
    line_disp: np.ndarray  # (ly,) the state's streamline displacements
    row_shift: np.ndarray  # (ly,) int64, the state's row shifts
    shift_counts: np.ndarray  # (ly,) the hook's count of shifts
    offset: np.ndarray  # (1,) the common random offset (the state's)
    rowsum: np.ndarray  # (ly,) sum of n sigma_xy at the start of the step, per row
    row_rate: np.ndarray  # (ly,) scratch
    pending: np.ndarray  # (1,) uint8: rows wait to be shifted
    tmp: np.ndarray  # (lx,) scratch
    tmp_u8: np.ndarray  # (lx,) uint8 scratch


@numba.njit(**_JIT)
def _convect(conv, step, imposed, imposed_rate, dt, pool, c):  # pragma: no cover - compiled
    """After the step that ends at lattice step ``step``: the offset redraw (from ``pool[c]``),
    the streamline velocities of the step, the displacements; sets ``conv.pending`` if some
    row must shift. Returns the pool values used (0 or 1)."""
    used = 0
    if step % conv.offset_steps == 0:
        if conv.random_offset:
            conv.offset[0] = -math.expm1(-pool[c])
            used = 1
        else:
            conv.offset[0] = 0.0
    ly = conv.rowsum.size
    mean = 0.0
    for j in range(ly):
        r = conv.rowsum[j] * conv.inv_lx_mu_tau
        conv.row_rate[j] = r
        mean += r
        conv.rowsum[j] = 0.0
    affine = imposed_rate if imposed else mean / ly
    line_velocity(conv.row_rate, conv.geo, affine, conv.velocity)
    pending = False
    off = conv.offset[0]
    for j in range(ly):
        conv.line_disp[j] += conv.velocity[j] * dt
        if np.int64(math.floor(conv.line_disp[j] + off)) != conv.row_shift[j]:
            pending = True
    conv.pending[0] = pending
    return used


@numba.njit(**_JIT)
def _shift_rows(lat, conv):  # pragma: no cover - compiled
    """Shift the rows whose ``floor(line_disp + offset)`` changed (stress, state, clock; the
    propagator's work arrays are rebuilt by the caller once the segment is closed)."""
    ly = conv.rowsum.size
    lx = lat.sxx.size // ly
    off = conv.offset[0]
    for j in range(ly):
        target = np.int64(math.floor(conv.line_disp[j] + off))
        move = target - conv.row_shift[j]
        if move != 0:
            roll_lattice_row(lat, j, lx, move % lx, conv.tmp, conv.tmp_u8)
            conv.row_shift[j] = target
            conv.shift_counts[j] += 1.0
    conv.pending[0] = 0


class ThinnedStepper(Stepper):
    """Thinned segments (statistically exact, lazy far field) up to ``thinned_max`` plastic
    blocks (``run.thinned_max_plastic``; -1: :func:`auto_thinned_max`); see the module
    docstring. The open segment is the stepper's state (checkpointed)."""

    name = "thinned"
    priority = 20

    def __init__(self, sim):
        super().__init__(sim)
        run_cfg = sim.config.run
        ly, lx = sim.shape
        n = ly * lx
        wanted = (run_cfg.thinned_max_plastic if run_cfg.thinned_max_plastic >= 0
                  else auto_thinned_max(ly, lx))
        self.n_max = min(wanted, n, MAX_CAP)  # what a Segment can hold
        self._strain = np.zeros(1)
        self._seg = None
        self._kernels = None
        self._drive = None  # the drive of the open segment
        self._offset = np.zeros(1)
        self._conv_hook = next((h for h in sim.hooks if h.name == "convection"), None)
        self._open = False  # mirrors segment.open[0] (wants() is asked before every step)

    def _convection(self) -> Convection:
        """The convection arguments of the kernel (views of the hook's and the state's)."""
        sim = self.sim
        ly, lx = sim.shape
        hook = self._conv_hook
        st = sim.state
        if hook is None:
            z = np.zeros(0)
            return Convection(False, streamline_coefficients(1, "periodic"), 0.0, 1, False,
                              z, z, np.zeros(0, dtype=np.int64), z, self._offset, z, z,
                              np.zeros(1, dtype=np.uint8), z, np.zeros(0, dtype=np.uint8))
        return Convection(True, hook.geo, hook._inv, hook.offset_steps, hook.random_offset,
                          hook.velocity, st.line_displacement, st.row_shift,
                          hook.shift_counts, self._offset, np.zeros(ly), np.zeros(ly),
                          np.zeros(1, dtype=np.uint8), np.zeros(lx),
                          np.zeros(lx, dtype=np.uint8))

    @classmethod
    def supports(cls, protocol, config) -> bool:
        run_cfg = config.run
        if run_cfg.backend != "cpu" or run_cfg.thinned_max_plastic == 0 or varies(config):
            return False
        if not set(protocol.step_hook_names()) <= {"convection"}:  # it convects itself
            return False
        if run_cfg.thinned_max_plastic > 0:
            return True
        return auto_thinned_max(config.lattice.ly, config.lattice.lx) > 0

    # -- the segment and its compiled kernels (built on first use) ---------------------
    @property
    def segment(self) -> Segment:
        if self._seg is None:
            sim = self.sim
            ker = sim.shared("columns", lambda: SparseKernel(sim.propagator))
            ly, lx = sim.shape
            n = ly * lx
            self._cols = ker.columns
            self._norms = Norms(_block_norms(ker.table), _column_sums(ker.table, ker.periodic,
                                                                       ly))
            self._seg = Segment.empty(n, max(1, min(4 * self.n_max, n, MAX_CAP)))
        return self._seg

    def _bind(self, drive: Drive):
        if self._kernels is None:
            sim = self.sim
            seg = self.segment
            self._conv = self._convection()
            self._kernels = (
                compiled(thinned_steps, 1, 1, sim.lattice, sim.params, drive, sim.draws,
                         sim.acc, seg, self._cols, self._norms, self._strain, 0, self._conv,
                         0),
                compiled(peek_segment, sim.lattice, sim.params, drive, seg, self._cols))
        return self._kernels

    @property
    def open(self) -> bool:
        return self._open

    @property
    def violations(self) -> int:
        """Evaluated rates found above their bound (0 unless the bound is wrong)."""
        return 0 if self._seg is None else int(self._seg.violations[0])

    def counters(self) -> dict[str, int]:
        seg = self._seg
        out = {self.name: self.steps}
        if seg is not None:
            out.update(segments=int(seg.opens[0]), firings=int(seg.firings[0]),
                       incremental_switches=int(seg.incremental[0]))
        return out

    # -- stepping ----------------------------------------------------------------------
    def wants(self, drive: Drive) -> bool:
        return self._open or (self.sim.n_plastic <= self.n_max and drive.steps >= MIN_STRETCH)

    def _close(self, drive: Drive) -> None:
        """Evaluate the open segment into the state and close it (before a new drive)."""
        sim = self.sim
        self._bind(drive)[1](sim.lattice, sim.params, drive, self._seg, self._cols)
        self._seg.open[0] = 0
        self._open = False
        sim.n_plastic = plastic_source(sim.state.stress, sim.state.plastic,
                                       sim.params.inv_tau, sim.propagator.buffer)

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        if self.open and self._drive is not None and drive[:4] != self._drive[:4]:
            self._close(self._drive)  # the segment belongs to another drive
        steps_kernel, _ = self._bind(drive)
        self._drive = drive
        sim.pool.ensure()
        st = sim.state
        seg = self.segment
        self._strain[0] = st.strain
        self._offset[0] = st.convection_offset
        conv = self._conv
        if conv.enabled and conv.line_disp is not st.line_displacement:
            self._conv = conv = self._convection()  # the state was replaced
        limit = min(max_steps, drive.steps)
        k, sim.n_plastic = steps_kernel(limit, self.n_max, sim.lattice, sim.params, drive,
                                        sim.draws, sim.acc, seg, self._cols, self._norms,
                                        self._strain, sim.n_plastic, conv, st.step)
        st.strain = float(self._strain[0])
        st.convection_offset = float(self._offset[0])
        st.step += k
        self.steps += k
        self._open = bool(seg.open[0])
        if not self._open:  # the dense and sparse steps take the source from the buffer
            sim.n_plastic = plastic_source(st.stress, st.plastic, sim.params.inv_tau,
                                           sim.propagator.buffer)
        elif k == drive.steps:  # the drive changes at the next step: a new segment then
            self._close(drive)
        return k

    def end_call(self) -> None:
        if self.open:  # keep the state current between calls
            sim = self.sim
            if self._drive is None:  # restored with an open segment, not advanced since
                self._drive = sim.protocol.drive(sim.state.step)
            self._bind(self._drive)[1](sim.lattice, sim.params, self._drive, self._seg,
                                       self._cols)

    # -- restarts ----------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray] | None:
        """The open segment's arrays (None when none is open)."""
        if not self.open:
            return None
        return {name: getattr(self._seg, name).copy() for name in SEGMENT_STATE}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        seg = self.segment
        for name in SEGMENT_STATE:
            getattr(seg, name)[...] = state[name]
        _pair_matrix(seg.idx, int(seg.count[0]), seg.gpp, self._cols.table,
                     self._cols.periodic, self._cols.ly)
        _chunk_mins(seg.fire, seg.cmin)
        self._open = bool(seg.open[0])
