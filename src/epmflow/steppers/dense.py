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

from ..drive import Drive
from ..dynamics import compiled, euler_update_sites
from ..hooks.base import NEEDS
from .base import Stepper

__all__ = ["DenseStepper", "take_step", "bind_update"]


def bind_update(sim, team: bool = True):
    """:func:`~epmflow.dynamics.euler_update_sites` compiled for ``sim``'s argument groups and
    its material (``sim.sites``: ``None`` for a uniform one, the specialisation that
    :func:`~epmflow.dynamics.euler_update` calls; compiled directly, so that a cold start
    does not compile the wrapper too: ~2 s). Call it with ``sim.sites`` last.

    With ``team`` (the default) and where it applies, the same update with its cache blocks
    on the transforms' threads (:func:`epmflow.threaded.team_update`: bit for bit the same
    step); ``team=False``: always the one-thread update."""
    if team:
        from ..threaded import team_update

        update = team_update(sim)
        if update is not None:
            return update
    probe = Drive.rest()
    return compiled(euler_update_sites, sim.lattice, sim.work, sim.params, probe, sim.draws,
                    sim.ledger, sim.sites)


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
