"""Channel flow with the two wall kernels side by side (issue 11, item 1): width 12,
sigma_w 0.20 / 0.36 / 0.48 / 0.72, lx 128, t_end 3000, transient 300 (the FULL set of
examples/channel_cooperativity.py for width 12), default seed, one run at a time.
Run: PYTHONPATH=../../../src python channel_runs.py > channel_runs.txt"""
import time

import numpy as np

import epmflow
from epmflow.analysis.flowcurve import batch_sem

WIDTH, STRESSES = 12, (0.20, 0.36, 0.48, 0.72)


def run(kernel, sigma_w, width=WIDTH):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 128, "ly": width}, loading={"wall_stress": sigma_w},
        run={"t_end": 3000.0, "record_interval": 1.0, "progress": False},
        channel={"transient": 300.0, "wall_kernel": kernel})
    return epmflow.simulate(cfg, progress=False, checkpoint_at_end=False)


def table(points):
    """Print one line per (width, sigma_w) point and kernel."""
    print("kernel     width sigma_w  centre speed (+- sem)      Q (+- sem)             "
          "shear-rate fluctuation, rows 0..5")
    for width, s in points:
        for kernel in ("lattice", "continuum"):
            t = time.perf_counter()
            ds = run(kernel, s, width)
            after = ds["time"] > ds.attrs["profile_start_time"]
            vel = ds["velocity"].values[after]
            mid = width // 2
            centre = np.abs(vel[:, mid - 1:mid + 1].mean(axis=1) if width % 2 == 0
                            else vel[:, mid])
            v, dv = batch_sem(centre)
            q, dq = batch_sem(ds["flow_rate"].values[after])
            fl = ds["shear_rate_fluctuation"].values[:6]
            print(f"{kernel:10s} {width:5d} {s:5.2f}   {v:.5f} +- {dv:.5f}   {q:+.5f} +- "
                  f"{dq:.5f}   " + " ".join(f"{x:.4f}" for x in fl)
                  + f"   ({time.perf_counter() - t:.0f} s)", flush=True)


if __name__ == "__main__":
    table([(WIDTH, s) for s in STRESSES])
