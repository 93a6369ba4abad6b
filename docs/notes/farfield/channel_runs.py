"""Channel flow with the two wall kernels side by side (issue 11, item 1): width 12,
sigma_w 0.20 / 0.36 / 0.48 / 0.72, lx 128, t_end 3000, transient 300 (the FULL set of
examples/channel_cooperativity.py for width 12), default seed, one run at a time.
Run: PYTHONPATH=../../../src python channel_runs.py > channel_runs.txt"""
import time

import numpy as np

import epmflow
from epmflow.analysis.flowcurve import batch_sem

WIDTH, STRESSES = 12, (0.20, 0.36, 0.48, 0.72)


def run(kernel, sigma_w):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 128, "ly": WIDTH}, loading={"wall_stress": sigma_w},
        run={"t_end": 3000.0, "record_interval": 1.0, "progress": False},
        channel={"transient": 300.0, "wall_kernel": kernel})
    return epmflow.simulate(cfg, progress=False, checkpoint_at_end=False)


if __name__ == "__main__":
    print("kernel     sigma_w  centre speed (+- sem)      Q (+- sem)             "
          "shear-rate fluctuation, rows 0..5")
    for s in STRESSES:
        for kernel in ("lattice", "continuum"):
            t = time.perf_counter()
            ds = run(kernel, s)
            after = ds["time"] > ds.attrs["profile_start_time"]
            vel = ds["velocity"].values[after]
            centre = np.abs(vel[:, WIDTH // 2 - 1:WIDTH // 2 + 1].mean(axis=1))
            v, dv = batch_sem(centre)
            q, dq = batch_sem(ds["flow_rate"].values[after])
            fl = ds["shear_rate_fluctuation"].values[:6]
            print(f"{kernel:10s} {s:5.2f}   {v:.5f} +- {dv:.5f}   {q:+.5f} +- {dq:.5f}   "
                  + " ".join(f"{x:.4f}" for x in fl) + f"   ({time.perf_counter() - t:.0f} s)",
                  flush=True)
