"""Elastic propagators: pure functions of the lattice, one module per geometry.

:func:`build_propagator` is the registry the dynamics uses; geometries are chosen by name.
"""

from __future__ import annotations

from .base import Propagator
from .channel import ChannelPropagator
from .periodic import PeriodicPropagator, eshelby_multipliers, refined_multipliers

__all__ = [
    "Propagator",
    "PeriodicPropagator",
    "ChannelPropagator",
    "eshelby_multipliers",
    "refined_multipliers",
    "build_propagator",
    "GEOMETRIES",
]

GEOMETRIES: dict[str, type[Propagator]] = {
    "periodic": PeriodicPropagator,
    "channel": ChannelPropagator,
}


def build_propagator(geometry: str, lx: int, ly: int, refine: int = 1, **kwargs) -> Propagator:
    """The propagator of ``geometry`` ("periodic", or "channel" once registered)."""
    try:
        cls = GEOMETRIES[geometry]
    except KeyError:
        raise ValueError(f"unknown geometry {geometry!r}; choose one of "
                         f"{sorted(GEOMETRIES)}") from None
    return cls(lx, ly, refine=refine, **kwargs)
