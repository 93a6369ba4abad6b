"""All finished runs of a sweep as one Dataset, and reductions over seeds."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import xarray as xr

from .spec import Sweep, field_units

__all__ = ["collect_sweep", "seed_mean"]


def _missing_like(template: xr.Dataset) -> xr.Dataset:
    out = template.copy()
    for name, var in template.data_vars.items():
        if var.dtype.kind in "biuf":
            out[name] = xr.full_like(var, np.nan, dtype=float)
        else:
            out = out.drop_vars(name)
    return out


def collect_sweep(sweep: Sweep, variables: Sequence[str] | None = None) -> xr.Dataset:
    """Open every finished run of ``sweep`` as one Dataset.

    Dimensions: one per axis (named by the field's last part, or by the whole
    ``table.field`` where two axes share it or a run has a variable of that name, as
    ``shear_rate`` in simple shear) for ``mode = "product"``; ``point`` (the
    axes as its coordinates) for ``mode = "zip"`` with several axes; then ``seed`` (the run's
    number within its point, 0 ... seeds-1), then the runs' own dimensions (``time`` and so
    on; runs of different lengths are aligned, NaN beyond a run's end). ``run_seed`` holds
    each run's random seed. Runs not finished are NaN and listed in the attribute
    ``missing_runs`` (never dropped). ``variables`` selects data variables (default: all).
    """
    from ..io import open_dataset, standard_attrs

    if sweep.folder is None:
        raise ValueError("a sweep without a folder has no files to collect")
    loaded = {}
    names: set[str] = set()
    for run in sweep.runs:
        if run.output.exists():
            ds = open_dataset(run.output)
            if not names:
                names = set(ds.variables) | set(ds.dims)  # a run's own names win
            if variables is not None:
                ds = ds[list(variables)]
            loaded[run.name] = ds
    if not loaded:
        raise ValueError(f"{sweep.folder}: no finished runs to collect")
    template = _missing_like(next(iter(loaded.values())))
    keys = list(sweep.axes)
    dims = {k: (d if d not in names else k) for k, d in sweep.dims.items()}
    zip_point = sweep.table.mode == "zip" and len(keys) > 1
    outer = ["point"] if zip_point else [dims[k] for k in keys]
    if sweep.table.mode == "zip" and len(keys) == 1:
        shape = [len(sweep.axes[keys[0]])]
    elif zip_point:
        shape = [len(sweep.axes[keys[0]])]
    else:
        shape = [len(sweep.axes[k]) for k in keys]
    seeds = sweep.table.seeds
    grid = np.empty((*shape, seeds), dtype=object)
    run_seed = np.zeros((*shape, seeds), dtype=np.int64)
    finished = np.zeros((*shape, seeds), dtype=np.int8)
    missing = []
    for run in sweep.runs:
        idx = (*run.index, run.seed_index)
        ds = loaded.get(run.name)
        if ds is None:
            missing.append(run.name)
            ds = template
        attrs_free = ds.copy()
        attrs_free.attrs = {}
        grid[idx] = attrs_free
        run_seed[idx] = run.seed
        finished[idx] = run.name in loaded
    combined = xr.combine_nested(grid.tolist(), concat_dim=[*outer, "seed"], join="outer",
                                 combine_attrs="override", coords="minimal", data_vars="all",
                                 compat="override").transpose(*outer, "seed", ...)
    coords = {"seed": xr.DataArray(np.arange(seeds), dims="seed", attrs={
        "units": "1", "long_name": "number of the run among its point's seeds"})}
    for key in keys:
        dim = "point" if zip_point else dims[key]
        values = sweep.axes[key]
        coords[dims[key]] = xr.DataArray(values, dims=dim, attrs={
            "units": field_units(key), "long_name": f"sweep axis {key}"})
    combined = combined.assign_coords(coords)
    if zip_point:
        combined = combined.assign_coords(point=xr.DataArray(
            np.arange(shape[0]), dims="point", attrs={"units": "1",
                                                      "long_name": "point of the sweep"}))
    combined["run_seed"] = xr.DataArray(run_seed, dims=(*outer, "seed"), attrs={
        "units": "1", "long_name": "random seed of each run"})
    combined["finished"] = xr.DataArray(finished, dims=(*outer, "seed"), attrs={
        "units": "1", "long_name": "1 if the run finished (else its values are NaN)"})
    attrs = standard_attrs(sweep.base, "sweep", sweep_toml=sweep.to_toml(),
                           sweep_mode=sweep.table.mode, seed_mode=sweep.table.seed_mode,
                           runs_total=len(sweep.runs), runs_collected=len(loaded),
                           missing_runs=", ".join(missing) or "none")
    attrs.pop("seed")
    first = next(iter(loaded.values())).attrs
    for key in ("protocol", "protocol_description", "geometry"):
        if key in first:
            attrs[key] = first[key]
    combined.attrs = attrs
    return combined


def seed_mean(ds: xr.Dataset, dim: str = "seed") -> xr.Dataset:
    """Mean over seeds of every numeric variable, with ``<name>_sem`` (standard error: the
    standard deviation over the finished seeds, ddof 1, over the square root of their number;
    NaN with fewer than two) and ``n_seeds`` (how many were finished)."""
    out = {}
    for name, var in ds.data_vars.items():
        if dim not in var.dims or var.dtype.kind not in "biuf" or name in ("run_seed",
                                                                           "finished"):
            continue
        n = var.notnull().sum(dim)
        mean = var.mean(dim, skipna=True, keep_attrs=True)
        with warnings.catch_warnings():  # (one finished seed: NaN, said in the docstring)
            warnings.simplefilter("ignore", RuntimeWarning)
            sem = var.std(dim, ddof=1, skipna=True) / np.sqrt(n.where(n > 0))
        what = var.attrs.get("long_name", name)
        sem.attrs = {"units": var.attrs.get("units", "1"),
                     "long_name": f"standard error over seeds of {what}"}
        out[name], out[f"{name}_sem"] = mean, sem
    res = xr.Dataset(out, attrs=dict(ds.attrs))
    if "finished" in ds:
        res["n_seeds"] = ds.finished.sum(dim).astype(np.int64).assign_attrs(
            units="1", long_name="finished seeds averaged")
    res.attrs["reduced_over"] = f"{dim} (mean, standard error)"
    return res
