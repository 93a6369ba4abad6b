r"""Start-up shear and relaxation after cessation: simple shear under a piecewise-constant
imposed rate (strain control, ``G(0) = -1``, as ``shear_rate``).

* ``startup``: rest at zero rate for ``[startup] waiting_time`` (aging), then shear at
  ``[loading] shear_rate``; from a stress-free state, or from the stresses and plastic states
  of a checkpoint (``[startup] initial_state``, e.g. a flowing state that then ages at rest).
  The clocks of such a state are drawn afresh from this run's generator: by memorylessness
  every block's remaining Exp(1) threshold may be redrawn, and runs with other seeds from the
  same checkpoint are then independent continuations. The strain is counted from the start of
  the run (it stays 0 during the rest); the stress overshoot is read against the strain since
  shearing started (:func:`epmflow.analysis.transients.startup_overshoot`).
* ``relaxation``: shear at ``[loading] shear_rate`` from a stress-free state up to
  ``[relaxation] preshear_strain``, then rate 0: the stress relaxes by plastic events to a
  residual stress (:func:`epmflow.analysis.transients.relaxation_analysis`).

The switch happens on a step boundary (the waiting time and the cessation time are rounded to
whole steps; the attributes hold the rounded values). Each stage is a constant drive whose
``steps`` count to the switch, so thinned segments and jumps apply within a stage and end at
the switch.
"""

from __future__ import annotations

import numpy as np

from ..drive import Drive
from ..dynamics import State
from .shear import SimpleShear

__all__ = ["Startup", "Relaxation"]


class _TwoStages(SimpleShear):
    reads = ("loading.shear_rate",)
    """Rate ``first`` for ``switch_step`` steps, then rate ``second``."""

    mean_mode = "strain"
    strain_controlled = True
    switch_step = 0
    first = 0.0
    second = 0.0

    def drive(self, step: int) -> Drive:
        mu = self.config.material.mu
        if step < self.switch_step:
            return Drive.at_rate(self.first, mu, steps=self.switch_step - step)
        return Drive.at_rate(self.second, mu)


class Startup(_TwoStages):
    name = "startup"
    summary = "start-up shear at shear_rate after a rest"
    own_fields = ("startup",)

    def __init__(self, config):
        super().__init__(config)
        st = config.startup
        self.shear_rate = float(config.loading.shear_rate)
        self.switch_step = int(round(st.waiting_time / self.dt))
        self.waiting_time = self.switch_step * self.dt
        self.first, self.second = 0.0, self.shear_rate
        self._initial = None
        if st.initial_state:
            self._initial = _checkpoint_fields(st.initial_state, self.ly, self.lx)

    def initial_state(self, rng: np.random.Generator) -> State | None:
        if self._initial is None:
            return None
        stress, plastic = self._initial
        ly, lx = plastic.shape
        return State(stress=stress.copy(), plastic=plastic.copy(),
                     clock=rng.standard_exponential((ly, lx)), line_displacement=np.zeros(ly),
                     row_shift=np.zeros(ly, dtype=np.int64))

    def sample_interval(self) -> float:
        return max(1, round(self.config.startup.sample_strain / self.shear_rate / self.dt)) \
            * self.dt

    def attrs(self) -> dict:
        return {"shear_rate": self.shear_rate, "waiting_time": self.waiting_time,
                "initial_state": self.config.startup.initial_state or "stress-free"}

    def describe(self) -> str:
        start = self.config.startup.initial_state or "a stress-free state"
        return (f"start-up shear at rate {self.shear_rate:g} after a rest of "
                f"{self.waiting_time:g} tau from {start}")


class Relaxation(_TwoStages):
    name = "relaxation"
    summary = "relaxation: shear at shear_rate, then rate 0"
    own_fields = ("relaxation",)

    def __init__(self, config):
        super().__init__(config)
        rel = config.relaxation
        self.shear_rate = float(config.loading.shear_rate)
        self.switch_step = max(1, int(round(rel.preshear_strain / self.shear_rate / self.dt)))
        self.cessation_time = self.switch_step * self.dt
        self.first, self.second = self.shear_rate, 0.0

    def sample_interval(self) -> float:
        return max(1, round(self.config.relaxation.sample_interval / self.dt)) * self.dt

    def attrs(self) -> dict:
        return {"shear_rate": self.shear_rate, "cessation_time": self.cessation_time,
                "preshear_strain": self.shear_rate * self.cessation_time}

    def describe(self) -> str:
        return (f"relaxation after shear at rate {self.shear_rate:g} up to strain "
                f"{self.shear_rate * self.cessation_time:g}")


def _checkpoint_fields(path: str, ly: int, lx: int) -> tuple[np.ndarray, np.ndarray]:
    """The stresses and plastic states of a checkpoint (checked against the lattice)."""
    from ..io import open_dataset

    try:
        ds = open_dataset(path)
        stress = np.ascontiguousarray(ds["state_stress"].values, dtype=float)
        plastic = np.ascontiguousarray(ds["state_plastic"].values, dtype=np.uint8)
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"startup.initial_state: {path} is not a readable epmflow "
                         f"checkpoint ({err})") from None
    if plastic.shape != (ly, lx):
        raise ValueError(f"startup.initial_state: {path} holds a {plastic.shape[1]} x "
                         f"{plastic.shape[0]} lattice, the configuration {lx} x {ly}")
    return stress, plastic
