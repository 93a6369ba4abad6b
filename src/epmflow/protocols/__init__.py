"""Loadings: what drives the lattice and what the macroscopic strain rate is.

A protocol fixes the geometry (which propagator), the mean mode of the propagator, the initial
stress, the external stress rate ``Sigma_ext_dot`` of eq. Master_eq and the macroscopic shear
rate of each step. :data:`PROTOCOLS` is the registry, keyed by ``[loading] protocol``.
"""

from __future__ import annotations

from .base import Protocol
from .channel import Channel
from .shear import ShearRate, ShearStress

__all__ = ["Protocol", "ShearRate", "ShearStress", "Channel", "PROTOCOLS", "build_protocol"]

PROTOCOLS: dict[str, type[Protocol]] = {
    "shear_rate": ShearRate,
    "shear_stress": ShearStress,
    "channel": Channel,
}


def build_protocol(config) -> Protocol:
    """The protocol named by ``config.loading.protocol``."""
    name = config.loading.protocol
    try:
        cls = PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"loading.protocol {name!r} is not available; "
                         f"choose one of {sorted(PROTOCOLS)}") from None
    return cls(config)
