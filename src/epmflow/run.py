"""The run loop: a :class:`Simulation` advanced under named stop conditions, with trackers.

A :class:`Simulation` owns the configuration, the protocol, the propagator, the
:class:`~epmflow.dynamics.State` and the random generator. :func:`run` advances it until a stop
condition holds (``t_end``: simulated time; ``max_steps``; ``wall_time``: seconds; or
``interrupted``: Ctrl-C / SIGINT), calling the trackers (progress bar, recorders, checkpoints)
at their intervals, so the loop has no special cases. A checkpoint holds the state, the
generator state, the recorded data and the FFT plans' wisdom: a run of N + M steps equals N
steps, a checkpoint, a resume and M steps, bit for bit.
"""

from __future__ import annotations

import math
import signal
import threading
import time as _time
from dataclasses import dataclass

import numpy as np

from .config import Config
from .dynamics import (
    N_STATS,
    ExponentialPool,
    Material,
    State,
    euler_update,
    initial_state,
    plastic_source,
)
from .propagators import build_propagator
from .protocols import build_protocol

__all__ = ["Simulation", "RunOutcome", "run"]


class Simulation:
    """A lattice, its loading and its state, advanced step by step.

    Parameters
    ----------
    config
        The validated configuration.
    state, rng, pool, observer_state, segment_state
        Restored state, generator, unused pool values, the protocol observer's running
        sums and an open thinned segment (resume); by default a fresh all-elastic state and
        ``default_rng(SeedSequence(config.run.seed))``.
    """

    def __init__(self, config: Config, state: State | None = None,
                 rng: np.random.Generator | None = None, pool: np.ndarray | None = None,
                 observer_state: dict | None = None, segment_state: dict | None = None):
        self.config = config
        m = config.material
        self.material = Material(m.mu, m.tau, m.sigma_y, m.sigma_uy, m.x_loc, m.x_res)
        self.protocol = build_protocol(config)
        run_cfg = config.run
        self.dt = float(run_cfg.dt)
        backend = None if run_cfg.fft_backend == "auto" else run_cfg.fft_backend
        if run_cfg.backend != "cpu" and backend is None:
            backend = "scipy"  # the host propagator only provides multipliers: no planning
        self.propagator = build_propagator(
            self.protocol.geometry, config.lattice.lx, config.lattice.ly,
            refine=config.lattice.refine, mean_mode=self.protocol.mean_mode,
            fft_backend=backend, fft_threads=run_cfg.fft_threads or None,
            **self.protocol.propagator_options())
        self.rng = rng if rng is not None else np.random.default_rng(
            np.random.SeedSequence(run_cfg.seed))
        if state is None:
            state = initial_state(self.protocol.initial_stress(), self.rng)
        self.state = state
        # reserve: the most a step can draw (thinned steps: two values per firing clock and
        # one per switch) plus the odd protocol draw (convection offset)
        self.pool = ExponentialPool(self.rng, 3 * state.plastic.size + 16, pool)
        self.pool.ensure()
        self.inert = np.ascontiguousarray(self.protocol.inert_mask(), dtype=np.uint8)
        ly = state.plastic.shape[0]
        self._row_switches = np.zeros(ly, dtype=np.int64)
        self.rows = np.zeros((4, ly))  # per-row sums of the last step (see euler_update)
        self.yield_stats = np.zeros((3, ly))  # per-row yield-angle sums (apply_switches)
        self.stats = np.zeros(N_STATS)  # cumulative sums of per-step lattice means
        self.interrupted = False
        self.n_plastic = plastic_source(self.state.stress, self.state.plastic,
                                        1.0 / self.material.tau, self.propagator.buffer)
        # per-step protocol machinery (channel: velocities, convection, local shear rates)
        self.observer = self.protocol.observer(self)
        # sparse steps and event-driven jumps (see epmflow.stepping)
        from .stepping import auto_sparse_max

        ly, lx = self.shape
        self.sparse_max = (run_cfg.sparse_max_plastic if run_cfg.sparse_max_plastic >= 0
                           else auto_sparse_max(self.protocol.geometry, ly, lx))
        self._sparse = None
        ext_xx, _ = self.protocol.external_rate()
        self.event_driven = bool(run_cfg.event_driven and self.observer is None
                                 and ext_xx == 0.0)
        self._hazard = np.zeros(ly * lx) if self.event_driven else None
        # thinned segments (see epmflow.thinned): protocols without per-step observers
        from .thinned import MAX_CAP, auto_thinned_max

        self.thinned_max = 0
        if self.observer is None:
            wanted = (run_cfg.thinned_max_plastic if run_cfg.thinned_max_plastic >= 0
                      else auto_thinned_max(ly, lx))
            self.thinned_max = min(wanted, ly * lx, MAX_CAP)  # what a Segment can hold
        self._segment = None
        if segment_state is not None:
            self._segment_kernel().set_state(segment_state)
        self.path_steps = {"dense": 0, "sparse": 0, "jump": 0, "jumps": 0, "thinned": 0}
        # an alternative engine for the dense step (None: the CPU path of this class)
        self.engine = None
        if run_cfg.backend != "cpu":
            from .backends import build_engine

            self.engine = build_engine(run_cfg.backend, self)
        if observer_state is not None and self.observer is not None:
            self.observer.set_state(observer_state)

    # -- derived quantities -----------------------------------------------------------
    @property
    def time(self) -> float:
        return self.state.step * self.dt

    @property
    def shape(self) -> tuple[int, int]:
        return self.propagator.shape

    # -- stepping ---------------------------------------------------------------------
    def sync_host(self) -> None:
        """Make ``state`` (and ``stats``) current on the host. A no-op on the CPU; an engine
        that keeps the state elsewhere (the GPU backend) copies it back here."""
        if self.engine is not None:
            self.engine.sync_host(self)

    def advance(self, n_steps: int) -> int:
        """Take up to ``n_steps`` steps (fewer if interrupted); returns the steps taken."""
        if self.engine is not None:
            return self.engine.advance(self, int(n_steps))
        return self._advance_cpu(n_steps)

    def _sparse_kernel(self):
        if self._sparse is None:
            from .stepping import SparseKernel

            self._sparse = SparseKernel(self.propagator)
        return self._sparse

    def _segment_kernel(self):
        if self._segment is None:
            from .thinned import Segment

            ker = self._sparse_kernel()
            ly, lx = self.shape
            self._segment = Segment(ker.table, ker.periodic, ly, lx, self.thinned_max)
        return self._segment

    def segment_state(self) -> dict | None:
        """The open thinned segment's arrays (for checkpoints), or None."""
        return None if self._segment is None else self._segment.get_state()

    def _advance_cpu(self, n_steps: int) -> int:
        done = self._advance_cpu_paths(n_steps)
        seg = self._segment
        if seg is not None and seg.open:  # keep the state current between calls
            from .thinned import peek_segment

            st = self.state
            ext_xx, ext_xy = self.protocol.external_rate()
            flat = [a.reshape(-1) for a in (st.stress[0], st.stress[1], st.plastic, st.clock)]
            peek_segment(*flat, *seg.args(), ext_xx, ext_xy, self.dt)
        return done

    def _advance_cpu_paths(self, n_steps: int) -> int:
        from .stepping import (
            event_jump,
            finish_jump,
            gauss_legendre,
            sparse_response,
            sparse_steps,
        )
        from .thinned import thinned_steps

        st = self.state
        mat = self.material
        prop = self.propagator
        flat = [a.reshape(-1) for a in (st.stress[0], st.stress[1], st.plastic, self.inert,
                                        st.clock, prop.buffer[0], prop.buffer[1])]
        sxx, sxy, plastic, inert, clock, wxx, wxy = flat
        rows = self._row_switches
        ext_xx, ext_xy = self.protocol.external_rate()
        imposed = self.protocol.imposed_rate
        dt = self.dt
        inv_tau = 1.0 / mat.tau
        inv_mu = 1.0 / mat.mu
        stats = self.stats
        pool = self.pool
        obs = self.observer
        sparse_max = self.sparse_max
        paths = self.path_steps
        gl_x, gl_w = gauss_legendre()
        strain = np.zeros(1)
        n_steps = int(n_steps)
        done = 0
        while done < n_steps:
            if self.interrupted:
                break
            left = n_steps - done
            seg = self._segment
            if self.thinned_max and ((seg is not None and seg.open)
                                     or self.n_plastic <= self.thinned_max):
                pool.ensure()
                seg = self._segment_kernel()
                strain[0] = st.strain
                k, self.n_plastic = thinned_steps(
                    left, self.thinned_max, sxx, sxy, plastic, inert, clock, self.n_plastic,
                    *seg.args(), ext_xx, ext_xy, dt, inv_tau, inv_mu, mat.sigma_y,
                    mat.sigma_uy, mat.x_loc, mat.x_res, pool.values, pool.cursor, pool.reserve,
                    stats, self.yield_stats, strain, imposed is not None,
                    imposed if imposed is not None else 0.0)
                st.strain = float(strain[0])
                st.step += k
                done += k
                paths["thinned"] += k
                if not seg.open:  # the dense and sparse steps take the source from the buffer
                    self.n_plastic = plastic_source(st.stress, st.plastic, inv_tau, prop.buffer)
                if k:
                    continue
            if self.n_plastic == 0 and self.event_driven:
                pool.ensure()
                k = event_jump(left, sxx, sxy, plastic, inert, clock, ext_xy, dt, inv_tau,
                               mat.sigma_y, mat.sigma_uy, mat.x_loc, gl_x, gl_w,
                               self._hazard)
                self.n_plastic = finish_jump(k, sxx, sxy, plastic, clock, self._hazard, rows,
                                             wxx, wxy, ext_xy, dt, inv_tau, pool.values,
                                             pool.cursor, stats, self.yield_stats)
                st.strain += k * dt * (imposed if imposed is not None else 0.0)
                st.step += k
                done += k
                paths["jump"] += k
                paths["jumps"] += 1
                continue
            sparse = 0 < self.n_plastic <= sparse_max
            if sparse and obs is None:
                pool.ensure()
                ker = self._sparse_kernel()
                strain[0] = st.strain
                k, self.n_plastic = sparse_steps(
                    left, sparse_max, sxx, sxy, plastic, inert, clock, rows, wxx, wxy,
                    self.n_plastic, ext_xx, ext_xy, dt, inv_tau, inv_mu, mat.sigma_y,
                    mat.sigma_uy, mat.x_loc, mat.x_res, pool.values, pool.cursor,
                    pool.reserve, stats, self.rows, self.yield_stats, ker.table, ker.periodic,
                    ker.idx, ker.src, strain, imposed is not None,
                    imposed if imposed is not None else 0.0)
                st.strain = float(strain[0])
                st.step += k
                done += k
                paths["sparse"] += k
                if k:
                    continue
            # one step with the dense response (or the sparse one, with an observer)
            if self.n_plastic:
                if sparse:
                    ker = self._sparse_kernel()
                    sparse_response(plastic, wxx, wxy, ker.table, ker.periodic, rows.size,
                                    ker.idx, ker.src)
                    paths["sparse"] += 1
                else:
                    prop.convolve()
                    paths["dense"] += 1
            else:
                paths["dense"] += 1
            if obs is not None:
                obs.before_update(flat)
            pool.ensure()
            self.n_plastic, pl_rate = euler_update(
                sxx, sxy, plastic, inert, clock, rows, wxx, wxy, self.n_plastic,
                ext_xx, ext_xy, dt, inv_tau, inv_mu, mat.sigma_y, mat.sigma_uy, mat.x_loc,
                mat.x_res, pool.values, pool.cursor, stats, self.rows, self.yield_stats)
            st.strain += dt * (imposed if imposed is not None else pl_rate)
            st.step += 1
            done += 1
            if obs is not None:
                obs.after_update(flat)
        return done


@dataclass
class RunOutcome:
    """What :func:`run` did: the stop condition that ended it and timing."""

    stop_reason: str
    steps: int
    wall_seconds: float

    @property
    def interrupted(self) -> bool:
        return self.stop_reason == "interrupted"


class _SigintFlag:
    """Turns SIGINT into ``sim.interrupted = True`` for the duration of a run (main thread)."""

    def __init__(self, sim: Simulation):
        self.sim = sim
        self.previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                self.sim.interrupted = True
            self.previous = signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False


def run(sim: Simulation, trackers=(), t_end: float | None = None,
        max_steps: int | None = None, wall_time: float | None = None) -> RunOutcome:
    """Advance ``sim`` until a stop condition holds; trackers are called at their intervals.

    Stop conditions (each optional; defaults from ``sim.config.run``): ``t_end`` (simulated
    time), ``max_steps`` (steps taken *in this call*), ``wall_time`` (seconds in this call).
    SIGINT (Ctrl-C) stops the loop at the next step boundary with reason ``"interrupted"``;
    trackers are finalised in every case, so checkpoints and data are written.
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
    with _SigintFlag(sim):
        try:
            while sim.state.step < end_step:
                target = min([end_step] + [d for d in due.values() if d is not None])
                target = min(target, sim.state.step + chunk)
                t0 = _time.perf_counter()
                n = target - sim.state.step
                done = sim.advance(n)
                elapsed = _time.perf_counter() - t0
                # aim at ~0.2 s between returns to Python-level bookkeeping
                if done == n and elapsed > 0:
                    chunk = int(min(max(1, chunk * min(4.0, 0.2 / elapsed)), 1_000_000))
                for tr in trackers:
                    d = due[id(tr)]
                    if d is not None and sim.state.step >= d:
                        tr.handle(sim)
                        due[id(tr)] = tr.next_step(sim.state.step)
                    elif getattr(tr, "every_chunk", False):
                        tr.handle(sim)
                if sim.interrupted:
                    reason = "interrupted"
                    break
                if wall_time is not None and _time.perf_counter() - start_wall >= wall_time:
                    reason = "wall_time"
                    break
        finally:
            outcome = RunOutcome(reason if sim.state.step >= end_step or reason != "t_end"
                                 else "error", sim.state.step - start_step,
                                 _time.perf_counter() - start_wall)
            for tr in trackers:
                tr.finalize(sim, outcome)
    return outcome
