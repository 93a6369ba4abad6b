r"""Ensemble stepping: many replicas of one lattice and protocol, advanced together.

An :class:`Ensemble` holds ``R`` :class:`~epmflow.simulation.Simulation` objects that share
a lattice, a time step and a protocol (seeds of one flow-curve point, or design points that
differ only by material scalars) and advances them in lock step. Their states, plastic
sources and ledgers are moved into stacked arrays (each replica's arrays are views of them:
nothing is copied per step), so that one step of all of them is

1. one batched FFT over the replica axis: ``rfft2`` of the ``(R, 2, ly, lx)`` sources over
   axes (-2, -1), the propagator's multipliers, ``irfft2`` (skipped when no replica has a
   plastic block; a replica without one transforms zeros into zeros);
2. one compiled pass over all replicas (:func:`ensemble_update`): each replica's dense Euler
   update, :func:`epmflow.dynamics.euler_update_sites`, with its own material, drive and
   pool of random numbers, closed in its own ledger by :func:`epmflow.ledger.close_step`
   (the ledger's one writer, as for every stepper);
3. the refill of the pools that ran low, each from its replica's own generator.

Each replica takes the steps its single run would take, by the same paths: its dense steps
in the batch, and wherever another of its steppers wants its state (thinned segments or
sparse steps while few blocks are plastic, their defaults on small lattices; jumps), those
steps on its own, leaving the batch before such a step and joining it again where its dense
stepper would go on (:meth:`Ensemble.advance`). Each has its own generator, pool and ledger,
so its trajectory is its single run's, bit for bit, where the batched transform rounds as
the single one does. That is checked when the ensemble is built (a probe field through
both): where FFTW's planner gave the batched plan other algorithms (it plans by timing), the
ensemble transforms each replica with its own plan instead (still one compiled pass for the
rest of the step). ``tests/test_ensemble.py`` checks the whole state against single runs.

On a machine with several cores, :class:`EnsembleLanes` splits the replicas into lanes, one
:class:`Ensemble` per thread (replicas never interact, so a lane takes a whole call's steps
on its own; the transforms and the compiled pass run without the interpreter lock). How many:
:func:`lane_count`, the run's thread budget (``run.fft_threads``, or the cores where it is 0),
at most one lane per :data:`MIN_LANE_REPLICAS` replicas.

What an ensemble takes (:meth:`EnsembleStepper.supports`, the steppers' one rule): the CPU
backend, the periodic geometry, a protocol without step hooks (:attr:`EnsembleStepper.provides`
is empty) and with a constant drive, a uniform material (``[material] rows`` or ``sites``:
declined). Replicas must agree on the lattice, ``refine``, ``dt``, the protocol, and the
step they start from; they may differ by seed and by the material's scalars. Anything else
is run as separate simulations by the callers (:func:`Ensemble.refusal` and
:func:`epmflow.ensemble.ensemble_refusal` say why).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..drive import Drive
from ..dynamics import JIT_OPTIONS, Draws, Lattice, Params, Work, compiled, euler_update
from ..ledger import SUMS, Ledger
from ..propagators.base import multiply_2x2_symmetric
from ..propagators.fft import RealFFT, available_cores
from .base import Stepper, take_steps, varies

if TYPE_CHECKING:  # pragma: no cover
    from ..simulation import Simulation

__all__ = ["Ensemble", "EnsembleLanes", "EnsembleStepper", "ensemble_update",
           "lane_count", "multiply_replicas", "MIN_LANE_REPLICAS"]

MIN_LANE_REPLICAS = 8
"""The fewest replicas a lane of :class:`EnsembleLanes` takes (a smaller batch spends more of
each step in Python than it saves)."""


class EnsembleStepper(Stepper, register=False):
    """A replica's stepping path while it is in an :class:`Ensemble`: the ensemble takes
    its steps (all replicas at once) and counts them here (the run's ``stepping_paths``).
    Not registered: a simulation on its own never builds it; :meth:`supports` is the rule
    an ensemble checks for every replica."""

    name = "ensemble"
    priority = 0
    provides = frozenset()  # no step hooks: the compiled pass has no place for them

    @classmethod
    def applies(cls, protocol, config) -> bool:
        return (config.run.backend == "cpu" and protocol.geometry == "periodic"
                and not varies(config))

    def wants(self, drive: Drive) -> bool:
        return False  # (its steps are taken by the ensemble, never asked one at a time)


@numba.njit(**JIT_OPTIONS)
def multiply_replicas(spec, g0, g1, g2):  # pragma: no cover - compiled
    """``multiply_2x2_symmetric`` of every replica: ``spec`` (R, 2, 2M) float64 (the
    spectra of the two components, re and im interleaved), multipliers (M,)."""
    for r in range(spec.shape[0]):
        multiply_2x2_symmetric(spec[r, 0], spec[r, 1], g0, g1, g2)


@numba.njit(**JIT_OPTIONS)
def ensemble_update(active, stress, plastic, inert, clock, work, rows, switches, par, drv,
                    imposed, values, cursor, reserve, counters, strain, n_plastic, totals,
                    yields, low, steps, bound):  # pragma: no cover - compiled
    """One dense Euler step of every active replica (:func:`~epmflow.dynamics.euler_update`),
    closed in each replica's ledger. Returns, of the active replicas after it: how many have
    a plastic block, how many a pool that ran low, how many ``bound`` plastic blocks or fewer
    (the caller asks their other steppers whether they want them only where that is not 0).

    ``R`` replicas of ``N = ly * lx`` blocks.

    Parameters
    ----------
    active : (R,) uint8
        1 for the replicas to step (the others are left as they are).
    stress, work : (R, 2, N)
        Stresses; in: ``G * s`` of each replica, out: its next source.
    plastic, clock : (R, N)
        Each replica's plastic states and clocks.
    inert : (N,)
        The blocks that never yield (shared).
    rows : (R, 4, ly)
        Scratch for the row sums (``Work``'s; no hook reads them here).
    switches : (R, ly) int64
        Scratch.
    par : (R, 7)
        Each replica's :class:`~epmflow.dynamics.Params`, in its field order.
    drv : (R, 4), imposed : (R,) uint8
        Each replica's drive: ``ext_xx, ext_xy, imposed_rate, elastic_rate`` and whether
        the rate is imposed.
    values : (R, P), cursor : (R,) int64, reserve : int
        Each replica's pool (:class:`~epmflow.dynamics.Draws`).
    counters, strain, n_plastic : (R,); totals : (R, len(SUMS)); yields : (R, 3, ly)
        Each replica's ledger.
    low : (R,) uint8
        Out: 1 where the replica's pool holds fewer than ``reserve`` values (refill it
        before the next step).
    steps : (R,) int64
        Each replica's batched steps: one added for every active replica.
    bound : int
        The plastic count at or under which another stepper of a replica may want it.
    """
    plastic_left = 0
    n_low = 0
    near = 0
    for r in range(stress.shape[0]):
        if active[r] == 0:
            continue
        p = par[r]
        lat = Lattice(stress[r, 0], stress[r, 1], plastic[r], inert, clock[r])
        wk = Work(work[r, 0], work[r, 1], switches[r], rows[r, 0], rows[r, 1], rows[r, 2],
                  rows[r, 3])
        prm = Params(p[0], p[1], p[2], p[3], p[4], p[5], p[6])
        d = drv[r]
        drive = Drive(d[0], d[1], imposed[r] != 0, d[2], np.int64(0), d[3])
        ledger = Ledger(counters[r:r + 1], strain[r:r + 1], n_plastic[r:r + 1], totals[r],
                        yields[r])
        draws = Draws(values[r], cursor[r:r + 1], reserve)
        euler_update(lat, wk, prm, drive, draws, ledger)
        steps[r] += 1
        short = values.shape[1] - cursor[r] < reserve
        low[r] = short
        n_low += short
        plastic_left += n_plastic[r] > 0
        near += n_plastic[r] <= bound
    return plastic_left, n_low, near


class Ensemble:
    """Replicas advanced together (see the module docstring).

    Parameters
    ----------
    sims
        Two or more simulations that :meth:`refusal` accepts; from now on their arrays are
        views of the ensemble's stacks, and each replica's ``steppers`` list starts with its
        :class:`EnsembleStepper`.
    fft_threads
        Threads of the batched transform (``None``: those of a replica's own plan).

    Attributes
    ----------
    sims : list of Simulation
    batched : bool
        Whether the transforms are one batched plan (True) or each replica's own plan (the
        batched one rounded differently here).
    """

    def __init__(self, sims: list[Simulation], fft_threads: int | None = None):
        why = self.refusal(sims)
        if why:
            raise ValueError(f"ensemble: {why}")
        self.sims = list(sims)
        first = self.sims[0]
        R = len(self.sims)
        ly, lx = first.shape
        n = ly * lx
        prop = first.propagator
        self._fft = RealFFT((R, 2, ly, lx), ndim=2, backend=prop.fft_backend,
                            threads=fft_threads or prop.fft_threads)
        half = np.ascontiguousarray(prop.full_multipliers[:, :, : lx // 2 + 1])
        mult = half / float(lx * ly)  # (as the propagator's own: the same bits)
        self._mult = tuple(np.ascontiguousarray(mult[k]).reshape(-1) for k in range(3))
        self._spec = self._fft.spec.reshape(R, 2, -1).view(np.float64)
        self._multiply = compiled(multiply_replicas, self._spec, *self._mult)
        self.batched = self._probe()
        pool_size = first.pool.values.size
        self.stress = np.empty((R, 2, n))
        self.plastic = np.empty((R, n), dtype=np.uint8)
        self.clock = np.empty((R, n))
        self.counters = np.empty(R, dtype=np.int64)
        self.strain = np.empty(R)
        self.n_plastic = np.empty(R, dtype=np.int64)
        self.totals = np.empty((R, len(SUMS)))
        self.yields = np.empty((R, 3, ly))
        self.values = np.empty((R, pool_size))
        self.cursor = np.empty(R, dtype=np.int64)
        self.work = self._fft.real.reshape(R, 2, n)
        self.inert = np.ascontiguousarray(first.inert.reshape(-1))
        self._rows = np.zeros((R, 4, ly))
        self._switches = np.zeros((R, ly), dtype=np.int64)
        self._low = np.zeros(R, dtype=np.uint8)
        self._steps = np.zeros(R, dtype=np.int64)  # (each replica's batched steps in a call)
        self._par = np.array([list(s.params) for s in self.sims], dtype=float)
        self.steppers = []
        for r, sim in enumerate(self.sims):
            sim.move_into(self.stress[r].reshape(2, ly, lx), self.plastic[r].reshape(ly, lx),
                          self.clock[r].reshape(ly, lx), self.counters[r:r + 1],
                          self.strain[r:r + 1], self.n_plastic[r:r + 1], self.totals[r],
                          self.yields[r], self.values[r], self.cursor[r:r + 1],
                          ReplicaPropagator(sim.propagator, self.work[r].reshape(2, ly, lx)))
            stepper = EnsembleStepper(sim)
            sim.use_steppers(stepper, *sim.steppers)
            self.steppers.append(stepper)
        # the wants of each replica's steppers between its ensemble and its dense stepper,
        # and the most plastic blocks any of them may want (all: one without an n_max)
        others = [s.steppers[1:[t.name for t in s.steppers].index("dense")]
                  for s in self.sims]
        self._others = others
        self._bound = max([getattr(t, "n_max", n) for chain in others for t in chain],
                          default=-1)
        self._active = np.ones(R, dtype=np.uint8)
        self._own = set(range(R))  # replicas that ended the last call on their own
        self._update = None

    # -- what an ensemble takes --------------------------------------------------------
    @staticmethod
    def refusal(sims) -> str | None:
        """Why these simulations cannot be one ensemble (one line), or None."""
        if len(sims) < 2:
            return "needs two or more replicas"
        first = sims[0]
        key = _shared(first)
        for i, sim in enumerate(sims):
            if not EnsembleStepper.supports(sim.protocol, sim.config):
                return (f"replica {i}: only the CPU backend, the periodic geometry, "
                        "protocols without step hooks and a uniform material")
            if not sim.protocol.drive(sim.state.step).constant:
                return f"replica {i}: only a constant drive (its protocol's changes in time)"
            if "dense" not in [s.name for s in sim.steppers]:
                return f"replica {i}: no dense stepper"
            if _shared(sim) != key:
                return (f"replica {i}: its lattice, dt, protocol, step or FFT backend "
                        "differs from replica 0's")
        return None

    # -- stepping ----------------------------------------------------------------------
    def _probe(self) -> bool:
        """Whether the batched plan gives each replica's transform the bits of its own."""
        rng = np.random.default_rng(12345)
        field = rng.standard_normal(self._fft.real.shape)
        self._fft.real[...] = field
        self._convolve_batched()
        ok = True
        for r, sim in enumerate(self.sims):
            ok &= bool(np.array_equal(sim.propagator.apply(field[r]), self._fft.real[r]))
        self._fft.real[...] = 0.0
        return ok

    def _convolve_batched(self) -> None:
        self._fft.forward()
        self._multiply(self._spec, *self._mult)
        self._fft.backward()

    def _convolve_each(self) -> None:
        for r, sim in enumerate(self.sims):
            if self.n_plastic[r]:
                prop = sim.propagator.own
                prop.buffer[...] = self._fft.real[r]
                prop.convolve()
                self._fft.real[r] = prop.buffer

    def _drives(self, step: int) -> tuple[list[Drive], np.ndarray, np.ndarray]:
        drives = [sim.protocol.drive(step) for sim in self.sims]
        if any(d.steps != drives[0].steps for d in drives):  # pragma: no cover - by refusal
            raise RuntimeError("ensemble: the replicas' drives change at different steps")
        drv = np.array([[d.ext_xx, d.ext_xy, d.imposed_rate, d.elastic_rate] for d in drives])
        imposed = np.array([d.imposed for d in drives], dtype=np.uint8)
        return drives, drv, imposed

    def _args(self, drv, imposed):
        return (self._active, self.stress, self.plastic, self.inert, self.clock, self.work,
                self._rows, self._switches, self._par, drv, imposed, self.values, self.cursor,
                int(self.sims[0].pool.reserve), self.counters, self.strain, self.n_plastic,
                self.totals, self.yields, self._low, self._steps, int(self._bound))

    @property
    def step(self) -> int:
        """The replicas' common step (between calls of :meth:`advance`)."""
        return int(self.counters[0])

    def alone(self, r: int, step: int, target: int) -> int:
        """Let replica ``r``'s steppers other than the dense one (thinned segments, sparse
        steps, jumps) take its steps from ``step`` on, as its single run's loop would
        (:meth:`Simulation.advance <epmflow.simulation.Simulation.advance>`, asking them in
        order before every stretch), up to ``target`` or to the step that would be the
        dense stepper's; returns that step (where the replica rejoins the batch)."""
        sim = self.sims[r]
        reached = take_steps(sim.protocol, self._others[r], step, target)
        if reached > step:
            for stepper in sim.steppers:
                stepper.end_call()
        return reached

    def wanted(self, r: int, drive: Drive) -> bool:
        """Whether a stepper of replica ``r`` other than the dense one wants its state."""
        for stepper in self._others[r]:
            if stepper.wants(drive):
                return True
        return False

    def advance(self, n_steps: int) -> int:
        """Take ``n_steps`` steps of every replica; returns the steps taken.

        Every replica takes the steps its single run would take, by the same paths: its
        dense steps in the batch (one batched FFT and one compiled pass for all the replicas
        there), the others on its own (:meth:`alone`). A replica leaves the batch before a
        step that another of its steppers wants (:meth:`wanted`, asked before every step, as
        the dense stepper asks) and joins it again at the step where its dense stepper would
        go on.
        """
        n_steps = int(n_steps)
        step = self.step
        target = step + n_steps
        pools = [sim.pool for sim in self.sims]
        active = self._active
        drives = self._drives(step)[0]
        waiting = {}  # replica -> the step where it joins the batch (its dense step)
        for r in range(len(self.sims)):
            # (a replica that ended the last call in the batch has no segment open: only its
            # plastic count can make another stepper want it, as in the batch below)
            if r in self._own or (self.n_plastic[r] <= self._bound
                                  and self.wanted(r, drives[r])):
                waiting[r] = self.alone(r, step, target)
        active[:] = 1
        for r in waiting:
            active[r] = 0
        for r in np.flatnonzero(active):
            pools[r].ensure()
        saved = {r: self.work[r].copy() for r in waiting}  # (the batched FFT transforms all)
        convolve = self._convolve_batched if self.batched else self._convolve_each
        batch_steps = self._steps
        batch_steps[:] = 0
        stretch_end = step
        low = self._low
        while waiting or active.any():
            if not active.any():
                step = min(waiting.values())
            if step >= target:
                break
            for r in [r for r, at in waiting.items() if at == step]:  # dense's turn: join
                self.work[r] = saved.pop(r)
                del waiting[r]
                active[r] = 1
                pools[r].ensure()
            if step >= stretch_end:
                drives, drv, imposed = self._drives(step)
                stretch_end = step + drives[0].steps
                args = self._args(drv, imposed)
                if self._update is None:
                    self._update = compiled(ensemble_update, *args)
            update = self._update
            plastic = int((self.n_plastic[active != 0] > 0).sum())
            last = min(target, stretch_end, min(waiting.values(), default=target))
            while step < last:
                if plastic:
                    convolve()
                plastic, n_low, near = update(*args)
                step += 1
                if n_low:
                    for r in np.flatnonzero(low):
                        pools[r].ensure()
                        low[r] = 0
                if not near:  # (no replica's other steppers can want it)
                    continue
                leaving = [int(r) for r in np.flatnonzero(active & (self.n_plastic <=
                                                                    self._bound))
                           if self.wanted(r, drives[r])]
                if leaving:  # (before the next step, as the dense stepper asks)
                    for r in leaving:
                        active[r] = 0
                        waiting[r] = self.alone(r, step, target)
                        saved[r] = self.work[r].copy()
                    break
        for r in waiting:  # (at the target on their own: what the batch's FFTs changed)
            self.work[r] = saved[r]
        self._own = set(waiting)
        for r, stepper in enumerate(self.steppers):
            stepper.steps += int(batch_steps[r])
        return n_steps


def lane_count(sims) -> int:
    """How many threads (lanes) an ensemble of ``sims`` runs on: the run's thread budget
    (``run.fft_threads``, or where it is 0 the cores this process may use), at most one lane
    per :data:`MIN_LANE_REPLICAS` replicas, at least one."""
    budget = sims[0].config.run.fft_threads or available_cores()
    return max(1, min(budget, len(sims) // MIN_LANE_REPLICAS))


class EnsembleLanes:
    """An ensemble on several threads: the replicas split into ``threads`` lanes, each one
    :class:`Ensemble` of consecutive replicas, advanced together by one thread per lane.

    Replicas never interact, so a lane takes all the steps of a call of :meth:`advance` on
    its own (no synchronisation per step); the call returns when every lane has taken them.
    A step's work (pyFFTW's transforms and the compiled pass) runs without the interpreter
    lock, so the lanes use that many cores. Each lane's batched transform has one thread,
    and is probed as every :class:`Ensemble`'s is, so each replica is still its single run
    bit for bit. One lane (``threads=1``, or too few replicas) is one :class:`Ensemble`, with
    the transform's threads of a single run.

    Parameters
    ----------
    sims
        Two or more simulations that :meth:`Ensemble.refusal` accepts.
    threads
        Lanes (``None``: :func:`lane_count`); at most one per two replicas (a lane is an
        :class:`Ensemble`).

    Attributes
    ----------
    sims : list of Simulation
    lanes : list of Ensemble
    """

    def __init__(self, sims: list[Simulation], threads: int | None = None):
        why = Ensemble.refusal(sims)
        if why:
            raise ValueError(f"ensemble: {why}")
        self.sims = list(sims)
        k = max(1, min(int(threads or lane_count(self.sims)), len(self.sims) // 2))
        if k == 1:
            self.lanes = [Ensemble(self.sims)]
        else:
            cuts = np.linspace(0, len(self.sims), k + 1).round().astype(int)
            self.lanes = [Ensemble(self.sims[a:b], fft_threads=1)
                          for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        self._pool = ThreadPoolExecutor(k - 1, "epmflow-lane") if k > 1 else None

    @property
    def step(self) -> int:
        """The replicas' common step (between calls of :meth:`advance`)."""
        return self.lanes[0].step

    @property
    def batched(self) -> bool:
        """Whether every lane transforms its replicas by one batched plan."""
        return all(lane.batched for lane in self.lanes)

    def advance(self, n_steps: int) -> int:
        """Take ``n_steps`` steps of every replica (:meth:`Ensemble.advance`, the lanes at
        once: the first in this thread); returns the steps taken. Returns only when every
        lane has taken them, even when interrupted (nothing reads a replica mid-step)."""
        if self._pool is None:
            return self.lanes[0].advance(n_steps)
        futures = [self._pool.submit(lane.advance, n_steps) for lane in self.lanes[1:]]
        try:
            self.lanes[0].advance(n_steps)
        finally:
            while True:
                try:
                    wait(futures)
                    break
                except KeyboardInterrupt:  # (the lanes finish their steps first)
                    continue
        for future in futures:
            future.result()  # (a lane's error, raised here)
        return int(n_steps)

    def close(self) -> None:
        """End the lanes' threads (the ensemble may not be advanced after this)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> EnsembleLanes:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ReplicaPropagator:
    """A replica's propagator inside an ensemble: its ``buffer`` is the replica's part of the
    batched transform's buffer; :meth:`convolve` (a replica stepped on its own) goes through
    the replica's own plan, ``own``."""

    def __init__(self, own, buffer: np.ndarray):
        self.own = own
        self.buffer = buffer

    def __getattr__(self, name):  # (geometry, shape, multipliers, kernel(): its own)
        return getattr(self.own, name)

    def convolve(self) -> None:
        """``buffer <- G * buffer`` in place (by the replica's own plan)."""
        self.own.buffer[...] = self.buffer
        self.own.convolve()
        self.buffer[...] = self.own.buffer


def _shared(sim) -> tuple:
    """What every replica of an ensemble must share."""
    cfg = sim.config
    return (sim.shape, cfg.lattice.refine, sim.dt, sim.protocol.name,
            sim.protocol.mean_mode, sim.state.step, sim.propagator.fft_backend,
            sim.pool.values.size, sim.pool.reserve)
