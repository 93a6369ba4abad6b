"""Time one dense dynamics step against the bare FFT work of a step (periodic geometry).

For each L the lattice is put in a flowing-like state (stresses ~ N(0.25, 0.1), 5 % of the
blocks plastic, as in steady shear at rate 1e-2) and the step is timed as the simulation runs
it (propagator convolution + the elementwise update + the switches); the "FFT work" is the
forward and inverse transforms of both stress components on the same planned transform
objects, the lower bound of any FFT-based step. Figures are the median of several repeats
(the machine is noisy); the ratio is step / FFT work.

    python benchmarks/bench_step.py [--sizes 64,128,256,512,1024] [--refine 2] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import epmflow
from epmflow.dynamics import State

Simulation = epmflow.Simulation


def flowing_simulation(n: int, refine: int, threads: int) -> Simulation:
    cfg = epmflow.default_config().replace(
        lattice={"lx": n, "ly": n, "refine": refine},
        run={"fft_threads": threads, "progress": False}, convection={"enabled": False})
    rng = np.random.default_rng(0)
    stress = np.stack([0.1 * rng.standard_normal((n, n)),
                       0.25 + 0.1 * rng.standard_normal((n, n))])
    state = State(stress=stress, plastic=(rng.random((n, n)) < 0.05).astype(np.uint8),
                  clock=rng.standard_exponential((n, n)), line_displacement=np.zeros(n),
                  row_shift=np.zeros(n, dtype=np.int64))
    return Simulation(cfg, state=state)


def median_time(fn, n_calls: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n_calls)
        times.append((time.perf_counter() - t0) / n_calls)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,128,256,512,1024")
    ap.add_argument("--refine", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0, help="FFT threads (0: by size)")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, refine {args.refine}")
    print(f"{'L':>6} {'step ms':>10} {'FFT ms':>10} {'step/FFT':>9} {'updates/s':>11} "
          f"{'backend':>8} {'threads':>7}")
    for n in [int(s) for s in args.sizes.split(",")]:
        sim = flowing_simulation(n, args.refine, args.threads)
        fft = sim.propagator._fft
        calls = max(3, int(2e6 / (n * n)))
        sim.advance(calls)  # compile and warm the caches

        def fft_work(k, fft=fft):
            for _ in range(k):
                fft.forward()
                fft.backward()

        t_step = median_time(sim.advance, calls, args.repeats)
        t_fft = median_time(fft_work, calls, args.repeats)
        print(f"{n:>6} {t_step * 1e3:10.4f} {t_fft * 1e3:10.4f} {t_step / t_fft:9.2f} "
              f"{n * n / t_step:11.3g} {fft.backend:>8} {fft.threads:>7}")


if __name__ == "__main__":
    main()
