"""The GPU stepper (epmflow.steppers.gpu): the same dense step as the CPU path.

Everything but the last section runs the engine on NumPy (``ArrayEngine(sim, numpy)``, or
``EPMFLOW_GPU_XP=numpy`` for ``[run] backend = "gpu"``), which exercises the chunking, the
roll-backs, the prefix-sum switching and the host/device contract on any machine. The
reference is the CPU path's dense step (``sparse_max_plastic = 0``, ``event_driven = false``,
``thinned_max_plastic = 0``), without convection (the GPU stepper takes no step hooks).
The last section repeats the comparisons on a CUDA device and is skipped without CuPy or one.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import epmflow
from epmflow.dynamics import State, plastic_source
from epmflow.simulation import Simulation
from epmflow.steppers.gpu import XP_ENV, ArrayEngine, GpuEngine, array_module

ROOT = Path(__file__).resolve().parents[1]
DENSE = {"sparse_max_plastic": 0, "event_driven": False, "thinned_max_plastic": 0}
CASES = [("shear_rate", 16, 12, 1), ("shear_rate", 32, 32, 2),
         ("shear_stress", 16, 12, 1), ("shear_stress", 32, 32, 2)]


def config(protocol: str, lx: int, ly: int, refine: int, **run):
    loading = {"protocol": protocol}
    if protocol == "shear_rate":
        loading["shear_rate"] = 0.05
    else:
        loading["shear_stress"] = 0.5
    run_table = {"progress": False, "seed": 11, **DENSE, **run}
    return epmflow.default_config().replace(lattice={"lx": lx, "ly": ly, "refine": refine},
                                            loading=loading, run=run_table,
                                            convection={"enabled": False})


def flowing_state(cfg, mean_xy: float = 0.45, plastic: float = 0.2, seed: int = 5) -> State:
    """Stresses ~ N(0, 0.15) (xx) and N(mean_xy, 0.15) (xy), a fraction plastic, fresh clocks."""
    ly, lx = cfg.lattice.ly, cfg.lattice.lx
    rng = np.random.default_rng(seed)
    stress = np.stack([0.15 * rng.standard_normal((ly, lx)),
                       mean_xy + 0.15 * rng.standard_normal((ly, lx))])
    return State(stress=stress, plastic=(rng.random((ly, lx)) < plastic).astype(np.uint8),
                 clock=rng.standard_exponential((ly, lx)), line_displacement=np.zeros(ly),
                 row_shift=np.zeros(ly, dtype=np.int64))


def pair(cfg, state: State, **engine):
    """A CPU simulation and one stepped by the array engine on NumPy, from the same state and
    seed."""
    cpu = Simulation(cfg, state=state.copy())
    arr = Simulation(cfg, state=state.copy())
    arr.use_steppers(ArrayEngine(arr, np, **engine))
    return cpu, arr


def assert_same_trajectory(cpu: Simulation, other: Simulation, atol: float = 1e-12) -> None:
    other.sync_host()
    a, b = cpu.state, other.state
    assert b.step == a.step
    np.testing.assert_array_equal(b.plastic, a.plastic)
    np.testing.assert_allclose(b.stress, a.stress, rtol=0, atol=atol)
    np.testing.assert_allclose(b.clock, a.clock, rtol=0, atol=atol)
    np.testing.assert_allclose(other.totals, cpu.totals, rtol=atol, atol=atol)
    assert b.strain == pytest.approx(a.strain, rel=atol, abs=atol)
    assert int(other.pool.cursor[0]) == int(cpu.pool.cursor[0])
    assert other.n_plastic == cpu.n_plastic == int(a.plastic.sum())


def chunks(sim: Simulation, sizes=(1, 49, 150, 200)) -> int:
    return sum(sim.advance(n) for n in sizes)


# -- the array engine on NumPy against the CPU path -----------------------------------------
@pytest.mark.parametrize(("protocol", "lx", "ly", "refine"), CASES)
def test_array_engine_matches_the_cpu_step(protocol, lx, ly, refine):
    cfg = config(protocol, lx, ly, refine)
    cpu, arr = pair(cfg, flowing_state(cfg))
    start = int(cpu.pool.cursor[0])
    assert chunks(cpu) == chunks(arr) == 400
    assert_same_trajectory(cpu, arr)
    # a flowing state: many switches, plastic blocks left, the strain moved
    assert int(cpu.pool.cursor[0]) - start > 150
    assert 0 < cpu.n_plastic < lx * ly
    assert cpu.totals[0] == arr.totals[0] == 400.0
    if protocol == "shear_rate":  # imposed: strain = steps * dt * rate exactly as the CPU sums it
        assert arr.state.strain == cpu.state.strain
    else:
        assert arr.state.strain > 0


@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_pool_refills_and_rollbacks_consume_the_generator_like_the_cpu(protocol):
    """dt = 0.1 and high stresses: several refills in 1000 steps. Chunks forced to the whole
    call run past the refill points and are rolled back; the generator ends in the same
    state and the pool holds the same values as on the CPU."""
    cfg = config(protocol, 16, 12, 2, dt=0.1)
    cpu, arr = pair(cfg, flowing_state(cfg, mean_xy=0.8, plastic=0.3))
    arr.stepper("gpu")._chunk_length = lambda room, left: left  # always the whole call
    sizes = (1, 50, 333, 616)
    assert chunks(cpu, sizes) == chunks(arr, sizes) == 1000
    assert_same_trajectory(cpu, arr, atol=1e-11)
    assert arr.stepper("gpu").refills >= 2
    assert arr.stepper("gpu").rollbacks >= 1
    assert arr.rng.bit_generator.state == cpu.rng.bit_generator.state
    np.testing.assert_array_equal(arr.pool.remaining, cpu.pool.remaining)


def test_chunking_and_rollbacks_do_not_change_a_bit():
    """Same seed, same result: one step per chunk, the adaptive chunks and forced roll-backs
    give bitwise the same trajectory."""
    cfg = config("shear_stress", 16, 12, 2, dt=0.1)
    state = flowing_state(cfg, mean_xy=0.8, plastic=0.3)
    runs = []
    for max_chunk, force in ((1, False), (256, False), (10**6, True)):
        sim = Simulation(cfg, state=state.copy())
        engine = ArrayEngine(sim, np, max_chunk=max_chunk)
        sim.use_steppers(engine)
        if force:
            engine._chunk_length = lambda room, left: left
        chunks(sim, (7, 300, 293))
        sim.sync_host()
        runs.append((sim.state.copy(), sim.totals.copy(), sim.state.strain,
                     int(sim.pool.cursor[0]), engine))
    assert runs[0][4].rollbacks == 0 and runs[2][4].rollbacks >= 1
    for st, stats, strain, cursor, _ in runs[1:]:
        np.testing.assert_array_equal(st.stress, runs[0][0].stress)
        np.testing.assert_array_equal(st.clock, runs[0][0].clock)
        np.testing.assert_array_equal(st.plastic, runs[0][0].plastic)
        np.testing.assert_array_equal(stats, runs[0][1])
        assert strain == runs[0][2] and cursor == runs[0][3]


def test_sync_host_copies_in_place_and_the_cpu_path_can_take_over():
    cfg = config("shear_rate", 16, 12, 2)
    state = flowing_state(cfg)
    cpu, arr = pair(cfg, state)
    views = (arr.state.stress, arr.state.plastic, arr.state.clock, arr.propagator.buffer)
    arr.advance(120)
    cpu.advance(120)
    # the host fields are stale until sync_host; the scalars are current
    np.testing.assert_array_equal(arr.state.stress, state.stress)
    assert arr.state.step == 120 and int(arr.pool.cursor[0]) == int(cpu.pool.cursor[0])
    arr.sync_host()
    now = (arr.state.stress, arr.state.plastic, arr.state.clock, arr.propagator.buffer)
    assert all(a is b for a, b in zip(views, now, strict=True))  # the same objects
    assert not np.array_equal(arr.state.stress, state.stress)
    buf = np.zeros_like(arr.propagator.buffer)
    plastic_source(arr.state.stress, arr.state.plastic, 1.0, buf)
    np.testing.assert_array_equal(arr.propagator.buffer, buf)  # the next step's source
    # hand over to the CPU path: it continues the same trajectory
    arr.use_steppers("dense")
    arr.advance(80)
    cpu.advance(80)
    assert_same_trajectory(cpu, arr)


def test_host_changes_are_picked_up():
    """Scalars are read from the host at every call (a resume sets sim.totals after building
    the Simulation); fields after upload()."""
    cfg = config("shear_stress", 16, 12, 1)
    cpu, arr = pair(cfg, flowing_state(cfg))
    cpu.advance(50)
    arr.advance(50)
    arr.sync_host()
    for sim in (cpu, arr):
        sim.totals[:] = np.arange(1.0, sim.totals.size + 1.0)
        sim.state.strain = 0.25
        sim.state.stress[1, 3, 4] += 0.7  # kick one block
        sim.state.plastic[0, :4] = 1
        sim.refresh_source()
    arr.stepper("gpu").upload()
    cpu.advance(150)
    arr.advance(150)
    assert_same_trajectory(cpu, arr)
    assert cpu.totals[0] == 151.0


def test_interrupted_takes_no_step():
    cfg = config("shear_rate", 16, 12, 1)
    _, arr = pair(cfg, flowing_state(cfg))
    arr.interrupted = True
    assert arr.advance(10) == 0
    assert arr.state.step == 0 and arr.totals[0] == 0.0


# -- the fused path's plumbing on a NumPy stand-in for CuPy ---------------------------------
def _parse(params: str):
    out = []
    for p in params.split(","):
        words = p.split()
        raw = words[0] == "raw"
        out.append((raw, np.dtype(words[-2]), words[-1]))
    return out


def _k_multiply(v):
    a, b = v["a"].copy(), v["b"].copy()
    v["a"][...] = v["g0"] * a + v["g1"] * b
    v["b"][...] = v["g1"] * a + v["g2"] * b


def _k_update(v):
    is_pl = v["plastic"] != 0
    s0, s1 = v["sxx"].copy(), v["sxy"].copy()
    mag = np.sqrt(s0 * s0 + s1 * s1)
    arg = np.where(is_pl, (v["sigma_uy"] - mag) * v["inv_x_res"],
                   (mag - v["sigma_y"]) * v["inv_x_loc"])
    active = (is_pl | (mag > v["sigma_uy"])) & (v["inert"] == 0)
    rate = np.where(active, np.exp(np.fmin(np.fmax(arg, -708.0), 709.0)), 0.0)
    c = v["clk"] - rate * v["dt_over_tau"]
    v["clk"][...] = c
    v["mask"][...] = c <= 0.0
    u = s0 + v["dt"] * (v["ext_xx"] + v["gxx"])
    w = s1 + v["dt"] * (v["ext_xy"] + v["gxy"])
    v["sxx"][...] = u
    v["sxy"][...] = w
    v["wxx"][...] = np.where(is_pl, u * v["inv_tau"], 0.0)
    v["wxy"][...] = np.where(is_pl, w * v["inv_tau"], 0.0)


def _k_switch(v):
    m = v["mask"] != 0
    now = 1 - v["plastic"][m].astype(np.int64)
    v["plastic"][m] = now
    k = np.minimum(v["ints"][0] + v["rank"][m].astype(np.int64) - 1, v["pool_size"] - 1)
    v["clk"][m] = v["pool"][k]
    v["wxx"][m] = np.where(now == 1, v["sxx"][m] * v["inv_tau"], 0.0)
    v["wxy"][m] = np.where(now == 1, v["sxy"][m] * v["inv_tau"], 0.0)
    v["ints"][1] += int(np.sum(2 * now - 1))


def _c_to_python(src: str) -> str:
    """The generated finish kernel's C (:data:`epmflow.steppers.gpu._FINISH_SRC`) as Python:
    declarations, casts and semicolons dropped, ``if (c) s`` and ``c ? a : b`` translated."""
    out = []
    for line in src.strip().splitlines():
        line = re.sub(r"^const (long long|double) ", "", line.strip()).rstrip(";")
        line = line.replace("(long long)", "")
        line = re.sub(r"\(double\)(\w+\[\d+\])", r"float(\1)", line)
        line = re.sub(r"\((\w+) \? (.+) : (.+)\)", r"(\2 if \1 else \3)", line)
        m = re.fullmatch(r"if \((.+)\) (.+)", line)
        out.append(f"if {m.group(1)}: {m.group(2)}" if m else line)
    return "\n".join(out)


def _k_finish(v):
    """Runs the kernel's generated source itself (translated), so that the test checks the
    CUDA text the GPU compiles: the strain law and one term per ledger sum."""
    from epmflow.steppers.gpu import _FINISH_SRC

    exec(_c_to_python(_FINISH_SRC), {}, dict(v))  # noqa: S102


_EMULATED = {"epmflow_multiply_2x2": _k_multiply, "epmflow_euler_update": _k_update,
             "epmflow_switch": _k_switch, "epmflow_finish_step": _k_finish}


class _FakeElementwiseKernel:
    """Checks a call against the kernel's declared parameters (count, dtypes, shapes, size)
    and runs a NumPy rendering of its body."""

    def __init__(self, in_params, out_params, body, name):
        self.params = _parse(in_params) + _parse(out_params)
        self.n_out = len(_parse(out_params))
        self.run = _EMULATED[name]

    def __call__(self, *args, size=None):
        assert len(args) == len(self.params)
        shapes = set()
        for (raw, dtype, name), a in zip(self.params, args, strict=True):
            if isinstance(a, np.ndarray):
                assert a.dtype == dtype, (name, a.dtype, dtype)
                if not raw:
                    shapes.add(a.shape)
            else:
                assert not raw and np.ndim(a) == 0, name
                assert isinstance(a, float if dtype.kind == "f" else int), (name, a)
        assert len(shapes) == 1 or (not shapes and size is not None)
        for (_, _, name), a in zip(self.params[-self.n_out:], args[-self.n_out:],
                                     strict=True):
            assert isinstance(a, np.ndarray) and a.flags.writeable, name
        self.run({name: a for (_, _, name), a in zip(self.params, args, strict=True)})


class _FakeReductionKernel:
    def __init__(self, in_params, out_params, map_expr, reduce_expr, post, identity, name):
        assert name == "epmflow_plastic_sum"

    def __call__(self, p, s):
        assert p.dtype == np.uint8 and s.dtype == np.float64 and p.shape == s.shape
        return np.asarray(np.sum(np.where(p != 0, s, 0.0)))


def fake_cupy():
    import types

    mod = types.ModuleType("fake_cupy")
    for name in ("array", "asarray", "where", "zeros", "empty_like", "copyto", "cumsum",
                 "fft", "sqrt", "exp", "clip", "sum"):
        setattr(mod, name, getattr(np, name))
    mod.asnumpy = np.array
    mod.ElementwiseKernel = _FakeElementwiseKernel
    mod.ReductionKernel = _FakeReductionKernel
    return mod


@pytest.mark.parametrize(("protocol", "lx", "ly", "refine"), CASES[:2] + CASES[3:])
def test_fused_path_plumbing_matches_the_cpu_step(protocol, lx, ly, refine):
    """The fused path (kernel arguments, their order, raw and sized launches, the prefix sum
    and the per-step scalars) with NumPy renderings of the CUDA bodies: the CPU trajectory."""
    cfg = config(protocol, lx, ly, refine)
    cpu = Simulation(cfg, state=flowing_state(cfg))
    sim = Simulation(cfg, state=flowing_state(cfg))
    sim.use_steppers(ArrayEngine(sim, fake_cupy()))
    assert sim.stepper("gpu").fused
    assert chunks(cpu) == chunks(sim) == 400
    assert_same_trajectory(cpu, sim)


def assert_refills_and_rollbacks_like_the_cpu(cpu, sim, atol):
    """Chunks that run past the pool's reserve (the chunk length forced to the whole
    request): the engine refills and rolls back, and still follows the CPU trajectory."""
    engine = sim.stepper("gpu")
    engine._chunk_length = lambda room, left: left
    sizes = (1, 50, 333, 616)
    assert chunks(cpu, sizes) == chunks(sim, sizes) == 1000
    assert_same_trajectory(cpu, sim, atol=atol)
    assert engine.refills >= 2 and engine.rollbacks >= 1
    assert sim.rng.bit_generator.state == cpu.rng.bit_generator.state


def test_fused_path_plumbing_refills_and_rolls_back_like_the_cpu():
    cfg = config("shear_rate", 16, 12, 2, dt=0.1)
    state = flowing_state(cfg, mean_xy=0.8, plastic=0.3)
    cpu = Simulation(cfg, state=state.copy())
    sim = Simulation(cfg, state=state.copy())
    sim.use_steppers(ArrayEngine(sim, fake_cupy()))
    assert_refills_and_rollbacks_like_the_cpu(cpu, sim, atol=1e-11)


# -- whole runs through [run] backend = "gpu" ----------------------------------------------
def run_config(protocol: str, backend: str, **run):
    loading = ({"protocol": "shear_rate", "shear_rate": 0.2} if protocol == "shear_rate"
               else {"protocol": "shear_stress", "shear_stress": 0.7})
    table = {"t_end": 6.0, "record_interval": 0.5, "snapshots": True, "progress": False,
             "seed": 3, "backend": backend, **DENSE, **run}
    return epmflow.default_config().replace(lattice={"lx": 16, "ly": 12, "refine": 2},
                                            loading=loading, run=table,
                                            convection={"enabled": False})


@pytest.fixture
def numpy_gpu(monkeypatch):
    monkeypatch.setenv(XP_ENV, "numpy")


PER_ROW_YIELDS = {"yield_count", "yield_angle_mean", "yield_angle_std"}  # CPU steppers only


def assert_same_dataset(a, b, rtol=1e-12, atol=1e-12):
    """``b`` (GPU) records the series of ``a`` (CPU); only ``a`` has the per-row yields."""
    assert set(a.data_vars) - set(b.data_vars) == PER_ROW_YIELDS
    assert set(b.data_vars) <= set(a.data_vars)
    np.testing.assert_array_equal(a.time.values, b.time.values)
    for name in b.data_vars:
        np.testing.assert_allclose(b[name].values, a[name].values, rtol=rtol, atol=atol,
                                   err_msg=name)
    for key in ("steps_total", "time_final"):
        assert a.attrs[key] == b.attrs[key]
    assert b.attrs["strain_final"] == pytest.approx(a.attrs["strain_final"], rel=rtol)


@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_simulate_on_the_gpu_backend_records_the_cpu_series(protocol, numpy_gpu):
    ref = epmflow.simulate(run_config(protocol, "cpu"))
    gpu = epmflow.simulate(run_config(protocol, "gpu"))
    assert ref.sizes["time"] == gpu.sizes["time"] == 12
    assert {"strain", "mean_stress_xy", "plastic_fraction", "stress_xy"} <= set(gpu.data_vars)
    assert_same_dataset(ref, gpu)
    np.testing.assert_array_equal(gpu.plastic.values, ref.plastic.values)
    assert 0 < gpu.plastic_fraction.values[-1] < 1  # it flows
    if protocol == "shear_rate":
        assert gpu.attrs["strain_final"] == pytest.approx(6.0 * 0.2, rel=1e-12)
    else:  # creep: the mean stress is kept by G(0) = 0
        np.testing.assert_allclose(gpu.mean_stress_xy.values, 0.7, rtol=1e-12)


def test_checkpoint_and_resume_on_the_gpu_backend_equal_one_cpu_run(tmp_path, numpy_gpu):
    ref = epmflow.simulate(run_config("shear_stress", "cpu"))
    ck = tmp_path / "ck.nc"
    epmflow.simulate(run_config("shear_stress", "gpu", t_end=2.5), checkpoint=ck)
    resumed = epmflow.resume(ck, t_end=6.0)
    assert resumed.attrs["steps_total"] == 600
    assert_same_dataset(ref, resumed)


def test_the_gpu_backend_is_selected_by_the_config(numpy_gpu):
    sim = Simulation(run_config("shear_rate", "gpu"))
    engine = sim.stepper("gpu")
    assert [s.name for s in sim.steppers] == ["gpu"]
    assert isinstance(engine, GpuEngine) and engine.xp is np and not engine.fused
    assert sim.advance(5) == 5 and sim.totals[0] == 5.0


def test_refuses_the_channel(numpy_gpu):
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 16, "ly": 8}, run={"backend": "gpu", "progress": False})
    with pytest.raises(ValueError, match="periodic geometry"):
        Simulation(cfg)


def test_array_module_selection(monkeypatch):
    assert array_module("numpy") is np
    monkeypatch.setenv(XP_ENV, "NumPy")
    assert array_module() is np
    with pytest.raises(ValueError, match=XP_ENV):
        array_module("torch")
    with pytest.raises(ValueError, match="CuPy"):
        ArrayEngine(Simulation(config("shear_rate", 8, 8, 1)), np, fused=True)


def _cuda_available() -> bool:
    try:
        import cupy

        return cupy.cuda.runtime.getDeviceCount() > 0
    except Exception:
        return False


@pytest.mark.skipif(_cuda_available(), reason="CUDA is available here")
def test_without_cupy_the_gpu_backend_says_how_to_install(monkeypatch):
    monkeypatch.delenv(XP_ENV, raising=False)
    with pytest.raises(RuntimeError, match=r"pip install -e \"\.\[gpu\]\""):
        Simulation(run_config("shear_rate", "gpu"))


@pytest.mark.skipif(_cuda_available(), reason="CUDA is available here")
def test_benchmark_exits_cleanly_without_a_gpu():
    env = {k: v for k, v in os.environ.items() if k != XP_ENV}
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_gpu.py")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "no CUDA GPU" in out.stdout


def test_benchmark_table_on_numpy():
    """The benchmark's code path, on the NumPy engine at a small size."""
    env = dict(os.environ, **{XP_ENV: "numpy"})
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_gpu.py"),
                          "--sizes", "32", "--gpu-steps", "20", "--cpu-steps", "5",
                          "--gpu-seconds", "0.2"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.strip().startswith("32")]
    assert len(lines) == 2 and {ln.split()[1] for ln in lines} == {"cpu", "numpy"}


# -- on a CUDA device -------------------------------------------------------------------
@pytest.fixture
def cupy():
    cp = pytest.importorskip("cupy")
    if not _cuda_available():
        pytest.skip("no CUDA device")
    return cp


def gpu_pair(cfg, state, cp, fused=True):
    cpu = Simulation(cfg, state=state.copy())
    gpu = Simulation(cfg, state=state.copy())
    gpu.use_steppers(GpuEngine(gpu, xp=cp, fused=fused))
    return cpu, gpu


@pytest.mark.parametrize(("protocol", "lx", "ly", "refine"), CASES)
@pytest.mark.parametrize("fused", [True, False])
def test_gpu_matches_the_cpu_step(cupy, protocol, lx, ly, refine, fused):
    cfg = config(protocol, lx, ly, refine)
    cpu, gpu = gpu_pair(cfg, flowing_state(cfg), cupy, fused)
    assert chunks(cpu) == chunks(gpu) == 400
    assert_same_trajectory(cpu, gpu, atol=1e-11)  # cuFFT, CUDA exp/sqrt, tree sums, FMA


@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_gpu_refills_and_rollbacks(cupy, protocol):
    cfg = config(protocol, 16, 12, 2, dt=0.1)
    cpu, gpu = gpu_pair(cfg, flowing_state(cfg, mean_xy=0.8, plastic=0.3), cupy)
    assert_refills_and_rollbacks_like_the_cpu(cpu, gpu, atol=1e-10)


def test_gpu_fused_equals_generic_and_same_seed_same_result(cupy):
    cfg = config("shear_stress", 64, 48, 2)
    state = flowing_state(cfg)
    sims = []
    for fused in (True, True, False):
        sim = Simulation(cfg, state=state.copy())
        sim.use_steppers(GpuEngine(sim, xp=cupy, fused=fused))
        chunks(sim, (3, 300, 197))
        sim.sync_host()
        sims.append(sim)
    a, b, g = sims
    np.testing.assert_array_equal(b.state.stress, a.state.stress)  # bitwise reproducible
    np.testing.assert_array_equal(b.state.clock, a.state.clock)
    np.testing.assert_array_equal(b.totals, a.totals)
    np.testing.assert_array_equal(g.state.plastic, a.state.plastic)
    np.testing.assert_allclose(g.state.stress, a.state.stress, rtol=0, atol=1e-12)
    assert int(g.pool.cursor[0]) == int(a.pool.cursor[0])


@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_gpu_simulate_records_the_cpu_series(cupy, protocol, monkeypatch):
    monkeypatch.delenv(XP_ENV, raising=False)
    ref = epmflow.simulate(run_config(protocol, "cpu"))
    gpu = epmflow.simulate(run_config(protocol, "gpu"))
    assert_same_dataset(ref, gpu, rtol=1e-10, atol=1e-10)
