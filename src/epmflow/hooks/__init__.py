"""Step hooks: per-step machinery around the Euler update (see :mod:`epmflow.hooks.base`).

* :class:`~epmflow.hooks.channel.ChannelHook`: the channel's velocities, homogeneity, local
  shear rates, profiles and convection;
* :class:`~epmflow.hooks.convection.ShearConvection`: coarse-grained convection in simple
  shear.
"""

from .base import StepHook

__all__ = ["StepHook"]
