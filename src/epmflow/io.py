"""Datasets and files: attributes every output carries, atomic netCDF writes, checkpoints.

All outputs are :class:`xarray.Dataset` objects written with the ``h5netcdf`` engine. Every
variable carries ``units`` and ``long_name``; ``attrs`` hold the full configuration (TOML), the
seed and the versions of the packages that produced the data. Files are written to a temporary
name in the target directory and renamed, so a reader never sees a partial file.

Model units: stresses in ``sigma_y``, times in ``tau``, lengths in block sizes ``a``.
"""

from __future__ import annotations

import base64
import json
import os
import platform
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .config import Config
from .dynamics import TOTALS, State

__all__ = [
    "package_versions",
    "standard_attrs",
    "write_dataset",
    "open_dataset",
    "save_checkpoint",
    "load_checkpoint",
    "Checkpoint",
    "lattice_coords",
]

def package_versions() -> dict[str, str]:
    """Versions of the packages that shape the numbers."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("epmflow", "numpy", "scipy", "numba", "pyfftw", "xarray", "h5netcdf"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "absent"
    return out


def standard_attrs(config: Config, kind: str, **extra: Any) -> dict[str, Any]:
    """Attributes of every output: kind, configuration, seed, versions, conventions."""
    attrs: dict[str, Any] = {
        "title": f"epmflow {kind}",
        "kind": kind,
        "model": "Nicolas & Barrat, Soft Matter 2013 (tensorial elastoplastic lattice model)",
        "config_toml": config.to_toml(),
        "seed": int(config.run.seed),
        "units_note": "model units: stress in sigma_y, time in tau, length in block size a",
        "Conventions": "CF-1.8",
    }
    for name, version in package_versions().items():
        attrs[f"version_{name}"] = version
    attrs.update(extra)
    return attrs


def lattice_coords(ly: int, lx: int) -> dict[str, xr.DataArray]:
    """Block-centre coordinates ``y = j + 1/2``, ``x = i + 1/2``."""
    return {
        "y": xr.DataArray(np.arange(ly) + 0.5, dims="y",
                          attrs={"units": "a", "long_name": "block centre, gradient direction"}),
        "x": xr.DataArray(np.arange(lx) + 0.5, dims="x",
                          attrs={"units": "a", "long_name": "block centre, flow direction"}),
    }


def _check_metadata(ds: xr.Dataset) -> None:
    for name, var in {**ds.data_vars, **ds.coords}.items():
        missing = [k for k in ("units", "long_name") if k not in var.attrs]
        if missing:
            raise ValueError(f"variable {name!r} lacks {', '.join(missing)}")


class OutputPathError(ValueError):
    """An output path that cannot be written; the message is one line naming it."""


def check_output_paths(output=None, checkpoint=None, inputs=()) -> None:
    """Check, before any compute, that the output and checkpoint paths can be written: not a
    directory, the nearest existing parent a writable directory, output and checkpoint not
    the same file and neither one an input file (a configuration, the checkpoint resumed
    from as the output). Raises :class:`OutputPathError`."""
    paths = [(role, Path(p)) for role, p in (("output", output), ("checkpoint", checkpoint))
             if p is not None]
    for role, path in paths:
        if path.is_dir():
            raise OutputPathError(f"{role} {path}: is a directory")
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise OutputPathError(f"{role} {path}: {parent} is not a directory")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputPathError(f"{role} {path}: cannot write in {parent} (permission "
                                  "denied or read-only file system)")
        if path.exists() and not os.access(path, os.W_OK):
            raise OutputPathError(f"{role} {path}: the file is not writable")
    resolved = {role: path.resolve() for role, path in paths}
    if len(resolved) == 2 and resolved["output"] == resolved["checkpoint"]:
        raise OutputPathError(f"output {output}: is also the checkpoint; choose another -o")
    for p in inputs:
        if p is not None and resolved.get("output") == Path(p).resolve():
            raise OutputPathError(f"output {output}: would overwrite the input {p}")


def write_dataset(ds: xr.Dataset, path: str | Path) -> Path:
    """Write ``ds`` to netCDF (h5netcdf) atomically: temporary file, then rename."""
    _check_metadata(ds)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="h5netcdf")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def dataset_config(attrs) -> Config:
    """The configuration an epmflow file was made with, from its attributes (a Dataset's
    ``attrs`` or the mapping of a file opened with h5netcdf)."""
    import tomllib

    return Config.model_validate(tomllib.loads(attrs["config_toml"]))


def file_attrs(path: str | Path) -> dict[str, Any]:
    """The global attributes of a netCDF file, without reading its variables."""
    import h5netcdf

    with h5netcdf.File(path, "r") as f:
        return dict(f.attrs)


def open_dataset(path: str | Path) -> xr.Dataset:
    """Open an epmflow netCDF file fully into memory (the file is closed afterwards)."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


# -- checkpoints --------------------------------------------------------------------------

@dataclass
class Checkpoint:
    """What a checkpoint file holds: the configuration, the :class:`~epmflow.run.Snapshot` to
    continue from, the data recorded so far and the recorders' partial state."""

    config: Config
    snapshot: Any  # epmflow.run.Snapshot
    data: xr.Dataset
    tracker_state: dict[str, Any]


_RESUME_ATTRS = ("checkpoint", "checkpoint_step", "checkpoint_strain", "rng_state",
                 "fftw_wisdom", "tracker_state", "checkpoint_convection_offset",
                 "checkpoint_format")
CHECKPOINT_FORMAT = 2  # 1: epmflow 0.1 (observer_* / segment_* variables); 2: part_*


def _part_var(key: str, name: str) -> str:
    return f"part_{key.replace('.', '_', 1)}__{name}"


def save_checkpoint(path: str | Path, sim, data: xr.Dataset,
                    tracker_state: dict[str, Any]) -> Path:
    """Write a checkpoint: the data recorded so far plus the run's :class:`Snapshot`.

    The file is itself a valid output (the data so far), with the state variables
    ``state_*``, one variable ``part_<kind>_<name>__<field>`` per array of a stepper's or a
    hook's own state, and the resume information in attrs.
    """
    from .propagators.fft import export_wisdom

    snap = sim.snapshot()
    st: State = snap.state
    ly, lx = st.plastic.shape
    ds = data.copy()
    comp = xr.DataArray(["xx", "xy"], dims="component",
                        attrs={"units": "1", "long_name": "deviatoric stress component"})
    ds = ds.assign_coords(component=comp)
    if "y" not in ds.coords:
        ds = ds.assign_coords(lattice_coords(ly, lx))
    ds["state_stress"] = xr.DataArray(st.stress, dims=("component", "y", "x"),
                                      attrs={"units": "sigma_y", "long_name": "block stress"})
    ds["state_plastic"] = xr.DataArray(st.plastic, dims=("y", "x"),
                                       attrs={"units": "1", "long_name": "plastic state n"})
    ds["state_clock"] = xr.DataArray(st.clock, dims=("y", "x"),
                                     attrs={"units": "1", "long_name": "switching clock: Exp(1) "
                                            "threshold minus the rate integrated since the "
                                            "last switch"})
    ds["state_line_displacement"] = xr.DataArray(
        st.line_displacement, dims=("y",),
        attrs={"units": "a", "long_name": "streamline displacement since t = 0"})
    ds["state_row_shift"] = xr.DataArray(
        st.row_shift, dims=("y",),
        attrs={"units": "a", "long_name": "whole blocks each row has been shifted by"})
    ds["state_pool"] = xr.DataArray(snap.pool, dims=("pool",),
                                    attrs={"units": "1", "long_name": "unused Exp(1) "
                                           "thresholds drawn from the generator"})
    ds["state_totals"] = xr.DataArray(snap.totals, dims=("total",), attrs={
        "units": "1", "long_name": "running sums over the steps: " + ", ".join(TOTALS)})
    ds["state_yields"] = xr.DataArray(snap.yields, dims=("yield_sum", "y"), attrs={
        "units": "1", "long_name": "per-row yield-angle sums: count, cos 4 theta, sin 4 theta"})
    for key, arrays in snap.parts.items():
        for name, arr in arrays.items():
            arr = np.atleast_1d(np.asarray(arr))
            var = _part_var(key, name)
            ds[var] = xr.DataArray(arr, dims=tuple(f"{var}_{i}" for i in range(arr.ndim)),
                                   attrs={"units": "1", "long_name": f"{key}: {name}"})
    ds.attrs.update({
        "checkpoint": 1,
        "checkpoint_format": CHECKPOINT_FORMAT,
        "checkpoint_step": int(st.step),
        "checkpoint_strain": float(st.strain),
        "checkpoint_convection_offset": float(st.convection_offset),
        "rng_state": json.dumps(snap.rng_state),
        "fftw_wisdom": base64.b64encode(export_wisdom()).decode("ascii"),
        "tracker_state": json.dumps(tracker_state),
    })
    return write_dataset(ds, path)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint (also one written by epmflow 0.1)."""

    from .propagators.fft import import_wisdom
    from .run import Snapshot

    ds = open_dataset(path)
    if not ds.attrs.get("checkpoint"):
        raise ValueError(f"{path} is not an epmflow checkpoint")
    config = dataset_config(ds.attrs)
    import_wisdom(base64.b64decode(ds.attrs.get("fftw_wisdom", "")))
    state = State(
        stress=np.ascontiguousarray(ds["state_stress"].values),
        plastic=np.ascontiguousarray(ds["state_plastic"].values.astype(np.uint8)),
        clock=np.ascontiguousarray(ds["state_clock"].values),
        step=int(ds.attrs["checkpoint_step"]),
        strain=float(ds.attrs["checkpoint_strain"]),
        line_displacement=ds["state_line_displacement"].values.copy(),
        row_shift=ds["state_row_shift"].values.astype(np.int64),
        convection_offset=float(ds.attrs["checkpoint_convection_offset"]),
    )
    ly = state.plastic.shape[0]
    if int(ds.attrs.get("checkpoint_format", 1)) >= 2:
        totals = ds["state_totals"].values.copy()
        yields = ds["state_yields"].values.copy()
        parts: dict[str, dict[str, np.ndarray]] = {}
        for var in ds.data_vars:
            if var.startswith("part_"):
                head, name = var[len("part_"):].split("__", 1)
                kind, part = head.split("_", 1)
                parts.setdefault(f"{kind}.{part}", {})[name] = ds[var].values.copy()
        internal = ("state_", "part_")
    else:
        totals, yields, parts = _format1_parts(ds, ly)
        internal = ("state_", "observer_", "segment_")
    snapshot = Snapshot(state, json.loads(ds.attrs["rng_state"]), ds["state_pool"].values.copy(),
                        totals, yields, parts)
    tracker_state = json.loads(ds.attrs["tracker_state"])
    data = ds.drop_vars([v for v in ds.data_vars if v.startswith(internal)])
    data = data.drop_vars([c for c in ("component", "total", "yield_sum") if c in data.coords])
    for key in _RESUME_ATTRS:
        data.attrs.pop(key, None)
    return Checkpoint(config, snapshot, data, tracker_state)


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
