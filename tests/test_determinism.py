"""The same seed gives the same bits whether the kernels were compiled in the process or
loaded from numba's on-disk cache (docs/model.md, "Determinism and restarts")."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).parent

CHILD = r"""
import sys
import numpy as np
import epmflow
from conftest import whole_state
from epmflow.propagators.fft import available_cores
from epmflow.threaded import TeamUpdate, fftw_parallel

out = sys.argv[1]
run = {"t_end": 40.0, "record_interval": 1.0, "progress": False,
       "auto_after_updates": 0}  # (the automatic paths from the first step)
cases = {
    "shear_rate": epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16}, run=run, convection={"enabled": False}),
    "shear_stress": epmflow.default_config().replace(
        lattice={"lx": 16, "ly": 16}, run=run, convection={"enabled": False},
        loading={"protocol": "shear_stress", "shear_stress": 0.6}),
    "channel": epmflow.default_config("channel").replace(
        lattice={"lx": 24, "ly": 10}, loading={"wall_stress": 0.6}, run=run,
        channel={"transient": 10.0}),
    # two cache blocks on two FFT threads: the update's blocks on the FFT's threads
    # (epmflow.threaded, a C callback with its own cache)
    "team": epmflow.default_config().replace(
        lattice={"lx": 128, "ly": 128}, convection={"enabled": False},
        run={**run, "fft_threads": 2, "thinned_max_plastic": 0, "sparse_max_plastic": 0}),
}
arrays = {}
for name, cfg in cases.items():
    sim = epmflow.Simulation(cfg)
    sim.advance(400 if name == "team" else 4000)
    if name == "team" and available_cores() >= 2 and fftw_parallel() is not None:
        assert isinstance(sim.stepper("dense")._update, TeamUpdate)
    steps = {s.name: s.steps for s in sim.steppers}
    print(name, steps)
    for key, value in whole_state(sim).items():
        arrays[f"{name}/{key}"] = np.asarray(repr(value) if key == "rng" else value)
    for part, saved in sim.snapshot().parts.items():  # (the steppers' own state as well)
        for key, value in saved.items():
            arrays[f"{name}/{part}.{key}"] = np.asarray(value)
np.savez(out, **arrays)
"""


def _run_child(out: Path, cache: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache),
           "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run([sys.executable, "-c", CHILD, str(out)], env=env,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


@pytest.mark.slow
def test_compiled_and_cached_kernels_give_the_same_bits(tmp_path):
    """A process that compiles its kernels (empty NUMBA_CACHE_DIR) and one that loads them
    from the cache the first one filled run the same three cases (shear rate, creep, a
    channel; 4000 steps each, automatic paths) to the same whole state, bit for bit.

    Before the fix they differed in the last bit of the running sum of sigma_xx and the
    thinned segment's mean (``_bound_pass``'s sum: its own compiled copy, run by the
    compiling process, and the copy inside its callers' cached code, run by the loading one,
    added the vector lanes in different orders). A full cold compile: minutes."""
    cache = tmp_path / "numba"
    _run_child(tmp_path / "compiled.npz", cache)
    _run_child(tmp_path / "cached.npz", cache)
    a = np.load(tmp_path / "compiled.npz")
    b = np.load(tmp_path / "cached.npz")
    assert sorted(a.files) == sorted(b.files)
    differ = [k for k in a.files
              if a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()]
    assert not differ, f"compiled and cached kernels differ in: {differ}"


PROBE = r"""
import sys
import epmflow
from epmflow.steppers.thinned import segment

cfg = epmflow.default_config().replace(lattice={"lx": 16, "ly": 16}, convection={"enabled": False},
                                       run={"t_end": 5.0, "progress": False,
                                            "auto_after_updates": 0})  # (thinned at once)
sim = epmflow.Simulation(cfg)
if sys.argv[1] == "fill":
    sim.advance(500)  # (compiles or loads the thinned kernels: the cache is warm after it)
else:  # before any step: the callee's own compiled code is loaded, from the cache
    print(len(segment._bound_pass.signatures), sum(segment._bound_pass.stats.cache_hits.values()))
"""


def test_a_loading_process_loads_the_callees_own_code_first(tmp_path):
    """The fix's mechanism, fast: a process whose cache is warm holds ``_bound_pass``'s
    own compiled code as soon as a Simulation is built, before a step (so the thinned kernel,
    loaded later, calls it rather than its copy); before, only the kernels Python calls were
    loaded. (Two short processes on the default cache.)"""
    env = {**os.environ}
    for mode in ("fill", "probe"):
        res = subprocess.run([sys.executable, "-c", PROBE, mode], env=env,
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
    n_sigs, hits = (int(v) for v in res.stdout.split())
    assert n_sigs >= 1 and hits >= 1, res.stdout


def test_every_module_with_kernels_is_preloaded():
    """``KERNEL_MODULES`` names every module of the package that defines a kernel at module
    level: a kernel module added later but left out of the list would round differently
    again when loaded from the cache (its callees' copies), and no other test would say so."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import epmflow
    from epmflow.kernel_cache import KERNEL_MODULES

    defining = set()
    for info in pkgutil.walk_packages(epmflow.__path__, "epmflow."):
        module = importlib.import_module(info.name)
        if any(isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == info.name
               for obj in vars(module).values()):
            defining.add(info.name)
    assert defining == set(KERNEL_MODULES)


SOURCES_PROBE = r"""
from epmflow import kernel_cache
from epmflow.ledger import drift_energy
from epmflow.threaded import _job

loaded = kernel_cache.load_cached_kernels()
drift_energy(1.0, 0.1, 0.2, 0.0, 0.01, 1.0, 2.0)  # (compiled, or loaded from the cache)
print(loaded, sum(drift_energy.stats.cache_hits.values()),
      sum(drift_energy.stats.cache_misses.values()), _job().cache_hits)
"""


def test_a_cache_filled_from_other_kernel_sources_is_compiled_again(tmp_path):
    """numba invalidates a cached kernel only when its own file changes, so a caller's cached
    code would keep an edited callee of another file linked in (seen: the thinned kernel ran
    the segment module's old code after an edit of that module alone). The kernel cache keeps
    the digest of all kernel sources beside it; another digest (an edit) empties every index
    before anything loads. Three processes on a new cache: compile, load, and compile again
    after the digest was changed."""
    from epmflow.kernel_cache import STAMP_NAME, sources_digest

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}

    def probe():
        res = subprocess.run([sys.executable, "-c", SOURCES_PROBE], env=env,
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
        return tuple(int(v) for v in res.stdout.split())

    loaded, hits, misses, job_hits = probe()
    assert (loaded, hits, misses, job_hits) == (0, 0, 1, 0)  # a new cache: compiled
    (stamp,) = (tmp_path / "numba").rglob(STAMP_NAME)
    assert stamp.read_text().strip() == sources_digest()
    loaded, hits, misses, job_hits = probe()
    assert loaded >= 1 and (hits, misses, job_hits) == (1, 0, 1)  # the same sources: loaded
    stamp.write_text("0" * 64 + "\n")  # as if a kernel module had changed since
    # compiled again, nothing stale loaded: the kernels, and the C callback of the threaded
    # update (epmflow.threaded; its stale object code rounded the team's sums differently)
    assert probe() == (0, 0, 1, 0)
    assert stamp.read_text().strip() == sources_digest()
