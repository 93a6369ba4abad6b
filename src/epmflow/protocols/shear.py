"""Simple shear in the bi-periodic geometry, at imposed shear rate or imposed shear stress.

* ``shear_rate``: ``Sigma_ext_dot = (0, mu gamma_dot)`` (the response of a purely elastic solid
  to the imposed strain rate), stressless start, ``G(0) = -1``: the mean stress relaxes by the
  mean plastic stress rate, so in steady state ``mu gamma_dot = <n sigma_xy> / tau`` exactly.
* ``shear_stress`` (creep): uniform ``sigma_xy = Sigma`` at t = 0, ``Sigma_ext_dot = 0`` and
  ``G(0) = 0``: the mean stress stays ``Sigma``; the macroscopic shear rate is the mean plastic
  shear rate ``2 <eps_pl_dot_xy> = <n sigma_xy> / (mu tau)`` (the mean elastic strain is
  constant).

Every simple-shear protocol (these two, and the time-dependent ones of
:mod:`epmflow.protocols.transient` and :mod:`epmflow.protocols.oscillatory`) convects its rows
when ``[convection] enabled = true`` (:class:`~epmflow.hooks.convection.ShearConvection`;
``"auto"``, the default, leaves simple shear unconvected: the paper fits its flow curve, Fig.
5, without convection).
"""

from __future__ import annotations

import numpy as np

from ..drive import Drive
from .base import Protocol

__all__ = ["SimpleShear", "ShearRate", "ShearStress"]


class SimpleShear(Protocol):
    """Base of the periodic simple-shear protocols: the convection hook."""

    geometry = "periodic"

    def hook_types(self) -> tuple[type, ...]:
        from ..hooks.convection import ShearConvection

        return (ShearConvection,) if self.convection else ()

    def recorders(self, sim) -> list:
        from ..observables.streamlines import StreamlineTotals

        return [StreamlineTotals()]


class ShearRate(SimpleShear):
    name = "shear_rate"
    reads = ("loading.shear_rate",)
    summary = "simple shear at imposed rate"
    mean_mode = "strain"
    strain_controlled = True

    def __init__(self, config):
        super().__init__(config)
        rate = float(config.loading.shear_rate)
        self._drive = Drive.at_rate(rate, config.material.mu)

    def drive(self, step: int) -> Drive:
        return self._drive

    def describe(self) -> str:
        return f"simple shear at imposed rate {self.config.loading.shear_rate:g}"


class ShearStress(SimpleShear):
    name = "shear_stress"
    summary = "creep: simple shear at imposed stress"
    own_fields = ("loading.shear_stress",)
    mean_mode = "stress"

    def __init__(self, config):
        super().__init__(config)
        self._drive = Drive.at_stress(0.0, config.material.mu)

    def drive(self, step: int) -> Drive:
        return self._drive

    def initial_stress(self) -> np.ndarray:
        s = np.zeros((2, self.ly, self.lx))
        s[1] = self.config.loading.shear_stress
        return s

    def attrs(self) -> dict:
        return {"shear_stress": float(self.config.loading.shear_stress)}

    def describe(self) -> str:
        return f"simple shear at imposed stress {self.config.loading.shear_stress:g}"
