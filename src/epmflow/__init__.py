"""epmflow: the tensorial elastoplastic model of Nicolas & Barrat (Soft Matter 2013).

Quick start::

    import epmflow
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32}, run={"t_end": 200})
    ds = epmflow.simulate(cfg)
    print(float(ds.mean_stress_xy.sel(time=slice(100, None)).mean()))
"""

import importlib
import sys as _sys
from types import ModuleType as _ModuleType

__version__ = "0.1.0"

_EXPORTS = {"resume": "api", "simulate": "api", "Config": "config", "ConfigError": "config",
            "default_config": "config", "load_config": "config", "Material": "dynamics",
            "State": "dynamics", "open_dataset": "io", "write_dataset": "io",
            "Simulation": "run", "run": "run"}


def __getattr__(name):
    # Imported on first use: ``import epmflow`` (and so the ``epmflow`` command, which
    # handles Ctrl-C only once it runs) costs nothing before its code runs; matplotlib
    # (epmflow.plotting) is imported only when the plots are used.
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        if name != "run":
            globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as err:
        if err.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Package(_ModuleType):
    """``epmflow.run`` is the function :func:`epmflow.run.run`, as it always was: the import
    system binds each submodule on its package, which must not replace it."""

    def __setattr__(self, name, value):
        if name == "run" and isinstance(value, _ModuleType):
            return
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package


__all__ = [
    "plotting",
    "Config",
    "ConfigError",
    "Material",
    "Simulation",
    "State",
    "default_config",
    "load_config",
    "open_dataset",
    "resume",
    "run",
    "simulate",
    "write_dataset",
]
