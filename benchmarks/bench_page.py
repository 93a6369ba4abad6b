"""The benchmarks page: site-updates per second of every stepping path against lattice size.

Writes ``docs/benchmarks.md`` and ``docs/figures/benchmarks_cost.png`` from one run in one
process: for each lattice size (32^2 ... 2048^2; ``--quick``: up to 256^2, short stretches)
and each path, the site-updates per second (lattice sites x steps / wall second) of
``Simulation.advance``, the FFT bound measured in the same run (the forward and inverse
transforms of both stress components on the run's own planned transforms: the floor of any
FFT-based step), the memory per site of a dense simulation, the machine and the versions, and
a log-log plot of the cost of a step against the number of sites with the ``N log N`` growth
of the transforms drawn beside it.

The pieces come from the other scripts here: the flowing-like state and the dense and sparse
cases of ``bench_paths.py`` (and its low-rate flow for the thinned and event-driven paths),
the FFT bound of ``bench_step.py`` (here the fastest of 7 repeats), and the GPU engine of
``bench_gpu.py``. Paths:

* ``dense``: the FFT step (thinned, sparse, jumps off) on a flowing-like state (5 % plastic);
* ``sparse``: real-space columns with 8 plastic blocks whose clocks never run out;
* ``thinned`` and ``jumps``: steady flow at rate 1e-4 (a few blocks plastic at a time), as
  in ``bench_paths.py``, the automatic paths and the event-driven jumps (thinning off);
* ``ensemble``: replicas of the dense case advanced together by one ``Ensemble`` (2^16 sites
  in all, 2 to 64 replicas), timed per replica-step;
* ``channel``: pressure-driven flow, width = lx = L, wall stress 0.36, automatic paths;
* ``gpu``: the dense step on a CUDA device (CuPy), where there is one.

    python benchmarks/bench_page.py --quick --fft-threads 1   # a check (a few minutes)
    python benchmarks/bench_page.py              # the page (32^2 ... 2048^2, quiet machine)

Run the full mode on a quiet machine: every figure is a wall-clock time. (On a loaded one,
FFTW with more threads than idle cores waits for them: measured here at 128^2 under load,
2 threads took 33 ms per step, 1 thread 0.34 ms; ``--fft-threads 1`` avoids that.)
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_paths import OFF, config, flowing_state  # noqa: E402

import epmflow  # noqa: E402
from epmflow.simulation import Simulation  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FULL_SIZES = (32, 64, 128, 256, 512, 1024, 2048)
QUICK_SIZES = (32, 64, 128, 256)
CHANNEL_MAX = 512  # the channel's propagator tables grow as ly^2 lx: larger ones not built
LOW_RATE = 1e-4
RUN = {"snapshots": False}  # [run] fields of every case (main adds --fft-threads)


NOTES: list[str] = []  # what a case says about its figure (printed under the table)


class NotMeasured(Exception):
    """A case that does not apply here (its reason goes on the page)."""


# -- timing --------------------------------------------------------------------------------
SLOWEST = 2.5e7  # site-updates per second a step is assumed to reach at least (the caps)


def stretch(sim, seconds: float, first: int = 1) -> float:
    """Seconds per step of ``sim.advance`` over at least ``seconds`` (batches doubling; a
    ``Simulation`` or an ``Ensemble``)."""
    steps, elapsed, batch = 0, 0.0, max(1, first)
    # (see warm: a batch that turns dense; an Ensemble steps dense throughout)
    sites = int(np.prod(sim.shape)) if isinstance(sim, Simulation) else 1
    cap = max(1, int(seconds * SLOWEST / sites))
    while elapsed < seconds:
        t0 = time.perf_counter()
        done = sim.advance(batch)
        elapsed += time.perf_counter() - t0
        steps += done
        if done < batch:  # (a run that cannot go on: should not happen here)
            break
        batch = max(batch, min(2 * batch, cap))
    return elapsed / max(steps, 1)


def warm(sim: Simulation, steps: int, seconds: float) -> None:
    """Advance ``steps`` steps, or for ``seconds``, whichever comes first."""
    t0, done, batch = time.perf_counter(), 0, 16
    sites = int(np.prod(sim.shape))
    while done < steps:
        t1 = time.perf_counter()
        done += sim.advance(min(batch, steps - done))
        now = time.perf_counter()
        left = seconds - (now - t0)
        if left <= 0:
            break
        # (the next batch sized to the time left, so that the cap holds; and to what it
        # would cost at a dense step's speed: a low-rate run that loads elastically from
        # rest takes its first steps thousands of times faster than those after it yields)
        batch = max(1, min(2 * batch, int(left / max(now - t1, 1e-9) * batch),
                           int(left * SLOWEST / sites)))


def dense_sim(n: int) -> Simulation:
    return Simulation(config(lattice={"lx": n, "ly": n}, run={**OFF, **RUN}),
                      state=flowing_state(n))


def case_dense(n: int, opt) -> float:
    sim = dense_sim(n)
    sim.advance(2)  # kernels loaded, transforms planned
    return stretch(sim, opt.seconds)


def case_fft(n: int, opt) -> float:
    sim = dense_sim(n)
    fft = sim.propagator._fft
    sim.advance(2)
    calls = max(3, int(opt.seconds * 2e7 / (n * n * np.log2(n * n))))

    times = []
    for _ in range(7):  # (the fastest of 7: a bound is a floor, and a burst of load on a
        t0 = time.perf_counter()  # shared machine only ever slows a repeat down)
        for _ in range(calls):
            fft.forward()
            fft.backward()
        times.append((time.perf_counter() - t0) / calls)
    return min(times)


def case_sparse(n: int, opt) -> float:
    st = flowing_state(n)
    st.plastic[:] = 0
    st.plastic.reshape(-1)[:: max(1, n * n // 8)] = 1  # 8 plastic blocks
    st.clock[...] = 1e300
    cfg = config(lattice={"lx": n, "ly": n},
                 run={"thinned_max_plastic": 0, "sparse_max_plastic": 10**6,
                      "event_driven": False, **RUN})
    sim = Simulation(cfg, state=st)
    sim.advance(2)
    t = stretch(sim, opt.seconds)
    if sim.path_steps.get("sparse", 0) == 0:
        raise NotMeasured("the sparse path did not take the steps")
    return t


def _low_rate(run: dict, path: str):
    """Steady flow at rate 1e-4 (as bench_paths.py's thinned and jump cases, any size): from
    rest, a warm-up strain (``--quick``: 0.5, else 2; capped in wall time), then timed."""
    def case(n: int, opt) -> float:
        cfg = config(lattice={"lx": n, "ly": n}, loading={"shear_rate": LOW_RATE},
                     run={**RUN, **run})
        sim = Simulation(cfg)
        warm(sim, int(opt.warm_strain / LOW_RATE / sim.dt), opt.warm_seconds)
        before = sim.path_steps.get(path, 0)
        strain = sim.state.strain
        t = stretch(sim, opt.seconds, first=64)
        if sim.path_steps.get(path, 0) == before:
            raise NotMeasured(f"the {path} path took no step (too many blocks plastic)")
        if strain < 0.99 * opt.warm_strain:  # (the cap ended the warm-up: not steady flow)
            NOTES.append(f"the {path} path at {n}^2: the warm-up's {opt.warm_seconds:g} s ended at "
                         f"strain {strain:.3g} of {opt.warm_strain:g}, so the figure is of "
                         "that stretch (at the largest sizes, elastic loading before the "
                         "first yield), not of steady flow")
        return t
    return case


ENSEMBLE_SITES = 1 << 16  # replicas x sites of an ensemble case (2 to 64 replicas)


def replicas(n: int) -> int:
    """Replicas of the ensemble case at n x n: 64 at 32^2, 16 at 64^2, 2 from 181^2 on."""
    return max(2, min(64, ENSEMBLE_SITES // (n * n)))


def case_ensemble(n: int, opt) -> float:
    """Seconds per replica-step: ``replicas(n)`` replicas of the dense case (seeds 0, 1, ...,
    each from its own flowing-like state) advanced together as ``epmflow flowcurve --seeds``
    advances them (``EnsembleLanes``: one lane per 8 replicas up to the thread budget, each
    lane an ``Ensemble`` on a thread of its own; a version without lanes: one ``Ensemble``),
    so that ``n^2`` over it is the site-updates per second of all of them."""
    if importlib.util.find_spec("epmflow.steppers.ensemble") is None:
        raise NotMeasured("no ensemble stepper in this version")
    from epmflow.steppers import ensemble

    count = replicas(n)
    sims = [Simulation(config(lattice={"lx": n, "ly": n}, run={**OFF, **RUN, "seed": r}),
                       state=flowing_state(n, seed=r)) for r in range(count)]
    ens = getattr(ensemble, "EnsembleLanes", ensemble.Ensemble)(sims)
    ens.advance(2)  # kernels loaded, the batched transform planned
    t = stretch(ens, opt.seconds)
    lanes = len(getattr(ens, "lanes", [ens]))
    if lanes > 1:
        NOTES.append(f"ensemble at {n}^2: {count} replicas on {lanes} lanes (threads)")
    if hasattr(ens, "close"):
        ens.close()
    if not ens.batched:  # (the probe found the batched plan's bits differ from a single run's)
        NOTES.append(f"ensemble at {n}^2: the batched transform's rounding differs from a "
                     "single run's here, so each replica kept its own plan (one compiled "
                     "pass for all of them still)")
    return t / count


def case_channel(n: int, opt) -> float:
    if n > CHANNEL_MAX:
        raise NotMeasured(f"above {CHANNEL_MAX}^2 (propagator tables ~ ly^2 lx)")
    cfg = config("channel", lattice={"lx": n, "ly": n}, loading={"wall_stress": 0.36},
                 channel={"transient": 0.0}, run=dict(RUN))
    sim = Simulation(cfg)
    warm(sim, opt.warm_steps, opt.warm_seconds)
    return stretch(sim, opt.seconds)


def case_gpu(n: int, opt) -> float:
    from bench_gpu import timed_steps

    from epmflow.steppers.gpu import GpuEngine, array_module

    try:
        xp = array_module()
    except RuntimeError:
        raise NotMeasured("no CUDA device (CuPy and a CUDA GPU needed)") from None
    if xp is np:
        raise NotMeasured("EPMFLOW_GPU_XP=numpy: the engine on NumPy, not a device")
    sync = xp.cuda.Device().synchronize
    sim = dense_sim(n)
    sim.use_steppers(GpuEngine(sim, xp=xp))
    first = max(2, int(2e7 / (n * n)))
    sim.advance(first)
    steps, elapsed = timed_steps(sim, sync, opt.seconds, first)
    return elapsed / steps


CASES = {"dense": case_dense, "sparse": case_sparse,
         "thinned": _low_rate({}, "thinned"),
         "jumps": _low_rate({"thinned_max_plastic": 0, "event_driven": True}, "jump"),
         "ensemble": case_ensemble, "channel": case_channel, "gpu": case_gpu}
REGIME = {
    "FFT bound": "forward + inverse transforms of both stress components (the run's plans)",
    "dense": "flowing-like state, 5 % plastic; thinned, sparse and jumps off",
    "sparse": "8 plastic blocks that never recover; real-space columns",
    "thinned": "steady flow at rate 1e-4 (after a warm-up strain), automatic paths",
    "jumps": "the same flow, event-driven jumps on, thinning off",
    "ensemble": ("the dense case's replicas advanced together as `flowcurve --seeds` does "
                 "(64 at 32^2, 16 at 64^2, 4 at 128^2, 2 above: 2^16 sites in all; lanes in "
                 "the notes), per replica-step"),
    "channel": "width = lx = L, wall stress 0.36, automatic paths",
    "gpu": "dense step on the device (CuPy)",
}


def memory_per_site(n: int) -> float:
    """Bytes per site that a dense simulation of n x n adds to the resident memory, measured
    in a fresh process (in this one, after the timed cases, the allocator reuses the pages
    they freed and the increase reads as 0)."""
    cmd = [sys.executable, __file__, "--memory-child", str(n)]
    if RUN.get("fft_threads"):
        cmd += ["--fft-threads", str(RUN["fft_threads"])]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(out.split()[-1])


def _memory_child(n: int) -> float:
    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    small = dense_sim(16)  # the kernels loaded and the imports done before, on 16^2
    small.advance(2)
    gc.collect()
    before = rss()
    sim = dense_sim(n)
    sim.advance(2)
    after = rss()
    del sim
    gc.collect()
    return (after - before) / (n * n)


# -- the machine ---------------------------------------------------------------------------
def machine(threads: int) -> list[str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    versions = []
    for mod in ("numpy", "scipy", "numba", "llvmlite", "pyfftw", "cupy"):
        try:
            m = __import__(mod)
            versions.append(f"{mod} {getattr(m, '__version__', '?')}")
        except Exception:  # (not installed, or no device for CuPy)
            pass
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    from epmflow.propagators.fft import default_backend

    return [f"- CPU: {cpu}, {os.cpu_count()} cores{mem}; {platform.system()} "
            f"{platform.release()}",
            f"- Python {platform.python_version()}; {', '.join(versions)}",
            f"- epmflow {epmflow.__version__}" + (f" (commit {commit})" if commit else "")
            + f"; FFT backend {default_backend()}, "
            + (f"{threads} thread(s)" if threads else "epmflow's default threads (by size)")]


# -- the page ------------------------------------------------------------------------------
def fmt(x) -> str:
    return f"{x:.2e}" if isinstance(x, float) else str(x)


def plot(sizes, results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    n_sites = np.array(sizes, dtype=float) ** 2
    for name, row in results.items():
        pts = [(n * n, row[n]) for n in sizes if isinstance(row.get(n), float)]
        if pts:
            x, t = np.array(pts).T
            ax.plot(x, t, "o-" if name != "FFT bound" else "k--", label=name)
    fft = results.get("FFT bound", {})
    ref = [n for n in sizes if isinstance(fft.get(n), float)]
    if ref:  # N log N through the largest FFT point
        n0 = ref[-1] ** 2
        c = fft[ref[-1]] / (n0 * np.log(n0))
        ax.plot(n_sites, c * n_sites * np.log(n_sites), ":", color="0.5",
                label="N log N")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("sites N = L^2")
    ax.set_ylabel("seconds per step")
    ax.set_title("Cost of a step against lattice size")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_page(path: Path, fig: Path, sizes, results, memory, info, opt, load, wall) -> None:
    head = "| path | " + " | ".join(f"{n}^2" for n in sizes) + " | regime |"
    rule = "| --- " * (len(sizes) + 2) + "|"
    lines = ["# Benchmarks", ""]
    if opt.quick:
        flags = "--quick" + (f" --fft-threads {opt.fft_threads}" if opt.fft_threads else "")
        where = (f"load average {load[0]:.1f} at the start, {load[1]:.1f} at the end, on "
                 f"{os.cpu_count()} cores")
        if load[0] > 1.0:  # something else ran: the figures are not the machine's speed
            note = (f"on a loaded, shared machine ({where}): the figures show what the page "
                    "looks like, not the machine's speed (the paths' ratios too are distorted "
                    "by the load). It must be regenerated on a quiet machine")
        else:  # (the load at the end is the benchmark's own threads)
            note = (f"on a quiet machine ({where}; the end's is the benchmark's own): the "
                    "short stretches make the rarer paths' figures rough, and the sizes "
                    "above 256^2 are missing; the full page comes")
        lines += [f"**Produced with `{flags}` (sizes up to {sizes[-1]}^2, short stretches) "
                  f"{note} with `python benchmarks/bench_page.py`.**", ""]
    lines += ["Produced by `python benchmarks/bench_page.py"
              + (" --quick" if opt.quick else "")
              + (f" --fft-threads {opt.fft_threads}" if opt.fft_threads else "")
              + opt.warm_flag + f"` in {wall:.0f} s, all in one process."
              " Site-updates per second: lattice sites times steps, per wall-clock "
              "second of `Simulation.advance` (kernels compiled and transforms planned "
              "first). See [performance.md](performance.md) for how the paths compare "
              "against earlier versions and [gpu.md](gpu.md) for the device.", "",
              "## Machine", "", *info, "", "## Site-updates per second", "", head, rule]
    for name, row in results.items():
        cells = [fmt(n * n / row[n]) if isinstance(row.get(n), float) else row.get(n, "")
                 for n in sizes]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {REGIME.get(name, '')} |")
    lines += [""] + [f"- {note}" for note in NOTES] if NOTES else []
    fft, dense = results.get("FFT bound", {}), results.get("dense", {})
    ratio = [f"{dense[n] / fft[n]:.2f}" if isinstance(dense.get(n), float)
             and isinstance(fft.get(n), float) else "" for n in sizes]
    lines += ["", "Dense step / FFT bound (time per step):", "",
              "| | " + " | ".join(f"{n}^2" for n in sizes) + " |",
              "| --- " * (len(sizes) + 1) + "|", "| dense / FFT | " + " | ".join(ratio) + " |",
              "", "## Memory per site", "",
              "Resident memory a dense simulation adds, per lattice site (the state, the "
              "propagator's multipliers and FFT buffers, the work arrays; bytes):", "",
              "| | " + " | ".join(f"{n}^2" for n in memory) + " |",
              "| --- " * (len(memory) + 1) + "|",
              "| bytes / site | " + " | ".join(f"{v:.0f}" for v in memory.values()) + " |",
              "", "## Cost against size", "",
              f"![seconds per step against sites](figures/{fig.name})", "",
              "Seconds per step against the number of sites, log-log; the dotted line is "
              "`N log N` through the largest FFT point (the transforms' growth). Rows that "
              "say *not measured* give the reason; the GPU rows are filled in on a machine "
              "with a CUDA device (`[run] backend = \"gpu\"`, CuPy).", ""]
    path.write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="sizes up to 256^2 and short stretches (a check of the page)")
    ap.add_argument("--sizes", help="comma-separated L (default: by mode)")
    ap.add_argument("--paths", default=",".join(CASES), help="comma-separated paths")
    ap.add_argument("--fft-threads", type=int, default=0,
                    help="run.fft_threads of every case (0: epmflow's default, by size)")
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--warm-seconds", type=float, default=None,
                    help="cap on each warm-up (default: 20 s with --quick, else 300 s)")
    ap.add_argument("--memory-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.fft_threads:
        RUN["fft_threads"] = args.fft_threads
    if args.memory_child:
        print(_memory_child(args.memory_child))
        return
    args.seconds = 0.3 if args.quick else 2.0
    args.warm_steps = 2000 if args.quick else 20000
    args.warm_strain = 0.5 if args.quick else 2.0
    args.warm_flag = f" --warm-seconds {args.warm_seconds:g}" if args.warm_seconds else ""
    args.warm_seconds = args.warm_seconds or (20.0 if args.quick else 300.0)
    sizes = ([int(s) for s in args.sizes.split(",")] if args.sizes
             else list(QUICK_SIZES if args.quick else FULL_SIZES))
    load0 = os.getloadavg()[0]
    t_start = time.perf_counter()
    results: dict[str, dict] = {"FFT bound": {}}
    results.update({name: {} for name in args.paths.split(",")})
    for n in sizes:
        for name in results:
            fn = case_fft if name == "FFT bound" else CASES[name]
            t0 = time.perf_counter()
            try:
                results[name][n] = fn(n, args)
                shown = f"{n * n / results[name][n]:.3g} site-updates/s"
            except NotMeasured as why:
                results[name][n] = f"not measured: {why}"
                shown = results[name][n]
            gc.collect()
            print(f"{n:>5}^2 {name:>10}: {shown} ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
    memory = {n: memory_per_site(n) for n in sizes}
    # (identical reasons in every column: said once, in the first)
    for row in results.values():
        texts = {v for v in row.values() if isinstance(v, str)}
        if len(texts) == 1 and len(row) == len(sizes) and all(
                isinstance(v, str) for v in row.values()):
            for n in sizes[1:]:
                row[n] = "not measured"
    fig = args.output.parent / "figures" / "benchmarks_cost.png"
    plot(sizes, results, fig)
    write_page(args.output, fig, sizes, results, memory, machine(args.fft_threads), args,
               (load0, os.getloadavg()[0]), time.perf_counter() - t_start)
    print(f"wrote {args.output} and {fig}")


if __name__ == "__main__":
    main()
