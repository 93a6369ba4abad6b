"""Throughput of a sweep of short runs: a plain loop, the sweep here, on 1 and 2 Dask workers.

    python benchmarks/bench_sweep.py [--runs 16] [--t-end 1000] [--repeats 2]

Each case runs the same ``--runs`` configurations (32 x 32, shear rates 0.05 ... 0.2, one
seed each) into a fresh folder; the figure is the wall time of the whole call, the cluster's
start and stop included (median of ``--repeats``). Printed: runs per minute, the speed-up of
2 workers over 1 (ideal 2), and the machinery's overhead per run against the plain loop
(``simulate`` of each run's configuration, nothing written). Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import epmflow
from epmflow.sweep import make_sweep, run_sweep


def sweep_of(n_runs: int, t_end: float, folder: Path | None):
    base = epmflow.default_config().replace(
        lattice={"lx": 32, "ly": 32},
        run={"t_end": t_end, "record_interval": t_end / 50, "snapshots": False})
    rates = [float(r) for r in np.round(np.geomspace(0.05, 0.2, n_runs), 6)]
    return make_sweep(base, {"loading.shear_rate": rates}, folder)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--t-end", type=float, default=1000.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    epmflow.simulate(sweep_of(1, 10.0, None).runs[0].config, progress=False)  # warm caches
    cases = {
        "plain loop": lambda d: [epmflow.simulate(r.config, progress=False)
                                 for r in sweep_of(args.runs, args.t_end, d).runs],
        "sweep, here (workers 1)": lambda d: run_sweep(sweep_of(args.runs, args.t_end, d),
                                                       workers=1, progress=False),
        "sweep, LocalCluster 1 worker": lambda d: _cluster(args, d, 1),
        "sweep, LocalCluster 2 workers": lambda d: _cluster(args, d, 2),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            with tempfile.TemporaryDirectory() as tmp:
                times[name].append(timed(lambda fn=fn, tmp=tmp: fn(Path(tmp) / "runs")))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{args.runs} runs of 32 x 32 to t = {args.t_end:g} (median of {args.repeats}):")
    for name, t in med.items():
        print(f"  {name:32s} {t:7.2f} s  {60 * args.runs / t:7.1f} runs/min  "
              f"(all: {', '.join(f'{x:.2f}' for x in times[name])})")
    one, two = med["sweep, LocalCluster 1 worker"], med["sweep, LocalCluster 2 workers"]
    print(f"  speed-up of 2 workers over 1: {one / two:.2f} (ideal 2)")
    print(f"  overhead per run, sweep here vs plain loop: "
          f"{(med['sweep, here (workers 1)'] - med['plain loop']) / args.runs * 1e3:.0f} ms")


def _cluster(args, folder: Path, workers: int):
    sweep = sweep_of(args.runs, args.t_end, folder)
    res = run_sweep(sweep, workers=workers, progress=False)
    assert res.ok and len(res.done) == args.runs


if __name__ == "__main__":
    main()
