"""The plotting package's shared pieces: a new figure's Axes, and the registry of each
Dataset kind's (and each protocol's) standard plot, which :func:`plot_dataset` consults and
the plotting modules fill (:func:`register_plot`)."""

from __future__ import annotations

import xarray as xr

__all__ = ["new_axes", "register_plot", "plot_dataset"]


def new_axes(ax=None, figsize=(5.0, 3.6)):
    """``ax`` itself, or the Axes of a new figure."""
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


_BY_KIND: dict = {}  # the standard plot of a Dataset, by its kind


_BY_PROTOCOL: dict = {}  # the standard plot of a run, by its protocol (default plot_series)


def plot_dataset(ds: xr.Dataset, ax=None):
    """The standard plot of a Dataset, chosen by its ``kind`` (and ``protocol``) attribute."""
    kind = ds.attrs.get("kind", "run")
    if kind == "run" and ds.attrs.get("protocol") in _BY_PROTOCOL:
        return _BY_PROTOCOL[ds.attrs["protocol"]](ds, ax=ax)
    try:
        fn = _BY_KIND[kind]
    except KeyError:
        raise ValueError(f"no standard plot for kind {kind!r}; choose one of "
                         f"{sorted(_BY_KIND)}") from None
    return fn(ds, ax=ax)


def register_plot(kind: str, fn, protocol: str | None = None) -> None:
    """Register the standard plot of a Dataset kind, or of the runs of a protocol."""
    if protocol is not None:
        _BY_PROTOCOL[protocol] = fn
    else:
        _BY_KIND[kind] = fn


