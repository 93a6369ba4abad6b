"""Trackers: what the run loop calls at intervals (progress, recording, checkpoints).

A tracker has an ``interval`` in simulated time (``None``: only at start and end) and four
hooks: ``start(sim, end_step)``, ``next_step(step)`` (the step at which it is next due),
``handle(sim)`` and ``finalize(sim, outcome)``. Recorders also turn what they hold into a
Dataset (``to_dataset``) and save and restore their partial state for checkpoints
(``get_state``/``set_state`` and ``restore`` from the data written so far). Sample times are
aligned to multiples of the interval counted from t = 0, so a resumed run samples on the same
grid as an uninterrupted one.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .ledger import SERIES, SUMS

__all__ = ["Tracker", "ProgressBar", "Recorder", "Checkpointer", "DivergenceGuard"]


class Tracker:
    """Base tracker; ``interval`` in simulated time (None: start and end only); ``name``
    keys a recorder's state in checkpoints."""

    name = "tracker"
    interval: float | None = None
    every_chunk = False

    def start(self, sim, end_step: int) -> None:
        self._k = None if self.interval is None else max(1, int(round(self.interval / sim.dt)))

    def next_step(self, step: int) -> int | None:
        if self._k is None:
            return None
        return (step // self._k + 1) * self._k

    def handle(self, sim) -> None:  # pragma: no cover - interface
        pass

    def finalize(self, sim, outcome) -> None:
        pass


class ProgressBar(Tracker):
    """A tqdm bar over simulated time, refreshed whenever the loop returns to Python."""

    every_chunk = True

    def __init__(self, enabled: bool = True, desc: str = "epmflow"):
        self.enabled = enabled
        self.desc = desc
        self.bar = None

    def start(self, sim, end_step: int) -> None:
        super().start(sim, end_step)
        if not self.enabled:
            return
        from tqdm.auto import tqdm

        self._t0 = sim.time
        self.bar = tqdm(total=round(end_step * sim.dt - sim.time, 6), desc=self.desc,
                        unit="tau", leave=False, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} tau "
                                   "[{elapsed}<{remaining}]")

    def handle(self, sim) -> None:
        if self.bar is not None:
            self.bar.n = round(sim.time - self._t0, 6)
            self.bar.set_postfix(plastic=f"{sim.n_plastic / sim.state.plastic.size:.3f}",
                                 refresh=False)
            self.bar.refresh()

    def finalize(self, sim, outcome) -> None:
        if self.bar is not None:
            self.handle(sim)
            self.bar.close()
            self.bar = None


_SERIES_META = {
    "strain": ("1", "macroscopic shear strain gamma at the end of the sample interval"),
    **{series: (units, long_name) for series, units, long_name in SERIES.values()},
    "shear_rate": ("1/tau", "macroscopic shear rate over the sample interval (the drive's "
                            "law: imposed, or <n sigma_xy/tau_i>/mu + Sigma_dot/mu)"),
}
"""Every recorded series: the strain, the interval mean of each running sum of the ledger
(:data:`epmflow.ledger.SERIES`), and the macroscopic shear rate."""


class Recorder(Tracker):
    """Macroscopic time series (interval means) and, optionally, field snapshots.

    Each sample covers one ``interval`` and is stamped with the time at its end. Series
    (dim ``time``): ``strain``, the interval mean of every running sum of the run's ledger
    (:data:`epmflow.ledger.SERIES`: ``mean_stress_xx``, ``mean_stress_xy``,
    ``plastic_fraction``, ``plastic_shear_rate``, ``mean_elastic_energy``), and
    ``shear_rate``: the imposed rate where it is constant, the mean plastic rate where the
    strain rate is the plastic rate alone (creep, the channel), and the strain's increment
    over the interval's duration otherwise. Snapshots (``snapshots=True``): ``stress_xx``,
    ``stress_xy``, ``plastic`` at the sample times (dims ``time, y, x``). Checkpointed under
    its ``name``.

    A resume from a checkpoint of a version that kept fewer running sums records the missing
    series as NaN for the interval across the resume (their sums before it are unknown).
    """

    name = "series"

    def __init__(self, interval: float, snapshots: bool = False):
        self.interval = float(interval)
        self.snapshots = snapshots
        self.times: list[float] = []
        self.series: dict[str, list[float]] = {k: [] for k in _SERIES_META}
        self.fields: dict[str, list[np.ndarray]] = {"stress_xx": [], "stress_xy": [],
                                                    "plastic": []}
        self._last_stats = None
        self._last_step = None
        self._last_strain = 0.0

    def start(self, sim, end_step: int) -> None:
        super().start(sim, end_step)
        if self._last_stats is None:
            self._last_stats = sim.totals.copy()
            self._last_step = sim.state.step
            self._last_strain = sim.state.strain

    def handle(self, sim) -> None:
        steps = sim.state.step - self._last_step
        if steps <= 0:
            return
        mean = dict(zip(SUMS, (sim.totals - self._last_stats) / steps, strict=True))
        strain = sim.state.strain
        dstrain = strain - self._last_strain
        self._last_stats = sim.totals.copy()
        self._last_step = sim.state.step
        self._last_strain = strain
        protocol = sim.protocol
        rate = protocol.imposed_rate
        if rate is None:
            rate = mean["plastic_rate"] if protocol.strain_is_plastic else \
                dstrain / (steps * sim.dt)
        self.times.append(sim.time)
        s = self.series
        s["strain"].append(strain)
        for name, (series, _, _) in SERIES.items():
            s[series].append(mean[name])
        s["shear_rate"].append(rate)
        if self.snapshots:
            sim.sync_host()
            self.fields["stress_xx"].append(sim.state.stress[0].copy())
            self.fields["stress_xy"].append(sim.state.stress[1].copy())
            self.fields["plastic"].append(sim.state.plastic.copy())

    def to_dataset(self, sim) -> xr.Dataset:
        from .io import lattice_coords

        ly, lx = sim.shape
        coords = {"time": xr.DataArray(np.asarray(self.times, dtype=float), dims="time",
                                       attrs={"units": "tau",
                                              "long_name": "time at the end of the sample "
                                                           "interval"})}
        coords.update(lattice_coords(ly, lx))
        data = {}
        for name, (units, long_name) in _SERIES_META.items():
            data[name] = xr.DataArray(np.asarray(self.series[name], dtype=float), dims="time",
                                      attrs={"units": units, "long_name": long_name})
        if self.snapshots:
            empty = np.zeros((0, ly, lx))
            for name, units, long_name, dtype in (
                    ("stress_xx", "sigma_y", "block stress sigma_xx", float),
                    ("stress_xy", "sigma_y", "block stress sigma_xy", float),
                    ("plastic", "1", "block state n (1 plastic, 0 elastic)", np.uint8)):
                arr = np.asarray(self.fields[name], dtype=dtype) if self.fields[name] \
                    else empty.astype(dtype)
                data[name] = xr.DataArray(arr, dims=("time", "y", "x"),
                                          attrs={"units": units, "long_name": long_name})
        ds = xr.Dataset(data, coords=coords)
        steps = max(1, int(round(self.interval / sim.dt)))  # (Tracker.start's sampling)
        ds.attrs["sample_interval"] = steps * sim.dt  # the real one: whole steps
        ds.attrs["sample_interval_requested"] = self.interval
        ds.attrs["sample_steps"] = steps
        return ds

    @property
    def n_samples(self) -> int:
        return len(self.times)

    def samples(self, start: int, stop: int | None = None) -> xr.Dataset:
        """The samples ``start:stop`` as a Dataset (what a checkpoint appends to its data)."""
        return sample_block(self.times, start, stop,
                            {name: (("time",), self.series[name], float)
                             for name in _SERIES_META},
                            {name: (("time", "y", "x"), self.fields[name],
                                    np.uint8 if name == "plastic" else float)
                             for name in self.fields} if self.snapshots else {})

    def get_state(self) -> dict[str, Any]:
        return {"last_step": int(self._last_step), "last_stats": self._last_stats.tolist(),
                "last_strain": float(self._last_strain)}

    def set_state(self, state: dict[str, Any], data: xr.Dataset) -> None:
        self._last_step = int(state["last_step"])
        saved = np.asarray(state["last_stats"], dtype=float)
        self._last_stats = np.full(len(SUMS), np.nan)  # (sums an older version lacked)
        self._last_stats[:saved.size] = saved
        self._last_strain = float(state.get("last_strain", data["strain"].values[-1]
                                            if data.sizes.get("time") else 0.0))
        if "time" in data.dims:
            self.times = data["time"].values.tolist()
            for name in _SERIES_META:
                self.series[name] = (data[name].values.tolist() if name in data
                                     else [np.nan] * len(self.times))
            if self.snapshots and "stress_xx" in data:
                for name in self.fields:
                    self.fields[name] = list(data[name].values)


class DivergenceGuard(Tracker):
    """Stops a run whose stress has become NaN, infinite or runaway, at every sample.

    Every ``interval`` (the run's sample interval) the block stresses are checked: a NaN or
    an infinity, or a stress beyond ``limit`` (default :attr:`RUNAWAY` times the stress
    scale of the loading, ``sigma_y + mu tau shear_rate + shear_stress + wall_stress``: far
    above anything a stable run reaches; a diverging Euler update grows geometrically and
    passes it within a few steps), sets ``sim.diverged``
    to a one-line message and the run stops with reason ``"diverged"``. With a
    ``checkpointer`` (whose ``guard`` this is: it checks the state before every write, so no
    checkpoint is ever of a diverged state), the checkpoint is the last state that passed:
    the last checkpoint written, or the state kept at the last good sample (at most once
    every ``keep_seconds`` of wall time: a copy of the state) if that is more recent.
    """

    RUNAWAY = 1e6

    def __init__(self, interval: float, checkpointer: Checkpointer | None = None,
                 limit: float | None = None, keep_seconds: float = 1.0):
        self.interval = float(interval)
        self.checkpointer = checkpointer
        self.limit = limit
        self.keep_seconds = float(keep_seconds)
        self.kept = None
        self._kept_at = -np.inf

    def start(self, sim, end_step: int) -> None:
        super().start(sim, end_step)
        if self.limit is None:
            m, load = sim.config.material, sim.config.loading
            scale = m.sigma_y + m.mu * m.tau * load.shear_rate + load.shear_stress + \
                load.wall_stress + abs(load.grad_p or 0.0) * sim.shape[0]
            self.limit = self.RUNAWAY * scale

    def ok(self, sim) -> bool:
        """Check the stresses now; on failure set ``sim.diverged`` and return False."""
        sim.sync_host()
        s = sim.state.stress
        # (the largest |sigma| as the larger of max and -min: two reads and no temporary the
        # size of the fields, which cost 24-37 ms a sample at 1024 x 1024; both are NaN where
        # any block is)
        peak = max(float(s.max()), -float(s.min()))
        if np.isfinite(peak) and peak <= self.limit:
            return True
        what = "is NaN" if np.isnan(s).any() else f"reached {peak:.3g} sigma_y"
        m = sim.config.material
        sim.diverged = (f"the run diverged by step {sim.state.step} (t = {sim.time:g}): the "
                        f"stress {what}; likely cause: run.dt = {sim.dt:g} too large for "
                        f"the model's fastest rates (plastic relaxation mu/tau = "
                        f"{m.mu / m.tau:g}/tau, elastic loading mu x shear rate); fix: lower "
                        "run.dt (the paper uses dt <= 0.01 tau)")
        return False

    def handle(self, sim) -> None:
        if not self.ok(sim):
            return
        ck = self.checkpointer
        if ck is not None and time.monotonic() - self._kept_at >= self.keep_seconds:
            self.kept = (sim.snapshot(), ck.tracker_state(),
                         [getattr(r, "n_samples", 0) for r in ck.recorders])
            self._kept_at = time.monotonic()

    def finalize(self, sim, outcome) -> None:
        ck = self.checkpointer
        if outcome.stop_reason != "diverged" or ck is None:
            return
        kept = self.kept
        if ck.last_step is not None and (kept is None or ck.last_step >= kept[0].state.step):
            # (every checkpoint passed the check before it was written)
            sim.diverged += f"; the last good state (step {ck.last_step}) is in {ck.path}"
        elif kept is None:
            sim.diverged += "; no state passed the check, no checkpoint written"
        elif ck.write(sim, *kept):
            sim.diverged += (f"; the last good state (step {kept[0].state.step}) is in "
                             f"{ck.path}")


def recorder_state(saved: dict[str, Any], recorder, index: int) -> dict[str, Any]:
    """A recorder's partial state from a checkpoint's tracker state: under its name, or (a
    checkpoint of a version before the names) under its position ``recorder_<index>``; empty
    for a recorder newer than the checkpoint."""
    if recorder.name in saved:
        return saved[recorder.name]
    return saved.get(f"recorder_{index}", {})


def sample_block(times: list[float], start: int, stop: int | None, *groups) -> xr.Dataset:
    """Samples ``start:stop`` of a recorder's lists: ``groups`` map names to ``(dims, list,
    dtype)`` (the first dim ``time``); no metadata (a checkpoint's data, not an output)."""
    sl = slice(start, stop)
    t = np.asarray(times[sl], dtype=float)
    if not t.size:
        return xr.Dataset()
    data = {}
    for group in groups:
        for name, (dims, values, dtype) in group.items():
            data[name] = (dims, np.asarray(values[sl], dtype=dtype))
    return xr.Dataset(data, coords={"time": ("time", t)})


class Checkpointer(Tracker):
    """Writes a checkpoint (:mod:`epmflow.checkpoints`) every ``interval`` of simulated time
    and every ``wall_interval`` wall seconds (each if given), and when the run is stopped or
    reaches its end.

    Parameters
    ----------
    path
        Checkpoint file; its data segments go to the folder beside it
        (:func:`~epmflow.checkpoints.data_dir`).
    recorders
        The run's recorders: their partial state goes into the checkpoint, the samples they
        recorded since the last checkpoint into a new data segment.
    interval
        Simulated time between checkpoints (None: none by simulated time).
    min_seconds
        Skip a checkpoint due by ``interval`` when the last one (or the start) is more
        recent than this many wall seconds, so that short runs do not spend their time
        writing.
    at_end
        Also write one when the run reaches its end (``False``: only when it is stopped
        before, by a signal or its wall time; a sweep's finished runs need none).
    wall_interval
        Wall seconds between checkpoints (None or 0: none by wall time).
    journal
        The data segments already written (resuming into the same checkpoint).

    A checkpoint that cannot be written (full disk, quota) is reported on stderr and the
    run goes on; the previous checkpoint and its segments are kept (:attr:`failures`).
    """

    every_chunk = True

    def __init__(self, path: str | Path, recorders: list, interval: float | None = None,
                 min_seconds: float = 0.0, at_end: bool = True,
                 wall_interval: float | None = None, journal=None):
        from .checkpoints import Journal, data_dir

        self.path = Path(path)
        self.recorders = list(recorders)
        self.interval = interval
        self.min_seconds = float(min_seconds)
        self.at_end = at_end
        self.wall_interval = float(wall_interval or 0.0)
        self.journal = journal if journal is not None else Journal(data_dir(self.path))
        self.failures: list[str] = []
        self.written = 0
        self.last_step: int | None = None  # of the last checkpoint written
        self.guard: DivergenceGuard | None = None  # checks the state before each write
        self._last = time.monotonic()

    def handle(self, sim) -> None:
        # called every chunk; the loop ends a chunk at each multiple of the interval's steps
        # (the next_step grid), so the step says whether the interval is due
        now = time.monotonic()
        due = self._k is not None and sim.state.step % self._k == 0
        if (due and now - self._last >= self.min_seconds) or \
                (self.wall_interval and now - self._last >= self.wall_interval):
            self.write(sim)

    def _block(self, sim, i: int, start: int, stop: int | None) -> xr.Dataset:
        """Recorder ``i``'s samples ``start:stop``: its ``samples`` method, or else the
        variables along ``time`` of its Dataset (a recorder that does not say which of its
        data are samples still has them checkpointed)."""
        r = self.recorders[i]
        if hasattr(r, "samples"):
            return r.samples(start, stop)
        ds = r.to_dataset(sim)
        if "time" not in ds.dims:
            return xr.Dataset()
        timed = ds[[v for v in ds.data_vars if "time" in ds[v].dims]]
        timed = timed.drop_vars([c for c in timed.coords if c != "time"])
        block = timed.isel(time=slice(start, stop))
        block.attrs = {}
        for v in block.variables.values():
            v.attrs = {}
        return block if block.sizes["time"] else xr.Dataset()

    def tracker_state(self) -> dict[str, Any]:
        """Each recorder's partial state under its ``name`` (what :func:`recorder_state`
        reads back)."""
        return {r.name: r.get_state() for r in self.recorders}

    def write(self, sim, snapshot=None, tracker_state=None, counts=None) -> bool:
        """Write a checkpoint of ``sim`` now (or of a kept ``snapshot`` with the recorders'
        ``tracker_state`` and sample ``counts`` at that time); False if it failed."""
        import sys

        from .checkpoints import save_checkpoint
        from .io import first_line

        if snapshot is None and self.guard is not None and not self.guard.ok(sim):
            return False  # (never a checkpoint of a diverged state: the run stops)
        sim.sync_host()
        journal = self.journal
        old = list(journal.segments)
        try:
            blocks = [self._block(sim, i, journal.count(i), None if counts is None
                                  else counts[i]) for i in range(len(self.recorders))]
            journal.append(blocks, lambda i, a, b: self._block(sim, i, a, b))
            save_checkpoint(self.path, sim, tracker_state or self.tracker_state(), journal,
                            snapshot)
        except OSError as err:
            journal.segments = old  # as the checkpoint on disk lists them
            msg = first_line(err)
            self.failures.append(msg)
            print(f"warning: checkpoint at step {sim.state.step} not written: {msg}; the "
                  "previous checkpoint is kept", file=sys.stderr)
            return False
        journal.prune()
        self.written += 1
        self.last_step = int((snapshot or sim).state.step)
        self._last = time.monotonic()
        return True

    def finalize(self, sim, outcome) -> None:
        unfinished = outcome.stop_reason in ("interrupted", "wall_time")
        if outcome.stop_reason not in ("error", "diverged") and (self.at_end or unfinished):
            self.write(sim)
