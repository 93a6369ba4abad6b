"""Loadings: what drives the lattice and what the macroscopic strain rate is.

:data:`PROTOCOLS` is the registry, keyed by ``[loading] protocol``: every module of this
package is imported here, and each :class:`Protocol` subclass that sets ``name`` registers
itself (see :mod:`epmflow.protocols.base`).
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import PROTOCOLS, Protocol

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")

__all__ = ["Protocol", "PROTOCOLS", "build_protocol"]


def build_protocol(config) -> Protocol:
    """The protocol named by ``config.loading.protocol``."""
    name = config.loading.protocol
    try:
        cls = PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"loading.protocol {name!r} is not available; "
                         f"choose one of {sorted(PROTOCOLS)}") from None
    return cls(config)
