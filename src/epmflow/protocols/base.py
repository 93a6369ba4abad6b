"""The protocol interface."""

from __future__ import annotations

import numpy as np

__all__ = ["Protocol"]


class Protocol:
    """Base loading. Subclasses set the class attributes and override what differs.

    Attributes
    ----------
    name : the ``[loading] protocol`` key
    geometry : propagator registry key ("periodic" or "channel")
    mean_mode : "strain" (G(0) = -1, imposed strain) or "stress" (G(0) = 0, imposed stress)
    imposed_rate : the macroscopic shear rate when it is imposed, else None (then it is the
        measured plastic shear rate ``<n sigma_xy> / (mu tau)``)
    """

    name = "abstract"
    geometry = "periodic"
    mean_mode = "strain"

    def __init__(self, config):
        self.config = config
        self.lx = config.lattice.lx
        self.ly = config.lattice.ly

    @property
    def imposed_rate(self) -> float | None:
        return None

    def external_rate(self) -> tuple[float, float]:
        """``Sigma_ext_dot = (xx, xy)`` of eq. Master_eq."""
        return (0.0, 0.0)

    def initial_stress(self) -> np.ndarray:
        """Stress at t = 0, shape (2, ly, lx)."""
        return np.zeros((2, self.ly, self.lx))

    def propagator_options(self) -> dict:
        """Extra keyword arguments of the geometry's propagator."""
        return {}

    def observer(self, sim):
        """Per-step machinery beyond the Euler update (None: nothing)."""
        return None

    def recorders(self, sim) -> list:
        """Protocol-specific recorders (trackers with ``to_dataset``)."""
        return []

    def inert_mask(self) -> np.ndarray:
        """Blocks that never switch (uint8, shape (ly, lx)); none by default."""
        return np.zeros((self.ly, self.lx), dtype=np.uint8)

    def describe(self) -> str:
        return self.name
