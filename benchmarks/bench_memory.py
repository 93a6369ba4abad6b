"""Peak memory of channel runs of growing length: the streaming statistics keep it flat.

Each run is a separate process (so its peak resident memory is its own): width 16, lx = 64,
t_end = 500, 2000, 8000 tau, sampled every tau. Only the sampled velocity profiles grow with
the run (16 numbers a sample); the time-averaged profiles are running sums.

    python benchmarks/bench_memory.py
"""

from __future__ import annotations

import subprocess
import sys

CHILD = """
import resource, time, epmflow
cfg = epmflow.default_config("channel").replace(
    lattice={"lx": 64, "ly": 16}, run={"t_end": %f, "progress": False},
    channel={"transient": 100.0})
t = time.perf_counter()
ds = epmflow.simulate(cfg)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, time.perf_counter() - t,
      ds.sizes["time"])
"""


def main() -> None:
    print(f"{'t_end':>8} {'samples':>8} {'peak RSS MiB':>13} {'wall s':>8}")
    for t_end in (500.0, 2000.0, 8000.0):
        out = subprocess.run([sys.executable, "-c", CHILD % t_end], capture_output=True,
                             text=True, check=True).stdout.split()
        rss, wall, samples = float(out[0]), float(out[1]), int(out[2])
        print(f"{t_end:8.0f} {samples:8d} {rss:13.1f} {wall:8.1f}")


if __name__ == "__main__":
    main()
