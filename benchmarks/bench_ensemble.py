"""Ensemble stepping against one run after the other: ``epmflow flowcurve --seeds N``.

Issue 25's check: at 16 x 16 and rate 0.1, 200 tau more of ``epmflow flowcurve --seeds 64``
(one ensemble) must cost at most a third of 64 times 200 tau more of ``--seeds 1`` (one
run), and the stresses must agree with those of separate runs to their errors.

Whole processes, timed from outside (start-up, imports, compiling and planning included):
each command is run at two durations (``flowcurve.min_duration`` = ``--short`` and
``--long``, 200 tau apart by default) and the cost of the extra time is the difference of the
two wall times, so that what does not grow with the run (start-up, compiling, writing the
outputs) cancels. Three commands: ``--seeds 1`` (the issue's baseline, times 64), ``--seeds
64`` (one ensemble per rate) and ``--seeds 64 --no-ensemble`` (the same 64 runs one after the
other in one process: 64 times the cost of one run's extra time, measured without the noise
of 64 process start-ups; on a loaded machine the ``--seeds 1`` difference, about half a
second, drowns in the start-up's). The check uses the ``--no-ensemble`` pair and prints the
``--seeds 1`` one beside it. Every configuration is the default one but for the lattice, the
rate and the duration (thinned and sparse steps where few blocks are plastic, dense steps
otherwise, in both: each replica takes its single run's paths). The stresses: the ensemble's
point against the ``--no-ensemble`` one (they are equal, bit for bit, by design; the check
is that they agree to their errors).

    python benchmarks/bench_ensemble.py [--seeds 64] [--size 16] [--rate 0.1]
        [--short 100] [--long 300] [--repeat 3]

Prints one line per process, then the costs, the ratio against the bound (1/3) and the
stresses with their standard errors; exit status 0 when both checks pass, 1 otherwise.
Measure on a quiet machine (the processes run one after the other; nothing else should).
"""

from __future__ import annotations

import argparse
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BOUND = 1.0 / 3.0


def epmflow_command() -> list[str]:
    """The ``epmflow`` command of this interpreter's environment."""
    exe = Path(sys.executable).with_name("epmflow")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("epmflow")
    if found is None:
        sys.exit("bench_ensemble: no epmflow command found next to the interpreter or on PATH")
    return [found]


def flowcurve(folder: Path, seeds: int, size: int, rate: float, duration: float,
              ensemble: bool = True) -> tuple[float, Path]:
    """Run one ``epmflow flowcurve`` process; returns its wall time and its output."""
    out = folder / f"fc-{seeds}-{duration:g}-{'ens' if ensemble else 'sep'}.nc"
    cmd = epmflow_command() + [
        "flowcurve", "-o", str(out), "--overwrite", "--no-progress", "--rates", f"{rate:g}",
        "--seeds", str(seeds), "--set", f"lattice.lx={size}", "--set", f"lattice.ly={size}",
        "--set", f"flowcurve.min_duration={duration:g}",
        "--ensemble" if ensemble else "--no-ensemble"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        sys.exit(f"bench_ensemble: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr}")
    print(f"  {wall:8.2f} s  flowcurve --seeds {seeds} min_duration {duration:g}"
          f"{'' if ensemble else ' --no-ensemble'}", flush=True)
    return wall, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument("--rate", type=float, default=0.1)
    ap.add_argument("--short", type=float, default=100.0, help="short duration (tau)")
    ap.add_argument("--long", type=float, default=300.0, help="long duration (tau)")
    ap.add_argument("--repeat", type=int, default=3, help="timings per command (the "
                                                          "median is used)")
    args = ap.parse_args(argv)
    import numpy as np
    import xarray as xr

    import epmflow

    extra = args.long - args.short
    print(f"epmflow {epmflow.__version__}, {args.size} x {args.size}, rate {args.rate:g}, "
          f"{args.seeds} seeds, {extra:g} tau more ({args.short:g} -> {args.long:g})")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        walls: dict[tuple[int, float, bool], list[float]] = {}
        outputs = {}
        cases = [(1, True), (args.seeds, True), (args.seeds, False)]
        for _ in range(args.repeat):
            for seeds, ensemble in cases:
                for duration in (args.short, args.long):
                    wall, out = flowcurve(folder, seeds, args.size, args.rate, duration,
                                          ensemble)
                    walls.setdefault((seeds, duration, ensemble), []).append(wall)
                    outputs[(seeds, duration, ensemble)] = out

        def cost(seeds, ensemble):
            return (float(np.median(walls[(seeds, args.long, ensemble)]))
                    - float(np.median(walls[(seeds, args.short, ensemble)])))

        one, many, apart = cost(1, True), cost(args.seeds, True), cost(args.seeds, False)
        ratio = many / apart if apart > 0 else math.inf
        print(f"cost of {extra:g} tau more (median of {args.repeat}): --seeds {args.seeds} "
              f"(ensemble) {many:.2f} s; --seeds {args.seeds} --no-ensemble {apart:.2f} s; "
              f"{args.seeds} x --seeds 1 = {args.seeds * one:.2f} s")
        print(f"ratio to --no-ensemble {ratio:.3f} (bound {BOUND:.3f}): "
              f"{'PASS' if ratio <= BOUND else 'FAIL'}; ratio to {args.seeds} x --seeds 1: "
              f"{many / (args.seeds * one) if one > 0 else math.inf:.3f}")
        ens = xr.open_dataset(outputs[(args.seeds, args.long, True)]).load()
        sep = xr.open_dataset(outputs[(args.seeds, args.long, False)]).load()
    s1, e1 = float(ens.stress[0]), float(ens.stress_sem[0])
    s2, e2 = float(sep.stress[0]), float(sep.stress_sem[0])
    z = abs(s1 - s2) / math.hypot(e1, e2)
    agree = z <= 3.0
    print(f"stress at {args.long:g} tau: ensemble {s1:.5f} +- {e1:.5f}, separate runs "
          f"{s2:.5f} +- {e2:.5f}; |difference| = {z:.2f} standard errors: "
          f"{'PASS' if agree else 'FAIL'} (<= 3)")
    return 0 if ratio <= BOUND and agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
