r"""The dense periodic step on an array module: CuPy on a GPU (``[run] backend = "gpu"``), or
NumPy, which runs the same logic on the CPU for testing.

What it computes
----------------
Exactly the step of :func:`epmflow.dynamics.euler_update` as the dense stepper
(:mod:`epmflow.steppers.dense`) takes it, for the periodic geometry without step hooks
(simple shear at imposed rate or stress, start-up, relaxation, oscillatory shear), under the
drive the protocol gives for each stretch of steps:

1. the plastic source ``s = n sigma / tau`` and the rate ``l`` (elastic block) or ``e``
   (plastic block) at the start-of-step stress (``Theta`` strict, inert blocks never switch,
   the exponent clamped to [-708, 709] as :func:`epmflow.dynamics.vexp` does);
2. ``clock -= rate dt / tau``;
3. ``sigma += dt (Sigma_ext_dot + G * s)``, ``G * s`` by ``rfft2``/``irfft2`` with the
   propagator's multipliers ``full_multipliers[:, :, :lx // 2 + 1] / (lx ly)`` (unnormalised
   inverse, as the CPU path);
4. every block whose clock is ``<= 0`` switches ``n <- 1 - n`` and takes a fresh clock from
   the run's :class:`~epmflow.dynamics.ExponentialPool`: the ``r``-th switching block in
   raster order (``r`` from an inclusive prefix sum over the switching mask) takes
   ``pool.values[cursor + r - 1]``, and the cursor moves by the number of switches;
5. the step's close, as :func:`epmflow.ledger.close_step` does it on the CPU: the running
   sums (:data:`~epmflow.ledger.SUMS`; their device expressions are :data:`DEVICE_SUMS`, one
   per sum, checked against :data:`~epmflow.ledger.SUMS` when the module is imported), the
   strain by the drive's law (:data:`epmflow.drive.STRAIN_RATE_C`), the step 1. The device
   keeps them during a call; on return :func:`epmflow.ledger.take_device_close` writes them
   into the run's ledger.

So the GPU and CPU trajectories agree up to floating-point round-off (FFT, ``exp``, ``sqrt``
and the order of the lattice sums): same switches, same pool values, same generator use.
It always takes the *dense* step (with ``backend = "gpu"`` it is the only stepper): the exact
reference is the CPU run with ``sparse_max_plastic = 0``, ``thinned_max_plastic = 0`` and
``event_driven = false`` (sparse steps agree with it up to round-off as well, thinned segments
and event-driven jumps only in law). The per-row sums of ``sim.work`` and the yield angles of
``sim.ledger`` (read by step hooks only) are not maintained.

The pool and the generator
--------------------------
The pool stays on the host; its values are uploaded once and again after every refill, and
the cursor lives on the device during a call of :meth:`ArrayEngine.advance`. The CPU path
refills (``pool.ensure()``) before a step when fewer than ``pool.reserve`` values remain; to
keep the generator's use identical without a device-to-host copy per step, the engine runs
*chunks* of steps: the device counts the steps whose starting cursor leaves at least
``reserve`` values (the steps the CPU would take without a refill), and when a chunk runs past
that point the chunk is rolled back to its snapshot and re-run up to it, the host refills, and
the run goes on. A refill therefore never happens inside a step nor at another step than on the
CPU. Chunk lengths follow the measured consumption, so roll-backs are rare.

Host state contract
-------------------
* Between calls, the big fields (stress, plastic state, clocks, plastic source) live on the
  device; ``sim.state.stress``, ``.plastic``, ``.clock`` and ``sim.propagator.buffer`` are
  current only after :meth:`ArrayEngine.sync_host` (``sim.sync_host()``), which copies them
  *in place* (other code holds views of those arrays). Recorders and checkpoints call it.
* The scalars are current on the host whenever :meth:`advance` returns (``sim.totals``,
  ``sim.state.strain``, ``sim.state.step``, ``sim.n_plastic``, ``sim.pool.cursor``) and are
  *read from the host* at the start of every call, so host-side changes to them (a resume
  setting ``sim.totals``) are picked up.
* The fields are uploaded when the engine is built (a resumed Simulation is built from the
  restored state, so that is enough); code that changes the host fields between calls must
  call :meth:`ArrayEngine.upload` afterwards. A pool whose cursor was moved on the host is
  re-uploaded automatically.

Selecting the array module
--------------------------
``GpuEngine(sim)`` (what ``[run] backend = "gpu"`` builds) uses CuPy, unless the environment
variable ``EPMFLOW_GPU_XP`` is ``numpy``: then the same chunked, prefix-sum logic runs on NumPy
arrays (for tests and for checking a configuration on a machine without a GPU). On CuPy the
elementwise work runs in a few fused kernels (``fused=True``, the default there);
``fused=False`` runs the array-expression path that NumPy runs, on the GPU.

The engine does no I/O and no logging.
"""

from __future__ import annotations

import os
from types import ModuleType
from typing import Any

import numpy as np

from ..config import ConfigError
from ..drive import STRAIN_RATE_C, Drive
from ..hooks.base import takes
from ..ledger import SUMS, take_device_close
from .base import Stepper

__all__ = ["XP_ENV", "array_module", "ArrayEngine", "GpuEngine", "BackendUnavailable",
           "DEVICE_SUMS"]

N_TOTALS = len(SUMS)

DEVICE_SUMS: dict[str, str] = {
    "steps": "1.0",
    "stress_xx": "sums[0] * inv_n",
    "stress_xy": "sums[1] * inv_n",
    "plastic_fraction": "(double)ints[1] * inv_n",
    "plastic_rate": "pl_rate",
    "elastic_energy": "sums[2] * inv_n * 0.5 * inv_mu",
}
"""Each running sum's increment per step on the device, as a C expression of the step's
lattice sums ``sums = (sum sigma_xx, sum sigma_xy, sum |sigma|^2)``, the plastic count
``ints[1]`` after the switches and the plastic rate ``pl_rate`` (the terms of
:func:`epmflow.ledger.close_step`)."""
if list(DEVICE_SUMS) != list(SUMS):  # pragma: no cover - a guard for a new running sum
    raise ImportError("epmflow.steppers.gpu.DEVICE_SUMS must list the ledger's sums "
                      f"{SUMS} in order: add the new one")

XP_ENV = "EPMFLOW_GPU_XP"
"""Environment variable naming the array module of :class:`GpuEngine` (``cupy``/``numpy``)."""

_INSTALL_HINT = ('run.backend: "gpu" needs CuPy and a CUDA device: pip install -e ".[gpu]" '
                 f"(or set {XP_ENV}=numpy to run the same step with NumPy on the CPU)")


class BackendUnavailable(ConfigError, RuntimeError):
    """``run.backend = "gpu"`` where CuPy or a CUDA device is missing (one line, raised when
    the simulation is built, before the first step; the CLI exits with status 2)."""


def array_module(name: str | None = None) -> ModuleType:
    """The array module for the GPU engine.

    Parameters
    ----------
    name
        ``"cupy"`` or ``"numpy"``; by default the environment variable ``EPMFLOW_GPU_XP``,
        else ``"cupy"``.

    Raises
    ------
    ValueError
        For another name.
    BackendUnavailable
        (a RuntimeError and a :class:`~epmflow.config.ConfigError`) When CuPy does not
        import or sees no CUDA device.
    """
    name = (name or os.environ.get(XP_ENV) or "cupy").strip().lower()
    if name == "numpy":
        return np
    if name != "cupy":
        raise ValueError(f"{XP_ENV} must be 'cupy' or 'numpy' (got {name!r})")
    try:
        import cupy
    except ImportError as exc:
        raise BackendUnavailable(_INSTALL_HINT) from exc
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except Exception as exc:  # CUDARuntimeError without a driver
        raise BackendUnavailable(f"{_INSTALL_HINT}; CUDA reports: "
                                 f"{str(exc).splitlines()[0] if str(exc) else exc!r}") from exc
    if count < 1:
        raise BackendUnavailable(f"{_INSTALL_HINT}; no CUDA device is visible")
    return cupy


def _check_supported(sim) -> None:
    prot = sim.protocol
    if sim.sites is not None:
        raise ConfigError('run.backend: "gpu" takes a uniform material; [material] rows or '
                          'sites need backend = "cpu"')
    if getattr(prot, "geometry", None) != "periodic" or not takes(ArrayEngine.provides,
                                                                   prot.hook_types()):
        raise ConfigError(f'run.backend: "gpu" supports the periodic geometry without step '
                          f"hooks (simple shear without convection); protocol {prot.name!r} "
                          f"(geometry {getattr(prot, 'geometry', None)!r}"
                          f"{', convection' if prot.has_step_hooks() else ''}) needs "
                          f'backend = "cpu" (or convection.enabled = false)')
    if getattr(sim.propagator, "full_multipliers", None) is None:
        raise ValueError('run.backend = "gpu" needs a periodic propagator with '
                         "full_multipliers")
    if sim.pool.reserve < sim.state.plastic.size:
        raise ValueError("the pool's reserve must cover one lattice of switches")


# -- fused CuPy kernels -------------------------------------------------------------------
# Built on first use. Each has an array-expression equivalent in ArrayEngine._step_generic.

_CUPY_KERNELS: dict[int, dict[str, Any]] = {}

_MULTIPLY_SRC = """
const complex<double> x = a;
const complex<double> y = b;
a = g0 * x + g1 * y;
b = g1 * x + g2 * y;
"""

_UPDATE_SRC = """
const bool is_pl = plastic != 0;
const double s0 = sxx;
const double s1 = sxy;
const double mag = sqrt(s0 * s0 + s1 * s1);
const double arg = is_pl ? (sigma_uy - mag) * inv_x_res : (mag - sigma_y) * inv_x_loc;
const bool active = (is_pl || mag > sigma_uy) && inert == 0;
const double rate = active ? exp(fmin(fmax(arg, -708.0), 709.0)) : 0.0;
const double c = clk - rate * dt_over_tau;
clk = c;
mask = c <= 0.0 ? 1 : 0;
const double u = s0 + dt * (ext_xx + gxx);
const double v = s1 + dt * (ext_xy + gxy);
sxx = u;
sxy = v;
wxx = is_pl ? u * inv_tau : 0.0;
wxy = is_pl ? v * inv_tau : 0.0;
"""

_SWITCH_SRC = """
if (mask != 0) {
    const int now_pl = 1 - (int)plastic;
    plastic = (unsigned char)now_pl;
    long long k = ints[0] + (long long)rank - 1;
    if (k > pool_size - 1) k = pool_size - 1;
    clk = pool[k];
    if (now_pl) {
        wxx = sxx * inv_tau;
        wxy = sxy * inv_tau;
        atomicAdd((unsigned long long int*)&ints[1], 1ULL);
    } else {
        wxx = 0.0;
        wxy = 0.0;
        atomicAdd((unsigned long long int*)&ints[1], 0xFFFFFFFFFFFFFFFFULL);
    }
}
"""

_FINISH_SRC = """
const long long c = ints[0];
if (pool_size - c >= reserve) ints[2] += 1;
ints[0] = c + (long long)rank[last];
const double pl_rate = pl[0] * inv_n * inv_tau * inv_mu;
""" + "".join(f"floats[{i}] += {DEVICE_SUMS[name]};\n" for i, name in enumerate(SUMS)) + \
    f"floats[{len(SUMS)}] += dt * {STRAIN_RATE_C};\n"


def _cupy_kernels(cp: ModuleType) -> dict[str, Any]:
    """The fused kernels, compiled by ``cp`` (CuPy) on first use."""
    kernels = _CUPY_KERNELS.get(id(cp))
    if kernels is None:
        kernels = _CUPY_KERNELS[id(cp)] = {}
        kernels["multiply"] = cp.ElementwiseKernel(
            "float64 g0, float64 g1, float64 g2", "complex128 a, complex128 b",
            _MULTIPLY_SRC, "epmflow_multiply_2x2")
        kernels["update"] = cp.ElementwiseKernel(
            "float64 gxx, float64 gxy, uint8 plastic, uint8 inert, float64 ext_xx, "
            "float64 ext_xy, float64 dt, float64 dt_over_tau, float64 inv_tau, "
            "float64 sigma_y, float64 sigma_uy, float64 inv_x_loc, float64 inv_x_res",
            "float64 sxx, float64 sxy, float64 clk, float64 wxx, float64 wxy, int32 mask",
            _UPDATE_SRC, "epmflow_euler_update")
        kernels["switch"] = cp.ElementwiseKernel(
            "int32 mask, int32 rank, float64 sxx, float64 sxy, raw float64 pool, "
            "int64 pool_size, float64 inv_tau",
            "uint8 plastic, float64 clk, float64 wxx, float64 wxy, raw int64 ints",
            _SWITCH_SRC, "epmflow_switch")
        kernels["finish"] = cp.ElementwiseKernel(
            "raw float64 sums, raw float64 pl, raw int32 rank, int64 last, int64 pool_size, "
            "int64 reserve, float64 inv_n, float64 inv_tau, float64 inv_mu, float64 dt, "
            "float64 imposed_rate, int32 imposed, float64 elastic_rate",
            "raw int64 ints, raw float64 floats",
            _FINISH_SRC, "epmflow_finish_step")
        kernels["plastic_sum"] = cp.ReductionKernel(
            "uint8 p, float64 s", "float64 y", "p != 0 ? s : 0.0", "a + b", "y = a", "0",
            "epmflow_plastic_sum")
    return kernels


class ArrayEngine(Stepper, register=False):
    """The dense periodic step on the arrays of ``xp`` (NumPy or CuPy), as a stepper (the
    registered one is :class:`GpuEngine`; this one is built by hand, e.g. for tests:
    ``sim.use_steppers(ArrayEngine(sim, numpy))``).

    Parameters
    ----------
    sim : epmflow.simulation.Simulation
        A periodic simulation without observer; its state is uploaded here.
    xp : module
        ``numpy`` or ``cupy``.
    fused : bool, optional
        Use the fused CuPy kernels (default: True on CuPy; NumPy has only the array-expression
        path).
    max_chunk : int
        Most steps between two device-to-host copies of the cursor (see the module docstring).

    Attributes
    ----------
    refills : int
        Pool refills done by this engine.
    rollbacks : int
        Chunks rolled back because they ran past a refill point.

    Raises
    ------
    ValueError
        For another geometry, a protocol with an observer (channel), or ``fused`` on NumPy.
    """

    name = "gpu"
    priority = 0
    keeps_row_sums = False

    def __init__(self, sim, xp: ModuleType = np, fused: bool | None = None,
                 max_chunk: int = 256):
        _check_supported(sim)
        super().__init__(sim)
        self.xp = xp
        self.is_numpy = xp is np
        self.fused = (not self.is_numpy) if fused is None else bool(fused)
        if self.fused and self.is_numpy:
            raise ValueError("fused kernels need CuPy")
        self.max_chunk = max(1, int(max_chunk))
        self.refills = 0
        self.rollbacks = 0
        ly, lx = sim.shape
        self.shape = (ly, lx)
        self.n_blocks = ly * lx
        if self.n_blocks >= 2**31:
            raise ValueError("the lattice must have fewer than 2**31 blocks")
        mult = sim.propagator.full_multipliers[:, :, : lx // 2 + 1] / float(lx * ly)
        self._mult = xp.asarray(np.ascontiguousarray(mult))  # (3, ly, lx // 2 + 1)
        self._inert = xp.asarray(np.ascontiguousarray(sim.inert, dtype=np.uint8))
        self._mask = xp.zeros((ly, lx), dtype=np.int32)
        self._rank = xp.zeros(ly * lx, dtype=np.int32)
        # device scalars: ints = [cursor, n_plastic, steps that needed no refill]
        self._ints = xp.zeros(3, dtype=np.int64)
        self._floats = xp.zeros(N_TOTALS + 1)  # running sums, then the strain
        self._per_step = None  # measured pool values used per step (chunk sizing)
        self._kernels = _cupy_kernels(xp) if self.fused else None
        self._inverse = self._inverse_fft()
        self._asnumpy = np.array if self.is_numpy else xp.asnumpy  # always a host copy
        self._snap = None
        self.upload()

    @classmethod
    def supports(cls, protocol, config) -> bool:
        return False  # built by hand; GpuEngine is the registered GPU stepper

    def wants(self, drive: Drive) -> bool:
        return True

    # -- host <-> device ------------------------------------------------------------------
    def upload(self) -> None:
        """Copy the host fields and the pool to the device (after a host-side change).

        ``stress`` (2, ly, lx), ``plastic`` (ly, lx) and ``clock`` (ly, lx) come from
        ``sim.state``; the plastic source ``n sigma / tau`` is recomputed from them exactly as
        :func:`epmflow.dynamics.plastic_source` does.
        """
        xp = self.xp
        sim = self.sim
        st = sim.state
        self._stress = xp.array(np.ascontiguousarray(st.stress, dtype=np.float64))
        self._plastic = xp.array(np.ascontiguousarray(st.plastic, dtype=np.uint8))
        self._clock = xp.array(np.ascontiguousarray(st.clock, dtype=np.float64))
        inv_tau = 1.0 / sim.material.tau
        self._src = xp.where(self._plastic != 0, self._stress * inv_tau, 0.0)
        self._upload_pool(sim)
        self._snap = None

    def _upload_pool(self, sim) -> None:
        self._pool = self.xp.array(sim.pool.values)  # a device copy
        self._pool_host = sim.pool.values
        self._pool_cursor = int(sim.pool.cursor[0])

    def sync_host(self) -> None:
        """Copy stress, plastic state, clocks and the plastic source (into
        ``sim.propagator.buffer``) back into the host arrays, in place; the pool cursor and
        the scalars are already current after :meth:`advance`."""
        sim = self.sim
        st = sim.state
        st.stress[...] = self._asnumpy(self._stress)
        st.plastic[...] = self._asnumpy(self._plastic)
        st.clock[...] = self._asnumpy(self._clock)
        sim.propagator.buffer[...] = self._asnumpy(self._src)

    # -- stepping -------------------------------------------------------------------------
    def advance(self, drive: Drive, max_steps: int) -> int:
        """Take up to ``max_steps`` dense steps under ``drive`` (fewer if
        ``sim.interrupted``).

        Returns the steps taken; the scalars (``sim.totals``, ``sim.state.strain`` and
        ``.step``, ``sim.n_plastic``, ``sim.pool.cursor``) are current on return.
        """
        sim = self.sim
        n_steps = int(max_steps)
        if n_steps <= 0 or sim.interrupted:
            return 0
        xp = self.xp
        pool = sim.pool
        if pool.values is not self._pool_host or int(pool.cursor[0]) != self._pool_cursor:
            self._upload_pool(sim)
        self._ints[...] = xp.asarray(np.array([pool.cursor[0], sim.n_plastic, 0],
                                              dtype=np.int64))
        self._floats[...] = xp.asarray(np.append(np.asarray(sim.totals, dtype=float),
                                                 float(sim.state.strain)))
        ctx = self._context(drive)
        done = 0
        while done < n_steps and not sim.interrupted:
            if pool.values.size - int(pool.cursor[0]) < pool.reserve:
                pool.ensure()  # the refill the CPU path does before this step
                self.refills += 1
                self._upload_pool(sim)
                self._ints[0] = int(pool.cursor[0])
            room = pool.values.size - int(pool.cursor[0]) - pool.reserve
            k = self._chunk_length(room, n_steps - done)
            taken = self._run_chunk(sim, ctx, k)
            done += taken
            if taken == 0:  # interrupted
                break
        floats = self._asnumpy(self._floats)
        take_device_close(sim.ledger, done, floats[N_TOTALS], int(self._asnumpy(self._ints)[1]),
                          floats[:N_TOTALS])
        self.steps += done
        return done

    def _context(self, drive: Drive) -> dict[str, Any]:
        sim = self.sim
        mat = sim.material
        ext_xx, ext_xy = drive.ext_xx, drive.ext_xy
        dt = float(sim.dt)
        inv_tau = 1.0 / mat.tau
        return dict(ext_xx=float(ext_xx), ext_xy=float(ext_xy), dt=dt, inv_tau=inv_tau,
                    dt_over_tau=dt * inv_tau, inv_mu=1.0 / mat.mu, sigma_y=mat.sigma_y,
                    sigma_uy=mat.sigma_uy, inv_x_loc=1.0 / mat.x_loc,
                    inv_x_res=1.0 / mat.x_res, drive=drive, inv_n=1.0 / self.n_blocks,
                    pool_size=int(sim.pool.values.size), reserve=int(sim.pool.reserve))

    def _chunk_length(self, room: int, left: int) -> int:
        """Steps to launch before the next cursor download: a first step is always safe (the
        pool was just ensured); after it, keep the expected consumption within ``room``."""
        if self._per_step is None:
            k = 8
        else:
            k = 1 + int(room / (2.0 * self._per_step + 1.0))
        return max(1, min(k, left, self.max_chunk))

    def _run_chunk(self, sim, ctx: dict[str, Any], k: int) -> int:
        """Run up to ``k`` steps; keep those the CPU would take before its next refill."""
        pool = sim.pool
        start = int(pool.cursor[0])
        while True:
            snapshot = k > 1
            if snapshot:
                self._save()
            self._ints[2] = 0
            launched = 0
            for _ in range(k):
                if sim.interrupted:
                    break
                self._step(ctx)
                launched += 1
            ints = self._asnumpy(self._ints)
            ok = int(ints[2])
            if ok >= launched or not snapshot:
                break
            # ran past the CPU's refill point: redo the steps before it
            self.rollbacks += 1
            self._restore()
            k = ok
        pool.cursor[0] = int(ints[0])
        self._pool_cursor = int(ints[0])
        if launched:
            used = (int(ints[0]) - start) / launched
            prev = 0.0 if self._per_step is None else 0.75 * self._per_step
            self._per_step = max(used, prev)
        return launched

    def _save(self) -> None:
        xp = self.xp
        if self._snap is None:
            self._snap = [xp.empty_like(a) for a in self._live()]
        for dst, src in zip(self._snap, self._live(), strict=True):
            xp.copyto(dst, src)

    def _restore(self) -> None:
        for dst, src in zip(self._live(), self._snap, strict=True):
            self.xp.copyto(dst, src)

    def _live(self) -> list:
        return [self._stress, self._plastic, self._clock, self._src, self._ints, self._floats]

    def _inverse_fft(self):
        """The unnormalised ``irfft2`` of a (2, ly, lx // 2 + 1) spectrum; on CuPy the one
        of ``cupyx.scipy.fft``, allowed to overwrite its (temporary) input."""
        shape = self.shape
        if not self.is_numpy:
            try:
                from cupyx.scipy import fft as cufft
            except ImportError:  # pragma: no cover - CuPy without cupyx.scipy
                pass
            else:
                return lambda spec: cufft.irfft2(spec, s=shape, norm="forward",
                                                 overwrite_x=True)
        xp = self.xp
        return lambda spec: xp.fft.irfft2(spec, s=shape, norm="forward")

    def _step(self, ctx: dict[str, Any]) -> None:
        if self.fused:
            self._step_fused(ctx)
        else:
            self._step_generic(ctx)

    def _response(self):
        """``G * s`` of the current source, shape (2, ly, lx)."""
        xp = self.xp
        spec = xp.fft.rfft2(self._src)
        g0, g1, g2 = self._mult
        if self.fused:
            self._kernels["multiply"](g0, g1, g2, spec[0], spec[1])
        else:
            a, b = spec[0], spec[1]
            ra = g0 * a + g1 * b
            rb = g1 * a + g2 * b
            spec[0] = ra
            spec[1] = rb
        return self._inverse(spec)

    def _step_generic(self, c: dict[str, Any]) -> None:
        """One step with array expressions (any array module); see the module docstring."""
        xp = self.xp
        s = self._stress
        sxx, sxy = s[0], s[1]
        plastic = self._plastic
        clock = self._clock
        gs = self._response()
        # rates and clocks at the start-of-step state
        is_pl = plastic != 0
        norm = xp.sqrt(sxx * sxx + sxy * sxy)
        arg = xp.where(is_pl, (c["sigma_uy"] - norm) * c["inv_x_res"],
                       (norm - c["sigma_y"]) * c["inv_x_loc"])
        active = (is_pl | (norm > c["sigma_uy"])) & (self._inert == 0)
        rate = xp.where(active, xp.exp(xp.clip(arg, -708.0, 709.0)), 0.0)
        clock -= rate * c["dt_over_tau"]
        mask = clock <= 0.0
        pl_sum = xp.sum(xp.where(is_pl, sxy, 0.0))
        # explicit Euler
        sxx += c["dt"] * (c["ext_xx"] + gs[0])
        sxy += c["dt"] * (c["ext_xy"] + gs[1])
        sums = xp.zeros(3)  # sum sigma_xx, sum sigma_xy, sum |sigma|^2
        sums[:2] = s.reshape(2, -1).sum(axis=1)
        sums[2] = xp.sum(s * s)
        # switches in raster order, the r-th taking pool[cursor + r - 1]
        m = mask.reshape(-1).astype(np.int32)
        rank = xp.cumsum(m, dtype=np.int32, out=self._rank)
        cursor = self._ints[0]
        idx = xp.clip(cursor + rank.astype(np.int64) - 1, 0, c["pool_size"] - 1)
        flat_clock = clock.reshape(-1)
        flat_clock[...] = xp.where(m != 0, self._pool[idx], flat_clock)
        dn = xp.sum(xp.where(mask, 1 - 2 * plastic.astype(np.int64), 0))
        plastic[...] = xp.where(mask, 1 - plastic, plastic)
        self._src[...] = xp.where(plastic != 0, s * c["inv_tau"], 0.0)
        # scalars, as euler_update and the dense stepper accumulate them
        ints = self._ints
        ints[2] += (c["pool_size"] - cursor >= c["reserve"]).astype(np.int64)
        ints[0] += rank[-1].astype(np.int64)
        ints[1] += dn
        inv_n = c["inv_n"]
        pl_rate = pl_sum * inv_n * c["inv_tau"] * c["inv_mu"]
        self._close(c, sums, ints[1], pl_rate)

    def _close(self, c: dict[str, Any], sums, n_plastic, pl_rate) -> None:
        """The step's close on the device arrays (:data:`DEVICE_SUMS`, the drive's law)."""
        f = self._floats
        inv_n, inv_mu = c["inv_n"], c["inv_mu"]
        terms = {"steps": 1.0, "stress_xx": sums[0] * inv_n, "stress_xy": sums[1] * inv_n,
                 "plastic_fraction": n_plastic * inv_n, "plastic_rate": pl_rate,
                 "elastic_energy": sums[2] * inv_n * 0.5 * inv_mu}
        for i, name in enumerate(SUMS):
            f[i] += terms[name]
        f[N_TOTALS] += c["dt"] * c["drive"].strain_rate(pl_rate)

    def _step_fused(self, c: dict[str, Any]) -> None:
        """One step in five fused CuPy kernels plus the FFTs, two sums and a prefix sum."""
        ker = self._kernels
        s = self._stress
        plastic = self._plastic
        gs = self._response()
        pl = ker["plastic_sum"](plastic, s[1]).reshape(1)
        ker["update"](gs[0], gs[1], plastic, self._inert, c["ext_xx"], c["ext_xy"], c["dt"],
                      c["dt_over_tau"], c["inv_tau"], c["sigma_y"], c["sigma_uy"],
                      c["inv_x_loc"], c["inv_x_res"],
                      s[0], s[1], self._clock, self._src[0], self._src[1], self._mask)
        xp = self.xp
        sums = xp.zeros(3)  # sum sigma_xx, sum sigma_xy, sum |sigma|^2
        sums[:2] = s.reshape(2, -1).sum(axis=1)
        sums[2] = xp.sum(s * s)
        xp.cumsum(self._mask.reshape(-1), dtype=np.int32, out=self._rank)
        rank = self._rank.reshape(self.shape)
        ker["switch"](self._mask, rank, s[0], s[1], self._pool, c["pool_size"], c["inv_tau"],
                      plastic, self._clock, self._src[0], self._src[1], self._ints)
        d = c["drive"]
        ker["finish"](sums, pl, self._rank, self.n_blocks - 1, c["pool_size"], c["reserve"],
                      c["inv_n"], c["inv_tau"], c["inv_mu"], c["dt"], float(d.imposed_rate),
                      int(d.imposed), float(d.elastic_rate), self._ints, self._floats, size=1)


class GpuEngine(ArrayEngine, register=True):
    """The stepper of ``[run] backend = "gpu"``: :class:`ArrayEngine` on CuPy.

    Parameters
    ----------
    sim : epmflow.simulation.Simulation
    xp : module, optional
        The array module; by default :func:`array_module` (CuPy, or NumPy when the environment
        variable ``EPMFLOW_GPU_XP=numpy``).
    fused, max_chunk
        See :class:`ArrayEngine`.
    """

    def __init__(self, sim, xp: ModuleType | None = None, fused: bool | None = None,
                 max_chunk: int = 256):
        _check_supported(sim)  # a clear refusal before the CuPy import
        super().__init__(sim, array_module() if xp is None else xp, fused=fused,
                         max_chunk=max_chunk)

    @classmethod
    def supports(cls, protocol, config) -> bool:
        # Built whenever backend = "gpu" (no other path runs there), so that a protocol it
        # cannot take (the same rule, hooks.base.takes) is refused in one line when it is
        # built (_check_supported) rather than declined in silence.
        return config.run.backend == "gpu"
