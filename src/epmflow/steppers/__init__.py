"""Stepping paths behind one interface (:class:`Stepper`), asked in priority order.

:data:`STEPPERS` is the registry: every module of this package is imported here, and each
:class:`Stepper` subclass that sets ``name`` registers itself with its ``priority`` (see
:mod:`epmflow.steppers.base`). Today, first asked first: ``gpu`` (``run.backend = "gpu"``),
``thinned`` (lazy far field, statistically exact), ``jump`` (event-driven, off by default),
``sparse`` (real-space columns, exact), ``dense`` (FFT, the reference; always applies).
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import MIN_STRETCH, STEPPERS, Stepper

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")

__all__ = ["Stepper", "STEPPERS", "MIN_STRETCH", "build_steppers"]


def build_steppers(sim) -> list[Stepper]:
    """The registered steppers that support ``sim``'s protocol and configuration, in
    priority order."""
    return [cls(sim) for cls in STEPPERS.values() if cls.supports(sim.protocol, sim.config)]
