"""Step hooks: per-step machinery that changes the state or draws random numbers.

A hook is called around every Euler update (:func:`epmflow.steppers.dense.take_step`):
``before_update(drive)`` once the response ``G * s`` of the step is in ``sim.work``, and
``after_update(drive)`` after the update, the switches and the step count. Hooks are not
observers: the channel's restores streamline homogeneity (it changes stresses), convection
shifts rows and redraws its offset from the run's pool. So a protocol with hooks is stepped
only by the steppers that call them every step (dense and sparse); the others' ``supports``
checks ``protocol.has_step_hooks()``.

A hook keeps its running sums in itself; what a restart needs it returns from
:meth:`StepHook.get_state` (saved by the checkpoint like the steppers' state).
"""

from __future__ import annotations

import numpy as np

from ..dynamics import Drive

__all__ = ["StepHook", "draw_uniform"]


class StepHook:
    """Base hook; ``name`` keys its state in checkpoints and ``sim.hook(name)``."""

    name = "abstract"

    def __init__(self, sim):
        self.sim = sim

    def before_update(self, drive: Drive) -> None:
        """After the response of the step, before the Euler update."""

    def after_update(self, drive: Drive) -> None:
        """After the Euler update, the switches and ``state.step += 1``."""

    def get_state(self) -> dict[str, np.ndarray] | None:
        return None

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        pass

    def attrs(self) -> dict:
        """Attributes the hook adds to the run's Dataset (its settings)."""
        return {}


def draw_uniform(pool) -> float:
    """A uniform variate ``1 - exp(-E)`` from the run's :class:`~epmflow.dynamics.
    ExponentialPool` (so every stepping path consumes the generator identically)."""
    e = pool.values[pool.cursor[0]]
    pool.cursor[0] += 1
    return float(-np.expm1(-e))
