"""The dense step's elementwise update on the FFT's own threads (issue 25, item 3).

A dense step is two threaded transforms (pyFFTW, ``run.fft_threads`` of them) and an
elementwise update (:func:`epmflow.dynamics.euler_update_sites`) that ran on one thread: at
128^2 the update was a third of the step and the FFT's second core idled through it. Here the
update's cache blocks (:func:`epmflow.dynamics.block_pass`: the clocks and both Euler
components of ~8192 blocks) are shared among the threads of the **same OpenMP runtime that
runs FFTW's threads**: ``GOMP_parallel`` of the ``libgomp`` that pyFFTW's ``libfftw3_omp``
links, called from compiled code with a compiled job (a numba ``cfunc``). Its workers are
still spinning from the inverse transform when the update starts, so a team costs ~2 us to
start; numba's own parallel layers cannot do that here (its OpenMP layer is a second
``libgomp`` whose spinning workers starve FFTW's, 8.8 ms a 128^2 step; its workqueue wakes
sleeping threads, 0.23 ms against 0.12; docs/performance.md).

**The same step, bit for bit.** Blocks touch only their own sites and rows, so the threads
may take them in any order; each block's sums are kept apart and added in raster order after
the team, and the switches (which use the Exp(1) pool in raster order) are taken after the
team too, block by block in order, exactly as the one-thread loop does. The whole state
(stresses, states, clocks, pool, step, strain, running sums, per-row sums, yield angles) is
that of the one-thread update (``tests/test_threaded.py``). Thread ``t`` of a team of ``nt``
takes the blocks ``t nb / nt`` to ``(t + 1) nb / nt`` (integer division), numbered as the
runtime numbers its team (``omp_get_thread_num`` and ``omp_get_num_threads`` of the same
runtime, called from the job): contiguous rows, as the transforms' threads leave them in
their caches, and every block exactly once however many threads the runtime starts (one,
inside another parallel region, takes them all).

Used by the dense (and the sparse stepper's hooked) steps, where all of these hold
(:func:`team_update`; otherwise the one-thread update, as before): the transforms are
pyFFTW's, planned with two threads or more; the lattice has at least two cache blocks
(:func:`~epmflow.dynamics.cache_blocks`: more rows than ``BLOCK_SITES // lx``, e.g. 128 x
128); the material is uniform (per-block
material, ``[material] rows`` or ``sites``, keeps the one-thread update); pyFFTW's threads are
OpenMP ones whose runtime is found (Linux: the mapped ``libfftw3_omp``). ``run.fft_threads =
1`` turns it off with the FFT's threads.
"""

from __future__ import annotations

import ctypes
import functools
from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba import carray, types
from numba.extending import intrinsic

from .dynamics import JIT_OPTIONS, Lattice, Work, apply_switches, block_pass, cache_blocks, compiled
from .ledger import close_step

__all__ = ["fftw_parallel", "team_update", "TeamUpdate", "euler_update_team", "cache_blocks"]

_PARALLEL = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint,
                             ctypes.c_uint)
"""``void GOMP_parallel(void (*fn)(void *), void *data, unsigned num_threads, unsigned
flags)``: run ``fn(data)`` on a team of ``num_threads`` (the caller one of them)."""


@functools.cache
def _runtime():
    """``(GOMP_parallel, address of omp_get_thread_num, address of omp_get_num_threads)`` of
    the OpenMP runtime that runs pyFFTW's threads, or ``None``."""
    try:
        import pyfftw  # noqa: F401  (maps libfftw3_omp)

        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "libfftw3_omp" in line})
        if not paths:
            return None
        handle = ctypes.CDLL(paths[0])
        address = [ctypes.cast(getattr(handle, name), ctypes.c_void_p).value
                   for name in ("omp_get_thread_num", "omp_get_num_threads")]
        return _PARALLEL(("GOMP_parallel", handle)), address[0], address[1]
    except (ImportError, OSError, AttributeError):
        return None


def fftw_parallel():
    """``GOMP_parallel`` of the OpenMP runtime that runs pyFFTW's threads (a ctypes function),
    or ``None`` where there is none to find: no pyFFTW, FFTW threads that are not OpenMP, or
    a system without ``/proc/self/maps``.

    The symbols are looked up through ``libfftw3_omp`` itself (``dlsym`` on its handle
    searches its own dependencies), so they are that runtime's, whichever other ``libgomp``
    the process has loaded (numba's OpenMP layer links the system's)."""
    found = _runtime()
    return None if found is None else found[0]


def _thread_functions():
    return _runtime()[1:]


# -- raw addresses as typed pointers, and calls of C functions by address ---------------

def _pointer_to(dtype):
    @intrinsic
    def pointer(typingctx, address):  # pragma: no cover - compiled
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return types.CPointer(dtype)(types.int64), codegen

    return pointer


_f64 = _pointer_to(types.float64)
_u8 = _pointer_to(types.uint8)
_i64 = _pointer_to(types.int64)


@intrinsic
def _words(typingctx, data):  # pragma: no cover - compiled
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(signature.return_type))

    return types.CPointer(types.int64)(types.voidptr), codegen


@intrinsic
def _call_int(typingctx, address):  # pragma: no cover - compiled
    """Call the C function ``int f(void)`` at ``address``."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(32), [])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [])

    return types.int32(types.int64), codegen


# The job's argument: one int64 array of these words (sizes and addresses).
_N, _LY, _RB, _NB, _THREAD_NUM, _NUM_THREADS, _SUMS, _REALS = range(8)
_ARRAYS = 8  # then the twelve arrays of Lattice and Work, in their fields' order
_WORDS = _ARRAYS + 12
# The reals: dt, inv_tau, sigma_y, sigma_uy, 1 / x_loc, 1 / x_res, ext_xx, ext_xy.
_REAL_COUNT = 8


def _blocks_job(data):  # pragma: no cover - compiled (numba.cfunc, built by _job())
    """One thread of the team: its share of the cache blocks, each one's
    :func:`~epmflow.dynamics.block_pass`, its five sums kept apart."""
    w = carray(_words(data), _WORDS)
    n = w[_N]
    ly = w[_LY]
    rb = w[_RB]
    nb = w[_NB]
    lx = n // ly
    f = carray(_f64(w[_REALS]), _REAL_COUNT)
    sums = carray(_f64(w[_SUMS]), 5 * nb)
    k = _ARRAYS
    lat = Lattice(carray(_f64(w[k]), n), carray(_f64(w[k + 1]), n), carray(_u8(w[k + 2]), n),
                  carray(_u8(w[k + 3]), n), carray(_f64(w[k + 4]), n))
    work = Work(carray(_f64(w[k + 5]), n), carray(_f64(w[k + 6]), n),
                carray(_i64(w[k + 7]), ly), carray(_f64(w[k + 8]), ly),
                carray(_f64(w[k + 9]), ly), carray(_f64(w[k + 10]), ly),
                carray(_f64(w[k + 11]), ly))
    law = (f[2], f[3], f[4], f[5], None)
    t = _call_int(w[_THREAD_NUM])
    nt = _call_int(w[_NUM_THREADS])
    for q in range(t * nb // nt, (t + 1) * nb // nt):
        j0 = q * rb
        s_xx, s_xy, s_pl, s_q, switching = block_pass(lat, work, f[6], f[7], f[0], f[1], law,
                                                      j0, min(ly, j0 + rb), lx)
        sums[5 * q] = s_xx
        sums[5 * q + 1] = s_xy
        sums[5 * q + 2] = s_pl
        sums[5 * q + 3] = s_q
        sums[5 * q + 4] = switching


@functools.cache
def _job():
    """The compiled job (built on first use, from numba's cache where it has it)."""
    return numba.cfunc(types.void(types.voidptr), cache=True, nogil=True,
                       error_model="numpy")(_blocks_job)


@numba.njit(**JIT_OPTIONS)
def euler_update_team(lat, work, par, drive, draws, ledger, parallel, job, words, reals, sums,
                      threads):  # pragma: no cover - compiled
    """:func:`~epmflow.dynamics.euler_update_sites` with a uniform material (``sites =
    None``), its cache blocks taken by a team of ``threads`` (``parallel``: a
    ``GOMP_parallel``; ``job``: the address of the compiled job), then the sums and the
    switches block by block, in raster order, and the step closed: bit for bit the
    one-thread step. ``words``, ``reals``, ``sums``: scratch of the job's argument
    (:class:`TeamUpdate`)."""
    sxx = lat.sxx
    n = sxx.size
    ly = work.row_switches.size
    lx = n // ly
    rb, nb = cache_blocks(ly, lx)
    words[_N] = n
    words[_LY] = ly
    words[_RB] = rb
    words[_NB] = nb
    words[_SUMS] = sums.ctypes.data
    words[_REALS] = reals.ctypes.data
    k = _ARRAYS
    words[k] = sxx.ctypes.data
    words[k + 1] = lat.sxy.ctypes.data
    words[k + 2] = lat.plastic.ctypes.data
    words[k + 3] = lat.inert.ctypes.data
    words[k + 4] = lat.clock.ctypes.data
    words[k + 5] = work.wxx.ctypes.data
    words[k + 6] = work.wxy.ctypes.data
    words[k + 7] = work.row_switches.ctypes.data
    words[k + 8] = work.row_xx.ctypes.data
    words[k + 9] = work.row_plastic_xx.ctypes.data
    words[k + 10] = work.row_xy.ctypes.data
    words[k + 11] = work.row_plastic_xy.ctypes.data
    dt = par.dt
    inv_tau = par.inv_tau
    reals[0] = dt
    reals[1] = inv_tau
    reals[2] = par.sigma_y
    reals[3] = par.sigma_uy
    reals[4] = 1.0 / par.x_loc
    reals[5] = 1.0 / par.x_res
    reals[6] = drive.ext_xx
    reals[7] = drive.ext_xy
    parallel(job, words.ctypes.data, threads, 0)
    n_plastic = ledger.n_plastic[0]
    sum_xx = 0.0
    sum_xy = 0.0
    sum_pl = 0.0
    sum_q = 0.0
    for q in range(nb):
        sum_xx += sums[5 * q]
        sum_xy += sums[5 * q + 1]
        sum_pl += sums[5 * q + 2]
        sum_q += sums[5 * q + 3]
        if sums[5 * q + 4] != 0.0:
            j0 = q * rb
            j1 = min(ly, j0 + rb)
            a = j0 * lx
            b = j1 * lx
            n_plastic += apply_switches(sxx[a:b], lat.sxy[a:b], lat.plastic[a:b],
                                        lat.clock[a:b], work.row_switches[j0:j1],
                                        work.wxx[a:b], work.wxy[a:b], inv_tau, None,
                                        draws.values, draws.cursor, ledger.yields[:, j0:j1])
    inv_n = 1.0 / n
    pl_rate = sum_pl * inv_n * inv_tau * par.inv_mu
    close_step(ledger, drive, dt, n_plastic, inv_n, sum_xx * inv_n, sum_xy * inv_n, pl_rate,
               sum_q * inv_n * 0.5 * par.inv_mu)
    return pl_rate


class _Scratch(NamedTuple):
    words: np.ndarray
    reals: np.ndarray
    sums: np.ndarray


class TeamUpdate:
    """The update of one simulation on a team of ``threads``: called as the one-thread
    update is (``update(lat, work, par, drive, draws, ledger, sites)``, ``sites`` ``None``).
    The job's addresses are written from the arguments at every call, so a state replaced
    between steps (a restore) is never read through stale pointers."""

    def __init__(self, sim, threads: int):
        self.threads = int(threads)
        self.parallel = fftw_parallel()
        self.thread_functions = _thread_functions()
        ly, lx = sim.state.plastic.shape
        self.blocks = cache_blocks(ly, lx)[1]
        self._job = _job().address
        words = np.zeros(_WORDS, np.int64)
        words[_THREAD_NUM], words[_NUM_THREADS] = self.thread_functions
        self._scratch = _Scratch(words, np.zeros(_REAL_COUNT), np.zeros(5 * self.blocks))
        from .drive import Drive

        self._kernel = compiled(euler_update_team, sim.lattice, sim.work, sim.params,
                                Drive.rest(), sim.draws, sim.ledger, self.parallel, self._job,
                                *self._scratch, self.threads)

    def __call__(self, lat, work, par, drive, draws, ledger, sites=None):
        return self._kernel(lat, work, par, drive, draws, ledger, self.parallel, self._job,
                            *self._scratch, self.threads)


def team_update(sim) -> TeamUpdate | None:
    """A :class:`TeamUpdate` for ``sim`` on its transforms' threads where it applies (see the
    module docstring), else ``None`` (the one-thread update)."""
    prop = sim.propagator
    threads = prop.fft_threads
    ly, lx = sim.state.plastic.shape
    if (threads < 2 or prop.fft_backend != "pyfftw" or sim.sites is not None
            or cache_blocks(ly, lx)[1] < 2 or fftw_parallel() is None):
        return None
    return TeamUpdate(sim, threads)
