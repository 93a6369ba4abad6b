r"""Rates, the lattice state and the explicit Euler step (paper: eq. Master_eq).

The model
---------
Every block carries a deviatoric stress ``sigma = (sigma_xx, sigma_xy)`` (``sigma_yy =
-sigma_xx``) and a state ``n`` (0 elastic, 1 plastic). With ``|sigma| = sqrt(sigma_xx^2 +
sigma_xy^2)`` (von Mises),

.. math::

    \partial_t \sigma = \dot\Sigma^{\rm ext} + G * s, \qquad s = n \sigma / \tau,

and a block switches with the rates of the section "Probabilities for the onset and end of a
plastic event":

.. math::

    l(\sigma) = \Theta(|\sigma| - \sigma_{uy}) e^{(|\sigma| - \sigma_y)/x_{loc}} / \tau
    \quad (0 \to 1), \qquad
    e(\sigma) = e^{(\sigma_{uy} - |\sigma|)/x_{res}} / \tau \quad (1 \to 0).

A material that varies in space (:class:`~epmflow.material.Sites`) gives each block its own
``sigma_y``, ``sigma_uy``, ``x_loc``, ``x_res`` and ``tau_i``; ``tau_i`` is the block's time unit
everywhere tau appears above: ``s = n sigma / tau_i`` and both rates ``/ tau_i``.

One step of length ``dt`` (the order is part of the model's definition)
------------------------------------------------------------------------
1. The plastic stress rate ``s = n sigma / tau`` and the switching rate ``l`` or ``e`` of each
   block are evaluated at the state at the *start* of the step (explicit in both).
2. Stress: ``sigma <- sigma + dt (Sigma_ext_dot + G * s)`` (explicit Euler).
3. States: a block switches with probability ``1 - exp(-rate dt)`` over the step. This is done
   with an exponential clock: each block holds ``clock = E - (rate integrated since its last
   switch)`` with ``E ~ Exp(1)``; a step subtracts ``rate dt`` and the block switches when its
   clock reaches 0, then starts a new clock with a fresh ``E``. Given no switch so far, the
   chance of switching in a step is exactly ``1 - exp(-rate dt)`` (memorylessness of Exp(1)),
   so this is the same Markov chain as a Bernoulli draw per block and step; but it draws
   random numbers only when a block switches (in raster order, from the run's
   ``numpy.random.Generator``), so that the dense, sparse and event-driven paths consume the
   generator identically.

The step function is a pure function of arrays and the generator: no I/O, no globals.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic, overload

from .drive import NEVER, Drive
from .ledger import SUMS, close_step, record_yield

__all__ = [
    "State",
    "yield_rate",
    "recovery_rate",
    "switch_probability",
    "initial_state",
    "euler_update",
    "euler_update_sites",
    "plastic_source",
    "ExponentialPool",
    "Lattice",
    "Work",
    "Params",
    "Draws",
    "Drive",
    "NEVER",
    "SUMS",
    "compiled",
    "axial_statistics",
    "COMPILING_MESSAGE",
    "notify_compiling",
]

# -- the argument groups of the compiled kernels ------------------------------------------
# numba takes named tuples of arrays and numbers; the kernels read their fields by name. The
# tuples hold *views* of arrays owned by the Simulation, so kernels change them in place.


class Lattice(NamedTuple):
    """The state a step changes, as flat views of shape (N,) = (ly * lx,) in raster order."""

    sxx: np.ndarray  # sigma_xx
    sxy: np.ndarray  # sigma_xy
    plastic: np.ndarray  # uint8, 1 where plastic
    inert: np.ndarray  # uint8, 1 where the block never switches (wall rows)
    clock: np.ndarray  # switching clocks (see the module docstring)


class Work(NamedTuple):
    """The propagator's work arrays and what a step reports per lattice row."""

    wxx: np.ndarray  # (N,) in: G * s of the step; out: the next step's source n sigma / tau
    wxy: np.ndarray  # (N,)
    row_switches: np.ndarray  # (ly,) int64 scratch: clocks that ran out on each row
    row_xx: np.ndarray  # (ly,) sum over the row of the new sigma_xx
    row_plastic_xx: np.ndarray  # (ly,) sum over the row of n sigma_xx at the start of the step
    row_xy: np.ndarray  # (ly,) sum of the new sigma_xy
    row_plastic_xy: np.ndarray  # (ly,) sum of n sigma_xy at the start of the step


class Params(NamedTuple):
    """The material and the time step, as the kernels use them."""

    dt: float
    inv_tau: float
    inv_mu: float
    sigma_y: float
    sigma_uy: float
    x_loc: float
    x_res: float


class Draws(NamedTuple):
    """An :class:`ExponentialPool` as the kernels see it: Exp(1) values used in order from
    ``values[cursor[0]:]``; a kernel that may take many steps stops before fewer than
    ``reserve`` are left."""

    values: np.ndarray
    cursor: np.ndarray  # (1,) int64
    reserve: int


def compiled(kernel, *args):
    """The compiled overload of the numba ``kernel`` for the types of ``args``, callable
    without numba's per-call type dispatch (which costs ~1.5 us for named tuples: a dense
    step on a small lattice is ~10 us). Call it only with arguments of the same types."""
    return kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))


def yield_rate(stress_norm, material):
    """``l(sigma)``: elastic-to-plastic rate at von Mises stress ``stress_norm``."""
    s = np.asarray(stress_norm, dtype=float)
    m = material
    return np.where(s > m.sigma_uy, np.exp((s - m.sigma_y) / m.x_loc) / m.tau, 0.0)


def recovery_rate(stress_norm, material):
    """``e(sigma)``: plastic-to-elastic rate at von Mises stress ``stress_norm``."""
    s = np.asarray(stress_norm, dtype=float)
    m = material
    return np.exp((m.sigma_uy - s) / m.x_res) / m.tau


def switch_probability(rate, dt: float):
    """Probability ``1 - exp(-rate dt)`` that a block switches during one step."""
    return -np.expm1(-np.asarray(rate, dtype=float) * dt)


class State:
    """The full dynamical state of a lattice (the generator's state travels beside it).

    Attributes
    ----------
    stress : ndarray, shape (2, ly, lx)
        ``(sigma_xx, sigma_xy)``.
    plastic : ndarray, shape (ly, lx), uint8
        1 where the block is plastic.
    clock : ndarray, shape (ly, lx)
        ``E - integral of the rate`` since the block's last switch (``E ~ Exp(1)``); the block
        switches when it reaches 0.
    step : int
        Steps taken since t = 0; time is ``step * dt``.
    strain : float
        Macroscopic shear strain ``gamma`` (the drive's law, :mod:`epmflow.drive`).
    line_displacement : ndarray, shape (ly,)
        Streamline displacements along x since t = 0 (channel convection; zero elsewhere).
    row_shift : ndarray, shape (ly,), int64
        Whole blocks by which each row has been shifted (convection).
    convection_offset : float
        The random displacement offset common to all streamlines (convection).

    ``step``, ``strain`` and ``convection_offset`` are held in one-element arrays
    (``counters``, ``strain_cell``, ``offset_cell``) that the compiled kernels write in place
    (the run's :class:`~epmflow.ledger.Ledger` views the first two).
    """

    __slots__ = ("stress", "plastic", "clock", "counters", "strain_cell", "line_displacement",
                 "row_shift", "offset_cell")

    def __init__(self, stress: np.ndarray, plastic: np.ndarray, clock: np.ndarray,
                 step: int = 0, strain: float = 0.0,
                 line_displacement: np.ndarray | None = None,
                 row_shift: np.ndarray | None = None, convection_offset: float = 0.0):
        self.stress = stress
        self.plastic = plastic
        self.clock = clock
        self.counters = np.array([int(step)], dtype=np.int64)
        self.strain_cell = np.array([float(strain)])
        self.line_displacement = np.zeros(0) if line_displacement is None else \
            line_displacement
        self.row_shift = np.zeros(0, dtype=np.int64) if row_shift is None else row_shift
        self.offset_cell = np.array([float(convection_offset)])

    @property
    def step(self) -> int:
        return int(self.counters[0])

    @step.setter
    def step(self, value: int) -> None:
        self.counters[0] = value

    @property
    def strain(self) -> float:
        return float(self.strain_cell[0])

    @strain.setter
    def strain(self, value: float) -> None:
        self.strain_cell[0] = value

    @property
    def convection_offset(self) -> float:
        return float(self.offset_cell[0])

    @convection_offset.setter
    def convection_offset(self, value: float) -> None:
        self.offset_cell[0] = value

    def copy(self) -> State:
        return State(self.stress.copy(), self.plastic.copy(), self.clock.copy(), self.step,
                     self.strain, self.line_displacement.copy(), self.row_shift.copy(),
                     self.convection_offset)

    def __repr__(self) -> str:
        ly, lx = self.plastic.shape
        return f"State({lx} x {ly}, step={self.step}, strain={self.strain:g})"


def initial_state(stress: np.ndarray, rng: np.random.Generator) -> State:
    """All-elastic state with the given stress and fresh clocks drawn from ``rng``."""
    stress = np.ascontiguousarray(stress, dtype=float)
    ly, lx = stress.shape[1:]
    return State(
        stress=stress,
        plastic=np.zeros((ly, lx), dtype=np.uint8),
        clock=rng.standard_exponential((ly, lx)),
        line_displacement=np.zeros(ly),
        row_shift=np.zeros(ly, dtype=np.int64),
    )


class ExponentialPool:
    """Exp(1) variates drawn from the run's generator in batches, consumed by the kernels
    (switching clocks; a uniform variate is ``1 - exp(-E)``).

    The kernels cannot take a ``numpy.random.Generator`` cheaply (passing one to a numba
    function costs ~13 us per call), so thresholds come from this buffer, in order. It is
    refilled from the generator whenever fewer than ``reserve`` values are left (at least one
    lattice's worth, the most a step can use). The values and the position are part of the
    checkpoint; refills depend only on how many values remain, so a restored pool refills
    exactly when the original would have.
    """

    def __init__(self, rng: np.random.Generator, reserve: int, values: np.ndarray | None = None):
        self.rng = rng
        self.reserve = int(reserve)
        self.values = np.empty(2 * self.reserve + 1024)
        self.cursor = np.zeros(1, dtype=np.int64)
        size = self.values.size
        if values is None:  # an empty pool: the first ensure() fills it
            self.cursor[0] = size
        else:
            values = np.asarray(values, dtype=float)
            self.cursor[0] = size - values.size
            self.values[self.cursor[0]:] = values

    @property
    def draws(self) -> Draws:
        """The pool as the kernels take it."""
        return Draws(self.values, self.cursor, self.reserve)

    @property
    def remaining(self) -> np.ndarray:
        """The values not yet used, in the order they will be used."""
        return self.values[self.cursor[0]:]

    def move_into(self, values: np.ndarray, cursor: np.ndarray) -> None:
        """Keep the pool in ``values`` (same size) and ``cursor`` ((1,) int64) from now on,
        its content copied in (an ensemble's stacked pools)."""
        values[...] = self.values
        cursor[...] = self.cursor
        self.values, self.cursor = values, cursor

    def ensure(self) -> None:
        """Refill if fewer than ``reserve`` values remain."""
        c = int(self.cursor[0])
        size = self.values.size
        if size - c >= self.reserve:
            return
        rem = size - c
        self.values[:rem] = self.values[c:]
        self.rng.standard_exponential(out=self.values[rem:])
        self.cursor[0] = 0


# -- compiled kernels -------------------------------------------------------------------
# The elementwise work of a step is split into short loops over flat arrays, each touching
# few arrays, so that LLVM vectorises every one of them (one long loop over seven arrays is
# not vectorised, and numba's math.exp is a scalar libm call: together ~19 ns per block
# instead of ~3 ns). ``error_model="numpy"`` removes division checks that block vectorisation.

FAST_MATH = {"contract", "reassoc", "nsz", "arcp"}  # the elementwise passes' fast-math flags
BLOCK_SITES = 8192  # blocks per cache block of the elementwise passes (64 KiB per array)
JIT_OPTIONS = dict(cache=True, nogil=True, error_model="numpy")
# (Every kernel is cached on disk: numba's cache, in NUMBA_CACHE_DIR where it is set, else
# beside the sources. A cold cache costs a 16 x 16 run ~50 s of compiling, most of it the
# thinned stepper's kernel; benchmarks/bench_coldstart.py measures it kernel by kernel.)

COMPILING_MESSAGE = "compiling kernels, first run only"
"""What the command line prints (once, on stderr) when numba starts compiling a kernel of
epmflow: its on-disk cache holds none for these sources on this machine."""


def notify_compiling(callback):
    """Call ``callback()`` once, when numba first compiles (a cache miss, not a load from its
    on-disk cache) one of epmflow's kernels in this process.

    For front ends (the command line prints :data:`COMPILING_MESSAGE`): the library itself
    prints nothing. Returns a function that removes the notice. Compiling happens in numba
    under its global lock, so the callback runs before the long wait, not after it.
    """
    from numba.core import event

    class _Notice(event.Listener):
        fired = False

        def on_start(self, ev):
            if self.fired:
                return
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            if getattr(func, "__module__", "").startswith("epmflow."):
                self.fired = True
                callback()

        def on_end(self, ev):
            pass

    listener = _Notice()
    event.register("numba:compile", listener)
    return lambda: event.unregister("numba:compile", listener)


def _bitcast(src, dst):
    """A compiled reinterpretation of a ``src`` value's bits as a ``dst`` value (same
    width): no conversion, one ``bitcast`` instruction."""

    @intrinsic
    def cast(typingctx, x):  # pragma: no cover - compiled
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], context.get_value_type(dst))

        return dst(src), codegen

    return cast


_int64_bits_as_float64 = _bitcast(types.int64, types.float64)
_float64_bits_as_int64 = _bitcast(types.float64, types.int64)


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5 * 2^52: x + _ROUND holds round(x) in its low bits
_ROUND_BITS = 0x4338000000000000  # the bits of _ROUND


@numba.njit(inline="always", fastmath={"contract"}, **JIT_OPTIONS)
def vexp(x):  # pragma: no cover - compiled
    """``exp(x)`` for x in [-708, 709] (clamped outside), within 1 ulp of libm, vectorisable.

    Cody-Waite reduction ``x = n ln2 + r``, |r| <= ln2/2, degree-13 Taylor polynomial for
    ``exp(r)`` (truncation error < 2e-16) and the scale ``2^n`` built from its bits.

    ``n`` stays a float (``np.floor``) and its integer is read from the bits of ``n + 1.5 *
    2^52`` (exact for the |n| <= 1100 here): no conversion between float and int64, which
    the AVX2 instruction set lacks for vectors (the loop was scalarised there); the result
    is bit for bit that of the conversions (``tests/test_dynamics.py``).
    """
    x = min(max(x, -708.0), 709.0)
    n = np.floor(x * _LOG2E + 0.5)
    r = x - n * _LN2_HI - n * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    k = _float64_bits_as_int64(n + _ROUND) - _ROUND_BITS  # n as an int64, exactly
    return p * _int64_bits_as_float64((k + 1023) << 52)


def at(value, k):
    """``value[k]`` for a per-block array, ``value`` itself for a scalar (inside kernels:
    numba compiles one version of a kernel for each, so a uniform parameter costs nothing)."""
    return value if np.ndim(value) == 0 else value[k]


@overload(at, inline="always")
def _at(value, k):  # pragma: no cover - compiled
    if isinstance(value, types.Array):
        return lambda value, k: value[k]
    return lambda value, k: value


def ratio(weight, k):
    """``weight[k]`` for a per-block array, 1 for ``None`` (inside kernels: numba compiles
    the ``None`` version with the constant 1, and ``x * 1.0`` is ``x``, so a uniform tau costs
    nothing and gives the same bits)."""
    return 1.0 if weight is None else weight[k]


@overload(ratio, inline="always")
def _ratio(weight, k):  # pragma: no cover - compiled
    if isinstance(weight, (types.NoneType, types.Omitted)):
        return lambda weight, k: 1.0
    return lambda weight, k: weight[k]  # (an optional array fails to type: never a silent 1)


def part(value, a, b):
    """``value[a:b]`` for a per-block array, ``value`` itself for a number or ``None``."""
    return value if value is None or np.ndim(value) == 0 else value[a:b]


@overload(part, inline="always")
def _part(value, a, b):  # pragma: no cover - compiled
    if isinstance(value, types.Array):
        return lambda value, a, b: value[a:b]
    return lambda value, a, b: value


def site_law(par, sites):
    """``(sigma_y, sigma_uy, inv_x_loc, inv_x_res, tau_ratio)`` as the kernels read them:
    ``par``'s numbers (and ``None``) for a uniform material (``sites is None``), else the
    per-block arrays of ``sites`` (inside kernels: chosen when numba compiles)."""
    if sites is None:
        return par.sigma_y, par.sigma_uy, 1.0 / par.x_loc, 1.0 / par.x_res, None
    return sites.sigma_y, sites.sigma_uy, sites.inv_x_loc, sites.inv_x_res, sites.tau_ratio


@overload(site_law, inline="always")
def _site_law(par, sites):  # pragma: no cover - compiled
    if isinstance(sites, (types.NoneType, types.Omitted)):
        return lambda par, sites: (par.sigma_y, par.sigma_uy, 1.0 / par.x_loc,
                                   1.0 / par.x_res, None)
    return lambda par, sites: (sites.sigma_y, sites.sigma_uy, sites.inv_x_loc,
                               sites.inv_x_res, sites.tau_ratio)


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def run_clocks(sxx_a, sxy_a, plastic, inert, clock, row_switches, dt_over_tau, sigma_y,
               sigma_uy, inv_x_loc, inv_x_res, tau_ratio):  # pragma: no cover - compiled
    """``clock -= rate * dt`` with the rate ``l`` or ``e`` at the current stress (flat arrays).

    ``sigma_y``, ``sigma_uy``, ``inv_x_loc``, ``inv_x_res``: numbers, or per-block arrays (a
    material that varies in space, :class:`~epmflow.material.Sites`); ``tau_ratio``: ``None`` or
    the per-block ``tau / tau_i`` (the rate of block ``i`` is ``l tau / tau_i``, its local time
    unit). ``row_switches[j]`` (one entry per lattice row) receives the number of blocks of row
    ``j`` whose clock ran out; returns the total. (The inner loop's fixed length lets it
    vectorise; a ``min()`` bound or a call in the loop body that is not inlined does not.)"""
    ly = row_switches.size
    lx = clock.size // ly
    total = 0
    for j in range(ly):
        count = 0
        base = j * lx
        for i in range(lx):
            k = base + i
            sxx = sxx_a[k]
            sxy = sxy_a[k]
            n = plastic[k] != 0
            norm = math.sqrt(sxx * sxx + sxy * sxy)
            suy = at(sigma_uy, k)
            arg = (suy - norm) * at(inv_x_res, k) if n else \
                (norm - at(sigma_y, k)) * at(inv_x_loc, k)
            active = (n | (norm > suy)) & (inert[k] == 0)
            rate = vexp(arg) if active else 0.0
            v = clock[k] - rate * dt_over_tau * ratio(tau_ratio, k)
            clock[k] = v
            count += v <= 0.0
        row_switches[j] = count
        total += count
    return total


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def euler_component(s, work, plastic, ext, dt, inv_tau, tau_ratio, row_new,
                    row_plastic):  # pragma: no cover - compiled
    """One stress component (flat): ``s += dt (ext + work)``, then ``work <- n s / tau_i``.

    ``row_new[j]`` receives the sum over row ``j`` of the new ``s``, ``row_plastic[j]`` the
    sum of ``n * s * tau / tau_i`` at the start of the step (one entry per row; times
    ``inv_tau`` it is the row's summed plastic stress rate). ``tau_ratio``: ``None`` (uniform
    tau) or the per-block ``tau / tau_i``. Returns the lattice sums ``(sum of the new s, sum
    of n * old s * tau / tau_i, sum of the new s^2)``."""
    ly = row_new.size
    lx = s.size // ly
    tot_s = 0.0
    tot_p = 0.0
    tot_q = 0.0
    for j in range(ly):
        acc_s = 0.0
        acc_p = 0.0
        acc_q = 0.0
        base = j * lx
        for i in range(lx):
            k = base + i
            n = plastic[k] == 1
            old = s[k]
            r = ratio(tau_ratio, k)
            acc_p += old * r if n else 0.0
            v = old + dt * (ext + work[k])
            s[k] = v
            work[k] = v * inv_tau * r if n else 0.0
            acc_s += v
            acc_q += v * v
        row_new[j] = acc_s
        row_plastic[j] = acc_p
        tot_s += acc_s
        tot_p += acc_p
        tot_q += acc_q
    return tot_s, tot_p, tot_q


def axial_statistics(count, csum, ssum):
    """Circular mean and spread of the yield angles from :func:`record_yield`'s sums.

    Returns ``(mean, std, resultant)``, arrays like ``count``: the mean direction
    ``atan2(S, C) / 4`` in degrees, in [-45, 45); the circular standard deviation
    ``sqrt(-2 ln R) / 4`` in degrees (the axial form: a spread near the folding boundary at
    +-45 degrees is not underestimated, as the linear one of the folded angle is); the mean
    resultant length ``R = sqrt(C^2 + S^2) / count`` (1: all equal, 0: uniform). NaN where
    nothing yielded.
    """
    count = np.asarray(count, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        resultant = np.hypot(csum, ssum) / count
        mean = np.degrees(np.arctan2(ssum, csum)) / 4.0
        std = np.degrees(np.sqrt(-2.0 * np.log(np.clip(resultant, 1e-300, 1.0)))) / 4.0
    empty = ~(count > 0)
    for a in (mean, std, resultant):
        a[empty] = np.nan
    return mean, std, resultant


@numba.njit(**JIT_OPTIONS)
def apply_switches(sxx_a, sxy_a, plastic, clock, row_switches, wxx, wxy, inv_tau, tau_ratio,
                   pool, cursor, yields):  # pragma: no cover - compiled
    """Switch every block whose clock ran out, in raster order (only rows that have one);
    new clocks come from ``pool[cursor[0]:]``; a new plastic block's source is ``sigma /
    tau_i`` (``tau_ratio``: ``None`` or ``tau / tau_i`` per block). Flat arrays of whole
    rows; ``yields`` (3, rows) receives the yield angles (:func:`record_yield`). Returns the
    change in the number of plastic blocks."""
    c = cursor[0]
    dn = 0
    ly = row_switches.size
    lx = clock.size // ly
    for j in range(ly):
        if row_switches[j] == 0:
            continue
        for k in range(j * lx, (j + 1) * lx):
            if clock[k] <= 0.0:
                n = 1 - plastic[k]
                plastic[k] = n
                clock[k] = pool[c]
                c += 1
                if n:
                    r = ratio(tau_ratio, k)
                    wxx[k] = sxx_a[k] * inv_tau * r
                    wxy[k] = sxy_a[k] * inv_tau * r
                    dn += 1
                    record_yield(yields, j, sxx_a[k], sxy_a[k])
                else:
                    wxx[k] = 0.0
                    wxy[k] = 0.0
                    dn -= 1
    cursor[0] = c
    return dn


@numba.njit(inline="always", **JIT_OPTIONS)
def cache_blocks(ly, lx):  # pragma: no cover - compiled (callable from Python too)
    """``(rows per cache block, cache blocks)`` of the elementwise update on ``ly x lx``:
    blocks of whole rows, ~:data:`BLOCK_SITES` sites each, the last one possibly shorter."""
    rb = max(1, BLOCK_SITES // lx)
    return rb, (ly + rb - 1) // rb


@numba.njit(inline="always", **JIT_OPTIONS)
def block_pass(lat, work, ext_xx, ext_xy, dt, inv_tau, law, j0, j1,
               lx):  # pragma: no cover - compiled
    """The clocks and both Euler components of the cache block of rows ``j0:j1`` (a step's
    work on that block but for its switches, which :func:`apply_switches` takes after it, in
    raster order). ``law``: :func:`site_law`'s tuple. Returns the block's sums ``(new
    sigma_xx, new sigma_xy, n sigma_xy tau / tau_i at the start, new sigma^2, clocks run
    out)``, which :func:`euler_update_sites` adds block by block, in order. Blocks touch only
    their own sites and rows: they can be taken in any order, or at once on several threads
    (:mod:`epmflow.threaded`)."""
    sigma_y, sigma_uy, inv_x_loc, inv_x_res, tau_ratio = law
    a = j0 * lx
    b = j1 * lx
    plastic = lat.plastic[a:b]
    r = part(tau_ratio, a, b)
    # (one kernel, compiled for numbers or for per-block arrays)
    switching = run_clocks(lat.sxx[a:b], lat.sxy[a:b], plastic, lat.inert[a:b],
                           lat.clock[a:b], work.row_switches[j0:j1], dt * inv_tau,
                           part(sigma_y, a, b), part(sigma_uy, a, b), part(inv_x_loc, a, b),
                           part(inv_x_res, a, b), r)
    s_xx, _, q_xx = euler_component(lat.sxx[a:b], work.wxx[a:b], plastic, ext_xx, dt,
                                    inv_tau, r, work.row_xx[j0:j1],
                                    work.row_plastic_xx[j0:j1])
    s_xy, s_pl, q_xy = euler_component(lat.sxy[a:b], work.wxy[a:b], plastic, ext_xy, dt,
                                       inv_tau, r, work.row_xy[j0:j1],
                                       work.row_plastic_xy[j0:j1])
    return s_xx, s_xy, s_pl, q_xx + q_xy, switching


@numba.njit(**JIT_OPTIONS)
def euler_update(lat, work, par, drive, draws, ledger):  # pragma: no cover - compiled
    """One explicit Euler step with the material of ``par`` everywhere (see
    :func:`euler_update_sites`, which this is with ``sites = None``: the branch is removed
    when numba compiles it, so the uniform step is the same code as before)."""
    return euler_update_sites(lat, work, par, drive, draws, ledger, None)


@numba.njit(**JIT_OPTIONS)
def euler_update_sites(lat, work, par, drive, draws, ledger,
                       sites):  # pragma: no cover - compiled
    """One explicit Euler step over the lattice, in place (groups: :class:`Lattice`,
    :class:`Work`, :class:`Params`, :class:`~epmflow.drive.Drive`, :class:`Draws`,
    :class:`~epmflow.ledger.Ledger`), closed by :func:`~epmflow.ledger.close_step`.

    On entry ``work.wxx, work.wxy`` hold ``G * s`` of the start-of-step state and
    ``ledger.n_plastic`` the number of plastic blocks; on exit the work arrays hold the
    plastic stress rate ``s = n sigma / tau`` of the new state (the next step's source).
    Inert blocks never switch. The ledger receives the step count, the strain (the drive's
    law), the plastic count, the running sums and the yield angles; ``work``'s row sums the
    step's per-row sums. Returns the plastic shear rate ``<n sigma_xy / tau_i> / mu`` of the
    step. ``sites``: a :class:`~epmflow.material.Sites` of per-block thresholds, temperatures
    and durations that replace ``par``'s, or ``None``.
    """
    # Work on blocks of whole rows (~BLOCK_SITES blocks) so that the passes of a block stay in
    # cache: one trip through memory per step for large lattices. Blocks are visited in
    # raster order and the switches of a block touch only its own sites, so the result (and
    # the order in which the pool is used) is that of one pass over the whole lattice.
    sxx = lat.sxx
    sxy = lat.sxy
    plastic = lat.plastic
    clock = lat.clock
    wxx = work.wxx
    wxy = work.wxy
    row_switches = work.row_switches
    dt = par.dt
    inv_tau = par.inv_tau
    ly = row_switches.size
    lx = sxx.size // ly
    rb = cache_blocks(ly, lx)[0]
    law = site_law(par, sites)
    tau_ratio = law[4]
    n_plastic = ledger.n_plastic[0]
    sum_xx = 0.0
    sum_xy = 0.0
    sum_pl = 0.0
    sum_q = 0.0
    for j0 in range(0, ly, rb):
        j1 = min(ly, j0 + rb)
        s_xx, s_xy, s_pl, q, switching = block_pass(lat, work, drive.ext_xx, drive.ext_xy, dt,
                                                    inv_tau, law, j0, j1, lx)
        sum_xx += s_xx
        sum_xy += s_xy
        sum_pl += s_pl
        sum_q += q
        if switching:
            a = j0 * lx
            b = j1 * lx
            n_plastic += apply_switches(sxx[a:b], sxy[a:b], plastic[a:b], clock[a:b],
                                        row_switches[j0:j1], wxx[a:b], wxy[a:b], inv_tau,
                                        part(tau_ratio, a, b), draws.values, draws.cursor,
                                        ledger.yields[:, j0:j1])
    inv_n = 1.0 / sxx.size
    pl_rate = sum_pl * inv_n * inv_tau * par.inv_mu
    close_step(ledger, drive, dt, n_plastic, inv_n, sum_xx * inv_n, sum_xy * inv_n, pl_rate,
               sum_q * inv_n * 0.5 * par.inv_mu)
    return pl_rate


@numba.njit(**JIT_OPTIONS)
def plastic_source(stress, plastic, inv_tau, work, tau_ratio=None):  # pragma: no cover
    """``work <- n sigma / tau_i`` (arrays (2, ly, lx); ``tau_ratio``: ``None``, uniform tau,
    or the flat (ly * lx,) ``tau / tau_i`` of :class:`~epmflow.material.Sites`); returns the
    number of plastic blocks."""
    ly, lx = plastic.shape
    count = 0
    for j in range(ly):
        for i in range(lx):
            if plastic[j, i]:
                r = ratio(tau_ratio, j * lx + i)
                work[0, j, i] = stress[0, j, i] * inv_tau * r
                work[1, j, i] = stress[1, j, i] * inv_tau * r
                count += 1
            else:
                work[0, j, i] = 0.0
                work[1, j, i] = 0.0
    return count
