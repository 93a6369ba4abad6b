"""Many runs: parameter sweeps that resume, here or on Dask (a LocalCluster or a cluster).

A sweep (:mod:`epmflow.sweep.spec`) is a base configuration, axes of values for config
fields and a number of seeds per point; :func:`run_sweep` runs it (each run writes its own
file and checkpoint in the sweep's folder; running it again continues it),
:func:`collect_sweep` opens the finished runs as one Dataset with the axes and ``seed`` as
dimensions, :func:`seed_mean` reduces over seeds. docs/sweeps.md shows the command line and a
Slurm cluster::

    from epmflow.sweep import make_sweep, run_sweep, collect_sweep
    sweep = make_sweep(cfg, {"loading.shear_rate": [1e-2, 1e-1]}, "runs", seeds=2)
    run_sweep(sweep, workers=2)
    ds = collect_sweep(sweep)

:func:`run_points` and :func:`map_runs` are the in-memory forms used by the flow curve and the
example scripts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from .collect import collect_sweep, seed_mean
from .engine import (
    STATUS_FILE,
    SweepInterrupted,
    SweepResult,
    default_workers,
    execute_run,
    local_client,
    run_sweep,
    sweep_status,
)
from .spec import RunSpec, Sweep, SweepTable, field_units, load_sweep, make_sweep

__all__ = ["Sweep", "SweepTable", "RunSpec", "SweepResult", "SweepInterrupted", "STATUS_FILE",
           "load_sweep", "make_sweep", "run_sweep", "execute_run", "sweep_status",
           "collect_sweep", "seed_mean", "field_units", "local_client", "default_workers",
           "run_points", "map_runs"]


def run_points(config, points: Sequence[dict], seeds: int = 1, client=None,
               progress: bool = True, desc: str = "runs", folder=None,
               reduce: Callable | None = None, ensemble: bool = False) -> list:
    """One run per point and seed, ``config.replace(**point)`` with seeds ``run.seed + k``
    (point-major order), through the sweep machinery; returns their Datasets (or what
    ``reduce`` makes of each). ``points`` are dicts of table overrides, e.g.
    ``[{"loading": {"strain_amplitude": a}} for a in amplitudes]``. With ``folder`` the runs
    are files there and a second call reuses the finished ones (and resumes the others).
    Progress bars and snapshots are off, as before. ``ensemble``: runs here without a
    folder that differ only by seed (or material scalars) go as one ensemble
    (:func:`run_sweep`)."""
    keys: list[str] = []
    for point in points:
        for table, fields in point.items():
            keys.extend(f"{table}.{name}" for name in fields if f"{table}.{name}" not in keys)
    columns = {k: [point.get(k.split(".")[0], {}).get(k.split(".")[1]) for point in points]
               for k in keys}
    for key, values in columns.items():
        if any(v is None for v in values):  # a field some points leave alone: the base's
            table, name = key.split(".")
            default = getattr(getattr(config, table), name)
            columns[key] = [default if v is None else v for v in values]
    base = config.replace(run={"snapshots": False})
    mode = {"mode": "zip"} if keys else {}
    # fft_threads as the base has it (as before: the documented results stay reproducible)
    sweep = make_sweep(base, columns, folder, seeds=int(seeds), seed_mode="offset",
                       fft_threads=0, **mode)
    result = run_sweep(sweep, client=client, workers=1 if client is None else None,
                       progress=progress, reduce=reduce, ensemble=ensemble)
    if result.failed:
        name, err = next(iter(result.failed.items()))
        raise RuntimeError(f"{len(result.failed)} run(s) failed, e.g. {name}: {err}")
    if folder is None:
        return [result.values[r.name] for r in sweep.runs]
    from ..io import open_dataset

    if reduce is None:
        return [open_dataset(r.output) for r in sweep.runs]
    return [result.values[r.name] if r.name in result.values else reduce(open_dataset(r.output))
            for r in sweep.runs]


def map_runs(fn: Callable[[Any], Any], items: Sequence[Any], client=None,
             progress: bool = True, desc: str = "runs") -> list[Any]:
    """``[fn(item) for item in items]``, optionally on Dask, with a progress bar (for work
    that is not a run of a configuration; runs go through :func:`run_sweep`)."""
    from tqdm.auto import tqdm

    items = list(items)
    if client is None:
        return [fn(item) for item in tqdm(items, desc=desc, disable=not progress,
                                           leave=False)]
    from dask.distributed import as_completed

    futures = client.map(fn, items, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(items)
    with tqdm(total=len(items), desc=desc, disable=not progress, leave=False) as bar:
        for fut in as_completed(futures):
            results[index[fut.key]] = fut.result()
            bar.update(1)
    return results
