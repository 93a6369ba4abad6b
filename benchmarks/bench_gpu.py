"""Steps per second of the dense periodic step on a CUDA GPU (CuPy), beside the CPU path.

For each L the lattice (refine 2 by default) is put in a flowing-like state (stresses
sigma_xx ~ N(0, 0.1), sigma_xy ~ N(0.25, 0.1), 5 % of the blocks plastic, as in
``bench_step.py``) and stepped with ``Simulation.advance``: first on the CPU path (dense step,
``sparse_max_plastic = 0``; only a few steps at large L), then with the GPU engine built on the
same Simulation (``[run] backend = "gpu"``). The device is synchronised before every timer
read. "FFT" is the bare ``rfft2`` + ``irfft2`` of the two stress components on the device, the
lower bound of any FFT-based step. Without CuPy or a CUDA device the script says so and exits
with status 0. ``EPMFLOW_GPU_XP=numpy`` runs the engine on NumPy instead (a check of this
script at small sizes, not a benchmark).

    python benchmarks/bench_gpu.py [--sizes 1024,4096] [--refine 2] [--gpu-seconds 2]
                                   [--cpu-steps 0] [--cpu-fft auto] [--cpu-threads 0]

A few minutes on a GPU machine, most of it building the 4096 x 4096 propagator (the refined
multipliers) and planning its CPU FFTs; ``--cpu-fft scipy`` skips the FFTW planning.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

import epmflow
from epmflow.dynamics import State
from epmflow.simulation import Simulation
from epmflow.steppers.gpu import GpuEngine, array_module


def flowing_state(n: int, seed: int = 0) -> State:
    rng = np.random.default_rng(seed)
    stress = np.empty((2, n, n))
    stress[0] = 0.1 * rng.standard_normal((n, n))
    stress[1] = 0.25 + 0.1 * rng.standard_normal((n, n))
    return State(stress=stress, plastic=(rng.random((n, n)) < 0.05).astype(np.uint8),
                 clock=rng.standard_exponential((n, n)), line_displacement=np.zeros(n),
                 row_shift=np.zeros(n, dtype=np.int64))


def timed_steps(sim: Simulation, sync, min_seconds: float, first: int) -> tuple[int, float]:
    """Advance in growing batches until ``min_seconds`` have passed; (steps, seconds)."""
    steps, elapsed, batch = 0, 0.0, max(1, first)
    while elapsed < min_seconds:
        sync()
        t0 = time.perf_counter()
        steps += sim.advance(batch)
        sync()
        elapsed += time.perf_counter() - t0
        batch *= 2
    return steps, elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1024,4096")
    ap.add_argument("--refine", type=int, default=2)
    ap.add_argument("--gpu-seconds", type=float, default=2.0, help="GPU time per size")
    ap.add_argument("--gpu-steps", type=int, default=0,
                    help="first GPU batch (0: by size); the batches double until --gpu-seconds")
    ap.add_argument("--cpu-steps", type=int, default=0, help="CPU steps (0: by size)")
    ap.add_argument("--cpu-fft", default="auto", choices=("auto", "pyfftw", "scipy"))
    ap.add_argument("--cpu-threads", type=int, default=0, help="CPU FFT threads (0: default)")
    args = ap.parse_args()
    try:
        xp = array_module()
    except RuntimeError as exc:
        print(f"no CUDA GPU here, nothing to measure: {exc}")
        return 0
    on_gpu = xp is not np
    if on_gpu:
        dev = xp.cuda.Device()
        name = xp.cuda.runtime.getDeviceProperties(dev.id)["name"]
        name = name.decode() if isinstance(name, bytes) else str(name)
        sync = dev.synchronize
        label = "gpu"
        print(f"# GPU: {name}, CuPy {xp.__version__}")
    else:
        def sync() -> None:
            return None
        label = "numpy"
        print("# EPMFLOW_GPU_XP=numpy: the engine on NumPy (a check of the script)")
    print(f"# CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}; refine {args.refine}; epmflow {epmflow.__version__}")
    head = (f"{'L':>6} {'backend':>8} {'steps':>7} {'ms/step':>10} {'steps/s':>10} "
            f"{'Mupd/s':>9} {'vs cpu':>7} {'FFT ms':>8} {'build s':>8}")
    print(head)
    for n in [int(s) for s in args.sizes.split(",")]:
        cfg = epmflow.default_config().replace(
            lattice={"lx": n, "ly": n, "refine": args.refine},
            run={"progress": False, "sparse_max_plastic": 0, "event_driven": False,
                 "thinned_max_plastic": 0,
                 "fft_backend": args.cpu_fft, "fft_threads": args.cpu_threads},
            convection={"enabled": False})
        t0 = time.perf_counter()
        sim = Simulation(cfg, state=flowing_state(n))
        build = time.perf_counter() - t0
        # CPU: the dense step as Simulation.advance takes it
        cpu_steps = args.cpu_steps or (3 if n >= 2048 else max(3, int(2e7 / (n * n))))
        sim.advance(1)  # compile and warm
        t0 = time.perf_counter()
        done = sim.advance(cpu_steps)
        t_cpu = (time.perf_counter() - t0) / done
        print(f"{n:>6} {'cpu':>8} {done:>7} {t_cpu * 1e3:10.3f} {1 / t_cpu:10.1f} "
              f"{n * n / t_cpu / 1e6:9.1f} {1.0:7.2f} {'':>8} {build:8.1f}", flush=True)
        # the GPU engine on the same Simulation (uploads the current state)
        t0 = time.perf_counter()
        sim.use_steppers(GpuEngine(sim, xp=xp))
        sync()
        build = time.perf_counter() - t0
        first = args.gpu_steps or max(2, int(2e7 / (n * n)))
        sim.advance(first)  # compile the kernels, plan the FFTs
        steps, elapsed = timed_steps(sim, sync, args.gpu_seconds, first)
        t_gpu = elapsed / steps
        src = xp.asarray(sim.state.stress)
        sync()
        t0 = time.perf_counter()
        for _ in range(20):
            xp.fft.irfft2(xp.fft.rfft2(src), s=(n, n), norm="forward")
        sync()
        t_fft = (time.perf_counter() - t0) / 20
        print(f"{n:>6} {label:>8} {steps:>7} {t_gpu * 1e3:10.3f} {1 / t_gpu:10.1f} "
              f"{n * n / t_gpu / 1e6:9.1f} {t_cpu / t_gpu:7.1f} {t_fft * 1e3:8.3f} "
              f"{build:8.1f}", flush=True)
        del sim, src
    return 0


if __name__ == "__main__":
    sys.exit(main())
