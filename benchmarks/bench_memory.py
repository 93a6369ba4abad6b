"""Peak memory of channel runs of growing length: the streaming statistics keep it flat.

Each run is a separate process (so its peak resident memory is its own): width 16, lx = 64,
t_end = 500, 2000, 10000 tau (the last: 1e6 steps), sampled every tau, with every channel
observable on (velocity, fluidity, shear-rate fluctuations, yield angles, convection) and a
checkpoint every 100 tau (its data appended to segments). Only the sampled velocity profiles
grow with the run (16 numbers a sample); the time-averaged profiles are running sums.

    python benchmarks/bench_memory.py
"""

from __future__ import annotations

import subprocess
import sys

CHILD = """
import resource, tempfile, time, epmflow
cfg = epmflow.default_config("channel").replace(
    lattice={"lx": 64, "ly": 16}, run={"t_end": %f, "progress": False, "record_interval": 1.0,
                                       "checkpoint_interval": 100.0},
    channel={"transient": 100.0})
t = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    ds = epmflow.simulate(cfg, checkpoint=tmp + "/m.ckpt.nc")
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, time.perf_counter() - t,
      ds.sizes["time"])
"""


def main() -> None:
    print(f"{'t_end':>8} {'samples':>8} {'peak RSS MiB':>13} {'wall s':>8}")
    for t_end in (500.0, 2000.0, 10000.0):
        out = subprocess.run([sys.executable, "-c", CHILD % t_end], capture_output=True,
                             text=True, check=True).stdout.split()
        rss, wall, samples = float(out[0]), float(out[1]), int(out[2])
        print(f"{t_end:8.0f} {samples:8d} {rss:13.1f} {wall:8.1f}")


if __name__ == "__main__":
    main()
