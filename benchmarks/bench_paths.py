"""The cost of every stepping path through the public API only (``Simulation``, ``advance``,
``simulate``), so that the same script times an older checkout too: before/after figures of a
refactor from one machine in one session (run the two versions in turn).

    python benchmarks/bench_paths.py [--repeats 5] [--cases dense32,dense128,...]
    PYTHONPATH=/path/to/old/src python benchmarks/bench_paths.py   # the same on another tree

Cases (no convection, so that older versions run the same physics):

* ``dense32``, ``dense128``, ``dense256``: a dense step (thinned, sparse, jumps off) on a
  flowing-like state (stresses ~ N(0.25, 0.1), 5 % plastic), us per step;
* ``sparse32``: a sparse step on 32 x 32 with 8 plastic blocks whose clocks never run out;
* ``thinned1e-4``: the flow-curve point at 1e-4 on 32 x 32 (strain 0.6 after a 2-strain
  warm-up), the automatic paths (mostly thinned), us per step;
* ``jump1e-4``: the same with thinning off and event-driven jumps on;
* ``channel``: width 24, lx 128, sigma_w = 0.36 (dense and sparse steps with the channel's
  per-step machinery), us per step after 50 tau of flow;
* ``creep``: imposed stress 0.45 on 32 x 32, automatic paths, us per step.

Each figure is the median over ``--repeats`` timed stretches (kernels loaded first).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import epmflow
from epmflow.simulation import Simulation

OFF = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "event_driven": False}


def config(base="default", **tables):
    cfg = epmflow.default_config(base)
    if "convection" in type(cfg).model_fields:
        tables.setdefault("convection", {"enabled": False})
    tables.setdefault("run", {}).setdefault("progress", False)
    return cfg.replace(**tables)


def flowing_state(n, frac=0.05, seed=0):
    from epmflow.dynamics import State

    rng = np.random.default_rng(seed)
    stress = np.stack([0.1 * rng.standard_normal((n, n)),
                       0.25 + 0.1 * rng.standard_normal((n, n))])
    plastic = (rng.random((n, n)) < frac).astype(np.uint8)
    return State(stress=stress, plastic=plastic, clock=rng.standard_exponential((n, n)),
                 line_displacement=np.zeros(n), row_shift=np.zeros(n, dtype=np.int64))


def per_step(sim, steps, repeats):
    sim.advance(max(1, steps // 10))  # load the kernels, plan the FFTs
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        done = sim.advance(steps)
        out.append((time.perf_counter() - t0) / done)
    return float(np.median(out)) * 1e6


def dense(n):
    def case(repeats):
        cfg = config(lattice={"lx": n, "ly": n}, run=dict(OFF))
        sim = Simulation(cfg, state=flowing_state(n))
        return per_step(sim, max(200, int(4e6 / (n * n))), repeats)
    return case


def sparse32(repeats):
    n = 32
    st = flowing_state(n)
    st.plastic[:] = 0
    st.plastic.reshape(-1)[::128] = 1  # 8 plastic blocks
    st.clock[...] = 1e300
    cfg = config(lattice={"lx": n, "ly": n},
                 run={"thinned_max_plastic": 0, "sparse_max_plastic": 10**6,
                      "event_driven": False})
    return per_step(Simulation(cfg, state=st), 3000, repeats)


def low_rate(run):
    def case(repeats):
        rate = 1e-4
        cfg = config(lattice={"lx": 32, "ly": 32}, loading={"shear_rate": rate}, run=run)
        sim = Simulation(cfg)
        sim.advance(int(2.0 / rate / sim.dt))  # to the steady state
        return per_step(sim, int(0.6 / rate / sim.dt / repeats), repeats)
    return case


def channel(repeats):
    cfg = config("channel", lattice={"lx": 128, "ly": 24}, loading={"wall_stress": 0.36},
                 channel={"transient": 0.0})
    sim = Simulation(cfg)
    sim.advance(5000)
    return per_step(sim, 3000, repeats)


def creep(repeats):
    cfg = config(lattice={"lx": 32, "ly": 32},
                 loading={"protocol": "shear_stress", "shear_stress": 0.45})
    sim = Simulation(cfg)
    sim.advance(2000)
    return per_step(sim, 4000, repeats)


CASES = {"dense32": dense(32), "dense128": dense(128), "dense256": dense(256),
         "sparse32": sparse32, "thinned1e-4": low_rate({}),
         "jump1e-4": low_rate({"thinned_max_plastic": 0, "event_driven": True}),
         "channel": channel, "creep": creep}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    print(f"# epmflow from {epmflow.__file__}")
    for name in args.cases.split(","):
        print(f"{name:>12} {CASES[name](args.repeats):10.3f} us/step", flush=True)


if __name__ == "__main__":
    main()
