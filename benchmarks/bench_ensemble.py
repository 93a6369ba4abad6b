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
        [--short 100] [--long 300] [--repeat 3] [--threads auto,1]
    python benchmarks/bench_ensemble.py --in-process [--steps 400] [--warm-steps 400] ...

``--in-process``: per replica-step of ``Simulation.advance`` (one run), one lane and the lanes
on the cores, in one process, in turn (no start-ups, recorders or outputs: the steps alone).

``--threads``: the ensemble's thread budgets to time (``run.fft_threads`` of the ensemble's
command; ``auto``, the default, is 0: its lanes on the cores, see
:class:`epmflow.steppers.ensemble.EnsembleLanes`; 1 is one lane, as before lanes), the first
one checked. Each cost is the median over the repeats of the difference of the long and the
short run taken one after the other (a slow spell of the shared machine falls on both).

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
              ensemble: bool = True, threads: int | None = None) -> tuple[float, Path]:
    """Run one ``epmflow flowcurve`` process; returns its wall time and its output.
    ``threads``: ``run.fft_threads`` (an ensemble's thread budget: its lanes), else the
    default."""
    tag = f"{'ens' if ensemble else 'sep'}{'' if threads is None else threads}"
    out = folder / f"fc-{seeds}-{duration:g}-{tag}.nc"
    cmd = epmflow_command() + [
        "flowcurve", "-o", str(out), "--overwrite", "--no-progress", "--rates", f"{rate:g}",
        "--seeds", str(seeds), "--set", f"lattice.lx={size}", "--set", f"lattice.ly={size}",
        "--set", f"flowcurve.min_duration={duration:g}",
        "--ensemble" if ensemble else "--no-ensemble"]
    if threads is not None:
        cmd += ["--set", f"run.fft_threads={threads}"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        sys.exit(f"bench_ensemble: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr}")
    print(f"  {wall:8.2f} s  flowcurve --seeds {seeds} min_duration {duration:g}"
          f"{'' if ensemble else ' --no-ensemble'}"
          f"{'' if threads is None else f' run.fft_threads={threads}'}", flush=True)
    return wall, out


def in_process(seeds: int, size: int, rate: float, repeat: int, steps: int,
               warm: int) -> None:
    """Per replica-step in one process, the three in turn ``repeat`` times: one run's
    ``Simulation.advance``, one lane (:class:`~epmflow.steppers.ensemble.EnsembleLanes` with
    ``threads=1``) and the lanes on the cores (``threads=None``), each ``steps`` steps (one
    run: ten times as many) after ``warm`` steps, the default paths; prints the fastest and
    the median of each, and the CPU time per replica-step (median)."""
    import numpy as np

    from epmflow import Simulation, default_config
    from epmflow.steppers.ensemble import EnsembleLanes

    cfg = default_config().replace(lattice={"lx": size, "ly": size},
                                   loading={"protocol": "shear_rate", "shear_rate": rate},
                                   run={"snapshots": False, "progress": False})
    one = Simulation(cfg.replace(run={"seed": 10**6}))
    cases = {"one run": (one, 1)}
    for label, threads in (("one lane", 1), ("lanes", None)):
        sims = [Simulation(cfg.replace(run={"seed": r})) for r in range(seeds)]
        lanes = EnsembleLanes(sims, threads)
        cases[f"{label} ({len(lanes.lanes)} thread{'s' if len(lanes.lanes) > 1 else ''})"] = \
            (lanes, seeds)
    for sim, _ in cases.values():
        sim.advance(warm)  # (flowing, compiled, planned)
    times: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeat):
        for label, (sim, count) in cases.items():
            n = steps if count > 1 else steps * 10
            t0, c0 = time.perf_counter(), time.process_time()
            sim.advance(n)
            times[label].append((time.perf_counter() - t0) / n / count)
            cpu[label].append((time.process_time() - c0) / n / count)
    paths = cases["one run"][0].path_steps
    print(f"  (one run's steps so far: {', '.join(f'{k} {v}' for k, v in paths.items() if v)})")
    for label, ts in times.items():
        print(f"  {label:>22}: {min(ts) * 1e6:6.2f} us per replica-step (fastest of {repeat}), "
              f"{float(np.median(ts)) * 1e6:6.2f} (median); CPU "
              f"{float(np.median(cpu[label])) * 1e6:6.2f}")
    for sim, _ in cases.values():
        getattr(sim, "close", lambda: None)()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument("--rate", type=float, default=0.1)
    ap.add_argument("--short", type=float, default=100.0, help="short duration (tau)")
    ap.add_argument("--long", type=float, default=300.0, help="long duration (tau)")
    ap.add_argument("--repeat", type=int, default=3, help="timings per command (the "
                                                          "median is used)")
    ap.add_argument("--threads", default="auto",
                    help="the ensemble's thread budgets to time, comma-separated: 'auto' "
                         "(run.fft_threads = 0: the cores) or a number (1: one lane, one "
                         "thread, as before lanes); the first is checked")
    ap.add_argument("--in-process", action="store_true",
                    help="time Simulation.advance, one lane and the lanes in one process "
                         "instead (no check)")
    ap.add_argument("--steps", type=int, default=400, help="--in-process: steps per timing")
    ap.add_argument("--warm-steps", type=int, default=400,
                    help="--in-process: steps before the timings (a low rate needs many to "
                         "flow: strain 1 is 1 / (rate * dt) steps)")
    args = ap.parse_args(argv)
    if args.in_process:
        print(f"in one process: {args.size} x {args.size}, rate {args.rate:g}, {args.seeds} "
              "replicas, the default paths")
        in_process(args.seeds, args.size, args.rate, max(args.repeat, 5), args.steps,
                   args.warm_steps)
        return 0
    import numpy as np
    import xarray as xr

    import epmflow

    budgets = [None if t.strip() == "auto" else int(t) for t in args.threads.split(",")]
    extra = args.long - args.short
    print(f"epmflow {epmflow.__version__}, {args.size} x {args.size}, rate {args.rate:g}, "
          f"{args.seeds} seeds, {extra:g} tau more ({args.short:g} -> {args.long:g})")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        costs: dict[tuple, list[float]] = {}
        outputs = {}
        cases = ([(1, True, None)] + [(args.seeds, True, t) for t in budgets]
                 + [(args.seeds, False, None)])
        for _ in range(args.repeat):
            for case in cases:  # (short and long one after the other: their difference
                walls = []      # is taken within a repeat, so that a slow spell cancels)
                for duration in (args.short, args.long):
                    wall, out = flowcurve(folder, case[0], args.size, args.rate, duration,
                                          case[1], case[2])
                    walls.append(wall)
                    outputs[case] = out
                costs.setdefault(case, []).append(walls[1] - walls[0])

        def cost(case):
            return float(np.median(costs[case]))

        def spread(case):
            return f"{min(costs[case]):.2f}-{max(costs[case]):.2f}"

        one, apart = cost(cases[0]), cost(cases[-1])
        print(f"cost of {extra:g} tau more (median of {args.repeat} differences within a "
              f"repeat; their range): --seeds {args.seeds} --no-ensemble {apart:.2f} s "
              f"({spread(cases[-1])}); {args.seeds} x --seeds 1 = {args.seeds * one:.2f} s "
              f"({args.seeds} x {spread(cases[0])})")
        def ratio_of(case):  # (to the --no-ensemble pair: the check)
            return cost(case) / apart if apart > 0 else math.inf

        for case in cases[1:-1]:
            many, ratio = cost(case), ratio_of(case)
            label = "auto" if case[2] is None else f"run.fft_threads={case[2]}"
            print(f"--seeds {args.seeds} (ensemble, {label}) {many:.2f} s ({spread(case)}): "
                  f"ratio to --no-ensemble {ratio:.3f} (bound {BOUND:.3f}) "
                  f"{'PASS' if ratio <= BOUND else 'FAIL'}; ratio to {args.seeds} x --seeds "
                  f"1: {many / (args.seeds * one) if one > 0 else math.inf:.3f}")
        ratio = ratio_of(cases[1])  # (the first budget's, the one checked)
        ens = xr.open_dataset(outputs[cases[1]]).load()
        sep = xr.open_dataset(outputs[cases[-1]]).load()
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
