r"""Streamline velocities and coarse-grained convection (paper: section "Coarse-grained
convection", Appendix B), for the channel and for simple shear.

Streamline velocity
-------------------
With ``gamma_pl(y)`` the x-average of the plastic shear rate ``2 eps_pl_dot_xy = n sigma_xy /
(mu tau)`` on the row of y (start-of-step state: the rate that drives the step), the velocity
gradient of a streamline is its plastic shear rate plus the x-averaged elastic shear rate,
which mechanical equilibrium makes the same on every streamline. So

.. math::  v(y_0) = \dot\gamma_a (y_0 - y_r) + \int_{y_w}^{y_0} [\gamma_{pl}(y) -
           \bar\gamma_{pl}]\, dy \;-\; c,

on rows of unit height: the rows below, half of the own row, minus ``(y_0 / L)`` times the sum
over all rows (MODEL.md's form of Appendix B). The *affine* rate ``gamma_dot_a`` and the
references are set by the loading:

* channel between fixed walls (pressure-driven): ``gamma_dot_a = 0``, ``y_w`` the lower wall,
  ``c = 0``: ``v = 0`` on both walls;
* plane Couette (upper wall moving at ``V``): ``gamma_dot_a = V / W``, ``y_r = y_w``, ``c = 0``:
  ``v = 0`` on the lower wall and ``V`` on the upper one;
* periodic simple shear: ``gamma_dot_a`` the macroscopic rate of the step (imposed, or the
  mean plastic rate under imposed stress), ``y_r = ly / 2``, and ``c`` the mean over the rows
  of the plastic part: the frame in which the rows' mean velocity is zero (any frame gives the
  same statistics, with the random offset below). The propagator stays the lattice-frame
  periodic one: rows are permuted along x, the lattice is not sheared (no Lees-Edwards
  images), so across the periodic y boundary the outermost rows slide past each other at
  ``gamma_dot ly`` relative to the affine field; the paper's coarse-grained scheme is no more
  than that either.

Convection
----------
Each streamline's displacement ``d(y)`` integrates ``v(y)``; row ``y`` is shifted (stress,
state, clock and the propagator's work arrays) by whole blocks so that its total shift is
``floor(d(y) + u)``, where ``u`` is a random offset common to all streamlines, redrawn uniformly
in [0, 1) every ``offset_interval`` (default 10 tau) from the run's pool. Without the offset a
line slower than one block per ``offset_interval`` is never shifted relative to the lattice
while its neighbours are (artificial pinning, which the paper reports in simple shear); with
it, the rounding of every line's displacement is unbiased.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numba.extending import overload

from ..drive import Drive, strain_rate
from ..dynamics import JIT_OPTIONS, compiled
from .base import StepHook

__all__ = ["Streamlines", "streamline_coefficients", "line_velocity", "convect_rows",
           "roll_lattice_row", "ShearConvection", "Convection", "IdleConvection", "redraw_offset",
           "convect_lines", "shift_rows", "rows_to_shift"]


class Streamlines(NamedTuple):
    """Per-row coefficients of the streamline velocity at the row centres (see
    :func:`streamline_coefficients`)."""

    seg: np.ndarray  # (ly,) length of each row inside the medium
    part: np.ndarray  # (ly,) length from the row's lower edge (in the medium) to its centre
    pos: np.ndarray  # (ly,) height of the centre above the lower wall (periodic: above y = 0)
    width: float  # distance between the walls (periodic: ly)
    centre: float  # y_r of the affine part, measured like pos
    zero_mean: bool  # subtract the mean over the rows of the plastic part (periodic)


def streamline_coefficients(ly: int, walls: str) -> Streamlines:
    """The coefficients for ``walls`` = "boundary" or "centre" (a channel) or "periodic"."""
    seg = np.ones(ly)
    part = np.full(ly, 0.5)
    pos = np.arange(ly) + 0.5
    width = float(ly)
    if walls == "centre":
        seg[0] = seg[-1] = 0.5
        part[0] = 0.0
        pos = pos - 0.5
        width = float(ly - 1)
    periodic = walls == "periodic"
    return Streamlines(seg, part, pos, width, 0.5 * ly if periodic else 0.0, periodic)


@numba.njit(**JIT_OPTIONS)
def line_velocity(row_rate, geo, affine, v):  # pragma: no cover - compiled
    """``v_j = sum_{i<j} r_i seg_i + r_j part_j - (sum_i r_i seg_i / width) pos_j`` (the plastic
    part, zero at the walls), minus its row mean where ``geo.zero_mean``, plus
    ``affine (pos_j - centre)``."""
    seg = geo.seg
    part = geo.part
    pos = geo.pos
    total = 0.0
    for i in range(row_rate.size):
        total += row_rate[i] * seg[i]
    mean = total / geo.width
    below = 0.0
    for j in range(row_rate.size):
        v[j] = below + row_rate[j] * part[j] - mean * pos[j]
        below += row_rate[j] * seg[j]
    if geo.zero_mean:
        m = 0.0
        for j in range(v.size):
            m += v[j]
        m /= v.size
        for j in range(v.size):
            v[j] -= m
    if affine != 0.0:
        for j in range(v.size):
            v[j] += affine * (pos[j] - geo.centre)


@numba.njit(**JIT_OPTIONS)
def _roll_row(a, j, lx, shift, tmp):  # pragma: no cover - compiled
    base = j * lx
    for i in range(lx):
        tmp[i] = a[base + i]
    for i in range(lx):
        a[base + (i + shift) % lx] = tmp[i]


@numba.njit(**JIT_OPTIONS)
def roll_lattice_row(lat, j, lx, shift, tmp, tmp_u8):  # pragma: no cover - compiled
    """Shift row ``j`` of the state (stress, clock, plastic state) by ``shift`` blocks."""
    _roll_row(lat.sxx, j, lx, shift, tmp)
    _roll_row(lat.sxy, j, lx, shift, tmp)
    _roll_row(lat.clock, j, lx, shift, tmp)
    _roll_row(lat.plastic, j, lx, shift, tmp_u8)


@numba.njit(**JIT_OPTIONS)
def redraw_offset(step, offset_steps, random_offset, offset, values,
                  cursor):  # pragma: no cover - compiled
    """The random offset common to all streamlines, redrawn at every multiple of
    ``offset_steps``: ``offset[0] = 1 - exp(-E)`` with ``E = values[cursor[0]]`` the next
    Exp(1) value of the run's pool (``cursor`` advanced), or 0 without ``random_offset``. The
    one redraw of every path (the hooks' and the thinned steps')."""
    if step % offset_steps == 0:
        if random_offset:
            c = cursor[0]
            offset[0] = -math.expm1(-values[c])
            cursor[0] = c + 1
        else:
            offset[0] = 0.0


@numba.njit(**JIT_OPTIONS)
def rows_to_shift(line_disp, row_shift, offset):  # pragma: no cover - compiled
    """Whether some row's ``floor(line_disp + offset)`` differs from its shift."""
    for j in range(line_disp.size):
        if np.int64(math.floor(line_disp[j] + offset)) != row_shift[j]:
            return True
    return False


@numba.njit(**JIT_OPTIONS)
def shift_rows(lat, work, line_disp, row_shift, offset, counting, shift_counts, tmp,
               tmp_u8):  # pragma: no cover - compiled
    """Shift every row whose ``floor(line_disp + offset)`` changed (stress, state, clock, the
    work arrays), counting the shifts in ``shift_counts`` when ``counting``. Returns the
    number of rows shifted. ``tmp_u8 = None`` (:meth:`Convection.idle`): nothing, compiled to
    nothing (numba removes the branch that does not apply)."""
    if tmp_u8 is None:
        return 0
    ly = line_disp.size
    lx = lat.sxx.size // ly
    moved = 0
    for j in range(ly):
        target_shift = np.int64(math.floor(line_disp[j] + offset))
        move = target_shift - row_shift[j]
        if move != 0:
            k = move % lx
            _roll_row(lat.sxx, j, lx, k, tmp)
            _roll_row(lat.sxy, j, lx, k, tmp)
            _roll_row(lat.clock, j, lx, k, tmp)
            _roll_row(work.wxx, j, lx, k, tmp)
            _roll_row(work.wxy, j, lx, k, tmp)
            _roll_row(lat.plastic, j, lx, k, tmp_u8)
            row_shift[j] = target_shift
            moved += 1
            if counting:
                shift_counts[j] += 1.0
    return moved


@numba.njit(**JIT_OPTIONS)
def move_lines(velocity, line_disp, dt):  # pragma: no cover - compiled
    """``line_disp += velocity dt``."""
    for j in range(velocity.size):
        line_disp[j] += velocity[j] * dt


@numba.njit(**JIT_OPTIONS)
def convect_rows(lat, work, velocity, line_disp, row_shift, dt, offset, convection,
                 counting, shift_counts, tmp, tmp_u8):  # pragma: no cover - compiled
    """``line_disp += velocity dt`` (:func:`move_lines`); with ``convection``, shift every
    row whose ``floor(line_disp + offset)`` changed (:func:`shift_rows`). Returns the number
    of rows shifted."""
    move_lines(velocity, line_disp, dt)
    if convection:
        return shift_rows(lat, work, line_disp, row_shift, offset, counting, shift_counts,
                          tmp, tmp_u8)
    return 0


class Convection(NamedTuple):
    """Convection in periodic simple shear as the kernels take it: the hook's settings and
    arrays and views of the state's (rebuilt by :meth:`ShearConvection.arrays` when the
    state is replaced)."""

    geo: Streamlines
    inv_lx_mu_tau: float  # 1 / (lx mu tau): a row's sum of n sigma_xy -> its plastic rate
    offset_steps: int
    random_offset: bool
    velocity: np.ndarray  # (ly,)
    line_disp: np.ndarray  # (ly,) the state's streamline displacements
    row_shift: np.ndarray  # (ly,) int64, the state's row shifts
    offset: np.ndarray  # (1,) the state's common random offset
    shift_counts: np.ndarray  # (ly,) row shifts since t = 0
    row_rate: np.ndarray  # (ly,) scratch
    tmp: np.ndarray  # (lx,) scratch
    tmp_u8: np.ndarray  # (lx,) uint8 scratch

    @classmethod
    def idle(cls) -> Convection:
        """Empty arrays, for a compiled path whose run has no convection: an
        :class:`IdleConvection`, whose type tells the kernels to compile to nothing
        (:func:`convect_lines` returns ``False``, :func:`shift_rows` 0), so that a run without
        convection does not compile its kernels (~6 s of a cold start of the thinned path)."""
        z = np.zeros(0)
        return IdleConvection(streamline_coefficients(1, "periodic"), 0.0, 1, False, z, z,
                              np.zeros(0, dtype=np.int64), np.zeros(1), z, z, z, None)


class IdleConvection(Convection):
    """:class:`Convection` of a run without convection (:meth:`Convection.idle`): a type of
    its own for numba, with ``tmp_u8 = None``."""

    __slots__ = ()


@numba.njit(**JIT_OPTIONS)
def streamline_velocities(conv, drive, row_sum):  # pragma: no cover - compiled
    """``conv.velocity`` of the step from ``row_sum`` (each row's sum of ``n sigma_xy`` at
    the start of the step); the affine rate is the drive's strain rate
    (:func:`~epmflow.drive.strain_rate`) of the mean plastic rate."""
    ly = row_sum.size
    mean = 0.0
    for j in range(ly):
        r = row_sum[j] * conv.inv_lx_mu_tau
        conv.row_rate[j] = r
        mean += r
    line_velocity(conv.row_rate, conv.geo, strain_rate(drive, mean / ly), conv.velocity)


def convect_lines(conv, drive, row_sum, dt, step, values, cursor):
    """After the step that ends at lattice step ``step``: the offset redraw
    (:func:`redraw_offset`), the streamline velocities (:func:`streamline_velocities`) and
    displacements. Returns whether some row must now be shifted (:func:`shift_rows`).
    Callable from Python and from kernels; for an :class:`IdleConvection` (compiled: nothing)
    ``False``."""
    if isinstance(conv, IdleConvection):
        return False
    return _convect_lines(conv, drive, row_sum, dt, step, values, cursor)


@overload(convect_lines, inline="always", jit_options=JIT_OPTIONS)
def _convect_lines_overload(conv, drive, row_sum, dt, step, values,
                            cursor):  # pragma: no cover - compiled
    if isinstance(conv, types.BaseNamedTuple) and conv.instance_class is IdleConvection:
        return lambda conv, drive, row_sum, dt, step, values, cursor: False
    return lambda conv, drive, row_sum, dt, step, values, cursor: _convect_lines(
        conv, drive, row_sum, dt, step, values, cursor)


@numba.njit(**JIT_OPTIONS)
def _convect_lines(conv, drive, row_sum, dt, step, values,
                   cursor):  # pragma: no cover - compiled
    """:func:`convect_lines` of a run with convection."""
    redraw_offset(step, conv.offset_steps, conv.random_offset, conv.offset, values, cursor)
    streamline_velocities(conv, drive, row_sum)
    move_lines(conv.velocity, conv.line_disp, dt)
    return rows_to_shift(conv.line_disp, conv.row_shift, conv.offset[0])


@numba.njit(**JIT_OPTIONS)
def _shear_post_step(lat, work, conv, drive, dt, step, values,
                     cursor):  # pragma: no cover - compiled
    """The hook's step: :func:`convect_lines`' work, the rows shifted as they move."""
    redraw_offset(step, conv.offset_steps, conv.random_offset, conv.offset, values, cursor)
    streamline_velocities(conv, drive, work.row_plastic_xy)
    convect_rows(lat, work, conv.velocity, conv.line_disp, conv.row_shift, dt, conv.offset[0],
                 True, True, conv.shift_counts, conv.tmp, conv.tmp_u8)


class ShearConvection(StepHook):
    """Coarse-grained convection in periodic simple shear (``[convection] enabled``): the
    velocities and shifts of the module docstring, every step. Its compiled kernels
    (:func:`convect_lines`, :func:`shift_rows`) are also what the thinned steps call."""

    name = "convection"
    needs = frozenset({"row_plastic_rates", "moves_rows", "draws"})

    def __init__(self, sim):
        super().__init__(sim)
        cfg = sim.config.convection
        ly, lx = sim.shape
        self.geo = streamline_coefficients(ly, "periodic")
        self.random_offset = bool(cfg.random_offset)
        self.offset_steps = max(1, int(round(cfg.offset_interval / sim.dt)))
        m = sim.material
        self.inv_lx_mu_tau = 1.0 / (lx * m.mu * m.tau)
        self.velocity = np.zeros(ly)
        self.shift_counts = np.zeros(ly)  # row shifts since t = 0
        self._row_rate = np.zeros(ly)
        self._tmp = np.zeros(lx)
        self._tmp_u8 = np.zeros(lx, dtype=np.uint8)
        self._conv = None
        if sim.state.step == 0 and not sim.restoring:
            st = sim.state
            draws = sim.pool.draws
            redraw_offset(0, 1, self.random_offset, st.offset_cell, draws.values, draws.cursor)
        self._post_step = None  # compiled on first use, for these argument types

    def arrays(self) -> Convection:
        """The kernels' view of the hook and of the current state."""
        st = self.sim.state
        conv = self._conv
        if conv is None or conv.line_disp is not st.line_displacement:
            conv = self._conv = Convection(
                self.geo, self.inv_lx_mu_tau, self.offset_steps, self.random_offset,
                self.velocity, st.line_displacement, st.row_shift, st.offset_cell,
                self.shift_counts, self._row_rate, self._tmp, self._tmp_u8)
        return conv

    def after_update(self, drive: Drive) -> None:
        sim = self.sim
        draws = sim.draws
        args = (sim.lattice, sim.work, self.arrays(), drive, sim.dt, sim.state.step,
                draws.values, draws.cursor)
        if self._post_step is None:
            self._post_step = compiled(_shear_post_step, *args)
        self._post_step(*args)

    def get_state(self) -> dict[str, np.ndarray]:
        return {"shift_counts": self.shift_counts.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self.shift_counts[...] = state["shift_counts"]

    def attrs(self) -> dict:
        cfg = self.sim.config.convection
        return {"convection": 1, "random_offset": int(cfg.random_offset),
                "offset_interval": cfg.offset_interval,
                "convection_shifts": float(self.shift_counts.sum())}
