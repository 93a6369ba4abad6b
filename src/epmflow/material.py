"""The material: its parameters (:class:`Material`) and, where they vary in space, the
per-block arrays the kernels read (:class:`Sites`, built by :func:`site_material` from a
configuration's ``[material] rows`` and ``sites``; the only place that reads a material
file). The kernels of :mod:`epmflow.dynamics` take these as arguments and import nothing
from here."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["Material", "Sites", "site_material", "SITE_FIELDS"]

SITE_FIELDS = ("sigma_y", "sigma_uy", "x_loc", "x_res", "tau")
"""The material parameters that may vary from row to row or block to block."""


@dataclass(frozen=True)
class Material:
    """Material parameters in model units (defaults: the paper's emulsion fit).

    Attributes
    ----------
    mu : shear modulus
    tau : duration of a plastic event (relaxation time)
    sigma_y : yield stress (scale of the activation rate)
    sigma_uy : threshold below which no block yields; also the recovery scale
    x_loc : activation "temperature" of yielding
    x_res : activation "temperature" of recovery
    """

    mu: float = 1.0
    tau: float = 1.0
    sigma_y: float = 1.0
    sigma_uy: float = 0.17
    x_loc: float = 0.249
    x_res: float = 1.66



class Sites(NamedTuple):
    """Material parameters that vary from block to block (flat, (N,) each), for
    :func:`~epmflow.dynamics.euler_update_sites`; the other parameters stay in :class:`Params`.

    ``tau_ratio``: ``tau / tau_i``, the reference duration ``tau`` (``Params.inv_tau = 1 /
    tau``) over the block's own; ``None`` when tau is uniform (then the kernels are those of
    the scalar ``tau``). A block's plastic stress rate is ``n sigma / tau_i = n sigma inv_tau
    tau_ratio`` and its rates ``l, e`` carry ``1 / tau_i`` (module docstring)."""

    sigma_y: np.ndarray
    sigma_uy: np.ndarray
    inv_x_loc: np.ndarray
    inv_x_res: np.ndarray
    tau_ratio: np.ndarray | None = None


def site_material(config, ly: int, lx: int) -> Sites | None:
    """The per-block material of ``config`` (``[material] rows`` and ``sites``), or ``None``
    when it is uniform (then the kernels take the scalars, unchanged). ``tau_ratio`` is
    ``None`` unless ``tau`` is given per row or per block. Raises ``ValueError`` (one line,
    naming the field) for a file of the wrong shape, a non-positive value, or a ``tau`` of
    the file below ``10 run.dt``."""
    m = config.material
    if not m.rows and not m.sites:
        return None
    fields = {name: np.full((ly, lx), float(getattr(m, name))) for name in SITE_FIELDS}
    given = set(m.rows)
    for name, values in m.rows.items():
        fields[name][...] = np.asarray(values, dtype=float)[:, None]
    if m.sites:
        import xarray as xr

        try:
            with xr.open_dataset(m.sites, engine="h5netcdf") as ds:
                found = [name for name in fields if name in ds]
                given.update(found)
                for name in found:
                    arr = np.asarray(ds[name].values, dtype=float)
                    if arr.shape != (ly, lx):
                        raise ValueError(f"material.sites: {m.sites}: {name} has shape "
                                         f"{arr.shape}, the lattice (ly, lx) = ({ly}, {lx})")
                    fields[name][...] = arr
        except OSError as err:
            raise ValueError(f"material.sites: {m.sites}: not a readable netCDF file "
                             f"({err})") from None
        if not found:
            raise ValueError(f"material.sites: {m.sites} holds none of "
                             f"{', '.join(SITE_FIELDS)}")
    for name, arr in fields.items():
        bad = ~np.isfinite(arr) | ((arr < 0) if name == "sigma_uy" else (arr <= 0))
        if bad.any():
            raise ValueError(f"material.sites: {name} must be finite and "
                             f"{'>= 0' if name == 'sigma_uy' else '> 0'} on every block")
    tau_min = float(fields["tau"].min())
    if config.run.dt > 0.1 * tau_min:
        raise ValueError(f"run.dt must be <= 0.1 tau = {0.1 * tau_min:g} on every block "
                         f"(the smallest tau of material.sites; got {config.run.dt:g})")
    flat = {name: np.ascontiguousarray(arr.ravel()) for name, arr in fields.items()}
    return Sites(flat["sigma_y"], flat["sigma_uy"], 1.0 / flat["x_loc"], 1.0 / flat["x_res"],
                 float(m.tau) / flat["tau"] if "tau" in given else None)


