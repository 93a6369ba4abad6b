"""A whole dense ``epmflow run`` per step against the FFT bound, measured in one process.

For each lattice size (default 128^2, 256^2, 512^2, 1024^2) the script measures, one after
the other in the same process:

* ``FFT``: the FFT bound, the forward and inverse transforms of both stress components on
  the run's own planned transforms (pyFFTW, the run's plans and threads): the floor of any
  FFT-based step;
* ``advance``: ``Simulation.advance`` alone (the dense step as ``bench_step.py`` times it);
* ``run``: a whole run as ``epmflow run`` does it (:func:`epmflow.api.simulate`'s machinery:
  the recorder with snapshots, the protocol's observables, the checkpointer, the divergence
  guard, the output written to netCDF) with the dense path forced (``run.sparse_max_plastic
  = 0``, ``run.thinned_max_plastic = 0``). Two runs of different lengths from the same
  flowing-like state (stresses ~ N(0.25, 0.1), 5 % plastic, as in ``bench_paths.py``) are
  timed whole; their difference over the difference of their steps is the cost of a step
  of a run, so that start-up (planning from the wisdom cache, loading the kernels, the
  output's header) cancels. The record interval is 1 tau by default (every 100 steps, with
  the fields' snapshots: ten times the rate of ``epmflow run``'s default, so recording is
  overstated rather than hidden); ``--record-interval 10`` times the default's.

It prints the three costs per step, the ratios ``advance / FFT`` and ``run / FFT`` (issue
25, item 3: a whole run at <= 1.6 x the FFT bound at 128^2-1024^2) and the samples that the
longer run records more than the shorter (0: the recording is not in ``run``; lengthen the
stretches with ``--scale``). Run it on a quiet
machine: every figure is a wall-clock time (on a loaded one FFTW's threads wait for busy
cores). The default takes about two minutes on two cores; ``--scale`` shortens or
lengthens every stretch.

    python benchmarks/bench_dense_run.py [--sizes 128,256,512,1024] [--scale 1] [--threads 0]
                                         [--record-interval 1]
    PYTHONPATH=/path/to/old/src python benchmarks/bench_dense_run.py   # an older checkout
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_paths import flowing_state  # noqa: E402
from bench_step import median_time  # noqa: E402

import epmflow  # noqa: E402
from epmflow.api import _execute, build_trackers  # noqa: E402
from epmflow.simulation import Simulation  # noqa: E402

DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0}
SITE_STEPS = 2e8  # lattice sites x steps of the longer run's extra stretch (scale 1)


RECORD_INTERVAL = 1.0  # tau (--record-interval)


def run_config(n: int, t_end: float, threads: int):
    cfg = epmflow.default_config()
    extra = {"convection": {"enabled": False}} if "convection" in type(cfg).model_fields else {}
    return cfg.replace(lattice={"lx": n, "ly": n},
                       run={**DENSE, "progress": False, "t_end": t_end,
                            "record_interval": RECORD_INTERVAL, "fft_threads": threads},
                       **extra)


def whole_run(n: int, t_end: float, threads: int, folder: Path) -> tuple[float, int]:
    """Wall seconds and steps of one whole run (``epmflow run``'s machinery, from
    :func:`epmflow.api.simulate`: the trackers, the checkpointer, the output file)."""
    out, ckpt = folder / f"run{n}.nc", folder / f"run{n}.ckpt.nc"
    for p in (out, ckpt):
        p.unlink(missing_ok=True)
    t0 = time.perf_counter()
    sim = Simulation(run_config(n, t_end, threads), state=flowing_state(n))
    trackers = build_trackers(sim, progress=False)
    _execute(sim, trackers, out, ckpt, checkpoint_at_end=False)  # (the CLI's default)
    wall = time.perf_counter() - t0
    assert sim.path_steps.get("dense", 0) == sim.state.step, sim.path_steps
    return wall, sim.state.step


def main() -> None:
    global RECORD_INTERVAL
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="128,256,512,1024")
    ap.add_argument("--scale", type=float, default=1.0, help="length of every stretch")
    ap.add_argument("--threads", type=int, default=0, help="FFT threads (0: by size)")
    ap.add_argument("--record-interval", type=float, default=RECORD_INTERVAL,
                    help="tau between samples of the whole runs (epmflow run's default: 10)")
    args = ap.parse_args()
    RECORD_INTERVAL = args.record_interval
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}, epmflow {epmflow.__version__} "
          f"({Path(epmflow.__file__).parent}), record interval {RECORD_INTERVAL:g} tau",
          flush=True)
    print(f"{'L':>6} {'FFT ms':>9} {'advance ms':>11} {'run ms':>9} {'advance/FFT':>12} "
          f"{'run/FFT':>8} {'threads':>7} {'samples':>7}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for n in [int(s) for s in args.sizes.split(",")]:
            extra = max(20, int(args.scale * SITE_STEPS / (n * n)))
            # the FFT bound and the bare step on a simulation of the run's configuration
            sim = Simulation(run_config(n, 1.0, args.threads), state=flowing_state(n))
            fft = sim.propagator._fft
            sim.advance(5)  # kernels loaded, transforms planned (wisdom cached for the runs)
            calls = max(5, extra // 8)

            def fft_work(k, fft=fft):
                for _ in range(k):
                    fft.forward()
                    fft.backward()

            t_fft = median_time(fft_work, calls, 5)
            t_adv = median_time(sim.advance, calls, 5)
            del sim
            dt = 0.01
            short = max(RECORD_INTERVAL, round(extra / 4) * dt)
            long_ = short + extra * dt
            whole_run(n, short, args.threads, folder)  # (the wisdom and the cache warm)
            w_short, s_short = whole_run(n, short, args.threads, folder)
            w_long, s_long = whole_run(n, long_, args.threads, folder)
            t_run = (w_long - w_short) / (s_long - s_short)
            # (the samples the longer run records more: its recording is in t_run)
            samples = int(long_ / RECORD_INTERVAL + 1e-9) - int(short / RECORD_INTERVAL + 1e-9)
            print(f"{n:>6} {t_fft * 1e3:9.4f} {t_adv * 1e3:11.4f} {t_run * 1e3:9.4f} "
                  f"{t_adv / t_fft:12.2f} {t_run / t_fft:8.2f} {fft.threads:>7} {samples:>7}",
                  flush=True)


if __name__ == "__main__":
    main()
