"""Alternative engines for the dense step (the CPU path lives in :mod:`epmflow.run`).

An engine has ``advance(sim, n_steps) -> steps taken`` and ``sync_host(sim)`` (copy the state,
the statistics and the generator-derived buffers back into ``sim``). :data:`ENGINES` is the
registry, keyed by ``[run] backend``.
"""

from __future__ import annotations

ENGINES: dict[str, str] = {"gpu": "epmflow.backends.gpu:GpuEngine"}


def build_engine(name: str, sim):
    """The engine registered as ``name``, built for ``sim``."""
    import importlib

    try:
        target = ENGINES[name]
    except KeyError:
        raise ValueError(f"run.backend {name!r} is not available; choose cpu or one of "
                         f"{sorted(ENGINES)}") from None
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)(sim)
