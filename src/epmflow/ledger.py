r"""The step ledger: everything a step closes, written by one compiled function.

Every stepping path (:mod:`epmflow.steppers`) updates stresses and states its own way, but all
of them close a step identically: the step count, the macroscopic strain (the drive's law,
:func:`epmflow.drive.strain_rate`), the number of plastic blocks and the running sums behind
the recorded interval means. A :class:`Ledger` holds these, as views of arrays owned by the
:class:`~epmflow.simulation.Simulation` (the kernels change them in place), and
:func:`close_step` (one step) and :func:`close_drift` (``k`` steps with no plastic block,
under the drive alone: the closed form a stepper uses where it skips steps) are their only
writers. The yield-angle sums of each row are recorded by :func:`record_yield` at the
switches.

The running sums
----------------
:class:`Sums` names them; the recorder turns their increments over a sample interval into
the series of a run (:data:`SERIES`: each sum's series name, units and description). Each is a
lattice mean per step, summed over the steps:

* ``steps``: 1 per step;
* ``stress_xx``, ``stress_xy``: ``<sigma_xx>``, ``<sigma_xy>`` after the step;
* ``plastic_fraction``: the fraction of plastic blocks after the step's switches;
* ``plastic_rate``: ``<n sigma_xy / tau_i> / mu`` at the start of the step (the rate that
  drives it);
* ``elastic_energy``: ``<|sigma|^2> / (2 mu)`` after the step, the mean elastic energy
  density of the block stresses. With ``sigma = 2 mu eps`` (MODEL.md) and ``sigma_yy =
  -sigma_xx``, ``w = sigma_ij eps_ij / 2 = (sigma_xx^2 + sigma_xy^2) / (2 mu)``; a block under
  pure shear ``sigma_xy = mu gamma`` stores ``sigma_xy gamma / 2``.

Adding an interval-mean observable is a field of :class:`Sums` (and its position's name,
:data:`STEPS` ...), its entry in :data:`SERIES`, an argument of :func:`close_step` and
:func:`close_drift`, and its value in each stepper's kernel (see docs/design.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from .drive import strain_rate

__all__ = ["Ledger", "Sums", "SUMS", "SERIES", "STEPS", "STRESS_XX", "STRESS_XY",
           "PLASTIC_FRACTION", "PLASTIC_RATE", "ELASTIC_ENERGY", "close_step", "close_drift",
           "drift_energy", "record_yield", "new_ledger", "blank_ledger", "take_device_close"]


class Sums(NamedTuple):
    """The running sums, each a (1,) view of the backing vector (order :data:`SUMS`)."""

    steps: np.ndarray
    stress_xx: np.ndarray
    stress_xy: np.ndarray
    plastic_fraction: np.ndarray
    plastic_rate: np.ndarray
    elastic_energy: np.ndarray

    @classmethod
    def over(cls, vector: np.ndarray) -> Sums:
        """Views of ``vector`` (len(SUMS),)."""
        return cls(*(vector[k:k + 1] for k in range(len(cls._fields))))


SUMS: tuple[str, ...] = Sums._fields
"""The names of the running sums, in the order of the backing vector (``Simulation.totals``)."""

# Their positions in ``Ledger.totals``, the kernels' names for them (compile-time constants)
STEPS, STRESS_XX, STRESS_XY, PLASTIC_FRACTION, PLASTIC_RATE, ELASTIC_ENERGY = range(len(SUMS))

SERIES: dict[str, tuple[str, str, str]] = {
    "stress_xx": ("mean_stress_xx", "sigma_y", "lattice mean of sigma_xx over the sample "
                                               "interval"),
    "stress_xy": ("mean_stress_xy", "sigma_y", "lattice mean of sigma_xy (macroscopic shear "
                                               "stress) over the sample interval"),
    "plastic_fraction": ("plastic_fraction", "1", "fraction of plastic blocks, mean over the "
                                                  "sample interval"),
    "plastic_rate": ("plastic_shear_rate", "1/tau", "mean plastic shear rate "
                                                    "<n sigma_xy/tau_i>/mu over the sample "
                                                    "interval"),
    "elastic_energy": ("mean_elastic_energy", "sigma_y^2/mu",
                       "lattice mean of the elastic energy density (sigma_xx^2 + "
                       "sigma_xy^2)/(2 mu) of the block stresses, mean over the sample "
                       "interval"),
}
"""Sum name -> (series name, units, long_name) of the interval mean recorded from it (every
sum but ``steps``, the divisor)."""


class Ledger(NamedTuple):
    """What a step closes (views of the Simulation's arrays; kernels write them in place).

    Five arrays, so that a compiled call unboxes five (numba allocates a ``MemInfo`` for
    every array inside an argument on every call: the ledger is passed to the kernels of
    every step). Kernels index ``totals`` by the constants of this module (:data:`STEPS`,
    ...) and ``yields`` by row; Python reads them through :attr:`sums` and the ``yield_*``
    rows.

    Attributes
    ----------
    step : ndarray, shape (1,), int64
        Steps since t = 0 (the state's ``step``).
    strain : ndarray, shape (1,)
        The macroscopic shear strain (the state's ``strain``).
    n_plastic : ndarray, shape (1,), int64
        Plastic blocks.
    totals : ndarray, shape (len(SUMS),)
        The running sums, in the order :data:`SUMS`.
    yields : ndarray, shape (3, ly)
        Per row: blocks that yielded, sums of ``cos 4 theta`` and ``sin 4 theta`` of their
        principal directions (:func:`record_yield`).
    """

    step: np.ndarray
    strain: np.ndarray
    n_plastic: np.ndarray
    totals: np.ndarray
    yields: np.ndarray

    @property
    def sums(self) -> Sums:
        """The running sums by name (views of :attr:`totals`)."""
        return Sums.over(self.totals)

    @property
    def yield_count(self) -> np.ndarray:
        return self.yields[0]

    @property
    def yield_cos(self) -> np.ndarray:
        return self.yields[1]

    @property
    def yield_sin(self) -> np.ndarray:
        return self.yields[2]


def new_ledger(step: np.ndarray, strain: np.ndarray, n_plastic: np.ndarray,
               totals: np.ndarray, yields: np.ndarray) -> Ledger:
    """A ledger over the given arrays (``totals`` (len(SUMS),), ``yields`` (3, ly))."""
    return Ledger(step, strain, n_plastic, totals, yields)


@numba.njit(inline="always", cache=True, nogil=True)
def close_step(ledger, drive, dt, n_plastic, inv_n, mean_xx, mean_xy, pl_rate,
               mean_energy):  # pragma: no cover - compiled
    """Close one step: ``n_plastic`` blocks plastic after it, lattice means ``mean_xx``,
    ``mean_xy`` and ``mean_energy`` of the new stresses, mean plastic rate ``pl_rate`` at its
    start (``inv_n = 1 / N``). The only place a step's count, strain and sums are written.

    (Inlined: each caller's floating-point flags apply, as when the lines stood in each.)"""
    ledger.step[0] += 1
    ledger.strain[0] += dt * strain_rate(drive, pl_rate)
    ledger.n_plastic[0] = n_plastic
    s = ledger.totals
    s[STEPS] += 1.0
    s[STRESS_XX] += mean_xx
    s[STRESS_XY] += mean_xy
    s[PLASTIC_FRACTION] += n_plastic * inv_n
    s[PLASTIC_RATE] += pl_rate
    s[ELASTIC_ENERGY] += mean_energy


@numba.njit(inline="always", cache=True, nogil=True)
def drift_energy(ref_energy, ref_xx, ref_xy, ext_xx, ext_xy, inv_mu,
                 t):  # pragma: no cover - compiled
    """The mean energy ``<|R + e t|^2> / (2 mu)`` of the field ``R + e t`` (``e =
    Sigma_ext_dot``) from that of ``R`` (``ref_energy``) and its means: ``E_R + t (e . <R>) /
    mu + t^2 |e|^2 / (2 mu)``."""
    lin = (ext_xx * ref_xx + ext_xy * ref_xy) * inv_mu
    quad = 0.5 * (ext_xx * ext_xx + ext_xy * ext_xy) * inv_mu
    return ref_energy + t * (lin + t * quad)


@numba.njit(inline="always", cache=True, nogil=True)
def close_drift(ledger, drive, dt, q0, k, ref_xx, ref_xy, ref_energy, inv_mu, n_after,
                inv_n):  # pragma: no cover - compiled
    """Close ``k`` steps taken with no plastic block, under the drive alone: the stresses
    are ``sigma(q) = R + q dt Sigma_ext_dot`` for the steps ``q = q0 + 1 .. q0 + k``, with
    lattice means ``ref_xx[0]``, ``ref_xy[0]`` and mean energy ``ref_energy[0]`` of ``R``
    (one-element arrays); ``n_after`` blocks are plastic after the last step (its switches).
    The sums are added step by step, in order (so that they do not depend on where a caller
    cuts the stretch, nor on how a compiler would vectorise the loop); the energy is the
    closed form of :func:`drift_energy`."""
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    rate = strain_rate(drive, 0.0)
    s = ledger.totals
    for q in range(q0 + 1, q0 + k + 1):
        s[STEPS] += 1.0
        s[STRESS_XX] += ref_xx[0] + q * dt * ext_xx
        s[STRESS_XY] += ref_xy[0] + q * dt * ext_xy
        ledger.strain[0] += dt * rate
        s[ELASTIC_ENERGY] += drift_energy(ref_energy[0], ref_xx[0], ref_xy[0], ext_xx,
                                          ext_xy, inv_mu, q * dt)
    ledger.step[0] += k
    ledger.n_plastic[0] = n_after
    s[PLASTIC_FRACTION] += n_after * inv_n


@numba.njit(inline="always", cache=True, nogil=True)
def record_yield(yields, j, sxx, sxy):  # pragma: no cover - compiled
    """Add a yielding block of row ``j`` with stress ``(sxx, sxy)`` to ``yields`` (3, ly):
    ``yields[0, j] += 1``, ``yields[1, j] += cos(4 theta)``, ``yields[2, j] += sin(4 theta)``,
    ``theta = atan2(sxx, sxy) / 2`` the principal direction of the stress (0 for a pure shear
    stress of either sign). theta is axial with period 90 degrees (folded into [-45, 45)), so
    its circular statistics are those of ``4 theta = 2 atan2(sxx, sxy)``: ``cos = (sxy^2 -
    sxx^2) / |sigma|^2``, ``sin = 2 sxx sxy / |sigma|^2`` (see
    :func:`epmflow.dynamics.axial_statistics`)."""
    r2 = sxx * sxx + sxy * sxy
    if r2 > 0.0:
        yields[0, j] += 1.0
        yields[1, j] += (sxy * sxy - sxx * sxx) / r2
        yields[2, j] += 2.0 * sxx * sxy / r2


def blank_ledger(ly: int, n_plastic: int = 0, step: int = 0, strain: float = 0.0) -> Ledger:
    """A ledger over fresh arrays (a lattice of ``ly`` rows), for kernels called outside a
    :class:`~epmflow.simulation.Simulation` (tests, benchmarks)."""
    return new_ledger(np.array([step], dtype=np.int64), np.array([float(strain)]),
                      np.array([n_plastic], dtype=np.int64), np.zeros(len(SUMS)),
                      np.zeros((3, ly)))


def take_device_close(ledger: Ledger, steps: int, strain: float, n_plastic: int,
                      sums: np.ndarray) -> None:
    """Take into the ledger ``steps`` steps closed on a device (the GPU backend, whose kernel
    source applies the terms of :func:`close_step` to device copies of the strain and the
    sums, :data:`epmflow.steppers.gpu.DEVICE_SUMS`): the new strain, plastic count and sums."""
    ledger.step[0] += int(steps)
    ledger.strain[0] = float(strain)
    ledger.n_plastic[0] = int(n_plastic)
    ledger.totals[:] = np.asarray(sums, dtype=float)
