"""A stress ramp: simple shear whose imposed shear stress rises at a constant rate.

``[loading] protocol = "stress_ramp"``: the mean shear stress starts from the initial state's
(a stressless lattice) and rises at ``[loading] stress_rate`` (sigma_y / tau); with
``stress_max`` it is held at that stress once reached (after ``round(stress_max / (stress_rate
dt))`` steps: the held stress is that many steps' worth, within ``stress_rate dt / 2`` of
``stress_max``), else it rises until the run ends. Stress control (``G(0) = 0``): the external
stress rate ``Sigma_ext_dot = (0, stress_rate)`` is the rate of the mean stress, and the
macroscopic strain rate is the plastic rate plus ``stress_rate / mu``
(:meth:`epmflow.drive.Drive.at_stress`): while no block has yielded the strain is the stress
over the modulus, ``gamma = Sigma / mu``, the elastic loading of the shear-rate protocol; past
the yield stress it runs away. The flow-curve analogue of a rheometer's stress sweep.
"""

from __future__ import annotations

from ..drive import NEVER, Drive
from .shear import SimpleShear

__all__ = ["StressRamp"]


class StressRamp(SimpleShear):
    name = "stress_ramp"
    summary = "simple shear at a shear stress rising at stress_rate (held at stress_max)"
    own_fields = ("loading.stress_rate", "loading.stress_max")
    mean_mode = "stress"

    def __init__(self, config):
        super().__init__(config)
        load = config.loading
        mu = float(config.material.mu)
        self.stress_rate = float(load.stress_rate)
        self.stress_max = None if load.stress_max is None else float(load.stress_max)
        self.hold_step = NEVER if self.stress_max is None else \
            max(1, int(round(self.stress_max / (self.stress_rate * self.dt))))
        self._ramp = Drive.at_stress(self.stress_rate, mu)
        self._hold = Drive.at_stress(0.0, mu)

    def drive(self, step: int) -> Drive:
        if step < self.hold_step:
            return self._ramp._replace(steps=self.hold_step - step) \
                if self.hold_step < NEVER else self._ramp
        return self._hold

    def attrs(self) -> dict:
        out = {"stress_rate": self.stress_rate}
        if self.stress_max is not None:
            out["stress_max"] = self.stress_max
            out["held_stress"] = self.hold_step * self.dt * self.stress_rate
        return out

    def describe(self) -> str:
        held = "" if self.stress_max is None else f", held at {self.stress_max:g}"
        return f"simple shear at a stress rising at {self.stress_rate:g} sigma_y/tau{held}"
