"""Set-up time of the channel propagator (the wall kernel's construction), not the step.

Run: PYTHONPATH=src python benchmarks/setup_channel.py (each case built twice, best of two;
numba's compiled kernels are cached on the first build, before the timings)."""
import time

from epmflow.propagators import ChannelPropagator

CASES = [(64, 16, 2, "boundary"), (128, 24, 2, "boundary"), (256, 256, 2, "boundary"),
         (64, 17, 2, "centre"), (128, 25, 2, "centre"), (256, 257, 2, "centre")]

if __name__ == "__main__":
    ChannelPropagator(8, 6, refine=2)  # compile / load the kernels
    for lx, ly, r, walls in CASES:
        row = []
        for kernel in ("lattice", "continuum"):
            best = float("inf")
            for _ in range(2):
                t = time.perf_counter()
                ChannelPropagator(lx, ly, refine=r, walls=walls, wall_kernel=kernel,
                                  fft_backend="scipy")
                best = min(best, time.perf_counter() - t)
            row.append(best)
        print(f"{lx}x{ly} refine {r} {walls:8s}: lattice {row[0]:.3f} s, continuum "
              f"{row[1]:.3f} s", flush=True)
