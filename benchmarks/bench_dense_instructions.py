"""Instructions per dense step at 128^2 (or any size), split by function, counted by valgrind.

The counts behind the fusions of the dense step (issue 25, item 3; docs/benchmarks.md):
robust to the load of a shared machine, where wall-clock times are not. For each size the
dense step (thinned and sparse paths off) is run under ``valgrind --tool=callgrind`` from
the flowing-like state of ``bench_paths.py`` twice, for a warm-up plus N1 and plus N2 steps;
the difference over N2 - N1 is the cost of a step, in total and per function (FFTW's
codelets, epmflow's kernels, the Python interpreter ...), so that imports, loading the
numba cache and planning cancel. The FFT is pyFFTW's with one thread, planned from wisdom
that the warm-up pass (``--warm``, without valgrind) leaves in a private cache, so that both
counted passes transform with the same plans. Public API only: an older checkout runs it.

Numba compiles for ``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES`` (default ``haswell``: AVX2
and FMA, which valgrind emulates; it lacks AVX-512, so the host's own code cannot run under
it); the counts are of that code, comparable between versions, not the host's exact figures.
Numba's kernels have no symbols under valgrind: they are counted together as "JIT code".

    PYTHONPATH=/path/to/old/src python benchmarks/bench_dense_instructions.py --warm
    PYTHONPATH=/path/to/old/src python benchmarks/bench_dense_instructions.py --label old
    python benchmarks/bench_dense_instructions.py --warm
    python benchmarks/bench_dense_instructions.py --label new [--sizes 128,256] [--top 12]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_paths import config, flowing_state  # noqa: E402

from epmflow.simulation import Simulation  # noqa: E402

WARMUP = 20
HASWELL = ("+64bit,+avx,+avx2,+bmi,+bmi2,+cmov,+cx16,+cx8,+f16c,+fma,+fxsr,+lzcnt,+mmx,+movbe,"
           "+pclmul,+popcnt,+sahf,+sse,+sse2,+sse3,+sse4.1,+sse4.2,+ssse3,+xsave")
CACHE = Path(tempfile.gettempdir()) / f"epmflow-bench-instr-{os.getuid()}"
ENV = {"PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
       "NUMBA_CPU_NAME": os.environ.get("NUMBA_CPU_NAME", "haswell"),
       # (fixed features: numba's cache is keyed by them, and valgrind's CPU reports others)
       "NUMBA_CPU_FEATURES": os.environ.get("NUMBA_CPU_FEATURES", HASWELL),
       "EPMFLOW_CACHE_DIR": str(CACHE)}
DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0}


def child(n: int, steps: int, symbols: str | None = None) -> None:
    cfg = config(lattice={"lx": n, "ly": n},
                 run={**DENSE, "fft_backend": "pyfftw", "fft_threads": 1})
    sim = Simulation(cfg, state=flowing_state(n))
    for k in (WARMUP, steps):
        done = 0
        while done < k:
            done += sim.advance(k - done)
    if symbols:  # where numba put each compiled function in this process (valgrind: none)
        with open(symbols, "w") as fh:
            for addr, name in jit_symbols():
                fh.write(f"{addr:x} {name}\n")


def jit_symbols() -> list[tuple[int, str]]:
    """(address, name) of every compiled overload of epmflow's numba functions in this
    process (a library loaded from numba's cache keeps no LLVM module: the entry points
    are looked up by their mangled names; a callee inlined into its caller counts there)."""
    import epmflow

    out = set()
    for mod in list(sys.modules.values()):
        if not getattr(mod, "__name__", "").startswith(epmflow.__name__):
            continue
        for obj in vars(mod).values():
            for cres in list(getattr(obj, "overloads", {}).values()):
                for name in {cres.fndesc.llvm_func_name, cres.fndesc.mangled_name}:
                    try:
                        addr = cres.library.get_pointer_to_function(name)
                    except Exception:  # noqa: BLE001 - (a name that was not emitted)
                        continue
                    if addr:
                        out.add((addr, f"{obj.py_func.__module__}.{obj.py_func.__name__}"))
    return sorted(out)


def count(n: int, steps: int) -> tuple[int, Counter]:
    """Total instructions and instructions per function group of a child run."""
    with tempfile.TemporaryDirectory() as tmp:
        out, sym = Path(tmp) / "callgrind.out", Path(tmp) / "symbols.txt"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
               sys.executable, __file__, "--child", str(n), str(steps), "--symbols", str(sym)]
        env = {**os.environ, **ENV}
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        total = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
        if total is None:
            raise RuntimeError(res.stderr[-2000:])
        symbols = [(int(a, 16), name) for a, name in
                   (line.split(" ", 1) for line in sym.read_text().splitlines())]
        per = Counter()
        for (ob, fn), cost in self_costs(out).items():
            per[_group(ob, fn, symbols)] += cost
    return int(total.group(1)), per


def self_costs(path: Path) -> Counter:
    """Self cost (instructions) per (object, function) of a callgrind output file."""
    names = {"ob": {}, "fn": {}}
    per = Counter()
    ob = fn = ""
    skip = False
    for line in path.read_text(errors="replace").splitlines():
        if not line:
            continue
        head = line.split("=", 1)[0]
        if head in ("ob", "fn", "cob", "cfn", "fl", "fi", "fe", "cfi", "cfl"):
            key = {"cob": "ob", "cfn": "fn"}.get(head, head)
            m = re.match(r"\((\d+)\)\s*(.*)", line.split("=", 1)[1])
            value = line.split("=", 1)[1]
            if m:
                table = names.setdefault(key, {})
                if m.group(2):
                    table[m.group(1)] = m.group(2)
                value = table.get(m.group(1), value)
            if head == "ob":
                ob = value
            elif head == "fn":
                fn = value
            continue
        if head == "calls":
            skip = True  # the next cost line is the call's inclusive cost
            continue
        if line[0] in "0123456789+-*":
            if skip:
                skip = False
                continue
            parts = line.split()
            if len(parts) >= 2:
                per[(ob, fn)] += int(parts[-1])
    return per


def _group(ob: str, fn: str, symbols) -> str:
    """A readable group: FFTW, the interpreter, numpy, or the numba function at ``fn``."""
    if "fftw" in ob:
        return "FFTW (pyFFTW's libfftw3)"
    if "gomp" in ob:
        return "OpenMP runtime (FFTW's threads)"
    if re.search(r"libpython|/bin/python", ob):
        return "Python interpreter"
    if "numpy" in ob:
        return "numpy"
    if re.fullmatch(r"0x[0-9a-fA-F]+", fn.strip()):
        addr = int(fn, 16)
        best = None
        for a, name in symbols:
            if a <= addr:
                best = name
        return f"numba: {best}" if best else "numba (unknown function)"
    return f"{Path(ob).name}: {fn[:60]}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="128")
    ap.add_argument("--steps", nargs=2, type=int, default=(20, 60), metavar=("N1", "N2"))
    ap.add_argument("--label", default="")
    ap.add_argument("--top", type=int, default=12, help="functions listed per size")
    ap.add_argument("--warm", action="store_true",
                    help="fill numba's cache and FFTW's wisdom, count nothing")
    ap.add_argument("--child", nargs=2, type=int, metavar=("L", "STEPS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--symbols", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child, symbols=args.symbols)
        return
    sizes = [int(s) for s in args.sizes.split(",")]
    n1, n2 = args.steps
    if args.warm:
        for n in sizes:
            subprocess.run([sys.executable, __file__, "--child", str(n), str(n2)],
                           env={**os.environ, **ENV}, check=True)
        return
    for n in sizes:
        (t1, f1), (t2, f2) = count(n, n1), count(n, n2)
        per_step = (t2 - t1) / (n2 - n1)
        print(f"{args.label:6s} L={n:<5d} {per_step:14,.0f} instructions/step "
              f"({per_step / (n * n):.1f} per site)", flush=True)
        diff = Counter({k: (f2[k] - f1.get(k, 0)) / (n2 - n1) for k in f2})
        for name, v in diff.most_common(args.top):
            print(f"{args.label:6s}   {v:14,.0f} {100 * v / per_step:5.1f} %  {name}")


if __name__ == "__main__":
    main()
