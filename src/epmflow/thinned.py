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
:mod:`epmflow.stepping`). The plastic blocks' stresses are stepped explicitly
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

Scope: protocols without per-step observers (simple shear at imposed rate or stress); the
channel's observers need every block every step. Random numbers: two pool values per firing
of a dominating clock, one per recovery. Tests: ``tests/test_thinned.py`` (the lazy field
against dense steps and against a replay of the switches with FFT steps, activation-time
laws, the steady state, independence of the chunking, restarts in ``tests/test_io.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .dynamics import _FAST, _JIT, record_yield, vexp
from .stepping import MAX_TABLE_BYTES, add_columns

__all__ = ["Segment", "auto_thinned_max", "thinned_steps", "peek_segment", "DRIFT_TOL",
           "BUDGET_TIME", "BUDGET_FLOOR"]

DRIFT_TOL = 0.005
BUDGET_TIME = 1.0
BUDGET_FLOOR = 0.05
NEVER = 1 << 60  # a horizon that never comes
LATER = 1e300  # a firing step that never comes (finite: the minima are taken with fastmath)
MAX_CAP = 1024
RETIRED_MAX = 6  # recovered sources folded into a segment's start field before it is renewed
CHUNK = 64  # blocks per chunk of the firing steps' running minima

# ints: segment integers; flts: segment floats
OPEN, STEP, HORIZON, COUNT, VIOLATIONS, OPENS, FIRINGS, INCREMENTAL, RETIRED = range(9)
N_INTS = 9
# flts: lattice means of sigma_xx, sigma_xy (running, and the drive-only reference), and the
# next firing step (a float holding an integer; inf for none)
N_FLTS = 5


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


class Segment:
    """The bookkeeping of a thinned segment (arrays used in place by the kernels).

    ``n_max`` is the most plastic blocks a segment follows (beyond, dense steps take over;
    at most the lattice and ``MAX_CAP``, as :class:`~epmflow.run.Simulation` clamps it); its
    list of sources holds up to ``4 n_max`` entries, at most ``MAX_CAP``."""

    FIELDS = ("base", "sclock", "ref", "fire", "bound", "sbar", "idx", "pst", "acc",
              "budget", "ints", "flts")  # cmin and gpp follow from them

    def __init__(self, table, periodic: bool, ly: int, lx: int, n_max: int):
        n = ly * lx
        self.table = table  # the sparse step's, doubled along x (see SparseKernel)
        self.periodic = periodic
        self.ly = ly
        cap = max(1, min(4 * n_max, n, MAX_CAP))
        self.gnorm = _block_norms(table)
        self.colsum = _column_sums(table, periodic, ly)
        self.base = np.zeros((2, n))
        self.sclock = np.zeros(n)
        self.ref = np.zeros(n, dtype=np.int64)
        self.fire = np.full(n, LATER)
        self.cmin = np.full((n + CHUNK - 1) // CHUNK, LATER)
        self.bound = np.zeros(n)
        self.sbar = np.zeros(n)
        self.idx = np.zeros(cap, dtype=np.int64)
        self.gone = np.zeros(cap, dtype=np.uint8)  # scratch: sources recovering this step
        self.pst = np.zeros((2, cap))
        self.acc = np.zeros((2, cap))
        self.budget = np.zeros(cap)
        self.gpp = np.zeros((4, cap, cap))
        self.ints = np.zeros(N_INTS, dtype=np.int64)
        self.flts = np.zeros(N_FLTS)
        self.cand = np.zeros(n, dtype=np.int64)
        self.work = np.zeros((4, cap))

    @property
    def open(self) -> bool:
        return bool(self.ints[OPEN])

    @property
    def violations(self) -> int:
        """Evaluated rates found above their bound (0 unless the bound is wrong)."""
        return int(self.ints[VIOLATIONS])

    def counters(self) -> dict[str, int]:
        """Segments opened, firings of dominating clocks, switches taken without a new
        segment."""
        return {"segments": int(self.ints[OPENS]), "firings": int(self.ints[FIRINGS]),
                "incremental_switches": int(self.ints[INCREMENTAL])}

    def get_state(self) -> dict[str, np.ndarray] | None:
        """The arrays to checkpoint (None when no segment is open)."""
        if not self.open:
            return None
        return {name: getattr(self, name).copy() for name in self.FIELDS}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for name in self.FIELDS:
            getattr(self, name)[...] = state[name]
        _pair_matrix(self.idx, int(self.ints[COUNT]), self.gpp, self.table, self.periodic,
                     self.ly)
        _chunk_mins(self.fire, self.cmin)

    def args(self):
        """The arrays the kernels take, in their order."""
        return (self.base, self.sclock, self.ref, self.fire, self.cmin, self.bound, self.sbar,
                self.idx, self.gone, self.pst, self.acc, self.budget, self.gpp, self.ints,
                self.flts, self.cand, self.work, self.table, self.gnorm, self.colsum,
                self.periodic, self.ly)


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
        return NEVER, 0.0, 0.0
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
def _start_segment(count, m, plastic, inert, base, sclock, ref, fire, cmin, bound, sbar, idx,
                   gone, pst, acc, budget, gpp, ints, flts, table, gnorm, periodic, ly, ext_xx,
                   ext_xy, dt, inv_tau, sigma_y, sigma_uy, x_loc):  # pragma: no cover
    """Bounds, budgets and dominating clocks of a segment that starts from the field
    ``base`` with the ``count`` sources ``idx`` (stresses ``pst``); the clocks are first run
    down to step ``m`` of the previous segment (0 for a fresh one)."""
    horizon, dxx, dxy = _horizon(ext_xx, ext_xy, dt)
    sum_xx, sum_xy = _bound_pass(base, sbar, dxx, dxy)
    for a in range(count):
        gone[a] = 0
        acc[0, a] = 0.0
        acc[1, a] = 0.0
        budget[a] = _budget(pst[0, a], pst[1, a], inv_tau)
        _add_norms(sbar, idx[a], budget[a], gnorm, periodic, ly)
    flts[4] = _rebase_pass(sbar, plastic, inert, sclock, ref, bound, fire, cmin, m, 0,
                           dt * inv_tau, sigma_y, sigma_uy, 1.0 / x_loc)
    _pair_matrix(idx, count, gpp, table, periodic, ly)
    n = sbar.size
    flts[0] = flts[2] = sum_xx / n
    flts[1] = flts[3] = sum_xy / n
    ints[OPEN] = 1
    ints[OPENS] += 1
    ints[STEP] = 0
    ints[HORIZON] = horizon
    ints[COUNT] = count
    ints[RETIRED] = 0


@numba.njit(**_JIT)
def renew_segment(plastic, inert, base, sclock, ref, fire, cmin, bound, sbar, idx, gone, pst,
                  acc, budget, gpp, ints, flts, table, gnorm, periodic, ly, ext_xx, ext_xy, dt,
                  inv_tau, sigma_y, sigma_uy, x_loc):  # pragma: no cover - compiled
    """Start a new segment where the open one stands (same law, fresh bounds), without
    going through the state arrays: the start field becomes the current field, the sources
    start again from zero, the dominating clocks are run down and re-bounded."""
    m = ints[STEP]
    count = ints[COUNT]
    _shift_pass(base, ext_xx * m * dt, ext_xy * m * dt)
    add_columns(base[0], base[1], idx, acc[0], acc[1], count, table, periodic, ly)
    for a in range(count):
        k = idx[a]
        base[0, k] = pst[0, a]
        base[1, k] = pst[1, a]
    _start_segment(count, m, plastic, inert, base, sclock, ref, fire, cmin, bound, sbar, idx,
                   gone, pst, acc, budget, gpp, ints, flts, table, gnorm, periodic, ly, ext_xx,
                   ext_xy, dt, inv_tau, sigma_y, sigma_uy, x_loc)


@numba.njit(**_JIT)
def open_segment(n_max, sxx, sxy, plastic, inert, clock, base, sclock, ref, fire, cmin, bound,
                 sbar, idx, gone, pst, acc, budget, gpp, ints, flts, cand, work, table, gnorm,
                 colsum, periodic, ly, ext_xx, ext_xy, dt, inv_tau, sigma_y, sigma_uy,
                 x_loc):  # pragma: no cover - compiled
    """Start a segment at the current state. Returns False (nothing done) if more than
    ``n_max`` blocks are plastic."""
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
    _start_segment(count, 0, plastic, inert, base, sclock, ref, fire, cmin, bound, sbar, idx,
                   gone, pst, acc, budget, gpp, ints, flts, table, gnorm, periodic, ly, ext_xx,
                   ext_xy, dt, inv_tau, sigma_y, sigma_uy, x_loc)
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
def peek_segment(sxx, sxy, plastic, clock, base, sclock, ref, fire, cmin, bound, sbar, idx, gone,
                 pst, acc, budget, gpp, ints, flts, cand, work, table, gnorm, colsum,
                 periodic, ly, ext_xx, ext_xy, dt):  # pragma: no cover - compiled
    """Write the current state of an open segment into the state arrays (stresses of every
    block, remaining clocks of the elastic ones); the segment itself is not changed."""
    m = ints[STEP]
    _drift_pass(sxx, sxy, base, ext_xx, ext_xy, m * dt)
    count = ints[COUNT]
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
def thinned_steps(max_steps, n_max, sxx, sxy, plastic, inert, clock, n_plastic, base, sclock,
                  ref, fire, cmin, bound, sbar, idx, gone, pst, acc, budget, gpp, ints, flts,
                  cand,
                  work, table, gnorm, colsum, periodic, ly, ext_xx, ext_xy, dt, inv_tau,
                  inv_mu, sigma_y, sigma_uy, x_loc, x_res, pool, cursor, reserve, stats,
                  yield_stats, strain, imposed, imposed_rate):  # pragma: no cover - compiled
    """Up to ``max_steps`` steps by thinned segments (flat state arrays, in place).

    Stops early when more than ``n_max`` blocks are plastic (the segment is then closed, for
    the dense path to take over) or when fewer than ``reserve`` pool values are left (the
    segment stays open). ``stats``, ``yield_stats`` and ``strain`` (1,) accumulate as in
    :func:`epmflow.dynamics.euler_update`. Returns ``(steps, n_plastic)``."""
    n = sxx.size
    lx = n // ly
    cap = idx.size
    inv_n = 1.0 / n
    inv_x_loc = 1.0 / x_loc
    inv_x_res = 1.0 / x_res
    dto = dt * inv_tau
    done = 0
    while done < max_steps:
        if ints[OPEN] == 0:
            if not open_segment(n_max, sxx, sxy, plastic, inert, clock, base, sclock, ref,
                                fire, cmin, bound, sbar, idx, gone, pst, acc, budget, gpp,
                                ints,
                                flts, cand, work, table, gnorm, colsum, periodic, ly, ext_xx,
                                ext_xy, dt, inv_tau, sigma_y, sigma_uy, x_loc):
                break
        if pool.size - cursor[0] < reserve:
            break
        m = ints[STEP]
        count = ints[COUNT]
        horizon = ints[HORIZON]
        # the bound holds for step m only inside the horizon and the budgets
        ok = m < horizon
        for a in range(count):  # (frozen sources too: their last step may have overrun)
            if acc[0, a] * acc[0, a] + acc[1, a] * acc[1, a] > budget[a] * budget[a]:
                ok = False
        if not ok:
            renew_segment(plastic, inert, base, sclock, ref, fire, cmin, bound, sbar, idx, gone,
                          pst, acc, budget, gpp, ints, flts, table, gnorm, periodic, ly, ext_xx,
                          ext_xy, dt, inv_tau, sigma_y, sigma_uy, x_loc)
            continue
        nxt = flts[4]
        if count == 0 and nxt > m:
            # nothing plastic, no firing before step nxt: the drive alone (step by step, so
            # that the sums do not depend on where calls end)
            k = min(min(nxt, horizon) - m, max_steps - done)
            k = np.int64(k)
            for q in range(m + 1, m + k + 1):
                stats[0] += 1.0
                stats[1] += flts[2] + q * dt * ext_xx
                stats[2] += flts[3] + q * dt * ext_xy
                strain[0] += dt * imposed_rate
            flts[0] = flts[2] + (m + k) * dt * ext_xx
            flts[1] = flts[3] + (m + k) * dt * ext_xy
            ints[STEP] = m + k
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
                    ints[VIOLATIONS] += 1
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
            ints[FIRINGS] += nc
            nxt = LATER
            for ci in range(cmin.size):
                if cmin[ci] == m:
                    cmin[ci] = _chunk_min(fire, ci * CHUNK, min(n, (ci + 1) * CHUNK))
                nxt = min(nxt, cmin[ci])
            flts[4] = nxt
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
            r = 0 if periodic else idx[a] // lx
            dmx += colsum[r, 0] * sx + colsum[r, 1] * sy
            dmy += colsum[r, 2] * sx + colsum[r, 3] * sy
            acc[0, a] += dt * sx
            acc[1, a] += dt * sy
            pst[0, a] += dt * (ext_xx + work[0, a])
            pst[1, a] += dt * (ext_xy + work[1, a])
        if count:
            flts[0] += dt * (ext_xx + dmx * inv_n)
            flts[1] += dt * (ext_xy + dmy * inv_n)
        else:  # the same expression as in the skip above
            flts[0] = flts[2] + (m + 1) * dt * ext_xx
            flts[1] = flts[3] + (m + 1) * dt * ext_xy
        m1 = m + 1
        ints[STEP] = m1
        pl_rate = pl_xy * inv_n * inv_tau * inv_mu
        stats[0] += 1.0
        stats[1] += flts[0]
        stats[2] += flts[1]
        stats[4] += pl_rate
        if recoveries or yields:
            n_after = n_plastic + yields - recoveries
            if count + yields > cap or n_after > n_max:
                # end of the segment: the field at the end of the step, then the switches
                peek_segment(sxx, sxy, plastic, clock, base, sclock, ref, fire, cmin, bound, sbar,
                             idx, gone, pst, acc, budget, gpp, ints, flts, cand, work, table,
                             gnorm, colsum, periodic, ly, ext_xx, ext_xy, dt)
                ints[OPEN] = 0
                for q in range(nc):
                    k = cand[q]
                    if k >= 0:
                        plastic[k] = 1
                        clock[k] = sclock[k]
                        record_yield(yield_stats, k // lx, sxx[k], sxy[k])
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
                ints[INCREMENTAL] += recoveries + yields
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
                    ints[RETIRED] += nrec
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
                        record_yield(yield_stats, k // lx, vxx, vxy)
                        _add_norms(sbar, k, budget[a], gnorm, periodic, ly)
                ints[COUNT] = count
                _pair_matrix(idx, count, gpp, table, periodic, ly)
                if count == 0:  # the drive alone from here: the reference for the means
                    flts[2] = flts[0] - m1 * dt * ext_xx
                    flts[3] = flts[1] - m1 * dt * ext_xy
                if overrun or ints[RETIRED] > RETIRED_MAX:  # fresh bounds
                    renew_segment(plastic, inert, base, sclock, ref, fire, cmin, bound, sbar,
                                  idx, gone, pst, acc, budget, gpp, ints, flts, table, gnorm,
                                  periodic, ly, ext_xx, ext_xy, dt, inv_tau, sigma_y, sigma_uy,
                                  x_loc)
                elif yields:
                    flts[4] = _rebase_pass(sbar, plastic, inert, sclock, ref, bound, fire, cmin,
                                           m1, m1, dto, sigma_y, sigma_uy, inv_x_loc)
                else:
                    nxt = flts[4]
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
                    flts[4] = nxt
            n_plastic = n_after
        stats[3] += n_plastic * inv_n
        strain[0] += dt * (imposed_rate if imposed else pl_rate)
        done += 1
    return done, n_plastic
