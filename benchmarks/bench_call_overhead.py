"""The cost of calling a compiled kernel with the step ledger, against the same arrays loose.

Every array inside a kernel's arguments is unboxed on each call (numba allocates a
``MemInfo`` for it), so an argument that holds many arrays costs per call what the kernel
does not: the :class:`~epmflow.ledger.Ledger` holds twelve (``step``, ``strain``,
``n_plastic``, the six ``Sums`` views, the three yield rows). This times a kernel that does
nothing but count a step, called through :func:`epmflow.dynamics.compiled` (no type
dispatch, as the steppers call their kernels) with a ``Ledger`` and with five loose arrays
(what a ledger of one sums vector and one ``(3, ly)`` yields array would pass), and through
numba's ordinary dispatch for comparison (docs/design.md, "Where this leaves 'no stepper
slower'")::

    python benchmarks/bench_call_overhead.py [--calls 200000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import timeit

import numba
import numpy as np

from epmflow.dynamics import compiled
from epmflow.ledger import SUMS, blank_ledger


@numba.njit(cache=False)
def count_step(ledger):  # pragma: no cover - compiled
    ledger.step[0] += 1


@numba.njit(cache=False)
def count_step_loose(step, strain, n_plastic, totals, yields):  # pragma: no cover - compiled
    step[0] += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    ledger = blank_ledger(24)
    loose = (ledger.step, ledger.strain, ledger.n_plastic, np.zeros(len(SUMS)),
             np.zeros((3, 24)))
    with_ledger = compiled(count_step, ledger)
    with_loose = compiled(count_step_loose, *loose)
    cases = {
        "compiled(), Ledger (12 arrays)": lambda: with_ledger(ledger),
        "compiled(), 5 arrays": lambda: with_loose(*loose),
        "numba dispatch, Ledger": lambda: count_step(ledger),
        "numba dispatch, 5 arrays": lambda: count_step_loose(*loose),
    }
    for fn in cases.values():
        fn()
    for name, fn in cases.items():
        best = min(timeit.repeat(fn, number=args.calls, repeat=args.repeat)) / args.calls
        print(f"{name:34s} {best * 1e6:6.2f} us per call")


if __name__ == "__main__":
    main()
