"""Many independent runs: in this process, or on Dask (a LocalCluster or any scheduler).

A sweep is a list of configurations mapped through a function; results come back in input
order. With ``client=None`` the runs execute one after the other here; with a
``dask.distributed.Client`` they are spread over its workers (one run per task; each worker
should have one thread per process, FFT threads included, as the runs are CPU-bound)::

    from epmflow.sweep import local_client
    with local_client(n_workers=2) as client:
        ds = run_flow_curve(cfg, client=client)

On a cluster, connect a ``Client("tcp://scheduler:8786")`` instead.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["map_runs", "run_points", "local_client"]


def map_runs(fn: Callable[[Any], Any], items: Sequence[Any], client=None,
             progress: bool = True, desc: str = "runs") -> list[Any]:
    """``[fn(item) for item in items]``, optionally on Dask, with a progress bar."""
    from tqdm.auto import tqdm

    items = list(items)
    if client is None:
        out = []
        for item in tqdm(items, desc=desc, disable=not progress, leave=False):
            out.append(fn(item))
        return out
    from dask.distributed import as_completed

    futures = client.map(fn, items, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(items)
    with tqdm(total=len(items), desc=desc, disable=not progress, leave=False) as bar:
        for fut in as_completed(futures):
            results[index[fut.key]] = fut.result()
            bar.update(1)
    return results


def _simulate_quiet(cfg):
    from .api import simulate

    return simulate(cfg, progress=False)


def run_points(config, points: Sequence[dict], seeds: int = 1, client=None,
               progress: bool = True, desc: str = "runs") -> list:
    """One run per point and seed: ``config.replace(**point)`` with seeds ``run.seed + k``
    (point-major order); returns their Datasets (progress bars and snapshots off).

    ``points`` are dicts of table overrides, e.g. ``[{"loading": {"strain_amplitude": a}}
    for a in amplitudes]``."""
    configs = []
    for point in points:
        cfg = config.replace(**point)
        for k in range(int(seeds)):
            configs.append(cfg.replace(run={"seed": config.run.seed + k, "progress": False,
                                            "snapshots": False,
                                            "checkpoint_interval": None}))
    return map_runs(_simulate_quiet, configs, client=client, progress=progress, desc=desc)


@contextlib.contextmanager
def local_client(n_workers: int = 2) -> Iterator[Any]:
    """A ``dask.distributed`` LocalCluster of single-threaded worker processes."""
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()
