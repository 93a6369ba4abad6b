"""
A sweep on a local Dask cluster
===============================

A parameter sweep (shear rates x seeds) run by two Dask worker processes: one file per run
in the sweep's folder, resumed where it stopped when run again, and collected into one
Dataset with the sweep's axes and the seed as dimensions (docs/sweeps.md; the command line:
``epmflow sweep run examples/sweep.toml --workers 2``).

In a script, the code that starts the cluster goes under ``if __name__ == "__main__":``:
Dask's workers are new Python processes that import the main script, and without the guard
each of them would start the sweep again (``RuntimeError: Nanny failed to start``).
"""

import tempfile
from pathlib import Path

import epmflow
from epmflow.sweep import collect_sweep, local_client, make_sweep, run_sweep, seed_mean

if __name__ == "__main__":
    cfg = epmflow.default_config().replace(lattice={"lx": 12, "ly": 12},
                                           run={"t_end": 60.0, "record_interval": 2.0,
                                                "snapshots": False})
    folder = Path(tempfile.mkdtemp()) / "runs"  # (your own folder keeps the runs)
    sweep = make_sweep(cfg, {"loading.shear_rate": [0.03, 0.1, 0.3]}, folder, seeds=2)
    with local_client(2) as client:  # (run_sweep(sweep, workers=2) starts one itself)
        result = run_sweep(sweep, client=client, progress=False)
    print(f"{len(result.done)} runs done, {len(result.failed)} failed")
    ds = collect_sweep(sweep)
    flow = seed_mean(ds.isel(time=slice(ds.sizes["time"] // 2, None)).mean("time"))
    for rate, s, e in zip(flow["loading.shear_rate"].values, flow.mean_stress_xy.values,
                          flow.mean_stress_xy_sem.values, strict=True):
        print(f"rate {rate:5.2f}: stress {s:.4f} +- {e:.4f}")
    stress = flow.mean_stress_xy.values

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.4), constrained_layout=True)
    ax.errorbar(flow["loading.shear_rate"].values, stress, flow.mean_stress_xy_sem.values,
                marker="o", ls="none")
    ax.set(xscale="log", xlabel="shear rate (1/tau)", ylabel="shear stress (sigma_y)",
           title="second half of each run, mean over 2 seeds")
