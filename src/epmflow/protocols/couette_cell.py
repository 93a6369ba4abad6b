r"""The wide-gap Couette cell of a rheometer, in the planar approximation
(``[loading] protocol = "couette_cell"``, ``[couette_cell]``).

Geometry. The gap between the inner cylinder (radius ``R_i = [couette_cell] inner_radius``)
and the outer one is the channel's strip between two no-slip walls, x periodic along the
circumference: ``y = r - R_i``, row 0 next to the inner cylinder, the outer cylinder at
``y = W`` (``W`` the channel width: ``ly``, or ``ly - 1`` with centre walls) and at rest. What
the approximation keeps is the stress profile of the cell: the torque balance of a ring of
radius ``r``, ``d (r^2 sigma_{r theta}) / dr = 0``, makes the mean shear stress

.. math::  \sigma(y) = \sigma_i \left(\frac{R_i}{R_i + y}\right)^2

with ``sigma_i`` the stress at the inner cylinder (``[loading] wall_stress``: torque
``T = 2 pi R_i^2 sigma_i`` per unit height); row ``j`` gets ``y = y_j`` its centre's
distance from the inner wall (``j + 1/2`` with boundary walls). What it leaves out is the
curvature: the elastic propagator is the planar channel's (:mod:`epmflow.propagators.channel`),
with no ``1/r`` terms, no hoop stress, and the same circumference at every radius.

Sign. The inner cylinder moves along +x and the outer one is at rest, so ``du_x / dy < 0``:
the shear rate and the shear stress of the lattice are negative,
``line_stress_xy = -sigma_i (R_i / (R_i + y))^2``, and ``velocity_mean`` is positive, falling
from the inner wall's velocity to 0 (as ``sigma_{r theta}`` of a cell whose inner cylinder turns
forward). ``wall_stress``, ``torque`` and ``wall_velocity`` are magnitudes.

The mean mode. Between the channel's fixed walls the streamwise-mean mode holds the total
strain fixed; under a one-signed stress profile that would relax the stress and stop the flow.
Here the whole row-mean profile is imposed every step, its uniform part included (the channel
hook sets each row's mean to it, :mod:`epmflow.hooks.channel`), and the displacement of the
inner wall is free, as the mean mode is under imposed stress in simple shear.

The drive (``[couette_cell] drive``; unset: the one of the two fields the input gives):

* ``wall_stress`` (torque control): ``sigma_i`` is fixed.
* ``wall_velocity`` (rotation-rate control): the inner wall moves at ``V``: each step the
  amplitude ``sigma_i`` is adjusted so that the wall's displacement, the plastic one plus the
  elastic one ``sum_j seg_j sigma_j / mu`` of the rows, grows by ``V dt`` (plane Couette flow's
  rule with the cell's profile; a stress-free start). The torque is then measured.

Velocities and local shear rates: the streamline velocity integrates the plastic shear rate
from the outer wall (where ``v = 0``); the local shear rate adds to the channel's the uniform
rate ``<gamma_pl_dot>`` that the free mean mode gives back, and, under rate control, the elastic
rate of the amplitude's change.
"""

from __future__ import annotations

import numpy as np

from .channel import WallBounded

__all__ = ["CouetteCell"]


class CouetteCell(WallBounded):
    name = "couette_cell"
    summary = ("wide-gap Couette cell (planar), inner cylinder at wall_stress (torque) or "
               "wall_velocity (rotation rate), outer at rest")
    own_fields = ("channel", "couette_cell", "loading.wall_stress", "loading.wall_velocity")
    imposes_mean = True

    def __init__(self, config):
        super().__init__(config)
        from ..hooks.convection import streamline_coefficients

        cell = config.couette_cell
        self.inner_radius = float(cell.inner_radius)
        self.control = "torque" if cell.drive == "wall_stress" else "rate"
        geo = streamline_coefficients(self.ly, self.walls)
        self.gap = np.asarray(geo.pos, dtype=float)  # distance of each row from the inner wall
        self.radius = self.inner_radius + self.gap
        self.shape = -(self.inner_radius / self.radius) ** 2  # profile per unit sigma_i
        self.seg = np.asarray(geo.seg, dtype=float)
        load = config.loading
        if self.control == "torque":
            self.wall_stress = float(load.wall_stress)
            self.wall_velocity = None
        else:
            self.wall_stress = 0.0  # (the start: stress free)
            self.wall_velocity = float(load.wall_velocity)

    def stress_profile(self) -> np.ndarray:
        """``-sigma_i (R_i / (R_i + y_j))^2`` at the initial amplitude."""
        return self.wall_stress * self.shape

    def initial_stress(self) -> np.ndarray:
        s = np.zeros((2, self.ly, self.lx))
        s[1] = self.stress_profile()[:, None]
        return s

    def torque(self, wall_stress):
        """Torque per unit height ``2 pi R_i^2 sigma_i`` [sigma_y a^2]."""
        return 2.0 * np.pi * self.inner_radius ** 2 * np.asarray(wall_stress, dtype=float)

    def critical_radius_bulk(self, sigma_d: float) -> float:
        """Radius where the imposed stress equals ``sigma_d``: ``R_i sqrt(sigma_i /
        sigma_d)`` (torque control)."""
        return self.inner_radius * float(np.sqrt(self.wall_stress / sigma_d))

    def channel_attrs(self) -> dict:
        out = {"inner_radius": self.inner_radius, "control": self.control,
               "grad_p": 0.0, **super().channel_attrs()}
        if self.control == "torque":
            out.update(wall_stress=self.wall_stress,
                       torque=float(self.torque(self.wall_stress)))
        else:
            out.update(wall_velocity=self.wall_velocity)
        return out

    def attrs(self) -> dict:
        return {"inner_radius": self.inner_radius, "control": self.control}

    def describe(self) -> str:
        drive = (f"inner wall stress {self.wall_stress:g} (torque control)"
                 if self.control == "torque" else
                 f"inner wall at velocity {self.wall_velocity:g} (rotation-rate control)")
        return (f"Couette cell, gap {self.ly} ({self.walls} walls), inner radius "
                f"{self.inner_radius:g}, {drive}")
