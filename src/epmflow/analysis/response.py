r"""The elastic response to a single plastic event (paper Figs. 1, 3 and 4).

Normalisation. The propagator maps the plastic strain of a block to the elastic strain it
induces with the same matrix with which it maps a plastic stress rate ``2 mu eps_pl_dot`` to
the stress rate (eqs. defG_inf, Master_eq): ``eps^(1) = G eps^pl`` and
``sigma^(1) = 2 mu eps^(1) = G (2 mu eps^pl)``. The fields returned here are the propagator's
column for a unit plastic strain ``eps^pl = 1`` of one component on one block: the elastic
strain change of every block (dimensionless), equal to the elastic stress change per unit
plastic stress ``2 mu eps^pl``. Displacements are per unit plastic strain, in block sizes a.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..propagators import build_propagator
from ..propagators.displacement import displacement

__all__ = ["single_event_response", "wall_self_response_profile"]


def _coords(ly: int, lx: int) -> dict:
    return {
        "y": ("y", np.arange(ly) + 0.5, {"units": "a",
                                         "long_name": "block centre, gradient direction"}),
        "x": ("x", np.arange(lx) + 0.5, {"units": "a",
                                         "long_name": "block centre, flow direction"}),
    }


def _propagator(geometry: str, lx: int, ly: int, refine: int, walls: str,
                wall_kernel: str = "continuum"):
    if geometry == "periodic":
        return build_propagator("periodic", lx, ly, refine=refine, mean_mode="strain")
    if geometry == "channel":
        return build_propagator("channel", lx, ly, refine=refine, walls=walls,
                                wall_kernel=wall_kernel)
    raise ValueError(f"geometry must be 'periodic' or 'channel', not {geometry!r}")


def single_event_response(geometry: str = "periodic", lx: int = 64, ly: int = 64,
                          row: int | None = None, col: int | None = None,
                          component: str = "xy", refine: int = 2,
                          walls: str = "boundary",
                          wall_kernel: str = "continuum") -> xr.Dataset:
    """Strain and displacement fields induced by a unit plastic strain of one block.

    Parameters
    ----------
    geometry
        ``"periodic"`` (imposed strain, ``G(0) = -1``) or ``"channel"``.
    lx, ly
        Lattice size in blocks.
    row, col
        The event's block (default: the centre of the lattice).
    component
        ``"xy"`` (a shear event, the paper's Fig. 1) or ``"xx"``.
    refine
        Subblocks per block edge of the propagator.
    walls
        Channel only: ``"boundary"`` or ``"centre"`` (see
        :class:`~epmflow.propagators.channel.ChannelPropagator`).
    wall_kernel
        Channel only: ``"continuum"`` or ``"lattice"`` (``[channel] wall_kernel``).

    Returns
    -------
    xarray.Dataset
        Variables ``eps_xx``, ``eps_xy`` (dims ``(y, x)``): elastic strain change per unit
        plastic strain (block values; the event's own block included); ``u_x``, ``u_y``
        (dims ``(y, x)``): displacement per unit plastic strain, in ``a`` (block means; the
        periodic one is the zero-mean periodic part). Coordinates ``y = j + 1/2``,
        ``x = i + 1/2``. Attributes: ``geometry, lx, ly, row, col, component, refine, walls``
        (plus ``kind`` and, for the channel, ``wall_positions``).
    """
    if component not in ("xx", "xy"):
        raise ValueError("component must be 'xx' or 'xy'")
    row = ly // 2 if row is None else int(row)
    col = lx // 2 if col is None else int(col)
    if not (0 <= row < ly and 0 <= col < lx):
        raise ValueError("the event's block must lie on the lattice")
    prop = _propagator(geometry, lx, ly, refine, walls, wall_kernel)
    src = np.zeros((2, ly, lx))
    src[0 if component == "xx" else 1, row, col] = 1.0
    resp = prop.apply(src)
    u = displacement(prop, src)
    dims = ("y", "x")
    strain_name = {"xx": "elastic strain change eps_xx per unit plastic strain",
                   "xy": "elastic strain change eps_xy per unit plastic strain"}
    data = {
        "eps_xx": (dims, resp[0], {"units": "1", "long_name": strain_name["xx"]}),
        "eps_xy": (dims, resp[1], {"units": "1", "long_name": strain_name["xy"]}),
        "u_x": (dims, u[0], {"units": "a",
                             "long_name": "displacement u_x per unit plastic strain"}),
        "u_y": (dims, u[1], {"units": "a",
                             "long_name": "displacement u_y per unit plastic strain"}),
    }
    attrs = {
        "kind": "single_event_response",
        "geometry": geometry, "lx": int(lx), "ly": int(ly), "row": row, "col": col,
        "component": component, "refine": int(refine),
        "walls": walls if geometry == "channel" else "none",
        "wall_kernel": wall_kernel if geometry == "channel" else "none",
        "normalisation": "propagator column: elastic strain per unit plastic strain "
                         "(= elastic stress per unit plastic stress 2 mu eps_pl)",
    }
    if geometry == "channel":
        attrs["wall_positions"] = list(prop.wall_positions)
    else:
        attrs["mean_mode"] = "strain"
    return xr.Dataset(data, coords=_coords(ly, lx), attrs=attrs)


def wall_self_response_profile(lx: int = 64, ly: int = 32, refine: int = 2,
                               walls: str = "boundary", component: str = "xy",
                               bulk_ly: int | None = None,
                               wall_kernel: str = "continuum") -> xr.Dataset:
    """Block self-response across the channel, normalised by the bulk value (paper Fig. 3).

    For every row j the event sits on block ``(j, 0)`` (all columns are equivalent) and the
    response of the same block is recorded. The bulk value is the self-response of the
    periodic lattice ``lx x bulk_ly`` (default ``8 ly``, imposed stress, ``G(0) = 0``), i.e.
    far from any wall, with the same ``lx`` and ``refine``.

    Returns
    -------
    xarray.Dataset
        ``self_response`` (y): ``G_cc`` of the block on itself (c = component);
        ``ratio`` (y): ``|self_response| / |bulk|``; coordinate ``distance`` (y): distance of
        the block centre to the nearest no-slip line, in a. Attributes: ``bulk`` and the
        parameters.
    """
    if component not in ("xx", "xy"):
        raise ValueError("component must be 'xx' or 'xy'")
    prop = _propagator("channel", lx, ly, refine, walls, wall_kernel)
    c = 0 if component == "xx" else 1
    g = np.array([prop.response(component, j, 0)[c, j, 0] for j in range(ly)])
    bulk_ly = 8 * ly if bulk_ly is None else int(bulk_ly)
    per = build_propagator("periodic", lx, bulk_ly, refine=refine, mean_mode="stress")
    bulk = float(per.response(component, 0, 0)[c, 0, 0])
    y = np.arange(ly) + 0.5
    y0, y1 = prop.wall_positions
    dist = np.minimum(np.abs(y - y0), np.abs(y1 - y))
    coords = _coords(ly, 1)
    del coords["x"]
    coords["distance"] = ("y", dist, {"units": "a",
                                      "long_name": "distance of the block centre to the "
                                                   "nearest wall"})
    data = {
        "self_response": ("y", g, {"units": "1", "long_name": f"self-response G_{component}"
                                                             f",{component} of the block"}),
        "ratio": ("y", np.abs(g) / abs(bulk),
                  {"units": "1", "long_name": "|self-response| / |bulk self-response|"}),
    }
    attrs = {"kind": "wall_self_response_profile", "geometry": "channel", "lx": int(lx),
             "ly": int(ly), "refine": int(refine), "walls": walls, "wall_kernel": wall_kernel,
             "component": component,
             "bulk": bulk, "bulk_ly": bulk_ly,
             "bulk_definition": "self-response of the periodic lattice lx x bulk_ly, "
                                "G(0) = 0"}
    return xr.Dataset(data, coords=coords, attrs=attrs)
