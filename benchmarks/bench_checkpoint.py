"""The cost of checkpointing: seconds per checkpoint as a run grows, and as a fraction of a run.

Each case runs simple shear with snapshots on (the largest data a run records: three fields
per sample) and a checkpoint every ``interval`` of simulated time, and times every
``Checkpointer.write`` call (the method exists under this name in every version, so the same
script times an older checkout: ``PYTHONPATH=OLD/src python benchmarks/bench_checkpoint.py``).
Printed: per case the first, median and last checkpoint's seconds (a cost that grows with the
run shows as last >> first) and the fraction of the run's wall time spent in checkpoints;
then, for the default wall interval (``run.checkpoint_wall_interval``, 300 s), the fraction a
long run spends writing checkpoints, from the median cost.

    python benchmarks/bench_checkpoint.py [--quick]
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import epmflow
from epmflow.trackers import Checkpointer

CASES = [  # lx = ly, t_end, record_interval, checkpoint interval
    (64, 1000.0, 1.0, 50.0),
    (64, 4000.0, 1.0, 200.0),
    (256, 100.0, 1.0, 10.0),
]
QUICK = [(64, 200.0, 1.0, 20.0)]


def timed_run(n: int, t_end: float, record: float, interval: float, folder: Path):
    times: list[float] = []
    original = Checkpointer.write

    def write(self, sim, *args, **kwargs):
        t0 = time.perf_counter()
        out = original(self, sim, *args, **kwargs)
        times.append(time.perf_counter() - t0)
        return out

    Checkpointer.write = write
    try:
        cfg = epmflow.default_config().replace(
            lattice={"lx": n, "ly": n},
            run={"t_end": t_end, "record_interval": record, "snapshots": True,
                 "checkpoint_interval": interval, "progress": False})
        t0 = time.perf_counter()
        ds = epmflow.simulate(cfg, checkpoint=folder / f"c{n}.ckpt.nc")
        wall = time.perf_counter() - t0
    finally:
        Checkpointer.write = original
    return times, wall, int(ds.sizes["time"])


def main() -> None:
    cases = QUICK if "--quick" in sys.argv else CASES
    version = epmflow.io.package_versions()["epmflow"]
    print(f"epmflow {version} ({Path(epmflow.__file__).parent})")
    print(f"{'lattice':>9} {'samples':>8} {'ckpts':>6} {'first s':>8} {'median s':>9} "
          f"{'last s':>8} {'ckpt/run':>9}")
    medians = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n, t_end, record, interval in cases:
            times, wall, samples = timed_run(n, t_end, record, interval, Path(tmp))
            med = statistics.median(times)
            medians[n] = med
            print(f"{n:>4} x {n:<3} {samples:8d} {len(times):6d} {times[0]:8.3f} {med:9.3f} "
                  f"{times[-1]:8.3f} {sum(times) / wall:9.2%}")
    wall_interval = getattr(epmflow.Config().run, "checkpoint_wall_interval", None)
    if wall_interval:
        for n, med in medians.items():
            print(f"default every {wall_interval:g} s: {n} x {n} spends {med / wall_interval:.3%} "
                  "of a long run in checkpoints")


if __name__ == "__main__":
    main()
