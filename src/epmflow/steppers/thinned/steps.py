"""The thinned steps themselves (:func:`thinned_steps`), in the pieces a step is made of:
the firings of the dominating clocks, the sources' recoveries, the explicit Euler step of the
sources (with the lattice means and the energy), the switches (ending the segment or going
on with it), each step closed in the ledger (:func:`epmflow.ledger.close_step`; steps with
no source by :func:`~epmflow.ledger.close_drift`), and convection with the hook's kernels
(:func:`epmflow.hooks.convection.convect_lines`, :func:`~epmflow.hooks.convection.shift_rows`).

The pieces are inlined into :func:`thinned_steps` when numba compiles it (one function, the
floating-point flags of the whole as before the split).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ...dynamics import FAST_MATH, JIT_OPTIONS, vexp
from ...hooks.convection import convect_lines, shift_rows
from ...ledger import close_drift, close_step, drift_energy, record_yield
from ..base import MIN_STRETCH
from ..sparse import add_columns
from .segment import (
    CHUNK,
    LATER,
    RETIRED_MAX,
    _add_norms,
    _budget,
    _chunk_min,
    _first_fire,
    _lazy_stress,
    _rebase_pass,
    _tab_index,
    compact_pairs,
    open_segment,
    pair_matrices,
    peek_segment,
    project_field,
    renew_segment,
)

__all__ = ["thinned_steps"]

_INLINE = dict(inline="always", fastmath=FAST_MATH, **JIT_OPTIONS)


@numba.njit(**_INLINE)
def _fire(m, lat, par, drive, draws, seg, cols):  # pragma: no cover - compiled
    """The firings of the dominating clocks at step ``m``: each candidate's stress from the
    lazy field, accepted with probability ``p / pbar`` (a yield, left in ``seg.cand``) or
    rejected (``-1``, a fresh clock). Returns ``(candidates, yields)``."""
    sigma_y = par.sigma_y
    sigma_uy = par.sigma_uy
    inv_x_loc = 1.0 / par.x_loc
    dto = par.dt * par.inv_tau
    fire = seg.fire
    cmin = seg.cmin
    cand = seg.cand
    pool = draws.values
    n = fire.size
    lx = n // cols.ly
    t_m = m * par.dt
    count = seg.count[0]
    nc = 0
    if seg.next_fire[0] == m:
        for ci in range(cmin.size):
            if cmin[ci] == m:
                for k in range(ci * CHUNK, min(n, (ci + 1) * CHUNK)):
                    if fire[k] == m:
                        cand[nc] = k
                        nc += 1
    c = draws.cursor[0]
    yields = 0
    for q in range(nc):
        k = cand[q]
        vxx, vxy = _lazy_stress(k, t_m, seg.base, seg.idx, seg.acc, count, cols.table,
                                cols.periodic, cols.ly, lx, drive.ext_xx, drive.ext_xy)
        norm = math.sqrt(vxx * vxx + vxy * vxy)
        b = seg.bound[k]
        e_accept = pool[c]
        fresh = pool[c + 1]
        c += 2
        accept = False
        if norm > sigma_uy:
            r = dto * vexp((norm - sigma_y) * inv_x_loc)
            if r > b * (1.0 + 1e-9):
                seg.violations[0] += 1
            # accept with probability p / pbar: Exp(1) >= ln(pbar / p)
            accept = e_accept >= math.log(-math.expm1(-b) / -math.expm1(-r))
        seg.sclock[k] = fresh
        seg.ref[k] = m + 1
        if accept:
            fire[k] = LATER
            yields += 1
        else:
            fire[k] = m + 1 + _first_fire(fresh, b)
            cand[q] = -1
    draws.cursor[0] = c
    if nc:
        seg.firings[0] += nc
        nxt = LATER
        for ci in range(cmin.size):
            if cmin[ci] == m:
                cmin[ci] = _chunk_min(fire, ci * CHUNK, min(n, (ci + 1) * CHUNK))
            nxt = min(nxt, cmin[ci])
        seg.next_fire[0] = nxt
    return nc, yields


@numba.njit(**_INLINE)
def _recoveries(lat, par, seg):  # pragma: no cover - compiled
    """The sources' recovery clocks run down with the rates at the start of the step;
    returns how many ran out."""
    inv_x_res = 1.0 / par.x_res
    dto = par.dt * par.inv_tau
    clock = lat.clock
    recoveries = 0
    for a in range(seg.count[0]):
        k = seg.idx[a]
        norm = math.sqrt(seg.pst[0, a] ** 2 + seg.pst[1, a] ** 2)
        v = clock[k] - vexp((par.sigma_uy - norm) * inv_x_res) * dto
        clock[k] = v
        recoveries += v <= 0.0
    return recoveries


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _correlate(count, mpp, work):  # pragma: no cover - compiled
    """``z = M_PP s_P`` into ``work[4:6]`` (the sources ``s`` in ``work[2:4]``)."""
    for a in range(count):
        zx = 0.0
        zy = 0.0
        for b in range(count):
            zx += mpp[0, a, b] * work[2, b] + mpp[1, a, b] * work[3, b]
            zy += mpp[2, a, b] * work[2, b] + mpp[3, a, b] * work[3, b]
        work[4, a] = zx
        work[5, a] = zy


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _project_step(count, dt, ce_x, ce_y, proj, work):  # pragma: no cover - compiled
    """The sums ``sum_l s_l . Y_l`` and ``sum_l s_l . z_l`` of a step, then every
    projection's change ``Y_l += dt (C^T e + z_l)``."""
    s_y = 0.0
    s_z = 0.0
    for a in range(count):
        sx = work[2, a]
        sy = work[3, a]
        s_y += sx * proj[0, a] + sy * proj[1, a]
        s_z += sx * work[4, a] + sy * work[5, a]
        proj[0, a] += dt * (ce_x + work[4, a])
        proj[1, a] += dt * (ce_y + work[5, a])
    return s_y, s_z


@numba.njit(fastmath=FAST_MATH, **JIT_OPTIONS)
def _energy_change(mean_xx, mean_xy, ext_xx, ext_xy, dmx, dmy, s_y, s_z, dt, inv_n,
                   inv_mu):  # pragma: no cover - compiled
    """A step's change of the mean energy, ``Delta Q / (2 mu N)`` (the segment module's
    docstring): ``mean`` the lattice means at the start of the step, ``dm = sum_l C s_l``,
    ``s_y = sum_l s_l . Y_l``, ``s_z = sum_l s_l . z_l``. (Not inlined: its products are
    not shared with the means' update, whose rounding stays that of earlier versions.)"""
    return inv_mu * (dt * (ext_xx * mean_xx + ext_xy * mean_xy + s_y * inv_n)
                     + 0.5 * dt * dt * (ext_xx * ext_xx + ext_xy * ext_xy
                                        + (2.0 * (ext_xx * dmx + ext_xy * dmy) + s_z)
                                        * inv_n))


@numba.njit(**_INLINE)
def _euler_sources(m, par, drive, seg, cols, norms, rowsum, convecting,
                   inv_n):  # pragma: no cover - compiled
    """The explicit Euler step of the sources (``sigma_P += dt (ext + G_PP s_P)``), their
    accumulated sources, the lattice means and the energy (module docstring of
    :mod:`~epmflow.steppers.thinned.segment`). Returns the mean plastic rate of the step."""
    count = seg.count[0]
    work = seg.work
    pst = seg.pst
    gpp = seg.gpp
    mpp = seg.mpp
    proj = seg.proj
    colsum = norms.colsum
    dt = par.dt
    inv_tau = par.inv_tau
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    lx = seg.fire.size // cols.ly
    for a in range(count):
        work[2, a] = pst[0, a] * inv_tau
        work[3, a] = pst[1, a] * inv_tau
    for a in range(count):
        rx = 0.0
        ry = 0.0
        for b in range(count):
            rx += gpp[0, a, b] * work[2, b] + gpp[1, a, b] * work[3, b]
            ry += gpp[2, a, b] * work[2, b] + gpp[3, a, b] * work[3, b]
        work[0, a] = rx
        work[1, a] = ry
    _correlate(count, mpp, work)
    # C^T e: the drive's part of the change of every projection
    ce_x = colsum[0, 0] * ext_xx + colsum[0, 2] * ext_xy
    ce_y = colsum[0, 1] * ext_xx + colsum[0, 3] * ext_xy
    s_y, s_z = _project_step(count, dt, ce_x, ce_y, proj, work)
    pl_xy = 0.0
    dmx = 0.0
    dmy = 0.0
    for a in range(count):
        sx = work[2, a]
        sy = work[3, a]
        pl_xy += pst[1, a]
        if convecting:
            rowsum[seg.idx[a] // lx] += pst[1, a]
        r = 0 if cols.periodic else seg.idx[a] // lx
        dmx += colsum[r, 0] * sx + colsum[r, 1] * sy
        dmy += colsum[r, 2] * sx + colsum[r, 3] * sy
        seg.acc[0, a] += dt * sx
        seg.acc[1, a] += dt * sy
        pst[0, a] += dt * (ext_xx + work[0, a])
        pst[1, a] += dt * (ext_xy + work[1, a])
    inv_mu = par.inv_mu
    if count:
        seg.energy[0] += _energy_change(seg.mean_xx[0], seg.mean_xy[0], ext_xx, ext_xy, dmx,
                                        dmy, s_y, s_z, dt, inv_n, inv_mu)
        seg.mean_xx[0] += dt * (ext_xx + dmx * inv_n)
        seg.mean_xy[0] += dt * (ext_xy + dmy * inv_n)
    else:  # the same expressions as in a skip (close_drift)
        seg.mean_xx[0] = seg.ref_xx[0] + (m + 1) * dt * ext_xx
        seg.mean_xy[0] = seg.ref_xy[0] + (m + 1) * dt * ext_xy
        seg.energy[0] = drift_energy(seg.ref_energy[0], seg.ref_xx[0], seg.ref_xy[0], ext_xx,
                                     ext_xy, inv_mu, (m + 1) * dt)
    return pl_xy * inv_n * inv_tau * inv_mu


@numba.njit(**_INLINE)
def _end_segment(nc, lat, par, drive, draws, ledger, seg, cols):  # pragma: no cover
    """Close the segment at the end of the step (the field evaluated into the state), then
    apply the step's switches to the state."""
    plastic = lat.plastic
    clock = lat.clock
    lx = clock.size // cols.ly
    peek_segment(lat, par, drive, seg, cols)
    seg.open[0] = 0
    for q in range(nc):
        k = seg.cand[q]
        if k >= 0:
            plastic[k] = 1
            clock[k] = seg.sclock[k]
            record_yield(ledger.yields, k // lx, lat.sxx[k], lat.sxy[k])
    c = draws.cursor[0]
    for a in range(seg.count[0]):
        k = seg.idx[a]
        if clock[k] <= 0.0:
            plastic[k] = 0
            clock[k] = draws.values[c]
            c += 1
    draws.cursor[0] = c


@numba.njit(**_INLINE)
def _retire(nc, m1, lat, par, drive, draws, seg, cols, norms):  # pragma: no cover
    """The sources whose recovery clock ran out: elastic again, each with a bound of its own
    stress plus the budgets still running (listed after the candidates in ``seg.cand``), its
    accumulated source folded into the start field, the lists and pair matrices compacted.
    Returns ``(recovered, renewing)``: ``renewing`` if the segment must be renewed (one ran
    past its budget in its last step, or more than ``RETIRED_MAX`` retired; the pair
    matrices are then left to the renewal)."""
    plastic = lat.plastic
    clock = lat.clock
    idx = seg.idx
    pst = seg.pst
    acc = seg.acc
    budget = seg.budget
    gone = seg.gone
    ly = cols.ly
    lx = clock.size // ly
    count = seg.count[0]
    rest = (seg.horizon[0] - m1) * par.dt
    c = draws.cursor[0]
    nrec = 0
    overrun = False
    for a in range(count):
        k = idx[a]
        if clock[k] <= 0.0:
            gone[a] = 1
            plastic[k] = 0
            clock[k] = draws.values[c]
            c += 1
            # (its last step may have taken it past the budget others rely on)
            overrun |= acc[0, a] ** 2 + acc[1, a] ** 2 > budget[a] ** 2
            ax = pst[0, a]
            ay = pst[1, a]
            s_now = math.sqrt(ax * ax + ay * ay)
            s_end = math.sqrt((ax + drive.ext_xx * rest) ** 2 + (ay + drive.ext_xy * rest) ** 2)
            s = max(s_now, s_end)
            for b in range(count):
                if not gone[b]:
                    r, d = _tab_index(k, idx[b], lx, ly, cols.periodic)
                    s += norms.gnorm[r, d] * (budget[b] + math.sqrt(
                        acc[0, b] ** 2 + acc[1, b] ** 2))
            seg.sbar[k] = s
            seg.sclock[k] = clock[k]
            seg.ref[k] = m1
            seg.bound[k] = 0.0
            seg.cand[nc + nrec] = k
            nrec += 1
    draws.cursor[0] = c
    renewing = overrun or seg.retired[0] + nrec > RETIRED_MAX  # fresh bounds to follow
    if nrec and not renewing:
        compact_pairs(gone, count, seg.gpp, seg.mpp)  # (a renewal rebuilds them instead)
    if nrec:
        new = 0
        for a in range(count):
            if gone[a]:
                add_columns(seg.base[0], seg.base[1], idx[a:a + 1], acc[0, a:a + 1],
                            acc[1, a:a + 1], 1, cols.table, cols.periodic, ly)
                gone[a] = 0
            else:
                idx[new] = idx[a]
                pst[0, new] = pst[0, a]
                pst[1, new] = pst[1, a]
                acc[0, new] = acc[0, a]
                acc[1, new] = acc[1, a]
                budget[new] = budget[a]
                seg.proj[0, new] = seg.proj[0, a]
                seg.proj[1, new] = seg.proj[1, a]
                new += 1
        seg.count[0] = new
        seg.retired[0] += nrec
    return nrec, renewing


@numba.njit(**_INLINE)
def _join(nc, m1, lat, par, drive, ledger, seg, cols, norms,
          renewing):  # pragma: no cover - compiled
    """The accepted candidates join as new sources (their stress from the lazy field,
    ``A = 0``, their projection ``Y``, their rows and columns of the pair matrices unless
    the segment is ``renewing``), raising every elastic block's bound."""
    idx = seg.idx
    ly = cols.ly
    lx = lat.clock.size // ly
    t = m1 * par.dt
    ext_xx = drive.ext_xx
    ext_xy = drive.ext_xy
    colsum = norms.colsum
    mtab = norms.mtab
    count = seg.count[0]
    first = count
    for q in range(nc):
        k = seg.cand[q]
        if k >= 0:
            vxx, vxy = _lazy_stress(k, t, seg.base, idx, seg.acc, count, cols.table,
                                    cols.periodic, ly, lx, ext_xx, ext_xy)
            # Y = sum_i G_ik^T B_i + C^T e t + sum_l M_kl A_l
            yx, yy = project_field(seg.base[0], seg.base[1], k, cols.table, cols.periodic, ly)
            yx += (colsum[0, 0] * ext_xx + colsum[0, 2] * ext_xy) * t
            yy += (colsum[0, 1] * ext_xx + colsum[0, 3] * ext_xy) * t
            for b in range(count):
                r, d = _tab_index(k, idx[b], lx, ly, cols.periodic)
                yx += mtab[r, 0, d] * seg.acc[0, b] + mtab[r, 1, d] * seg.acc[1, b]
                yy += mtab[r, 2, d] * seg.acc[0, b] + mtab[r, 3, d] * seg.acc[1, b]
            a = count
            count += 1
            idx[a] = k
            seg.pst[0, a] = vxx
            seg.pst[1, a] = vxy
            seg.acc[0, a] = 0.0
            seg.acc[1, a] = 0.0
            seg.proj[0, a] = yx
            seg.proj[1, a] = yy
            seg.budget[a] = _budget(vxx, vxy, par.inv_tau)
            lat.plastic[k] = 1
            lat.clock[k] = seg.sclock[k]
            record_yield(ledger.yields, k // lx, vxx, vxy)
            _add_norms(seg.sbar, k, seg.budget[a], norms.gnorm, cols.periodic, ly)
    seg.count[0] = count
    if not renewing:  # (a renewal rebuilds them all)
        pair_matrices(idx, first, count, seg.gpp, seg.mpp, cols.table, mtab, cols.periodic,
                      ly)


@numba.njit(**_INLINE)
def _go_on(nc, recoveries, yields, m1, lat, par, drive, draws, ledger, seg, cols,
           norms):  # pragma: no cover - compiled
    """The segment goes on through the step's switches: recovered sources retire, yielded
    blocks join, and the bounds follow (renewed, rebased, or the retired blocks' own)."""
    seg.incremental[0] += recoveries + yields
    nrec, renewing = _retire(nc, m1, lat, par, drive, draws, seg, cols, norms)
    _join(nc, m1, lat, par, drive, ledger, seg, cols, norms, renewing)
    if seg.count[0] == 0:  # the drive alone from here: the references for the means
        t1 = m1 * par.dt
        seg.ref_xx[0] = seg.mean_xx[0] - t1 * drive.ext_xx
        seg.ref_xy[0] = seg.mean_xy[0] - t1 * drive.ext_xy
        seg.ref_energy[0] = seg.energy[0] - drift_energy(
            0.0, seg.ref_xx[0], seg.ref_xy[0], drive.ext_xx, drive.ext_xy, par.inv_mu, t1)
    sigma_y = par.sigma_y
    sigma_uy = par.sigma_uy
    inv_x_loc = 1.0 / par.x_loc
    dto = par.dt * par.inv_tau
    if renewing:  # fresh bounds
        renew_segment(lat, par, drive, seg, cols, norms)
    elif yields:
        seg.next_fire[0] = _rebase_pass(seg.sbar, lat.plastic, lat.inert, seg.sclock, seg.ref,
                                        seg.bound, seg.fire, seg.cmin, m1, m1, dto, sigma_y,
                                        sigma_uy, inv_x_loc)
    else:
        nxt = seg.next_fire[0]
        for r in range(nrec):
            k = seg.cand[nc + r]
            s = seg.sbar[k]
            if s > sigma_uy and lat.inert[k] == 0:
                b = dto * vexp((s - sigma_y) * inv_x_loc)
                seg.bound[k] = b
                seg.fire[k] = m1 + _first_fire(seg.sclock[k], b)
                seg.cmin[k // CHUNK] = min(seg.cmin[k // CHUNK], seg.fire[k])
                nxt = min(nxt, seg.fire[k])
            else:
                seg.fire[k] = LATER
        seg.next_fire[0] = nxt


@numba.njit(**_INLINE)
def _bounds_hold(seg):  # pragma: no cover - compiled
    """Whether the bound holds for the next step: inside the horizon and every source (the
    frozen ones too: their last step may have overrun) inside its budget."""
    acc = seg.acc
    budget = seg.budget
    ok = seg.step[0] < seg.horizon[0]
    for a in range(seg.count[0]):
        if acc[0, a] * acc[0, a] + acc[1, a] * acc[1, a] > budget[a] * budget[a]:
            ok = False
    return ok


@numba.njit(fastmath=FAST_MATH, _nrt=False, **JIT_OPTIONS)
def thinned_steps(max_steps, n_max, lat, work, par, drive, draws, ledger, seg, cols, norms,
                  conv, convecting, rowsum):  # pragma: no cover - compiled
    """Up to ``max_steps`` steps by thinned segments (flat state arrays, in place), each
    closed in the ``ledger``.

    Stops early when more than ``n_max`` blocks are plastic (the segment is then closed, for
    the dense path to take over) or when fewer than ``reserve`` pool values are left (the
    segment stays open). ``work``: the propagator's work arrays (shifted with their rows; the
    caller rebuilds them once the segment is closed). With ``convecting`` the rows are
    convected after every step by the convection hook's kernels on its arrays ``conv``
    (``rowsum``: (ly,) scratch, each row's sum of ``n sigma_xy`` at the start of the step); a
    segment ends before a shift. Returns the steps taken."""
    n = lat.sxx.size
    inv_n = 1.0 / n
    inv_mu = par.inv_mu
    dt = par.dt
    done = 0
    while done < max_steps:
        if seg.open[0] == 0:
            # (a new segment only where the stepper would start one, ThinnedStepper.wants:
            # the same decision whatever the chunking of a run)
            if drive.steps - done < MIN_STRETCH or not open_segment(n_max, lat, par, drive,
                                                                    seg, cols, norms):
                break
        if draws.values.size - draws.cursor[0] < draws.reserve:
            break
        if not _bounds_hold(seg):
            renew_segment(lat, par, drive, seg, cols, norms)
            continue
        m = seg.step[0]
        nxt = seg.next_fire[0]
        if seg.count[0] == 0 and nxt > m and not convecting:
            # nothing plastic, no firing before step nxt: the drive alone
            k = np.int64(min(min(nxt, seg.horizon[0]) - m, max_steps - done))
            close_drift(ledger, drive, dt, m, k, seg.ref_xx, seg.ref_xy, seg.ref_energy,
                        inv_mu, 0, inv_n)
            t = (m + k) * dt
            seg.mean_xx[0] = seg.ref_xx[0] + t * drive.ext_xx
            seg.mean_xy[0] = seg.ref_xy[0] + t * drive.ext_xy
            seg.energy[0] = drift_energy(seg.ref_energy[0], seg.ref_xx[0], seg.ref_xy[0],
                                         drive.ext_xx, drive.ext_xy, inv_mu, t)
            seg.step[0] = m + k
            done += k
            continue
        # -- one step at offset m -------------------------------------------------------
        sources = seg.count[0]
        nc, yields = _fire(m, lat, par, drive, draws, seg, cols)
        recoveries = _recoveries(lat, par, seg)
        pl_rate = _euler_sources(m, par, drive, seg, cols, norms, rowsum, convecting, inv_n)
        m1 = m + 1
        seg.step[0] = m1
        n_after = ledger.n_plastic[0] + yields - recoveries
        # closed before the switches (a renewal below recomputes the means); a step without
        # sources is the drive alone, closed as a skip closes it (the same bits whichever
        # way a call's steps are cut)
        if sources:
            close_step(ledger, drive, dt, n_after, inv_n, seg.mean_xx[0], seg.mean_xy[0],
                       pl_rate, seg.energy[0])
        else:
            close_drift(ledger, drive, dt, m, 1, seg.ref_xx, seg.ref_xy, seg.ref_energy,
                        inv_mu, n_after, inv_n)
        if recoveries or yields:
            if seg.count[0] + yields > seg.idx.size or n_after > n_max:
                _end_segment(nc, lat, par, drive, draws, ledger, seg, cols)
            else:
                _go_on(nc, recoveries, yields, m1, lat, par, drive, draws, ledger, seg, cols,
                       norms)
        done += 1
        if convecting:
            pending = convect_lines(conv, drive, rowsum, dt, ledger.step[0], draws.values,
                                    draws.cursor)
            rowsum[:] = 0.0
            if pending:  # rows to shift: the state, exact, then the shifts
                if seg.open[0]:
                    peek_segment(lat, par, drive, seg, cols)
                    seg.open[0] = 0
                shift_rows(lat, work, conv.line_disp, conv.row_shift,
                           conv.offset[0], True, conv.shift_counts, conv.tmp, conv.tmp_u8)
    return done
