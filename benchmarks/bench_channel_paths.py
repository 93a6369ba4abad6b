"""The channel's stepping paths against each other: dense steps against the default paths.

Issue 25, item 4 (a channel path >= 3x the dense channel at width 24, wall stress 0.36-0.48):
the baseline and what decides which paths could pay. Whole runs (``epmflow.simulate``,
recorders included) of the paper's width-24 channel (``lx = 128``, refine 2, boundary walls,
convection on) at wall stresses 0.36 and 0.48, each on the dense stepper
(``run.sparse_max_plastic = 0``, ``run.thinned_max_plastic = 0``) and on the default paths
(today the sparse columns where they want the state, else dense), in one process, alternated
``--repeat`` times (best of each), with the largest relative difference of their velocity
profiles (0 where every step was dense; round-off, then chaos, where the sparse steps took
some). ``--stats``: the plastic activity (plastic blocks, rows holding them, blocks above
``sigma_uy``, rows with no rate at all, switches per step). ``--instructions``: valgrind's
instruction counts per step instead of wall-clock runs (robust to a loaded machine; the
method of ``bench_instructions.py``: two counted runs of N1 and N2 steps after the same
warm-up, the difference divided by N2 - N1; scipy's FFT, generic x86-64 code).

Run by hand (a quiet machine for the wall-clock part):

    python benchmarks/bench_channel_paths.py [--t-end 300] [--repeat 3] [--stats]
    python benchmarks/bench_channel_paths.py --instructions [--steps 500 1500]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
from bench_instructions import ENV, collected  # (this folder: valgrind counting)

import epmflow
from epmflow import Simulation

WIDTH = 24
LX = 128
STRESSES = [0.36, 0.48]  # (--stresses replaces them)
PATHS = {"dense": {"sparse_max_plastic": 0, "thinned_max_plastic": 0},
         "default": {}}


def config(wall_stress: float, path: str, t_end: float, lx: int = LX, **run):
    return epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": WIDTH},
        loading={"wall_stress": wall_stress},
        run={"t_end": t_end, "progress": False, "record_interval": 1.0, **PATHS[path], **run},
        channel={"transient": min(100.0, t_end / 3)})


def whole_runs(t_end: float, repeat: int, lx: int) -> None:
    print(f"whole runs: width {WIDTH}, lx {lx}, {t_end:g} tau ({int(round(t_end / 0.01))} "
          f"steps), best of {repeat}; seconds")
    print(f"{'sigma_w':>8} {'dense':>9} {'default':>9} {'speed-up':>9}  velocity profiles; "
          f"paths (default)")
    for s in STRESSES:
        for path in PATHS:  # compile / load the kernels outside the timings
            epmflow.simulate(config(s, path, 2.0, lx))
        best = {p: float("inf") for p in PATHS}
        out = {}
        for _ in range(repeat):
            for path in PATHS:
                t0 = time.perf_counter()
                out[path] = epmflow.simulate(config(s, path, t_end, lx))
                best[path] = min(best[path], time.perf_counter() - t0)
        va, vb = out["dense"].velocity_mean.values, out["default"].velocity_mean.values
        diff = float(np.max(np.abs(va - vb)) / np.max(np.abs(va)))
        paths = out["default"].attrs["stepping_paths"]
        print(f"{s:>8.2f} {best['dense']:>9.2f} {best['default']:>9.2f} "
              f"{best['dense'] / best['default']:>8.2f}x  dv/v {diff:.1e}; {paths}",
              flush=True)


def stats(t_end: float, lx: int) -> None:
    """The plastic activity after ``t_end``: what a sparse, thinned or lazy path could skip."""
    print(f"activity: width {WIDTH}, lx {lx}, after {t_end:g} tau, means over 100 samples "
          f"50 steps apart")
    for s in STRESSES:
        sim = Simulation(config(s, "default", 1e9, lx))
        sim.advance(int(round(t_end / sim.dt)))
        n_p, above, rows_p, rows_quiet, switches = [], [], [], [], []
        for _ in range(100):
            before = sim.state.plastic.copy()
            sim.advance(1)
            switches.append(int((sim.state.plastic != before).sum()))
            sim.advance(49)
            st = sim.state
            norm = np.hypot(st.stress[0], st.stress[1])
            n_p.append(int(st.plastic.sum()))
            above.append(float((norm > sim.material.sigma_uy).mean()))
            rows_p.append(int((st.plastic.sum(axis=1) > 0).sum()))
            rows_quiet.append(int(((norm <= sim.material.sigma_uy) & (st.plastic == 0))
                                  .all(axis=1).sum()))
        print(f"  sigma_w {s:.2f}: plastic blocks {np.mean(n_p):.0f} of {WIDTH * lx}, on "
              f"{np.mean(rows_p):.1f} rows; blocks above sigma_uy {100 * np.mean(above):.0f} %;"
              f" rows with no rate at all {np.mean(rows_quiet):.1f}; switches per step "
              f"{np.mean(switches):.2f}", flush=True)


def child(wall_stress: float, path: str, steps: int, lx: int) -> None:
    cfg = config(wall_stress, path, 1e9, lx, fft_backend="scipy", fft_threads=1)
    sim = Simulation(cfg)
    for n in (2000, steps):
        sim.advance(n)


def count(wall_stress: float, path: str, steps: int, lx: int) -> int:
    return collected([__file__, "--child", str(wall_stress), path, str(steps), "--lx",
                      str(lx)])


def instructions(n1: int, n2: int, lx: int) -> None:
    for s in STRESSES:  # fill numba's cache for the generic CPU first
        for path in PATHS:
            subprocess.run([sys.executable, __file__, "--child", str(s), path, "10", "--lx",
                            str(lx)], env={**os.environ, **ENV}, check=True)
    print(f"instructions per step (valgrind, scipy FFT, generic x86-64), width {WIDTH}, lx {lx}")
    for s in STRESSES:
        per = {}
        for path in PATHS:
            per[path] = (count(s, path, n2, lx) - count(s, path, n1, lx)) / (n2 - n1)
        print(f"  sigma_w {s:.2f}: dense {per['dense']:,.0f}, default {per['default']:,.0f}, "
              f"ratio {per['dense'] / per['default']:.2f}", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=300.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--lx", type=int, default=LX)
    ap.add_argument("--stresses", type=float, nargs="+", default=STRESSES)
    ap.add_argument("--stats", action="store_true", help="also the plastic activity")
    ap.add_argument("--instructions", action="store_true",
                    help="valgrind's instruction counts instead of wall-clock runs")
    ap.add_argument("--steps", nargs=2, type=int, default=(500, 1500), metavar=("N1", "N2"))
    ap.add_argument("--child", nargs=3, metavar=("SIGMA_W", "PATH", "STEPS"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    STRESSES[:] = args.stresses
    if args.child:
        child(float(args.child[0]), args.child[1], int(args.child[2]), args.lx)
        return
    if args.instructions:
        instructions(*args.steps, args.lx)
        return
    whole_runs(args.t_end, args.repeat, args.lx)
    if args.stats:
        stats(200.0, args.lx)


if __name__ == "__main__":
    main()
