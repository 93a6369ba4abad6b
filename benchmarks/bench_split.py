"""The Euler update on one thread and split over two (:class:`epmflow.steppers.dense.SplitUpdate`),
alone and in a whole dense step, against the FFT bound, in one process.

For each lattice size: ``fft`` (forward and inverse transforms of both components on the
run's plans and threads: the bound), ``update 1`` / ``update 2`` (the compiled update alone,
one thread / split), ``step 1`` / ``step 2`` (``Simulation.advance`` per step, dense path,
the update on one thread / split; everything else the same), and the ratios. Medians of
``--repeats`` timings; run it on a quiet machine (the split and pyFFTW's threads share the
cores: on a loaded one both wait).

    python benchmarks/bench_split.py [--sizes 64,128,256,512,1024] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_paths import flowing_state  # noqa: E402
from bench_step import median_time  # noqa: E402

import epmflow  # noqa: E402
from epmflow.drive import Drive  # noqa: E402
from epmflow.simulation import Simulation  # noqa: E402
from epmflow.steppers import dense  # noqa: E402

DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "progress": False}


def simulation(n: int, split: bool, threads: int) -> Simulation:
    dense.SPLIT_MIN_SITES = 1 if split else 10**12
    cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n},
                                           run={**DENSE, "fft_threads": threads})
    sim = Simulation(cfg, state=flowing_state(n))
    sim.advance(5)  # (kernels loaded, transforms planned)
    return sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,128,256,512,1024")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2, help="FFT threads and the budget")
    args = ap.parse_args()
    print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, epmflow "
          f"{epmflow.__version__}; ms per call, medians of {args.repeats}", flush=True)
    print(f"{'L':>6} {'fft':>8} {'update 1':>9} {'update 2':>9} {'step 1':>8} {'step 2':>8} "
          f"{'u1/u2':>6} {'s1/s2':>6} {'s1/fft':>7} {'s2/fft':>7}", flush=True)
    for n in [int(s) for s in args.sizes.split(",")]:
        calls = max(10, int(1e7 / (n * n)))
        one = simulation(n, False, args.threads)
        two = simulation(n, True, args.threads)
        fft = one.propagator._fft
        u1 = dense.bind_update(one, threads=1)
        u2 = dense.SplitUpdate(two)
        rest = Drive.rest()

        def fft_work(k, fft=fft):
            for _ in range(k):
                fft.forward()
                fft.backward()

        def update(k, u, sim, rest=rest):
            args_ = (sim.lattice, sim.work, sim.params, rest, sim.draws, sim.ledger, sim.sites)
            for _ in range(k):
                sim.pool.ensure()
                u(*args_)

        t = {"fft": median_time(fft_work, calls, args.repeats)}
        t["u1"] = median_time(lambda k, u=u1, s=one: update(k, u, s), calls, args.repeats)
        t["u2"] = median_time(lambda k, u=u2, s=two: update(k, u, s), calls, args.repeats)
        t["s1"] = median_time(one.advance, calls, args.repeats)
        t["s2"] = median_time(two.advance, calls, args.repeats)
        ms = {k: v * 1e3 for k, v in t.items()}
        print(f"{n:>6} {ms['fft']:8.4f} {ms['u1']:9.4f} {ms['u2']:9.4f} {ms['s1']:8.4f} "
              f"{ms['s2']:8.4f} {t['u1'] / t['u2']:6.2f} {t['s1'] / t['s2']:6.2f} "
              f"{t['s1'] / t['fft']:7.2f} {t['s2'] / t['fft']:7.2f}", flush=True)


if __name__ == "__main__":
    main()
