"""Channel-flow recording: sampled velocity profiles and the time-averaged profiles of a run.

The per-step work (velocities, homogeneity, local shear rates, convection) is the step hook
:class:`epmflow.hooks.channel.ChannelHook`; this recorder samples it at the run's record
interval and turns its running sums into the run's Dataset.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..trackers import Tracker

__all__ = ["ChannelRecorder"]


class ChannelRecorder(Tracker):
    """Sampled velocity profiles and the time-averaged channel profiles of a run.

    Samples (dim ``time``, one per ``interval``, the mean over it): ``velocity`` (time, y),
    ``max_velocity`` (the largest speed ``max_y |v|``), ``flow_rate`` (``Q = int v dy``, the
    rows' lengths inside the medium as weights), ``homogeneity_correction``; ``flow_rate_mean``
    (0-d, from the time-averaged profile). Profiles (dim ``y``): see
    :meth:`epmflow.hooks.channel.ChannelHook.profiles`.

    A Couette cell (:mod:`epmflow.protocols.couette_cell`) adds the samples ``wall_stress``
    (the inner cylinder's shear stress ``sigma_i``), ``torque`` (``2 pi R_i^2 sigma_i`` per
    unit height) and ``wall_velocity`` (the inner wall's velocity, relative to the outer
    wall), their time means after the transient (``*_mean``, 0-d), the coordinate ``radius``
    (dim ``y``) and the profile ``imposed_stress_xy`` (at the mean ``sigma_i``).
    """

    name = "channel"

    def __init__(self, interval: float):
        self.interval = float(interval)
        self.times: list[float] = []
        self.velocity: list[np.ndarray] = []
        self.correction: list[float] = []
        self.wall_stress: list[float] = []  # (a Couette cell's)
        self.wall_velocity: list[float] = []

    def handle(self, sim) -> None:
        obs = sim.hook("channel")
        v, corr = obs.take_interval()
        self.times.append(sim.time)
        self.velocity.append(v)
        self.correction.append(corr)
        if obs.cell:
            stress, velocity = obs.take_cell_interval()
            self.wall_stress.append(stress)
            self.wall_velocity.append(velocity)

    def to_dataset(self, sim) -> xr.Dataset:
        obs = sim.hook("channel")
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
        seg = obs.geo.seg  # the length of each row inside the medium
        ds["flow_rate"] = xr.DataArray(vel @ seg if vel.size else np.zeros(0), dims="time",
                                       attrs={"units": "a^2/tau", "long_name": "flow rate Q = "
                                              "integral of the streamline velocity across the "
                                              "channel (per unit depth), mean over the sample "
                                              "interval"})
        ds["flow_rate_mean"] = xr.DataArray(
            float(np.asarray(ds["velocity_mean"].values) @ seg), attrs={
                "units": "a^2/tau", "long_name": "time-averaged flow rate (after the transient)"})
        ds["homogeneity_correction"] = xr.DataArray(
            np.asarray(self.correction, dtype=float), dims="time",
            attrs={"units": "sigma_y", "long_name": "largest per-row deviation of the "
                   "streamline stress from the linear profile in the sample interval"})
        ds = ds.assign_coords(time=xr.DataArray(np.asarray(self.times, dtype=float),
                                                dims="time",
                                                attrs={"units": "tau", "long_name": "time at "
                                                       "the end of the sample interval"}))
        if obs.cell:
            ds = self._cell_dataset(sim, obs, ds)
        cc = sim.config.channel
        steps = float(obs.sums.profile_steps[0])
        ds.attrs.update(sim.protocol.channel_attrs())
        ds.attrs.update(obs.attrs())
        ds.attrs.update({
            "shear_rate_window": cc.shear_rate_window,
            "profile_start_time": cc.transient, "profile_steps": steps,
            "shear_rate_windows": float(obs.sums.windows[0]),
            "homogeneity_correction_mean": float(obs.sums.total_correction[0]) / max(steps, 1.0),
        })
        return ds

    def _cell_dataset(self, sim, obs, ds: xr.Dataset) -> xr.Dataset:
        proto = sim.protocol
        stress = np.asarray(self.wall_stress, dtype=float)
        c = obs.cell_state
        with np.errstate(invalid="ignore", divide="ignore"):
            stress_mean = c[5] / c[7] if c[7] else np.nan
            velocity_mean = c[6] / c[7] if c[7] else np.nan
        ds["wall_stress"] = xr.DataArray(stress, dims="time", attrs={
            "units": "sigma_y", "long_name": "shear stress at the inner cylinder sigma_i (mean "
                                             "over the sample interval)"})
        ds["torque"] = xr.DataArray(proto.torque(stress), dims="time", attrs={
            "units": "sigma_y a^2", "long_name": "torque per unit height 2 pi R_i^2 sigma_i "
                                                 "(mean over the sample interval)"})
        ds["wall_velocity"] = xr.DataArray(
            np.asarray(self.wall_velocity, dtype=float), dims="time", attrs={
                "units": "a/tau", "long_name": "velocity of the inner wall relative to the "
                                               "outer one (plastic; mean over the sample "
                                               "interval)"})
        for name, value, units, what in (
                ("wall_stress_mean", stress_mean, "sigma_y", "inner cylinder's shear stress"),
                ("torque_mean", float(proto.torque(stress_mean)), "sigma_y a^2",
                 "torque per unit height"),
                ("wall_velocity_mean", velocity_mean, "a/tau", "inner wall's velocity")):
            ds[name] = xr.DataArray(float(value), attrs={
                "units": units, "long_name": f"time-averaged {what} (after the transient)"})
        ds["imposed_stress_xy"] = xr.DataArray(proto.shape * stress_mean, dims="y", attrs={
            "units": "sigma_y", "long_name": "imposed row-mean shear stress -sigma_i (R_i / "
                                             "r)^2 at the mean sigma_i"})
        return ds.assign_coords(radius=xr.DataArray(proto.radius, dims="y", attrs={
            "units": "a", "long_name": "radius r = R_i + y of the row (y from the inner "
                                       "wall)"}))

    @property
    def n_samples(self) -> int:
        return len(self.times)

    def samples(self, start: int, stop: int | None = None) -> xr.Dataset:
        """The samples ``start:stop`` (what a checkpoint appends to its data)."""
        from ..trackers import sample_block

        series = {"velocity": (("time", "y"), self.velocity, float),
                  "homogeneity_correction": (("time",), self.correction, float)}
        if self.wall_stress:
            series.update(wall_stress=(("time",), self.wall_stress, float),
                          wall_velocity=(("time",), self.wall_velocity, float))
        return sample_block(self.times, start, stop, series)

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict, data: xr.Dataset) -> None:
        if "velocity" in data:
            self.times = data["time"].values.tolist()
            self.velocity = list(data["velocity"].values)
            self.correction = data["homogeneity_correction"].values.tolist()
        if "wall_stress" in data and "time" in data["wall_stress"].dims:
            self.wall_stress = data["wall_stress"].values.tolist()
            self.wall_velocity = data["wall_velocity"].values.tolist()
