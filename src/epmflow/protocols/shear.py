"""Simple shear in the bi-periodic geometry, at imposed shear rate or imposed shear stress.

* ``shear_rate``: ``Sigma_ext_dot = (0, mu gamma_dot)`` (the response of a purely elastic solid
  to the imposed strain rate), stressless start, ``G(0) = -1``: the mean stress relaxes by the
  mean plastic stress rate, so in steady state ``mu gamma_dot = <n sigma_xy> / tau`` exactly.
* ``shear_stress`` (creep): uniform ``sigma_xy = Sigma`` at t = 0, ``Sigma_ext_dot = 0`` and
  ``G(0) = 0``: the mean stress stays ``Sigma``; the macroscopic shear rate is the mean plastic
  shear rate ``2 <eps_pl_dot_xy> = <n sigma_xy> / (mu tau)`` (the mean elastic strain is
  constant).
"""

from __future__ import annotations

import numpy as np

from .base import Protocol

__all__ = ["ShearRate", "ShearStress"]


class ShearRate(Protocol):
    name = "shear_rate"
    geometry = "periodic"
    mean_mode = "strain"

    @property
    def imposed_rate(self) -> float:
        return self.config.loading.shear_rate

    def external_rate(self) -> tuple[float, float]:
        return (0.0, self.config.material.mu * self.config.loading.shear_rate)

    def describe(self) -> str:
        return f"simple shear at imposed rate {self.config.loading.shear_rate:g}"


class ShearStress(Protocol):
    name = "shear_stress"
    geometry = "periodic"
    mean_mode = "stress"

    def initial_stress(self) -> np.ndarray:
        s = np.zeros((2, self.ly, self.lx))
        s[1] = self.config.loading.shear_stress
        return s

    def describe(self) -> str:
        return f"simple shear at imposed stress {self.config.loading.shear_stress:g}"
