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

from ..dynamics import _JIT, Drive, compiled
from .base import StepHook, draw_uniform

__all__ = ["Streamlines", "streamline_coefficients", "line_velocity", "convect_rows",
           "roll_lattice_row", "ShearConvection"]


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


@numba.njit(**_JIT)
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


@numba.njit(**_JIT)
def _roll_row(a, j, lx, shift, tmp):  # pragma: no cover - compiled
    base = j * lx
    for i in range(lx):
        tmp[i] = a[base + i]
    for i in range(lx):
        a[base + (i + shift) % lx] = tmp[i]


@numba.njit(**_JIT)
def roll_lattice_row(lat, j, lx, shift, tmp, tmp_u8):  # pragma: no cover - compiled
    """Shift row ``j`` of the state (stress, clock, plastic state) by ``shift`` blocks."""
    _roll_row(lat.sxx, j, lx, shift, tmp)
    _roll_row(lat.sxy, j, lx, shift, tmp)
    _roll_row(lat.clock, j, lx, shift, tmp)
    _roll_row(lat.plastic, j, lx, shift, tmp_u8)


@numba.njit(**_JIT)
def convect_rows(lat, work, velocity, line_disp, row_shift, dt, offset, convection,
                 counting, shift_counts, tmp, tmp_u8):  # pragma: no cover - compiled
    """``line_disp += velocity dt``; with ``convection``, shift every row whose
    ``floor(line_disp + offset)`` changed (stress, state, clock, the work arrays), counting
    the shifts in ``shift_counts`` when ``counting``. Returns the number of rows shifted."""
    ly = velocity.size
    lx = lat.sxx.size // ly
    for j in range(ly):
        line_disp[j] += velocity[j] * dt
    moved = 0
    if convection:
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


@numba.njit(**_JIT)
def _shear_post_step(lat, work, geo, inv_lx_mu_tau, imposed, imposed_rate, dt, offset,
                     velocity, line_disp, row_shift, shift_counts, tmp,
                     tmp_u8):  # pragma: no cover - compiled
    ly = velocity.size
    row_rate = np.empty(ly)
    mean = 0.0
    for j in range(ly):
        row_rate[j] = work.row_plastic_xy[j] * inv_lx_mu_tau
        mean += row_rate[j]
    affine = imposed_rate if imposed else mean / ly
    line_velocity(row_rate, geo, affine, velocity)
    return convect_rows(lat, work, velocity, line_disp, row_shift, dt, offset, True, True,
                        shift_counts, tmp, tmp_u8)


class ShearConvection(StepHook):
    """Coarse-grained convection in periodic simple shear (``[convection] enabled``): the
    velocities and shifts of the module docstring, every step."""

    name = "convection"

    def __init__(self, sim):
        super().__init__(sim)
        cfg = sim.config.convection
        ly, lx = sim.shape
        self.geo = streamline_coefficients(ly, "periodic")
        self.random_offset = cfg.random_offset
        self.offset_steps = max(1, int(round(cfg.offset_interval / sim.dt)))
        m = sim.material
        self._inv = 1.0 / (lx * m.mu * m.tau)
        self.velocity = np.zeros(ly)
        self.shift_counts = np.zeros(ly)  # row shifts since t = 0
        self._tmp = np.zeros(lx)
        self._tmp_u8 = np.zeros(lx, dtype=np.uint8)
        if sim.state.step == 0 and not sim.restoring:
            self.redraw_offset()
        self._post_step = None  # compiled on first use, for these argument types

    def redraw_offset(self) -> None:
        st = self.sim.state
        st.convection_offset = draw_uniform(self.sim.pool) if self.random_offset else 0.0

    def after_update(self, drive: Drive) -> None:
        sim = self.sim
        st = sim.state
        if st.step % self.offset_steps == 0:
            self.redraw_offset()
        args = (sim.lattice, sim.work, self.geo, self._inv, bool(drive.imposed),
                float(drive.imposed_rate), sim.dt, st.convection_offset, self.velocity,
                st.line_displacement, st.row_shift, self.shift_counts, self._tmp, self._tmp_u8)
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
