"""Time one propagator application (the propagator work of a dynamics step) for the channel
and the periodic geometry on the same lattice, and a dynamics-like step.

Run by hand: ``python benchmarks/bench_channel.py [--lx 256] [--ly 16 32 64 128 256]
[--refine 2] [--repeat 7] [--number 20]``. Times are best-of-``repeat`` means over ``number``
calls (the development machine is a noisy 2-core VM). Columns: the ``convolve()`` time of each
geometry, their ratio, the channel time divided by ``ly log2(ly)`` (should not grow with ly at
fixed lx), and the same for a full step (``convolve()`` + :func:`epmflow.dynamics.euler_update`
with a fixed, sparse plastic set: the per-site update is the same for both geometries).
"""

from __future__ import annotations

import argparse
import math
import timeit

import numpy as np

from epmflow.drive import Drive
from epmflow.dynamics import (
    ExponentialPool,
    Lattice,
    Params,
    Work,
    compiled,
    euler_update,
)
from epmflow.ledger import blank_ledger
from epmflow.propagators import build_propagator


def time_convolve(prop, repeat: int, number: int) -> float:
    rng = np.random.default_rng(0)
    src = rng.standard_normal(prop.buffer.shape) * 0.1

    def call():
        prop.buffer[...] = src  # keep the values bounded: G has norm <= 1
        prop.convolve()

    call()
    t_copy = min(timeit.repeat(lambda: prop.buffer.__setitem__(Ellipsis, src),
                               repeat=repeat, number=number)) / number
    return min(timeit.repeat(call, repeat=repeat, number=number)) / number - t_copy


def _step_arguments(prop, plastic_fraction: float) -> tuple:
    """Arguments of :func:`epmflow.dynamics.euler_update` for a lattice with a fixed fraction
    of plastic sites and clocks that never run out (every step does the same work)."""
    ly, lx = prop.shape
    n = ly * lx
    rng = np.random.default_rng(1)
    stress = np.ascontiguousarray(rng.uniform(-0.3, 0.3, (2, ly, lx)))
    plastic = (rng.random((ly, lx)) < plastic_fraction).astype(np.uint8)
    pool = ExponentialPool(rng, n)
    pool.ensure()
    prop.buffer[...] = stress * plastic
    lat = Lattice(stress[0].reshape(-1), stress[1].reshape(-1), plastic.reshape(-1),
                  np.zeros(n, np.uint8), np.full(n, 1e300))
    work = Work(prop.buffer[0].reshape(-1), prop.buffer[1].reshape(-1),
                np.zeros(ly, np.int64), *np.zeros((4, ly)))
    par = Params(1e-3, 1.0, 1.0, 1.0, 0.17, 0.249, 1.66)
    ledger = blank_ledger(ly, n_plastic=int(plastic.sum()))
    return (lat, work, par, Drive.rest(), pool.draws, ledger)


def time_step(prop, repeat: int, number: int, plastic_fraction: float = 0.05) -> float:
    """``convolve()`` + ``euler_update`` (the compiled entry point, as the dense stepper
    calls it)."""
    args = _step_arguments(prop, plastic_fraction)
    update = compiled(euler_update, *args)

    def step():
        prop.convolve()
        update(*args)

    step()
    return min(timeit.repeat(step, repeat=repeat, number=number)) / number


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lx", type=int, default=256)
    ap.add_argument("--ly", type=int, nargs="+", default=[16, 32, 64, 128, 256])
    ap.add_argument("--refine", type=int, default=2)
    ap.add_argument("--walls", default="boundary")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--number", type=int, default=20)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    lx = args.lx
    print(f"lx = {lx}, refine = {args.refine}, walls = {args.walls}; times in microseconds "
          f"(best of {args.repeat} x {args.number})")
    head = (f"{'ly':>5} {'periodic':>10} {'channel':>10} {'ratio':>6} {'ch/(ly log2 ly)':>16}"
            f" {'step per':>10} {'step ch':>10} {'ratio':>6}")
    print(head)
    for ly in args.ly:
        kw = dict(refine=args.refine, fft_threads=args.threads)
        per = build_propagator("periodic", lx, ly, **kw)
        ch = build_propagator("channel", lx, ly, walls=args.walls, **kw)
        t_p = time_convolve(per, args.repeat, args.number) * 1e6
        t_c = time_convolve(ch, args.repeat, args.number) * 1e6
        s_p = time_step(per, args.repeat, args.number) * 1e6
        s_c = time_step(ch, args.repeat, args.number) * 1e6
        print(f"{ly:>5} {t_p:>10.1f} {t_c:>10.1f} {t_c / t_p:>6.2f} "
              f"{t_c / (ly * math.log2(ly)):>16.3f} {s_p:>10.1f} {s_c:>10.1f} "
              f"{s_c / s_p:>6.2f}")


if __name__ == "__main__":
    main()
