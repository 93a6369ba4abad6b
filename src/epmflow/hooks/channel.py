r"""The channel's step hook: streamline velocities, homogeneity, local shear rates, profiles,
convection (pressure-driven flow and plane Couette flow between walls).

Per step (:class:`ChannelHook`, called around the Euler update):

* **Streamline velocity** (Appendix B; :mod:`epmflow.hooks.convection`): the velocity gradient
  is the plastic shear rate minus its mean over the channel, plus the wall's ``V / W`` in plane
  Couette flow; ``v = 0`` on the lower wall, ``V`` (0 for pressure-driven flow) on the upper.
* **Local shear rate** ``gamma_dot(x, y) = 2 (eps_pl_dot_xy + eps1_dot_xy) = (s_xy +
  Sigma_ext_dot_xy + (G * s)_xy) / mu``, taken from the rates of the step (no differentiation
  of velocities; ``Sigma_ext_dot = 0`` in pressure-driven flow). It is averaged over windows of
  ``[channel] shear_rate_window`` (default 1 tau): the fluctuation ``delta_gamma_dot =
  sqrt(<g^2> - <g>^2)`` is over these window means, then averaged along x. Longer windows give
  smaller fluctuations, so the window is part of the measurement.
* **Streamline homogeneity.** Mechanical equilibrium keeps the x-averaged ``sigma_xy`` linear
  with slope ``grad_p`` (0 in Couette flow) plus a uniform part. After each step the deviation
  of each row's mean from that profile (the uniform part fitted) is measured and, with
  ``[channel] restore_homogeneity``, removed by a uniform shear stress on the row (the paper's
  ad hoc correction); the largest correction of each sample interval is recorded. The
  propagator's streamwise-mean mode is exact, so the correction is round-off unless something
  else (wall noise, a future extension) breaks equilibrium.
* **Coarse-grained convection** (:mod:`epmflow.hooks.convection`, ``[convection]``): rows
  shifted by whole blocks as their displacement, plus a random offset common to all
  streamlines, passes block boundaries.
* **Yield angles**: each block that yields adds ``cos 4 theta`` and ``sin 4 theta`` of the
  principal direction ``theta`` of its stress to its row's sums
  (:func:`epmflow.ledger.record_yield`; reset when the transient ends); the profiles hold
  their axial circular mean and standard deviation (:func:`epmflow.dynamics.axial_statistics`).
* **Fluidity** ``shear_rate_mean / line_stress_xy`` is NaN on rows where
  ``|line_stress_xy| < [channel] fluidity_min_stress`` (default 0.01): dividing a rate by a
  vanishing stress is noise.

Time-averaged profiles accumulate from ``[channel] transient`` on, as running sums: memory does
not grow with the length of the run (only the sampled velocity profiles do, ``ly`` numbers per
sample).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
import xarray as xr

from ..drive import Drive
from ..dynamics import JIT_OPTIONS, axial_statistics, compiled, ratio
from ..ledger import ELASTIC_ENERGY, STRESS_XY
from .base import StepHook
from .convection import convect_rows, line_velocity, redraw_offset, streamline_coefficients

__all__ = ["ChannelHook", "ChannelSums", "CHANNEL_STATE"]


SITE_SUMS = ("rate_acc",  # (N,) local shear rate summed over the open window
             "rate_sum",  # (N,) sum over closed windows of the window means
             "rate_sum_sq")  # (N,) sum of their squares
ROW_SUMS = ("interval_velocity",  # (ly,) velocities summed over the sample interval
            "profile_stress_xy",  # after the transient: row means of sigma_xy, summed
            "profile_stress_xx",  # row means of sigma_xx
            "profile_plastic",  # plastic blocks on the row
            "profile_velocity",  # velocities
            "profile_plastic_rate",  # plastic shear rates of the row
            "profile_steps",  # steps summed
            "shift_counts")  # convection shifts after the transient
SCALAR_SUMS = ("interval_steps",  # steps in the sample interval
               "interval_max_correction",  # largest homogeneity correction in it
               "total_correction",  # sum of the largest correction of each step
               "windows",  # closed shear-rate windows
               "window_fill")  # steps in the open window
# their rows in the arrays of ChannelSums (the kernels' names for them: compile-time constants)
RATE_ACC, RATE_SUM, RATE_SUM_SQ = range(len(SITE_SUMS))
(INTERVAL_VELOCITY, PROFILE_STRESS_XY, PROFILE_STRESS_XX, PROFILE_PLASTIC, PROFILE_VELOCITY,
 PROFILE_PLASTIC_RATE, PROFILE_STEPS, SHIFT_COUNTS) = range(len(ROW_SUMS))
INTERVAL_STEPS, INTERVAL_MAX_CORRECTION, TOTAL_CORRECTION, WINDOWS, WINDOW_FILL = range(
    len(SCALAR_SUMS))


class ChannelSums(NamedTuple):
    """The hook's running sums, in place: ``sites`` (3, N) in the order :data:`SITE_SUMS`,
    ``rows`` (8, ly) in the order :data:`ROW_SUMS`, ``scalars`` (5,) in the order
    :data:`SCALAR_SUMS`. Three arrays, so that the compiled call of every step unboxes
    three, not sixteen (numba allocates a ``MemInfo`` for each array of an argument); Python
    reads each sum by its name, a view ((N,), (ly,), or (1,) for a scalar). All are
    checkpointed, by name (:data:`CHANNEL_STATE`)."""

    sites: np.ndarray
    rows: np.ndarray
    scalars: np.ndarray

    @classmethod
    def zeros(cls, n: int, ly: int) -> ChannelSums:
        return cls(np.zeros((len(SITE_SUMS), n)), np.zeros((len(ROW_SUMS), ly)),
                   np.zeros(len(SCALAR_SUMS)))


def _named_view(field: str, k: int) -> property:
    if field == "scalars":
        return property(lambda self: getattr(self, field)[k:k + 1])
    return property(lambda self: getattr(self, field)[k])


for _field, _names in (("sites", SITE_SUMS), ("rows", ROW_SUMS), ("scalars", SCALAR_SUMS)):
    for _k, _name in enumerate(_names):
        setattr(ChannelSums, _name, _named_view(_field, _k))

CHANNEL_STATE = SITE_SUMS + ROW_SUMS + SCALAR_SUMS  # (rate_acc too: a window may be open at a
# checkpoint)


class ChannelOptions(NamedTuple):
    inv_lx_mu_tau: float
    inv_mu: float
    dt: float
    inv_tau: float
    restore: bool
    convection: bool
    transient_step: int
    window_steps: int
    affine_rate: float  # V / W of plane Couette flow (0: pressure-driven)
    tau_ratio: np.ndarray | None = None  # tau / tau_i per block (flat), None: uniform tau
    free_mean: bool = False  # couette_cell: the profile's uniform part imposed, outer wall at rest


@numba.njit(fastmath={"contract", "reassoc", "nsz", "arcp"}, **JIT_OPTIONS)
def _accumulate_local_rate(sxy, plastic, wxy, inv_tau, tau_ratio, inv_mu, ext,
                           acc):  # pragma: no cover - compiled
    for k in range(acc.size):
        s = sxy[k] * inv_tau * ratio(tau_ratio, k) if plastic[k] == 1 else 0.0
        acc[k] += (s + wxy[k] + ext) * inv_mu


@numba.njit(**JIT_OPTIONS)
def _cell_total(row_plastic_xy, seg_rate):  # pragma: no cover - compiled
    """``sum_j seg_j gamma_pl_dot_j`` (the inner wall's plastic velocity, negated)."""
    total = 0.0
    for j in range(seg_rate.size):
        total += row_plastic_xy[j] * seg_rate[j]
    return total


@numba.njit(fastmath={"contract", "reassoc", "nsz", "arcp"}, **JIT_OPTIONS)
def _accumulate_local_rate_cell(sxy, plastic, wxy, inv_tau, tau_ratio, inv_mu, ext,
                                row_plastic_xy, seg_rate, shape, cell_state, mu_width, dt,
                                acc):  # pragma: no cover - compiled
    """:func:`_accumulate_local_rate` in the Couette cell: the external stress rate of row
    ``j`` is ``ext + mu <gamma_pl_dot> + shape_j d sigma_i / dt`` (the uniform rate the free
    mean mode gives back; the elastic rate of the amplitude's last change)."""
    ly = shape.size
    lx = acc.size // ly
    uniform = ext + mu_width * _cell_total(row_plastic_xy, seg_rate)
    change = cell_state[1] / dt
    for j in range(ly):
        e = uniform + shape[j] * change
        for i in range(lx):
            k = j * lx + i
            s = sxy[k] * inv_tau * ratio(tau_ratio, k) if plastic[k] == 1 else 0.0
            acc[k] += (s + wxy[k] + e) * inv_mu


@numba.njit(**JIT_OPTIONS)
def _cell_step(row_plastic_xy, seg_rate, shape, target, cell_state, velocity, rate_control,
               mu_dt_over_shape_sum, after):  # pragma: no cover - compiled
    """The Couette cell before the channel's post-step: under rate control the amplitude
    change ``-mu (V + total) dt / sum_j seg_j shape_j`` that moves the wall by ``V dt``, and
    the interval and profile sums of the amplitude and the wall's velocity (``cell_state``:
    amplitude, last change, interval sums of both and their steps, the same after the
    transient)."""
    total = _cell_total(row_plastic_xy, seg_rate)
    if rate_control:
        change = -mu_dt_over_shape_sum * (velocity + total)
        cell_state[0] += change
        cell_state[1] = change
        for j in range(shape.size):
            target[j] = shape[j] * cell_state[0]
    cell_state[2] += cell_state[0]
    cell_state[3] -= total
    cell_state[4] += 1.0
    if after:
        cell_state[5] += cell_state[0]
        cell_state[6] -= total
        cell_state[7] += 1.0


@numba.njit(**JIT_OPTIONS)
def _close_window(acc, steps, total, total_sq):  # pragma: no cover - compiled
    inv = 1.0 / steps
    for k in range(acc.size):
        g = acc[k] * inv
        total[k] += g
        total_sq[k] += g * g
        acc[k] = 0.0


@numba.njit(**JIT_OPTIONS)
def _restore_rows(sxy, plastic, wxy, delta, inv_tau, tau_ratio, apply,
                  counts):  # pragma: no cover - compiled
    ly = counts.size
    lx = sxy.size // ly
    for j in range(ly):
        d = delta[j]
        c = 0
        for i in range(lx):
            k = j * lx + i
            n = plastic[k] == 1
            if apply:
                sxy[k] -= d
                if n:  # exactly as plastic_source computes it (restarts rebuild it so)
                    wxy[k] = sxy[k] * inv_tau * ratio(tau_ratio, k)
            c += n
        counts[j] = c


@numba.njit(**JIT_OPTIONS)
def _post_step(lat, work, totals, yields, geo, opt, sums, target, step, offset, velocity, delta,
               counts, line_disp, row_shift, tmp, tmp_u8):  # pragma: no cover - compiled
    """Everything the channel does after an Euler step, in one call (see the module doc);
    ``totals`` and ``yields`` are the ledger's (not the ledger: two arrays to unbox a call,
    not five)."""
    ly = velocity.size
    lx = lat.sxy.size // ly
    # streamline velocity from the start-of-step plastic shear rate of each row
    row_rate = np.empty(ly)
    for j in range(ly):
        row_rate[j] = work.row_plastic_xy[j] * opt.inv_lx_mu_tau
    line_velocity(row_rate, geo, opt.affine_rate, velocity)
    if opt.free_mean:  # the couette cell: v = 0 on the outer wall (y = W), the mean mode free
        total = 0.0
        for j in range(ly):
            total += row_rate[j] * geo.seg[j]
        for j in range(ly):
            velocity[j] += total * (geo.pos[j] / geo.width - 1.0)
    # streamline homogeneity: deviation from the linear profile, uniform part removed
    mean_dev = 0.0
    for j in range(ly):
        delta[j] = work.row_xy[j] / lx - target[j]
        mean_dev += delta[j]
    mean_dev /= ly
    worst = 0.0
    for j in range(ly):
        d = delta[j] - mean_dev
        worst = max(worst, abs(d))
        if not opt.free_mean:  # (the couette cell imposes the uniform part too)
            delta[j] = d
    _restore_rows(lat.sxy, lat.plastic, work.wxy, delta, opt.inv_tau, opt.tau_ratio,
                  opt.restore, counts)
    if opt.free_mean:  # the cell's correction is the drive, not round-off: the step's sums
        d_sum = 0.0    # (closed before this hook) take the corrected stresses
        d_energy = 0.0
        for j in range(ly):
            d_sum += delta[j]
            d_energy += lx * delta[j] * delta[j] - 2.0 * delta[j] * work.row_xy[j]
        totals[STRESS_XY] -= d_sum / ly
        totals[ELASTIC_ENERGY] += 0.5 * opt.inv_mu * d_energy / (ly * lx)
    rows = sums.rows
    sc = sums.scalars
    sc[INTERVAL_STEPS] += 1.0
    sc[INTERVAL_MAX_CORRECTION] = max(sc[INTERVAL_MAX_CORRECTION], worst)
    for j in range(ly):
        rows[INTERVAL_VELOCITY, j] += velocity[j]
    after = step > opt.transient_step
    if after:
        for j in range(ly):
            m = work.row_xy[j] / lx
            rows[PROFILE_STRESS_XY, j] += m - delta[j] if opt.restore else m
            rows[PROFILE_STRESS_XX, j] += work.row_xx[j] / lx
            rows[PROFILE_PLASTIC, j] += counts[j]
            rows[PROFILE_VELOCITY, j] += velocity[j]
            rows[PROFILE_PLASTIC_RATE, j] += row_rate[j]
            rows[PROFILE_STEPS, j] += 1.0
        sc[TOTAL_CORRECTION] += worst
    if step == opt.transient_step:
        yields[:] = 0.0
    if step % opt.window_steps == 0:
        site = sums.sites
        if sc[WINDOW_FILL] >= opt.window_steps:
            _close_window(site[RATE_ACC], sc[WINDOW_FILL], site[RATE_SUM], site[RATE_SUM_SQ])
            sc[WINDOWS] += 1.0
        else:
            site[RATE_ACC, :] = 0.0  # a window that began before the transient
        sc[WINDOW_FILL] = 0.0
    convect_rows(lat, work, velocity, line_disp, row_shift, opt.dt, offset, opt.convection,
                 after, rows[SHIFT_COUNTS], tmp, tmp_u8)


class ChannelHook(StepHook):
    """Per-step channel machinery; see the module docstring."""

    name = "channel"
    needs = frozenset({"every_step", "writes_stress", "row_plastic_rates", "moves_rows",
                       "draws"})

    def __init__(self, sim):
        super().__init__(sim)
        cfg = sim.config
        cc = cfg.channel
        conv = cfg.convection
        proto = sim.protocol
        ly, lx = sim.shape
        self.ly, self.lx = ly, lx
        dt = sim.dt
        steps = lambda t: max(1, int(round(t / dt)))  # noqa: E731
        self.window_steps = steps(cc.shear_rate_window)
        self.offset_steps = steps(conv.offset_interval)
        self.transient_step = int(math.ceil(cc.transient / dt - 1e-9))
        self.convection = proto.convection
        self.random_offset = conv.random_offset
        self.restore = cc.restore_homogeneity
        self.grad_p = proto.grad_p
        self.y = proto.row_centres()
        self.geo = streamline_coefficients(ly, proto.walls)
        self.profile_target = np.array(proto.stress_profile(), dtype=float)
        m = sim.material
        self.cell = bool(getattr(proto, "imposes_mean", False))
        self.options = ChannelOptions(1.0 / (lx * m.mu * m.tau), 1.0 / m.mu, dt, 1.0 / m.tau,
                                      bool(self.restore) or self.cell, bool(self.convection),
                                      self.transient_step, self.window_steps,
                                      float(getattr(proto, "affine_rate", 0.0)),
                                      sim.tau_ratio, self.cell)
        if self.cell:
            self._init_cell(proto, m)
        self.sums = ChannelSums.zeros(ly * lx, ly)
        # scratch
        self.velocity = np.zeros(ly)
        self.delta = np.zeros(ly)
        self.counts = np.zeros(ly, dtype=np.int64)
        self._tmp = np.zeros(lx)
        self._tmp_u8 = np.zeros(lx, dtype=np.uint8)
        self.random_offset = bool(conv.random_offset)
        if sim.state.step == 0 and not sim.restoring:  # (drawn with or without convection)
            draws = sim.draws
            redraw_offset(0, 1, self.random_offset, sim.state.offset_cell, draws.values,
                          draws.cursor)
        self._post_step = None  # compiled on first use, for these argument types

    # -- the couette cell (protocols.couette_cell) ---------------------------------------
    def _init_cell(self, proto, material) -> None:
        self.shape = np.asarray(proto.shape, dtype=float)
        self.mu = float(material.mu)
        self.rate_velocity = proto.wall_velocity  # None: torque control
        self._seg_rate = self.geo.seg * self.options.inv_lx_mu_tau  # row sums -> seg * rate
        self._shape_sum = float(np.sum(self.geo.seg * self.shape))
        # amplitude sigma_i, its last change, then interval and profile sums of sigma_i and
        # of the inner wall's velocity, and their step counts
        self.cell_state = np.zeros(8)
        self.cell_state[0] = proto.wall_stress

    def _cell_step(self) -> None:
        """Before the channel's post-step: the amplitude (rate control) and the sums."""
        velocity = self.rate_velocity
        _cell_step(self.sim.work.row_plastic_xy, self._seg_rate, self.shape,
                   self.profile_target, self.cell_state,
                   0.0 if velocity is None else float(velocity), velocity is not None,
                   self.mu * self.options.dt / self._shape_sum,
                   self.sim.state.step > self.transient_step)

    def take_cell_interval(self) -> tuple[float, float]:
        """Mean inner-wall stress and velocity since the last call."""
        c = self.cell_state
        n = max(1.0, c[4])
        out = (float(c[2] / n), float(c[3] / n))
        c[2:5] = 0.0
        return out

    # -- hooks ---------------------------------------------------------------------------
    def before_update(self, drive: Drive) -> None:
        """After the response of the step, before the Euler update."""
        sim = self.sim
        if sim.state.step >= self.transient_step:
            lat = sim.lattice
            opt = self.options
            if self.cell:  # the uniform rate the free mean mode gives back, the elastic rate
                _accumulate_local_rate_cell(lat.sxy, lat.plastic, sim.work.wxy, opt.inv_tau,
                                            opt.tau_ratio, opt.inv_mu, drive.ext_xy,
                                            sim.work.row_plastic_xy, self._seg_rate,
                                            self.shape, self.cell_state,
                                            self.mu / self.geo.width, opt.dt,
                                            self.sums.rate_acc)
            else:
                _accumulate_local_rate(lat.sxy, lat.plastic, sim.work.wxy, opt.inv_tau,
                                       opt.tau_ratio, opt.inv_mu, drive.ext_xy,
                                       self.sums.rate_acc)
            self.sums.window_fill[0] += 1

    def after_update(self, drive: Drive) -> None:
        """After the Euler update and the step count increment."""
        sim = self.sim
        st = sim.state
        step = st.step
        if self.cell:
            self._cell_step()
        if self.convection and step % self.offset_steps == 0:  # (not a call every step)
            draws = sim.draws
            redraw_offset(step, self.offset_steps, self.random_offset, st.offset_cell,
                          draws.values, draws.cursor)
        ledger = sim.ledger
        args = (sim.lattice, sim.work, ledger.totals, ledger.yields, self.geo, self.options,
                self.sums, self.profile_target, step, st.convection_offset, self.velocity,
                self.delta, self.counts, st.line_displacement, st.row_shift, self._tmp,
                self._tmp_u8)
        if self._post_step is None:
            self._post_step = compiled(_post_step, *args)
        self._post_step(*args)

    # -- checkpoint ----------------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self.sums, k).copy() for k in CHANNEL_STATE}
        acc = self.sim.ledger
        out.update(yield_count=acc.yield_count.copy(), yield_cos=acc.yield_cos.copy(),
                   yield_sin=acc.yield_sin.copy())
        if self.cell:
            out["cell_state"] = self.cell_state.copy()
        return out

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for k in CHANNEL_STATE:
            getattr(self.sums, k)[...] = state[k]
        acc = self.sim.ledger
        for k in ("yield_count", "yield_cos", "yield_sin"):
            getattr(acc, k)[...] = state[k]
        if self.cell:
            self.cell_state[...] = state["cell_state"]
            np.multiply(self.shape, self.cell_state[0], out=self.profile_target)

    # -- results -------------------------------------------------------------------------
    def take_interval(self) -> tuple[np.ndarray, float]:
        """The mean velocity profile and the largest correction since the last call."""
        s = self.sums
        n = max(1.0, s.interval_steps[0])
        v = s.interval_velocity / n
        corr = float(s.interval_max_correction[0])
        s.interval_velocity[:] = 0.0
        s.interval_steps[0] = 0.0
        s.interval_max_correction[0] = 0.0
        return v, corr

    def profiles(self) -> xr.Dataset:
        """Time-averaged profiles (dim y) since the end of the transient."""
        ly, lx = self.ly, self.lx
        s = self.sums
        steps = s.profile_steps
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = lambda a: a / steps  # noqa: E731
            stress_xy = mean(s.profile_stress_xy)
            nw = s.windows[0]
            g_mean = (s.rate_sum / nw).reshape(ly, lx) if nw else np.full((ly, lx), np.nan)
            g_var = ((s.rate_sum_sq / nw).reshape(ly, lx) - g_mean**2) if nw else g_mean
            fluct = np.sqrt(np.clip(g_var, 0.0, None)).mean(axis=1)
            rate_mean = g_mean.mean(axis=1)
            acc = self.sim.ledger
            count = acc.yield_count
            theta, theta_std, resultant = axial_statistics(count, acc.yield_cos, acc.yield_sin)
            min_stress = self.sim.config.channel.fluidity_min_stress
            fluidity = np.where(np.abs(stress_xy) >= min_stress, rate_mean / stress_xy, np.nan)
            stress_xx, plastic, velocity, plastic_rate = (
                mean(s.profile_stress_xx), mean(s.profile_plastic) / lx,
                mean(s.profile_velocity), mean(s.profile_plastic_rate))
        # (before the transient ends there are no steps: the profiles are NaN, silently)
        meta = {
            "line_stress_xy": (stress_xy, "sigma_y", "time and x average of sigma_xy "
                                                     "(streamline shear stress)"),
            "line_stress_xx": (stress_xx, "sigma_y",
                               "time and x average of sigma_xx"),
            "line_plastic_fraction": (plastic, "1",
                                      "time-averaged fraction of plastic blocks on the row"),
            "velocity_mean": (velocity, "a/tau",
                              "time-averaged streamline velocity"),
            "line_plastic_shear_rate": (plastic_rate, "1/tau",
                                        "time-averaged plastic shear rate 2 eps_pl_dot_xy on "
                                        "the row"),
            "shear_rate_mean": (rate_mean, "1/tau", "time mean of the local shear rate "
                                                    "2 (eps_pl_dot_xy + eps1_dot_xy), averaged "
                                                    "along x"),
            "shear_rate_fluctuation": (fluct, "1/tau", "sqrt(<g^2> - <g>^2) of the local "
                                                       "shear rate g (window means), averaged "
                                                       "along x"),
            "fluidity": (fluidity, "1/(sigma_y tau)", "local fluidity shear_rate_mean / "
                                                      "line_stress_xy (NaN where |stress| < "
                                                      "channel.fluidity_min_stress)"),
            "yield_angle_mean": (theta, "degree", "circular mean of the principal direction "
                                                  "of the stress of blocks at yield (axial, "
                                                  "period 90 degrees), in [-45, 45)"),
            "yield_angle_std": (theta_std, "degree", "circular standard deviation of the "
                                                     "principal direction at yield"),
            "yield_angle_resultant": (resultant, "1", "mean resultant length of 4 theta at "
                                                      "yield (1: all equal, 0: uniform)"),
            "yield_count": (count, "1", "number of blocks that yielded on the row"),
            "row_shift_count": (s.shift_counts, "1", "number of convection shifts of the "
                                                     "row"),
        }
        return xr.Dataset({k: ("y", np.array(v, dtype=float), {"units": u, "long_name": ln})
                           for k, (v, u, ln) in meta.items()})

    def attrs(self) -> dict:
        conv = self.sim.config.convection
        return {"convection": int(self.convection), "random_offset": int(conv.random_offset),
                "offset_interval": conv.offset_interval,
                "fluidity_mask": f"fluidity NaN where |line_stress_xy| < "
                                 f"{self.sim.config.channel.fluidity_min_stress:g} sigma_y",
                "yield_angle_statistics": "axial circular statistics of 4 theta"}
