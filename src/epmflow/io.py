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
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .config import Config
from .dynamics import State

__all__ = [
    "package_versions",
    "standard_attrs",
    "write_dataset",
    "open_dataset",
    "save_checkpoint",
    "load_checkpoint",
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


def open_dataset(path: str | Path) -> xr.Dataset:
    """Open an epmflow netCDF file fully into memory (the file is closed afterwards)."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


# -- checkpoints --------------------------------------------------------------------------

def _rng_state_json(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def _rng_from_json(text: str) -> np.random.Generator:
    state = json.loads(text)
    bitgen = getattr(np.random, state["bit_generator"])()
    bitgen.state = state
    return np.random.Generator(bitgen)


def save_checkpoint(path: str | Path, sim, data: xr.Dataset,
                    tracker_state: dict[str, Any]) -> Path:
    """Write a checkpoint: the data recorded so far plus everything needed to resume.

    The file is itself a valid output (the data so far), with the state variables
    ``state_*`` and the resume information in attrs.
    """
    from .propagators.fft import export_wisdom

    st: State = sim.state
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
    ds["state_pool"] = xr.DataArray(sim.pool.remaining.copy(), dims=("pool",),
                                    attrs={"units": "1", "long_name": "unused Exp(1) "
                                           "thresholds drawn from the generator"})
    if sim.observer is not None:
        for name, arr in sim.observer.get_state().items():
            arr = np.atleast_1d(np.asarray(arr))
            dims = tuple(f"observer_{name}_{i}" for i in range(arr.ndim))
            ds[f"observer_{name}"] = xr.DataArray(arr, dims=dims, attrs={
                "units": "1", "long_name": f"running sum {name} of the protocol observer"})
    segment = sim.segment_state()
    if segment is not None:  # an open thinned segment continues after a resume
        for name, arr in segment.items():
            dims = tuple(f"segment_{name}_{i}" for i in range(arr.ndim))
            ds[f"segment_{name}"] = xr.DataArray(arr, dims=dims, attrs={
                "units": "1", "long_name": f"thinned segment bookkeeping: {name}"})
    ds["state_stats"] = xr.DataArray(sim.stats, dims=("stat",),
                                     attrs={"units": "1", "long_name": "cumulative per-step "
                                            "lattice means"})
    ds.attrs.update({
        "checkpoint": 1,
        "checkpoint_step": int(st.step),
        "checkpoint_strain": float(st.strain),
        "checkpoint_convection_offset": float(st.convection_offset),
        "rng_state": _rng_state_json(sim.rng),
        "fftw_wisdom": base64.b64encode(export_wisdom()).decode("ascii"),
        "tracker_state": json.dumps(tracker_state),
    })
    return write_dataset(ds, path)


def load_checkpoint(path: str | Path):
    """Read a checkpoint: ``(config, state, rng, pool, data, tracker_state, observer_state,
    segment_state)`` (the last two None where the run had none)."""
    import tomllib

    from .propagators.fft import import_wisdom

    ds = open_dataset(path)
    if not ds.attrs.get("checkpoint"):
        raise ValueError(f"{path} is not an epmflow checkpoint")
    config = Config.model_validate(tomllib.loads(ds.attrs["config_toml"]))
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
    rng = _rng_from_json(ds.attrs["rng_state"])
    pool = ds["state_pool"].values.copy()
    stats = ds["state_stats"].values.copy()
    tracker_state = json.loads(ds.attrs["tracker_state"])
    tracker_state["_stats"] = stats.tolist()
    observer_state = {v[len("observer_"):]: ds[v].values.copy() for v in ds.data_vars
                      if v.startswith("observer_")} or None
    segment_state = {v[len("segment_"):]: ds[v].values.copy() for v in ds.data_vars
                     if v.startswith("segment_")} or None
    data = ds.drop_vars([v for v in ds.data_vars
                         if v.startswith(("state_", "observer_", "segment_"))])
    for key in ("checkpoint", "checkpoint_step", "checkpoint_strain", "rng_state",
                "fftw_wisdom", "tracker_state", "checkpoint_convection_offset"):
        data.attrs.pop(key, None)
    return config, state, rng, pool, data, tracker_state, observer_state, segment_state
