"""Instructions per step of each stepping path, counted by valgrind (deterministic).

Wall-clock time on the shared development machine varies by 30-100 % between passes, so a
change of a few per cent cannot be seen in it. Counted instructions do not depend on the
load: each case of ``compare_versions.py`` is run under ``valgrind --tool=callgrind`` twice,
for a warm-up plus N1 and plus N2 steps, and the difference is divided by N2 - N1 (imports,
compilation-cache loading and the warm-up cancel). The FFT is scipy's: FFTW's planning
measures the machine and is not repeatable. Public API only, so an older checkout runs it:

    PYTHONPATH=/path/to/old/src python benchmarks/bench_instructions.py --label old
    python benchmarks/bench_instructions.py --label new

Numba compiles for a generic x86-64 CPU here (``NUMBA_CPU_NAME=generic``, in the warm-up as
under valgrind): valgrind's emulated CPU lacks AVX-512, so host-tuned cache entries would not
match and every kernel first called inside the counted window would be compiled there. Run
each version once without valgrind first (``--warm``) to fill numba's on-disk cache. Counts
are therefore of generic code, comparable between versions, not the host's exact figures.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

from compare_versions import CASES

from epmflow import Simulation

WARMUP = 3000
ENV = {"PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
       "NUMBA_CPU_NAME": "generic"}


def child(case: str, steps: int) -> None:
    build, _ = CASES[case]
    cfg = build()  # (the cases are builders, so that an older version skips what it lacks)
    sim = Simulation(cfg.replace(run={"fft_backend": "scipy", "fft_threads": 1}))
    for n in (WARMUP, steps):
        done = 0
        while done < n:
            done += sim.advance(n - done)
    sim.sync_host()


def collected(args: list[str], env: dict[str, str] = ENV) -> int:
    """Instructions valgrind counts for the whole process ``python ARGS`` (``env`` added to
    the environment); shared by the other instruction-counting scripts."""
    cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
           *args]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **env},
                         check=True)
    match = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
    if match is None:
        raise RuntimeError(res.stderr[-2000:])
    return int(match.group(1))


def count(case: str, steps: int) -> int:
    return collected([__file__, "--child", case, str(steps)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=["dense_1e-2", "sparse_1e-2", "auto_1e-3",
                                                   "jump_1e-3", "creep_0.45_dense", "channel"])
    ap.add_argument("--steps", nargs=2, type=int, default=(1000, 3000), metavar=("N1", "N2"))
    ap.add_argument("--label", default="")
    ap.add_argument("--warm", action="store_true", help="fill numba's cache, count nothing")
    ap.add_argument("--child", nargs=2, metavar=("CASE", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0], int(args.child[1]))
        return
    n1, n2 = args.steps
    if args.warm:
        cmd = [sys.executable, __file__, "--child"]
        for case in args.cases:
            subprocess.run([*cmd, case, str(n2)], env={**os.environ, **ENV}, check=True)
        return
    for case in args.cases:
        t0 = time.perf_counter()
        per_step = (count(case, n2) - count(case, n1)) / (n2 - n1)
        print(f"{args.label:6s} {case:18s} {per_step:12,.0f} instructions/step "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
