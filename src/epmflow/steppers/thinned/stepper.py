"""The thinned stepping path as a :class:`~epmflow.steppers.base.Stepper` (see
:mod:`epmflow.steppers.thinned`): when it applies, its segment and compiled kernels, and its
checkpointed state."""

from __future__ import annotations

import numpy as np

from ...drive import Drive
from ...hooks.convection import Convection
from ..base import MIN_STRETCH, Stepper, auto_start_step, varies
from ..sparse import SparseKernel
from .segment import (
    ENERGY_STATE,
    MAX_CAP,
    SEGMENT_STATE,
    Norms,
    Segment,
    _block_norms,
    _chunk_mins,
    _column_sums,
    auto_thinned_max,
    correlation_table,
    pair_matrices,
    peek_segment,
    project_field,
)
from .steps import thinned_steps

__all__ = ["ThinnedStepper"]


class ThinnedStepper(Stepper):
    """Thinned segments (statistically exact, lazy far field) up to ``thinned_max`` plastic
    blocks (``run.thinned_max_plastic``; -1: :func:`auto_thinned_max`); see the package
    docstring. The open segment is the stepper's state (checkpointed)."""

    name = "thinned"
    priority = 20
    # row plastic rates, row shifts and pool draws: convection, run with the hook's kernels
    provides = frozenset({"row_plastic_rates", "moves_rows", "draws"})

    def __init__(self, sim):
        super().__init__(sim)
        run_cfg = sim.config.run
        ly, lx = sim.shape
        n = ly * lx
        wanted = (run_cfg.thinned_max_plastic if run_cfg.thinned_max_plastic >= 0
                  else auto_thinned_max(ly, lx))
        self.n_max = min(wanted, n, MAX_CAP)  # what a Segment can hold
        self._seg = None
        self._kernels = None
        self._drive = None  # the drive of the open segment
        self._convection = [h for h in sim.hooks if "moves_rows" in h.needs]
        if len(self._convection) > 1 or not all(hasattr(h, "arrays")
                                                for h in self._convection):
            raise ValueError("thinned steps run one convection hook, with its kernels")
        self._rowsum = np.zeros(ly)
        self._open = False  # mirrors segment.open[0] (wants() is asked before every step)
        self._start = auto_start_step(sim.config, run_cfg.thinned_max_plastic)

    @classmethod
    def applies(cls, protocol, config) -> bool:
        run_cfg = config.run
        if (run_cfg.backend != "cpu" or run_cfg.thinned_max_plastic == 0 or varies(config)
                or protocol.geometry != "periodic"):  # (the energy's correlation table)
            return False
        if run_cfg.thinned_max_plastic > 0:
            return True
        return auto_thinned_max(config.lattice.ly, config.lattice.lx) > 0

    def _conv(self) -> tuple[Convection, bool]:
        """The convection hook's arrays (current for the state), or idle ones."""
        if self._convection:
            return self._convection[0].arrays(), True
        if not hasattr(self, "_idle"):
            self._idle = Convection.idle()
        return self._idle, False

    # -- the segment and its compiled kernels (built on first use) ---------------------
    @property
    def segment(self) -> Segment:
        if self._seg is None:
            sim = self.sim
            ker = sim.shared("columns", lambda: SparseKernel(sim.propagator))
            ly, lx = sim.shape
            n = ly * lx
            self._cols = ker.columns
            self._norms = Norms(_block_norms(ker.table),
                                _column_sums(ker.table, ker.periodic, ly),
                                correlation_table(ker.table))
            self._seg = Segment.empty(n, max(1, min(4 * self.n_max, n, MAX_CAP)))
        return self._seg

    def _bind(self, drive: Drive):
        if self._kernels is None:
            from ...dynamics import compiled

            sim = self.sim
            seg = self.segment
            conv, on = self._conv()
            self._kernels = (
                compiled(thinned_steps, 1, 1, sim.lattice, sim.work, sim.params, drive,
                         sim.draws, sim.ledger, seg, self._cols, self._norms, conv, on,
                         self._rowsum),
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
        if self._start and self.waiting():  # (an automatic path, before its first step)
            return False
        return self._open or (self.sim.n_plastic <= self.n_max and drive.steps >= MIN_STRETCH)

    def _close(self, drive: Drive) -> None:
        """Evaluate the open segment into the state and close it (before a new drive)."""
        sim = self.sim
        self._bind(drive)[1](sim.lattice, sim.params, drive, self._seg, self._cols)
        self._seg.open[0] = 0
        self._open = False
        sim.refresh_source()

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        if self.open and self._drive is not None and not drive.same_law(self._drive):
            self._close(self._drive)  # the segment belongs to another drive
        steps_kernel, _ = self._bind(drive)
        self._drive = drive
        sim.pool.ensure()
        seg = self.segment
        conv, on = self._conv()
        limit = min(max_steps, drive.steps)
        k = steps_kernel(limit, self.n_max, sim.lattice, sim.work, sim.params, drive,
                         sim.draws, sim.ledger, seg, self._cols, self._norms, conv, on,
                         self._rowsum)
        self.steps += k
        self._open = bool(seg.open[0])
        if not self._open:  # the dense and sparse steps take the source from the buffer
            sim.refresh_source()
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
            if name in state:
                getattr(seg, name)[...] = state[name]
        cols = self._cols
        pair_matrices(seg.idx, 0, int(seg.count[0]), seg.gpp, seg.mpp, cols.table,
                      self._norms.mtab, cols.periodic, cols.ly)
        _chunk_mins(seg.fire, seg.cmin)
        self._open = bool(seg.open[0])
        if self._open and not set(ENERGY_STATE) <= set(state):
            self._energy_from_state()

    def _energy_from_state(self) -> None:
        """An open segment of a checkpoint written before the elastic energy: its energy
        terms from the state, which holds the segment's current field."""
        sim = self.sim
        seg = self._seg
        cols = self._cols
        lat = sim.lattice
        inv_mu = sim.params.inv_mu
        seg.energy[0] = float(np.mean(lat.sxx ** 2 + lat.sxy ** 2)) * 0.5 * inv_mu
        for a in range(int(seg.count[0])):
            seg.proj[:, a] = project_field(lat.sxx, lat.sxy, int(seg.idx[a]), cols.table,
                                           cols.periodic, cols.ly)
        drive = sim.protocol.drive(sim.state.step)
        t = int(seg.step[0]) * sim.dt
        ext_xx, ext_xy = drive.ext_xx, drive.ext_xy
        lin = (ext_xx * seg.ref_xx[0] + ext_xy * seg.ref_xy[0]) * inv_mu
        quad = 0.5 * (ext_xx ** 2 + ext_xy ** 2) * inv_mu
        seg.ref_energy[0] = seg.energy[0] - t * (lin + t * quad)
