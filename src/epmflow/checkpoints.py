"""Checkpoints: the state of a run (small, rewritten) and its recorded data (appended).

A checkpoint is two things beside each other:

* ``NAME.ckpt.nc``: the :class:`~epmflow.simulation.Snapshot` (``state_*`` and ``part_*``
  variables), the recorders' partial state, the configuration, the FFT plans' wisdom and the
  list of the data segments below, with a format version, the package versions and a SHA-256
  checksum of all of it. Its size is the lattice's, whatever the run's length; it is replaced
  atomically at every checkpoint.
* ``NAME.ckpt.data/``: the samples recorded so far, in immutable segment files
  ``seg-A-B.nc`` (one netCDF group ``rI`` per recorder, the samples of checkpoints A to B),
  each written atomically and listed in the checkpoint with its sample counts and checksum.
  A checkpoint writes only the samples recorded since the last one; four segments of the
  same level are merged into one of the next level (from the recorders' memory, not read
  back), so a run of K checkpoints keeps at most 3 log4 K + 1 segments and writes each sample
  about log4 K times: the cost of checkpointing no longer grows with the run's length (it
  did when every checkpoint rewrote all the data).

The order of a checkpoint (new segments, then the checkpoint's rename, then the removal of
segments it no longer lists) means that a process killed at any moment leaves the previous
checkpoint and every segment it lists intact. :func:`load_checkpoint` refuses, with a
one-line :class:`CheckpointError`, a file that is truncated, empty, not netCDF, not an
epmflow checkpoint, of a newer format, modified (checksum), or inconsistent with its
configuration (lattice shape, plastic states, time axis); checkpoints of formats 1 and 2
(epmflow 0.1 and 0.2: the data inside the checkpoint, no checksum) are still read, with the
consistency checks.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .dynamics import State
from .io import first_line
from .ledger import SUMS

__all__ = ["CHECKPOINT_FORMAT", "Checkpoint", "CheckpointError", "Journal",
           "save_checkpoint", "load_checkpoint", "data_dir", "remove_checkpoint"]

CHECKPOINT_FORMAT = 4
"""1: epmflow 0.1 (observer_*/segment_* variables, data inside); 2: part_* variables, data
inside; 3: state only, data in segment files, checksums; 4: every attribute in the checksum,
FFTW wisdom as FFTW's text (never a pickle), the data folder found beside the checkpoint
whatever its name."""

_RESUME_ATTRS = ("checkpoint", "checkpoint_step", "checkpoint_strain", "rng_state",
                 "fftw_wisdom", "tracker_state", "checkpoint_convection_offset",
                 "checkpoint_format", "checkpoint_sha256", "journal", "checkpoint_fft_threads")
_HASHED_ATTRS_3 = ("checkpoint_format", "checkpoint_step", "checkpoint_strain",
                 "checkpoint_convection_offset", "rng_state", "tracker_state", "journal",
                 "config_toml", "version_epmflow")


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message is one line naming the file."""


def data_dir(path: str | Path) -> Path:
    """The folder of a checkpoint's data segments: ``NAME.ckpt.nc`` -> ``NAME.ckpt.data``,
    beside the checkpoint and named after it, so that a checkpoint copied or renamed with
    its folder reads (and writes, and prunes) only its own segments."""
    path = Path(path)
    return path.with_name(path.name.removesuffix(".nc") + ".data")


def remove_checkpoint(path: str | Path) -> None:
    """Delete a checkpoint and its data segments (nothing if absent)."""
    Path(path).unlink(missing_ok=True)
    shutil.rmtree(data_dir(path), ignore_errors=True)


# -- hashing ------------------------------------------------------------------------------

def _array_bytes(arr) -> bytes:
    a = np.ascontiguousarray(arr)
    if a.dtype == bool:
        a = a.view(np.uint8)
    if a.dtype.kind == "f":  # one NaN, whatever its payload
        a = np.where(np.isnan(a), np.nan, a)
    return a.tobytes()


def _hash_arrays(h, arrays: dict[str, Any]) -> None:
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(f"{name}:{a.shape}:".encode())
        h.update(_array_bytes(a))


def _hash_blocks(blocks: list[xr.Dataset]) -> str:
    h = hashlib.sha256()
    for i, ds in enumerate(blocks):
        h.update(f"r{i}".encode())
        _hash_arrays(h, {k: v.values for k, v in ds.variables.items()})
    return h.hexdigest()


def _checkpoint_digest(arrays: dict[str, Any], attrs: dict[str, Any],
                       fmt: int = CHECKPOINT_FORMAT) -> str:
    """SHA-256 of the state arrays and the attributes: format 4, every attribute but the
    checksum itself (and netCDF's own, named ``_...``); format 3, those it listed."""
    h = hashlib.sha256()
    _hash_arrays(h, arrays)
    keys = _HASHED_ATTRS_3 if fmt == 3 else sorted(
        k for k in attrs if k != "checkpoint_sha256" and not k.startswith("_"))
    for key in keys:
        h.update(f"{key}={_attr_text(attrs.get(key))};".encode())
    return h.hexdigest()


def _attr_text(value) -> str:
    if isinstance(value, bytes):
        return value.decode("latin-1")
    if isinstance(value, np.ndarray):
        return repr(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    return f"{value!s}"


# -- the data journal ---------------------------------------------------------------------

@dataclass
class Journal:
    """The data segments of a checkpoint: what is on disk and what the checkpoint lists.

    ``segments``: one dict per file (``file``, ``first``, ``last``: the checkpoint numbers it
    covers; ``level``; ``counts``: samples per recorder; ``sha256``). ``counts``: the samples
    of each recorder written so far.
    """

    folder: Path
    segments: list[dict[str, Any]] = field(default_factory=list)

    @property
    def counts(self) -> list[int]:
        if not self.segments:
            return []
        return [int(sum(s["counts"][i] for s in self.segments))
                for i in range(len(self.segments[0]["counts"]))]

    def count(self, i: int) -> int:
        c = self.counts
        return c[i] if i < len(c) else 0

    MERGE = 4
    """Segments of one level merged into one of the next: at most ``(MERGE - 1)`` per level,
    each sample written about ``log_MERGE K`` times over K checkpoints."""

    def append(self, blocks: list[xr.Dataset], fetch=None) -> None:
        """Write the samples recorded since the last checkpoint as a new segment (if any),
        then merge the last :attr:`MERGE` segments while they have the same level, taking
        their samples from ``fetch(i, start, stop)`` (recorder ``i``'s samples, in memory)
        or else from their files. Files no longer listed stay until :meth:`prune`, after the
        checkpoint that drops them is written."""
        counts = [int(ds.sizes.get("time", 0)) for ds in blocks]
        if not any(counts):
            return
        k = self.segments[-1]["last"] + 1 if self.segments else 0
        self.segments.append(self._write(blocks, k, k, 0))
        m = self.MERGE
        while len(self.segments) >= m and \
                len({s["level"] for s in self.segments[-m:]}) == 1:
            group = self.segments[-m:]
            del self.segments[-m:]
            if fetch is not None:
                starts = [self.count(i) for i in range(len(counts))]
                merged = [fetch(i, start, start + sum(g["counts"][i] for g in group))
                          for i, start in enumerate(starts)]
            else:
                merged = [_concat(list(parts))
                          for parts in zip(*(self.read(g) for g in group), strict=True)]
            self.segments.append(self._write(merged, group[0]["first"], group[-1]["last"],
                                             group[0]["level"] + 1))

    def _write(self, blocks, first, last, level) -> dict[str, Any]:
        from .io import netcdf_bytes, write_bytes

        name = f"seg-{first:06d}-{last:06d}.nc"
        self.folder.mkdir(parents=True, exist_ok=True)
        flat = xr.Dataset()  # one file, recorder i's variables and dims prefixed "rI__"
        for i, ds in enumerate(blocks):
            if ds.sizes.get("time", 0):  # (a recorder without samples: nothing)
                flat = flat.merge(ds.rename({k: f"r{i}__{k}" for k in
                                             [*ds.variables, *ds.dims]}))
        enc = {v: {"_FillValue": None} for v in flat.variables}
        write_bytes(netcdf_bytes(flat, enc), self.folder / name)
        return {"file": name, "first": first, "last": last, "level": level,
                "counts": [int(ds.sizes.get("time", 0)) for ds in blocks],
                "sha256": _hash_blocks(blocks)}

    def read(self, seg: dict[str, Any]) -> list[xr.Dataset]:
        with xr.open_dataset(self.folder / seg["file"], engine="h5netcdf") as flat:
            flat = flat.load()
        out = []
        for i in range(len(seg["counts"])):
            head = f"r{i}__"
            names = [k for k in flat.variables if k.startswith(head)]
            ds = flat[names] if names else xr.Dataset()
            ds = ds.drop_vars([k for k in ds.variables if not k.startswith(head)])
            out.append(ds.rename({k: k[len(head):] for k in [*ds.variables, *ds.dims]}))
        return out

    def load(self) -> list[xr.Dataset]:
        """Every recorder's samples (checked against the listed counts and checksums)."""
        parts: list[list[xr.Dataset]] = []
        for seg in self.segments:
            path = self.folder / seg["file"]
            if not path.is_file():
                raise CheckpointError(f"data segment {path} is missing (the checkpoint's "
                                      f"data folder {self.folder} must be kept beside it, "
                                      "named after it: copy or move the two together)")
            try:
                blocks = self.read(seg)
            except Exception as err:  # noqa: BLE001 - damaged: one line
                raise CheckpointError(f"data segment {path} is unreadable ({first_line(err)})"
                                      ) from None
            if _hash_blocks(blocks) != seg["sha256"] or \
                    [int(b.sizes.get("time", 0)) for b in blocks] != seg["counts"]:
                raise CheckpointError(f"data segment {path}: checksum mismatch (modified or "
                                      "corrupted)")
            parts.append(blocks)
        if not parts:
            return []
        return [_concat([p[i] for p in parts]) for i in range(len(parts[0]))]

    def prune(self) -> None:
        """Remove segment files (and stale temporaries) the checkpoint no longer lists."""
        if not self.folder.is_dir():
            return
        keep = {s["file"] for s in self.segments}
        for p in self.folder.iterdir():
            if p.name.startswith("seg-") and p.name not in keep:
                p.unlink(missing_ok=True)
        from .io import remove_stale_temporaries

        remove_stale_temporaries(self.folder)


def _concat(blocks: list[xr.Dataset]) -> xr.Dataset:
    full = [b for b in blocks if b.sizes.get("time", 0)]
    if len(full) <= 1:
        return full[0] if full else xr.Dataset()
    return xr.concat(full, dim="time", data_vars="all", coords="minimal", compat="override")


# -- writing ------------------------------------------------------------------------------

def _part_var(key: str, name: str) -> str:
    return f"part_{key.replace('.', '_', 1)}__{name}"


def save_checkpoint(path: str | Path, sim, tracker_state: dict[str, Any],
                    journal: Journal | None = None, snapshot=None) -> Path:
    """Write the checkpoint file: ``sim``'s :class:`~epmflow.simulation.Snapshot` (or the one
    given), the recorders' partial state and the journal's segment list (the segments must
    be written already)."""
    from .io import lattice_coords, standard_attrs, write_dataset
    from .propagators.fft import export_wisdom

    snap = snapshot if snapshot is not None else sim.snapshot()
    st: State = snap.state
    ly, lx = st.plastic.shape
    one = {"units": "1"}
    arrays: dict[str, tuple[tuple[str, ...], np.ndarray, dict[str, str]]] = {
        "state_stress": (("component", "y", "x"), st.stress,
                         {"units": "sigma_y", "long_name": "block stress"}),
        "state_plastic": (("y", "x"), st.plastic, {**one, "long_name": "plastic state n"}),
        "state_clock": (("y", "x"), st.clock, {**one, "long_name": "switching clock: Exp(1) "
                                               "threshold minus the rate integrated since "
                                               "the last switch"}),
        "state_line_displacement": (("y",), st.line_displacement, {
            "units": "a", "long_name": "streamline displacement since t = 0"}),
        "state_row_shift": (("y",), st.row_shift, {
            "units": "a", "long_name": "whole blocks each row has been shifted by"}),
        "state_pool": (("pool",), snap.pool, {**one, "long_name": "unused Exp(1) thresholds "
                                              "drawn from the generator"}),
        "state_totals": (("total",), snap.totals, {**one, "long_name": "running sums over "
                                                   "the steps: " + ", ".join(SUMS)}),
        "state_yields": (("yield_sum", "y"), snap.yields, {
            **one, "long_name": "per-row yield-angle sums: count, cos 4 theta, sin 4 theta"}),
    }
    for key, parts in snap.parts.items():
        for name, arr in parts.items():
            arr = np.atleast_1d(np.asarray(arr))
            var = _part_var(key, name)
            arrays[var] = (tuple(f"{var}_{i}" for i in range(arr.ndim)), arr,
                           {**one, "long_name": f"{key}: {name}"})
    ds = xr.Dataset({k: xr.DataArray(a, dims=d, attrs=m) for k, (d, a, m) in arrays.items()},
                    coords=lattice_coords(ly, lx))
    ds = ds.assign_coords(component=xr.DataArray(["xx", "xy"], dims="component", attrs={
        "units": "1", "long_name": "deviatoric stress component"}))
    attrs = standard_attrs(sim.config, "checkpoint")
    attrs.update({
        "checkpoint": 1,
        "checkpoint_format": CHECKPOINT_FORMAT,
        "checkpoint_step": int(st.step),
        "checkpoint_strain": float(st.strain),
        "checkpoint_convection_offset": float(st.convection_offset),
        "checkpoint_time": float(st.step * sim.dt),
        "rng_state": json.dumps(snap.rng_state),
        "fftw_wisdom": base64.b64encode(export_wisdom()).decode("ascii"),  # (FFTW's text)
        "checkpoint_fft_threads": int(snap.fft_threads or 0),  # (0: not known)
        "tracker_state": json.dumps(tracker_state),
        "journal": json.dumps({"folder": data_dir(path).name,
                               "segments": journal.segments if journal else []}),
    })
    attrs = {k: _plain(v) for k, v in attrs.items()}
    attrs["checkpoint_sha256"] = _checkpoint_digest({k: a for k, (_, a, _) in arrays.items()},
                                                    attrs)
    ds.attrs.update(attrs)
    enc = {v: {"_FillValue": None} for v in ds.data_vars}
    return write_dataset(ds, path, encoding=enc)


def _plain(value):
    """An attribute as netCDF gives it back (a bool as an int), so that the checksum of what
    is written is the checksum of what is read."""
    if isinstance(value, bool | np.bool_):
        return int(value)
    return value


# -- reading ------------------------------------------------------------------------------

@dataclass
class Checkpoint:
    """What a checkpoint holds: the configuration, the :class:`~epmflow.simulation.Snapshot` to
    continue from, the recorders' partial state and the data recorded so far: ``samples``,
    one Dataset per recorder (format 3), or ``data``, the merged Dataset (formats 1, 2)."""

    config: Any  # epmflow.config.Config
    snapshot: Any  # epmflow.simulation.Snapshot
    data: xr.Dataset
    tracker_state: dict[str, Any]
    samples: list[xr.Dataset] | None = None
    journal: Journal | None = None

    def recorder_data(self, i: int) -> xr.Dataset:
        """The samples recorder ``i`` had recorded (its part of the data)."""
        if self.samples is None:
            return self.data
        return self.samples[i] if i < len(self.samples) else xr.Dataset()


def _read_raw(path: Path) -> tuple[dict[str, np.ndarray], dict[str, dict], dict[str, Any]]:
    import h5netcdf

    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file (not a checkpoint)")
    try:
        with h5netcdf.File(path, "r") as f:
            attrs = dict(f.attrs)
            if not attrs.get("checkpoint"):
                kind = attrs.get("kind")
                what = f"a {kind} output, not a checkpoint" if kind else \
                    "not an epmflow checkpoint"
                raise CheckpointError(f"{path}: {what} (resume takes the .ckpt.nc file a run "
                                      "writes)")
            arrays, var_attrs = {}, {}
            for name, var in f.variables.items():
                arrays[name] = var[...]
                var_attrs[name] = dict(var.attrs)
    except CheckpointError:
        raise
    except Exception as err:  # noqa: BLE001 - OSError, RuntimeError ("Error iterating over
        # attributes": a flipped byte in HDF5's metadata), ValueError, KeyError, ...
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated, corrupted or "
                              f"not netCDF: {first_line(err)})") from None
    for name, a in var_attrs.items():  # bool arrays are stored as int8 by xarray
        if a.get("dtype") == "bool":
            arrays[name] = arrays[name].astype(bool)
    return arrays, var_attrs, attrs


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read and check a checkpoint (formats 1 to 4); :class:`CheckpointError` (one line) if
    it cannot be resumed, whatever is wrong with the file."""
    try:
        return _load_checkpoint(Path(path))
    except CheckpointError:
        raise
    except Exception as err:  # noqa: BLE001 - a damage no check above names: still one line
        raise CheckpointError(f"{path}: damaged checkpoint ({type(err).__name__}: "
                              f"{first_line(err)})") from None


def _load_checkpoint(path: Path) -> Checkpoint:
    from pydantic import ValidationError

    from .config import ConfigError, format_validation_error
    from .io import dataset_config
    from .propagators.fft import import_wisdom
    from .simulation import Snapshot

    arrays, _, attrs = _read_raw(path)
    try:
        fmt = int(attrs.get("checkpoint_format", 1))
    except (TypeError, ValueError):
        raise CheckpointError(f"{path}: checksum mismatch: the file was modified or "
                              "corrupted after it was written") from None
    if fmt > CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {fmt} (epmflow "
                              f"{attrs.get('version_epmflow')}); this epmflow reads formats "
                              f"1 to {CHECKPOINT_FORMAT}: upgrade epmflow")
    if fmt >= 3:
        state_arrays = {k: v for k, v in arrays.items() if k.startswith(("state_", "part_"))}
        if _checkpoint_digest(state_arrays, attrs, fmt) != attrs.get("checkpoint_sha256"):
            raise CheckpointError(f"{path}: checksum mismatch: the file was modified or "
                                  "corrupted after it was written")
    try:
        config = dataset_config(attrs)
    except ValidationError as err:
        raise CheckpointError(f"{path}: its stored configuration is invalid "
                              f"({format_validation_error(err)})") from None
    except (ConfigError, ValueError, KeyError) as err:
        raise CheckpointError(f"{path}: its stored configuration is invalid "
                              f"({first_line(err)})") from None
    try:
        state = State(
            stress=np.ascontiguousarray(arrays["state_stress"], dtype=np.float64),
            plastic=np.ascontiguousarray(arrays["state_plastic"].astype(np.uint8)),
            clock=np.ascontiguousarray(arrays["state_clock"], dtype=np.float64),
            step=int(attrs["checkpoint_step"]),
            strain=float(attrs["checkpoint_strain"]),
            line_displacement=np.asarray(arrays["state_line_displacement"], dtype=float),
            row_shift=np.asarray(arrays["state_row_shift"]).astype(np.int64),
            convection_offset=float(attrs["checkpoint_convection_offset"]),
        )
        rng_state = json.loads(attrs["rng_state"])
        tracker_state = json.loads(attrs["tracker_state"])
    except (KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f"{path}: incomplete checkpoint (missing or malformed "
                              f"{first_line(err)})") from None
    _check_state(path, config, state, arrays)
    ly = state.plastic.shape[0]
    samples = journal = None
    if fmt >= 2:
        totals = np.asarray(arrays["state_totals"], dtype=float).copy()
        yields = np.asarray(arrays["state_yields"], dtype=float).copy()
        parts: dict[str, dict[str, np.ndarray]] = {}
        for var, arr in arrays.items():
            if var.startswith("part_"):
                head, name = var[len("part_"):].split("__", 1)
                kind, part = head.split("_", 1)
                parts.setdefault(f"{kind}.{part}", {})[name] = np.array(arr)
    if fmt >= 3:
        info = json.loads(attrs["journal"])
        journal = Journal(data_dir(path), info["segments"])
        _adopt_segments(path, journal, path.parent / info["folder"])
        try:
            samples = journal.load()
        except CheckpointError as err:
            raise CheckpointError(f"{path}: {err}") from None
        data = xr.Dataset()
        times = [s["time"].values for s in samples if "time" in s.variables]
    else:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
        if fmt == 2:
            internal = ("state_", "part_")
        else:
            totals, yields, parts = _format1_parts(ds, ly)
            internal = ("state_", "observer_", "segment_")
        data = ds.drop_vars([v for v in ds.data_vars if v.startswith(internal)])
        data = data.drop_vars([c for c in ("component", "total", "yield_sum")
                               if c in data.coords])
        for key in _RESUME_ATTRS:
            data.attrs.pop(key, None)
        times = [data["time"].values] if "time" in data.variables else []
    t_ck = state.step * config.run.dt
    for t in times:
        if t.size and (np.any(np.diff(t) <= 0) or t[-1] > t_ck * (1 + 1e-9) + 1e-12):
            raise CheckpointError(f"{path}: the recorded times are not increasing up to the "
                                  f"checkpoint's t = {t_ck:g} (step {state.step} x dt "
                                  f"{config.run.dt:g}): the configuration does not match "
                                  "the state")
    try:  # (format 3 and before: a pickle, never unpickled; import_wisdom ignores it)
        import_wisdom(base64.b64decode(attrs.get("fftw_wisdom", ""), validate=False))
    except ValueError as err:
        raise CheckpointError(f"{path}: its FFTW wisdom is malformed ({first_line(err)})"
                              ) from None
    snapshot = Snapshot(state, rng_state, np.asarray(arrays["state_pool"], dtype=float).copy(),
                        totals, yields, parts, _stored_threads(attrs))
    return Checkpoint(config, snapshot, data, tracker_state, samples, journal)


def _stored_threads(attrs) -> int | None:
    """The FFT threads a checkpoint's run planned (``None`` for older checkpoints, or 0)."""
    try:
        threads = int(attrs.get("checkpoint_fft_threads", 0))
    except (TypeError, ValueError):
        return None
    return threads if 0 < threads <= 64 else None


def _adopt_segments(path: Path, journal: Journal, stored: Path) -> None:
    """A checkpoint copied or renamed without its data folder (or one of format 3, which
    named the folder it was written with): the listed segments its own folder lacks are
    linked (or copied) from the folder it names, so that the resume writes and prunes only
    its own folder and never the segments another checkpoint lists. (Segments are immutable:
    a link is safe.)"""
    own = journal.folder
    if stored.resolve() == own.resolve() or not stored.is_dir():
        return
    missing = [s["file"] for s in journal.segments if not (own / s["file"]).exists()]
    if not all((stored / name).is_file() for name in missing):
        return  # (Journal.load names the missing one)
    if missing:
        own.mkdir(parents=True, exist_ok=True)
    for name in missing:
        try:
            os.link(stored / name, own / name)
        except OSError:
            shutil.copy2(stored / name, own / name)


def _check_state(path: Path, config, state: State, arrays: dict[str, np.ndarray]) -> None:
    ly, lx = config.lattice.ly, config.lattice.lx
    if state.stress.shape != (2, ly, lx) or state.plastic.shape != (ly, lx) or \
            state.clock.shape != (ly, lx):
        raise CheckpointError(f"{path}: the state is a {state.plastic.shape[-1]} x "
                              f"{state.plastic.shape[0]} lattice, its configuration {lx} x "
                              f"{ly}")
    if state.step < 0 or not np.isfinite(state.stress).all():
        raise CheckpointError(f"{path}: the state holds a negative step or non-finite "
                              "stresses")
    if np.any(arrays["state_plastic"] > 1):
        raise CheckpointError(f"{path}: plastic states other than 0 and 1")
    pool = np.asarray(arrays["state_pool"])
    if pool.size and not (np.isfinite(pool).all() and (pool >= 0).all()):
        raise CheckpointError(f"{path}: the random pool holds invalid values")


_SEGMENT_INTS = ("open", "step", "horizon", "count", "violations", "opens", "firings",
                 "incremental", "retired")
_SEGMENT_FLTS = ("mean_xx", "mean_xy", "ref_xx", "ref_xy", "next_fire")
_CHANNEL_SCALARS = ("interval_steps", "interval_max_correction", "total_correction", "windows",
                    "window_fill")
_CHANNEL_PROFILES = ("profile_stress_xy", "profile_stress_xx", "profile_plastic",
                     "profile_velocity", "profile_plastic_rate", "profile_steps")


def _format1_parts(ds: xr.Dataset, ly: int):
    """The running sums and parts of a checkpoint of epmflow 0.1 (index-coded arrays)."""
    totals = ds["state_stats"].values.copy()
    yields = np.zeros((3, ly))
    parts: dict[str, dict[str, np.ndarray]] = {}
    seg = {v[len("segment_"):]: ds[v].values for v in ds.data_vars if v.startswith("segment_")}
    if seg:
        new = {k: seg[k].copy() for k in ("base", "sclock", "ref", "fire", "bound", "sbar",
                                           "idx", "pst", "acc", "budget")}
        new.update({k: seg["ints"][i:i + 1].copy() for i, k in enumerate(_SEGMENT_INTS)})
        new.update({k: seg["flts"][i:i + 1].copy() for i, k in enumerate(_SEGMENT_FLTS)})
        parts["stepper.thinned"] = new
    obs = {v[len("observer_"):]: ds[v].values for v in ds.data_vars if v.startswith("observer_")}
    if obs:
        new = {k: obs[k].copy() for k in ("rate_acc", "rate_sum", "rate_sum_sq",
                                           "interval_velocity", "shift_counts")}
        new.update({k: obs["scalars"][i:i + 1].copy() for i, k in enumerate(_CHANNEL_SCALARS)})
        new.update({k: obs["profile_sums"][i].copy() for i, k in enumerate(_CHANNEL_PROFILES)})
        # 0.1 kept linear sums of the folded angle, which cannot give the circular ones:
        # NaN until the statistics restart (the channel's at the end of its transient)
        ys = obs["yield_stats"]
        nan = np.full_like(ys[1], np.nan)
        new.update(yield_count=ys[0].copy(), yield_cos=nan, yield_sin=nan.copy())
        yields[0] = ys[0]
        yields[1:] = np.nan
        parts["hook.channel"] = new
    return totals, yields, parts
