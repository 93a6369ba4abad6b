"""Plots: functions ``(ds, ax=None, ...) -> Axes`` for every analysis (matplotlib).

Each function draws on ``ax`` (a new figure when ``None``) and returns the Axes; nothing is
shown or saved here. :func:`plot_file` picks the plot that fits a file's ``kind``.
"""

from __future__ import annotations

from . import calibration as _calibration
from . import channel  # noqa: F401  (registers the channel plots)
from . import couette_cell as _couette_cell  # noqa: F401  (registers its plot)
from . import protocols as _protocols
from . import response as _response
from .base import new_axes, plot_dataset, register_plot
from .series import plot_flow_curve, plot_series, plot_snapshot

__all__ = ["plot_series", "plot_snapshot", "plot_flow_curve", "plot_dataset", "new_axes"]


register_plot("run", plot_series)
register_plot("flowcurve", plot_flow_curve)

register_plot("single_event_response", _response.plot_response_map)
register_plot("wall_self_response_profile", _response.plot_wall_profile)

register_plot("calibration", lambda ds, ax=None: _calibration.plot_calibration(ds, ax)[0])

register_plot("run", _protocols.plot_lissajous, protocol="oscillatory")
register_plot("run", lambda ds, ax=None: _protocols.plot_startup([ds], ax=ax),
              protocol="startup")
register_plot("run", lambda ds, ax=None: _protocols.plot_relaxation([ds], ax=ax),
              protocol="relaxation")
register_plot("run", lambda ds, ax=None: _protocols.plot_creep([ds], ax=ax),
              protocol="shear_stress")
