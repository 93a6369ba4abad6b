"""Step hooks: per-step machinery that changes the state or draws random numbers.

A hook is called around every Euler update (:func:`epmflow.steppers.dense.take_step`):
``before_update(drive)`` once the response ``G * s`` of the step is in ``sim.work``, and
``after_update(drive)`` after the update and the step's close in the ledger. Hooks are not
observers: the channel's restores streamline homogeneity (it changes stresses), convection
shifts rows and redraws its offset from the run's pool.

What a hook needs of a stepping path
------------------------------------
Every hook class declares ``needs``, a set of names from :data:`NEEDS`, and every stepper
class declares ``provides`` (:class:`~epmflow.steppers.base.Stepper`). One rule
(:func:`takes`) decides whether a stepper can step a protocol: every need of every hook of the
protocol is among what the stepper provides. A hook class that declares no needs, or a need
that is not in :data:`NEEDS`, is refused when the class is defined; a need that a stepper does
not list is declined by it, never silently accepted.

A hook keeps its running sums in itself; what a restart needs it returns from
:meth:`StepHook.get_state` (saved by the checkpoint like the steppers' state).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..drive import Drive

__all__ = ["StepHook", "NEEDS", "takes"]

NEEDS: dict[str, str] = {
    "every_step": "its before_update / after_update called around every single step, with "
                  "the whole state current (a Python-level hook)",
    "writes_stress": "it changes block stresses outside the Euler update (the channel's "
                     "streamline homogeneity)",
    "adds_sources": "it adds plastic sources besides n sigma / tau of the plastic blocks "
                    "(wall noise), so the response is not that of the plastic blocks alone",
    "row_plastic_rates": "each row's plastic shear rate at the start of every step",
    "moves_rows": "it shifts whole rows of the state (convection)",
    "draws": "it takes values from the run's pool (the stepping path must consume the pool "
             "in step order)",
}
"""What a step hook may need of the stepping path that runs it, by name."""


class StepHook:
    """Base hook; ``name`` keys its state in checkpoints and ``sim.hook(name)``; ``needs``
    (a subset of :data:`NEEDS`) says what a stepper must provide to run it."""

    name: ClassVar[str] = "abstract"
    needs: ClassVar[frozenset[str]] = frozenset()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        needs = cls.__dict__.get("needs")
        if not isinstance(needs, frozenset) or not needs:
            raise TypeError(f"step hook {cls.__name__}: declare needs, a non-empty frozenset "
                            f"of {sorted(NEEDS)}")
        unknown = needs - NEEDS.keys()
        if unknown:
            raise TypeError(f"step hook {cls.__name__}: unknown needs {sorted(unknown)}; "
                            f"known: {sorted(NEEDS)}")

    def __init__(self, sim):
        self.sim = sim

    def before_update(self, drive: Drive) -> None:
        """After the response of the step, before the Euler update."""

    def after_update(self, drive: Drive) -> None:
        """After the Euler update and the step's close (``state.step`` is the new step)."""

    def get_state(self) -> dict[str, np.ndarray] | None:
        return None

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        pass

    def attrs(self) -> dict:
        """Attributes the hook adds to the run's Dataset (its settings)."""
        return {}


def takes(provides: frozenset[str], hook_types) -> bool:
    """The rule: whether a stepper that provides ``provides`` can run hooks of the classes
    ``hook_types`` (every need of every hook provided)."""
    return all(h.needs <= provides for h in hook_types)
