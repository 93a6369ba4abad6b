"""Per-streamline totals of a simple-shear run: yields and convection shifts of each row.

Recorded once, at the end of the run (running sums that the steppers keep: the yield angles of
the run's :class:`~epmflow.ledger.Ledger`, the shift counts of the convection hook):
``yield_count`` (dim ``y``: blocks of the row that yielded since t = 0), ``yield_angle_mean``,
``yield_angle_std`` (principal direction at yield, degrees) and, with convection,
``row_shift_count``. Plastic activity per streamline shows whether some lines concentrate it
(the paper's artificial pinning, section "Coarse-grained convection").
"""

from __future__ import annotations

import xarray as xr

from ..dynamics import axial_statistics
from ..trackers import Tracker

__all__ = ["StreamlineTotals"]


class StreamlineTotals(Tracker):
    """Per-row totals (see the module docstring); no samples, nothing to checkpoint."""

    name = "streamlines"

    def to_dataset(self, sim) -> xr.Dataset:
        if not all(s.keeps_row_sums for s in sim.steppers):  # the GPU stepper keeps none
            return xr.Dataset()
        count, csum, ssum = sim.yields
        mean, std, _ = axial_statistics(count, csum, ssum)
        data = {
            "yield_count": ("y", count.copy(), {"units": "1", "long_name": "blocks of the row "
                                                "that yielded since t = 0"}),
            "yield_angle_mean": ("y", mean, {"units": "degree", "long_name": "circular (axial) "
                                             "mean principal direction of the stress at yield, "
                                             "in [-45, 45)"}),
            "yield_angle_std": ("y", std, {"units": "degree", "long_name": "circular standard "
                                           "deviation of the principal direction at yield"}),
        }
        if sim.protocol.convection:
            data["row_shift_count"] = ("y", sim.hook("convection").shift_counts.copy(),
                                       {"units": "1", "long_name": "convection shifts of the "
                                        "row since t = 0"})
        return xr.Dataset(data)

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict, data: xr.Dataset) -> None:
        pass
