r"""Channel-flow observables, coarse-grained convection and streamline homogeneity.

Per step (:class:`ChannelObserver`, called by the simulation around the Euler update):

* **Streamline velocity** (Appendix B). With ``gamma_pl(y)`` the x-average of the plastic
  shear rate ``2 eps_pl_dot_xy = n sigma_xy / (mu tau)`` on the row of y (start-of-step state,
  the rate that drives the step), the velocity gradient is the plastic shear rate minus its
  mean over the channel (the fixed walls fix the macroscopic strain), so

  .. math::  v(y_0) = \int_{y_{w}}^{y_0} [\gamma_{pl}(y) - \bar\gamma_{pl}]\, dy,

  which on rows of unit height is the MODEL.md form: the rows below, half of the own row, minus
  ``(y_0 / L_y)`` times the sum over all rows; ``v = 0`` on both walls. With walls on the
  centre lines of the wall rows only the inner halves of those rows count.
* **Local shear rate** ``gamma_dot(x, y) = 2 (eps_pl_dot_xy + eps1_dot_xy) = (s_xy + (G * s)_xy)
  / mu``, taken from the rates of the step (no differentiation of velocities). It is averaged
  over windows of ``[channel] shear_rate_window`` (default 1 tau): the fluctuation
  ``delta_gamma_dot = sqrt(<g^2> - <g>^2)`` is over these window means, then averaged along x.
  Longer windows give smaller fluctuations, so the window is part of the measurement.
* **Streamline homogeneity.** Mechanical equilibrium keeps the x-averaged ``sigma_xy`` linear
  with slope ``grad_p`` plus a uniform part. After each step the deviation of each row's mean
  from that profile (the uniform part fitted) is measured and, with ``[channel]
  restore_homogeneity``, removed by a uniform shear stress on the row (the paper's ad hoc
  correction); the largest correction of each sample interval is recorded. The propagator's
  streamwise-mean mode is exact, so the correction is round-off unless something else (wall
  noise, a future extension) breaks equilibrium.
* **Coarse-grained convection** (section "Coarse-grained convection"). Each streamline's
  displacement ``d(y)`` integrates ``v(y)``; row ``y`` is shifted (stress, state, clock) by
  whole blocks so that its total shift is ``floor(d(y) + u)``, where ``u`` is a random offset
  common to all streamlines, redrawn uniformly in [0, 1) every ``offset_interval`` (default
  10 tau). Without the offset (``random_offset = false``, ``u = 0``) a line slower than one
  block per ``offset_interval`` is never shifted relative to the lattice while its neighbours
  are (artificial pinning); with it, the rounding of every line's displacement is unbiased.
* **Yield angles**: each block that yields records the principal direction ``theta`` of its
  stress, folded into [-45, 45) degrees (:func:`epmflow.dynamics.apply_switches`).

Time-averaged profiles accumulate from ``[channel] transient`` on, as running sums: memory does
not grow with the length of the run (only the sampled velocity profiles do, ``ly`` numbers per
sample).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import xarray as xr

from ..trackers import Tracker

__all__ = ["ChannelObserver", "ChannelRecorder", "streamline_velocity_coefficients"]

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@numba.njit(fastmath={"contract", "reassoc", "nsz", "arcp"}, **_JIT)
def _accumulate_local_rate(sxy, plastic, wxy, inv_tau, inv_mu, acc):  # pragma: no cover
    for k in range(acc.size):
        s = sxy[k] * inv_tau if plastic[k] == 1 else 0.0
        acc[k] += (s + wxy[k]) * inv_mu


@numba.njit(**_JIT)
def _close_window(acc, steps, total, total_sq):  # pragma: no cover - compiled
    inv = 1.0 / steps
    for k in range(acc.size):
        g = acc[k] * inv
        total[k] += g
        total_sq[k] += g * g
        acc[k] = 0.0


@numba.njit(**_JIT)
def _restore_rows(sxy, plastic, wxy, delta, inv_tau, apply, counts):  # pragma: no cover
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
                    wxy[k] = sxy[k] * inv_tau
            c += n
        counts[j] = c


@numba.njit(**_JIT)
def _velocity(row_rate, seg, part, pos, width, v):  # pragma: no cover - compiled
    """v_j = sum_{i<j} r_i seg_i + r_j part_j - (sum_i r_i seg_i / width) pos_j."""
    total = 0.0
    for i in range(row_rate.size):
        total += row_rate[i] * seg[i]
    mean = total / width
    below = 0.0
    for j in range(row_rate.size):
        v[j] = below + row_rate[j] * part[j] - mean * pos[j]
        below += row_rate[j] * seg[j]


@numba.njit(**_JIT)
def _roll_row(a, j, lx, shift, tmp):  # pragma: no cover - compiled
    base = j * lx
    for i in range(lx):
        tmp[i] = a[base + i]
    for i in range(lx):
        a[base + (i + shift) % lx] = tmp[i]


@numba.njit(**_JIT)
def _post_step(rows, seg, part, pos, width, target, inv_lx_mu_tau, dt, inv_tau, restore,
               convection, step, transient_step, window_steps, offset,
               sxx, sxy, plastic, clock, wxx, wxy,
               velocity, delta, counts, interval_v, scalars, profile_sums, yield_stats,
               rate_acc, rate_sum, rate_sum_sq, line_disp, row_shift, shift_counts, tmp,
               tmp_u8):  # pragma: no cover - compiled
    """Everything the channel does after an Euler step, in one call (see the module doc).

    ``scalars``: [interval steps, interval max correction, total correction, windows,
    window fill]."""
    ly = velocity.size
    lx = sxy.size // ly
    # streamline velocity from the start-of-step plastic shear rate of each row
    row_rate = np.empty(ly)
    for j in range(ly):
        row_rate[j] = rows[3, j] * inv_lx_mu_tau
    _velocity(row_rate, seg, part, pos, width, velocity)
    # streamline homogeneity: deviation from the linear profile, uniform part removed
    mean_dev = 0.0
    for j in range(ly):
        delta[j] = rows[2, j] / lx - target[j]
        mean_dev += delta[j]
    mean_dev /= ly
    worst = 0.0
    for j in range(ly):
        delta[j] -= mean_dev
        worst = max(worst, abs(delta[j]))
    _restore_rows(sxy, plastic, wxy, delta, inv_tau, restore, counts)
    scalars[0] += 1.0
    scalars[1] = max(scalars[1], worst)
    for j in range(ly):
        interval_v[j] += velocity[j]
    if step > transient_step:
        for j in range(ly):
            m = rows[2, j] / lx
            profile_sums[0, j] += m - delta[j] if restore else m
            profile_sums[1, j] += rows[0, j] / lx
            profile_sums[2, j] += counts[j]
            profile_sums[3, j] += velocity[j]
            profile_sums[4, j] += row_rate[j]
            profile_sums[5, j] += 1.0
        scalars[2] += worst
    if step == transient_step:
        yield_stats[:, :] = 0.0
    if step % window_steps == 0:
        if scalars[4] >= window_steps:
            _close_window(rate_acc, scalars[4], rate_sum, rate_sum_sq)
            scalars[3] += 1.0
        else:
            rate_acc[:] = 0.0  # a window that began before the transient
        scalars[4] = 0.0
    # coarse-grained convection
    for j in range(ly):
        line_disp[j] += velocity[j] * dt
    if convection:
        for j in range(ly):
            target_shift = np.int64(math.floor(line_disp[j] + offset))
            move = target_shift - row_shift[j]
            if move != 0:
                k = move % lx
                _roll_row(sxx, j, lx, k, tmp)
                _roll_row(sxy, j, lx, k, tmp)
                _roll_row(clock, j, lx, k, tmp)
                _roll_row(wxx, j, lx, k, tmp)
                _roll_row(wxy, j, lx, k, tmp)
                _roll_row(plastic, j, lx, k, tmp_u8)
                row_shift[j] = target_shift
                if step > transient_step:
                    shift_counts[j] += 1.0


def streamline_velocity_coefficients(ly: int, walls: str):
    """Per-row coefficients of the streamline velocity at the row centres.

    Returns ``(seg, part, pos, width)``: the length of each row inside the medium, the length
    from the row's lower edge (inside the medium) to its centre, the height of the centre
    above the lower wall, and the distance between the walls.
    """
    seg = np.ones(ly)
    part = np.full(ly, 0.5)
    pos = np.arange(ly) + 0.5
    width = float(ly)
    if walls == "centre":
        seg[0] = seg[-1] = 0.5
        part[0] = 0.0
        pos = pos - 0.5
        width = float(ly - 1)
    return seg, part, pos, width


class ChannelObserver:
    """Per-step channel machinery; see the module docstring. Owned by the simulation."""

    def __init__(self, sim):
        self.sim = sim
        cfg = sim.config
        cc = cfg.channel
        proto = sim.protocol
        ly, lx = sim.shape
        self.ly, self.lx = ly, lx
        dt = sim.dt
        steps = lambda t: max(1, int(round(t / dt)))  # noqa: E731
        self.window_steps = steps(cc.shear_rate_window)
        self.offset_steps = steps(cc.offset_interval)
        self.transient_step = int(math.ceil(cc.transient / dt - 1e-9))
        self.convection = cc.convection
        self.random_offset = cc.random_offset
        self.restore = cc.restore_homogeneity
        self.grad_p = proto.grad_p
        self.y = proto.row_centres()
        self.seg, self.part, self.pos, self.width = streamline_velocity_coefficients(
            ly, proto.walls)
        self.profile_target = self.grad_p * (self.y - ly / 2.0)
        n = ly * lx
        # running sums (checkpointed)
        self.rate_acc = np.zeros(n)
        self.rate_sum = np.zeros(n)
        self.rate_sum_sq = np.zeros(n)
        # [interval steps, interval max correction, total correction, windows, window fill]
        self.scalars = np.zeros(5)
        self.interval_velocity = np.zeros(ly)
        self.profile_sums = np.zeros((6, ly))  # sxy, sxx, plastic count, v, gamma_pl, steps
        self.shift_counts = np.zeros(ly)  # row shifts (convection) after the transient
        # scratch
        self.velocity = np.zeros(ly)
        self.delta = np.zeros(ly)
        self.counts = np.zeros(ly, dtype=np.int64)
        self._tmp = np.zeros(lx)
        self._tmp_u8 = np.zeros(lx, dtype=np.uint8)
        if sim.state.step == 0:
            self._redraw_offset()

    # -- hooks ---------------------------------------------------------------------------
    def before_update(self, flat) -> None:
        """Called after the convolution, before the Euler update (``flat`` as in advance)."""
        if self.sim.state.step >= self.transient_step:
            sxx, sxy, plastic, inert, clock, wxx, wxy = flat
            m = self.sim.material
            _accumulate_local_rate(sxy, plastic, wxy, 1.0 / m.tau, 1.0 / m.mu, self.rate_acc)
            self.scalars[4] += 1

    def after_update(self, flat) -> None:
        """Called after the Euler update and the step count increment."""
        sim = self.sim
        st = sim.state
        step = st.step
        if self.convection and step % self.offset_steps == 0:
            self._redraw_offset()
        sxx, sxy, plastic, inert, clock, wxx, wxy = flat
        m = sim.material
        _post_step(sim.rows, self.seg, self.part, self.pos, self.width, self.profile_target,
                   1.0 / (self.lx * m.mu * m.tau), sim.dt, 1.0 / m.tau, self.restore,
                   self.convection, step, self.transient_step, self.window_steps,
                   st.convection_offset, sxx, sxy, plastic, clock, wxx, wxy,
                   self.velocity, self.delta, self.counts, self.interval_velocity,
                   self.scalars, self.profile_sums, sim.yield_stats, self.rate_acc,
                   self.rate_sum, self.rate_sum_sq, st.line_displacement, st.row_shift,
                   self.shift_counts, self._tmp, self._tmp_u8)

    def _redraw_offset(self) -> None:
        """A uniform variate ``1 - exp(-E)`` from the run's pool (so every stepping path
        consumes the generator identically)."""
        st = self.sim.state
        if not self.random_offset:
            st.convection_offset = 0.0
            return
        pool = self.sim.pool
        e = pool.values[pool.cursor[0]]
        pool.cursor[0] += 1
        st.convection_offset = float(-np.expm1(-e))

    # -- checkpoint ----------------------------------------------------------------------
    _STATE = ("rate_acc", "rate_sum", "rate_sum_sq", "scalars", "interval_velocity",
              "profile_sums", "shift_counts")

    def get_state(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k).copy() for k in self._STATE}
        out["yield_stats"] = self.sim.yield_stats.copy()
        return out

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for k in self._STATE:
            getattr(self, k)[...] = state[k]
        self.sim.yield_stats[...] = state["yield_stats"]

    # -- results -------------------------------------------------------------------------
    def take_interval(self) -> tuple[np.ndarray, float]:
        """The mean velocity profile and the largest correction since the last call."""
        n = max(1.0, self.scalars[0])
        v = self.interval_velocity / n
        corr = float(self.scalars[1])
        self.interval_velocity[:] = 0.0
        self.scalars[0] = 0.0
        self.scalars[1] = 0.0
        return v, corr

    def profiles(self) -> xr.Dataset:
        """Time-averaged profiles (dim y) since the end of the transient."""
        ly, lx = self.ly, self.lx
        ps = self.profile_sums
        steps = ps[5]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = lambda a: a / steps  # noqa: E731
            stress_xy = mean(ps[0])
            nw = self.scalars[3]
            g_mean = (self.rate_sum / nw).reshape(ly, lx) if nw else np.full((ly, lx), np.nan)
            g_var = ((self.rate_sum_sq / nw).reshape(ly, lx) - g_mean**2) if nw else g_mean
            fluct = np.sqrt(np.clip(g_var, 0.0, None)).mean(axis=1)
            rate_mean = g_mean.mean(axis=1)
            ys = self.sim.yield_stats
            count = ys[0]
            theta = ys[1] / count
            theta_std = np.sqrt(np.clip(ys[2] / count - theta**2, 0.0, None))
            fluidity = rate_mean / stress_xy
        meta = {
            "line_stress_xy": (stress_xy, "sigma_y", "time and x average of sigma_xy "
                                                     "(streamline shear stress)"),
            "line_stress_xx": (mean(ps[1]), "sigma_y", "time and x average of sigma_xx"),
            "line_plastic_fraction": (mean(ps[2]) / lx, "1", "time-averaged fraction of "
                                                             "plastic blocks on the row"),
            "velocity_mean": (mean(ps[3]), "a/tau", "time-averaged streamline velocity"),
            "line_plastic_shear_rate": (mean(ps[4]), "1/tau", "time-averaged plastic shear "
                                                               "rate 2 eps_pl_dot_xy on the row"),
            "shear_rate_mean": (rate_mean, "1/tau", "time mean of the local shear rate "
                                                    "2 (eps_pl_dot_xy + eps1_dot_xy), averaged "
                                                    "along x"),
            "shear_rate_fluctuation": (fluct, "1/tau", "sqrt(<g^2> - <g>^2) of the local "
                                                       "shear rate g (window means), averaged "
                                                       "along x"),
            "fluidity": (fluidity, "1/(sigma_y tau)", "local fluidity shear_rate_mean / "
                                                      "line_stress_xy"),
            "yield_angle_mean": (theta, "degree", "mean principal direction of the stress "
                                                  "of blocks at yield, in [-45, 45)"),
            "yield_angle_std": (theta_std, "degree", "standard deviation of the principal "
                                                     "direction at yield"),
            "yield_count": (count, "1", "number of blocks that yielded on the row"),
            "row_shift_count": (self.shift_counts, "1", "number of convection shifts of the "
                                                        "row"),
        }
        return xr.Dataset({k: ("y", np.asarray(v, dtype=float), {"units": u, "long_name": ln})
                           for k, (v, u, ln) in meta.items()})


class ChannelRecorder(Tracker):
    """Sampled velocity profiles and the time-averaged channel profiles of a run.

    Samples (dim ``time``, one per ``interval``, the mean over it): ``velocity`` (time, y),
    ``max_velocity`` (the largest speed ``max_y |v|``), ``homogeneity_correction``. Profiles
    (dim ``y``): see :meth:`ChannelObserver.profiles`.
    """

    def __init__(self, interval: float):
        self.interval = float(interval)
        self.times: list[float] = []
        self.velocity: list[np.ndarray] = []
        self.correction: list[float] = []

    def handle(self, sim) -> None:
        v, corr = sim.observer.take_interval()
        self.times.append(sim.time)
        self.velocity.append(v)
        self.correction.append(corr)

    def to_dataset(self, sim) -> xr.Dataset:
        obs = sim.observer
        ly = sim.shape[0]
        vel = np.asarray(self.velocity, dtype=float).reshape(-1, ly)
        ds = obs.profiles()
        ds["velocity"] = xr.DataArray(vel, dims=("time", "y"),
                                      attrs={"units": "a/tau", "long_name": "streamline "
                                             "velocity <u_x>_x (mean over the sample interval)"})
        ds["max_velocity"] = xr.DataArray(np.abs(vel).max(axis=1) if vel.size else
                                          np.zeros(0), dims="time",
                                          attrs={"units": "a/tau", "long_name": "largest "
                                                 "streamline speed max_y |velocity|"})
        ds["homogeneity_correction"] = xr.DataArray(
            np.asarray(self.correction, dtype=float), dims="time",
            attrs={"units": "sigma_y", "long_name": "largest per-row deviation of the "
                   "streamline stress from the linear profile in the sample interval"})
        ds = ds.assign_coords(time=xr.DataArray(np.asarray(self.times, dtype=float),
                                                dims="time",
                                                attrs={"units": "tau", "long_name": "time at "
                                                       "the end of the sample interval"}))
        proto = sim.protocol
        cc = sim.config.channel
        steps = float(obs.profile_sums[5, 0])
        ds.attrs.update({
            "wall_stress": proto.wall_stress, "grad_p": proto.grad_p, "walls": proto.walls,
            "channel_width": proto.width, "convection": int(cc.convection),
            "random_offset": int(cc.random_offset), "offset_interval": cc.offset_interval,
            "shear_rate_window": cc.shear_rate_window,
            "profile_start_time": cc.transient, "profile_steps": steps,
            "shear_rate_windows": float(obs.scalars[3]),
            "homogeneity_correction_mean": float(obs.scalars[2]) / max(steps, 1.0),
        })
        return ds

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict, data: xr.Dataset) -> None:
        if "velocity" in data:
            self.times = data["time"].values.tolist()
            self.velocity = list(data["velocity"].values)
            self.correction = data["homogeneity_correction"].values.tolist()
