r"""Plane Couette flow: the channel's walls, the upper one moving at ``[loading]
wall_velocity`` along x, the lower one at rest, no pressure gradient
(``[loading] protocol = "couette"``).

Moving the upper wall by ``V dt`` shears an elastic solid uniformly by ``V dt / W`` (``W`` the
distance between the walls), so the drive is the uniform external stress rate
``Sigma_ext_dot = (0, mu V / W)`` of eq. Master_eq on the wall-bounded propagator, whose walls
fix the macroscopic strain (its streamwise-mean mode relaxes the mean stress by the mean
plastic strain, as ``G(0) = -1`` does under strain control). The mean shear rate
``V / W`` is imposed (the recorded ``strain`` is ``V t / W``); in steady state
``mu V / W = <n sigma_xy> / tau``. Mechanical equilibrium keeps the streamline stress uniform
across the gap (the channel hook restores it, :mod:`epmflow.hooks.channel`), and the
streamline velocity is ``V y / W`` plus the plastic part, ``v = 0`` on the lower wall and
``V`` on the upper one (:mod:`epmflow.hooks.convection`). The local shear rate includes the
external rate: ``gamma_dot = (s_xy + Sigma_ext_dot_xy + (G * s)_xy) / mu``.

Stress-free start; every channel observable (profiles, local shear rates and their
fluctuations, yield angles, convection) is recorded as for the pressure-driven channel.
"""

from __future__ import annotations

from ..drive import Drive
from .channel import WallBounded

__all__ = ["Couette"]


class Couette(WallBounded):
    name = "couette"
    summary = "plane Couette flow, upper wall at wall_velocity"
    strain_controlled = True
    own_fields = ("channel", "loading.wall_velocity")

    def __init__(self, config):
        super().__init__(config)
        self.wall_velocity = float(config.loading.wall_velocity)
        self.affine_rate = self.wall_velocity / self.width
        mu = config.material.mu
        self._drive = Drive.at_rate(self.affine_rate, mu)

    def drive(self, step: int) -> Drive:
        return self._drive

    def channel_attrs(self) -> dict:
        return {"wall_velocity": self.wall_velocity, "mean_shear_rate": self.affine_rate,
                "grad_p": 0.0, **super().channel_attrs()}

    def attrs(self) -> dict:
        return {"wall_velocity": self.wall_velocity, "mean_shear_rate": self.affine_rate}

    def describe(self) -> str:
        return (f"plane Couette flow, width {self.ly} ({self.walls} walls), upper wall at "
                f"{self.wall_velocity:g} (mean shear rate {self.affine_rate:g})")
