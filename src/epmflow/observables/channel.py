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
    """

    name = "channel"

    def __init__(self, interval: float):
        self.interval = float(interval)
        self.times: list[float] = []
        self.velocity: list[np.ndarray] = []
        self.correction: list[float] = []

    def handle(self, sim) -> None:
        v, corr = sim.hook("channel").take_interval()
        self.times.append(sim.time)
        self.velocity.append(v)
        self.correction.append(corr)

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

    @property
    def n_samples(self) -> int:
        return len(self.times)

    def samples(self, start: int, stop: int | None = None) -> xr.Dataset:
        """The samples ``start:stop`` (what a checkpoint appends to its data)."""
        from ..trackers import sample_block

        return sample_block(self.times, start, stop,
                            {"velocity": (("time", "y"), self.velocity, float),
                             "homogeneity_correction": (("time",), self.correction, float)})

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict, data: xr.Dataset) -> None:
        if "velocity" in data:
            self.times = data["time"].values.tolist()
            self.velocity = list(data["velocity"].values)
            self.correction = data["homogeneity_correction"].values.tolist()
