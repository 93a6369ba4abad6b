"""The first run's cost: an ``epmflow run`` with an empty numba cache against the same run warm.

Whole processes: each cold run gets a new, empty ``NUMBA_CACHE_DIR`` and ``EPMFLOW_CACHE_DIR``
(numba compiles every kernel the run uses, FFTW plans afresh); the warm runs share one cache
filled by a run before them. Reported for each: wall time and the child's CPU time (user +
sys, from ``os.wait4``), which a loaded machine inflates much less than the wall time; the
ratio cold / warm of both. Then, with ``--kernels``, where the compile time goes: one more
cold run in a child that records numba's compile events (``numba:compile``), each kernel and
specialisation with its own time (exclusive of the kernels compiled inside it) and its
inclusive time::

    python benchmarks/bench_coldstart.py                  # 16 x 16, 10 tau, 2 cold, 3 warm
    python benchmarks/bench_coldstart.py --kernels        # and the per-kernel table
    python benchmarks/bench_coldstart.py --set run.thinned_max_plastic=0   # another path

The target (issue 25): cold at most 5x warm for the 16 x 16, 10 tau run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run_child(cmd: list[str], env: dict) -> tuple[float, float, str]:
    """Run ``cmd``; returns (wall seconds, child CPU seconds user + sys, stderr)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{err[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, err


def epmflow_cmd(out: Path, lattice: int, t_end: float, sets: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "epmflow.cli", "run", "-o", str(out), "--overwrite",
           "--no-progress", "--set", f"lattice.lx={lattice}", "--set", f"lattice.ly={lattice}",
           "--set", f"run.t_end={t_end}"]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def fresh_env(root: Path) -> dict:
    root.mkdir(parents=True, exist_ok=True)
    return {**os.environ, "NUMBA_CACHE_DIR": str(root / "numba"),
            "EPMFLOW_CACHE_DIR": str(root / "epmflow")}


# -- the per-kernel profile (in a child with a cold cache) ---------------------------------
def profile_child(argv: list[str]) -> None:
    """Run the CLI with ``argv`` in this process, recording numba's compile events; print
    them as JSON on stdout's last line."""
    from numba.core import event

    recs: list[dict] = []
    stack: list[list] = []

    class Listener(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
            stack.append([name, str(ev.data["args"]), time.perf_counter(), 0.0])

        def on_end(self, ev):
            name, args, t0, inner = stack.pop()
            total = time.perf_counter() - t0
            if stack:
                stack[-1][3] += total
            recs.append({"kernel": name, "args": args, "self": total - inner, "total": total,
                         "inside": stack[-1][0] if stack else ""})

    event.register("numba:compile", Listener())
    from typer.testing import CliRunner

    from epmflow.cli import app

    t0 = time.perf_counter()
    res = CliRunner().invoke(app, argv)
    if res.exit_code != 0:
        raise SystemExit(res.output)
    print(json.dumps({"wall": time.perf_counter() - t0, "events": recs}))


def kernel_table(lattice: int, t_end: float, sets: list[str], root: Path, top: int) -> None:
    env = fresh_env(root)
    argv = epmflow_cmd(root / "k.nc", lattice, t_end, sets)[3:]
    res = subprocess.run([sys.executable, __file__, "--profile-child", json.dumps(argv)],
                         env=env, capture_output=True, text=True, check=True)
    data = json.loads(res.stdout.strip().splitlines()[-1])
    events = data["events"]
    own = sum(e["self"] for e in events)
    print(f"\ncompile events of one cold run: {len(events)}, {own:.1f} s compiling in a run "
          f"of {data['wall']:.1f} s (wall, in-process)")
    by_kernel: dict[str, list] = {}
    for e in events:
        k = by_kernel.setdefault(e["kernel"], [0.0, 0])
        k[0] += e["self"]
        k[1] += 1
    print(f"\n{'self s':>7} {'specs':>5}  kernel (all its specialisations; numba.* are "
          "numba's own helpers)")
    for name, (t, n) in sorted(by_kernel.items(), key=lambda kv: -kv[1][0])[:top]:
        print(f"{t:7.2f} {n:5d}  {name}")
    print(f"\n{'self s':>7} {'incl s':>7}  kernel  <- compiled inside   [signature]")
    for e in sorted(events, key=lambda e: -e["self"])[:top]:
        print(f"{e['self']:7.2f} {e['total']:7.2f}  {e['kernel'].removeprefix('epmflow.')}"
              f"  <- {e['inside'].removeprefix('epmflow.') or '-'}   [{e['args'][:70]}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lattice", type=int, default=16, help="lx = ly (default 16)")
    ap.add_argument("--t-end", type=float, default=10.0, help="tau (default 10)")
    ap.add_argument("--cold", type=int, default=2, help="cold runs (default 2)")
    ap.add_argument("--warm", type=int, default=3, help="warm runs (default 3)")
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="an extra --set for the runs (repeatable)")
    ap.add_argument("--kernels", action="store_true", help="the per-kernel compile table")
    ap.add_argument("--top", type=int, default=25, help="rows of the kernel tables")
    ap.add_argument("--profile-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.profile_child:
        profile_child(json.loads(args.profile_child))
        return
    import epmflow

    print(f"epmflow from {Path(epmflow.__file__).parent}; {args.lattice} x {args.lattice}, "
          f"{args.t_end:g} tau; {' '.join(args.sets)}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (CPU time = "
          "user + sys of the child: what a loaded machine inflates least)")
    with tempfile.TemporaryDirectory(prefix="epmflow-coldstart-") as tmp:
        tmp = Path(tmp)
        rows = {"cold": [], "warm": []}
        for i in range(args.cold):
            root = tmp / f"cold{i}"
            wall, cpu, err = run_child(epmflow_cmd(root / "r.nc", args.lattice, args.t_end,
                                                   args.sets), fresh_env(root))
            rows["cold"].append((wall, cpu))
            print(f"cold {i}: wall {wall:6.2f} s  cpu {cpu:6.2f} s   (notice on stderr: "
                  f"{'compiling kernels' in err})")
        warm_env = fresh_env(tmp / "warm")
        cmd = epmflow_cmd(tmp / "warm" / "r.nc", args.lattice, args.t_end, args.sets)
        run_child(cmd, warm_env)  # (fills the cache)
        for i in range(args.warm):
            wall, cpu, err = run_child(cmd, warm_env)
            rows["warm"].append((wall, cpu))
            print(f"warm {i}: wall {wall:6.2f} s  cpu {cpu:6.2f} s   (notice on stderr: "
                  f"{'compiling kernels' in err})")
        med = {k: [sorted(c)[len(c) // 2] for c in zip(*v, strict=True)]
               for k, v in rows.items() if v}
        if len(med) == 2:
            print(f"median cold / warm: wall {med['cold'][0] / med['warm'][0]:.1f}x, "
                  f"cpu {med['cold'][1] / med['warm'][1]:.1f}x (target: at most 5x)")
        if args.kernels:
            kernel_table(args.lattice, args.t_end, args.sets, tmp / "kernels", args.top)


if __name__ == "__main__":
    main()
