r"""Pressure-driven flow in a channel between no-slip walls (paper: "Channel flow: general
observations").

The drive is a pressure gradient: the response of a purely elastic solid to it is a stress, not
a strain rate, so ``Sigma_ext_dot = 0`` and the gradient enters through the initial stress

.. math::

    \sigma_{xy}(x, y, t = 0) = \nabla p \, (y - L_y / 2), \qquad \sigma_{xx} = 0,

with ``grad_p = dp/dx`` and the wall stress ``sigma_w = |grad_p| W / 2`` (``W`` the distance
between the walls: ``ly`` for walls on the lattice edges, ``ly - 1`` for walls on the centre
lines of the wall rows). ``[loading] wall_stress`` sets ``grad_p = 2 sigma_w / W``; ``[loading]
grad_p`` sets it directly. With ``grad_p > 0`` (the paper's sign) ``sigma_xy < 0`` near the lower
wall and the material flows toward -x: streamline velocities are negative; the recorded
``max_velocity`` is the largest speed ``max_y |v|``. Mechanical equilibrium keeps the
streamline-averaged shear stress linear with slope ``grad_p`` (plus a uniform part set by the
fixed walls).

Any stress profile (``[channel] body_force``): the pressure gradient is the uniform case of a
body force ``f(y)`` per row, and the x-averaged momentum balance ``d sigma_xy / dy = -f(y)``
sets the mean stress of every row up to its uniform part (:func:`stress_from_body_force`; the
uniform ``f = -grad_p`` gives the profile above to round-off). The initial stress is that
profile, and the channel hook keeps each row's mean on it (:mod:`epmflow.hooks.channel`).

Geometry: x periodic (length ``lx``), walls along x (:class:`~epmflow.propagators.channel.
ChannelPropagator`); with ``[channel] walls = "centre"`` the rows 0 and ``ly - 1`` are
plastically inert wall rows, on which ``[channel] noise_fraction`` and ``noise_amplitude`` put
fictitious plastic sources (:mod:`epmflow.hooks.wallnoise`).
"""

from __future__ import annotations

import numpy as np

from .base import Protocol

__all__ = ["WallBounded", "Channel", "stress_from_body_force"]


def stress_from_body_force(force: np.ndarray) -> np.ndarray:
    r"""The row-mean shear stresses that balance a body force per row.

    The x-averaged momentum balance ``d sigma_xy / dy = -f(y)`` between the centres of rows
    ``j`` and ``j + 1`` (trapezoid rule): ``sigma_{j+1} - sigma_j = -(f_j + f_{j+1}) / 2``;
    the uniform part, which the fixed walls set, is chosen so that the rows' mean is 0 (as the
    channel's ``grad_p (y - ly/2)``).

    Parameters
    ----------
    force : array_like, shape (ly,)
        Body force per unit volume along x on each row [sigma_y per block]; the pressure
        gradient is ``f = -grad_p``.

    Returns
    -------
    np.ndarray, shape (ly,)
        The stress profile [sigma_y]: ``grad_p (y_j - ly/2)`` for a uniform ``f = -grad_p``.
    """
    f = np.asarray(force, dtype=float)
    sigma = np.concatenate([[0.0], np.cumsum(-0.5 * (f[1:] + f[:-1]))])
    return sigma - sigma.mean()


class WallBounded(Protocol):
    """Base of the protocols between two no-slip walls along x (x periodic): the geometry,
    the wall placement, the channel's step hook and recorder."""

    geometry = "channel"
    mean_mode = "stress"  # ignored by the channel propagator: the walls fix the strain
    grad_p = 0.0
    affine_rate = 0.0  # V / W of a moving upper wall (plane Couette flow)
    convects_by_default = True
    own_fields = ("channel",)

    def __init__(self, config):
        super().__init__(config)
        cc = config.channel
        self.walls = cc.walls
        self.wall_kernel = cc.wall_kernel
        self.width = float(self.ly if cc.walls == "boundary" else self.ly - 1)

    def propagator_options(self) -> dict:
        return {"walls": self.walls, "wall_kernel": self.wall_kernel}

    imposes_mean: bool = False
    """Whether the row means' uniform part is imposed too (the couette_cell's torque; the
    inner wall's displacement is then free, as the mean mode under imposed stress), not set
    by the fixed walls (the channel, plane Couette)."""

    def row_centres(self) -> np.ndarray:
        """Block-centre heights ``y_j = j + 1/2``."""
        return np.arange(self.ly) + 0.5

    def stress_profile(self) -> np.ndarray:
        """The row means of ``sigma_xy`` that mechanical equilibrium keeps, shape (ly,):
        ``grad_p (y_j - ly/2)`` (uniform in plane Couette flow), up to a uniform part unless
        :attr:`imposes_mean`."""
        return self.grad_p * (self.row_centres() - self.ly / 2.0)

    def inert_mask(self) -> np.ndarray:
        mask = np.zeros((self.ly, self.lx), dtype=np.uint8)
        if self.walls == "centre":
            mask[0] = 1
            mask[-1] = 1
        return mask

    def hook_types(self) -> tuple[type, ...]:
        from ..hooks.channel import ChannelHook

        return (ChannelHook,)

    def recorders(self, sim):
        from ..observables.channel import ChannelRecorder

        return [ChannelRecorder(self.sample_interval())]

    def channel_attrs(self) -> dict:
        """The channel's parameters for the output's attributes."""
        return {"walls": self.walls, "wall_kernel": self.wall_kernel,
                "channel_width": self.width}


class Channel(WallBounded):
    name = "channel"
    summary = "pressure-driven flow between no-slip walls"
    own_fields = ("channel", "loading.wall_stress", "loading.grad_p")

    def __init__(self, config):
        super().__init__(config)
        load = config.loading
        self.body_force = (np.asarray(config.channel.body_force, dtype=float)
                           if config.channel.body_force else None)
        if self.body_force is not None:
            self.grad_p = -float(self.body_force.mean())
            profile = self.stress_profile()
            self.wall_stress = float(max(abs(profile[0]), abs(profile[-1])))
            return
        if load.grad_p is not None:
            self.grad_p = float(load.grad_p)
        else:
            self.grad_p = 2.0 * load.wall_stress / self.width
        self.wall_stress = abs(self.grad_p) * self.width / 2.0

    def stress_profile(self) -> np.ndarray:
        if self.body_force is not None:
            return stress_from_body_force(self.body_force)
        return super().stress_profile()

    def initial_stress(self) -> np.ndarray:
        s = np.zeros((2, self.ly, self.lx))
        s[1] = self.stress_profile()[:, None]
        return s

    def channel_attrs(self) -> dict:
        extra = {} if self.body_force is None else {"body_force": self.body_force.tolist()}
        return {"wall_stress": self.wall_stress, "grad_p": self.grad_p, **extra,
                **super().channel_attrs()}

    def hook_types(self) -> tuple[type, ...]:
        """The wall noise (:mod:`epmflow.hooks.wallnoise`, when on) first: its response is in
        the step's before the channel measures the local shear rate, and its sources are in
        the wall rows' plastic sums before the channel takes the velocities."""
        from ..hooks.wallnoise import WallNoise, noise_on

        noise = (WallNoise,) if noise_on(self.config) else ()
        return noise + super().hook_types()

    def describe(self) -> str:
        noise = ""
        cc = self.config.channel
        if "wallnoise" in self.step_hook_names():
            noise = (f", wall noise {cc.noise_fraction:g} of the wall blocks at plastic "
                     f"stress rate {cc.noise_amplitude:g}")
        if self.body_force is not None:
            return (f"channel flow, width {self.ly} ({self.walls} walls), driven by a body "
                    f"force profile (mean {-self.grad_p:g}){noise}")
        return (f"channel flow, width {self.ly} ({self.walls} walls), wall stress "
                f"{self.wall_stress:g} (grad_p = {self.grad_p:g}){noise}")
