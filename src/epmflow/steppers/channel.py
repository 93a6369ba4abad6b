r"""Channel steps: the dense channel step with the channel's hook in one compiled call.

The channel (and plane Couette flow, and the Couette cell) is stepped by the dense stepper with
its step hook around every step (:func:`epmflow.steppers.dense.take_step`): per step the
propagator's response, then the hook's ``before_update`` (the local shear rate), the Euler
update and the hook's ``after_update`` (velocities, homogeneity, profiles, windows,
convection), three Python-level calls that rebuild and unbox some fifty arrays each step. This
path makes one compiled call per step, :func:`epmflow.hooks.channel.channel_step`, which runs
the same kernels in the same order: the trajectory, the running sums, the channel's
observables (velocity, shear-rate windows and fluctuations, yield angles, fluidity's sums) and
the use of the generator are the dense path's **bit for bit** (tested over the whole state,
``tests/test_conformance.py``).

Why not a sparse, thinned or event-driven path
----------------------------------------------
The plug does not make a channel sparse at the paper's wall stresses. Measured at width 24,
``lx = 128``, ``sigma_w = 0.48`` (0.36), after 200 tau: 165 (91) plastic blocks on average,
on 20 (18) of the 24 rows; 72 % (64 %) of all blocks above ``sigma_uy``, where the yield rate
is not zero; only 4 (6) central rows with every block below it; about two switches per step.
The sparse step's columns cost ``n_plastic N`` per step (the FFT step is cheaper beyond ~9
plastic blocks here, :func:`~epmflow.steppers.sparse.auto_sparse_max`); thinned segments cost
``n_plastic^2`` per step plus ``N n_plastic`` per renewal, at a renewal rate that grows with
``n_plastic`` (their crossover is ~30 plastic blocks at this size,
:func:`~epmflow.steppers.thinned.auto_thinned_max`), and convection shifts a row every few
tens of steps, each of which ends a segment; jumps need no plastic block at all. Lazy plug
rows would skip at most the 4-6 rows' elementwise work, a few per cent of a step whose cost
is mostly the propagator's transforms (docs/channel.md, "Cost of a step"). So the path keeps
the dense response (FFT; the sparse stepper's columns where it wants the state) and removes
what is not the physics: the per-step Python work around the hook.

Which runs it takes: protocols whose only step hook is the channel's
(:class:`~epmflow.hooks.channel.ChannelHook`: the channel with either wall placement, plane
Couette flow, the Couette cell), on the CPU, unless ``run.sparse_max_plastic = 0`` and
``run.thinned_max_plastic = 0`` (which keep every protocol on the dense stepper). Wall noise
adds sources through a hook of its own: its runs stay on the dense steps.
"""

from __future__ import annotations

from ..drive import Drive
from ..dynamics import compiled
from ..hooks.channel import ChannelHook, channel_step
from .base import Stepper

__all__ = ["ChannelStepper"]


class ChannelStepper(Stepper):
    """The dense channel step with the channel's hook fused into one compiled call per step
    (exact: the dense trajectory bit for bit); see the module docstring."""

    name = "channel"
    priority = 80  # after sparse (it takes the steps with few plastic blocks), before dense
    # the channel hook's needs: it does the hook's work inside its kernel, every step
    provides = frozenset({"every_step", "writes_stress", "row_plastic_rates", "moves_rows",
                          "draws"})

    def __init__(self, sim):
        super().__init__(sim)
        hooks = list(getattr(sim, "hooks", ()))
        # (only a channel hook alone: a stepper forced onto another run leaves it to dense)
        self._hook = hooks[0] if len(hooks) == 1 and type(hooks[0]) is ChannelHook else None
        self._step = None  # compiled on the first step this path takes

    @classmethod
    def applies(cls, protocol, config) -> bool:
        run_cfg = config.run
        if run_cfg.backend != "cpu":
            return False
        if run_cfg.sparse_max_plastic == 0 and run_cfg.thinned_max_plastic == 0:
            return False  # the switch that keeps every protocol on the dense stepper
        return tuple(protocol.hook_types()) == (ChannelHook,)

    def wants(self, drive: Drive) -> bool:
        return self._hook is not None

    def advance(self, drive: Drive, max_steps: int) -> int:
        sim = self.sim
        args = (sim.lattice, sim.work, sim.params, drive, sim.draws, sim.ledger, sim.sites,
                *self._hook.kernel())
        if self._step is None:
            self._step = compiled(channel_step, *args)
        step = self._step
        convolve = sim.propagator.convolve
        ensure = sim.pool.ensure
        n_plastic = sim.ledger.n_plastic
        preempted = self.preempted
        done = 0
        while done < max_steps and not sim.interrupted:
            if done and preempted(drive):
                break
            if n_plastic[0]:
                convolve()
            ensure()
            step(*args)
            done += 1
        self.steps += done
        return done
