"""epmflow: the tensorial elastoplastic model of Nicolas & Barrat (Soft Matter 2013).

Quick start::

    import epmflow
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32}, run={"t_end": 200})
    ds = epmflow.simulate(cfg)
    print(float(ds.mean_stress_xy.sel(time=slice(100, None)).mean()))
"""

import importlib

__version__ = "0.1.0"

_EXPORTS = {"resume": "api", "simulate": "api", "Config": "config", "ConfigError": "config",
            "default_config": "config", "load_config": "config", "Material": "material",
            "State": "dynamics", "Drive": "drive", "open_dataset": "io",
            "write_dataset": "io", "Simulation": "simulation", "run": "simulation"}


def __getattr__(name):
    # Imported on first use: ``import epmflow`` (and so the ``epmflow`` command, which
    # handles Ctrl-C only once it runs) costs nothing before its code runs; matplotlib
    # (epmflow.plotting) is imported only when the plots are used.
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as err:
        if err.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "plotting",
    "Config",
    "ConfigError",
    "Drive",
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
