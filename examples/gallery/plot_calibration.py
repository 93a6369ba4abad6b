"""
Calibration to a measured flow curve
====================================

The model's flow curve, in model units, is mapped onto a rheometer's (Pa, 1/s) by a stress
scale ``S`` (Pa per sigma_y) and a time scale ``T`` (s per tau): ``stress = S f(rate T)``.
The data: Mason, Bibette and Weitz's monodisperse emulsion at volume fraction 0.63 (J.
Colloid Interface Sci. 179, 439 (1996), Fig. 5; ``examples/emulsion.csv``, from the
rheopy-rheodata package). A coarse model curve (8 x 8); docs/calibration.md also fits
``sigma_uy``, ``x_loc`` and ``x_res`` (``epmflow calibrate --fit full``).
"""

from pathlib import Path

import epmflow
from epmflow.analysis import calibration as cal
from epmflow.analysis.flowcurve import run_flow_curve
from epmflow.plotting.calibration import plot_calibration

try:
    here = Path(__file__).resolve().parent
except NameError:  # (sphinx-gallery runs it from its folder, without __file__)
    here = Path.cwd()
data = here.parent / "emulsion.csv"
measured = cal.load_flow_curve_csv(data, sample="phi_0.63")["phi_0.63"]
print(f"{measured.rate.size} points, {measured.rate.min():.3g} to {measured.rate.max():.3g} 1/s")

model = run_flow_curve(
    epmflow.default_config().replace(
        lattice={"lx": 8, "ly": 8},
        flowcurve={"strain_total": 1.2, "strain_transient": 0.4, "min_duration": 10.0}),
    rates=[3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0], progress=False)
scales = cal.fit_scales(model, measured, rate_min=0.1, rate_max=30.0)
stress_scale, time_scale = scales.stress_scale, scales.time_scale
print(f"S = {stress_scale:.3g} +- {scales.stress_scale_err:.2g} Pa per sigma_y, "
      f"T = {time_scale:.3g} +- {scales.time_scale_err:.2g} s per tau; "
      f"{scales.n_points} points, rms relative residual {scales.rms_relative_residual:.3f}")

ds = cal.calibration_dataset(measured, scales, model.shear_rate.values, model.stress.values)
axes = plot_calibration(ds)
