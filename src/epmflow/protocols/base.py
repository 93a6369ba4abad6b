"""The protocol interface and its registry.

A protocol fixes the geometry (which propagator), the mean mode of the propagator, the initial
state, the drive of every step, the step hooks it needs and what it records. Setting ``name``
on a subclass registers it in :data:`PROTOCOLS` (the allowed values of ``[loading] protocol``
and of the command line come from there); the package imports every module in
``epmflow/protocols`` so that a new protocol is one module (plus its config table).

The drive
---------
:meth:`Protocol.drive` returns a :class:`~epmflow.drive.Drive` for the step that starts at a
given step index: the external stress rate ``Sigma_ext_dot`` of eq. Master_eq, the imposed
macroscopic shear rate (if any) and for how many steps it stays exactly the same (``NEVER``
for a constant drive). The simulation asks for it before every stretch of steps and never
lets a stepper run past ``drive.steps``, so a time-dependent drive is exact on every path.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..drive import Drive
from ..dynamics import State

__all__ = ["Protocol", "PROTOCOLS"]

PROTOCOLS: dict[str, type[Protocol]] = {}
"""Registered protocols by ``[loading] protocol`` name."""


class Protocol:
    """Base loading. Subclasses set the class attributes and override what differs.

    Attributes
    ----------
    name : the ``[loading] protocol`` key (setting it registers the class)
    geometry : propagator registry key ("periodic" or "channel")
    mean_mode : "strain" (G(0) = -1, imposed strain) or "stress" (G(0) = 0, imposed stress)
    strain_controlled : whether the macroscopic strain is imposed (at a rate that may depend
        on time); otherwise the rate is the measured plastic rate ``<n sigma_xy> / (mu tau)``
    """

    name: ClassVar[str] = "abstract"
    geometry: ClassVar[str] = "periodic"
    mean_mode: ClassVar[str] = "strain"
    strain_controlled: ClassVar[bool] = False
    summary: ClassVar[str] = ""  # one line for the config's description of the choices
    reads: ClassVar[tuple[str, ...]] = ()
    """Fields (``"table.field"``) the protocol reads that other protocols read too (its
    ``own_fields`` it reads as well): with them, the fields a configuration of the protocol
    needs (:data:`epmflow.config.PROTOCOL_LOADING_FIELDS`, ``epmflow config --protocol``)."""
    own_fields: ClassVar[tuple[str, ...]] = ()
    """Configuration fields (``"table.field"``, or a whole ``"table"``) that only the
    protocols naming them read: :func:`epmflow.config.load_config` refuses a file or a
    ``--set`` that gives one of them a value other than its default in a run of another
    protocol, instead of ignoring it."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("name", "abstract") != "abstract":
            PROTOCOLS[cls.name] = cls

    def __init__(self, config):
        self.config = config
        self.lx = config.lattice.lx
        self.ly = config.lattice.ly
        self.dt = float(config.run.dt)

    # -- the drive ----------------------------------------------------------------------
    def drive(self, step: int) -> Drive:
        """The drive of the step that starts at ``step`` (default: none, constant)."""
        return Drive.rest()

    @property
    def imposed_rate(self) -> float | None:
        """The macroscopic shear rate when it is imposed and constant, else None."""
        d = self.drive(0)
        return d.imposed_rate if d.imposed and d.constant else None

    @property
    def strain_is_plastic(self) -> bool:
        """Whether the macroscopic strain rate is the plastic rate alone at every step (a
        constant drive, not strain-controlled, with no stress rate: creep, the channel)."""
        d = self.drive(0)
        return d.constant and not d.imposed and d.elastic_rate == 0.0

    # -- the state and the geometry -----------------------------------------------------
    def initial_stress(self) -> np.ndarray:
        """Stress at t = 0, shape (2, ly, lx)."""
        return np.zeros((2, self.ly, self.lx))

    def initial_state(self, rng: np.random.Generator) -> State | None:
        """A complete initial state (None: all elastic at :meth:`initial_stress`, fresh
        clocks from ``rng``)."""
        return None

    def propagator_options(self) -> dict:
        """Extra keyword arguments of the geometry's propagator."""
        return {}

    def inert_mask(self) -> np.ndarray:
        """Blocks that never switch (uint8, shape (ly, lx)); none by default."""
        return np.zeros((self.ly, self.lx), dtype=np.uint8)

    # -- per-step machinery and recording ------------------------------------------------
    convects_by_default: ClassVar[bool] = False  # [convection] enabled = "auto"

    @property
    def convection(self) -> bool:
        """Whether rows are convected (``[convection] enabled``, ``"auto"``: the protocol's
        default, as the paper: on between walls, off in simple shear)."""
        enabled = self.config.convection.enabled
        return self.convects_by_default if enabled == "auto" else bool(enabled)

    def hook_types(self) -> tuple[type, ...]:
        """The classes of the step hooks of this protocol (:mod:`epmflow.hooks`), in the
        order they are called: the one list of a protocol's hooks. Known from the
        configuration alone, so that the steppers can tell from their declared ``needs``
        whether they apply (:func:`epmflow.hooks.base.takes`)."""
        return ()

    def step_hook_names(self) -> tuple[str, ...]:
        """The names of :meth:`hook_types`."""
        return tuple(h.name for h in self.hook_types())

    def has_step_hooks(self) -> bool:
        return bool(self.hook_types())

    def step_hooks(self, sim) -> list:
        """The hooks of :meth:`hook_types`, built for ``sim``."""
        return [h(sim) for h in self.hook_types()]

    def recorders(self, sim) -> list:
        """Protocol-specific recorders (trackers with ``to_dataset``)."""
        return []

    def sample_interval(self) -> float:
        """Interval of the recorded series (default ``run.record_interval``)."""
        return float(self.config.run.record_interval)

    def attrs(self) -> dict:
        """Protocol parameters for the output's attributes."""
        return {}

    def postprocess(self, ds):
        """Derived results added to the run's Dataset at the end of a run (default: none)."""
        return ds

    def describe(self) -> str:
        return self.name
