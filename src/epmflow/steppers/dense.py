"""The dense step: the response ``G * s`` by FFT, then the elementwise Euler update.

The reference path, and the one that always applies: every other stepper reproduces its
trajectory (up to round-off) or its law. One step is

1. ``work <- G * s`` (the propagator's :meth:`~epmflow.propagators.base.Propagator.convolve`;
   skipped when no block is plastic: the transform of zeros is zero);
2. the step hooks' ``before_update`` (they see the response);
3. :func:`epmflow.dynamics.euler_update_sites` (rates at the start of the step, Euler, switches),
   which closes the step in the ledger (:func:`epmflow.ledger.close_step`: step count,
   strain, plastic count, running sums);
4. the hooks' ``after_update`` (convection, the channel's observables).

:func:`take_step` is steps 2-4, shared with the sparse stepper, which takes the response by
real-space columns instead.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from ..drive import Drive
from ..dynamics import BLOCK_SITES, compiled, euler_blocks, euler_finish, euler_update_sites
from ..hooks.base import NEEDS
from .base import Stepper

__all__ = ["DenseStepper", "SplitUpdate", "take_step", "bind_update", "update_threads",
           "SPLIT_MIN_SITES"]

SPLIT_MIN_SITES = 128 * 128
"""The smallest lattice whose Euler update :func:`bind_update` splits over two threads
(:class:`SplitUpdate`; measured by ``benchmarks/bench_split.py``)."""


def update_threads(sim) -> int:
    """Threads for the elementwise update of ``sim``: the run's thread budget
    (``run.fft_threads``, or where it is 0 two on a machine with two cores or more), two at
    most, one below :data:`SPLIT_MIN_SITES` sites or with a single cache block of rows."""
    from .ensemble import available_cores

    n = sim.lattice.sxx.size
    if n < SPLIT_MIN_SITES or n < 2 * BLOCK_SITES:
        return 1
    return min(2, sim.config.run.fft_threads or available_cores())


def bind_update(sim, threads: int | None = None):
    """:func:`~epmflow.dynamics.euler_update_sites` compiled for ``sim``'s argument groups and
    its material (``sim.sites``: ``None`` for a uniform one, the specialisation that
    :func:`~epmflow.dynamics.euler_update` calls; compiled directly, so that a cold start
    does not compile the wrapper too: ~2 s), or on a large lattice the same update split over
    two threads (:class:`SplitUpdate`: bit for bit the same step; ``threads``: by default
    :func:`update_threads`). Call it with ``sim.sites`` last."""
    if (update_threads(sim) if threads is None else threads) > 1:
        return SplitUpdate(sim)
    probe = Drive.rest()
    return compiled(euler_update_sites, sim.lattice, sim.work, sim.params, probe, sim.draws,
                    sim.ledger, sim.sites)


class _Helper:
    """One thread of the process that runs a compiled kernel (which releases the GIL) beside
    the caller's: :meth:`start` hands it a call, :meth:`join` waits for it (even through
    Ctrl-C, so that nothing writes the lattice after the step has returned) and re-raises
    what it raised. Its owner holds :attr:`busy` meanwhile."""

    def __init__(self):
        self.busy = threading.Lock()
        self._go = threading.Semaphore(0)
        self._done = threading.Semaphore(0)
        self._call = None
        self._error = None
        self._thread = None

    def start(self, kernel, *args) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="epmflow-update",
                                            daemon=True)
            self._thread.start()
        self._call = (kernel, args)
        self._go.release()

    def join(self) -> None:
        interrupted = False
        while True:
            try:
                self._done.acquire()
                break
            except KeyboardInterrupt:  # (wait for the helper's half all the same)
                interrupted = True
        self._call = None  # (no lattice kept alive between steps)
        error, self._error = self._error, None
        if error is not None:
            raise error
        if interrupted:
            raise KeyboardInterrupt

    def _serve(self) -> None:
        while True:
            self._go.acquire()
            kernel, args = self._call
            try:
                kernel(*args)
            except BaseException as exc:  # pragma: no cover - re-raised by join
                self._error = exc
            self._done.release()


_HELPER = _Helper()


def _new_helper_after_fork() -> None:  # pragma: no cover - in a forked child
    global _HELPER
    _HELPER = _Helper()  # (the parent's thread does not exist in the child)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_new_helper_after_fork)


class SplitUpdate:
    """:func:`~epmflow.dynamics.euler_update_sites` on two threads, called like it: the cache
    blocks of the lower rows on the caller's thread, those of the upper rows on the process's
    helper thread at the same time (:func:`~epmflow.dynamics.euler_blocks`), then the
    switches and the ledger on the caller's (:func:`~epmflow.dynamics.euler_finish`). The
    step is bit for bit the one-thread step: every block's sums are added in the same order
    and the pool is drawn in the same order. Where the helper is busy (another simulation of
    the process stepping at the same moment, on another thread) both halves run here."""

    def __init__(self, sim):
        probe = Drive.rest()
        lat, work, par = sim.lattice, sim.work, sim.params
        self._blocks = compiled(euler_blocks, lat, work, par, probe, sim.sites, 0, 0,
                                np.zeros((1, 5)))
        self._finish = compiled(euler_finish, lat, work, par, probe, sim.draws, sim.ledger,
                                sim.sites, np.zeros((1, 5)))
        ly = work.row_switches.size
        rows = max(1, BLOCK_SITES // (lat.sxx.size // ly))  # (dynamics.cache_rows)
        blocks = -(-ly // rows)
        self.rows = ly
        self.half = (blocks // 2) * rows  # the caller's rows: 0:half; the helper's: half:ly
        self.partial = np.zeros((blocks, 5))

    def __call__(self, lat, work, par, drive, draws, ledger, sites) -> float:
        partial = self.partial
        helper = _HELPER
        if helper.busy.acquire(blocking=False):
            try:
                helper.start(self._blocks, lat, work, par, drive, sites, self.half,
                             self.rows, partial)
                try:
                    self._blocks(lat, work, par, drive, sites, 0, self.half, partial)
                finally:
                    helper.join()
            finally:
                helper.busy.release()
        else:
            self._blocks(lat, work, par, drive, sites, 0, self.rows, partial)
        return self._finish(lat, work, par, drive, draws, ledger, sites, partial)


def take_step(sim, drive: Drive, update) -> None:
    """One step whose response ``G * s`` is already in ``sim.work``: hooks, Euler update and
    switches, closed in the ledger (``update`` from :func:`bind_update`)."""
    hooks = sim.hooks
    for hook in hooks:
        hook.before_update(drive)
    sim.pool.ensure()
    update(sim.lattice, sim.work, sim.params, drive, sim.draws, sim.ledger, sim.sites)
    for hook in hooks:
        hook.after_update(drive)


class DenseStepper(Stepper):
    """FFT response and the dense elementwise update; always applies on the CPU."""

    name = "dense"
    priority = 100
    provides = frozenset(NEEDS)  # the reference: every hook around every step

    def __init__(self, sim):
        super().__init__(sim)
        self._update = None  # compiled on the first step this path takes (a run that the
        # faster paths step throughout never compiles it: ~5 s of a cold start)

    @classmethod
    def applies(cls, protocol, config) -> bool:
        return config.run.backend == "cpu"

    def wants(self, drive: Drive) -> bool:
        return True

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        convolve = sim.propagator.convolve
        if self._update is None:
            self._update = bind_update(sim)
        update = self._update
        preempted = self.preempted
        done = 0
        while done < max_steps and not sim.interrupted:
            if done and preempted(drive):
                break
            if sim.n_plastic:
                convolve()
            take_step(sim, drive, update)
            done += 1
        self.steps += done
        return done
