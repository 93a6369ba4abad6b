r"""Sparse steps: the dense step's trajectory when few blocks are plastic.

The response ``G * s`` is a sum over the plastic blocks of real-space propagator columns:
``R(j, i) = sum_b K(j, j_b, i - i_b) s_b``. The columns are precomputed once from the
propagator itself (unit events on each row at column 0; x translation invariance gives the
others), so the sparse response equals the dense one up to round-off. Periodic geometry: one
kernel ``K(j - j_b, i - i_b)``; channel: one per pair of rows ``(j, j_b)``. Cost per step
``O(n_plastic * N)`` instead of the FFTs' ``O(N log N)``; the switch between the two is at
``run.sparse_max_plastic`` plastic blocks (``-1``: the geometry's measured crossover, see
:func:`auto_sparse_max`). The elementwise part (rates, clocks, Euler update, switches) is the
dense step's own kernel (with a material that varies in space, :class:`~epmflow.material.Sites`,
too: the sources ``n sigma / tau_i`` it leaves in the work arrays are what the columns spread),
and for protocols without per-step observers many sparse steps run in one compiled call. The
generator is consumed identically (same clocks, same pool).

With step hooks (the channel, convection) the steps are taken one at a time, the hooks called
around each (:func:`epmflow.steppers.dense.take_step`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..drive import Drive
from ..dynamics import FAST_MATH, JIT_OPTIONS, compiled, euler_update_sites
from .base import Stepper, auto_start_step
from .dense import bind_update, take_step

__all__ = ["SparseStepper", "SparseKernel", "Columns", "auto_sparse_max", "add_columns",
           "sparse_response", "sparse_steps", "MAX_TABLE_BYTES"]


class Columns(NamedTuple):
    """The real-space propagator columns as the kernels take them (see :class:`SparseKernel`)."""

    table: np.ndarray  # (n_tab, 4, 2 lx)
    periodic: bool
    ly: int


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
        self.columns = Columns(self.table, self.periodic, ly)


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


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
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


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def sparse_response(plastic, wxx, wxy, cols, idx, src):  # pragma: no cover - compiled
    """``(wxx, wxy) <- G * s`` from the plastic blocks' sources, which ``(wxx, wxy)`` hold on
    entry (the dense step leaves ``s`` there); ``cols``: :class:`Columns`, ``idx, src``:
    scratch. Returns the number of plastic blocks."""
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
    add_columns(wxx, wxy, idx, src[0], src[1], count, cols.table, cols.periodic, cols.ly)
    return count


@numba.njit(**JIT_OPTIONS)
def sparse_steps(max_steps, n_max, lat, work, par, drive, draws, ledger, cols, idx, src,
                 sites):  # pragma: no cover - compiled
    """Up to ``max_steps`` sparse steps in one call, each closed in the ``ledger`` by the
    dense step's update; stops before a step with no plastic block, with more than ``n_max``,
    or with fewer than ``draws.reserve`` pool values left. ``sites``: the per-block material
    (:class:`~epmflow.material.Sites`) or ``None``. Returns the steps taken."""
    done = 0
    while done < max_steps:
        n_plastic = ledger.n_plastic[0]
        if (n_plastic == 0 or n_plastic > n_max
                or draws.values.size - draws.cursor[0] < draws.reserve):
            break
        sparse_response(lat.plastic, work.wxx, work.wxy, cols, idx, src)
        euler_update_sites(lat, work, par, drive, draws, ledger, sites)
        done += 1
    return done


class SparseStepper(Stepper):
    """Real-space columns of the plastic blocks instead of the FFT (exact up to round-off);
    from 1 to ``run.sparse_max_plastic`` plastic blocks (-1: :func:`auto_sparse_max`)."""

    name = "sparse"
    priority = 60
    # every hook around every step, but the response is the plastic blocks' columns only
    provides = frozenset({"every_step", "writes_stress", "row_plastic_rates", "moves_rows",
                          "draws"})

    def __init__(self, sim):
        super().__init__(sim)
        run_cfg = sim.config.run
        ly, lx = sim.shape
        self.n_max = (run_cfg.sparse_max_plastic if run_cfg.sparse_max_plastic >= 0
                      else auto_sparse_max(sim.protocol.geometry, ly, lx))
        self._kernel = None
        self._update = None  # (compiled on first use, as the dense stepper's)
        self._start = auto_start_step(sim.config, run_cfg.sparse_max_plastic)

    @classmethod
    def applies(cls, protocol, config) -> bool:
        run_cfg = config.run
        if run_cfg.backend != "cpu" or run_cfg.sparse_max_plastic == 0:
            return False
        if run_cfg.sparse_max_plastic > 0:
            return True
        return auto_sparse_max(protocol.geometry, config.lattice.ly, config.lattice.lx) > 0

    @property
    def kernel(self) -> SparseKernel:
        """The columns table (built on first use: it costs one propagator column per row)."""
        if self._kernel is None:
            self._kernel = self.sim.shared("columns", lambda: SparseKernel(self.sim.propagator))
        return self._kernel

    def wants(self, drive: Drive) -> bool:
        if self._start and self.waiting():  # (an automatic path, before its first step)
            return False
        return 0 < self.sim.n_plastic <= self.n_max

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        ker = self.kernel
        if sim.hooks:  # one step at a time, the hooks around each
            args = (sim.lattice.plastic, sim.work.wxx, sim.work.wxy, ker.columns, ker.idx,
                    ker.src)
            if not hasattr(self, "_response"):
                self._response = compiled(sparse_response, *args)
            if self._update is None:
                self._update = bind_update(sim)
            respond = self._response
            update = self._update
            done = 0
            while (done < max_steps and not sim.interrupted and 0 < sim.n_plastic <= self.n_max
                   and not (done and self.preempted(drive))):
                respond(*args)
                take_step(sim, drive, update)
                done += 1
            self.steps += done
            return done
        sim.pool.ensure()
        if not hasattr(self, "_steps_kernel"):
            self._steps_kernel = compiled(sparse_steps, 1, 1, sim.lattice, sim.work,
                                          sim.params, drive, sim.draws, sim.ledger,
                                          ker.columns, ker.idx, ker.src, sim.sites)
        k = self._steps_kernel(max_steps, self.n_max, sim.lattice, sim.work, sim.params, drive,
                               sim.draws, sim.ledger, ker.columns, ker.idx, ker.src,
                               sim.sites)
        self.steps += k
        return k
