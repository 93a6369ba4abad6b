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
    state, rng, pool
        Restored state, generator and unused pool values (resume); by default a fresh
        all-elastic state and ``default_rng(SeedSequence(config.run.seed))``.
    """

    def __init__(self, config: Config, state: State | None = None,
                 rng: np.random.Generator | None = None, pool: np.ndarray | None = None):
        self.config = config
        m = config.material
        self.material = Material(m.mu, m.tau, m.sigma_y, m.sigma_uy, m.x_loc, m.x_res)
        self.protocol = build_protocol(config)
        run_cfg = config.run
        self.dt = float(run_cfg.dt)
        backend = None if run_cfg.fft_backend == "auto" else run_cfg.fft_backend
        self.propagator = build_propagator(
            self.protocol.geometry, config.lattice.lx, config.lattice.ly,
            refine=config.lattice.refine, mean_mode=self.protocol.mean_mode,
            fft_backend=backend, fft_threads=run_cfg.fft_threads or None)
        self.rng = rng if rng is not None else np.random.default_rng(
            np.random.SeedSequence(run_cfg.seed))
        if state is None:
            state = initial_state(self.protocol.initial_stress(), self.rng)
        self.state = state
        self.pool = ExponentialPool(self.rng, state.plastic.size, pool)
        self.inert = np.ascontiguousarray(self.protocol.inert_mask(), dtype=np.uint8)
        self._row_switches = np.zeros(state.plastic.shape[0], dtype=np.int64)
        self.stats = np.zeros(N_STATS)  # cumulative sums of per-step lattice means
        self.interrupted = False
        self.n_plastic = plastic_source(self.state.stress, self.state.plastic,
                                        1.0 / self.material.tau, self.propagator.buffer)

    # -- derived quantities -----------------------------------------------------------
    @property
    def time(self) -> float:
        return self.state.step * self.dt

    @property
    def shape(self) -> tuple[int, int]:
        return self.propagator.shape

    # -- stepping ---------------------------------------------------------------------
    def advance(self, n_steps: int) -> int:
        """Take up to ``n_steps`` steps (fewer if interrupted); returns the steps taken."""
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
        done = 0
        for _ in range(int(n_steps)):
            if self.interrupted:
                break
            if self.n_plastic:
                prop.convolve()
            pool.ensure()
            self.n_plastic, pl_rate = euler_update(
                sxx, sxy, plastic, inert, clock, rows, wxx, wxy, self.n_plastic,
                ext_xx, ext_xy, dt, inv_tau, inv_mu, mat.sigma_y, mat.sigma_uy, mat.x_loc,
                mat.x_res, pool.values, pool.cursor, stats)
            st.strain += dt * (imposed if imposed is not None else pl_rate)
            st.step += 1
            done += 1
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


def _steps_for(interval: float, dt: float) -> int:
    return max(1, int(round(interval / dt)))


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
