"""The run loop: a :class:`Simulation` advanced under named stop conditions, with trackers.

A :class:`Simulation` owns the configuration, the protocol, the propagator, the
:class:`~epmflow.dynamics.State` and the random generator, the step hooks of its protocol
(:mod:`epmflow.hooks`) and the stepping paths that apply to it (:mod:`epmflow.steppers`),
which it asks in priority order before every stretch of steps. :func:`run` advances it until
a stop condition holds (``t_end``: simulated time; ``max_steps``; ``wall_time``: seconds;
``interrupted``: Ctrl-C, SIGTERM, SIGUSR1; ``diverged``: the divergence guard,
:class:`~epmflow.trackers.DivergenceGuard`), calling the trackers (progress bar, recorders,
checkpoints) at their intervals, so the loop has no special cases. Everything a run needs to
continue exactly is one :class:`Snapshot` (the state, the generator, the unused pool, the
running sums, and the steppers' and hooks' own state); a checkpoint
(:mod:`epmflow.checkpoints`) stores it with the FFT plans' wisdom, and the data recorded so
far beside it, so a run of N + M steps equals N steps, a checkpoint, a resume and M steps,
bit for bit.
"""

from __future__ import annotations

import math
import signal
import threading
import time as _time
from dataclasses import dataclass, field

import numpy as np

from .config import Config
from .dynamics import (
    ExponentialPool,
    Lattice,
    Params,
    State,
    Work,
    initial_state,
    plastic_source,
)
from .kernel_cache import load_cached_kernels
from .ledger import SUMS, Ledger, new_ledger
from .material import Material, site_material
from .propagators import build_propagator
from .protocols import build_protocol
from .steppers.base import take_steps

__all__ = ["Simulation", "Snapshot", "RunOutcome", "run"]


@dataclass
class Snapshot:
    """Everything a run needs to continue exactly, besides its configuration.

    Attributes
    ----------
    state : State
    rng_state : dict
        ``Generator.bit_generator.state`` of the run's generator.
    pool : ndarray
        The unused Exp(1) values of the pool, in the order they will be used.
    totals : ndarray, shape (len(SUMS),)
        The running sums (:data:`~epmflow.ledger.SUMS`; a snapshot of an older version may
        hold fewer: the missing ones restart from 0, and the recorder marks their first
        interval unknown, :class:`~epmflow.trackers.Recorder`).
    yields : ndarray, shape (3, ly)
        The yield-angle sums per row (count, sum of cos 4 theta, sum of sin 4 theta).
    parts : dict
        The steppers' and hooks' own state, keyed ``"stepper.<name>"`` / ``"hook.<name>"``.
    fft_threads : int or None
        The threads of the run's transforms (``None``: not known, as in older checkpoints).
        Where ``run.fft_threads`` is 0 (automatic) the restored run plans this many instead
        of choosing again: FFTW's plans for one and for two threads may round differently
        (they do at 64 x 64 on the development machine), and the automatic choice depends on
        the cores of the process (a resume on another node, or pinned to one core).
    """

    state: State
    rng_state: dict
    pool: np.ndarray
    totals: np.ndarray
    yields: np.ndarray
    parts: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    fft_threads: int | None = None


class Simulation:
    """A lattice, its loading and its state, advanced step by step.

    Parameters
    ----------
    config
        The validated configuration.
    state
        An initial state (default: the protocol's; all elastic at its initial stress, fresh
        clocks from the generator ``default_rng(SeedSequence(config.run.seed))``).
    snapshot
        Continue exactly from a :class:`Snapshot` (a checkpoint, :meth:`snapshot`).

    Attributes
    ----------
    lattice, work, params, draws, ledger
        The argument groups of the compiled kernels (:mod:`epmflow.dynamics`,
        :mod:`epmflow.ledger`): views of the state, of the propagator's work arrays, and of
        what every step closes (step, strain, plastic count, running sums, yield angles).
    totals : ndarray, shape (len(SUMS),)
        The running sums that ``ledger.sums`` views (:data:`~epmflow.ledger.SUMS`).
    n_plastic : int
        Plastic blocks (the ledger's).
    hooks : list
        The protocol's step hooks.
    steppers : list
        The stepping paths in use, in priority order.
    """

    def __init__(self, config: Config, state: State | None = None,
                 snapshot: Snapshot | None = None):
        config = config.revalidated()  # (fields assigned from Python skip the cross checks)
        load_cached_kernels()  # (once per process: cached runs round as compiling ones do)
        self.config = config
        m = config.material
        self.material = Material(m.mu, m.tau, m.sigma_y, m.sigma_uy, m.x_loc, m.x_res)
        self.protocol = build_protocol(config)
        run_cfg = config.run
        self.dt = float(run_cfg.dt)
        backend = None if run_cfg.fft_backend == "auto" else run_cfg.fft_backend
        if run_cfg.backend != "cpu" and backend is None:
            backend = "scipy"  # the host propagator only provides multipliers: no planning
        # (a restored run plans the threads it ran on, unless the configuration names some)
        threads = run_cfg.fft_threads or (snapshot.fft_threads if snapshot else None) or None
        self.propagator = build_propagator(
            self.protocol.geometry, config.lattice.lx, config.lattice.ly,
            refine=config.lattice.refine, mean_mode=self.protocol.mean_mode,
            fft_backend=backend, fft_threads=threads, **self.protocol.propagator_options())
        self.restoring = snapshot is not None
        pool = None
        if snapshot is not None:
            self.rng = _generator(snapshot.rng_state)
            state = snapshot.state.copy()
            pool = snapshot.pool
        else:
            self.rng = np.random.default_rng(np.random.SeedSequence(run_cfg.seed))
            if state is None:
                state = self.protocol.initial_state(self.rng)
            if state is None:
                state = initial_state(self.protocol.initial_stress(), self.rng)
        # reserve: the most a step can draw (thinned steps: two values per firing clock and
        # one per switch) plus the odd hook draw (convection offset)
        self.pool = ExponentialPool(self.rng, 3 * state.plastic.size + 16, pool)
        self.pool.ensure()
        self.inert = np.ascontiguousarray(self.protocol.inert_mask(), dtype=np.uint8)
        ly = state.plastic.shape[0]
        self.totals = np.zeros(len(SUMS))  # running sums over the steps (the ledger's)
        self.yields = np.zeros((3, ly))  # per-row yield-angle sums
        self._n_plastic = np.zeros(1, dtype=np.int64)
        self.draws = self.pool.draws
        self.params = Params(self.dt, 1.0 / m.tau, 1.0 / m.mu, m.sigma_y, m.sigma_uy, m.x_loc,
                             m.x_res)
        # per-block thresholds, temperatures, durations ([material] rows, sites), or None
        self.sites = site_material(config, *state.plastic.shape)
        # tau / tau_i per block (flat), or None for a uniform tau (what the hooks' kernels take)
        self.tau_ratio = None if self.sites is None else self.sites.tau_ratio
        buf = self.propagator.buffer
        self.work = Work(buf[0].reshape(-1), buf[1].reshape(-1), np.zeros(ly, dtype=np.int64),
                         np.zeros(ly), np.zeros(ly), np.zeros(ly), np.zeros(ly))
        self.state = state
        self.interrupted = False
        self.diverged: str | None = None  # what the divergence guard found
        self._shared: dict = {}
        self.hooks = self.protocol.step_hooks(self)
        from .steppers import build_steppers

        self.use_steppers(*build_steppers(self))
        if snapshot is not None:
            saved = np.asarray(snapshot.totals, dtype=float)
            self.totals[:] = 0.0  # (sums an older version did not keep restart from 0)
            self.totals[:saved.size] = saved
            self.yields[...] = snapshot.yields
            for part in self.hooks + self.steppers:
                saved = snapshot.parts.get(_part_key(part))
                if saved is not None:
                    part.set_state(saved)
        self.restoring = False

    # -- the state --------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    @state.setter
    def state(self, state: State) -> None:
        """Replace the state (its arrays are the ones the kernels step from now on)."""
        for name, arr, dtype in (("stress", state.stress, np.float64),
                                 ("plastic", state.plastic, np.uint8),
                                 ("clock", state.clock, np.float64)):
            if arr.dtype != dtype or not arr.flags.c_contiguous:
                raise ValueError(f"state.{name} must be a C-contiguous {np.dtype(dtype)} "
                                 "array")
        self._state = state
        self.lattice = Lattice(state.stress[0].reshape(-1), state.stress[1].reshape(-1),
                               state.plastic.reshape(-1), self.inert.reshape(-1),
                               state.clock.reshape(-1))
        self.ledger: Ledger = new_ledger(state.counters, state.strain_cell, self._n_plastic,
                                         self.totals, self.yields)
        self.refresh_source()

    def move_into(self, stress, plastic, clock, step, strain, n_plastic, totals, yields,
                  pool_values, pool_cursor, propagator) -> None:
        """Keep the state, the ledger, the pool and the plastic source in the given arrays
        from now on (their values copied in): views of an ensemble's stacked arrays
        (:class:`~epmflow.steppers.ensemble.Ensemble`). Shapes: ``stress`` (2, ly, lx),
        ``plastic`` and ``clock`` (ly, lx), ``step``, ``strain``, ``n_plastic`` and
        ``pool_cursor`` (1,), ``totals`` (len(SUMS),), ``yields`` (3, ly), ``pool_values``
        like the pool's; ``propagator`` replaces this one (its ``buffer`` holds the source,
        ``work``'s views)."""
        st = self._state
        stress[...] = st.stress
        plastic[...] = st.plastic
        clock[...] = st.clock
        step[...] = st.counters
        strain[...] = st.strain_cell
        n_plastic[...] = self._n_plastic
        totals[...] = self.totals
        yields[...] = self.yields
        self.totals, self.yields, self._n_plastic = totals, yields, n_plastic
        self.pool.move_into(pool_values, pool_cursor)
        self.draws = self.pool.draws
        self.propagator = propagator
        buf = propagator.buffer
        self.work = self.work._replace(wxx=buf[0].reshape(-1), wxy=buf[1].reshape(-1))
        moved = State(stress, plastic, clock, line_displacement=st.line_displacement,
                      row_shift=st.row_shift, convection_offset=st.convection_offset)
        moved.counters, moved.strain_cell = step, strain
        self.state = moved  # (the ledger over the new arrays; the source rebuilt in buf)

    def refresh_source(self) -> None:
        """Rebuild the plastic source ``n sigma / tau_i`` in the propagator's buffer and the
        plastic count from the state's arrays (after a stepper that leaves them stale)."""
        st = self._state
        self._n_plastic[0] = plastic_source(st.stress, st.plastic, self.params.inv_tau,
                                            self.propagator.buffer, self.tau_ratio)

    @property
    def n_plastic(self) -> int:
        """Plastic blocks (the ledger's count, closed by every step)."""
        return int(self._n_plastic[0])

    @property
    def time(self) -> float:
        return self.state.step * self.dt

    @property
    def shape(self) -> tuple[int, int]:
        return self.propagator.shape

    def snapshot(self) -> Snapshot:
        """A copy of everything the run needs to continue exactly (see :class:`Snapshot`)."""
        self.sync_host()
        parts = {}
        for part in self.hooks + self.steppers:
            saved = part.get_state()
            if saved is not None:
                parts[_part_key(part)] = saved
        return Snapshot(self.state.copy(), dict(self.rng.bit_generator.state),
                        self.pool.remaining.copy(), self.totals.copy(), self.yields.copy(),
                        parts, self.propagator.fft_threads or None)

    # -- steppers and hooks -----------------------------------------------------------
    def use_steppers(self, *steppers) -> None:
        """Step with these steppers, in this order of priority (instances, or registered
        names built for this simulation), e.g. ``sim.use_steppers("dense")``."""
        from .steppers import STEPPERS

        built = [STEPPERS[s](self) if isinstance(s, str) else s for s in steppers]
        if not built:
            raise ValueError("a simulation needs at least one stepper")
        for i, s in enumerate(built):
            s.preempt = built[:i]
        self.steppers = built

    def stepper(self, name: str):
        """The stepper in use called ``name`` (KeyError if none)."""
        for s in self.steppers:
            if s.name == name:
                return s
        raise KeyError(f"no stepper {name!r} in use (in use: "
                       f"{', '.join(s.name for s in self.steppers)})")

    def hook(self, name: str):
        """The step hook called ``name`` (KeyError if none)."""
        for h in self.hooks:
            if h.name == name:
                return h
        raise KeyError(f"no step hook {name!r}")

    def shared(self, key: str, factory):
        """An object built once per simulation and shared by steppers (the propagator's
        real-space columns)."""
        if key not in self._shared:
            self._shared[key] = factory()
        return self._shared[key]

    @property
    def path_steps(self) -> dict[str, int]:
        """Steps taken by each stepping path (0 for those not in use), and their counters."""
        from .steppers import STEPPERS

        out = {name: 0 for name in STEPPERS}
        for s in self.steppers:
            out.update(s.counters())
        return out

    # -- stepping ---------------------------------------------------------------------
    def sync_host(self) -> None:
        """Make ``state`` (and the running sums) current on the host. A no-op on the CPU; a
        stepper that keeps the state elsewhere (a GPU) copies it back here."""
        for s in self.steppers:
            s.sync_host()

    def advance(self, n_steps: int) -> int:
        """Take up to ``n_steps`` steps (fewer if interrupted); returns the steps taken."""
        start = self.state.step
        end = take_steps(self.protocol, self.steppers, start, start + int(n_steps),
                         stop=lambda: self.interrupted)
        for stepper in self.steppers:
            stepper.end_call()
        return end - start


def _part_key(part) -> str:
    from .hooks.base import StepHook

    return f"{'hook' if isinstance(part, StepHook) else 'stepper'}.{part.name}"


def _generator(state: dict) -> np.random.Generator:
    bitgen = getattr(np.random, state["bit_generator"])()
    bitgen.state = state
    return np.random.Generator(bitgen)


@dataclass
class RunOutcome:
    """What :func:`run` did: the stop condition that ended it and timing."""

    stop_reason: str
    steps: int
    wall_seconds: float
    signal: int | None = None  # the signal that interrupted it (SIGINT, SIGTERM, SIGUSR1)

    @property
    def interrupted(self) -> bool:
        return self.stop_reason == "interrupted"


STOP = threading.Event()
"""Set (from any thread: :func:`request_stop`) to stop every run of this process at its next
chunk boundary, as Ctrl-C does: checkpoint and data written, reason ``"interrupted"``. A
sweep sets it on its Dask workers when it is stopped, so that their runs checkpoint."""


def request_stop() -> None:
    """Stop every run in this process at its next chunk boundary (see :data:`STOP`)."""
    STOP.set()


def clear_stop() -> None:
    STOP.clear()


STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGUSR1")
                     if hasattr(signal, n))
"""Signals that stop a run cleanly (checkpoint and data written): Ctrl-C, the batch system's
SIGTERM at the time limit, and SIGUSR1, which some schedulers send ahead of it."""


class _SigintFlag:
    """Turns the :data:`STOP_SIGNALS` into ``sim.interrupted = True`` for the duration of a
    run (main thread only; elsewhere :func:`request_stop` does it)."""

    def __init__(self, sim: Simulation):
        self.sim = sim
        self.previous: dict = {}
        self.signum: int | None = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                self.sim.interrupted = True
                self.signum = self.signum or signum
            for s in STOP_SIGNALS:
                self.previous[s] = signal.signal(s, handler)
        return self

    def __exit__(self, *exc):
        for s, h in self.previous.items():
            signal.signal(s, h)
        return False


def next_chunk(chunk: int, elapsed: float) -> int:
    """The next chunk of steps between returns to Python-level bookkeeping (trackers, stop
    conditions), aiming at about 0.2 s for each."""
    if elapsed <= 0:
        return chunk
    return int(min(max(1, chunk * min(4.0, 0.2 / elapsed)), 1_000_000))


def call_due(sim: Simulation, trackers, due: dict) -> None:
    """Call every tracker of ``sim`` whose step has come (``due[id(tracker)]``, renewed from
    its ``next_step``), and those that ask to be called after every chunk."""
    for tr in trackers:
        d = due[id(tr)]
        if d is not None and sim.state.step >= d:
            tr.handle(sim)
            due[id(tr)] = tr.next_step(sim.state.step)
        elif getattr(tr, "every_chunk", False):
            tr.handle(sim)


def stop_reason(diverged: bool, interrupted: bool, start_wall: float,
                wall_time: float | None) -> str | None:
    """Why a run stops after a chunk, in this order: ``"diverged"``, ``"interrupted"`` (a
    signal, or :func:`request_stop`), ``"wall_time"``; None to go on."""
    if diverged:
        return "diverged"
    if interrupted or STOP.is_set():
        return "interrupted"
    if wall_time is not None and _time.perf_counter() - start_wall >= wall_time:
        return "wall_time"
    return None


def run(sim: Simulation, trackers=(), t_end: float | None = None,
        max_steps: int | None = None, wall_time: float | None = None) -> RunOutcome:
    """Advance ``sim`` until a stop condition holds; trackers are called at their intervals.

    Stop conditions (each optional; defaults from ``sim.config.run``): ``t_end`` (simulated
    time), ``max_steps`` (steps taken *in this call*), ``wall_time`` (seconds in this call).
    SIGINT (Ctrl-C), SIGTERM and SIGUSR1 stop the loop at the next step boundary with reason
    ``"interrupted"`` (``outcome.signal`` says which); trackers are finalised in every case,
    so checkpoints and data are written.
    """
    cfg = sim.config.run
    t_end = cfg.t_end if t_end is None else t_end
    max_steps = cfg.max_steps if max_steps is None else max_steps
    wall_time = cfg.wall_time if wall_time is None else wall_time
    end_step = int(math.floor(t_end / sim.dt + 1e-9))
    if max_steps is not None:
        end_step = min(end_step, sim.state.step + int(max_steps))
    start_wall = _time.perf_counter()
    start_step = sim.state.step
    for tr in trackers:
        tr.start(sim, end_step)
    due = {id(tr): tr.next_step(sim.state.step) for tr in trackers}
    reason = "t_end" if max_steps is None or end_step < start_step + max_steps else "max_steps"
    chunk = 64
    with _SigintFlag(sim) as flag:
        try:
            while sim.state.step < end_step:
                target = min([end_step] + [d for d in due.values() if d is not None])
                target = min(target, sim.state.step + chunk)
                t0 = _time.perf_counter()
                n = target - sim.state.step
                done = sim.advance(n)
                elapsed = _time.perf_counter() - t0
                if done == n:
                    chunk = next_chunk(chunk, elapsed)
                call_due(sim, trackers, due)
                stop = stop_reason(sim.diverged is not None, sim.interrupted, start_wall,
                                   wall_time)
                if stop is not None:
                    reason = stop
                    break
        finally:
            outcome = RunOutcome(reason if sim.state.step >= end_step or reason != "t_end"
                                 else "error", sim.state.step - start_step,
                                 _time.perf_counter() - start_wall,
                                 flag.signum if reason == "interrupted" else None)
            for tr in trackers:
                tr.finalize(sim, outcome)
    return outcome
