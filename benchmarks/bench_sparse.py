"""Thinned steps, sparse steps and jumps against the dense path, same machine, same run.

Part A (the flow curve of the paper's parameters): 32 x 32, refine 2, rates 1e-4 ... 1, one
seed, strain 6 per rate (transient 2), each rate run twice from the same seed: dense only
(``thinned_max_plastic = 0``, ``sparse_max_plastic = 0``, ``event_driven = false``) and the
automatic choice (thinned segments while few blocks are plastic, see
``epmflow.steppers.thinned``), both without convection.
Every kernel is loaded once before the timing. Prints wall times, speed-ups, and both steady
stresses with their standard errors (they must agree within error; the trajectories differ,
thinning gives the same law, not the same path).

Part B (a channel in the plug regime): width 24, sigma_w = 0.36, lx = 128, from a state
flowed for 100 tau, 100 tau more with the dense and with the automatic path.

Part C (a larger lattice at a low rate): 128 x 128, rate 1e-4, the cost of a step, dense and
automatic, after 20 000 steps from a stressed state (about 11 blocks plastic).

    python benchmarks/bench_sparse.py [--part A|B|C|ABC] [--rates 1e-4,1e-3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import epmflow
from epmflow import Simulation
from epmflow.analysis.flowcurve import steady_state_stats

DENSE = {"sparse_max_plastic": 0, "event_driven": False, "thinned_max_plastic": 0}
AUTO: dict = {}  # the defaults: thinned segments, sparse steps by the measured crossover


def flow_curve_point(rate: float, stepping: dict, strain: float = 6.0):
    cfg = epmflow.default_config().replace(
        lattice={"lx": 32, "ly": 32}, convection={"enabled": False},
        flowcurve={"strain_total": strain, "strain_transient": strain / 3, "min_duration": 0.0})
    from epmflow.analysis.flowcurve import flow_curve_configs

    (one,) = flow_curve_configs(cfg, [rate], 1)
    one = one.replace(run=stepping)
    t0 = time.perf_counter()
    ds = epmflow.simulate(one)
    wall = time.perf_counter() - t0
    st = steady_state_stats(ds, strain / 3)
    return wall, st["stress"], st["stress_sem"]


def warm_up():
    """Load (or compile, after an edit) every kernel before anything is timed."""
    for stepping in (DENSE, AUTO):
        flow_curve_point(3e-3, stepping, strain=0.3)


def part_a(rates):
    warm_up()
    print("# A: flow curve 32 x 32, strain 6 per rate, one seed")
    print(f"{'rate':>8} {'dense s':>9} {'auto s':>9} {'speed-up':>9} "
          f"{'stress dense':>16} {'stress auto':>16}")
    tot_d = tot_a = 0.0
    for rate in rates:
        wd, sd, ed = flow_curve_point(rate, DENSE)
        wa, sa, ea = flow_curve_point(rate, AUTO)
        tot_d += wd
        tot_a += wa
        print(f"{rate:8.0e} {wd:9.2f} {wa:9.2f} {wd / wa:9.2f} {sd:9.5f}+-{ed:.5f} "
              f"{sa:9.5f}+-{ea:.5f}")
    print(f"{'total':>8} {tot_d:9.2f} {tot_a:9.2f} {tot_d / tot_a:9.2f}")


def part_b():
    print("# B: channel width 24, sigma_w = 0.36, lx = 128, 100 tau after 100 tau of flow")
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 128, "ly": 24}, loading={"wall_stress": 0.36},
        run={"progress": False, **DENSE}, channel={"transient": 0.0})
    base = Simulation(cfg)
    base.advance(10000)
    out = {}
    snap = base.snapshot()
    for name, stepping in (("dense", DENSE), ("auto", AUTO)):
        sim = Simulation(cfg.replace(run=stepping), snapshot=snap)
        t0 = time.perf_counter()
        sim.advance(10000)
        out[name] = time.perf_counter() - t0
        # (the automatic paths may leave out the sparse one: its crossover for this channel)
        n_max = next((s.n_max for s in sim.steppers if s.name == "sparse"), 0)
        print(f"{name:>6}: {out[name]:.2f} s for 10000 steps, paths {sim.path_steps}, "
              f"sparse up to {n_max} plastic blocks, plastic now {sim.n_plastic}")
    print(f"speed-up {out['dense'] / out['auto']:.2f}")


def part_c(n=128, rate=1e-4, steps=20000):
    print(f"# C: {n} x {n}, rate {rate:g}, per step, from a stressed state after {steps} steps")
    for name, stepping in (("dense", DENSE), ("auto", AUTO)):
        cfg = epmflow.default_config().replace(
            lattice={"lx": n, "ly": n}, loading={"shear_rate": rate},
            run={"progress": False, "snapshots": False, **stepping},
            convection={"enabled": False})
        sim = Simulation(cfg)
        g = np.random.default_rng(0)
        sim.state.stress[0] = 0.04 * g.standard_normal((n, n))
        sim.state.stress[1] = 0.13 + 0.04 * g.standard_normal((n, n))
        sim.advance(steps)
        s0 = sim.totals.copy()
        t0 = time.perf_counter()
        sim.advance(steps)
        wall = time.perf_counter() - t0
        d = sim.totals - s0
        print(f"{name:>6}: {wall / steps * 1e6:8.2f} us/step, plastic fraction "
              f"{d[3] / d[0]:.2e}, paths {sim.path_steps}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="ABC")
    ap.add_argument("--rates", default="1e-4,3e-4,1e-3,3e-3,1e-2,3e-2,0.1,0.3,1")
    args = ap.parse_args()
    if "A" in args.part:
        part_a([float(r) for r in args.rates.split(",")])
    if "B" in args.part:
        part_b()
    if "C" in args.part:
        part_c()


if __name__ == "__main__":
    main()
