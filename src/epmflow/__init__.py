"""epmflow: the tensorial elastoplastic model of Nicolas & Barrat (Soft Matter 2013).

Quick start::

    import epmflow
    cfg = epmflow.default_config().replace(lattice={"lx": 32, "ly": 32}, run={"t_end": 200})
    ds = epmflow.simulate(cfg)
    print(float(ds.mean_stress_xy.sel(time=slice(100, None)).mean()))
"""

import importlib

from .api import resume, simulate
from .config import Config, ConfigError, default_config, load_config
from .dynamics import Material, State
from .io import open_dataset, write_dataset
from .run import Simulation, run

__version__ = "0.1.0"


def __getattr__(name):
    # matplotlib is imported only when the plots are used (0.4 s of every process otherwise)
    if name == "plotting":
        return importlib.import_module(".plotting", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
