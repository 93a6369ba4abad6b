"""The interface every stepping path implements, and the registry that orders them.

A *stepper* takes steps of the same Markov chain (the dense step of :mod:`epmflow.dynamics`)
by its own means. The :class:`~epmflow.simulation.Simulation` keeps the steppers that
:meth:`Stepper.supports` its protocol and configuration, in the registry's priority order,
and before every stretch of steps asks them in turn whether they :meth:`Stepper.wants` the
current state and drive; the first that does takes up to the number of steps allowed
(:meth:`Stepper.advance`). The lowest-priority stepper (dense) always wants, so the loop
never stalls, and a stepper that takes many steps in one call stops as soon as a stepper of
higher priority would want the state (``preempt``).

A new stepping path is one module in this package with one subclass: setting ``name``
registers it (``priority`` orders it). It reads the run's arrays through the simulation's
argument groups (``sim.lattice``, ``sim.work``, ``sim.params``, ``sim.draws``;
:mod:`epmflow.dynamics`) and closes every step it takes in ``sim.ledger`` through
:func:`epmflow.ledger.close_step` (or :func:`~epmflow.ledger.close_drift` for steps it
skips), never by writing the step count, the strain, the plastic count or the sums itself. It
keeps whatever else it needs in itself; what must survive a restart it returns from
:meth:`Stepper.get_state` (a dict of arrays, saved by the checkpoint like every other part of a
run) and takes back in :meth:`Stepper.set_state`.

Which protocols a stepper takes
-------------------------------
:meth:`Stepper.supports` is one rule for every stepper: the stepper ``provides`` every need
of the protocol's step hooks (:func:`epmflow.hooks.base.takes`), and its own conditions hold
(:meth:`Stepper.applies`: the backend, the ``[run]`` switches, the geometry, the material).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from ..drive import Drive
from ..hooks.base import takes

if TYPE_CHECKING:  # pragma: no cover
    from ..simulation import Simulation

__all__ = ["Stepper", "STEPPERS", "MIN_STRETCH", "take_steps"]

STEPPERS: dict[str, type[Stepper]] = {}
"""Registered steppers by name, in priority order (first asked first)."""

MIN_STRETCH = 256
"""Steps of constant drive below which the steppers that assume a constant drive (thinned
segments, event-driven jumps) leave the steps to the others: a drive that changes every step
(oscillatory shear) would renew their bookkeeping every step."""


class Stepper:
    """Base stepping path. Subclasses set ``name`` and ``priority`` and override the hooks.

    Attributes
    ----------
    sim : Simulation
        The simulation whose arrays the stepper advances.
    steps : int
        Steps this stepper has taken (reported in the run's ``stepping_paths`` attribute).
    preempt : list of Stepper
        The simulation's steppers of higher priority (set by the simulation): a stepper that
        takes several steps in one call stops before a step that one of them wants.
    """

    name: ClassVar[str] = "abstract"
    priority: ClassVar[int] = 100
    keeps_row_sums: ClassVar[bool] = True  # maintains sim.work's row sums and the yields
    provides: ClassVar[frozenset[str]] = frozenset()
    """The step-hook needs (:data:`epmflow.hooks.base.NEEDS`) this path serves."""

    def __init_subclass__(cls, register: bool | None = None, **kwargs):
        super().__init_subclass__(**kwargs)
        if register is None:
            register = cls.__dict__.get("name", "abstract") != "abstract"
        if register:
            STEPPERS[cls.name] = cls
            ordered = sorted(STEPPERS.items(), key=lambda kv: kv[1].priority)
            STEPPERS.clear()
            STEPPERS.update(ordered)

    def __init__(self, sim: Simulation):
        self.sim = sim
        self.steps = 0
        self.preempt = []
        self._start = 0  # the first step this path may take (automatic paths: auto_start_step)

    @property
    def preempt(self) -> list[Stepper]:
        return self._preempt

    @preempt.setter
    def preempt(self, steppers) -> None:
        self._preempt = list(steppers)
        self._wants = tuple(s.wants for s in self._preempt)  # bound once: asked every step

    # -- what the simulation asks ------------------------------------------------------
    @classmethod
    def supports(cls, protocol, config) -> bool:
        """Whether this path can step ``protocol`` under ``config`` at all: it provides what
        the protocol's hooks need, and :meth:`applies`. (Static: from the configuration.)"""
        return takes(cls.provides, protocol.hook_types()) and cls.applies(protocol, config)

    @classmethod
    def applies(cls, protocol, config) -> bool:
        """The path's own conditions (the backend, the ``[run]`` switches, the geometry, the
        material), besides the hooks."""
        return False

    def wants(self, drive: Drive) -> bool:
        """Whether it takes the next steps from the current state under ``drive``."""
        return False

    def advance(self, drive: Drive, max_steps: int) -> int:  # pragma: no cover - interface
        """Take between 0 and ``max_steps`` steps under ``drive`` (constant over them);
        return how many. 0 hands the step to the next stepper."""
        raise NotImplementedError

    def preempted(self, drive: Drive) -> bool:
        """Whether a stepper of higher priority wants the state."""
        for wants in self._wants:
            if wants(drive):
                return True
        return False

    def end_call(self) -> None:
        """Called when ``Simulation.advance`` returns: leave ``sim.state`` complete and
        current (a stepper with lazy bookkeeping evaluates it here)."""

    def sync_host(self) -> None:
        """Copy a state kept elsewhere (a device) into ``sim.state``."""

    # -- restarts ----------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray] | None:
        """What a restart needs beyond ``sim.state`` (None: nothing)."""
        return None

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Take back what :meth:`get_state` returned."""

    def waiting(self) -> bool:
        """Whether the run is still before ``self._start``, the first step this (automatic)
        path may take (:func:`auto_start_step`); once past it, ``_start`` is 0 and a caller's
        ``if self._start and self.waiting()`` costs one attribute test a step."""
        if self.sim.state.step < self._start:
            return True
        self._start = 0
        return False

    def counters(self) -> dict[str, int]:
        """Counts worth reporting (steps, and the stepper's own)."""
        return {self.name: self.steps}


def varies(config) -> bool:
    """Whether the material varies from block to block (``[material] rows`` or ``sites``):
    the dense, sparse and event-driven steppers take it (their kernels read per-block values,
    :class:`~epmflow.material.Sites`); the thinned one, whose tabulated laws have the scalars
    built in, declines, and the GPU backend refuses it."""
    return bool(config.material.rows or config.material.sites)


def auto_start_step(config, setting: int) -> int:
    """The first step an automatic event path may take: for ``setting`` -1 (its
    ``run.sparse_max_plastic`` or ``run.thinned_max_plastic``), the step after the run's first
    ``run.auto_after_updates`` site updates or its first ``run.auto_after_steps`` steps,
    whichever comes first; 0 (from the start) for an explicit setting.

    A run no longer than that costs well under a second on the dense path (the updates bound
    the cost of large lattices, the steps the per-step overhead of small ones), which an event
    path could not shorten by more, while the event paths' kernels take tens of seconds to
    compile on a first run (docs/performance.md, "The first run"). Counted in the run's own
    steps (``state.step``), so that a run continued from a checkpoint, or to a later
    ``t_end``, steps as the same run taken straight."""
    run_cfg = config.run
    if setting >= 0 or run_cfg.auto_after_updates == 0 or run_cfg.auto_after_steps == 0:
        return 0
    sites = config.lattice.lx * config.lattice.ly
    return min(run_cfg.auto_after_steps, -(-run_cfg.auto_after_updates // sites))


def take_steps(protocol, steppers, step: int, target: int, stop=None) -> int:
    """Step from ``step`` towards ``target`` the way every run does: before every stretch of
    constant drive, ask ``steppers`` in order whether they want the state, and let the first
    that takes a step take up to the stretch's length. Ends at ``target``, when no stepper
    takes a step, or when ``stop()`` (called before every stretch) is true; returns the step
    reached. Used by :meth:`Simulation.advance <epmflow.simulation.Simulation.advance>` and
    by an ensemble's replica that leaves the batch."""
    while step < target and not (stop is not None and stop()):
        drive = protocol.drive(step)
        limit = min(target - step, drive.steps)
        k = 0
        for stepper in steppers:
            if stepper.wants(drive):
                k = stepper.advance(drive, limit)
                if k:
                    break
        if not k:
            break
        step += k
    return step
